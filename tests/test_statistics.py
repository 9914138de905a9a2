"""Intervals, the interquartile mean, the across-seed aggregate and episode outcomes (jaxtrav.eval.metrics)."""
import numpy as np
import pytest

from jaxtrav.eval import metrics as M


def test_bootstrap_interval_covers_the_rate_and_shrinks_with_episodes():
    x = np.r_[np.ones(70), np.zeros(30)]
    lo, hi = M.bootstrap_ci(x)
    assert lo < 0.7 < hi and 0.55 < lo and hi < 0.85
    lo4, hi4 = M.bootstrap_ci(np.tile(x, 4))
    assert hi4 - lo4 < 0.6 * (hi - lo)                      # width ~ 1 / sqrt(n)
    assert M.bootstrap_ci(x) == M.bootstrap_ci(x)           # deterministic
    assert M.bootstrap_ci(np.ones(10)) == [1.0, 1.0]
    assert M.bootstrap_ci([]) == [None, None]


def test_stratified_bootstrap_keeps_each_stratum():
    """Two families, one always solved, one never: every resample keeps half of each, so the overall
    rate is exactly 0.5; an unstratified bootstrap spreads around it."""
    x = np.r_[np.ones(20), np.zeros(20)]
    fam = np.r_[np.zeros(20), np.ones(20)]
    assert M.bootstrap_ci(x, fam) == [0.5, 0.5]
    lo, hi = M.bootstrap_ci(x)
    assert lo < 0.45 and hi > 0.55


def test_iqm_matches_its_definition():
    assert M.iqm(np.arange(8)) == pytest.approx(np.mean([2, 3, 4, 5]))
    assert M.iqm(np.arange(10)) == pytest.approx((0.5 * 2 + 3 + 4 + 5 + 6 + 0.5 * 7) / 5)
    assert M.iqm([0, 0, 0, 1, 1, 1, 1, 100]) == pytest.approx(np.mean([0, 1, 1, 1]))   # robust to outliers


def test_seed_aggregate():
    scores = np.array([[1.0, 1.0, 0.5], [1.0, 0.0, 0.5], [1.0, 1.0, 1.0]])    # 3 seeds x 3 families
    a = M.seed_aggregate(scores)
    assert a["runs"] == 3 and a["per_seed"] == pytest.approx([2.5 / 3, 0.5, 1.0])
    assert a["mean"] == pytest.approx(scores.mean()) and a["worst"] == pytest.approx(0.5)
    assert a["mean_ci"][0] <= a["mean"] <= a["mean_ci"][1]
    assert a["iqm_ci"][0] <= a["iqm"] <= a["iqm_ci"][1]
    # Family 0 never varies across seeds: resampling seeds within it cannot move it.
    one = M.seed_aggregate(np.ones((4, 2)))
    assert one["mean_ci"] == [1.0, 1.0] and one["iqm"] == 1.0


def _log(T, B, **steps):
    """A hand-built episode log: every key [T, B] zeros, then ``key=[(t, b), ...]`` set to 1."""
    keys = ("x", "abs_pitch", "abs_roll", "probes", "switches", "unsafe", "success", "flipped", "fell",
            "diverged", "stuck_out", "goal_reached", "left_map", "timeout")
    log = {k: np.zeros((T, B)) for k in keys}
    alive = np.ones((T, B), bool)
    for k, where in steps.items():
        for t, b in where:
            log[k][t, b] = 1.0
            if k in ("flipped", "fell", "goal_reached", "timeout", "stuck_out", "left_map", "diverged"):
                alive[t + 1:, b] = False
    log["alive"] = alive
    return log


def test_outcomes_and_needless_stops():
    # b0 reaches the goal, b1 stands at the limit on passable ground (a needless stop), b2 stands at the
    # limit before a pit (a safe stop), b3 falls, b4 flips over, b5 gets stuck.
    log = _log(4, 6, goal_reached=[(1, 0)], success=[(1, 0), (3, 2)], timeout=[(3, 1), (3, 2)], fell=[(2, 3)],
               flipped=[(0, 4)], stuck_out=[(2, 5)])
    passable = np.array([True, True, False, False, True, True])
    ep = M.episode_metrics(log, np.zeros(6), passable)
    names = [M.OUTCOMES[o] for o in ep["outcome"]]
    assert names == ["goal", "timeout", "safe_stop", "fell", "flipped", "stuck"]
    assert ep["needless_stop"].tolist() == [False, True, False, False, False, False]
    s = M.summarise(ep)
    assert s["needless_stops"] == 1 and s["outcomes"]["safe_stop"] == 1 and s["outcomes"]["goal"] == 1
    assert s["success_rate"] == pytest.approx(2 / 6)
    lo, hi = s["success_ci"]
    assert lo <= 2 / 6 <= hi
    fam = np.array([0, 0, 1, 1, 0, 0])
    out = M.by_family(ep, fam, ("flat", "pit"))
    assert out["per_family"]["pit"]["outcomes"] == {**{k: 0 for k in M.OUTCOMES}, "safe_stop": 1, "fell": 1}
