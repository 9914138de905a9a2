"""The offline grader against the annotator (jaxtrav.compare.offline, metrics' decisions section): hand-built
five-state datasets whose right answers are known, graded for a hand-written tree, RL policies and a fixed
configuration.

The five states (DEM 20 x 5, lines 1..10 behind the robot, the arm lines 11..15 ahead):

0. pit: lines 11..20 unseen in the recording; the true ground is flat on line 11 and a pit (-0.8 m, hazard)
   from line 12 on; every configuration is unacceptable (labels all -1).
1. harmless gap: the arm lines unseen, the ground flat under them; everything acceptable.
2. flat ground, all known; everything acceptable.
3. step up 10 cm at line 13, all known; V, I acceptable (0.5, 0.0), L optimal, U unacceptable.
4. bumps of 3 cm on the arm lines, all known; everything acceptable.

With the arm lines hidden, the annotator says the hidden cells matter on 0 (a hazard) and 3 (a height change
over 5 cm) only.
"""
import jax.numpy as jnp
import numpy as np
import pytest

from jaxtrav.agents import qat
from jaxtrav.baseline.pipeline import TreeBaselineConfig
from jaxtrav.config import EPS
from jaxtrav.env.traverse import STOP
from jaxtrav.sensing.observation import PROPRIO_NAMES, ObsSpec
from jaxtrav.eval import metrics as M
from jaxtrav.compare import offline as off

CFG = TreeBaselineConfig()
S = CFG.sim.sensing
L, C = S.dem_lines, S.dem_cols
K = L * C
A0, A1 = S.arm_first_line - 1, S.arm_last_line          # 0-based arm line slice 10:15
LABELS = np.array([[-1.0] * 4, [1.0] * 4, [1.0, 1.0, 0.5, 0.5], [0.0, 0.5, 1.0, -1.0], [1.0] * 4])


def _dataset() -> dict:
    n = len(LABELS)
    sensed = np.zeros((n, L, C))
    true = np.zeros((n, L, C))
    hazard = np.zeros((n, L, C))
    sensed[0, A0:] = np.nan
    true[0, A0 + 1:] = -0.8
    hazard[0, A0 + 1:] = 1.0
    sensed[1, A0:A1] = np.nan
    true[3, A0 + 2:] = sensed[3, A0 + 2:] = 0.10
    true[4, A0:A1:2] = sensed[4, A0:A1:2] = 0.03
    f = np.zeros((n, 210))
    f[:, :K] = sensed.reshape(n, -1)
    f[:, 110:] = np.where(np.isnan(sensed), 0, 4).reshape(n, -1)
    known = ~np.isnan(sensed).reshape(n, -1)
    obs = np.zeros((n, 2 * K + S.arm_cells + len(PROPRIO_NAMES)), np.float32)
    obs[:, :K] = np.where(known, np.nan_to_num(sensed.reshape(n, -1)), 0.0)
    obs[:, K:2 * K] = known
    return {"f": f, "privileged": np.concatenate([true.reshape(n, -1), hazard.reshape(n, -1)], 1),
            "labels": LABELS.copy(), "obs": obs, "episode": np.zeros(n, np.int32), "step": np.arange(n, dtype=np.int32),
            "family": np.array(["pit", "flat", "flat", "step_up", "flat"]), "families": ("flat", "step_up", "pit")}


DRIVE_Q = np.array([0.5, 1.0, 0.2, 0.2])            # V rated best, every Q > 0


class CautiousAgent:
    """An RL policy by hand, through the real rule (qat.decide): the gate fires while an arm cell is probeable
    and no danger is seen; danger (a failed probe, or a known arm cell below -0.3 m) makes every Q negative
    (STOP); otherwise V. The probe network prefers the first probeable cell (line-major)."""
    eps = EPS

    def __init__(self, timid: bool = False):
        self.layout = ObsSpec.of(S)
        self.timid = timid

    def heads(self, params, obs):
        lay = self.layout
        known, failed = lay.known_arm(obs), lay.failed_arm(obs)
        h = obs[..., lay.arm_first:lay.arm_first + lay.n_arm]
        danger = failed.any(-1) | (known & (h < -0.3)).any(-1) | self.timid
        q = jnp.where(danger[..., None], -1.0, jnp.asarray(DRIVE_Q))
        g = jnp.where(lay.probe_mask(obs).any(-1) & ~danger, 1.0, -1.0)
        qc = -jnp.arange(lay.n_arm, dtype=jnp.float32) * jnp.ones(obs.shape[:-1] + (1,))
        return q, g, qc, lay.probe_mask(obs)

    def decide(self, q, g, qc, m):
        return qat.decide(q, g, qc, m, self.eps)

    def filtered(self, action, obs):           # no hazard veto (qat.Agent.filtered without veto_drop)
        return action

    def choosable(self, q, obs):               # no V veto (qat.Agent.choosable without v_veto_drop or v_veto_rise)
        return q

    def acting(self, q, g, qc, m, obs):        # qat.Agent.acting
        return self.filtered(self.decide(self.choosable(q, obs), g, qc, m), obs)


