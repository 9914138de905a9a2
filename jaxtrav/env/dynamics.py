"""Per-episode domain randomisation: one episode's robot, ground, sensing and operator, drawn from its key.

:func:`draw` turns a :class:`jaxtrav.config.DynamicsConfig` and an episode key into :class:`Dynamics`:
``train`` draws every value uniformly in its training range (reflectivity from a mixture with none, with
``reflect_none``), ``shifted`` uniformly on the part of its
shifted bounds outside that range (both sides, in proportion to their lengths), ``nominal`` returns the
values of the rest of the config. The env carries the draw in its state for the whole episode, so a run
stays bit-reproducible from its keys, and evaluating two policies with one key gives both the same robots.
"""
from __future__ import annotations

import dataclasses

import jax
import jax.numpy as jnp

from jaxtrav.config import DynamicsConfig, DynamicsRanges, SimConfig
from jaxtrav.physics.backends import ModelScale
from jaxtrav.sensing.dem import Laser

# Fields of DynamicsRanges in the order their uniforms are drawn (one per field, from one key).
FIELDS = tuple(f.name for f in dataclasses.fields(DynamicsRanges))


@jax.tree_util.register_dataclass
@dataclasses.dataclass(frozen=True)
class Dynamics:
    """One episode's dynamics and sensing (leading batch dims when vmapped)."""
    model: ModelScale          # friction, masses, centre of mass, servo gains, track strength
    servo_torque: jax.Array    # [] scale of the flipper servos' torque limits
    laser: Laser               # noise (m), dropout and partial reflectivity
    probe_noise: jax.Array     # [] m: std of a probed height
    speed: jax.Array           # [] m/s: the operator's commanded speed
    delay_steps: jax.Array     # [] int32 physics steps from a decision to the servos acting on it


def _uniform_outside(u, lo, hi, olo, ohi):
    """u in [0, 1) mapped onto [olo, lo) + [hi, ohi), or onto [lo, hi] where those are empty."""
    below, above = lo - olo, ohi - hi
    t = u * (below + above)
    shifted = jnp.where(t < below, olo + t, hi + (t - below))
    return jnp.where(below + above > 0, shifted, lo + u * (hi - lo))


def _steps_in(u, lo: int, hi: int):
    """u in [0, 1) mapped onto the whole numbers lo..hi, uniformly."""
    return lo + jnp.minimum(jnp.floor(u * (hi - lo + 1)), hi - lo)


def _steps_outside(u, lo: int, hi: int, olo: int, ohi: int):
    """u in [0, 1) mapped onto the whole numbers olo..lo-1 and hi+1..ohi, or onto lo..hi where there are none."""
    below, above = lo - olo, ohi - hi
    if below + above == 0:
        return _steps_in(u, lo, hi)
    t = jnp.minimum(jnp.floor(u * (below + above)), below + above - 1)
    return jnp.where(t < below, olo + t, hi + 1 + (t - below))


def draw(sim: SimConfig, key: jax.Array, speed_key: jax.Array) -> Dynamics:
    """The episode's :class:`Dynamics` under ``sim.dynamics.draw``, from ``key``; ``speed_key`` draws the
    nominal operator's speed in ``env.speed_range`` (a randomised one draws it from ``key``)."""
    dc: DynamicsConfig = sim.dynamics
    if not dc.randomised:
        return nominal(sim, jax.random.uniform(speed_key, (), minval=sim.env.speed_range[0],
                                               maxval=sim.env.speed_range[1]))
    u = jax.random.uniform(key, (len(FIELDS),))
    v = {}
    for i, name in enumerate(FIELDS):
        lo, hi = getattr(dc.train, name)
        olo, ohi = getattr(dc.shifted, name)
        if name == "delay":          # whole physics steps, so a shifted delay is never a training one
            dt = sim.physics.timestep
            lo, hi, olo, ohi = (round(x / dt) for x in (lo, hi, olo, ohi))
            v[name] = _steps_in(u[i], lo, hi) if dc.draw == "train" else _steps_outside(u[i], lo, hi, olo, ohi)
        elif dc.draw == "train":
            v[name] = lo + u[i] * (hi - lo)
        else:
            v[name] = _uniform_outside(u[i], lo, hi, olo, ohi)
    if dc.draw == "train" and dc.reflect_none > 0:
        # Its own stream (fold_in), so the other values are the draws they are without the mixture.
        none = jax.random.uniform(jax.random.fold_in(key, 3)) < dc.reflect_none
        v["reflect_return"] = jnp.where(none, 0.0, v["reflect_return"])
    f32 = lambda x: jnp.asarray(x, jnp.float32)
    return Dynamics(
        model=ModelScale(friction=f32(v["friction"]), body_mass=f32(v["body_mass"]),
                         flipper_mass=f32(v["flipper_mass"]), com=f32(jnp.stack([v["com_x"], v["com_y"]])),
                         servo_gain=f32(v["servo_gain"]), roller=f32(v["roller"])),
        servo_torque=f32(v["servo_torque"]),
        laser=Laser(noise=f32(v["laser_noise"]), dropout=f32(v["laser_dropout"]),
                    reflect_return=f32(v["reflect_return"]), cells=jax.random.fold_in(key, 1)),
        probe_noise=f32(v["probe_noise"]), speed=f32(v["speed"]),
        delay_steps=v["delay"].astype(jnp.int32))


def reach(dc: DynamicsConfig) -> DynamicsRanges | None:
    """The ranges a draw can take its values from: the training ranges, the shifted bounds, or None for
    nominal (no value drawn)."""
    return {"nominal": None, "train": dc.train, "shifted": dc.shifted}[dc.draw]


def nominal(sim: SimConfig, speed) -> Dynamics:
    """The config's own values, with the operator's ``speed`` (m/s)."""
    one = jnp.ones((), jnp.float32)
    s = sim.sensing
    return Dynamics(model=ModelScale.nominal(), servo_torque=one,
                    laser=Laser(noise=jnp.float32(s.height_noise), dropout=jnp.float32(0.0),
                                reflect_return=jnp.float32(0.0), cells=jax.random.PRNGKey(0)),
                    probe_noise=jnp.float32(s.probe_noise), speed=jnp.asarray(speed, jnp.float32),
                    delay_steps=jnp.zeros((), jnp.int32))

