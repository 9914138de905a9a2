"""Closed-loop evaluation: the terrain suite, the tree baseline as a policy, episode statistics, the report."""
import dataclasses
import importlib.util
import json
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from jaxtrav.baseline.closed_loop import (
    closed_loop_sim,
    decide_actions,
    load_tree_baseline,
    tree_policy,
)
from jaxtrav.baseline.pipeline import TreeBaseline, TreeBaselineConfig
from jaxtrav.baseline.probe_mc import ProbeMDP
from jaxtrav.baseline.trees import Forest, Tree
from jaxtrav.config import SimConfig, to_dict
from jaxtrav.env.traverse import FIRST_PROBE, STOP
from jaxtrav.eval.rollout import Rollouts, fixed_config_policy
from jaxtrav.eval.suite import evaluate_policy, format_table, suite_bank
from jaxtrav.sensing import dem as dem_lib
from jaxtrav.terrain import RANGES, TerrainFileError, generate, save_npz

I, V, L, U = range(4)
MDP = ProbeMDP()
NAN_INFO_11 = 11          # F_H Model 4: 1.0 when DEM line 11 is too unknown to average


def leaf(v: float) -> Forest:
    """A forest of one single-leaf tree: predicts v everywhere."""
    return Forest([Tree(np.array([-1], np.int32), np.zeros(1), np.array([-1], np.int32),
                        np.array([-1], np.int32), np.array([float(v)]))])


def stump(feature: int, threshold: float, low: float, high: float) -> Forest:
    """x[feature] <= threshold -> low, > threshold -> high, NaN -> their mean (both leaves)."""
    return Forest([Tree(np.array([feature, -1, -1], np.int32), np.array([threshold, 0.0, 0.0]),
                        np.array([1, -1, -1], np.int32), np.array([2, -1, -1], np.int32),
                        np.array([0.0, low, high]))])


def model(q=(0.2, 0.9, 0.1, 0.3), nan=None, qex=None) -> TreeBaseline:
    return TreeBaseline("model4", [leaf(v) for v in q], nan if nan is not None else leaf(-0.5),
                        np.zeros((MDP.n_states, MDP.n_actions)) if qex is None else qex, 0.25)


def arm(cells=()) -> np.ndarray:
    """bool [1, 25]: True at the given arm cells."""
    m = np.zeros((1, MDP.n_actions), bool)
    m[0, list(cells)] = True
    return m


NONE, U0 = arm(), np.full((1, 25), 0.5)


# ------------------------------------------------------------------------------------------ the suite

def test_suite_bank_uses_the_held_out_ranges_of_every_family(tmp_path):
    sim = SimConfig()
    bank = suite_bank(sim, "test", per_family=2, seed=3)
    fams = tuple(sim.terrain.families) + tuple(sim.terrain.test_families)
    assert bank.families == fams and len(bank) == 2 * len(fams)
    np.testing.assert_array_equal(np.bincount(bank.family_id), [2] * len(bank.families))
    step = bank.heights[bank.family_id == bank.families.index("step_up")].max((1, 2))
    lo, hi = RANGES["step_up"]["test"]["height"]
    assert np.all((step >= lo) & (step <= hi))
    train = suite_bank(sim, "train", per_family=2, seed=3)
    assert train.heights[train.family_id == train.families.index("step_up")].max() < lo
    again = suite_bank(sim, "test", per_family=2, seed=3)
    np.testing.assert_array_equal(again.heights, bank.heights)
    assert not np.array_equal(suite_bank(sim, "test", per_family=2, seed=4).heights, bank.heights)
    val = suite_bank(sim, "val", per_family=2, seed=3)
    assert val.families == tuple(sim.terrain.families) + tuple(sim.terrain.val_families)
    assert not np.array_equal(val.heights, train.heights)            # other terrains of the same ranges
    assert val.heights[val.family_id == val.families.index("step_up")].max() < lo
    with pytest.raises(ValueError, match="unknown suite"):
        suite_bank(sim, "holdout")

    path = tmp_path / "ditch.npz"
    save_npz(path, generate(sim.terrain, "step_down", "test", 0), sim.terrain.cell_size, sim.terrain.width)
    both = suite_bank(sim, "test", per_family=1, seed=3, files=[path])
    assert both.families[-1] == "file:ditch" and len(both) == len(fams) + 1
    assert both.family_id[-1] == len(both.families) - 1
    only = suite_bank(sim, "test", per_family=0, files=[path])
    assert only.families == ("file:ditch",) and len(only) == 1
    bad = tmp_path / "bad.npz"
    np.savez(bad, heights=np.zeros((4, 4)))
    with pytest.raises(TerrainFileError, match="cell_size"):
        suite_bank(sim, "test", per_family=1, files=[bad])


