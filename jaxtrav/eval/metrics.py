"""Evaluation metrics as pure numpy functions of episode logs and decision labels (unit-testable by hand).

An *episode log* is a dict of per-decision arrays [T, B] (T decisions, B episodes), as the env's
``metrics`` after each step, plus ``alive`` [T, B] (the step happened: at or before the episode's terminal
step). :func:`episode_metrics` reads these keys:

  alive, x (body x after the step, m), abs_pitch, abs_roll (rad, after the step), probes, switches, unsafe,
  success, flipped, fell, diverged, stuck_out, goal_reached, left_map, timeout (0/1 per step)

and two per-episode arrays [B]: ``x0`` (start x, m) and ``passable``. Pitch and roll are sampled once a
decision (2 Hz), after the decision's physics.

Definitions (docstrings below give each):

- time: a decision takes ``dt`` (0.5 s), a probe ``max(probe_time, dt)``; *time to traverse* is the episode
  time of a successful episode on passable terrain (NaN otherwise) and its mean is over those only;
- distance driven: the sum over decisions of |x_t - x_(t-1)| from x0; *switches per metre* pools the
  episodes: all switches / all metres (an episode that barely moves would make a per-episode ratio explode);
- RMS |pitch| / |roll|: over every decision of the selected episodes (pooled); max: per episode, then the
  mean over episodes (``..._mean``) and the worst (``..._max``);
- probes per decision: all probes / all decisions;
- outcome (one per episode, :data:`OUTCOMES`): ``goal`` reached it; ``safe_stop`` stood safely at the time
  limit on impassable terrain (a success); ``flipped``; ``fell``; ``timeout`` the time limit on passable
  terrain; ``stuck``; ``left_map``; ``diverged`` (physics). A ``needless_stop`` is a passable-terrain
  episode that ended standing at the time limit: the method stopped where it could have driven;
- intervals: every rate carries a 95 % percentile bootstrap interval over episodes (:func:`bootstrap_ci`),
  stratified by family for the overall rate (the suite holds the same number of terrains per family);
  across training seeds, :func:`seed_aggregate` gives each seed, the mean, the worst seed and, after
  Agarwal et al. 2021 ("Deep RL at the edge of the statistical precipice"), the interquartile mean over
  runs x families with stratified-bootstrap intervals (runs resampled within each family).

Offline decision quality (thesis Fig. 6.3, 6.4): :func:`categorise` a decision against the annotator's
labels [n, 4] (1.0 optimal, 0.5 suboptimal, 0.0 indifferent, -1.0 unacceptable; *acceptable* = > -1.0), with a
*needless stop* (not driving where driving was acceptable and the annotator does not ask for a probe) graded
incorrect and counted on its own; :func:`incorrect_in_a_row` and :func:`decision_quality`. Probes to a safe
decision (Fig. 7.4): :func:`final_outcome` of the decision after the method's probes (safe, unsafe drive,
needless stop) and :func:`probe_summary`; :mod:`jaxtrav.compare.offline` says which DEMs are graded.
"""
from __future__ import annotations

import numpy as np

OPTIMAL, SUBOPTIMAL, INCORRECT = 2, 1, 0
OUTCOMES = ("goal", "safe_stop", "flipped", "fell", "timeout", "stuck", "left_map", "diverged")
N_BOOT = 2000          # bootstrap resamples; with BOOT_SEED the intervals are deterministic
BOOT_SEED = 0


# ------------------------------------------------------------------------------------------ intervals

def bootstrap_ci(x, strata=None, level: float = 0.95, n_boot: int = N_BOOT, seed: int = BOOT_SEED) -> list:
    """[low, high] percentile-bootstrap interval of the mean of ``x`` [n] (0/1 outcomes or any numbers).

    With ``strata`` [n], episodes are resampled within each stratum (a family), keeping each stratum's
    size, so the interval reflects the suite's fixed composition. Deterministic in ``seed``.
    """
    x = np.asarray(x, np.float64)
    n = len(x)
    if n == 0:
        return [None, None]
    rng = np.random.default_rng(seed)
    strata = np.zeros(n, np.int64) if strata is None else np.asarray(strata)
    total = np.zeros(n_boot)
    for s in np.unique(strata):
        xs = x[strata == s]
        total += xs[rng.integers(0, len(xs), (n_boot, len(xs)))].sum(1)
    means = total / n
    a = (1.0 - level) / 2
    return [float(np.quantile(means, a)), float(np.quantile(means, 1 - a))]


