"""The learned policy's rule (eq. 6.4 with the gate), the probe masking, exploration, the TD targets and
the agent's config; that a tiny training run really learns is ``test_training.py``."""
import dataclasses

import jax
import jax.numpy as jnp
import numpy as np
import optax
import pytest

from jaxtrav.agents import dqn
from jaxtrav.agents.qat import Agent, decide, masked_argmax, no_probe_value
from jaxtrav.config import ConfigError, SimConfig, from_dict
from jaxtrav.env.traverse import FIRST_PROBE, N_CONFIGS, STOP
from jaxtrav.sensing.observation import ObsSpec

SENS = SimConfig().sensing
LAY = ObsSpec.of(SENS)
N_OBS = LAY.n_obs
NO_FAST = ("agent.shield_fast=false", "agent.shield_fast_columns=shield")   # tiny acts with the default's fast window


def test_rule_drives_best_configuration_when_gate_low():
    q = jnp.array([[0.1, 0.5, 0.3, -1.0]])
    mask = jnp.ones((1, 25), bool)
    assert int(decide(q, jnp.array([0.2]), jnp.zeros((1, 25)), mask, 0.25)[0]) == 1   # V, gate < eps


def test_rule_probes_at_or_above_eps_with_the_best_probeable_cell():
    q = jnp.array([[0.1, 0.5, 0.3, -1.0]])
    cells = jnp.arange(25.0)[None]                      # cell 24 is the best ...
    mask = jnp.ones((1, 25), bool).at[0, 24].set(False)  # ... but not probeable: 23 then
    a = decide(q, jnp.array([0.25]), cells, mask, 0.25)  # exactly eps: probe (thesis: "at or above")
    assert int(a[0]) == FIRST_PROBE + 23


def test_rule_gate_cannot_hold_the_robot_when_nothing_is_probeable():
    q = jnp.array([[0.1, 0.5, 0.3, -1.0]])
    a = decide(q, jnp.array([3.0]), jnp.zeros((1, 25)), jnp.zeros((1, 25), bool), 0.25)
    assert int(a[0]) == 1          # nothing to probe: the gate cannot block and the rule drives on V
    q_neg = -jnp.ones((1, 4))
    assert int(decide(q_neg, jnp.array([3.0]), jnp.zeros((1, 25)), jnp.zeros((1, 25), bool), 0.25)[0]) == STOP


def test_rule_stops_when_no_configuration_is_worth_driving():
    q = jnp.array([[-0.1, -0.5, 0.0, -1.0]])                 # eq. 6.4 needs Q(c*) > 0
    assert int(decide(q, jnp.array([-1.0]), jnp.zeros((1, 25)), jnp.ones((1, 25), bool), 0.25)[0]) == STOP
    assert float(no_probe_value(q)[0]) == 0.0                 # standing still is worth 0
    assert float(no_probe_value(jnp.array([[0.2, 0.7, 0.1, 0.0]]))[0]) == pytest.approx(0.7)


def _obs(known_arm=(), failed_arm=()):
    o = np.zeros(N_OBS, np.float32)
    for k in known_arm:
        o[LAY.n_dem + LAY.arm_first + k] = 1.0
    for k in failed_arm:
        o[2 * LAY.n_dem + k] = 1.0
    return jnp.asarray(o)


def test_the_hazard_veto_stops_drives_only_at_sensed_hazards():
    """A failed probe or a known arm cell deeper than the drop turns a drive into STOP; a shallow known cell
    or unknown ground (height 0 in the obs: the veto must not read it as flat) lets it pass; probes and STOP
    always pass; without veto_drop the agent's policy is the rule alone."""
    from jaxtrav.agents.qat import veto_drives
    agent = Agent.make(SENS)
    deep = np.array(_obs(known_arm=(12,)))
    deep[LAY.arm_first + 12] = -0.5                           # a known cell 0.5 m below the tracks
    shallow = deep.copy()
    shallow[LAY.arm_first + 12] = -0.3
    blind = np.array(_obs())                                  # every arm cell unknown
    blind[LAY.arm_first + 12] = -0.9                          # a stale height behind the mask is not read
    obs = jnp.asarray(np.stack([deep, shallow, blind, np.asarray(_obs(failed_arm=(4,)))]))
    hazard = agent.hazard(obs, 0.45)
    np.testing.assert_array_equal(np.asarray(hazard), [True, False, False, True])
    for a in (0, 3):
        np.testing.assert_array_equal(np.asarray(veto_drives(jnp.full(4, a), hazard)), [STOP, a, a, STOP])
    for a in (STOP, FIRST_PROBE + 2):
        np.testing.assert_array_equal(np.asarray(veto_drives(jnp.full(4, a), hazard)), [a] * 4)
    params = agent.init(jax.random.PRNGKey(0), N_OBS)
    vetoed = dataclasses.replace(agent, veto_drop=0.45)
    free, held = agent.policy()(params, obs, None, None), vetoed.policy()(params, obs, None, None)
    np.testing.assert_array_equal(np.asarray(held), np.asarray(veto_drives(free, hazard)))


def with_cell(line: int, h: float, known: bool = True) -> np.ndarray:
    """An obs [N_OBS] of flat ground, every DEM cell known, but the cell of DEM line ``line`` (1-based), column 3
    at height ``h`` (m), known or not."""
    cell = (line - 1) * LAY.cols + 2
    o = np.zeros(N_OBS, np.float32)
    o[LAY.n_dem:2 * LAY.n_dem] = 1.0
    o[cell] = h
    o[LAY.n_dem + cell] = float(known)
    return o


def test_the_v_veto_takes_v_out_of_the_choice_only_over_a_known_deep_drop():
    """A known cell from under the body centre (DEM line 8) to the arm's last line (15) deeper than the drop
    takes V out of the rule's choice: the best other configuration drives, or STOP when none is worth it; a
    shallow known cell, a deep one behind the body centre or beyond the arm, and unknown ground (height 0
    in the obs, a stale height behind the mask) leave V; without v_veto_drop nothing changes."""
    from jaxtrav.agents.qat import without_v
    assert LAY.body_line == 8
    obs = jnp.asarray(np.stack([with_cell(9, -0.3), with_cell(15, -0.3), with_cell(12, -0.2), with_cell(7, -0.3),
                                with_cell(16, -0.3), with_cell(12, -0.9, known=False)]))
    deep = np.asarray(LAY.known_step_ahead(obs, 0.25))
    np.testing.assert_array_equal(deep, [True, True, False, False, False, False])
    np.testing.assert_array_equal(np.asarray(LAY.known_step_ahead(obs, None)), [False] * 6)
    q = jnp.tile(jnp.array([[0.1, 0.5, 0.3, -1.0]]), (6, 1))   # V best, L second
    agent = dataclasses.replace(Agent.make(SENS), v_veto_drop=0.25)
    np.testing.assert_array_equal(np.asarray(jnp.argmax(agent.choosable(q, obs), -1)), [2, 2, 1, 1, 1, 1])
    only_v = jnp.tile(jnp.array([[-0.1, 0.5, -0.3, -1.0]]), (6, 1))   # nothing but V is worth driving
    g, qc, m = jnp.full(6, -1.0), jnp.zeros((6, 25)), jnp.zeros((6, 25), bool)
    np.testing.assert_array_equal(np.asarray(agent.acting(only_v, g, qc, m, obs)), [STOP, STOP, 1, 1, 1, 1])
    np.testing.assert_array_equal(np.asarray(Agent.make(SENS).choosable(q, obs)), np.asarray(q))
    np.testing.assert_array_equal(np.asarray(without_v(q, jnp.asarray(deep))[:, 1]),
                                  [-np.inf, -np.inf, 0.5, 0.5, 0.5, 0.5])
    params = agent.init(jax.random.PRNGKey(0), N_OBS)           # the policy reads the same choice: V made
    last = sorted(k for k in params["qat"]["params"]["MLP_0"] if k.startswith("Dense"))[-1]   # the best drive
    bias = params["qat"]["params"]["MLP_0"][last]["bias"]
    params["qat"]["params"]["MLP_0"][last]["bias"] = bias.at[1].add(50.0).at[4].set(-50.0)    # gate far below eps
    np.testing.assert_array_equal(np.asarray(Agent.make(SENS).policy()(params, obs, None, None)), [1] * 6)
    acted = np.asarray(agent.policy()(params, obs, None, None))
    assert (acted[:2] != 1).all() and (acted[:2] < STOP).all() and (acted[2:] == 1).all()


def test_the_v_veto_rise_takes_v_out_before_a_known_high_cell_ahead():
    """With v_veto_rise, a known cell of lines 8-15 higher than the rise above the tracks takes V out as a deep
    one does; a lower cell, one beyond the arm, an unknown one and a deep one with only the rise set leave V;
    with both set either bound does."""
    obs = jnp.asarray(np.stack([with_cell(10, 0.15), with_cell(15, 0.12), with_cell(12, 0.05), with_cell(16, 0.3),
                                with_cell(12, 0.3, known=False), with_cell(12, -0.4)]))
    np.testing.assert_array_equal(np.asarray(LAY.known_step_ahead(obs, None, 0.1)),
                                  [True, True, False, False, False, False])
    np.testing.assert_array_equal(np.asarray(LAY.known_step_ahead(obs, 0.25, 0.1)),
                                  [True, True, False, False, False, True])
    q = jnp.tile(jnp.array([[0.1, 0.5, 0.3, -1.0]]), (6, 1))   # V best, L second
    agent = dataclasses.replace(Agent.make(SENS), v_veto_rise=0.1)
    np.testing.assert_array_equal(np.asarray(jnp.argmax(agent.choosable(q, obs), -1)), [2, 2, 1, 1, 1, 1])
    both = dataclasses.replace(agent, v_veto_drop=0.25)
    np.testing.assert_array_equal(np.asarray(jnp.argmax(both.choosable(q, obs), -1)), [2, 2, 1, 1, 1, 2])


def test_v_veto_config_names_its_key():
    from jaxtrav.agents.runner import RLConfig, make_agent
    from jaxtrav.config import load
    assert make_agent(load(RLConfig, "configs/tiny.yaml", ["agent.v_veto_drop=0.25"])).v_veto_drop == 0.25
    assert make_agent(load(RLConfig, "configs/tiny.yaml", ["agent.v_veto_drop=null"])).v_veto_drop is None
    tiny = make_agent(load(RLConfig, "configs/tiny.yaml"))                           # tiny acts as the default
    assert (tiny.v_veto_drop, tiny.v_veto_rise) == (0.08, 0.08)
    assert make_agent(load(RLConfig, "configs/tiny.yaml", ["agent.v_veto_rise=0.1"])).v_veto_rise == 0.1
    for key in ("agent.v_veto_drop", "agent.v_veto_rise"):
        for bad in ("1.5", "-0.1", "true"):
            with pytest.raises(ConfigError, match=key):
                load(RLConfig, "configs/tiny.yaml", [f"{key}={bad}"])


def stalled_obs(v_real: float, current: float, config: int, known: bool = True, track: int = 0) -> np.ndarray:
    """An obs [N_OBS] of flat ground with every DEM cell known (or one arm cell unknown), driving ``config``
    at the commanded 0.3 m/s, having moved at ``v_real`` m/s over the last decision with the left (``track``
    0) or right (1) main track's current at ``current`` (observation units)."""
    o = with_cell(12, 0.0, known=known)
    p = 2 * LAY.n_dem + LAY.n_arm
    o[p + 2], o[p + 3], o[p + 4 + track] = v_real, 0.3, current
    o[p + 10 + config] = 1.0
    return o


def test_the_stall_rule_leaves_out_only_the_configuration_stalled_on_sensed_ground():
    """Driving U (the best) at under a tenth of the commanded speed with a main track's current up and every
    arm cell known takes U out of the choice, so the second best (L) drives, and STOP where nothing else is
    worth it; moving, a low current, an unknown arm cell, or stalled in another configuration leave the choice
    as it was; without stall_speed nothing changes. The filter never adds a drive."""
    from jaxtrav.agents.qat import without_stalled
    obs = jnp.asarray(np.stack([stalled_obs(0.0, 0.05, 3), stalled_obs(0.2, 0.05, 3), stalled_obs(0.0, 0.01, 3),
                                stalled_obs(0.0, 0.05, 3, known=False), stalled_obs(0.0, 0.05, 2),
                                stalled_obs(0.0, 0.05, 3, track=1)]))
    np.testing.assert_array_equal(np.asarray(LAY.stalled(obs, 0.1, 0.02)), [True, False, False, False, True, True])
    q = jnp.tile(jnp.array([[0.1, -0.5, 0.3, 0.6]]), (6, 1))     # U best, L second
    agent = dataclasses.replace(Agent.make(SENS), stall_speed=0.1, stall_current=0.02)
    np.testing.assert_array_equal(np.asarray(jnp.argmax(agent.choosable(q, obs), -1)), [2, 3, 3, 3, 3, 2])
    np.testing.assert_array_equal(np.asarray(jnp.argmax(Agent.make(SENS).choosable(q, obs), -1)), [3] * 6)
    only_u = jnp.array([[-0.1, -0.5, -0.3, 0.6]])
    a = decide(agent.choosable(only_u, obs[:1]), jnp.array([-9.0]), jnp.zeros((1, 25)), jnp.zeros((1, 25), bool))
    assert int(a[0]) == STOP
    np.testing.assert_array_equal(np.asarray(without_stalled(q, jnp.zeros(6, bool), obs[:, -8:-4])), np.asarray(q))
    with pytest.raises(ValueError, match="stall_current"):
        dataclasses.replace(Agent.make(SENS), stall_speed=0.1)     # a stall rule without its current


