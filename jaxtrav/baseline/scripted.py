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

:func:`column_prober` is the other end: it probes every probeable arm cell of a set of DEM columns before it
drives. Over every column it never drives while an arm cell is unknown, so it makes no unsafe
move by construction (the env counts a drive while a hazardous arm cell is unknown) and it pays for that in
time: a probe holds the robot ``sensing.probe_time``. It measures what the time limit leaves for probing
(``python -m jaxtrav.studies.probe_budget``).
"""
from __future__ import annotations

import jax
import jax.numpy as jnp

from jaxtrav.config import CONFIG_NAMES, SensingConfig
from jaxtrav.env.traverse import FIRST_PROBE, STOP
from jaxtrav.sensing.observation import SHIELD_LINES, ObsSpec

DRIVE = CONFIG_NAMES.index("I")


def scripted_policy(sensing: SensingConfig, drop: float):
    """A policy ``(obs [B, n_obs], state, key) -> env action [B]`` (:data:`jaxtrav.eval.rollout.PolicyFn`).
    ``drop`` (m): a known arm cell this far below the tracks is a hazard (``terrain.hazard_drop``)."""
    lay = ObsSpec.of(sensing)
    cols, centre = sensing.dem_cols, sensing.dem_cols // 2

    def policy(obs: jax.Array, state, key) -> jax.Array:
        known, can = lay.known_arm(obs), lay.probe_mask(obs)
        probe = can[..., centre] & ~known[..., cols + centre]           # can: unknown, not failed
        hazard = lay.known_hazard(obs, drop)
        return jnp.where(probe, FIRST_PROBE + centre, jnp.where(hazard, STOP, DRIVE)).astype(jnp.int32)
    return policy


def probe_order(sensing: SensingConfig) -> jax.Array:
    """int32 [n_arm]: the arm cells (line-major indices) in the order :func:`column_prober` probes them:
    the nearest line first, and within a line the centre column first, then outwards."""
    cols, centre = sensing.dem_cols, sensing.dem_cols // 2
    lines = sensing.arm_last_line - sensing.arm_first_line + 1
    by_col = sorted(range(cols), key=lambda c: (abs(c - centre), c))
    return jnp.asarray([li * cols + c for li in range(lines) for c in by_col], jnp.int32)


def column_prober(sensing: SensingConfig, drop: float):
    """A ParamPolicyFn ``(columns [cols] bool, obs [B, n_obs], state, key) -> env action [B]``
    (:data:`jaxtrav.eval.rollout.ParamPolicyFn`; one compilation for every column set). Per decision:
    STOP if a probe in the arm's reach failed or a known arm cell lies more than ``drop`` m below the tracks;
    else probe the first probeable arm cell in ``columns`` (:func:`probe_order`); else drive on in I."""
    lay = ObsSpec.of(sensing)
    order = probe_order(sensing)
    lines = sensing.arm_last_line - sensing.arm_first_line + 1

    def policy(columns: jax.Array, obs: jax.Array, state, key) -> jax.Array:
        hazard, can = lay.known_hazard(obs, drop), lay.probe_mask(obs)
        wanted = (can & jnp.tile(columns, lines))[..., order]                # [B, n_arm] in probe order
        probe = jnp.any(wanted, axis=-1)
        cell = order[jnp.argmax(wanted, axis=-1)]
        return jnp.where(hazard, STOP, jnp.where(probe, FIRST_PROBE + cell, DRIVE)).astype(jnp.int32)
    return policy


def shielded_prober(sensing: SensingConfig, drop: float, columns=None, lines: int = SHIELD_LINES):
    """A policy ``(obs [B, n_obs], state, key) -> env action [B]``: STOP at a failed probe or a known drop in the
    arm's reach (as :func:`column_prober`); else, where a column of ``columns`` has none of its nearest
    ``lines`` arm cells known, probe the nearest (:meth:`ObsSpec.blind_ahead`); else drive on in I. Over the
    track columns (the default) and two lines, one probe a track per 0.2 m of hidden ground."""
    lay = ObsSpec.of(sensing)

    def policy(obs: jax.Array, state, key) -> jax.Array:
        hazard = lay.known_hazard(obs, drop)
        blind, cell = lay.blind_ahead(obs, columns, lines)
        return jnp.where(hazard, STOP, jnp.where(blind, FIRST_PROBE + cell, DRIVE)).astype(jnp.int32)
    return policy


def columns_mask(sensing: SensingConfig, columns) -> jax.Array:
    """bool [cols]: :func:`column_prober`'s params for the 0-based DEM ``columns`` (0 on the left)."""
    columns = list(columns)
    bad = [c for c in columns if not 0 <= c < sensing.dem_cols]
    if bad or not columns:
        raise ValueError(f"columns {columns}: need 0-based DEM columns in 0..{sensing.dem_cols - 1}")
    return jnp.zeros(sensing.dem_cols, bool).at[jnp.asarray(columns)].set(True)


SCRIPTED, PAIRS, COLUMNS = 0, 1, 2      # the kinds of :func:`hand_written`


def hand_written(sensing: SensingConfig, drop: float):
    """Every prober of this module as one ParamPolicyFn, so that one compiled rollout serves them all:
    params = :func:`prober_params` (``kind``: SCRIPTED :func:`scripted_policy`, PAIRS :func:`shielded_prober`
    over the track columns, COLUMNS :func:`column_prober` over ``columns``). Each acts exactly as on its own."""
    pols = (scripted_policy(sensing, drop), shielded_prober(sensing, drop), column_prober(sensing, drop))

    def policy(p: dict, obs: jax.Array, state, key) -> jax.Array:
        acts = jnp.stack([pols[SCRIPTED](obs, state, key), pols[PAIRS](obs, state, key),
                          pols[COLUMNS](p["columns"], obs, state, key)])
        return acts[p["kind"]]
    return policy


def prober_params(sensing: SensingConfig, kind: int, columns=None) -> dict:
    """:func:`hand_written`'s params for one prober (``columns``: the 0-based DEM columns, COLUMNS only)."""
    if kind not in (SCRIPTED, PAIRS, COLUMNS):
        raise ValueError(f"prober kind {kind}: one of SCRIPTED, PAIRS, COLUMNS")
    if (kind == COLUMNS) != (columns is not None):
        raise ValueError("columns: given for the COLUMNS prober, and only for it")
    mask = columns_mask(sensing, columns) if kind == COLUMNS else jnp.zeros(sensing.dem_cols, bool)
    return {"kind": jnp.int32(kind), "columns": mask}