def iqm(scores) -> float:
    """Interquartile mean: the mean of the middle 50 % of ``scores`` (any shape, flattened), with the
    fractional weighting of Agarwal et al. 2021 at the quartiles (scipy.stats.trim_mean would drop them)."""
    x = np.sort(np.asarray(scores, np.float64).ravel())
    n = len(x)
    lo, hi = 0.25 * n, 0.75 * n
    w = np.clip(np.minimum(np.arange(1, n + 1), hi) - np.maximum(np.arange(n), lo), 0.0, 1.0)
    return float((w * x).sum() / w.sum())


def seed_aggregate(scores, level: float = 0.95, n_boot: int = N_BOOT, seed: int = BOOT_SEED) -> dict:
    """Across-seed statistics of ``scores`` [runs, families] (e.g. success rate per family per seed).

    Returns ``per_seed`` (each run's mean over families), ``mean`` and ``worst`` of those, and the
    interquartile mean ``iqm`` over all runs x families, each with a stratified-bootstrap interval
    (``mean_ci``, ``iqm_ci``): runs are resampled with replacement independently within every family.
    """
    s = np.asarray(scores, np.float64)
    runs, tasks = s.shape
    rng = np.random.default_rng(seed)
    idx = rng.integers(0, runs, (n_boot, runs, tasks))
    boot = s[idx, np.arange(tasks)[None, None, :]]                       # [n_boot, runs, tasks]
    a = (1.0 - level) / 2
    q = lambda v: [float(np.quantile(v, a)), float(np.quantile(v, 1 - a))]
    per_run = s.mean(1)
    return {"runs": int(runs), "per_seed": [float(v) for v in per_run], "mean": float(per_run.mean()),
            "worst": float(per_run.min()), "mean_ci": q(boot.mean((1, 2))), "iqm": iqm(s),
            "iqm_ci": q(np.array([iqm(b) for b in boot]))}


# ------------------------------------------------------------------------------------------ episodes

def episode_metrics(log: dict, x0, passable, dt: float = 0.5, probe_time: float = 1.0) -> dict:
    """Per-episode values [B] from an episode log (module docstring)."""
    alive = np.asarray(log["alive"], bool)
    a = alive.astype(np.float64)

    def total(k):
        if k not in log:       # hand-built logs may leave out the rarer end flags
            return np.zeros(alive.shape[1])
        return (np.asarray(log[k], np.float64) * a).sum(0)

    def happened(k):
        return total(k) > 0
    x = np.asarray(log["x"], np.float64)
    x0 = np.asarray(x0, np.float64)
    prev = np.concatenate([x0[None], x[:-1]], 0)
    distance = (np.abs(x - prev) * a).sum(0)
    progress = np.where(alive, x, -np.inf).max(0) - x0
    progress = np.where(np.isfinite(progress), progress, 0.0)
    probes = total("probes")
    steps = alive.sum(0)
    time = dt * steps + (max(probe_time, dt) - dt) * probes
    goal = happened("goal_reached")
    success = happened("success")
    passable = np.asarray(passable, bool)
    ended = {k: happened(k) for k in ("flipped", "fell", "diverged", "stuck_out", "left_map", "timeout")}
    timed_out = happened("timeout") | (~goal & ~ended["flipped"] & ~ended["fell"] & ~ended["diverged"]
                                       & ~ended["stuck_out"] & ~ended["left_map"])
    # One outcome per episode, first match wins (a crash outranks what else happened at that step).
    outcome = np.select([ended["diverged"], ended["flipped"], ended["fell"], goal, ended["left_map"],
                         ended["stuck_out"], timed_out & ~passable, timed_out],
                        [OUTCOMES.index(k) for k in ("diverged", "flipped", "fell", "goal", "left_map", "stuck",
                                                     "safe_stop", "timeout")], OUTCOMES.index("timeout"))
    pitch = np.where(alive, np.asarray(log["abs_pitch"], np.float64), 0.0)
    roll = np.where(alive, np.asarray(log["abs_roll"], np.float64), 0.0)
    return {
        "success": success, "goal": goal, "flipped": happened("flipped"), "fell": happened("fell"),
        "diverged": happened("diverged"), "stuck": happened("stuck_out"), "passable": passable,
        "outcome": outcome.astype(np.int64), "needless_stop": passable & (outcome == OUTCOMES.index("timeout")),
        "steps": steps, "probes": probes, "switches": total("switches"), "unsafe": total("unsafe"),
        "distance_m": distance, "progress_m": progress, "time_s": time,
        "traverse_time_s": np.where(success & goal & passable, time, np.nan),
        "max_pitch_deg": np.degrees(pitch.max(0)), "max_roll_deg": np.degrees(roll.max(0)),
        "sum_sq_pitch_deg": (np.degrees(pitch) ** 2).sum(0), "sum_sq_roll_deg": (np.degrees(roll) ** 2).sum(0),
    }