def test_stall_config_names_its_key():
    from jaxtrav.agents.runner import RLConfig, make_agent
    from jaxtrav.config import STALL_CURRENT, STALL_SPEED, load
    from jaxtrav.sensing.observation import current_unit
    for default in ("configs/tiny.yaml", "configs/quick.yaml", "configs/full.yaml"):     # tiny acts as the default
        assert make_agent(load(RLConfig, default)).stall_speed == STALL_SPEED, default
    off = make_agent(load(RLConfig, "configs/tiny.yaml", ["agent.stall_speed=null", "agent.stall_escape=best",
                                                          "agent.stall_hold=null"]))
    assert off.stall_speed is None
    on = make_agent(load(RLConfig, "configs/tiny.yaml", ["agent.stall_speed=0.2", "agent.stall_current=3.0"]))
    cfg = load(RLConfig, "configs/tiny.yaml")
    assert on.stall_speed == 0.2 and on.stall_current == pytest.approx(3.0 / current_unit(cfg.sim))
    assert cfg.agent.stall_current == STALL_CURRENT
    for key, bad in (("agent.stall_speed", "0"), ("agent.stall_speed", "1.5"), ("agent.stall_speed", "true"),
                     ("agent.stall_current", "0"), ("agent.stall_current", "-1"), ("agent.stall_current", "null")):
        with pytest.raises(ConfigError, match=key):
            load(RLConfig, "configs/tiny.yaml", [f"{key}={bad}"])


def test_a_stall_drives_the_escape_configuration_unless_stalled_in_it():
    """With stall_escape U, a stall in L or I drives U (at the best choosable value, so the drive-or-stop
    decision is the one without it); a stall in U drives the best other configuration; no stall, or U out of
    the choosable configurations, leaves the choice to the values; where nothing choosable is worth driving it
    still stops."""
    from jaxtrav.agents.qat import stall_escape_to
    obs = jnp.asarray(np.stack([stalled_obs(0.0, 0.05, 2), stalled_obs(0.0, 0.05, 0), stalled_obs(0.0, 0.05, 3),
                                stalled_obs(0.2, 0.05, 2)]))
    q = jnp.tile(jnp.array([[0.3, 0.9, 0.6, 0.1]]), (4, 1))     # V best (left out), L, I, then U
    agent = dataclasses.replace(Agent.make(SENS), stall_speed=0.1, stall_current=0.02, acting_configs=(0, 2, 3),
                                stall_escape=3)
    g, qc, m = jnp.full(4, -9.0), jnp.zeros((4, 25)), jnp.zeros((4, 25), bool)
    np.testing.assert_array_equal(np.asarray(agent.acting(q, g, qc, m, obs)), [3, 3, 2, 2])
    chosen = agent.choosable(q, obs)
    np.testing.assert_allclose(np.asarray(jnp.max(chosen, -1)), [0.3, 0.6, 0.6, 0.6])   # the value without escape
    best = dataclasses.replace(agent, stall_escape=None)
    np.testing.assert_array_equal(np.asarray(best.acting(q, g, qc, m, obs)), [0, 2, 2, 2])
    deep = np.asarray(obs).copy()
    deep[:, (12 - 1) * LAY.cols + 2] = -0.3                    # a known drop ahead: the V veto takes V out
    v_esc = dataclasses.replace(agent, acting_configs=None, v_veto_drop=0.08, stall_escape=1)
    np.testing.assert_array_equal(np.asarray(v_esc.acting(q, g, qc, m, obs)), [1, 1, 1, 1])
    np.testing.assert_array_equal(np.asarray(v_esc.acting(q, g, qc, m, jnp.asarray(deep))), [0, 2, 2, 2])  # no escape
    worthless = jnp.tile(jnp.array([[-0.3, 0.9, -0.6, -0.1]]), (4, 1))
    np.testing.assert_array_equal(np.asarray(agent.acting(worthless, g, qc, m, obs)), [STOP, STOP, STOP, STOP])
    for bad in (dict(stall_escape=4), dict(acting_configs=(0, 2)), dict(stall_speed=None)):   # U left out; no rule
        with pytest.raises(ValueError, match="stall_escape"):
            dataclasses.replace(agent, **bad)


def test_stall_escape_config_names_its_key():
    from jaxtrav.agents.runner import RLConfig, make_agent
    from jaxtrav.agents.trained import RLRun, with_acting_flags
    from jaxtrav.config import load
    for default in ("configs/tiny.yaml", "configs/quick.yaml", "configs/full.yaml"):     # tiny acts as the default
        assert make_agent(load(RLConfig, default)).stall_escape == 3, default
    assert make_agent(load(RLConfig, "configs/tiny.yaml", ["agent.stall_escape=best", "agent.stall_hold=null"])
                      ).stall_escape is None
    cfg = load(RLConfig, "configs/tiny.yaml", ["agent.stall_escape=U"])
    assert make_agent(cfg).stall_escape == 3
    for bad in (["agent.stall_escape=X"], ["agent.stall_escape=V"],                 # V is not an acting configuration
                ["agent.stall_escape=U", "agent.stall_speed=null"], ["agent.stall_escape=null"]):
        with pytest.raises(ConfigError, match="agent.stall_escape"):
            load(RLConfig, "configs/tiny.yaml", bad)
    rl = RLRun(path=None, cfg=cfg, seeds=(0,), params={}, agent=make_agent(cfg), versions={}, step=0)
    assert with_acting_flags(rl, "run", "run", "run") is rl
    assert with_acting_flags(rl, None, None, "best").agent.stall_escape is None
    assert with_acting_flags(rl, None, None, "L").cfg.agent.stall_escape == "L"
    assert rl.with_stall(None).cfg.agent.stall_escape == "best"        # no stall rule, nowhere it drives
    with pytest.raises(ConfigError, match="agent.stall_escape"):
        with_acting_flags(rl.with_stall(None), None, None, "U")
    with pytest.raises(ValueError, match="--stall-escape"):
        with_acting_flags(rl, None, None, "X")
    with pytest.raises(ConfigError, match="agent.stall_escape"):
        with_acting_flags(rl, "I,L", None)                               # the run's escape U left out


def test_the_stall_hold_keeps_a_drive_in_the_escape_on_slow_known_ground():
    """stall_hold_to on hand-made values (escape U, hold 0.5 of a commanded 0.3 m/s): in U, every arm cell known
    and slower than 0.15 m/s, U alone keeps a value, the best of the choosable ones and U's own even where the
    stall rule put U at -inf (so a stop stays a stop only where U is not worth driving either); out of U, an arm
    cell unknown, at 0.15 m/s and over, or U out before the stall rule (a veto's), the values are unchanged."""
    from jaxtrav.agents.qat import stall_held, stall_hold_to
    inf = np.inf
    q = jnp.array([[0.3, -inf, 0.6, -inf],       # held: the stall rule left U out, L best
                   [0.3, -inf, 0.6, -inf],       # held: U's own value beats L's
                   [-0.1, -inf, -0.2, -inf],     # held: nothing choosable worth driving, U is
                   [-0.1, -inf, -0.2, -inf],     # held: U not worth driving either
                   [0.3, -inf, 0.6, 0.1],        # held, not stalled: U choosable, L best
                   [0.3, -inf, 0.6, 0.1],        # in L
                   [0.3, -inf, 0.6, 0.1],        # an arm cell unknown
                   [0.3, -inf, 0.6, 0.1],        # at half the commanded speed
                   [0.3, -inf, 0.6, 0.1],        # at the commanded speed
                   [0.3, -inf, 0.6, -inf]])      # U out before the stall rule
    own = jnp.array([[0.3, 0.9, 0.6, 0.1], [0.3, 0.9, 0.6, 0.8], [-0.1, 0.9, -0.2, 0.4], [-0.1, 0.9, -0.2, -0.3]]
                    + [[0.3, 0.9, 0.6, 0.1]] * 5 + [[0.3, 0.9, 0.6, -inf]])
    onehot = jnp.asarray(np.eye(4, dtype=np.float32)[[3, 3, 3, 3, 3, 2, 3, 3, 3, 3]])
    known = jnp.ones((10, LAY.n_arm), bool).at[6, 7].set(False)
    v_real = jnp.array([0.0, 0.0, 0.1, 0.0, 0.14, 0.0, 0.0, 0.15, 0.3, 0.0])
    v_cmd = jnp.full(10, 0.3)
    held = np.asarray(stall_hold_to(q, own, stall_held(own, onehot, known, v_real, v_cmd, 3, 0.5), 3))
    only_u = lambda v: [-inf, -inf, -inf, v]
    np.testing.assert_allclose(held[:5], [only_u(0.6), only_u(0.8), only_u(0.4), only_u(-0.1), only_u(0.6)],
                               rtol=1e-6)
    np.testing.assert_array_equal(held[5:], np.asarray(q)[5:])
    act = decide(jnp.asarray(held), jnp.full(10, -9.0), jnp.zeros((10, 25)), jnp.zeros((10, 25), bool))
    np.testing.assert_array_equal(np.asarray(act), [3, 3, 3, STOP, 3, 2, 2, 2, 2, 2])
    np.testing.assert_array_equal(np.asarray(stall_held(own, onehot, known, v_real, v_cmd, 3, 0.4)),
                                  [True] * 4 + [False] * 6)     # 0.14 m/s is not under 0.4 of 0.3 m/s
    np.testing.assert_array_equal(np.asarray(stall_hold_to(q, own, stall_held(own, onehot, known, v_real, v_cmd, 3,
                                                                              0.4), 3))[4],
                                  np.asarray(q)[4])        # 0.14 m/s is not under 0.4 of 0.3 m/s: unheld


def test_the_agent_holds_its_stall_escape():
    """Agent.choosable with stall_escape U and stall_hold 0.5 (commanded 0.3 m/s): stalled in U, or slow in U and
    not stalled, the rule drives U where without the hold it drives L (the best acting one), and drives U where the
    stall rule alone would stop; moving, with an arm cell unknown, or slow in L, as without the hold. A hold out of
    (0, 1], or without an escape or a stall rule, fails naming stall_hold."""
    obs = jnp.asarray(np.stack([stalled_obs(0.0, 0.05, 3), stalled_obs(0.1, 0.01, 3), stalled_obs(0.2, 0.05, 3),
                                stalled_obs(0.0, 0.05, 3, known=False), stalled_obs(0.1, 0.01, 2)]))
    q = jnp.tile(jnp.array([[0.3, 0.9, 0.6, 0.1]]), (5, 1))     # V best (left out), L, I, then U
    agent = dataclasses.replace(Agent.make(SENS), stall_speed=0.1, stall_current=0.02, acting_configs=(0, 2, 3),
                                stall_escape=3, stall_hold=0.5)
    unheld = dataclasses.replace(agent, stall_hold=None)
    g, qc, m = jnp.full(5, -9.0), jnp.zeros((5, 25)), jnp.zeros((5, 25), bool)
    np.testing.assert_array_equal(np.asarray(agent.acting(q, g, qc, m, obs)), [3, 3, 2, 2, 2])
    np.testing.assert_array_equal(np.asarray(unheld.acting(q, g, qc, m, obs)), [2, 2, 2, 2, 2])
    only_u = jnp.tile(jnp.array([[-0.3, 0.9, -0.6, 0.2]]), (5, 1))   # U alone worth driving
    np.testing.assert_array_equal(np.asarray(agent.acting(only_u, g, qc, m, obs))[:1], [3])
    np.testing.assert_array_equal(np.asarray(unheld.acting(only_u, g, qc, m, obs))[:1], [STOP])
    assert Agent.make(SENS, stall_speed=0.1, stall_current=0.02, stall_escape=3, stall_hold=0.5).stall_hold == 0.5
    for bad in (dict(stall_hold=0.0), dict(stall_hold=1.5), dict(stall_hold=True), dict(stall_hold="0.5"),
                dict(stall_escape=None), dict(stall_speed=None, stall_escape=None)):
        with pytest.raises(ValueError, match="stall_hold"):
            dataclasses.replace(agent, **bad)