class HandTree:
    """A tree baseline by hand, as eq. 6.4 and the probe MDP see it: Q_NaN 1.0 while an arm cell is unknown
    and no known arm cell lies below -0.3 m, else -0.5; Q = -1 (STOP) on such danger, else DRIVE_Q. Q_EX
    all zeros: the greedy probe takes the first unknown cell."""
    eps = 0.25

    def __init__(self):
        from jaxtrav.baseline.probe_mc import ProbeMDP
        mdp = ProbeMDP(S.arm_first_line, S.arm_last_line, S.dem_cols)
        self.qex = np.zeros((mdp.n_states, mdp.n_actions))

    def q_values(self, f):
        arm = f[:, :K].reshape(-1, L, C)[:, A0:A1]
        danger = (np.nan_to_num(arm, nan=0.0) < -0.3).any((1, 2))
        q = np.where(danger[:, None], -1.0, DRIVE_Q)
        return q, np.where(np.isnan(arm).any((1, 2)) & ~danger, 1.0, -0.5)

    def gate_fn(self, f_template, sensing):
        def gate(dems):
            f = f_template.copy()
            f[:, :K] = dems.reshape(len(dems), -1)
            return self.q_values(f)[1]
        return gate


# ------------------------------------------------------------------------------------------ metrics

def test_needless_stop_is_incorrect_and_counted():
    labels = np.array([[1.0, 0.5, 0.0, -1.0], [1.0, 0.5, 0.0, -1.0], [-1.0] * 4, [0.0, -1.0, -1.0, -1.0],
                       [1.0, 1.0, 1.0, 1.0]])
    chosen = np.array([0, 0, 1, 0, 0])
    drives = np.array([True, False, False, False, False])
    may_stop = np.array([False, False, False, False, True])
    cat = M.categorise(chosen, drives, labels, may_stop)
    # driving optimally; stopping where I was optimal (needless); stopping at a cliff (optimal); stopping where
    # only an indifferent configuration was acceptable (still needless); stopping while the annotator itself
    # would probe (graded by the rating, as the thesis)
    np.testing.assert_array_equal(cat, [M.OPTIMAL, M.NEEDLESS_STOP, M.OPTIMAL, M.NEEDLESS_STOP, M.OPTIMAL])
    q = M.decision_quality(cat, np.zeros(5, int), np.arange(5))
    assert q["needless_stops"] == 2 and q["needless_stops_pct"] == pytest.approx(40.0)
    assert q["incorrect_pct"] == pytest.approx(40.0)
    assert q["optimal_pct"] + q["suboptimal_pct"] + q["incorrect_pct"] == pytest.approx(100.0)
    # three needless stops in a row are three incorrect decisions in a row
    assert M.incorrect_in_a_row(np.array([M.NEEDLESS_STOP, M.INCORRECT, M.NEEDLESS_STOP]), np.zeros(3, int),
                                np.arange(3))[2]


def test_final_outcome_and_probe_summary():
    labels = np.array([[-1.0] * 4, [-1.0] * 4, [0.0, -1.0, -1.0, -1.0], [0.0, -1.0, -1.0, -1.0]])
    config = np.array([0, 0, 1, 0])
    drives = np.array([True, False, True, True])
    out = M.final_outcome(config, drives, labels)
    np.testing.assert_array_equal(out, [M.UNSAFE_DRIVE, M.SAFE, M.UNSAFE_DRIVE, M.SAFE])
    assert M.final_outcome([0], [False], [[0.0, -1.0, -1.0, -1.0]])[0] == M.STOPPED_NEEDLESSLY
    s = M.probe_summary(np.array([3, 2, 0, 5]), out, n_dems=10)
    assert s["probes_to_safe_mean"] == pytest.approx(3.5) and s["safe_pct"] == pytest.approx(50.0)
    assert s["unsafe_drive_pct"] == pytest.approx(50.0) and s["needless_stop_pct"] == pytest.approx(0.0)
    assert s["needing_probes_pct"] == pytest.approx(40.0) and s["probes_hist"] == [0, 0, 1, 0, 0, 1]
    assert s["probed_pct"] == pytest.approx(75.0)


