"""Offline decision quality of every method against the annotator, on the tree baseline's test dataset.

The dataset (``checkpoints/<tree run>/dataset_test.npz``, :mod:`jaxtrav.baseline.pipeline`) holds unseen
states recorded by the scripted operator on train-range terrains, with the annotator's labels [n, 4], the
thesis's F [n, 210] (what the forests read), the privileged true DEM, and, since the pipeline saves it, the
env's observation ``obs`` [n, 243] (what an RL policy reads). For a dataset saved before that,
:func:`dataset_obs` re-records the same episodes (recording is deterministic in the run's config and seed),
checks that it reproduces the saved F exactly, and takes the observations from there.

Per method (:func:`evaluate_offline`):

- decision quality (:func:`jaxtrav.eval.metrics.categorise`): the configuration the method rates best and
  whether it drives on; the tree by eq. 6.4 on its forests, the RL policy by its rule on its networks
  (probing counts as not driving), a fixed configuration always drives in itself;
- probes to a safe decision (Fig. 7.4): the test DEMs with the arm lines (11..15) hidden; on those that make
  the method's gate fire, probe cells one at a time (the method's choice: Q_EX, the probe network, or
  uniform) until the gate falls below eps. The tree's probe MDP reveals the true height; for the RL policy
  the same, except that a cell deeper than the stick reaches (``sensing.arm_depth``) comes back *failed*,
  as in the env (its observation has those flags). Methods without a gate have no entry.
"""
from __future__ import annotations

import json
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np

from jaxtrav.baseline import probe_mc
from jaxtrav.baseline.decision import decide as tree_decide
from jaxtrav.baseline.pipeline import (
    TreeBaseline,
    TreeBaselineConfig,
    probe_problem,
    record,
)
from jaxtrav.config import from_dict
from jaxtrav.env.traverse import N_CONFIGS, TraverseEnv
from jaxtrav.eval import metrics as M
from jaxtrav.terrain import make_bank

SPLIT_SEED_OFFSET = 7919      # pipeline.train: the test bank's seed is cfg.seed + 7919


class DatasetError(RuntimeError):
    """The annotator's dataset cannot be used (missing, or re-recording does not reproduce it)."""


def _nan_equal(a, b, atol=1e-5) -> bool:
    a, b = np.asarray(a, np.float64), np.asarray(b, np.float64)
    return a.shape == b.shape and bool(np.all((np.isnan(a) & np.isnan(b)) | (np.abs(a - b) <= atol)))


def load_dataset(tree_dir: str | Path, split: str = "test") -> tuple[TreeBaselineConfig, dict]:
    """The run's config and ``dataset_<split>.npz`` as a dict of arrays; adds ``family`` [n] (names of the
    recording bank's families) and ``obs`` (see :func:`dataset_obs`)."""
    tree_dir = Path(tree_dir)
    path = tree_dir / f"dataset_{split}.npz"
    if not (tree_dir / "config.json").exists() or not path.exists():
        raise DatasetError(f"{path}: missing; run `python train.py --config configs/tree_baseline.yaml` first")
    cfg = from_dict(TreeBaselineConfig, json.loads((tree_dir / "config.json").read_text()))
    with np.load(path) as d:
        data = dict(d)
    seed = cfg.seed + (SPLIT_SEED_OFFSET if split == "test" else 0)
    bank = make_bank(cfg.sim.terrain, "train", cfg.per_family, seed)
    if "obs" not in data:
        data["obs"] = dataset_obs(cfg, data, bank, split)
    data["family"] = np.asarray(bank.families)[np.asarray(bank.family_id)[data["terrain_id"]]]
    data["families"] = tuple(bank.families)
    return cfg, data


def dataset_obs(cfg: TreeBaselineConfig, data: dict, bank, split: str) -> np.ndarray:
    """Observations [n, n_obs] of a saved dataset's states, by re-recording its episodes."""
    from jaxtrav.baseline.closed_loop import closed_loop_sim
    env = TraverseEnv(closed_loop_sim(cfg.sim), bank)
    tids = np.repeat(np.arange(len(bank)), cfg.repeats)
    key = jax.random.PRNGKey(cfg.test_seed if split == "test" else cfg.seed)
    rec = record(env, cfg, tids, key)
    same = (len(rec["f"]) == len(data["f"]) and np.array_equal(rec["episode"], data["episode"])
            and np.array_equal(rec["step"], data["step"]) and _nan_equal(rec["f"], data["f"]))
    if not same:
        raise DatasetError(
            f"re-recording the {split} dataset did not reproduce its saved states ({len(rec['f'])} against "
            f"{len(data['f'])} samples; versions or config differ?); retrain the tree baseline "
            "(`python train.py --config configs/tree_baseline.yaml`): it now saves the observations")
    return rec["obs"]


# ------------------------------------------------------------------------------------------ tree

def tree_offline(model: TreeBaseline, cfg: TreeBaselineConfig, data: dict, random_probe: bool = False,
                 seed: int = 0) -> dict:
    """Decision categories [n] and probes to a safe decision of the tree baseline (eq. 6.4 on its forests;
    Q_EX or uniform probing)."""
    q, qn = model.q_values(data["f"])
    action, _ = tree_decide(q, qn, model.eps)
    cat = M.categorise(np.argmax(q, 1), action < N_CONFIGS, data["labels"])
    s = cfg.sim.sensing
    full, hidden = probe_problem(data, s)
    mdp = probe_mc.ProbeMDP(s.arm_first_line, s.arm_last_line, s.dem_cols, eps=model.eps)
    obs = np.where(hidden, np.nan, full)
    need = model.gate_fn(data["f"], s)(obs) >= model.eps
    probes, safe = np.zeros(0, np.int64), np.zeros(0, bool)
    if need.any():
        gate = model.gate_fn(data["f"][need], s)
        choose = probe_mc.random_policy if random_probe or model.qex is None else probe_mc.greedy_policy(model.qex)
        *_, probes, safe = probe_mc.run_episodes(obs[need], full[need], gate, mdp, choose, np.random.default_rng(seed))
    return {"cat": cat, "probing": M.probe_summary(probes, safe, len(need))}


