"""The tree baseline as a closed-loop policy of :class:`TraverseEnv` (what the RL agent must beat).

Per decision and batch slot:

1. in JAX: F = ``env.f_vector`` (NaN where the DEM is unknown), the forests' inputs (F_H Model 4 or the raw
   F), and which arm cells (lines 11..15 x 5 columns, line-major: the env's PROBE(k) numbering, see
   :func:`jaxtrav.sensing.dem.probe_cell_index`) are unknown or have had a failed probe;
2. in numpy through ``jax.pure_callback`` (:func:`decide_actions`): the forests' Q(F_H, c) and Q(F_H, NaN)
   and eq. 6.4 (:func:`jaxtrav.baseline.decision.decide`): drive in argmax Q, or STOP;
3. where eq. 6.4 says *probe* (Q_NaN >= eps), PROBE the arm cell that Q_EX rates best among the cells
   still to probe (or a uniformly random one, ``random_probe=True``), and STOP when none is left.

A cell whose probe failed (no floor within the stick's reach) stays NaN in the DEM, so the forests keep
seeing it unknown; it is not probed again (it would fail again) and counts as *probed* in the Q_EX state,
as a probed cell does in the probe MDP (:class:`jaxtrav.baseline.probe_mc.ProbeMDP`).
"""
from __future__ import annotations

import dataclasses
import json
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np

from jaxtrav.baseline.decision import decide
from jaxtrav.baseline.pipeline import TreeBaseline, TreeBaselineConfig
from jaxtrav.baseline.probe_mc import ProbeMDP
from jaxtrav.config import RewardConfig, SimConfig, from_dict
from jaxtrav.env.traverse import FIRST_PROBE, TraverseEnv
from jaxtrav.eval.rollout import PolicyFn
from jaxtrav.sensing import features

FEATURE_SETS = ("model4", "raw")


def load_tree_baseline(run_dir: str | Path, feature_set: str = "model4") -> tuple[TreeBaseline, TreeBaselineConfig]:
    """The fitted baseline ``trees_<feature_set>.npz`` of a run and the run's resolved config (its ``sim``
    is the physics the baseline was trained on). Raises FileNotFoundError naming what is missing."""
    if feature_set not in FEATURE_SETS:
        raise ValueError(f"feature_set must be one of {FEATURE_SETS}, got {feature_set!r}")
    run_dir = Path(run_dir)
    if not run_dir.is_dir():
        raise FileNotFoundError(f"{run_dir}: no such checkpoint directory; run "
                                "`python train.py --config configs/tree_baseline.yaml` first")
    missing = [p for p in ("config.json", f"trees_{feature_set}.npz") if not (run_dir / p).exists()]
    if missing:
        raise FileNotFoundError(f"{run_dir}: not a tree-baseline run (missing {', '.join(missing)}); "
                                "run `python train.py --config configs/tree_baseline.yaml` first")
    cfg = from_dict(TreeBaselineConfig, json.loads((run_dir / "config.json").read_text()))
    with np.load(run_dir / f"trees_{feature_set}.npz") as d:
        model = TreeBaseline.from_arrays(d)
    return model, cfg


def closed_loop_sim(saved: SimConfig) -> SimConfig:
    """The sim config to evaluate a run in: the saved one (robot, physics, terrain, sensing, env dynamics as
    trained), with the default reward scales of this version. Why: the tree policy never sees a reward and no
    closed-loop statistic depends on one, while reward scales saved by an older version may fail this
    version's validation (a crash must outweigh the progress banked before a pit)."""
    return dataclasses.replace(saved, env=dataclasses.replace(saved.env, reward=RewardConfig()))


def probe_mdp(env: TraverseEnv, eps: float) -> ProbeMDP:
    """The probe MDP over the env's arm cells (its actions are the env's PROBE(k), k = 0..arm_cells-1)."""
    s = env.cfg.sensing
    return ProbeMDP(s.arm_first_line, s.arm_last_line, s.dem_cols, eps=eps)


