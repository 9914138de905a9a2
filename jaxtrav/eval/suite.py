"""Closed-loop evaluation on a terrain suite: the bank, batched episodes of one policy, and the report.

Suites are the terrain splits (:data:`jaxtrav.terrain.SPLITS`): ``val`` (the train ranges on terrain seeds
no training bank uses, plus the val-only hidden shapes) is what training runs, sweeps and every selection
evaluate on; ``test`` (every family's held-out range plus the test-only compositions) is reported once,
through ``eval.py``; ``train`` is allowed for comparison. User terrain files (:func:`jaxtrav.terrain.load_npz`) can be added to any.

:func:`evaluate_policy` runs one jitted batch: slot ``b`` of ``B = len(bank) * episodes_per_terrain`` runs
terrain ``b % len(bank)``. Everything random comes from its key: the starting configurations (unless given),
and, through :func:`jaxtrav.eval.rollout.run_episodes`, the operator's speed, the sensing noise and the
policy's key. Two policies evaluated with the same key therefore meet the same speeds and noise (common
random numbers), which makes their difference less noisy than either number.
"""
from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path

import jax
import numpy as np

from jaxtrav.config import SimConfig
from jaxtrav.env.traverse import N_CONFIGS, TraverseEnv
from jaxtrav.eval import metrics as M
from jaxtrav.eval.rollout import PolicyFn, Rollouts, run_episodes
from jaxtrav.terrain import SPLITS, TerrainBank, load_npz, make_bank

SUITES = SPLITS


def file_bank(sim: SimConfig, paths: Sequence[str | Path]) -> TerrainBank:
    """User terrains from ``.npz`` files, one family per file (``file:<stem>``), on the simulator grid.

    Raises :class:`jaxtrav.terrain.TerrainFileError` naming the file and the problem.
    """
    terrains = [load_npz(p, sim.terrain) for p in paths]
    return TerrainBank.stack(terrains, sim.terrain.cell_size)


def concat_banks(*banks: TerrainBank) -> TerrainBank:
    """One bank holding the terrains of ``banks`` in order; family ids are remapped onto the union of their
    family names (first appearance first)."""
    banks = [b for b in banks if b is not None and len(b)]
    if not banks:
        raise ValueError("no terrains to evaluate on")
    names = tuple(dict.fromkeys(f for b in banks for f in b.families))
    cells = {b.cell_size for b in banks}
    if len(cells) != 1:
        raise ValueError(f"banks have different cell sizes {sorted(cells)}")
    cat = lambda k: np.concatenate([getattr(b, k) for b in banks])
    fam = np.concatenate([np.asarray([names.index(b.families[i]) for i in b.family_id], np.int32) for b in banks])
    return TerrainBank(heights=cat("heights"), reflective=cat("reflective"), hazard=cat("hazard"),
                       start=cat("start"), goal_x=cat("goal_x"), family_id=fam, passable=cat("passable"),
                       families=names, cell_size=cells.pop())


def suite_bank(sim: SimConfig, suite: str = "val", per_family: int = 8, seed: int = 12345,
               files: Sequence[str | Path] = ()) -> TerrainBank:
    """``per_family`` terrains of every family of the ``suite`` split (``sim.terrain.families``, and for
    ``test`` its test-only families, for ``val`` its val-only ones; family-major order), then the user
    terrain ``files``; deterministic in ``seed``.

    ``per_family = 0`` with ``files`` evaluates on the files only.
    """
    if suite not in SUITES:
        raise ValueError(f"unknown suite {suite!r}; use one of {SUITES}")
    if per_family < 0:
        raise ValueError(f"per_family must be >= 0, got {per_family}")
    procedural = make_bank(sim.terrain, suite, per_family, seed) if per_family > 0 else None
    user = file_bank(sim, files) if files else None
    return concat_banks(procedural, user)