def test_stall_hold_config_names_its_key():
    from jaxtrav.agents.runner import RLConfig, make_agent
    from jaxtrav.agents.trained import RLRun, with_acting_flags, with_stall_flag
    from jaxtrav.config import load
    for default in ("configs/tiny.yaml", "configs/quick.yaml", "configs/full.yaml"):     # tiny acts as the default
        assert make_agent(load(RLConfig, default)).stall_hold == 0.75, default
    assert make_agent(load(RLConfig, "configs/tiny.yaml", ["agent.stall_hold=null"])).stall_hold is None
    cfg = load(RLConfig, "configs/tiny.yaml", ["agent.stall_hold=0.25"])
    assert make_agent(cfg).stall_hold == 0.25 and make_agent(cfg).stall_escape == 3
    for bad in (["agent.stall_hold=0"], ["agent.stall_hold=1.5"], ["agent.stall_hold=true"], ["agent.stall_hold=x"],
                ["agent.stall_hold=0.5", "agent.stall_escape=best"],
                ["agent.stall_hold=0.5", "agent.stall_escape=best", "agent.stall_speed=null"]):
        with pytest.raises(ConfigError, match="agent.stall_hold"):
            load(RLConfig, "configs/tiny.yaml", bad)
    plain = load(RLConfig, "configs/tiny.yaml", ["agent.stall_hold=null"])
    rl = RLRun(path=None, cfg=plain, seeds=(0,), params={}, agent=make_agent(plain), versions={}, step=0)
    assert with_acting_flags(rl, "run", "run", "run") is rl                       # the positional flags alone
    assert with_acting_flags(rl, "run", "run", "run", stall_hold="run") is rl
    held = with_acting_flags(rl, None, None, stall_hold="0.5")
    assert held.agent.stall_hold == held.cfg.agent.stall_hold == 0.5
    assert with_acting_flags(held, None, None, stall_hold="off").agent.stall_hold is None
    assert with_acting_flags(held, None, None, "L").agent.stall_hold == 0.5            # the hold holds the new escape
    assert with_acting_flags(held, None, None, "best").cfg.agent.stall_hold is None    # no escape, nothing to hold
    assert with_stall_flag(held, "off").cfg.agent.stall_hold is None                   # nor without the stall rule
    with pytest.raises(ValueError, match="--stall-hold"):
        with_acting_flags(rl, None, None, stall_hold="half")
    for args in (dict(stall_hold="1.5"), dict(escape="best", stall_hold="0.5")):
        with pytest.raises(ConfigError, match="agent.stall_hold"):
            with_acting_flags(rl, None, None, **args)


def in_configuration(o: np.ndarray, angles) -> np.ndarray:
    """o [N_OBS] with the flipper encoders reading ``angles`` (rad, FLIPPERS order)."""
    from jaxtrav.sensing.observation import ANGLE_SCALE
    o = o.copy()
    p = 2 * LAY.n_dem + LAY.n_arm
    o[p + 14:p + 18] = np.asarray(angles, np.float32) / ANGLE_SCALE
    return o


U_ANGLES, I_ANGLES = (0.6, 0.6, -0.6, -0.6), (0.0, 0.0, 0.0, 0.0)   # the configurations' flipper set points


def contact_agent(**kw) -> Agent:
    from jaxtrav.agents.runner import lowest_contact
    return dataclasses.replace(Agent.make(SENS), contact=lowest_contact(SimConfig()), **kw)


def test_the_lowest_contact_is_the_flippers_in_u_and_the_tracks_otherwise():
    """LowestContact.depth is RobotLayout.clearance plus track_bottom (how far the lowest contact lies below the
    tracks' plane) at any flipper angles, 0.139 m in U and within 5 mm of 0 in I, V and L."""
    from jaxtrav.agents.runner import lowest_contact
    from jaxtrav.robot.mjcf import RobotLayout, build_mjcf
    sim = SimConfig()
    layout = build_mjcf(sim.robot, sim.physics, sim.terrain)[1]
    angles = np.random.default_rng(0).uniform(-3.0, 3.0, (256, 4))
    np.testing.assert_allclose(np.asarray(lowest_contact(sim).depth(angles)),
                               np.asarray(layout.clearance(sim.robot, angles)) + RobotLayout.track_bottom(sim.robot),
                               atol=1e-6)
    from jaxtrav.config import RobotConfig
    configs = RobotConfig().configs
    depth = {c: float(lowest_contact(sim).depth(np.array([f.front_angle, f.front_angle, f.rear_angle, f.rear_angle])))
             for c, f in configs.items()}
    assert depth["U"] == pytest.approx(0.139, abs=0.002)
    assert all(0.0 <= depth[c] < 0.005 for c in ("I", "V", "L")), depth


def test_the_vetoes_read_heights_from_the_lowest_contact_with_veto_reference_contact():
    """In U the flippers stand 0.139 m below the tracks' plane: a known arm cell 0.50 m below the tracks is a
    0.36 m drop from where the robot stands, a hazard at 0.45 m from the tracks but not from the contact; in I
    (lift 4 mm) it is one either way. The V veto reads the same lift: in U the ground it stands on reads 0.139 m
    below the tracks (a drop for the tracks' plane, level from the contact) and a cell 0.10 m below them a rise of
    0.04 m from the contact."""
    tracks, contact = Agent.make(SENS), contact_agent()
    stand_u = float(contact.contact.depth(np.asarray(U_ANGLES)))

    def standing_in_u(o):      # the ground the robot stands on lies stand_u below the tracks' plane in U
        o = o.copy()
        cell = (12 - 1) * LAY.cols + 2
        ground = np.arange(LAY.n_dem) != cell
        o[:LAY.n_dem][ground] -= stand_u
        return in_configuration(o, U_ANGLES)

    obs = jnp.asarray(np.stack([standing_in_u(with_cell(12, -0.50)), in_configuration(with_cell(12, -0.50), I_ANGLES),
                                standing_in_u(with_cell(12, -0.10)), in_configuration(with_cell(12, -0.10), I_ANGLES)]))
    np.testing.assert_allclose(np.asarray(contact.lift(obs)), [0.139, 0.004, 0.139, 0.004], atol=0.002)
    np.testing.assert_array_equal(np.asarray(tracks.lift(obs)), [0.0] * 4)
    np.testing.assert_array_equal(np.asarray(tracks.hazard(obs, 0.45)), [True, True, False, False])
    np.testing.assert_array_equal(np.asarray(contact.hazard(obs, 0.45)), [False, True, False, False])
    q = jnp.tile(jnp.array([[0.1, 0.5, 0.3, -1.0]]), (4, 1))    # V best, L second
    v_tracks = dataclasses.replace(tracks, v_veto_drop=0.08, v_veto_rise=0.08)
    v_contact = dataclasses.replace(contact, v_veto_drop=0.08, v_veto_rise=0.08)
    np.testing.assert_array_equal(np.asarray(jnp.argmax(v_tracks.choosable(q, obs), -1)), [2, 2, 2, 2])
    np.testing.assert_array_equal(np.asarray(jnp.argmax(v_contact.choosable(q, obs), -1)), [2, 2, 1, 2])
    g, qc, m = jnp.full(4, -1.0), jnp.zeros((4, 25)), jnp.zeros((4, 25), bool)
    vetoed = dataclasses.replace(contact, veto_drop=0.45)
    np.testing.assert_array_equal(np.asarray(vetoed.acting(q, g, qc, m, obs)), [1, STOP, 1, 1])


def test_the_acting_configurations_leave_the_others_out_of_the_choice():
    """With acting_configs (I, L, U) the rule never drives V: the best of the others drives, STOP where none
    is worth it; probes pass; without it nothing changes."""
    from jaxtrav.agents.qat import only_configs
    obs = jnp.asarray(np.stack([with_cell(12, 0.0)] * 3))
    q = jnp.array([[0.1, 0.5, 0.3, -1.0], [-0.1, 0.5, -0.3, -1.0], [0.1, 0.5, 0.3, -1.0]])
    g, qc, m = jnp.array([-1.0, -1.0, 1.0]), jnp.zeros((3, 25)), jnp.ones((3, 25), bool)
    agent = dataclasses.replace(Agent.make(SENS), acting_configs=(0, 2, 3))
    np.testing.assert_array_equal(np.asarray(agent.acting(q, g, qc, m, obs)), [2, STOP, FIRST_PROBE])
    np.testing.assert_array_equal(np.asarray(Agent.make(SENS).acting(q, g, qc, m, obs)), [1, 1, FIRST_PROBE])
    np.testing.assert_array_equal(np.asarray(only_configs(q, (1,))[0]), [-np.inf, 0.5, -np.inf, -np.inf])


def test_acting_config_keys_name_their_key():
    from jaxtrav.agents.runner import RLConfig, make_agent
    from jaxtrav.config import load
    for default in ("configs/tiny.yaml", "configs/quick.yaml", "configs/full.yaml"):     # tiny acts as the default
        agent = make_agent(load(RLConfig, default))
        assert agent.acting_configs == (0, 2, 3) and agent.contact is not None, default
    everything = make_agent(load(RLConfig, "configs/tiny.yaml", ["agent.acting_configs=[I,V,L,U]",
                                                                "agent.veto_reference=tracks"]))
    assert everything.acting_configs is None and everything.contact is None
    some = make_agent(load(RLConfig, "configs/tiny.yaml", ["agent.acting_configs=[U,I]", "agent.veto_reference=contact"]))
    assert some.acting_configs == (0, 3) and some.contact is not None
    for key, bad in (("agent.acting_configs", "[]"), ("agent.acting_configs", "[I,I]"), ("agent.acting_configs", "[X]"),
                     ("agent.acting_configs", "I"), ("agent.veto_reference", "ground")):
        with pytest.raises(ConfigError, match=key):
            load(RLConfig, "configs/tiny.yaml", [f"{key}={bad}"])


def test_the_acting_flags_set_the_rule_of_a_trained_run():
    """--acting-configs and --veto-reference (eval.py, the studies) over a run's own: run keeps it, all and
    names set it, bad values name their flag."""
    from jaxtrav.agents.runner import RLConfig, make_agent
    from jaxtrav.agents.trained import RLRun, with_acting_flags
    from jaxtrav.config import load
    cfg = load(RLConfig, "configs/tiny.yaml", ["agent.acting_configs=[I,V,L,U]", "agent.veto_reference=tracks"])
    rl = RLRun(path=None, cfg=cfg, seeds=(0,), params={}, agent=make_agent(cfg), versions={}, step=0)
    assert with_acting_flags(rl, "run", "run") is rl
    new = with_acting_flags(rl, "I,L,U", "contact")
    assert new.agent.acting_configs == (0, 2, 3) and new.agent.contact is not None
    assert new.cfg.agent.acting_configs == ("I", "L", "U") and new.cfg.agent.veto_reference == "contact"
    assert with_acting_flags(new, "all", "tracks").agent.acting_configs is None
    with pytest.raises(ValueError, match="--acting-configs"):
        with_acting_flags(rl, "I,X", None)
    with pytest.raises(ValueError, match="--veto-reference"):
        with_acting_flags(rl, None, "ground")


def test_probe_mask_excludes_known_and_failed_cells():
    m = np.asarray(LAY.probe_mask(_obs(known_arm=(0, 1, 7), failed_arm=(3, 7))))
    expect = np.ones(25, bool)
    expect[[0, 1, 3, 7]] = False
    np.testing.assert_array_equal(m, expect)


def test_probe_mask_matches_the_env_after_a_probe(native_env):
    """The layout reads the env's own observation: a probed cell stops being probeable."""
    env = native_env.env
    foil = list(env.bank.families).index("foil_flat")
    tid = int(np.nonzero(np.asarray(env.bank.family_id) == foil)[0][0])
    st = native_env.reset(jax.random.PRNGKey(3), tid, 0)
    # Drive towards the foil until some arm cell is unknown.
    for _ in range(12):
        if bool(jnp.any(LAY.probe_mask(st.obs))):
            break
        st = native_env.step(st, jnp.int32(0))
    mask = np.asarray(LAY.probe_mask(st.obs))
    assert mask.any(), "no unknown arm cell in front of the foil"
    _, n, failed = env.dem(st.pipeline_state)
    arm = slice(SENS.arm_first_line - 1, SENS.arm_last_line)
    np.testing.assert_array_equal(mask, (np.asarray(n[arm]) == 0).reshape(-1) & ~np.asarray(failed[arm]).reshape(-1))
    k = int(np.argmax(mask))
    st2 = native_env.step(st, jnp.int32(FIRST_PROBE + k))
    assert not bool(LAY.probe_mask(st2.obs)[k])