# ------------------------------------------------------------------------------------------ RL

def rl_offline(agent, params, data: dict, sensing, use_gate: bool = True, random_probe: bool = False,
               seed: int = 0) -> dict:
    """Decision categories [n] and probes to a safe decision of the RL policy (one seed's ``params``) on the
    dataset's observations. ``use_gate=False``: the no-gate ablation (never probes: no probing entry)."""
    obs = jnp.asarray(data["obs"], jnp.float32)
    heads = jax.jit(agent.heads)
    q, g, qc, m = heads(params, obs)
    if not use_gate:
        g = jnp.full_like(g, -jnp.inf)
    action = np.asarray(agent.decide(q, g, qc, m))
    cat = M.categorise(np.asarray(jnp.argmax(q, -1)), action < N_CONFIGS, data["labels"])
    out = {"cat": cat}
    if use_gate:
        out["probing"] = rl_probes_to_safe(agent, params, data, sensing, heads, random_probe, seed)
    return out


def hide_arm(obs: np.ndarray, sensing) -> np.ndarray:
    """Observations with the arm lines unknown: heights 0, known 0, no failed flags."""
    obs = np.array(obs, np.float32, copy=True)
    n_cells = sensing.dem_lines * sensing.dem_cols
    a0 = (sensing.arm_first_line - 1) * sensing.dem_cols
    n_arm = sensing.arm_cells
    obs[:, a0:a0 + n_arm] = 0.0
    obs[:, n_cells + a0:n_cells + a0 + n_arm] = 0.0
    obs[:, 2 * n_cells:2 * n_cells + n_arm] = 0.0
    return obs


def reveal_cell(obs: np.ndarray, true_dem: np.ndarray, cell: np.ndarray, sensing, rows=None) -> np.ndarray:
    """Probe arm cell ``cell`` [n] in obs [n, n_obs] in place: its true relative height (true_dem [n, cells],
    clipped to +-1 m as the observation is) becomes known, or its failed flag is set where the ground lies
    deeper than the stick reaches."""
    n_cells = sensing.dem_lines * sensing.dem_cols
    a0 = (sensing.arm_first_line - 1) * sensing.dem_cols
    rows = np.arange(len(obs)) if rows is None else rows
    idx = a0 + cell
    z = true_dem[rows, idx]
    reached = z >= -sensing.arm_depth
    obs[rows, idx] = np.where(reached, np.clip(z, -1.0, 1.0), 0.0)
    obs[rows, n_cells + idx] = reached.astype(np.float32)
    obs[rows, 2 * n_cells + cell] = (~reached).astype(np.float32)
    return obs


def rl_probes_to_safe(agent, params, data: dict, sensing, heads=None, random_probe: bool = False,
                      seed: int = 0) -> dict:
    """Fig. 7.4 for the RL policy: probes until the gate falls below eps, from the arm-hidden DEMs that make
    it fire; the probe network's (or a uniform) choice among the probeable cells."""
    heads = heads or jax.jit(agent.heads)
    n_cells = sensing.dem_lines * sensing.dem_cols
    obs = hide_arm(data["obs"], sensing)
    true_dem = np.asarray(data["privileged"][:, :n_cells], np.float64)
    _, g, _, _ = heads(params, jnp.asarray(obs))
    need = np.asarray(g) >= agent.eps
    obs, true_dem = obs[need], true_dem[need]
    m = len(obs)
    probes = np.zeros(m, np.int64)
    safe = np.zeros(m, bool)
    alive = np.ones(m, bool)
    rng = np.random.default_rng(seed)
    for _ in range(sensing.arm_cells):
        if not alive.any():
            break
        _, g, qc, mask = (np.asarray(x) for x in heads(params, jnp.asarray(obs)))
        alive &= mask.any(1)                        # nothing left to probe: ends unsafe
        scores = rng.random(qc.shape) if random_probe else qc
        cell = np.argmax(np.where(mask, scores, -np.inf), 1)
        rows = np.nonzero(alive)[0]
        if len(rows) == 0:
            break
        reveal_cell(obs, true_dem, cell[rows], sensing, rows)
        probes[rows] += 1
        _, g, _, _ = heads(params, jnp.asarray(obs))
        now = alive & (np.asarray(g) < agent.eps)
        safe |= now
        alive &= ~now
    return M.probe_summary(probes, safe, len(need))


# ------------------------------------------------------------------------------------------ all

def fixed_offline(config: int, data: dict) -> dict:
    n = len(data["labels"])
    return {"cat": M.categorise(np.full(n, config), np.ones(n, bool), data["labels"])}


def quality_by_family(cat: np.ndarray, data: dict) -> dict:
    """{"overall": decision_quality, "per_family": {family: decision_quality}}."""
    ep, st, fam = data["episode"], data["step"], data["family"]
    out = {"overall": M.decision_quality(cat, ep, st), "per_family": {}}
    for f in data["families"]:
        m = fam == f
        if m.any():
            out["per_family"][f] = M.decision_quality(cat[m], ep[m], st[m])
    return out