def decide_actions(model: TreeBaseline, mdp: ProbeMDP, x: np.ndarray, unknown: np.ndarray, failed: np.ndarray,
                   u: np.ndarray, random_probe: bool = False) -> np.ndarray:
    """The tree baseline's actions, in numpy.

    x [B, d]: the forests' inputs (NaN allowed); unknown, failed [B, n_arm] bool: arm cells (line-major)
    unknown in the DEM / whose probe failed; u [B, n_arm] uniform in [0, 1): tie-free random scores for
    ``random_probe``. Returns int32 [B]: 0..3 drive, STOP, or FIRST_PROBE + cell.
    """
    x = np.asarray(x, np.float64)
    q = np.stack([forest.predict(x) for forest in model.q_forests], 1)          # [B, 4]
    q_nan = model.nan_forest.predict(x)                                         # [B]
    action, probe = decide(q, q_nan, model.eps)                                 # STOP where probe
    todo = np.asarray(unknown, bool) & ~np.asarray(failed, bool)                # [B, n_arm]
    if random_probe:
        score = np.where(todo, u, -1.0)
    else:
        state = mdp.state_index((~todo).reshape(len(todo), mdp.n_lines, mdp.cols))
        score = np.where(todo, model.qex[state], -np.inf)
    cell = np.argmax(score, axis=1)
    return np.where(probe & todo.any(1), FIRST_PROBE + cell, action).astype(np.int32)


def tree_policy(env: TraverseEnv, model: TreeBaseline, mdp: ProbeMDP | None = None,
                random_probe: bool = False) -> PolicyFn:
    """The tree baseline as a batched :data:`PolicyFn` ``(obs [B, n], state, key) -> action [B] int32``.

    ``mdp`` defaults to :func:`probe_mdp` with the model's eps. Q_EX probing needs ``model.qex`` [n_states,
    n_actions] (the model4 run has it, the raw one not); ``random_probe`` needs no table and draws the cell
    from the policy's key. Build it once and run it through one :class:`jaxtrav.eval.rollout.Rollouts` to reuse its compilation.
    """
    s = env.cfg.sensing
    mdp = mdp or probe_mdp(env, model.eps)
    if (mdp.arm_first_line, mdp.arm_last_line, mdp.cols) != (s.arm_first_line, s.arm_last_line, s.dem_cols):
        raise ValueError(f"probe MDP arm lines {mdp.arm_first_line}..{mdp.arm_last_line} x {mdp.cols} do not match "
                         f"the env's {s.arm_first_line}..{s.arm_last_line} x {s.dem_cols}")
    if not random_probe:
        if model.qex is None:
            raise ValueError("this model has no Q_EX table (only the model4 run learns one); "
                             "use random_probe=True or the model4 feature set")
        if model.qex.shape != (mdp.n_states, mdp.n_actions):
            raise ValueError(f"Q_EX has shape {model.qex.shape}, the probe MDP needs {(mdp.n_states, mdp.n_actions)}")
    arm = slice(s.arm_first_line - 1, s.arm_last_line)
    n_dem = s.dem_lines * s.dem_cols

    def host(x, unknown, failed, u):
        # broadcast_all: any extra vmapped dims lead; decide on a flat batch and restore them.
        lead = x.shape[:-1]
        flat = lambda a: np.asarray(a).reshape((-1,) + a.shape[len(lead):])
        out = decide_actions(model, mdp, flat(x), flat(unknown), flat(failed), flat(u), random_probe)
        return out.reshape(lead)

    def policy(obs, state, key):
        ps = state.pipeline_state
        f = jax.vmap(env.f_vector)(ps)                                           # [B, 210], NaN unknown
        # Features in JAX, not in the callback: calling back into jitted JAX from a host callback can
        # deadlock; pipeline.model4 is this same function jitted, so the forests see what they were fit on.
        x = jax.vmap(features.model4)(f) if model.feature_set == "model4" else f
        b = f.shape[0]
        dem = f[:, :n_dem].reshape(b, s.dem_lines, s.dem_cols)
        unknown = jnp.isnan(dem[:, arm]).reshape(b, -1)                           # [B, n_arm] line-major
        failed = jax.vmap(env.dem)(ps)[2][:, arm].reshape(b, -1)
        u = jax.random.uniform(key, unknown.shape)
        return jax.pure_callback(host, jax.ShapeDtypeStruct((b,), jnp.int32), x, unknown, failed, u,
                                 vmap_method="broadcast_all")
    return policy