# ------------------------------------------------------------------------------------------ eq. 6.4 + Q_EX

def test_nan_forest_gates_probing_and_q_picks_the_configuration():
    m = model(nan=stump(0, 0.5, -0.5, 1.0))
    x = np.array([[0.0], [1.0], [np.nan]])          # NaN forest: -0.5, 1.0, and 0.25 (both leaves) >= eps
    unknown = np.repeat(arm([3, 7]), 3, 0)
    act = decide_actions(m, MDP, x, unknown, np.zeros_like(unknown), np.full((3, 25), 0.5))
    assert act[0] == V                              # informed, argmax Q = V
    assert act[1] >= FIRST_PROBE and act[2] >= FIRST_PROBE
    assert act[1] - FIRST_PROBE in (3, 7)           # only unknown cells are probed


def test_stop_when_no_configuration_is_good_or_nothing_is_left_to_probe():
    x = np.zeros((1, 20))
    for q in ((-1.0, 0.0, -0.5, 0.0), (0.0, 0.0, 0.0, 0.0)):    # q_best <= 0: stop, probing would not help
        assert decide_actions(model(q=q), MDP, x, arm([4]), NONE, U0)[0] == STOP
    always_probe = model(nan=leaf(1.0))
    assert decide_actions(always_probe, MDP, x, NONE, NONE, U0)[0] == STOP       # nothing unknown
    # A failed probe leaves its cell unknown; it is not probed again.
    assert decide_actions(always_probe, MDP, x, arm([4]), arm([4]), U0)[0] == STOP
    assert decide_actions(always_probe, MDP, x, arm([4, 9]), arm([4]), U0)[0] == FIRST_PROBE + 9


def test_q_ex_picks_its_best_unknown_cell_in_the_line_count_state():
    qex = np.zeros((MDP.n_states, MDP.n_actions))
    unknown = arm([0, 1, 12, 13])                   # lines 11: 3 known, 12: 5, 13: 3, 14: 5, 15: 5
    s = int(MDP.state_index(~unknown.reshape(1, 5, 5))[0])
    assert s == 3 + 5 * 6 + 3 * 36 + 5 * 216 + 5 * 1296
    qex[s, 13], qex[s, 1], qex[s, 20] = 2.0, 1.0, 9.0   # cell 20 is known: never chosen
    m = model(nan=leaf(1.0), qex=qex)
    x = np.zeros((1, 20))
    assert decide_actions(m, MDP, x, unknown, NONE, U0)[0] == FIRST_PROBE + 13
    qex[s, 1] = 3.0
    assert decide_actions(m, MDP, x, unknown, NONE, U0)[0] == FIRST_PROBE + 1
    # A failed cell counts as probed in the state, as a probed cell does in the probe MDP.
    s2 = int(MDP.state_index(~arm([0, 12, 13]).reshape(1, 5, 5))[0])
    qex[s2, 0] = 5.0
    assert decide_actions(m, MDP, x, unknown, arm([1]), U0)[0] == FIRST_PROBE + 0
    # Random probing: uniform over the cells still to probe, from the given scores.
    u = np.random.default_rng(0).random((200, 25))
    r = decide_actions(m, MDP, np.zeros((200, 20)), np.repeat(unknown, 200, 0), np.zeros((200, 25), bool), u, True)
    assert set(np.unique(r - FIRST_PROBE)) == {0, 1, 12, 13}


def test_tree_policy_needs_a_q_ex_table_of_the_env_arm(native_env):
    m = dataclasses.replace(model(), qex=None)
    with pytest.raises(ValueError, match="Q_EX"):
        tree_policy(native_env.env, m)
    tree_policy(native_env.env, m, random_probe=True)
    with pytest.raises(ValueError, match="arm lines"):
        tree_policy(native_env.env, model(), ProbeMDP(arm_first_line=12, arm_last_line=16))


# ------------------------------------------------------------------------------------------ in the env

def _wipe(env, sim, cells):
    """Single-env SimState with DEM cells (line, col) (0-based) made unknown in memory."""
    s = env.cfg.sensing
    xr, yr = dem_lib.dem_cell_centres(s)
    _, _, yaw = dem_lib.quat_to_rpy(sim.qpos[3:7])
    lines, cols = (jnp.array(v, jnp.int32) for v in zip(*cells))
    x, y = dem_lib.to_world(sim.qpos[:2], yaw, xr[lines, cols], yr[lines, cols])
    ix, iy, _ = dem_lib.memory_index(env.cfg.terrain, s, x, y)
    mem = dataclasses.replace(sim.memory, count=sim.memory.count.at[ix, iy].set(0),
                              height=sim.memory.height.at[ix, iy].set(jnp.nan))
    return dataclasses.replace(sim, memory=mem)