def test_behaviour_policy_explores_only_valid_actions():
    agent = Agent.make(SENS)
    params = agent.init(jax.random.PRNGKey(0), N_OBS)
    obs = jnp.stack([_obs(known_arm=range(25)), _obs(known_arm=range(20))] * 200)  # 5 probeable in odd rows
    cfg = dqn.AgentConfig()
    a, burst, _ = dqn.behaviour_action(agent, cfg, params, obs, jnp.zeros(len(obs), jnp.int32), jax.random.PRNGKey(1),
                                    explore=1.0)
    a, burst = np.asarray(a), np.asarray(burst)
    assert not (a == STOP).any()                                      # STOP is never explored
    assert not (a[0::2] >= FIRST_PROBE).any()                         # nothing probeable: drive
    probes = a[1::2][a[1::2] >= FIRST_PROBE] - FIRST_PROBE
    assert len(probes) > 50 and set(probes.tolist()) <= set(range(20, 25))
    assert (burst[0::2] == 0).all() and (burst[1::2] >= 0).all() and (burst[1::2] > 0).any()
    assert burst.max() <= cfg.probe_burst - 1


def test_probe_burst_keeps_probing_without_exploring():
    """A running burst probes even when exploration is off, and counts down."""
    agent = Agent.make(SENS)
    params = agent.init(jax.random.PRNGKey(0), N_OBS)
    obs = jnp.stack([_obs(known_arm=range(20))] * 8)
    cfg = dataclasses.replace(dqn.AgentConfig(), explore_stop_probe=0.0)
    a, burst, _ = dqn.behaviour_action(agent, cfg, params, obs, jnp.full(8, 3, jnp.int32), jax.random.PRNGKey(2),
                                    explore=0.0)
    assert (np.asarray(a) >= FIRST_PROBE).all() and (np.asarray(burst) == 2).all()


def test_the_learning_rate_decays_to_its_final_fraction_over_the_runs_gradient_steps():
    """gradient_steps counts the iterations whose buffer holds learning_starts transitions (each writes
    num_envs before it learns); Adam's step, measured on a constant gradient, falls from lr to
    lr * lr_final_frac over exactly that many steps, and stays lr when the fraction is 1."""
    for n_envs, starts, iters in ((32, 256, 100), (256, 8192, 1500), (32, 0, 10), (32, 33, 10)):
        cfg = dqn.AgentConfig(num_envs=n_envs, learning_starts=starts, iterations=iters, updates_per_iter=3)
        learning = sum(min((i + 1) * n_envs, cfg.buffer_size) >= starts for i in range(iters))
        assert dqn.gradient_steps(cfg) == 3 * learning, (n_envs, starts, iters)
    cfg = dqn.AgentConfig(num_envs=32, learning_starts=256, iterations=40, updates_per_iter=2, lr=1e-2)
    for frac in (0.1, 1.0):
        opt = dqn.make_optimizer(dataclasses.replace(cfg, lr_final_frac=frac))
        w = {"w": jnp.zeros(())}
        state, steps = opt.init(w), []
        for _ in range(dqn.gradient_steps(cfg) + 1):
            upd, state = opt.update({"w": jnp.ones(())}, state, w)
            steps.append(-float(upd["w"]))
        np.testing.assert_allclose(steps[0], 1e-2, rtol=1e-3)
        np.testing.assert_allclose(steps[-1], 1e-2 * frac, rtol=1e-3)   # the schedule holds its end
        assert all(a >= b * (1 - 1e-5) for a, b in zip(steps, steps[1:]))   # never rises (float32)
    with pytest.raises(ConfigError, match="agent.lr_final_frac"):
        dqn.AgentConfig(lr_final_frac=0.0).validate("agent")
    with pytest.raises(ConfigError, match="agent.learning_starts"):
        dqn.AgentConfig(learning_starts=100_000).validate("agent")


def test_stop_probe_bursts_anneal_with_exploration_when_asked():
    """anneal_stop_probe: the chance of a probe burst where the rule stops falls linearly to 0 over
    explore_fraction; without it, it stays explore_stop_probe. At 0, a rule that stops is left standing."""
    cfg = dqn.AgentConfig(iterations=100, explore_fraction=0.5, explore_stop_probe=0.2)
    ann = dataclasses.replace(cfg, anneal_stop_probe=True)
    rate = lambda c, it: float(dqn.stop_probe_rate(c, jnp.int32(it)))
    assert rate(cfg, 0) == rate(cfg, 99) == pytest.approx(0.2)
    assert rate(ann, 0) == pytest.approx(0.2) and rate(ann, 25) == pytest.approx(0.1)
    assert rate(ann, 50) == rate(ann, 99) == 0.0
    agent = Agent.make(SENS)
    params = agent.init(jax.random.PRNGKey(0), N_OBS)
    obs = jnp.stack([_obs(known_arm=range(20))] * 512)
    # Make the rule stop: every configuration and the gate head 100 below standing still (QAT's output bias).
    params = jax.tree_util.tree_map_with_path(
        lambda path, x: x - 100.0 if "bias" in jax.tree_util.keystr(path) and x.shape == (5,) else x, params)
    assert (np.asarray(agent.act(params, obs)) == STOP).all()
    probes = lambda p: int(np.sum(np.asarray(dqn.behaviour_action(
        agent, cfg, params, obs, jnp.zeros(512, jnp.int32), jax.random.PRNGKey(4), 0.0, p)[0]) >= FIRST_PROBE))
    assert probes(0.0) == 0 and 50 < probes(0.2) < 160


def test_following_bursts_probe_the_best_cell_until_a_configuration_beats_standing():
    """burst_follows: every probe of a burst is the probe network's best probeable cell, and after its first
    probe a burst ends where some configuration is worth more than standing still."""
    agent = Agent.make(SENS, gate="derived")
    params = agent.init(jax.random.PRNGKey(0), N_OBS)
    obs = jnp.stack([_obs(known_arm=range(20))] * 64)
    cfg = dqn.AgentConfig(burst_follows=True, explore_stop_probe=0.0)
    # Every configuration d above standing still, every probe 50 below it: the rule itself never probes.
    shift = lambda d: jax.tree_util.tree_map_with_path(
        lambda path, x: x + d if "bias" in jax.tree_util.keystr(path) and x.shape == (5,)
        else x - 50.0 if "bias" in jax.tree_util.keystr(path) and x.shape == (LAY.n_arm,) else x, params)
    act = lambda p, burst, explore=0.0: dqn.behaviour_action(agent, cfg, p, obs, jnp.full(64, burst, jnp.int32),
                                                             jax.random.PRNGKey(5), explore)
    low = shift(-100.0)
    a, left, _ = act(low, 3)
    _, _, qc, m = agent.heads(low, obs)
    np.testing.assert_array_equal(np.asarray(a), FIRST_PROBE + np.asarray(masked_argmax(qc, m)))
    assert (np.asarray(left) == 2).all()
    a, left, _ = act(shift(100.0), 3)                          # driving pays: the burst is over
    assert not (np.asarray(a) >= FIRST_PROBE).any() and (np.asarray(left) == 0).all()
    a, left, _ = act(low, 0, explore=1.0)                      # a new burst runs probe_burst probes
    started = np.asarray(a) >= FIRST_PROBE
    assert started.any() and (np.asarray(left)[started] == cfg.probe_burst - 1).all()
    high = shift(100.0)
    a, left, _ = act(high, 0, explore=1.0)                     # where driving pays, a new burst still probes once
    started = np.asarray(a) >= FIRST_PROBE
    assert started.any() and (np.asarray(left)[started] == cfg.probe_burst - 1).all()
    a, left, _ = act(high, cfg.probe_burst - 1)                # ... and ends there
    assert not (np.asarray(a) >= FIRST_PROBE).any() and (np.asarray(left) == 0).all()


def test_rule_value_uses_the_target_net_and_zero_for_stop():
    agent = Agent.make(SENS)
    online = agent.init(jax.random.PRNGKey(0), N_OBS)
    obs = jnp.stack([_obs(known_arm=range(25))] * 4)

    def with_bias(params, bias):
        p = jax.tree.map(lambda x: x, params)
        dense = p["qat"]["params"]["MLP_0"]["Dense_2"]
        dense["kernel"] = jnp.zeros_like(dense["kernel"])
        dense["bias"] = jnp.asarray(bias, jnp.float32)
        return p
    # online prefers L (q > 0) with a low gate; the target values L at 2.0
    on = with_bias(online, [0.1, 0.2, 0.3, 0.0, -5.0])
    tgt = with_bias(online, [9.0, 9.0, 2.0, 9.0, 9.0])
    np.testing.assert_allclose(dqn.rule_value(agent, on, tgt, obs), 2.0)
    # online sees nothing worth driving: STOP, worth 0 whatever the target says
    on_stop = with_bias(online, [-0.1, -0.2, -0.3, -0.4, -5.0])
    np.testing.assert_allclose(dqn.rule_value(agent, on_stop, tgt, obs), 0.0)


def test_max_value_picks_with_online_and_values_with_target():
    agent = Agent.make(SENS)
    base = agent.init(jax.random.PRNGKey(0), N_OBS)
    nothing_probeable = jnp.stack([_obs(known_arm=range(25))] * 2)
    some_probeable = jnp.stack([_obs(known_arm=range(10))] * 2)

    def with_bias(params, qat_bias, cell_bias):
        p = jax.tree.map(lambda x: x, params)
        for net, bias in (("qat", qat_bias), ("probe", cell_bias)):
            layers = p[net]["params"]["MLP_0"]
            last = layers[max(k for k in layers if k.startswith("Dense"))]
            last["kernel"] = jnp.zeros_like(last["kernel"])
            last["bias"] = jnp.broadcast_to(jnp.asarray(bias, jnp.float32), last["bias"].shape)
        return p
    # Probing is the online nets' best (1.0 > 0.3), even with the gate far below eps: valued by the target.
    on = with_bias(base, [0.1, 0.2, 0.3, 0.0, -5.0], 1.0)
    tgt = with_bias(base, [9.0, 9.0, 2.0, 9.0, 9.0], 4.0)
    np.testing.assert_allclose(dqn.max_value(agent, on, tgt, some_probeable), 4.0)
    np.testing.assert_allclose(dqn.rule_value(agent, on, tgt, some_probeable), 2.0)   # the rule drives L
    # Nothing probeable: the best drive (L), valued by the target.
    np.testing.assert_allclose(dqn.max_value(agent, on, tgt, nothing_probeable), 2.0)
    # Nothing worth anything: STOP, 0.
    none = with_bias(base, [-0.1, -0.2, -0.3, -0.4, -5.0], -1.0)
    np.testing.assert_allclose(dqn.max_value(agent, none, tgt, some_probeable), 0.0)


def test_gate_target_is_the_advantage_of_probing():
    """With the gate the only trainable error, its TD target is y - D(o)."""
    agent = Agent.make(SENS)
    params = agent.init(jax.random.PRNGKey(0), N_OBS)
    obs = jnp.stack([_obs(known_arm=range(10))] * 2)
    q, g, _qc, _ = agent.heads(params, obs)
    batch = {"obs": obs, "action": jnp.array([FIRST_PROBE + 12, FIRST_PROBE + 12]), "reward": jnp.array([1.0, -1.0]),
             "next_obs": obs, "discount": jnp.zeros(2)}                   # y = r
    _, aux = dqn.td_loss(agent, params, params, batch)
    expect = jnp.mean(optax.huber_loss(g, batch["reward"] - no_probe_value(q)))
    np.testing.assert_allclose(aux["loss/gate"], expect, rtol=1e-5)
    assert float(aux["loss/drive"]) == 0.0                             # no drive in the batch


def test_huber_delta_sets_the_weight_of_large_td_errors():
    """A drive whose target is a crash (-25, terminal): with delta 1 its loss grows only linearly in the error,
    with a delta above the reward scale it is the squared error, and its gradient is ~25x larger."""
    agent = Agent.make(SENS)
    params = agent.init(jax.random.PRNGKey(0), N_OBS)
    obs = _obs(known_arm=range(25))[None]
    batch = {"obs": obs, "action": jnp.array([1]), "reward": jnp.array([-25.0]), "next_obs": obs,
             "discount": jnp.zeros(1)}
    q = agent.heads(params, obs)[0][0, 1]
    err = float(q) + 25.0
    small = dqn.td_loss(agent, params, params, batch, huber_delta=1.0)[1]["loss/drive"]
    large = dqn.td_loss(agent, params, params, batch, huber_delta=50.0)[1]["loss/drive"]
    np.testing.assert_allclose(small, abs(err) - 0.5, rtol=1e-5)
    np.testing.assert_allclose(large, 0.5 * err ** 2, rtol=1e-5)
    grad = lambda d: jax.grad(lambda p: dqn.td_loss(agent, p, params, batch, huber_delta=d)[0])(params)
    norm = lambda g: float(optax.global_norm(g))
    assert norm(grad(50.0)) > 20 * norm(grad(1.0))