def _nanmean(x) -> float | None:
    x = np.asarray(x, np.float64)
    x = x[np.isfinite(x)]
    return float(x.mean()) if len(x) else None


def summarise(ep: dict, mask=None, strata=None) -> dict:
    """Statistics of the episodes ``mask`` [B] (all if None) from :func:`episode_metrics`; ``strata`` [B]
    (families) stratifies the success interval ``success_ci`` (:func:`bootstrap_ci`).

    Counts over episodes: successes, flipovers, falls, diverged, stuck; ``unsafe_moves`` counts decisions
    that drove on while a truly hazardous arm-zone cell was unknown, ``unsafe_episodes`` the episodes with
    one. Rates and means as the module docstring defines them. ``time_to_traverse_s`` is None when no
    episode of the set traversed passable terrain.
    """
    n_all = len(ep["success"])
    mask = np.ones(n_all, bool) if mask is None else np.asarray(mask, bool)
    n = int(mask.sum())
    if n == 0:
        raise ValueError("no episodes selected")
    s = {k: np.asarray(v)[mask] for k, v in ep.items()}
    decisions = float(s["steps"].sum())
    metres = float(s["distance_m"].sum())
    mean = lambda k: float(np.mean(s[k]))
    count = lambda k: int(np.sum(s[k]))
    outcomes = {k: int((s["outcome"] == i).sum()) for i, k in enumerate(OUTCOMES)}
    return {
        "episodes": n, "success_rate": mean("success"),
        "success_ci": bootstrap_ci(s["success"], None if strata is None else np.asarray(strata)[mask]),
        "successes": count("success"), "goal_rate": mean("goal"),
        "outcomes": outcomes, "needless_stops": count("needless_stop"),
        "flipovers": count("flipped"), "falls": count("fell"), "diverged": count("diverged"),
        "stuck": count("stuck"),
        "unsafe_moves": round(float(s["unsafe"].sum())), "unsafe_episodes": int((s["unsafe"] > 0).sum()),
        "time_to_traverse_s": _nanmean(s["traverse_time_s"]),
        "traversed": int(np.isfinite(s["traverse_time_s"]).sum()),
        "max_abs_pitch_deg_mean": mean("max_pitch_deg"), "max_abs_pitch_deg_max": float(s["max_pitch_deg"].max()),
        "max_abs_roll_deg_mean": mean("max_roll_deg"), "max_abs_roll_deg_max": float(s["max_roll_deg"].max()),
        "rms_abs_pitch_deg": float(np.sqrt(s["sum_sq_pitch_deg"].sum() / max(decisions, 1.0))),
        "rms_abs_roll_deg": float(np.sqrt(s["sum_sq_roll_deg"].sum() / max(decisions, 1.0))),
        "probes_per_episode": mean("probes"), "probes_per_decision": float(s["probes"].sum()) / max(decisions, 1.0),
        "switches_per_episode": mean("switches"),
        "switches_per_metre": float(s["switches"].sum()) / metres if metres > 0 else None,
        "distance_m_mean": mean("distance_m"), "progress_m_mean": mean("progress_m"), "steps_mean": mean("steps"),
    }


def by_family(ep: dict, family: np.ndarray, names) -> dict:
    """{"overall": summarise(all), "per_family": {name: summarise(family == i)}} (families with episodes)."""
    family = np.asarray(family)
    return {"overall": summarise(ep, strata=family),
            "per_family": {name: summarise(ep, family == i) for i, name in enumerate(names) if (family == i).any()}}