def suite_env(sim: SimConfig, suite: str = "val", per_family: int = 8, seed: int = 12345,
              files: Sequence[str | Path] = (), dynamics: str = "nominal", step: str = "eval") -> TraverseEnv:
    """The env every evaluation runs in: the suite's terrains (:func:`suite_bank`) under ``dynamics``
    (``nominal``, or ``shifted``: :class:`jaxtrav.config.DynamicsConfig`), stepped at ``sim.physics.eval_timestep``,
    whatever ``sim`` trained with; ``step="train"``: at ``sim.physics.timestep``, for training's own checks
    (:meth:`jaxtrav.config.SimConfig.under`)."""
    return TraverseEnv(sim.under(dynamics, step), suite_bank(sim, suite, per_family, seed, files=files))


def terrain_layout(env: TraverseEnv, episodes_per_terrain: int = 1) -> np.ndarray:
    """Terrain id of every batch slot: int32 [len(bank) * episodes_per_terrain], slot b on b % len(bank)."""
    if episodes_per_terrain < 1:
        raise ValueError(f"episodes_per_terrain must be >= 1, got {episodes_per_terrain}")
    return np.tile(np.arange(len(env.bank), dtype=np.int32), episodes_per_terrain)


def evaluate_policy(env: TraverseEnv, policy: PolicyFn, key: jax.Array, episodes_per_terrain: int = 1,
                    start_configs=None, n_steps: int | None = None, params=None,
                    rollouts: Rollouts | None = None) -> dict:
    """Run ``policy`` for one batch of ``B = len(env.bank) * episodes_per_terrain`` episodes.

    ``policy`` sees obs [B, n] and must return actions [B]; to reuse its compiled rollout, pass the same
    policy object again with the same ``rollouts`` (:class:`jaxtrav.eval.rollout.Rollouts` on ``env``, which
    the caller owns; without it the rollout is compiled for this call). ``start_configs``: the
    configuration each episode starts in, an int or int [B]; None draws them uniformly from ``key``.
    ``n_steps`` defaults to the env's episode limit. With ``params``, ``policy`` is a ParamPolicyFn
    ``(params, obs, state, key)`` (one compilation for every seed's or checkpoint's parameters).

    Returns a JSON-able dict: ``overall`` and ``per_family`` (family name -> the same statistics, see
    :func:`summarise`), ``episodes_per_terrain``, ``backend`` and ``timestep`` (the physics step, s). Deterministic
    for a fixed key.
    """
    tids = terrain_layout(env, episodes_per_terrain)
    b = len(tids)
    k_conf, k_run = jax.random.split(key)
    if start_configs is None:
        configs = np.asarray(jax.random.randint(k_conf, (b,), 0, N_CONFIGS), np.int32)
    else:
        configs = np.broadcast_to(np.asarray(start_configs, np.int32), (b,)).copy()
        if configs.min() < 0 or configs.max() >= N_CONFIGS:
            raise ValueError(f"start_configs must be in 0..{N_CONFIGS - 1}")
    metrics, alive = run_episodes(env, policy, k_run, tids, configs, n_steps, params=params, rollouts=rollouts)
    res = summarise_episodes(env, dict(metrics, alive=alive), tids)
    return dict(res, episodes_per_terrain=int(episodes_per_terrain), backend=env.backend,
                timestep=float(env.cfg.physics.timestep))


def summarise_episodes(env: TraverseEnv, log: dict, tids) -> dict:
    """``overall`` and ``per_family`` statistics (:func:`jaxtrav.eval.metrics.by_family`) of the episodes
    of a per-decision ``log`` ([T, B] arrays with ``alive``) on terrains ``tids`` [B], and ``episode_outcomes``:
    every episode's values (:func:`jaxtrav.eval.metrics.episode_metrics`, with ``terrain_id`` and
    ``family``) as lists, from which any table can be recomputed."""
    tids = np.asarray(tids)
    ep = M.episode_metrics(log, np.asarray(env.bank.start)[tids, 0], np.asarray(env.bank.passable)[tids],
                           env.cfg.env.decision_dt, env.cfg.sensing.probe_time)
    fam = np.asarray(env.bank.family_id)[tids]
    out = M.by_family(ep, fam, env.bank.families)
    out["episode_outcomes"] = episode_table(ep, tids, fam, env.bank.families)
    return out


