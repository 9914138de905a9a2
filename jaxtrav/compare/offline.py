"""Offline decision quality of every method against the annotator, on the tree baseline's test dataset: the
one offline grader (:func:`evaluate_tree`, at the end, prints the tree's numbers in the thesis's format;
:mod:`jaxtrav.compare.report` puts every method's side by side).

The dataset (``checkpoints/<tree run>/dataset_test.npz``, :mod:`jaxtrav.baseline.pipeline`) holds n unseen
states recorded by the scripted operator on train-range terrains, with the annotator's labels [n, 4] (I, V,
L, U: 1.0 optimal, 0.5 suboptimal, 0.0 indifferent, -1.0 unacceptable = flips, falls, leaves the map or
diverges within 2 s, simulated on the true terrain, i.e. *with everything known*), its NaN-mode label
``nan_label`` [n] in [-0.5, 1.0], the thesis's F [n, 210] (DEM heights in m relative to the robot, NaN
unknown: what the forests read), the privileged true DEM and hazard flags [n, 200], and, since the pipeline
saves it, the env's observation ``obs`` [n, 243] (what an RL policy reads). For a dataset saved before that,
:func:`dataset_obs` re-records the same episodes (recording is deterministic in the run's config and seed),
checks that it reproduces the saved F exactly, and takes the observations from there.

The criterion is the annotator's, never a method's own gate (:func:`criterion`):

- *acceptable*: a configuration whose label is > -1.0 (:func:`jaxtrav.eval.metrics.acceptable`).
- ``may_stop`` [n]: the annotator's NaN-mode label of the recorded state is >= eps (``cfg.eps``, 0.25): the
  missing cells matter, so the annotator would itself probe before deciding.
- ``needs_probing`` [n] (:func:`hidden_cells_matter`): on the probe problem's DEM (:func:`probe_dems`: the
  recorded DEM, unknown cells filled with the true height, then the arm lines 11..15 hidden) some hidden cell
  hides a hazard or a height more than ``hidden_change`` (5 cm) from the line before the arm's. Harmless
  gaps (flat ground under the hidden cells) do not count. Every method is graded on these same DEMs.

Per method, each decided by its own rule (the tree: eq. 6.4 on its forests; the RL policy: its rule on its
networks; a fixed configuration: always drive in itself):

- decision quality on the n recorded states (:func:`jaxtrav.eval.metrics.categorise`, thesis Fig. 6.3):
  optimal / suboptimal / incorrect by the label of the configuration the method rates best; where nothing
  is acceptable, not driving is optimal and driving incorrect; a *needless stop* (the decision does not
  drive, by STOP or a probe, although some configuration is acceptable and not ``may_stop``) is graded
  *incorrect* (also in incorrect three in a row) and counted on its own as ``needless_stops`` (count and %
  of the decisions). Not driving where the annotator would probe (``may_stop``) is graded by the label of
  the best-rated configuration, as in the thesis.
- probes to a safe decision (Fig. 7.4, :func:`grade_probing`) on the ``needs_probing`` DEMs: from the
  arm-hidden DEM the method decides; while that is a probe (its gate >= eps and an arm cell unknown), the
  probe is answered (the method's choice: Q_EX, the probe network, or uniform) and it decides again; the
  decision that is not a probe is final (a method without a gate decides at once, with 0 probes). A tree
  probe reveals the cell's height in the full DEM; an RL probe the same, except that a cell deeper than the
  stick reaches (``sensing.arm_depth`` below the robot's lowest contact: :func:`stick_reach`) comes back
  *failed*, as in the env. The final decision is *safe*
  when it drives in an acceptable configuration, or does not drive where nothing is acceptable; otherwise
  it *drove unsafely* (an unacceptable configuration) or *stopped needlessly* (something was acceptable).
  Reported: ``probes_to_safe_mean`` (probes, mean over the DEMs whose final decision is safe),
  ``safe_pct``, ``unsafe_drive_pct``, ``needless_stop_pct`` (% of the ``needing_probes`` DEMs; they add to
  100), ``probed_pct``, ``gate_fired_pct`` (% of all n arm-hidden DEMs on which the method probes first, the
  old self-referential count) and ``gate_fired_harmless_pct`` (the same on the DEMs that need no probing),
  overall and ``per_family``.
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
    nan_labels,
    perturb_dem,
    probe_problem,
    record,
)
from jaxtrav.config import from_dict
from jaxtrav.env.traverse import FIRST_PROBE, N_CONFIGS, STOP, TraverseEnv
from jaxtrav.eval import metrics as M
from jaxtrav.robot.mjcf import build_mjcf
from jaxtrav.sensing.dem import NOMINAL_CLEARANCE, stick_floor
from jaxtrav.sensing.observation import ObsSpec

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
    from jaxtrav.baseline.pipeline import recording_bank
    bank = recording_bank(cfg, split)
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


# ------------------------------------------------------------------------------------------ the criterion

def annotator_nan_label(data: dict, cfg: TreeBaselineConfig) -> np.ndarray:
    """The annotator's NaN-mode label [n] (in [-0.5, 1.0]) of the states as recorded: ``data["nan_label"]``
    where the pipeline saved it, else :func:`jaxtrav.baseline.pipeline.nan_labels` of F and the privileged
    DEM (the same function)."""
    if "nan_label" in data:
        return np.asarray(data["nan_label"], np.float64)
    return nan_labels(np.asarray(data["f"], np.float64), np.asarray(data["privileged"], np.float64), cfg,
                      cfg.sim.sensing)


def probe_dems(data: dict, sensing) -> tuple[np.ndarray, np.ndarray]:
    """The probe problem's DEMs, the same for every method: ``full`` [n, lines, cols] (m, relative to the
    robot: as sensed where the recording knew the cell, true where it did not; :func:`pipeline.probe_problem`)
    and ``hidden`` [n, lines, cols], the same with the arm lines (``arm_first_line..arm_last_line``) NaN."""
    full, mask = probe_problem(data, sensing)
    return full, np.where(mask, np.nan, full)


def hidden_cells_matter(data: dict, cfg: TreeBaselineConfig) -> np.ndarray:
    """bool [n]: the annotator says the hidden arm cells of the arm-hidden DEM matter.

    The annotator's NaN-mode label of the arm-hidden DEM (:func:`pipeline.nan_labels`, ``cfg``'s
    ``hidden_change``) is -0.5 + 1.5 min(1, m + 0.5 [a hidden cell hides a hazard, or its true height differs
    from its line's reference, here the mean of line arm_first_line - 1, by more than hidden_change = 5 cm]),
    with m the unknown fraction of lines front_first_line..+5. With the arm lines hidden m is the same 5/6 for
    every DEM, so the label is >= eps everywhere (0.75) and only its bracket tells a hidden pit (1.0) from a
    harmless gap (0.75): this returns that bracket, read off the label. Raises ValueError where the arm lines
    fill the annotator's whole window (m = 1: the label cannot tell), RuntimeError if nan_labels no longer
    has that form."""
    s = cfg.sim.sensing
    k = s.dem_lines * s.dem_cols
    _, hidden = probe_dems(data, s)
    f = np.array(data["f"], np.float64, copy=True)
    f[:, :k] = hidden.reshape(len(f), -1)
    label = nan_labels(f, np.asarray(data["privileged"], np.float64), cfg, s)
    a = s.front_first_line - 1
    m = np.isnan(hidden[:, a:s.front_first_line + 5]).mean((1, 2))
    base = np.where(m == 0, -0.5, -0.5 + 1.5 * np.minimum(1.0, m))
    hit = -0.5 + 1.5 * np.minimum(1.0, m + 0.5)
    if np.any((m > 0) & np.isclose(base, hit)):
        raise ValueError("the arm lines fill the annotator's window (DEM lines front_first_line..+5): its "
                         "NaN-mode label cannot say whether the hidden cells matter")
    matters = (m > 0) & np.isclose(label, hit)
    if not np.all(matters | np.isclose(label, base)):
        raise RuntimeError("pipeline.nan_labels is no longer -0.5 + 1.5 min(1, m + 0.5 matters); "
                           "update jaxtrav.compare.offline.hidden_cells_matter")
    return matters


def criterion(data: dict, cfg: TreeBaselineConfig) -> tuple[np.ndarray, np.ndarray]:
    """The annotator's two verdicts, cached in ``data``: ``may_stop`` [n] bool (the recorded state's missing
    cells matter, NaN-mode label >= cfg.eps: not driving there is no needless stop) and ``needs_probing``
    [n] bool (:func:`hidden_cells_matter`: the DEM is graded for probes to a safe decision)."""
    if "may_stop" not in data:
        data["may_stop"] = annotator_nan_label(data, cfg) >= cfg.eps
    if "needs_probing" not in data:
        data["needs_probing"] = hidden_cells_matter(data, cfg)
    return data["may_stop"], data["needs_probing"]


def grade_probing(data: dict, cfg: TreeBaselineConfig, probes, action, fires, hist: bool = True) -> dict:
    """Probes to a safe decision of one method on the DEMs that need probing (``criterion``), from its
    ``probes`` [m] and final env ``action`` [m] (0..3 drive, else not) on those m DEMs (in data order) and
    ``fires`` [n] bool (its first decision on every arm-hidden DEM is a probe). Returns
    :func:`metrics.probe_summary` plus ``gate_fired_pct`` (of all n DEMs) and ``gate_fired_harmless_pct`` (of
    those that need no probing), and ``per_family`` (summaries without histogram) where ``data`` has
    families."""
    _, need = criterion(data, cfg)
    probes, action = np.asarray(probes, np.int64), np.asarray(action)
    drives = action < N_CONFIGS
    outcome = M.final_outcome(np.where(drives, action, 0), drives, data["labels"][need])
    out = M.probe_summary(probes, outcome, len(need), hist)
    fires = np.asarray(fires, bool)
    pct = lambda x: 100.0 * float(x.mean()) if len(x) else None
    out.update(gate_fired_pct=pct(fires), gate_fired_harmless_pct=pct(fires[~need]))
    if "family" in data:
        fam, fam_need = data["family"], data["family"][need]
        out["per_family"] = {f: M.probe_summary(probes[fam_need == f], outcome[fam_need == f],
                                                int((fam == f).sum()), hist=False)
                             for f in data["families"] if (fam == f).any()}
    return out


# ------------------------------------------------------------------------------------------ tree

def tree_categorise(q: np.ndarray, q_nan: np.ndarray, labels: np.ndarray, eps: float, may_stop=None) -> np.ndarray:
    """Decision categories [n] of eq. 6.4 on Q values q [n, 4] and Q_NaN [n] (:func:`metrics.categorise`;
    STOP, also the STOP that waits for a probe, does not drive)."""
    action, _ = tree_decide(q, q_nan, eps)
    return M.categorise(np.argmax(q, 1), action < N_CONFIGS, labels, may_stop)


def tree_probe_episodes(model: TreeBaseline, data: dict, sensing, rows: np.ndarray, random_probe: bool,
                        rng: np.random.Generator) -> tuple[np.ndarray, np.ndarray]:
    """Fig. 7.4 for the tree on the arm-hidden DEMs ``rows``: probe (Q_EX, or uniform) while the NaN forest
    is >= eps and an arm cell is unknown, a probe revealing the cell's height in ``full`` (no depth limit, as
    the thesis's probe MDP); then eq. 6.4 on the DEM as probed (a gate still >= eps: STOP). Returns probes
    [m] and the final env action [m]."""
    s = sensing
    full, hidden = probe_dems(data, s)
    full, obs, f_rows = full[rows], hidden[rows], np.array(data["f"][rows], copy=True)
    mdp = probe_mc.ProbeMDP(s.arm_first_line, s.arm_last_line, s.dem_cols, eps=model.eps)
    choose = probe_mc.random_policy if random_probe or model.qex is None else probe_mc.greedy_policy(model.qex)
    _, actions, _, alive, probes, _ = probe_mc.run_episodes(obs, full, model.gate_fn(f_rows, s), mdp, choose, rng)
    for a, al in zip(actions, alive):                       # the DEM as the episode left it
        obs = np.where(al[:, None, None], probe_mc.reveal(obs, full, mdp, a), obs)
    f_rows[:, :s.dem_lines * s.dem_cols] = obs.reshape(len(obs), -1)
    q, qn = model.q_values(f_rows)
    action, _ = tree_decide(q, qn, model.eps)
    return np.asarray(probes, np.int64), action


def tree_probing(model: TreeBaseline, cfg: TreeBaselineConfig, data: dict, random_probe: bool = False,
                 seed: int = 0, repeats: int = 1) -> dict:
    """:func:`grade_probing` of the tree; ``repeats`` > 1 runs every DEM that many times (random probing: its
    counts are then over DEMs x repeats)."""
    s = cfg.sim.sensing
    _, need = criterion(data, cfg)
    _, hidden = probe_dems(data, s)
    fires = model.gate_fn(data["f"], s)(hidden) >= model.eps
    rows = np.tile(np.nonzero(need)[0], repeats)
    probes, action = tree_probe_episodes(model, data, s, rows, random_probe, np.random.default_rng(seed))
    if repeats == 1:
        return grade_probing(data, cfg, probes, action, fires)
    rep = {k: np.concatenate([data[k]] * repeats) for k in ("labels", "may_stop", "needs_probing")}
    return grade_probing(rep, cfg, probes, action, np.tile(fires, repeats))


def tree_offline(model: TreeBaseline, cfg: TreeBaselineConfig, data: dict, random_probe: bool = False,
                 seed: int = 0, repeats: int = 1) -> dict:
    """Decision categories [n] (eq. 6.4 on the forests) and probes to a safe decision of the tree baseline
    (Q_EX or uniform probing)."""
    may_stop, _ = criterion(data, cfg)
    q, qn = model.q_values(data["f"])
    return {"cat": tree_categorise(q, qn, data["labels"], model.eps, may_stop),
            "probing": tree_probing(model, cfg, data, random_probe, seed, repeats)}


# ------------------------------------------------------------------------------------------ RL

def rl_offline(agent, params, data: dict, sensing, cfg: TreeBaselineConfig, use_gate: bool = True,
               random_probe: bool = False, seed: int = 0) -> dict:
    """Decision categories [n] and probes to a safe decision of the RL policy (one seed's ``params``) on the
    dataset's observations, by its rule (a probe does not drive). ``use_gate=False``: the no-gate ablation
    (never probes; its probing entry has 0 probes and no histogram)."""
    may_stop, _ = criterion(data, cfg)
    heads = jax.jit(agent.heads)
    obs = jnp.asarray(data["obs"], jnp.float32)
    q, g, qc, m = heads(params, obs)
    if not use_gate:
        g = jnp.full_like(g, -jnp.inf)
    action = np.asarray(agent.acting(q, g, qc, m, obs))
    chosen = np.asarray(jnp.argmax(agent.choosable(q, obs), -1))   # the configuration the rule drives in
    cat = M.categorise(chosen, action < N_CONFIGS, data["labels"], may_stop)
    return {"cat": cat, "probing": rl_probing(agent, params, data, sensing, cfg, heads, use_gate, random_probe, seed)}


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


def rl_probe_obs(data: dict, sensing) -> np.ndarray:
    """The arm-hidden probe DEMs (:func:`probe_dems`) as RL observations [n, n_obs]: DEM heights of ``full``
    (clipped to +-1 m) known outside the arm lines, the arm lines hidden (:func:`hide_arm`),
    proprioception as recorded."""
    n_cells = sensing.dem_lines * sensing.dem_cols
    full, _ = probe_dems(data, sensing)
    flat = full.reshape(len(full), -1)
    finite = np.isfinite(flat)
    obs = np.array(data["obs"], np.float32, copy=True)
    obs[:, :n_cells] = np.where(finite, np.clip(np.nan_to_num(flat), -1.0, 1.0), 0.0)
    obs[:, n_cells:2 * n_cells] = finite
    return hide_arm(obs, sensing)


def stick_reach(obs: np.ndarray, sim) -> np.ndarray:
    """[n] m: how far below the DEM's reference (the body centre less NOMINAL_CLEARANCE) the stick reaches in
    each state of obs [n, n_obs]: ``sensing.arm_depth`` below the robot's lowest contact, from the flipper
    angles in obs, as in the env (:func:`jaxtrav.sensing.dem.probe`)."""
    _, layout = build_mjcf(sim.robot, sim.physics, sim.terrain)
    angles = ObsSpec.of(sim.sensing).flipper_angles(np.asarray(obs, np.float32))
    # The DEM's reference is the body centre less NOMINAL_CLEARANCE: seen from it, the body stands at that.
    return -np.asarray(stick_floor(sim.sensing, NOMINAL_CLEARANCE, layout.clearance(sim.robot, angles)))


def reveal_cell(obs: np.ndarray, true_dem: np.ndarray, cell: np.ndarray, sensing, reach: np.ndarray,
                rows=None) -> np.ndarray:
    """Probe arm cell ``cell`` [n] in obs [n, n_obs] in place: its true relative height (true_dem [n, cells],
    clipped to +-1 m as the observation is) becomes known, or its failed flag is set where the ground lies
    deeper than the stick reaches (``reach`` [len(obs)] m below the DEM's reference: :func:`stick_reach`)."""
    n_cells = sensing.dem_lines * sensing.dem_cols
    a0 = (sensing.arm_first_line - 1) * sensing.dem_cols
    rows = np.arange(len(obs)) if rows is None else rows
    idx = a0 + cell
    z = true_dem[rows, idx]
    reached = z >= -np.asarray(reach)[rows]
    obs[rows, idx] = np.where(reached, np.clip(z, -1.0, 1.0), 0.0)
    obs[rows, n_cells + idx] = reached.astype(np.float32)
    obs[rows, 2 * n_cells + cell] = (~reached).astype(np.float32)
    return obs


def rl_probe_episodes(agent, params, obs: np.ndarray, true_dem: np.ndarray, sensing, reach: np.ndarray,
                      heads=None, use_gate: bool = True, random_probe: bool = False,
                      rng: np.random.Generator | None = None) -> tuple[np.ndarray, np.ndarray]:
    """Fig. 7.4 for the RL policy from observations obs [m, n_obs] with true DEMs true_dem [m, cells] (m) and
    the stick's reach [m] (m, :func:`stick_reach`):
    its rule decides; while that is a probe (gate >= eps and a cell probeable; the probe network's, or a
    uniform, choice), :func:`reveal_cell` answers it. After all arm cells are probed none is probeable, so
    the loop ends within arm_cells + 1 decisions. Returns probes [m] and the final env action [m]."""
    heads = heads or jax.jit(agent.heads)
    rng = rng or np.random.default_rng(0)
    obs = np.array(obs, np.float32, copy=True)
    m = len(obs)
    probes = np.zeros(m, np.int64)
    action = np.full(m, STOP, np.int64)
    done = np.zeros(m, bool)
    for _ in range(sensing.arm_cells + 1):
        q, g, qc, mask = (np.asarray(x) for x in heads(params, jnp.asarray(obs)))
        if not use_gate:
            g = np.full_like(g, -np.inf)
        if random_probe:
            qc = rng.random(qc.shape)
        act = np.asarray(agent.acting(q, g, qc, mask, jnp.asarray(obs)))   # the acting policy
        probe = act >= FIRST_PROBE
        action = np.where(~done & ~probe, act, action)
        done |= ~probe
        if done.all():
            break
        rows = np.nonzero(~done)[0]
        reveal_cell(obs, true_dem, act[rows] - FIRST_PROBE, sensing, reach, rows)
        probes[rows] += 1
    return probes, action


def rl_probing(agent, params, data: dict, sensing, cfg: TreeBaselineConfig, heads=None, use_gate: bool = True,
               random_probe: bool = False, seed: int = 0) -> dict:
    """:func:`grade_probing` of the RL policy on :func:`rl_probe_obs` (a probe reveals ``full``'s height,
    or fails deeper than the stick reaches, :func:`stick_reach`, as in the env)."""
    heads = heads or jax.jit(agent.heads)
    _, need = criterion(data, cfg)
    obs = rl_probe_obs(data, sensing)
    full, _ = probe_dems(data, sensing)
    q, g, qc, mask = heads(params, jnp.asarray(obs))
    fires = (np.asarray(agent.decide(q, g, qc, mask)) >= FIRST_PROBE) & use_gate
    reach = stick_reach(data["obs"], cfg.sim)[need]
    probes, action = rl_probe_episodes(agent, params, obs[need], full.reshape(len(full), -1)[need], sensing, reach,
                                       heads, use_gate, random_probe, np.random.default_rng(seed))
    return grade_probing(data, cfg, probes, action, fires, hist=use_gate)


# ------------------------------------------------------------------------------------------ all

def fixed_offline(config: int, data: dict, cfg: TreeBaselineConfig) -> dict:
    """Always drive in ``config``: categories [n] and probes to a safe decision (0 probes, no histogram)."""
    may_stop, need = criterion(data, cfg)
    n = len(data["labels"])
    m = int(need.sum())
    return {"cat": M.categorise(np.full(n, config), np.ones(n, bool), data["labels"], may_stop),
            "probing": grade_probing(data, cfg, np.zeros(m, np.int64), np.full(m, config), np.zeros(n, bool),
                                     hist=False)}


def quality_by_family(cat: np.ndarray, data: dict) -> dict:
    """{"overall": decision_quality, "per_family": {family: decision_quality}}."""
    ep, st, fam = data["episode"], data["step"], data["family"]
    out = {"overall": M.decision_quality(cat, ep, st), "per_family": {}}
    for f in data["families"]:
        m = fam == f
        if m.any():
            out["per_family"][f] = M.decision_quality(cat[m], ep[m], st[m])
    return out


# ------------------------------------------------------------------ the tree baseline in the thesis's terms
THESIS = {"optimal_pct": 75.0, "suboptimal_pct": 15.0, "incorrect_pct": 10.0, "model4_incorrect_pct": 7.8,
          "incorrect3_pct": 0.8, "probes_mean_qex": 8.8, "probes_mean_random": 12.8}
QUALITY_KEYS = ("optimal_pct", "suboptimal_pct", "incorrect_pct", "incorrect3_pct", "needless_stops",
                "needless_stops_pct")


def tree_quality(model: TreeBaseline, s: dict) -> dict:
    """:func:`jaxtrav.eval.metrics.decision_quality` of the model on the set ``s`` (f, labels, episode, step,
    may_stop)."""
    q, qn = model.q_values(s["f"])
    return M.decision_quality(tree_categorise(q, qn, s["labels"], model.eps, s["may_stop"]), s["episode"], s["step"])


def tree_probing_summary(model: TreeBaseline, cfg: TreeBaselineConfig, data: dict, seed: int = 0,
                         random_repeats: int = 5) -> dict:
    """Probes to a safe decision of Q_EX (if learned) and of random probing on the dataset ``data``."""
    runs = {"random": tree_probing(model, cfg, data, True, seed + 1, random_repeats)}
    if model.qex is not None:
        runs["qex"] = tree_probing(model, cfg, data, False, seed)
    r, need = runs["random"], data["needs_probing"]
    out = {"dems": len(need), "needing_probes": int(need.sum()),
           "needing_probes_pct": 100.0 * float(need.mean()) if len(need) else None,
           "gate_fired_pct": r["gate_fired_pct"],
           "gate_fired_harmless_pct": r["gate_fired_harmless_pct"]}
    for name, r in runs.items():
        out[f"probes_mean_{name}"] = r["probes_to_safe_mean"]
        for k in ("safe_pct", "unsafe_drive_pct", "needless_stop_pct"):
            out[f"{k}_{name}"] = r[k]
    return out


def load_tree_run(run_dir: str | Path):
    """(config, {feature set: fitted baseline}, {"train", "test": annotated dataset}) of a tree-baseline run."""
    run_dir = Path(run_dir)
    missing = [p for p in ("config.json", "trees_model4.npz", "dataset_train.npz", "dataset_test.npz")
               if not (run_dir / p).exists()]
    if missing:
        raise FileNotFoundError(f"{run_dir}: not a tree-baseline run (missing {', '.join(missing)}); "
                                "run `python train.py --config configs/tree_baseline.yaml` first")
    cfg = from_dict(TreeBaselineConfig, json.loads((run_dir / "config.json").read_text()))
    models = {fs: TreeBaseline.from_arrays(np.load(run_dir / f"trees_{fs}.npz"))
              for fs in ("model4", "raw") if (run_dir / f"trees_{fs}.npz").exists()}
    data = {s: dict(np.load(run_dir / f"dataset_{s}.npz")) for s in ("train", "test")}
    return cfg, models, data


def evaluate_tree(run_dir: str | Path) -> dict:
    """The tree baseline's offline decision quality and probing in the thesis's terms (Tab. 7.x, Fig. 7.4)."""
    cfg, models, data = load_tree_run(run_dir)
    tr, te = data["train"], data["test"]
    for d in (tr, te):
        d["may_stop"] = annotator_nan_label(d, cfg) >= cfg.eps
    rng = np.random.default_rng(cfg.seed + 1)
    pert_f = perturb_dem(tr["f"], cfg.perturb_std, rng)       # NaN stay NaN: the NaN-mode labels stay
    off_ep = int(te["episode"].max()) + 1 if len(te["episode"]) else 0
    test = {"f": np.concatenate([te["f"], pert_f]), "labels": np.concatenate([te["labels"], tr["labels"]]),
            "episode": np.concatenate([te["episode"], tr["episode"] + off_ep]),
            "step": np.concatenate([te["step"], tr["step"]]),
            "may_stop": np.concatenate([te["may_stop"], tr["may_stop"]])}
    res = {"run": str(run_dir), "thesis": THESIS, "models": {}}
    for fs, model in models.items():
        r = {"train": tree_quality(model, tr), "test": tree_quality(model, test), "test_unseen": tree_quality(model, te)}
        if fs == "model4":
            r["probing"] = tree_probing_summary(model, cfg, te, cfg.seed)
        res["models"][fs] = r
    m4 = res["models"]["model4"]
    res.update({k: m4["test"][k] for k in QUALITY_KEYS})
    res.update(probes_mean_qex=m4["probing"].get("probes_mean_qex"), probes_mean_random=m4["probing"]["probes_mean_random"])
    labels = tr["labels"]
    res["label_distribution_train_pct"] = {str(v): 100 * float((labels == v).mean()) for v in (1.0, 0.5, 0.0, -1.0)}
    return res


def format_tree_report(res: dict) -> str:
    """Markdown of :func:`evaluate_tree` beside the thesis's numbers."""
    t = res["thesis"]
    f = lambda v, spec="{:.2f}": "-" if v is None else spec.format(v)
    lines = ["Tree baseline, offline decision quality against the annotator (test set = unseen states + train "
             "states with DEM noise; needless stops = STOP where driving was acceptable and the missing cells "
             "did not matter, counted in incorrect)", "",
             "| model | set | optimal % | suboptimal % | incorrect % | of which needless stops % (n) | "
             "incorrect 3x in a row % |", "|---|---|---|---|---|---|---|"]
    for fs, r in res["models"].items():
        for s in ("train", "test", "test_unseen"):
            q = r[s]
            lines.append(f"| {fs} | {s} (n={q['n']}) | {f(q['optimal_pct'], '{:.1f}')} | {f(q['suboptimal_pct'], '{:.1f}')} | "
                         f"{f(q['incorrect_pct'], '{:.1f}')} | {f(q['needless_stops_pct'], '{:.1f}')} ({q['needless_stops']}) | "
                         f"{f(q['incorrect3_pct'], '{:.1f}')} |")
    lines.append(f"| thesis (all models; Model 4) | test | ~{t['optimal_pct']:.0f} | ~{t['suboptimal_pct']:.0f} | "
                 f"~{t['incorrect_pct']:.0f}; {t['model4_incorrect_pct']} | - | {t['incorrect3_pct']} |")
    p = res["models"]["model4"]["probing"]
    run = lambda name: (f"{f(p.get(f'probes_mean_{name}'))} (safe {f(p.get(f'safe_pct_{name}'), '{:.0f}')} %, "
                        f"drove unsafely {f(p.get(f'unsafe_drive_pct_{name}'), '{:.0f}')} %, stopped needlessly "
                        f"{f(p.get(f'needless_stop_pct_{name}'), '{:.0f}')} %)")
    lines += ["", f"Probes to a safe decision on the unseen test DEMs with lines 11-15 hidden whose hidden cells "
              f"the annotator says matter ({p['needing_probes']} of {p['dems']}, "
              f"{f(p['needing_probes_pct'], '{:.0f}')} %; the NaN forest fires on {f(p['gate_fired_pct'], '{:.0f}')} % "
              f"of all, {f(p['gate_fired_harmless_pct'], '{:.0f}')} % of the harmless ones): Q_EX {run('qex')}, "
              f"random {run('random')}; thesis: {t['probes_mean_qex']} against about {t['probes_mean_random']}."]
    return "\n".join(lines)