def mean_of(results: list[dict]) -> dict:
    """Key-wise mean of summary dicts (e.g. one per training seed): numbers are averaged (None where any is
    None), nested dicts recursively; other values are taken from the first."""
    first = results[0]
    out = {}
    for k, v in first.items():
        vals = [r.get(k) for r in results]
        if isinstance(v, dict):
            out[k] = mean_of([x for x in vals if isinstance(x, dict)]) if all(isinstance(x, dict) for x in vals) else v
        elif isinstance(v, (bool, np.bool_)):
            out[k] = v
        elif isinstance(v, (int, float, np.integer, np.floating)) or v is None:
            out[k] = None if any(x is None for x in vals) else float(np.mean(vals))
        else:
            out[k] = v
    return out


def probe_bursts(action: np.ndarray, alive: np.ndarray, first_probe: int) -> np.ndarray:
    """Lengths of every run of consecutive PROBE actions (``action >= first_probe``) in the alive part of
    every episode; action, alive [T, B]. The closed-loop counterpart of probes to a safe decision."""
    probe = (np.asarray(action) >= first_probe) & np.asarray(alive, bool)
    out = []
    for b in range(probe.shape[1]):
        run = 0
        for p in probe[:, b]:
            if p:
                run += 1
            elif run:
                out.append(run)
                run = 0
        if run:
            out.append(run)
    return np.asarray(out, np.int64)


# ------------------------------------------------------------------------------------------ decisions

NEEDLESS_STOP = -1          # categorise: not driving where driving was acceptable; counted as incorrect
SAFE, UNSAFE_DRIVE, STOPPED_NEEDLESSLY = 0, 1, 2       # final_outcome: how a final decision ends


def acceptable(labels: np.ndarray) -> np.ndarray:
    """bool [n, 4]: the annotator finds the configuration acceptable (label > -1.0: it neither flips, falls,
    leaves the map nor diverges within the annotator's horizon, everything about the terrain known)."""
    return np.asarray(labels) > -1.0


def categorise(chosen: np.ndarray, drives: np.ndarray, labels: np.ndarray, may_stop=None) -> np.ndarray:
    """Per decision: 2 optimal, 1 suboptimal, 0 incorrect (thesis Fig. 6.3), -1 ``NEEDLESS_STOP``.

    ``chosen`` [n] int: the configuration the method rates best (argmax of its Q; the one it drives in when it
    drives); ``drives`` [n] bool: the decision drives on (rather than stopping or probing); ``labels`` [n, 4]
    the annotator's (1.0 optimal, 0.5 suboptimal, 0.0 indifferent, -1.0 unacceptable); ``may_stop`` [n] bool
    (None: nowhere): the annotator says the missing DEM cells matter (its NaN-mode label >= eps), i.e. it would
    itself probe before deciding.

    - nothing acceptable (every label -1, a cliff or pit ahead): not driving is optimal, driving incorrect;
    - something acceptable (some label > -1), the decision drives: the label of ``chosen`` grades it, 1.0
      optimal, 0.5 suboptimal, 0.0 or -1.0 incorrect (the thesis);
    - something acceptable, the decision does not drive, ``may_stop``: graded by the label of ``chosen`` as
      the thesis did (it waits for the probe the annotator asks for; its rating is what can be graded);
    - something acceptable, the decision does not drive, not ``may_stop``: ``NEEDLESS_STOP``. It counts as
      incorrect in :func:`decision_quality`'s percentages and in :func:`incorrect_in_a_row` (a needless stop is
      never optimal or harmless), and :func:`decision_quality` also counts it on its own.
    """
    labels = np.asarray(labels)
    ok = acceptable(labels).any(1)
    drives = np.asarray(drives, bool)
    may_stop = np.zeros(len(labels), bool) if may_stop is None else np.asarray(may_stop, bool)
    lab = labels[np.arange(len(labels)), np.asarray(chosen)]
    cat = np.where(lab >= 1.0, OPTIMAL, np.where(lab >= 0.5, SUBOPTIMAL, INCORRECT))
    cat = np.where(ok & ~drives & ~may_stop, NEEDLESS_STOP, cat)
    return np.where(ok, cat, np.where(drives, INCORRECT, OPTIMAL))