# ------------------------------------------------------------------------------------------ the criterion

def test_the_annotator_decides_which_dems_need_probing():
    data = _dataset()
    may_stop, need = off.criterion(data, CFG)
    # a hidden pit and a hidden 10 cm step count; a hidden flat gap, flat ground and 3 cm bumps do not
    np.testing.assert_array_equal(need, [True, False, False, True, False])
    # as recorded: the pit's and the gap's missing cells matter to the annotator (NaN-mode label >= eps)
    np.testing.assert_array_equal(may_stop, [True, True, False, False, False])


# ------------------------------------------------------------------------------------------ methods

def test_rl_probes_to_the_pit_and_is_safe_only_by_not_driving():
    data = _dataset()
    o = off.rl_offline(CautiousAgent(), None, data, S, CFG)
    p = o["probing"]
    assert p["needing_probes"] == 2 and p["dems"] == 5
    # pit: line 11 (5 cells) is flat, the 6th probe fails (deeper than the stick): STOP, safe after 6 probes;
    # step: every arm cell probed (25), then V, acceptable (0.5): safe
    assert p["safe_pct"] == pytest.approx(100.0) and p["probes_to_safe_mean"] == pytest.approx((6 + 25) / 2)
    assert p["probes_hist"][6] == 1 and p["probes_hist"][25] == 1
    assert p["gate_fired_pct"] == pytest.approx(100.0) and p["gate_fired_harmless_pct"] == pytest.approx(100.0)
    assert p["per_family"]["pit"]["safe_pct"] == pytest.approx(100.0)
    assert p["per_family"]["flat"]["needing_probes"] == 0
    # recorded states: it probes the pit (optimal: nothing acceptable), the harmless gap (the annotator would
    # probe too: graded by V's label), drives V elsewhere: 3 at step is V = 0.5, suboptimal
    np.testing.assert_array_equal(o["cat"], [M.OPTIMAL, M.OPTIMAL, M.OPTIMAL, M.SUBOPTIMAL, M.OPTIMAL])
    # the same networks without the gate drive into the pit at once: unsafe; the step is safe with 0 probes
    n = off.rl_offline(CautiousAgent(), None, data, S, CFG, use_gate=False)["probing"]
    assert n["safe_pct"] == pytest.approx(50.0) and n["unsafe_drive_pct"] == pytest.approx(50.0)
    assert n["probes_to_safe_mean"] == 0.0 and n["probes_hist"] == [] and n["gate_fired_pct"] == 0.0


def test_a_stop_on_acceptable_ground_is_a_needless_stop():
    data = _dataset()
    o = off.rl_offline(CautiousAgent(timid=True), None, data, S, CFG)
    # always STOP: right at the pit; at the gap the annotator would probe first (graded by I's label, 1.0);
    # needless on flat ground, at the known step and on the bumps
    np.testing.assert_array_equal(o["cat"], [M.OPTIMAL, M.OPTIMAL, M.NEEDLESS_STOP, M.NEEDLESS_STOP,
                                             M.NEEDLESS_STOP])
    q = off.quality_by_family(o["cat"], data)
    assert q["overall"]["needless_stops"] == 3 and q["overall"]["needless_stops_pct"] == pytest.approx(60.0)
    assert q["per_family"]["flat"]["needless_stops"] == 2 and q["per_family"]["pit"]["needless_stops"] == 0
    p = o["probing"]
    assert p["safe_pct"] == pytest.approx(50.0) and p["needless_stop_pct"] == pytest.approx(50.0)
    assert p["probes_to_safe_mean"] == 0.0                    # the pit, stopped at once