def _slot(tree, b):
    return jax.tree.map(lambda a: a[b], tree)


def _cells(k):
    line, col = dem_lib.probe_cell_index(SimConfig().sensing, k)
    return int(line), int(col)


def test_tree_policy_probes_the_env_cells_the_nan_forest_asks_for(native_env):
    env = native_env.env
    flat = env.bank.families.index("flat")
    st = native_env.vreset(jax.random.split(jax.random.PRNGKey(0), 3), jnp.full(3, flat, jnp.int32),
                           jnp.full(3, I, jnp.int32))
    # Stand every slot on the memory grid (x on a cell centre, heading +x) so each DEM cell is one memory cell.
    qpos = st.pipeline_state.qpos.at[:, 0].set(1.0).at[:, 1].set(0.0).at[:, 3:7].set(jnp.array([1.0, 0, 0, 0]))
    sims = dataclasses.replace(st.pipeline_state, qpos=qpos)
    wiped = [[_cells(k) for k in range(5)], [_cells(13)], None]      # line 11 / one cell of line 13 / none
    slots = [_slot(sims, b) for b in range(3)]
    sims = jax.tree.map(lambda *xs: jnp.stack(xs), *[_wipe(env, sl, w) if w else sl for sl, w in zip(slots, wiped)])
    st = st.replace(pipeline_state=sims, obs=jax.jit(jax.vmap(env.observe))(sims))
    h = np.asarray(jax.jit(jax.vmap(env.dem))(sims)[0])[:, 10:15].reshape(3, -1)
    assert [list(np.flatnonzero(np.isnan(r))) for r in h] == [[0, 1, 2, 3, 4], [13], []]

    qex = np.zeros((MDP.n_states, MDP.n_actions))
    qex[0 + 5 * 6 + 5 * 36 + 5 * 216 + 5 * 1296, 3] = 1.0          # line 11 empty, the rest known: cell 3
    # The NaN forest reads Model 4's NAN_INFO_11 computed in the env from F: it fires on slot 0 only.
    gated = tree_policy(env, model(nan=stump(NAN_INFO_11, 0.5, -0.5, 1.0), qex=qex))
    act = np.asarray(jax.jit(gated)(st.obs, st, jax.random.PRNGKey(1)))
    np.testing.assert_array_equal(act, [FIRST_PROBE + 3, V, V])
    always = tree_policy(env, model(nan=leaf(1.0)))
    act = np.asarray(jax.jit(always)(st.obs, st, jax.random.PRNGKey(1)))
    assert act[1] == FIRST_PROBE + 13 and act[2] == STOP and 0 <= act[0] - FIRST_PROBE < 5
    # The env's PROBE(13) touches exactly the cell the policy found unknown (same numbering).
    sim1 = _slot(sims, 1)
    mem, reached = dem_lib.probe(env.cfg.terrain, env.cfg.sensing, sim1.memory, env.heights[flat], sim1.qpos,
                                 13, jax.random.PRNGKey(2), clearance=env.clearance(sim1))
    h1 = np.asarray(env.dem(dataclasses.replace(sim1, memory=mem))[0])
    assert bool(reached) and not np.isnan(h1[10:15]).any()


def test_finished_episodes_pay_no_physics_and_change_nothing(native_env):
    """An evaluation steps only the slots whose episode is still running, with the same results as stepping
    every slot to the end."""
    env = native_env.env
    b = len(env.bank)
    policy = fixed_config_policy(jnp.full(b, I, jnp.int32))   # pit episodes end early, flat ones at the goal
    stepped = []
    host = env.physics._host_advance

    def counting(*args, **kw):
        stepped.append(int(np.asarray(args[5], bool).sum()))   # args[5]: the active mask
        return host(*args, **kw)
    env.physics._host_advance = counting
    try:
        key = jax.random.PRNGKey(4)
        fast = evaluate_policy(env, policy, key, start_configs=I, rollouts=Rollouts(env))
        n_fast = sum(stepped)
        stepped.clear()
        full = evaluate_policy(env, policy, key, start_configs=I, rollouts=Rollouts(env, skip_finished=False))
        n_full = sum(stepped)
    finally:
        del env.physics._host_advance
    assert fast == full
    assert n_full == b * env.cfg.env.max_decisions
    assert n_fast == sum(fast["episode_outcomes"]["steps"]) < n_full


