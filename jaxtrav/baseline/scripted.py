"""A hand-written prober: what the sensing, the arm and the time limit allow without any learning.

It sees only the robot's observation. Per decision (2 Hz):

    probe the centre cell of the first arm line    if the centre cells of the first two arm lines are unknown,
    STOP                                           elif a probe in the arm's reach failed (the ground is deeper
                                                   than the stick reaches) or a known cell there lies more than
                                                   ``drop`` below the tracks,
    drive on in I                                  otherwise.

On hidden ground it probes about once per 0.2 m, on the centre line only: it crosses a reflective patch in a
few probes, but it drives onto unknown cells between its probes (unsafe moves), and a hidden hole off the
centre line (``foil_hole``) escapes it. It is the physics-first check of the foil families (a policy can
cross every test patch inside the time limit) and a baseline that any learned gate should beat.
"""
from __future__ import annotations

import jax
import jax.numpy as jnp

from jaxtrav.config import CONFIG_NAMES, SensingConfig
from jaxtrav.env.traverse import FIRST_PROBE, STOP
from jaxtrav.sensing.observation import ObsSpec

DRIVE = CONFIG_NAMES.index("I")


def scripted_policy(sensing: SensingConfig, drop: float):
    """A policy ``(obs [B, n_obs], state, key) -> env action [B]`` (:data:`jaxtrav.eval.rollout.PolicyFn`).
    ``drop`` (m): a known arm cell this far below the tracks is a hazard (``terrain.hazard_drop``)."""
    lay = ObsSpec.of(sensing)
    cols, centre = sensing.dem_cols, sensing.dem_cols // 2

    def policy(obs: jax.Array, state, key) -> jax.Array:
        known, failed, can = lay.known_arm(obs), lay.failed_arm(obs), lay.probe_mask(obs)
        height = obs[..., lay.arm_first:lay.arm_first + lay.n_arm]           # 0 where unknown
        probe = can[..., centre] & ~known[..., cols + centre]           # can: unknown, not failed
        hazard = jnp.any(failed | (known & (height < -drop)), axis=-1)
        return jnp.where(probe, FIRST_PROBE + centre, jnp.where(hazard, STOP, DRIVE)).astype(jnp.int32)
    return policy