def test_tree_and_fixed_are_graded_on_the_same_dems():
    data = _dataset()
    t = off.tree_offline(HandTree(), CFG, data)
    p = t["probing"]
    assert p["needing_probes"] == 2
    # the tree's probe reveals the pit's height (-0.8) at the 6th probe: STOP, safe; the step after 25: V
    assert p["safe_pct"] == pytest.approx(100.0) and p["probes_to_safe_mean"] == pytest.approx((6 + 25) / 2)
    # eq. 6.4 on the recorded states: the gap's STOP waits for a probe the annotator asks for (graded by V)
    np.testing.assert_array_equal(t["cat"], [M.OPTIMAL, M.OPTIMAL, M.OPTIMAL, M.SUBOPTIMAL, M.OPTIMAL])
    rnd = off.tree_offline(HandTree(), CFG, data, random_probe=True, seed=3, repeats=4)["probing"]
    assert rnd["needing_probes"] == 8 and rnd["safe_pct"] == pytest.approx(100.0)
    assert 1 <= rnd["probes_to_safe_mean"] <= 25
    for c, safe in ((0, 50.0), (2, 50.0), (3, 0.0)):          # I: step 0.0 ok; L: step 1.0; U: step -1
        f = off.fixed_offline(c, data, CFG)["probing"]
        assert f["needing_probes"] == 2 and f["safe_pct"] == pytest.approx(safe), c
        assert f["unsafe_drive_pct"] == pytest.approx(100.0 - safe) and f["probes_hist"] == []


def test_thesis_format_uses_the_same_grader():
    data = _dataset()
    data["may_stop"] = off.criterion(data, CFG)[0]
    pr = off.tree_probing_summary(HandTree(), CFG, data, seed=0, random_repeats=2)
    assert pr["needing_probes"] == 2 and pr["dems"] == 5
    assert pr["probes_mean_qex"] == pytest.approx(15.5) and pr["safe_pct_qex"] == pytest.approx(100.0)
    assert pr["safe_pct_random"] == pytest.approx(100.0)
    q = off.tree_quality(HandTree(), data)
    assert q["needless_stops"] == 0 and q["suboptimal_pct"] == pytest.approx(20.0)
    q, qn = HandTree().q_values(data["f"])
    q[2] = -1.0                                                # eq. 6.4 stops on flat known ground
    cat = off.tree_categorise(q, qn, data["labels"], 0.25, data["may_stop"])
    assert cat[2] == M.NEEDLESS_STOP and cat[0] == M.OPTIMAL


def test_rl_probe_episode_ends_in_the_rules_decision():
    data = _dataset()
    obs = off.rl_probe_obs(data, S)
    full, hidden = off.probe_dems(data, S)
    assert np.isnan(hidden[:, A0:A1]).all() and not np.isnan(hidden[:, A1:]).any()
    assert (obs[:, K + A0 * C:K + A1 * C] == 0).all() and (obs[:, K + A1 * C:2 * K] == 1).all()
    probes, action = off.rl_probe_episodes(CautiousAgent(), None, obs[[0]], full.reshape(5, -1)[[0]], S,
                                          np.full(1, S.arm_depth))
    assert probes[0] == 6 and action[0] == STOP


def test_the_offline_stick_reaches_from_the_flippers_in_U_as_the_env_does():
    """The offline probe's reach below the DEM's reference grows by what U's flippers raise the body, as the
    env's stick does (tests/test_sensing.py): a hidden 0.3 m step down is found from U and from I."""
    from jaxtrav.config import CONFIG_NAMES, SimConfig
    from jaxtrav.sensing.observation import ANGLE_SCALE, ObsSpec
    sim = SimConfig()
    lay = ObsSpec.of(sim.sensing)
    obs = np.zeros((len(CONFIG_NAMES), lay.n_obs), np.float32)
    for i, c in enumerate(CONFIG_NAMES):
        k = sim.robot.configs[c]
        obs[i, -4:] = np.array([k.front_angle, k.front_angle, k.rear_angle, k.rear_angle]) / ANGLE_SCALE
    np.testing.assert_allclose(lay.flipper_angles(obs)[CONFIG_NAMES.index("U")],
                               obs[CONFIG_NAMES.index("U"), -4:] * ANGLE_SCALE)
    reach = off.stick_reach(obs, sim)
    i, u = CONFIG_NAMES.index("I"), CONFIG_NAMES.index("U")
    assert reach[i] == pytest.approx(sim.sensing.arm_depth, abs=0.01)
    assert reach[u] - reach[i] > 0.1
    # In U the DEM reads a 0.3 m step's floor 0.44 m below the body's reference; the stick still finds it.
    n = lay.n_dem
    true = np.zeros((len(obs), n))
    a0 = (sim.sensing.arm_first_line - 1) * sim.sensing.dem_cols
    true[:, a0] = -0.3 - (reach - sim.sensing.arm_depth)
    out = off.reveal_cell(off.hide_arm(obs.copy(), sim.sensing), true, np.zeros(len(obs), int), sim.sensing, reach)
    assert (out[:, 2 * n] == 0).all() and (out[:, n + a0] == 1).all()