def test_a_learned_stop_value_is_trained_on_stop_rows_and_read_relative():
    """stop: learned. A STOP whose target is a crash (standing at a pit's edge topples the robot) trains
    q_stop towards it; the heads the rule reads are values relative to standing still, so the rule drives
    exactly where a configuration beats STOP; targets value STOP at q_stop; and exploration tries STOP."""
    agent = Agent.make(SENS, stop="learned")
    params = agent.init(jax.random.PRNGKey(0), N_OBS)
    obs = _obs(known_arm=range(25))[None]
    q, q_stop, qc, _, _ = agent.values(params, obs)
    rel_q, _, rel_qc, _ = agent.heads(params, obs)
    np.testing.assert_allclose(rel_q, q - q_stop[:, None], rtol=1e-6)
    np.testing.assert_allclose(rel_qc, qc - q_stop[:, None], rtol=1e-6)
    np.testing.assert_allclose(dqn.target_value(agent, params, obs, jnp.array([STOP])), q_stop, rtol=1e-6)
    batch = {"obs": obs, "action": jnp.array([STOP]), "reward": jnp.array([-25.0]), "next_obs": obs,
             "discount": jnp.zeros(1)}
    aux = dqn.td_loss(agent, params, params, batch, huber_delta=50.0)[1]
    np.testing.assert_allclose(aux["loss/stop"], 0.5 * (float(q_stop[0]) + 25.0) ** 2, rtol=1e-5)
    assert float(aux["loss/drive"]) == 0.0 and float(aux["loss/probe"]) == 0.0
    # Fixed at 0: a STOP row trains nothing, and the heads are the values themselves.
    fixed = Agent.make(SENS)
    fp = fixed.init(jax.random.PRNGKey(0), N_OBS)
    assert float(fixed.values(fp, obs)[1][0]) == 0.0
    assert float(dqn.td_loss(fixed, fp, fp, batch)[0]) == 0.0
    # Exploration: random decisions include STOP only where it is learned.
    cfg = dqn.AgentConfig(explore_probe_share=0.0, explore_stop_probe=0.0)
    many = jnp.repeat(obs, 512, 0)
    for ag, p, stops in ((agent, params, True), (fixed, fp, False)):      # explore = 1: every decision random
        act = dqn.behaviour_action(ag, cfg, p, many, jnp.zeros(512, jnp.int32), jax.random.PRNGKey(1), 1.0)[0]
        n_stop = int(np.sum(np.asarray(act) == STOP))
        assert (n_stop > 50) if stops else (n_stop == 0)


def test_a_no_probe_stop_target_values_waiting_without_probing():
    """stop_target: no_probe. A STOP's target is r + discount * the best of standing and driving in o' (picked
    by the online networks, valued by the target's), whatever probing in o' is worth; with "policy" it
    follows V(o') and so rises with the probe values; with cap_waiting, standing on is worth at most standing
    for good. Config errors name the key."""
    agent = Agent.make(SENS, stop="learned")
    params = agent.init(jax.random.PRNGKey(0), N_OBS)
    obs = _obs(known_arm=range(5))[None]                     # 20 probeable arm cells
    nxt = _obs(known_arm=range(10))[None]
    batch = {"obs": obs, "action": jnp.array([STOP]), "reward": jnp.array([-0.1]), "next_obs": nxt,
             "discount": jnp.full(1, 0.95)}
    q_o = agent.heads(params, nxt)[0]
    pick = jnp.where(jnp.max(q_o, -1) > 0, jnp.argmax(q_o, -1), STOP)
    y = -0.1 + 0.95 * dqn.target_value(agent, params, nxt, pick)
    q_stop = agent.values(params, obs)[1]
    loss = lambda p, t, st: float(dqn.td_loss(agent, p, t, batch, "max", 50.0, st)[1]["loss/stop"])
    np.testing.assert_allclose(loss(params, params, "no_probe"), 0.5 * float(q_stop[0] - y[0]) ** 2, rtol=1e-5)
    # Probing made worth 100 more everywhere (the probe network's output bias): the no-probe target is unmoved.
    n_arm = LAY.n_arm
    rich = {"qat": params["qat"], "probe": jax.tree_util.tree_map_with_path(
        lambda path, x: x + 100.0 if "bias" in jax.tree_util.keystr(path) and x.shape == (n_arm,) else x,
        params["probe"])}
    assert float(agent.values(rich, nxt)[2].min()) > float(agent.values(params, nxt)[2].max()) + 50
    np.testing.assert_allclose(loss(params, rich, "no_probe"), loss(params, params, "no_probe"), rtol=1e-5)
    assert loss(params, rich, "policy") > 100 * loss(params, params, "no_probe")
    # cap_waiting: standing on at o' is worth at most standing for good, r / (1 - gamma) = -2 here, so a
    # STOP value over-estimated by 100 in o' does not raise the target; below the cap it counts as it is.
    cap = lambda p: float(dqn.td_loss(agent, params, p, batch, "max", 50.0, "no_probe", True)[1]["loss/stop"])
    shift = lambda d: {"probe": params["probe"], "qat": jax.tree_util.tree_map_with_path(
        lambda path, x: x.at[-1].add(d) if "bias" in jax.tree_util.keystr(path) and x.shape == (6,) else x,
        params["qat"])}
    high, low = shift(100.0), shift(-100.0)
    q_t, stop_t = agent.values(high, nxt)[:2]
    drive = q_t[0, int(jnp.argmax(agent.heads(params, nxt)[0][0]))]
    for tgt, cont in ((high, max(float(drive), -2.0)), (low, max(float(drive), float(agent.values(low, nxt)[1][0])))):
        np.testing.assert_allclose(cap(tgt), 0.5 * (float(q_stop[0]) - (-0.1 + 0.95 * cont)) ** 2, rtol=1e-4)
    assert float(stop_t[0]) > 50                            # the cap is what kept it out of the target
    with pytest.raises(ConfigError, match="agent.cap_waiting"):
        dqn.AgentConfig(stop="learned", cap_waiting=True).validate("agent")
    with pytest.raises(ConfigError, match="agent.stop_target"):
        dqn.AgentConfig(stop_target="no_probe").validate("agent")
    with pytest.raises(ConfigError, match="agent.stop_target"):
        dqn.AgentConfig(stop="learned", stop_target="never").validate("agent")
    dqn.AgentConfig(stop="learned", stop_target="no_probe", cap_waiting=True).validate("agent")


def test_a_bounded_stop_is_never_worth_waiting_where_a_drive_beats_standing_for_good():
    """stop_bound: a learned STOP is read as at most -stand + gamma * max(best drive, -stand / (1 - gamma)),
    so a STOP head over-estimated by 100 still lets the rule drive, and where every drive is worse than
    standing for good the rule stands; the STOP head's loss trains the head itself (it may go below the
    bound), and the config needs the no-probe STOP target."""
    stand, gamma = 0.5, 0.95
    agent = Agent.make(SENS, stop="learned", stop_bound=(stand, gamma))
    free = Agent.make(SENS, stop="learned")
    params = agent.init(jax.random.PRNGKey(0), N_OBS)
    obs = _obs(known_arm=range(25))[None]                  # nothing to probe: the rule drives or stands
    shift = lambda p, stop=0.0, drive=0.0: {"probe": p["probe"], "qat": jax.tree_util.tree_map_with_path(
        lambda path, x: (x.at[-1].add(stop).at[:4].add(drive)) if "bias" in jax.tree_util.keystr(path)
        and x.shape == (6,) else x, p["qat"])}
    high = shift(params, stop=100.0)
    q, q_stop = agent.values(high, obs)[:2]
    head = agent.values(high, obs, raw_stop=True)[1]
    np.testing.assert_allclose(head, free.values(high, obs)[1], rtol=1e-6)
    assert float(head[0]) > 50
    bound = -stand + gamma * max(float(jnp.max(q)), -stand / (1 - gamma))
    np.testing.assert_allclose(q_stop[0], bound, rtol=1e-5)
    assert int(agent.act(high, obs)[0]) < N_CONFIGS and int(free.act(high, obs)[0]) == STOP
    np.testing.assert_allclose(dqn.target_value(agent, high, obs, jnp.array([STOP]))[0], bound, rtol=1e-5)
    # Every drive far below standing for good (-10): the bound is -10 and the rule stands.
    grim = shift(params, drive=-100.0)
    np.testing.assert_allclose(agent.values(grim, obs)[1][0], min(float(agent.values(grim, obs, raw_stop=True)[1][0]),
                                                                  -stand + gamma * -stand / (1 - gamma)), rtol=1e-5)
    assert int(agent.act(grim, obs)[0]) == STOP
    # The STOP loss trains the head (a crash target pulls the head, not the bound).
    batch = {"obs": obs, "action": jnp.array([STOP]), "reward": jnp.array([-25.0]), "next_obs": obs,
             "discount": jnp.zeros(1)}
    aux = dqn.td_loss(agent, high, high, batch, huber_delta=1000.0)[1]
    np.testing.assert_allclose(aux["loss/stop"], 0.5 * (float(head[0]) + 25.0) ** 2, rtol=1e-5)
    np.testing.assert_allclose(aux["q/stop"], q_stop[0], rtol=1e-5)
    # Without a learned STOP the bound changes nothing.
    fixed = Agent.make(SENS, stop_bound=(stand, gamma))
    assert float(fixed.values(fixed.init(jax.random.PRNGKey(0), N_OBS), obs)[1][0]) == 0.0
    with pytest.raises(ConfigError, match="agent.stop_bound"):
        dqn.AgentConfig(stop="learned", stop_bound=True).validate("agent")
    dqn.AgentConfig(stop="learned", stop_target="no_probe", stop_bound=True).validate("agent")
    from jaxtrav.agents.runner import RLConfig, make_agent       # the run's stand cost and gamma
    cfg = from_dict(RLConfig, {"agent": {"stop": "learned", "stop_target": "no_probe", "stop_bound": True,
                                         "gamma": 0.9}, "sim": {"env": {"reward": {"stand": 0.3}}}})
    assert make_agent(cfg).stop_bound == (0.3, 0.9)


def test_action_gap_lowers_only_the_targets_of_actions_below_the_best():
    """action_gap (advantage learning): a drive's target loses action_gap * (D(o) - Q(o, a)) with D(o) the best
    of standing and driving by the target networks, so the best action's target is unchanged and the others'
    fall by that share of their gap; STOP rows the same. Its range is checked, naming the key."""
    agent = Agent.make(SENS, stop="learned")
    params = agent.init(jax.random.PRNGKey(0), N_OBS)
    obs = _obs(known_arm=range(25))[None]
    q, q_stop = agent.values(params, obs)[:2]
    d = max(float(q_stop[0]), float(q.max()))
    best, worst = int(jnp.argmax(q[0])), int(jnp.argmin(q[0]))
    for a, q_a in ((best, float(q[0, best])), (worst, float(q[0, worst])), (STOP, float(q_stop[0]))):
        batch = {"obs": obs, "action": jnp.array([a]), "reward": jnp.array([1.0]), "next_obs": obs,
                 "discount": jnp.zeros(1)}
        key = "loss/stop" if a == STOP else "loss/drive"
        got = lambda g: float(dqn.td_loss(agent, params, params, batch, "max", 50.0, "no_probe", False, g)[1][key])
        np.testing.assert_allclose(got(0.5), 0.5 * (q_a - (1.0 - 0.5 * (d - q_a))) ** 2, rtol=1e-4, atol=1e-7)
        if q_a == d:
            np.testing.assert_allclose(got(0.5), got(0.0), rtol=1e-6)
    assert d - float(q[0, worst]) > 1e-3                      # the worst drive's target did move
    with pytest.raises(ConfigError, match="agent.action_gap"):
        dqn.AgentConfig(action_gap=1.0).validate("agent")


def _ring(actions, rewards, done, steps, n_obs=2):
    """A replay ring of len(actions) rows (obs row i = [i, i], next_obs = i + 0.5); every episode end here is
    terminal (discount 0), the rest discount 0.9."""
    n = len(actions)
    rows = jnp.arange(n, dtype=jnp.float32)[:, None] * jnp.ones((1, n_obs))
    done = jnp.asarray(done)
    return dqn.Buffer(obs=rows, action=jnp.asarray(actions, jnp.int32), reward=jnp.asarray(rewards, jnp.float32),
                      next_obs=rows + 0.5, discount=jnp.where(done, 0.0, 0.9), done=done,
                      step=jnp.asarray(steps, jnp.int32), ptr=jnp.zeros((), jnp.int32), size=jnp.asarray(n, jnp.int32))