def test_evaluate_policy_on_known_outcomes(native_env):
    env = native_env.env                    # one train terrain per family
    fams = env.bank.families
    b = len(env.bank)
    always_i = fixed_config_policy(jnp.full(b, I, jnp.int32))
    key = jax.random.PRNGKey(4)
    rollouts = Rollouts(env)
    r = evaluate_policy(env, always_i, key, start_configs=I, rollouts=rollouts)
    json.dumps(r)
    o, pf = r["overall"], r["per_family"]
    assert set(pf) == set(fams) and o["episodes"] == b and o["diverged"] == 0
    assert pf["flat"]["success_rate"] == 1.0 and pf["flat"]["unsafe_moves"] == 0
    assert pf["pit"]["success_rate"] == 0.0 and pf["pit"]["flipovers"] + pf["pit"]["falls"] >= 1
    assert pf["foil_pit"]["success_rate"] == 0.0 and pf["foil_pit"]["unsafe_moves"] > 0
    assert o["probes_per_episode"] == 0.0 and o["switches_per_episode"] == 0.0
    assert o["unsafe_moves"] >= pf["foil_pit"]["unsafe_moves"]
    assert evaluate_policy(env, always_i, key, start_configs=I, rollouts=rollouts) == r   # deterministic in the key

    # A tree baseline that never finds a good configuration stands still: success only where stopping is right.
    stop = tree_policy(env, model(q=(-1.0, -1.0, -1.0, -1.0)))
    s = evaluate_policy(env, stop, key)
    for fam, st in s["per_family"].items():
        assert st["success_rate"] == (1.0 if fam in ("pit", "foil_pit") else 0.0), fam
        assert st["steps_mean"] == env.cfg.env.max_decisions and abs(st["progress_m_mean"]) < 0.05
    assert s["overall"]["unsafe_moves"] == 0 and s["overall"]["probes_per_episode"] == 0.0

    table = format_table({"always_I": r, "stop": s, "partial": {"overall": o, "per_family": {"flat": pf["flat"]}}})
    for name in ("always_I", "stop", "partial", "overall success", "unsafe", "probes", *fams):
        assert name in table
    row = next(line for line in table.splitlines() if line.startswith("| pit success"))
    assert row.split("|")[2:5] == [" 0 [0, 0] ", " 100 [100, 100] ", " - "]     # success % [95 % interval]
    assert r["episode_outcomes"]["family"] == [fams[t] for t in env.bank.family_id]   # every episode saved
    assert r["episode_outcomes"]["outcome"][fams.index("flat")] == "goal"
    assert s["overall"]["needless_stops"] == sum(1 for f in fams if f not in ("pit", "foil_pit"))


# ------------------------------------------------------------------------------------------ loading, CLI

def test_load_tree_baseline_round_trips_and_names_what_is_missing(tmp_path):
    m = model(nan=stump(3, 0.1, -0.5, 1.0))
    with pytest.raises(FileNotFoundError, match=str(tmp_path / "run")):
        load_tree_baseline(tmp_path / "run")
    (tmp_path / "run").mkdir()
    (tmp_path / "run" / "config.json").write_text(json.dumps(to_dict(TreeBaselineConfig())))
    with pytest.raises(FileNotFoundError, match="trees_model4.npz"):
        load_tree_baseline(tmp_path / "run")
    np.savez(tmp_path / "run" / "trees_model4.npz", **m.to_arrays())
    got, cfg = load_tree_baseline(tmp_path / "run")
    x = np.array([[0.0] * 20, [1.0] * 20, [np.nan] * 20])
    np.testing.assert_array_equal(got.nan_forest.predict(x), m.nan_forest.predict(x))
    assert got.qex.shape == (MDP.n_states, MDP.n_actions) and got.eps == 0.25
    # Saved reward scales that today's validation rejects do not stop an evaluation (no statistic uses them).
    old = dataclasses.replace(cfg.sim, env=dataclasses.replace(
        cfg.sim.env, reward=dataclasses.replace(cfg.sim.env.reward, progress=10.0, terminal=10.0)))
    ev = closed_loop_sim(old)
    ev.validate()
    assert ev.physics == old.physics and ev.env.max_decisions == old.env.max_decisions


def test_eval_cli_missing_checkpoint_exits_2_naming_the_path(tmp_path, capsys):
    spec = importlib.util.spec_from_file_location("eval_cli", Path(__file__).parent.parent / "eval.py")
    eval_cli = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(eval_cli)
    missing = tmp_path / "no_such_run"
    for extra in ([], ["--offline"]):
        assert eval_cli.main(["--baseline", "tree", "--checkpoint", str(missing), *extra]) == 2
        assert str(missing) in capsys.readouterr().err
