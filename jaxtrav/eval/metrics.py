"""Evaluation metrics as pure numpy functions of episode logs and decision labels (unit-testable by hand).

An *episode log* is a dict of per-decision arrays [T, B] (T decisions, B episodes), as the env's
``metrics`` after each step, plus ``alive`` [T, B] (the step happened: at or before the episode's terminal
step). :func:`episode_metrics` reads these keys:

  alive, x (body x after the step, m), abs_pitch, abs_roll (rad, after the step), probes, switches, unsafe,
  success, flipped, fell, diverged, stuck_out, goal_reached (0/1 per step)

and two per-episode arrays [B]: ``x0`` (start x, m) and ``passable``. Pitch and roll are sampled once a
decision (2 Hz), after the decision's physics.

Definitions (docstrings below give each):

- time: a decision takes ``dt`` (0.5 s), a probe ``max(probe_time, dt)``; *time to traverse* is the episode
  time of a successful episode on passable terrain (NaN otherwise) and its mean is over those only;
- distance driven: the sum over decisions of |x_t - x_(t-1)| from x0; *switches per metre* pools the
  episodes: all switches / all metres (an episode that barely moves would make a per-episode ratio explode);
- RMS |pitch| / |roll|: over every decision of the selected episodes (pooled); max: per episode, then the
  mean over episodes (``..._mean``) and the worst (``..._max``);
- probes per decision: all probes / all decisions.

Offline decision quality (thesis Fig. 6.3, 6.4): :func:`categorise` a decision against the annotator's
labels [n, 4] (1.0 optimal, 0.5 suboptimal, 0.0 indifferent, -1.0 unacceptable), :func:`incorrect_in_a_row`
and :func:`decision_quality`. Probes to a safe decision (Fig. 7.4): :func:`probe_summary`.
"""
from __future__ import annotations

import numpy as np

OPTIMAL, SUBOPTIMAL, INCORRECT = 2, 1, 0


# ------------------------------------------------------------------------------------------ episodes

def episode_metrics(log: dict, x0, passable, dt: float = 0.5, probe_time: float = 1.0) -> dict:
    """Per-episode values [B] from an episode log (module docstring)."""
    alive = np.asarray(log["alive"], bool)
    a = alive.astype(np.float64)

    def total(k):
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
    pitch = np.where(alive, np.asarray(log["abs_pitch"], np.float64), 0.0)
    roll = np.where(alive, np.asarray(log["abs_roll"], np.float64), 0.0)
    return {
        "success": success, "goal": goal, "flipped": happened("flipped"), "fell": happened("fell"),
        "diverged": happened("diverged"), "stuck": happened("stuck_out"), "passable": passable,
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


def summarise(ep: dict, mask=None) -> dict:
    """Statistics of the episodes ``mask`` [B] (all if None) from :func:`episode_metrics`.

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
    return {
        "episodes": n, "success_rate": mean("success"), "successes": count("success"), "goal_rate": mean("goal"),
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
    return {"overall": summarise(ep),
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

def categorise(chosen: np.ndarray, drives: np.ndarray, labels: np.ndarray) -> np.ndarray:
    """Per decision: 2 optimal, 1 suboptimal, 0 incorrect (thesis Fig. 6.3).

    ``chosen`` [n]: the configuration the method rates best (argmax of its Q); ``drives`` [n] bool: it drives
    on (rather than stopping or probing); ``labels`` [n, 4]. Where some configuration is acceptable, the
    decision is graded by the label of ``chosen`` (1.0 optimal, 0.5 suboptimal, else incorrect); where none
    is (all -1, a cliff ahead), not driving is optimal and driving is incorrect.
    """
    labels = np.asarray(labels)
    nothing_ok = (labels <= -1.0).all(1)
    lab = labels[np.arange(len(labels)), np.asarray(chosen)]
    cat = np.where(lab >= 1.0, OPTIMAL, np.where(lab >= 0.5, SUBOPTIMAL, INCORRECT))
    return np.where(nothing_ok, np.where(np.asarray(drives, bool), INCORRECT, OPTIMAL), cat)


def incorrect_in_a_row(cat: np.ndarray, episode: np.ndarray, step: np.ndarray, k: int = 3) -> np.ndarray:
    """bool [n]: this decision and the k-1 before it (consecutive steps of the same episode) are incorrect."""
    cat, episode, step = np.asarray(cat), np.asarray(episode), np.asarray(step)
    order = np.lexsort((step, episode))
    c, e, s = cat[order] == INCORRECT, episode[order], step[order]
    run = np.zeros(len(c), np.int64)
    for i in range(len(c)):
        prev = i > 0 and e[i - 1] == e[i] and s[i - 1] == s[i] - 1
        run[i] = (run[i - 1] + 1 if prev else 1) if c[i] else 0
    out = np.zeros(len(c), bool)
    out[order] = run >= k
    return out


def decision_quality(cat: np.ndarray, episode: np.ndarray, step: np.ndarray) -> dict:
    """Percentages of optimal / suboptimal / incorrect decisions and of incorrect three times in a row."""
    cat = np.asarray(cat)
    n = len(cat)
    pct = lambda m: 100.0 * float(np.sum(m)) / n if n else None
    return {"n": int(n), "optimal_pct": pct(cat == OPTIMAL), "suboptimal_pct": pct(cat == SUBOPTIMAL),
            "incorrect_pct": pct(cat == INCORRECT), "incorrect3_pct": pct(incorrect_in_a_row(cat, episode, step))}


def probe_summary(probes: np.ndarray, safe: np.ndarray, n_dems: int) -> dict:
    """Probes to a safe decision over the DEMs that needed probing: ``probes`` [m] (probes made), ``safe``
    [m] (the gate fell below eps); ``n_dems`` all DEMs offered (needing probing or not). The mean is over
    the safe ones (the others ran out of probeable cells)."""
    probes, safe = np.asarray(probes), np.asarray(safe, bool)
    m = len(probes)
    return {"dems": int(n_dems), "needing_probes": int(m),
            "needing_probes_pct": 100.0 * m / n_dems if n_dems else None,
            "probes_to_safe_mean": float(probes[safe].mean()) if safe.any() else None,
            "safe_pct": 100.0 * float(safe.mean()) if m else None,
            "probes_hist": np.bincount(probes[safe].astype(np.int64), minlength=1).tolist() if safe.any() else []}