def test_probe_share_guarantees_probe_rows_in_a_minibatch():
    """With probe_share, that share of a minibatch comes from probe transitions even where probes are rare;
    without it, rows are uniform (one randint from the key, as plain replay)."""
    n = 4096
    actions = np.zeros(n, np.int32)
    actions[::64] = FIRST_PROBE                                     # 1.6 % probes
    buf = _ring(actions, np.zeros(n), np.zeros(n, bool), np.arange(n) // 2)
    key = jax.random.PRNGKey(3)
    rows = np.asarray(dqn.minibatch_rows(buf, key, 256, 0.25))
    assert rows.shape == (256,) and rows.min() >= 0 and rows.max() < n
    assert (actions[rows[-64:]] >= FIRST_PROBE).all()                 # the guaranteed share
    assert (actions[rows] >= FIRST_PROBE).sum() >= 64
    plain = np.asarray(dqn.minibatch_rows(buf, key, 256, 0.0))
    np.testing.assert_array_equal(plain, np.asarray(jax.random.randint(key, (256,), 0, n)))
    assert (actions[plain] >= FIRST_PROBE).sum() < 20


def test_probe_targets_run_through_the_chain_of_probes():
    P, D = FIRST_PROBE, 0                   # a probe, a drive
    # Two envs, written in blocks of 2: row 2t + e is env e at iteration t.
    # env 0: probe, probe, probe, drive      env 1: probe, drive, probe (episode ends), probe
    actions = [P, P, P, D, P, P, D, P]
    rewards = [-1.0, -2.0, -1.0, 5.0, -1.0, -9, 7.0, -1.0]
    done = [False, False, False, False, False, True, False, False]
    steps = [0, 0, 1, 1, 2, 2, 3, 3]
    buf = _ring(actions, rewards, done, steps)
    b = dqn.sample_batch(buf, jnp.array([0, 1, 2, 3, 5, 6]), num_envs=2, max_chain=8)
    g = 0.9
    # env 0 from its first probe: rows 0, 2, 4 are probes, row 6 a drive: the chain ends at row 4.
    np.testing.assert_allclose(b["reward"][0], -1 + g * -1 + g * g * -1, rtol=1e-6)
    np.testing.assert_allclose(b["discount"][0], g ** 3, rtol=1e-6)
    assert float(b["next_obs"][0, 0]) == 4.5
    # env 1 from its first probe: row 3 is a drive, so it is a one-step target.
    assert float(b["reward"][1]) == -2.0 and float(b["next_obs"][1, 0]) == 1.5
    # env 0's second probe: rows 2, 4.
    np.testing.assert_allclose(b["reward"][2], -1 + g * -1, rtol=1e-6)
    # A drive keeps its one-step target.
    assert float(b["reward"][3]) == 5.0 and float(b["next_obs"][3, 0]) == 3.5
    # A terminal probe does not bootstrap and does not run into the next episode (row 7).
    assert float(b["reward"][4]) == -9 and float(b["discount"][4]) == 0.0 and float(b["next_obs"][4, 0]) == 5.5
    # max_chain=1 is the plain one-step target.
    one = dqn.sample_batch(buf, jnp.array([0]), num_envs=2, max_chain=1)
    assert float(one["reward"][0]) == -1.0 and float(one["next_obs"][0, 0]) == 0.5
    # Through STOPs: a wait between probes is part of the chain, a drive still ends it.
    S = STOP
    waits = _ring([P, P, S, D, P, S, D, P], [-1.0, -1.0, 0.0, 5.0, -1.0, 0.0, 7.0, -1.0], [False] * 8,
                  [0, 0, 1, 1, 2, 2, 3, 3])
    w = dqn.sample_batch(waits, jnp.array([0, 1]), num_envs=2, max_chain=8, through_stops=True)
    # env 0: probe (row 0), stop (2), probe (4), drive (6): the chain is rows 0, 2, 4.
    np.testing.assert_allclose(w["reward"][0], -1 + g * 0.0 + g * g * -1, rtol=1e-6)
    assert float(w["next_obs"][0, 0]) == 4.5 and abs(float(w["discount"][0]) - g ** 3) < 1e-6
    # env 1: probe (row 1), drive (3): one step.
    assert float(w["reward"][1]) == -1.0 and float(w["next_obs"][1, 0]) == 1.5
    # Without through_stops the STOP at row 2 ends env 0's chain.
    assert float(dqn.sample_batch(waits, jnp.array([0]), num_envs=2, max_chain=8)["next_obs"][0, 0]) == 0.5
    # An overwritten successor (another iteration's entry) ends the chain.
    stale = _ring(actions, rewards, done, [0, 0, 5, 5, 2, 2, 3, 3])
    assert float(dqn.sample_batch(stale, jnp.array([0]), num_envs=2, max_chain=8)["reward"][0]) == -1.0


def test_drive_targets_run_n_steps_through_any_action_and_sum_the_unsafe_flags():
    P, D, S = FIRST_PROBE, 0, STOP
    # env 0: drive (unsafe), drive (unsafe), probe, drive       env 1: drive, STOP, drive (episode ends), drive
    actions = [D, D, D, S, P, D, D, D]
    rewards = [1.0, 2.0, -3.0, 0.0, -1.0, -25.0, 4.0, 5.0]
    done = [False, False, False, False, False, True, False, False]
    unsafe = [1.0, 0.0, 1.0, 0.0, 0.0, 0.0, 0.0, 0.0]
    buf = _ring(actions, rewards, done, [0, 0, 1, 1, 2, 2, 3, 3])
    buf = buf.replace(unsafe=jnp.asarray(unsafe, jnp.float32))
    g = 0.9
    b = dqn.sample_batch(buf, jnp.array([0, 1, 4, 3]), num_envs=2, max_chain=8, drive_steps=3)
    # env 0's first drive: rows 0, 2, 4 (a drive, a drive, a probe), whatever the actions.
    np.testing.assert_allclose(b["reward"][0], 1 + g * -3 + g * g * -1, rtol=1e-6)
    np.testing.assert_allclose(b["unsafe"][0], 1 + g * 1, rtol=1e-6)
    np.testing.assert_allclose(b["discount"][0], g ** 3, rtol=1e-6)
    assert float(b["next_obs"][0, 0]) == 4.5
    # env 1's first drive runs through its STOP into the terminal drive and no further: no bootstrap.
    np.testing.assert_allclose(b["reward"][1], 2 + g * 0 + g * g * -25, rtol=1e-6)
    assert float(b["discount"][1]) == 0.0 and float(b["next_obs"][1, 0]) == 5.5
    # A probe's chain still ends at a drive; a STOP stays one step.
    assert float(b["reward"][2]) == -1.0 and float(b["next_obs"][2, 0]) == 4.5
    assert float(b["reward"][3]) == 0.0 and float(b["next_obs"][3, 0]) == 3.5
    # drive_steps=1 (the default) is the one-step target, unsafe flag as stored.
    one = dqn.sample_batch(buf, jnp.array([0]), num_envs=2, max_chain=8)
    assert float(one["reward"][0]) == 1.0 and float(one["unsafe"][0]) == 1.0 and float(one["next_obs"][0, 0]) == 0.5
    # With room for more steps the episode's end still ends the chain (row 7 is the next episode's).
    long = dqn.sample_batch(buf, jnp.array([1]), num_envs=2, max_chain=1, drive_steps=5)
    assert float(long["next_obs"][0, 0]) == 5.5 and float(long["discount"][0]) == 0.0
    np.testing.assert_allclose(long["reward"][0], 2 + g * 0 + g * g * -25, rtol=1e-6)
    # A truncated end (the time limit: done, but discount gamma) ends the chain and bootstraps from it.
    cut = buf.replace(discount=buf.discount.at[5].set(g))
    t = dqn.sample_batch(cut, jnp.array([1]), num_envs=2, max_chain=8, drive_steps=5)
    np.testing.assert_allclose(t["reward"][0], 2 + g * 0 + g * g * -25, rtol=1e-6)
    np.testing.assert_allclose(t["discount"][0], g ** 3, rtol=1e-6)
    assert float(t["next_obs"][0, 0]) == 5.5
    # An overwritten successor ends a drive's chain too.
    stale = _ring(actions, rewards, done, [0, 0, 5, 5, 2, 2, 3, 3])
    assert float(dqn.sample_batch(stale, jnp.array([0]), num_envs=2, max_chain=8, drive_steps=3)["reward"][0]) == 1.0


def test_agent_config_errors_name_the_key():
    from jaxtrav.agents.runner import RLConfig
    with pytest.raises(ConfigError, match="agent.lrr"):
        from_dict(RLConfig, {"agent": {"lrr": 0.1}})
    with pytest.raises(ConfigError, match="agent.gamma"):
        from_dict(RLConfig, {"agent": {"gamma": 1.5}}).validate()
    with pytest.raises(ConfigError, match="agent.iterations"):
        from_dict(RLConfig, {"agent": {"iterations": 55}, "chunk_iters": 50}).validate()
    with pytest.raises(ConfigError, match="agent.num_envs"):
        from_dict(RLConfig, {"agent": {"num_envs": "many"}})
    with pytest.raises(ConfigError, match="agent.huber_delta"):
        from_dict(RLConfig, {"agent": {"huber_delta": 0.0}}).validate()
    with pytest.raises(ConfigError, match="agent.drive_steps"):
        from_dict(RLConfig, {"agent": {"drive_steps": 0}}).validate()


def test_hazard_veto_config_sets_the_agents_drop_and_checks_it_can_be_seen():
    from jaxtrav.agents.runner import RLConfig, make_agent
    from jaxtrav.config import load
    on = load(RLConfig, "configs/tiny.yaml")
    assert on.agent.hazard_veto and make_agent(on).veto_drop == on.sim.terrain.hazard_drop
    assert make_agent(load(RLConfig, "configs/tiny.yaml", ["agent.hazard_veto=false"])).veto_drop is None
    assert load(RLConfig, "configs/quick.yaml").agent.hazard_veto            # the default policy has it
    with pytest.raises(ConfigError, match="sim.terrain.hazard_drop"):       # deeper than the obs' height clip
        load(RLConfig, "configs/tiny.yaml", ["agent.hazard_veto=true", "sim.terrain.hazard_drop=1.5"])


def test_cli_rejects_bad_seeds_and_unknown_keys(capsys):
    import train
    assert train.main(["--config", "configs/tiny.yaml", "--seeds", "0,x"]) == 2
    assert "--seeds" in capsys.readouterr().err
    assert train.main(["--config", "configs/tiny.yaml", "--set", "agent.bogus=1"]) == 2
    assert "agent.bogus" in capsys.readouterr().err


def test_sweep_grid_and_results_table(tmp_path):
    """Every grid point becomes one rl config with its overrides; the table has mean ± std per setting."""
    from jaxtrav.agents.sweep import SweepConfig, result_row, results_table, trial_configs
    cfg = SweepConfig(name="s", base="configs/tiny.yaml", set={"agent.iterations": 40, "chunk_iters": 20}, seeds=(0, 1),
                      grid={"agent.lr": [1e-3, 3e-4], "agent.updates_per_iter": [1, 2]})
    cfg.validate()
    trials = trial_configs(cfg)
    assert [s for s, _ in trials] == [{"agent.lr": 1e-3, "agent.updates_per_iter": 1},
                                      {"agent.lr": 1e-3, "agent.updates_per_iter": 2},
                                      {"agent.lr": 3e-4, "agent.updates_per_iter": 1},
                                      {"agent.lr": 3e-4, "agent.updates_per_iter": 2}]
    assert all(t.agent.iterations == 40 for _, t in trials)
    assert trials[3][1].agent.lr == 3e-4 and trials[3][1].agent.updates_per_iter == 2
    assert len({t.run for _, t in trials}) == 4 and all(t.run.startswith("s/") for _, t in trials)
    from jaxtrav.eval.metrics import seed_aggregate

    def ev(success):     # success per family per seed -> the greedy eval summary of runner.greedy_eval
        s = np.asarray(success)
        return {"suite": "val", "seeds": seed_aggregate(s), "success_rate": float(s.mean()),
                "success_rate_std": float(s.mean(1).std()), "unsafe_moves": 2.0, "unsafe_moves_std": 1.0,
                "flipovers": 0.0, "flipovers_std": 0.0, "falls": 1.0, "falls_std": 0.0,
                "probes_per_episode": 1.5, "probes_per_episode_std": 0.5}
    rows = [result_row(trials[0][0], {"eval": ev([[1.0, 0.5], [0.5, 0.5]]), "seeds": [0, 1], "train_time_s": 12.0}),
            result_row(trials[1][0], {"eval": ev([[1.0, 1.0], [1.0, 0.5]]), "seeds": [0, 1], "train_time_s": 9.0})]
    md, text = results_table(rows)
    # Ranked by val success: the second setting (87.5 %) first, with its worst seed (75 %) and intervals.
    ranked = [line for line in md.splitlines() if line.startswith("| 1 ") or line.startswith("| 2 ")]
    assert "updates_per_iter=2" in ranked[0] and "lr=0.001,updates_per_iter=1" in ranked[1]
    assert "| 87.5 [" in ranked[0] and "| 75.0 |" in ranked[0] and "val success" in md
    assert "success_rate_mean" in text.splitlines()[0] and "success_worst" in text.splitlines()[0]
    with pytest.raises(ValueError, match="val"):
        results_table([dict(rows[0], suite="test")])
    with pytest.raises(ConfigError, match="agent.lrr"):
        SweepConfig(name="s", base="configs/tiny.yaml", grid={"agent.lrr": [1]}).validate()
    with pytest.raises(ConfigError, match="grid.agent.lr"):
        SweepConfig(name="s", base="configs/tiny.yaml", grid={"agent.lr": []}).validate()


def test_derived_gate_is_the_advantage_of_the_best_probeable_cell():
    """gate = max over probeable q_cells - max(0, max_c q_c); no gate loss; the rule probes on it."""
    from jaxtrav.agents.qat import derived_gate
    q = jnp.array([[1.0, 2.0, -1.0, 0.5], [-1.0, -2.0, -1.0, -0.5]])
    qc = jnp.tile(jnp.arange(25, dtype=jnp.float32)[None] / 10, (2, 1))      # cell k worth k / 10
    mask = jnp.zeros((2, 25), bool).at[0, 3].set(True).at[1, 20].set(True).at[1, 7].set(True)
    np.testing.assert_allclose(derived_gate(q, qc, mask), [0.3 - 2.0, 2.0 - 0.0])
    none = jnp.zeros((1, 25), bool)
    assert np.isfinite(np.asarray(derived_gate(q[:1], qc[:1], none))).all()
    agent = Agent.make(SENS, gate="derived")
    params = agent.init(jax.random.PRNGKey(0), N_OBS)
    obs = jnp.stack([_obs(known_arm=range(20))] * 4)
    qq, g, qcc, m = agent.heads(params, obs)
    np.testing.assert_allclose(g, derived_gate(qq, qcc, m), rtol=1e-6)
    batch = {"obs": obs, "action": jnp.full(4, FIRST_PROBE + 21, jnp.int32), "reward": jnp.ones(4),
             "next_obs": obs, "discount": jnp.full(4, 0.9)}
    _, aux = dqn.td_loss(agent, params, params, batch, "max")
    assert float(aux["loss/gate"]) == 0.0 and float(aux["loss/probe"]) > 0.0
    cfg = from_dict(dqn.AgentConfig, {"gate": "derived"})
    cfg.validate("agent")
    with pytest.raises(ConfigError, match="agent.gate"):
        from_dict(dqn.AgentConfig, {"gate": "learned"}).validate("agent")


def test_the_track_shield_filters_the_acting_and_the_behaviour_policy():
    """agent.track_shield: the acting policy (after the veto) and the behaviour policy turn every drive while
    both nearest arm cells of a track column are unknown into a probe of the nearer; elsewhere both are the
    policies without it."""
    from jaxtrav.agents.runner import RLConfig, make_agent
    from jaxtrav.config import load
    cfg = load(RLConfig, "configs/tiny.yaml", ["agent.track_shield=true", "agent.shield_line=null",
                                               "agent.shield_probe=nearest"])
    agent = make_agent(cfg)
    off = load(RLConfig, "configs/tiny.yaml", ["agent.track_shield=false", *NO_FAST, "agent.shield_line=null",
                                               "agent.shield_probe=nearest"])
    assert agent.shield and not make_agent(off).shield
    left = LAY.track_columns[0]
    blind = _obs(known_arm=[k for k in range(25) if k not in (left, 5 + left)])   # the left track's ground unknown
    seen = _obs(known_arm=range(25))
    params = agent.init(jax.random.PRNGKey(0), N_OBS)
    plain = dataclasses.replace(agent, shield=False)
    obs = jnp.stack([blind, seen] * 100)
    act, free = np.asarray(agent.policy()(params, obs, None, None)), np.asarray(plain.policy()(params, obs, None, None))
    np.testing.assert_array_equal(act[1::2], free[1::2])
    np.testing.assert_array_equal(act[0::2], np.where(free[0::2] < N_CONFIGS, FIRST_PROBE + left, free[0::2]))
    a, _, greedy = dqn.behaviour_action(agent, cfg.agent, params, obs, jnp.zeros(len(obs), jnp.int32),
                                        jax.random.PRNGKey(1), explore=1.0)
    a, greedy = np.asarray(a), np.asarray(greedy)
    assert not (a[0::2] < N_CONFIGS).any() and not (greedy[0::2] < N_CONFIGS).any()     # no blind drive
    probes = a[0::2][a[0::2] >= FIRST_PROBE] - FIRST_PROBE
    assert len(probes) > 50 and set(probes.tolist()) <= {left, 5 + left} and (a[1::2] <= STOP).all()
    from jaxtrav.studies.gate_eps import eps_policy       # the study's shield is the agent's
    drop = cfg.sim.terrain.hazard_drop
    study = eps_policy(plain, drop)(dict(net=params, eps=jnp.float32(agent.eps), veto=jnp.bool_(True),
                                         shield=jnp.bool_(True)), obs, None, None)
    np.testing.assert_array_equal(np.asarray(study), act)
    assert (a[1::2] < N_CONFIGS).sum() > 50           # the same exploration drives where the ground is known


def test_the_shield_window_moves_out_with_agent_shield_line():
    """agent.shield_line L: the shield reads its track column's cells on DEM lines L and L + 1 instead of the
    arm's first two, and probes the nearer (line L); it is checked against the arm's reach and needs the shield,
    each error naming the key; the study's shield at the same line is the agent's."""
    from jaxtrav.agents.runner import RLConfig, make_agent
    from jaxtrav.config import ConfigError, load
    nearest = "agent.shield_probe=nearest"
    agent = make_agent(load(RLConfig, "configs/tiny.yaml", ["agent.track_shield=true", "agent.shield_line=13", nearest]))
    near = make_agent(load(RLConfig, "configs/tiny.yaml", ["agent.track_shield=true", "agent.shield_line=null",
                                                           nearest]))
    assert agent.shield_line == 13 and near.shield_line is None
    left = LAY.track_columns[0]
    far_blind = _obs(known_arm=[k for k in range(25) if k not in (10 + left, 15 + left)])  # lines 13, 14 unknown
    near_blind = _obs(known_arm=[k for k in range(25) if k not in (left, 5 + left)])        # lines 11, 12 unknown
    obs = jnp.stack([far_blind, near_blind])
    drives = jnp.zeros(2, jnp.int32)
    np.testing.assert_array_equal(np.asarray(agent.shielded(drives, obs)), [FIRST_PROBE + 10 + left, 0])
    np.testing.assert_array_equal(np.asarray(near.shielded(drives, obs)), [0, FIRST_PROBE + left])
    params = agent.init(jax.random.PRNGKey(0), N_OBS)
    from jaxtrav.studies.gate_eps import eps_policy
    plain = dataclasses.replace(agent, shield=False)
    p = dict(net=params, eps=jnp.float32(agent.eps), veto=jnp.bool_(False), shield=jnp.bool_(True))
    np.testing.assert_array_equal(np.asarray(eps_policy(plain, 0.45, 13)(p, obs, None, None)),
                                  np.asarray(agent.policy()(params, obs, None, None)))
    for bad in ("agent.shield_line=10", "agent.shield_line=15"):
        with pytest.raises(ConfigError, match="agent.shield_line"):
            load(RLConfig, "configs/tiny.yaml", ["agent.track_shield=true", bad])
    with pytest.raises(ConfigError, match="agent.shield_line.*track_shield"):
        load(RLConfig, "configs/tiny.yaml", ["agent.track_shield=false", *NO_FAST, "agent.shield_line=13"])


def test_the_fast_shield_reads_the_arms_last_lines_above_a_windows_travel_a_decision():
    """agent.shield_fast: above the commanded speed at which one decision's travel exceeds the window (0.4 m/s at
    0.1 m cells and 0.5 s decisions), a track column is blind while any cell of the arm's last two lines is
    probeable, and the shield probes the furthest such cell; at 0.4 m/s (training's top speed) and below, the
    shield is the usual one, so training is unchanged; the student's shield on the raw input is the agent's; the
    flag sets it on a loaded run's agent; without the shield it fails naming the key."""
    from jaxtrav.agents.runner import RLConfig, make_agent
    from jaxtrav.config import ConfigError, load
    from jaxtrav.sensing.observation import PROPRIO_NAMES, shield_fast_speed
    cfg = load(RLConfig, "configs/tiny.yaml", ["agent.shield_probe=furthest", "agent.shield_fast=true",
                                               "agent.shield_fast_columns=shield"])
    fast = make_agent(cfg)
    usual = make_agent(load(RLConfig, "configs/tiny.yaml", ["agent.shield_probe=furthest", *NO_FAST]))
    assert shield_fast_speed(cfg.sim.sensing, cfg.sim.env.decision_dt) == pytest.approx(0.4)
    assert fast.shield_fast == pytest.approx(0.4) and usual.shield_fast is None
    left, right = LAY.track_columns
    v = LAY.proprio_at("v_cmd")

    rows = []
    for known, speed in [([k for k in range(25) if k != 20 + left], 0.45),      # line 15 unknown, fast
                         ([k for k in range(25) if k != 15 + right], 0.45),     # line 14 unknown, fast
                         ([k for k in range(25) if k not in (15 + left, 20 + left)], 0.45),  # 14 and 15: the further
                         ([k for k in range(25) if k != 20 + left], 0.40),      # line 15 unknown at 0.4 m/s
                         ([k for k in range(25) if k not in (10 + left, 15 + left)], 0.40),  # 13, 14 unknown
                         ([k for k in range(25) if k not in (10 + left, 15 + left)], 0.45),  # 13, 14: 14 at speed
                         ([k for k in range(25) if k != 10 + left], 0.45)]:     # line 13 only: not the fast window
        o = np.asarray(_obs(known_arm=known)).copy()
        o[v] = speed
        rows.append(o)
    obs = jnp.asarray(np.stack(rows))
    drives = jnp.zeros(len(rows), jnp.int32)
    np.testing.assert_array_equal(np.asarray(fast.shielded(drives, obs)),
                                  [FIRST_PROBE + 20 + left, FIRST_PROBE + 15 + right, FIRST_PROBE + 20 + left, 0,
                                   FIRST_PROBE + 15 + left, FIRST_PROBE + 15 + left, 0])
    np.testing.assert_array_equal(np.asarray(usual.shielded(drives, obs)),
                                  [0, 0, 0, 0, FIRST_PROBE + 15 + left, FIRST_PROBE + 15 + left, 0])
    assert PROPRIO_NAMES[3] == "v_cmd"
    x = np.asarray(obs)[:, :LAY.n_inputs].copy()      # the raw input: heights NaN where unknown, the same proprio
    x[:, :LAY.n_dem] = np.where(np.asarray(obs)[:, LAY.n_dem:2 * LAY.n_dem] > 0.5, 0.0, np.nan)
    x[:, LAY.failed_slice] = 0.0
    x[:, LAY.proprio_slice] = np.asarray(LAY.proprio(obs))
    for a, b in zip(LAY.input_blind_ahead(jnp.asarray(x), 13, "furthest", fast.shield_fast),
                    LAY.blind_ahead(obs, first_line=13, probe="furthest", fast_speed=fast.shield_fast)):
        np.testing.assert_array_equal(np.asarray(a), np.asarray(b))
    from jaxtrav.studies.gate_eps import eps_policy       # the study's shield is the agent's
    params = fast.init(jax.random.PRNGKey(0), N_OBS)
    p = dict(net=params, eps=jnp.float32(fast.eps), veto=jnp.bool_(fast.veto_drop is not None), shield=jnp.bool_(True))
    np.testing.assert_array_equal(
        np.asarray(eps_policy(dataclasses.replace(fast, shield=False), fast.veto_drop, 13, "furthest")(p, obs, None, None)),
        np.asarray(fast.policy()(params, obs, None, None)))
    # at speed the fast window is read as well as the usual one: from line 11, a column blind on lines 11-12 and
    # known on 14-15 is still blind (its nearest cell probed)
    near = np.asarray(_obs(known_arm=[k for k in range(25) if k not in (left, 5 + left)])).copy()
    near[v] = 0.45
    blind, cell = LAY.blind_ahead(jnp.asarray(near)[None], probe="nearest", fast_speed=fast.shield_fast)
    assert bool(blind[0]) and int(cell[0]) == left
    with pytest.raises(ConfigError, match="agent.shield_fast.*track_shield"):
        load(RLConfig, "configs/tiny.yaml", ["agent.track_shield=false", *NO_FAST, "agent.shield_line=null",
                                             "agent.shield_probe=nearest", "agent.shield_fast=true"])
    from jaxtrav.agents.trained import RLRun, with_acting_flags    # --shield-fast on a run trained without it
    plain_cfg = load(RLConfig, "configs/tiny.yaml", ["agent.shield_probe=furthest", *NO_FAST])
    rl = RLRun(path=None, cfg=plain_cfg, seeds=(0,), params={}, agent=usual, versions={}, step=0)
    assert with_acting_flags(rl, "run", "run", "run", "run") is rl
    on = with_acting_flags(rl, None, None, None, "on")
    assert on.cfg.agent.shield_fast and on.agent.shield_fast == fast.shield_fast
    np.testing.assert_array_equal(np.asarray(on.agent.shielded(drives, obs)), np.asarray(fast.shielded(drives, obs)))
    assert with_acting_flags(on, None, None, None, "off").agent.shield_fast is None
    with pytest.raises(ValueError, match="--shield-fast"):
        with_acting_flags(rl, None, None, None, "fast")
    bare = load(RLConfig, "configs/tiny.yaml", ["agent.track_shield=false", *NO_FAST, "agent.shield_line=null",
                                                "agent.shield_probe=nearest"])
    with pytest.raises(ConfigError, match="agent.shield_fast"):
        with_acting_flags(RLRun(path=None, cfg=bare, seeds=(0,), params={}, agent=make_agent(bare), versions={},
                                step=0), None, None, None, "on")


def test_the_shield_reads_the_outer_columns_with_agent_shield_columns_outer():
    """agent.shield_columns outer: the shield (and its fast window) reads DEM columns 1 and 5 instead of 2 and 4,
    under the flippers' contact lines; the study's shield and the flag are the agent's; a bad name, or outer
    without the shield, fails naming the key."""
    from jaxtrav.agents.runner import RLConfig, make_agent
    from jaxtrav.agents.trained import RLRun, with_acting_flags
    from jaxtrav.config import ConfigError, load
    inner_cfg = load(RLConfig, "configs/tiny.yaml", ["agent.shield_probe=furthest", "agent.shield_fast=true",
                                                     "agent.shield_fast_columns=shield"])
    outer = make_agent(load(RLConfig, "configs/tiny.yaml", ["agent.shield_probe=furthest", "agent.shield_fast=true",
                                                            "agent.shield_fast_columns=shield", "agent.shield_columns=outer"]))
    inner = make_agent(inner_cfg)
    assert outer.shield_columns == LAY.outer_columns == (0, 4) and inner.shield_columns is None
    v = LAY.proprio_at("v_cmd")
    rows = []
    for unknown, speed in [((10 + 4, 15 + 4), 0.3),       # column 5's lines 13, 14: the outer window blind
                           ((10 + 3, 15 + 3), 0.3),       # column 4's: the inner one
                           ((20 + 0,), 0.45)]:            # column 1's line 15 at speed: the outer fast window
        o = np.asarray(_obs(known_arm=[k for k in range(25) if k not in unknown])).copy()
        o[v] = speed
        rows.append(o)
    obs = jnp.asarray(np.stack(rows))
    drives = jnp.zeros(len(rows), jnp.int32)
    np.testing.assert_array_equal(np.asarray(outer.shielded(drives, obs)), [FIRST_PROBE + 19, 0, FIRST_PROBE + 20])
    np.testing.assert_array_equal(np.asarray(inner.shielded(drives, obs)), [0, FIRST_PROBE + 18, 0])
    from jaxtrav.studies.gate_eps import acting_shield, eps_policy
    params = outer.init(jax.random.PRNGKey(0), N_OBS)
    p = dict(net=params, eps=jnp.float32(outer.eps), veto=jnp.bool_(True), shield=jnp.bool_(True))
    np.testing.assert_array_equal(
        np.asarray(eps_policy(dataclasses.replace(outer, shield=False), outer.veto_drop, 13, "furthest")(p, obs, None, None)),
        np.asarray(outer.policy()(params, obs, None, None)))
    assert acting_shield(outer, None, None)[3] == [[15, 10], [19, 14]]
    rl = RLRun(path=None, cfg=inner_cfg, seeds=(0,), params={}, agent=inner, versions={}, step=0)
    moved = with_acting_flags(rl, None, None, None, None, "outer")
    assert moved.agent.shield_columns == (0, 4) and moved.cfg.agent.shield_columns == "outer"
    assert with_acting_flags(moved, None, None, None, None, "inner").agent.shield_columns is None
    with pytest.raises(ValueError, match="--shield-columns"):
        with_acting_flags(rl, None, None, None, None, "middle")
    with pytest.raises(ConfigError, match="agent.shield_columns"):
        load(RLConfig, "configs/tiny.yaml", ["agent.shield_columns=middle"])
    with pytest.raises(ConfigError, match="agent.shield_columns.*track_shield"):
        load(RLConfig, "configs/tiny.yaml", ["agent.track_shield=false", *NO_FAST, "agent.shield_line=null",
                                             "agent.shield_probe=nearest", "agent.shield_columns=outer"])


def test_the_fast_window_reads_every_column_but_the_centre_with_shield_fast_columns_wide():
    """agent.shield_fast_columns wide: above 0.4 m/s the fast window reads DEM columns 1, 2, 4 and 5 (line 15's
    furthest probeable cell of the first blind column), the shield's own window below it is unchanged; the flag
    sets it, and off takes it with the fast window; without the fast window, or a bad name, fails naming the key."""
    from jaxtrav.agents.runner import RLConfig, make_agent
    from jaxtrav.agents.trained import RLRun, with_acting_flags
    from jaxtrav.config import ConfigError, load
    fast_cfg = load(RLConfig, "configs/tiny.yaml", ["agent.shield_probe=furthest", "agent.shield_fast=true",
                                                    "agent.shield_fast_columns=shield"])
    wide = make_agent(load(RLConfig, "configs/tiny.yaml", ["agent.shield_probe=furthest", "agent.shield_fast=true",
                                                           "agent.shield_fast_columns=wide"]))
    fast = make_agent(fast_cfg)
    assert wide.shield_fast_columns == LAY.wide_columns == (0, 1, 3, 4) and fast.shield_fast_columns is None
    v = LAY.proprio_at("v_cmd")
    rows = []
    for unknown, speed in [((20 + 4,), 0.45),             # column 5's line 15 at speed: only the wide window
                           ((20 + 4,), 0.40),             # and below the speed: neither
                           ((20 + 1,), 0.45),             # column 2's: both
                           ((10 + 1, 15 + 1), 0.30)]:     # column 2's lines 13, 14 slowly: the shield's own
        o = np.asarray(_obs(known_arm=[k for k in range(25) if k not in unknown])).copy()
        o[v] = speed
        rows.append(o)
    obs = jnp.asarray(np.stack(rows))
    drives = jnp.zeros(len(rows), jnp.int32)
    np.testing.assert_array_equal(np.asarray(wide.shielded(drives, obs)),
                                  [FIRST_PROBE + 24, 0, FIRST_PROBE + 21, FIRST_PROBE + 16])
    np.testing.assert_array_equal(np.asarray(fast.shielded(drives, obs)), [0, 0, FIRST_PROBE + 21, FIRST_PROBE + 16])
    from jaxtrav.studies.gate_eps import eps_policy
    params = wide.init(jax.random.PRNGKey(0), N_OBS)
    p = dict(net=params, eps=jnp.float32(wide.eps), veto=jnp.bool_(True), shield=jnp.bool_(True))
    np.testing.assert_array_equal(
        np.asarray(eps_policy(dataclasses.replace(wide, shield=False), wide.veto_drop, 13, "furthest")(p, obs, None, None)),
        np.asarray(wide.policy()(params, obs, None, None)))
    plain_cfg = load(RLConfig, "configs/tiny.yaml", ["agent.shield_probe=furthest", *NO_FAST])
    rl = RLRun(path=None, cfg=plain_cfg, seeds=(0,), params={}, agent=make_agent(plain_cfg), versions={}, step=0)
    on = with_acting_flags(rl, None, None, None, "on", None, "wide")
    assert on.agent.shield_fast_columns == (0, 1, 3, 4) and on.cfg.agent.shield_fast_columns == "wide"
    off = with_acting_flags(on, None, None, None, "off")
    assert off.agent.shield_fast is None and off.cfg.agent.shield_fast_columns == "shield"
    with pytest.raises(ConfigError, match="agent.shield_fast_columns"):
        with_acting_flags(rl, None, None, None, None, None, "wide")          # no fast window
    with pytest.raises(ValueError, match="--shield-fast-columns"):
        with_acting_flags(rl, None, None, None, "on", None, "all")
    with pytest.raises(ConfigError, match="agent.shield_fast_columns"):
        load(RLConfig, "configs/tiny.yaml", ["agent.shield_fast=false", "agent.shield_fast_columns=wide"])


def test_the_shield_can_probe_its_windows_furthest_cell():
    """agent.shield_probe furthest: a blind track's window (lines 13 and 14) is probed at line 14, so that the
    probe keeps the window known for its whole length of driving; where one cell of the window is known the
    track is not blind either way; the study's shield with the same probe is the agent's; a bad value or the
    probe without the shield fails naming the key."""
    from jaxtrav.agents.runner import RLConfig, make_agent
    from jaxtrav.config import ConfigError, load
    far = make_agent(load(RLConfig, "configs/tiny.yaml", ["agent.shield_probe=furthest"]))
    near = make_agent(load(RLConfig, "configs/tiny.yaml", ["agent.shield_probe=nearest"]))
    assert far.shield and far.shield_line == near.shield_line == 13 and far.shield_probe == "furthest"
    left, right = LAY.track_columns
    blind = _obs(known_arm=[k for k in range(25) if k not in (10 + left, 15 + left)])      # left: 13, 14 unknown
    right_blind = _obs(known_arm=[k for k in range(25) if k not in (10 + right, 15 + right)])
    one_known = _obs(known_arm=[k for k in range(25) if k not in (10 + left,)])            # line 14 known
    obs = jnp.stack([blind, right_blind, one_known])
    drives = jnp.zeros(3, jnp.int32)
    np.testing.assert_array_equal(np.asarray(far.shielded(drives, obs)),
                                  [FIRST_PROBE + 15 + left, FIRST_PROBE + 15 + right, 0])
    np.testing.assert_array_equal(np.asarray(near.shielded(drives, obs)),
                                  [FIRST_PROBE + 10 + left, FIRST_PROBE + 10 + right, 0])
    assert LAY.shield_cells(first_line=13, probe="furthest") == tuple(
        tuple(reversed(c)) for c in LAY.shield_cells(first_line=13))
    from jaxtrav.studies.gate_eps import acting_shield, eps_policy
    params = far.init(jax.random.PRNGKey(0), N_OBS)
    p = dict(net=params, eps=jnp.float32(far.eps), veto=jnp.bool_(far.veto_drop is not None), shield=jnp.bool_(True))
    np.testing.assert_array_equal(
        np.asarray(eps_policy(dataclasses.replace(far, shield=False), far.veto_drop, 13, "furthest")(p, obs, None, None)),
        np.asarray(far.policy()(params, obs, None, None)))
    assert acting_shield(near, None, None, "furthest")[2:] == ("furthest", [[16, 11], [18, 13]])
    with pytest.raises(ConfigError, match="agent.shield_probe"):
        load(RLConfig, "configs/tiny.yaml", ["agent.shield_probe=middle"])
    with pytest.raises(ConfigError, match="agent.shield_probe.*track_shield"):
        load(RLConfig, "configs/tiny.yaml", ["agent.track_shield=false", *NO_FAST, "agent.shield_line=null",
                                             "agent.shield_probe=furthest"])
    with pytest.raises(ValueError, match="probe"):
        LAY.shield_cells(probe="middle")


def test_learning_among_the_acting_configurations_never_values_or_explores_the_others():
    """With agent.learn_acting_configs the values every rule and target reads hold V at -inf, the behaviour
    policy never drives V even exploring every decision, and the TD loss stays finite; off, V is explored."""
    from jaxtrav.agents.runner import RLConfig, make_agent
    from jaxtrav.config import load
    cfg = load(RLConfig, "configs/tiny.yaml", ["agent.learn_acting_configs=true"])
    agent = make_agent(cfg)
    assert agent.learn_acting and agent.acting_configs == (0, 2, 3)
    params = agent.init(jax.random.PRNGKey(0), N_OBS)
    obs = jnp.asarray(np.stack([with_cell(12, 0.0)] * 64))
    q = agent.values(params, obs)[0]
    assert bool(jnp.all(jnp.isneginf(q[:, 1]))) and bool(jnp.all(jnp.isfinite(q[:, [0, 2, 3]])))
    burst = jnp.zeros(64, jnp.int32)
    acts = np.concatenate([np.asarray(dqn.behaviour_action(agent, cfg.agent, params, obs, burst,
                                                           jax.random.PRNGKey(k), 1.0, 0.0)[0]) for k in range(8)])
    drives = acts[acts < N_CONFIGS]
    assert drives.size > 50 and 1 not in drives and set(drives) == {0, 2, 3}
    free = make_agent(load(RLConfig, "configs/tiny.yaml"))
    acts = np.concatenate([np.asarray(dqn.behaviour_action(free, cfg.agent, params, obs, burst,
                                                           jax.random.PRNGKey(k), 1.0, 0.0)[0]) for k in range(8)])
    assert 1 in acts
    batch = {"obs": obs, "action": jnp.full(64, 2, jnp.int32),        # drives in L
             "reward": jnp.zeros(64), "next_obs": obs, "discount": jnp.full(64, 0.9)}
    loss, _ = dqn.td_loss(agent, params, params, batch)
    assert bool(jnp.isfinite(loss))