def episode_table(ep: dict, tids, fam, names) -> dict:
    """Column lists of every episode (JSON-able): terrain_id, family (name), outcome (name) and the
    :func:`jaxtrav.eval.metrics.episode_metrics` values."""
    cols = {"terrain_id": [int(t) for t in tids], "family": [names[int(f)] for f in fam],
            "outcome": [M.OUTCOMES[int(o)] for o in ep["outcome"]]}
    for k, v in ep.items():
        if k != "outcome":
            v = np.asarray(v)
            cols[k] = [None if (v.dtype.kind == "f" and not np.isfinite(x)) else x.item() for x in v]
    return cols


def pct_ci(r: dict, digits: int = 0) -> str:
    """``success %`` with its 95 % bootstrap interval, e.g. ``81 [74, 88]``."""
    lo, hi = r.get("success_ci") or (None, None)
    f = f"{{:.{digits}f}}"
    ci = "" if lo is None else f" [{f.format(100 * lo)}, {f.format(100 * hi)}]"
    return f.format(100 * r["success_rate"]) + ci


def format_table(results: dict[str, dict]) -> str:
    """Markdown table, one column per method (``results``: method name -> :func:`evaluate_policy` dict):
    success % [95 % bootstrap interval] per family and overall, then crashes, unsafe moves, needless stops,
    probes and switches."""
    methods = list(results)
    families = list(dict.fromkeys(f for r in results.values() for f in r["per_family"]))

    def cell(r: dict | None, fmt) -> str:
        return "-" if r is None else fmt(r)
    rows = []
    for fam in families:
        rows.append((f"{fam} success %", [cell(results[m]["per_family"].get(fam),
                                                pct_ci) for m in methods]))
    ov = [results[m]["overall"] for m in methods]
    n = ov[0]["episodes"] if ov else 0
    rows += [(f"**overall success %** (n={n})", [f"**{pct_ci(r, 1)}**" for r in ov]),
             ("flip-overs / falls", [f"{r['flipovers']} / {r['falls']}" for r in ov]),
             ("needless stops (episodes)", [str(r.get("needless_stops", "-")) for r in ov]),
             ("unsafe moves (episodes)", [f"{r['unsafe_moves']} ({r['unsafe_episodes']})" for r in ov]),
             ("probes / episode", [f"{r['probes_per_episode']:.2f}" for r in ov]),
             ("switches / episode", [f"{r['switches_per_episode']:.2f}" for r in ov]),
             ("mean max abs pitch (deg)", [f"{r['max_abs_pitch_deg_mean']:.0f}" for r in ov]),
             ("diverged", [str(r["diverged"]) for r in ov])]
    for fam in (f for f in families if f.startswith("file:")):
        rows.append((f"{fam[5:]}: outcomes; unsafe moves, probes / episode",
                     [cell(results[m]["per_family"].get(fam), outcome_text) for m in methods]))
    lines = ["| | " + " | ".join(methods) + " |", "|---|" + "---|" * len(methods)]
    lines += [f"| {name} | " + " | ".join(vals) + " |" for name, vals in rows]
    return "\n".join(lines)


def outcome_text(r: dict) -> str:
    """``goal 2, fell 1; unsafe 3, probes 0.7``: the episode outcomes of a summary, its unsafe moves and
    probes per episode."""
    oc = ", ".join(f"{k.replace('_', ' ')} {v:g}" for k, v in r["outcomes"].items() if v)
    return f"{oc}; unsafe {r['unsafe_moves']:g}, probes {r['probes_per_episode']:.1f}"