def incorrect_in_a_row(cat: np.ndarray, episode: np.ndarray, step: np.ndarray, k: int = 3) -> np.ndarray:
    """bool [n]: this decision and the k-1 before it (consecutive steps of the same episode) are incorrect
    (``INCORRECT`` or ``NEEDLESS_STOP``)."""
    cat, episode, step = np.asarray(cat), np.asarray(episode), np.asarray(step)
    order = np.lexsort((step, episode))
    c, e, s = cat[order] <= INCORRECT, episode[order], step[order]
    run = np.zeros(len(c), np.int64)
    for i in range(len(c)):
        prev = i > 0 and e[i - 1] == e[i] and s[i - 1] == s[i] - 1
        run[i] = (run[i - 1] + 1 if prev else 1) if c[i] else 0
    out = np.zeros(len(c), bool)
    out[order] = run >= k
    return out


def decision_quality(cat: np.ndarray, episode: np.ndarray, step: np.ndarray) -> dict:
    """Percentages of optimal / suboptimal / incorrect decisions (needless stops included: the three add to
    100) and of incorrect three times in a row; ``needless_stops`` (count) and ``needless_stops_pct`` (of all
    decisions): the part of the incorrect ones that did not drive although driving was acceptable."""
    cat = np.asarray(cat)
    n = len(cat)
    pct = lambda m: 100.0 * float(np.sum(m)) / n if n else None
    return {"n": int(n), "optimal_pct": pct(cat == OPTIMAL), "suboptimal_pct": pct(cat == SUBOPTIMAL),
            "incorrect_pct": pct(cat <= INCORRECT), "incorrect3_pct": pct(incorrect_in_a_row(cat, episode, step)),
            "needless_stops": int(np.sum(cat == NEEDLESS_STOP)), "needless_stops_pct": pct(cat == NEEDLESS_STOP)}


def final_outcome(config: np.ndarray, drives: np.ndarray, labels: np.ndarray) -> np.ndarray:
    """How a final decision ends against the annotator's labels [n, 4], everything known: ``config`` [n] the
    configuration it drives in (read only where ``drives`` [n] bool). ``SAFE``: drives in an acceptable
    configuration (label > -1), or does not drive where nothing is acceptable; ``UNSAFE_DRIVE``: drives in an
    unacceptable one (-1); ``STOPPED_NEEDLESSLY``: does not drive although some configuration is acceptable."""
    labels = np.asarray(labels)
    drives = np.asarray(drives, bool)
    ok = acceptable(labels)
    ok_chosen = ok[np.arange(len(labels)), np.where(drives, np.asarray(config), 0)]
    return np.where(drives, np.where(ok_chosen, SAFE, UNSAFE_DRIVE),
                    np.where(ok.any(1), STOPPED_NEEDLESSLY, SAFE)).astype(np.int64)


def probe_summary(probes: np.ndarray, outcome: np.ndarray, n_dems: int, hist: bool = True) -> dict:
    """Probes to a safe decision over the DEMs that need probing (the annotator says so, not the method):
    ``probes`` [m] the method's probes before its final decision, ``outcome`` [m] that decision's
    :func:`final_outcome`; ``n_dems`` all DEMs offered (needing probes or not).

    ``probes_to_safe_mean``: mean probes over the DEMs whose final decision is safe (None when none is);
    ``safe_pct``, ``unsafe_drive_pct``, ``needless_stop_pct``: shares of the m DEMs (they add to 100), with
    the counts ``safe``, ``unsafe_drives``, ``needless_stops``; ``probed_pct``: share of the m with at least one
    probe; ``probes_hist``: counts of 0, 1, 2, ... probes over the safe ones ([] when ``hist`` is False: for
    methods that never probe)."""
    probes, outcome = np.asarray(probes, np.int64), np.asarray(outcome)
    m = len(probes)
    safe = outcome == SAFE
    pct = lambda x: 100.0 * float(np.sum(x)) / m if m else None
    return {"dems": int(n_dems), "needing_probes": int(m),
            "needing_probes_pct": 100.0 * m / n_dems if n_dems else None,
            "probes_to_safe_mean": float(probes[safe].mean()) if safe.any() else None,
            "safe_pct": pct(safe), "unsafe_drive_pct": pct(outcome == UNSAFE_DRIVE),
            "needless_stop_pct": pct(outcome == STOPPED_NEEDLESSLY), "probed_pct": pct(probes > 0),
            "safe": int(safe.sum()), "unsafe_drives": int((outcome == UNSAFE_DRIVE).sum()),
            "needless_stops": int((outcome == STOPPED_NEEDLESSLY).sum()),
            "probes_hist": np.bincount(probes[safe], minlength=1).tolist() if hist and safe.any() else []}
