"""Distillation: the student's raw input is the robot's sensing (NaN where unknown) and carries the same
information as the teacher's observation; DAgger labels the states the student itself visits; a tiny
end-to-end run writes the run directory with closed-loop teacher-vs-student results."""
import dataclasses
import json

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from jaxtrav.agents.qat import Agent
from jaxtrav.config import STALL_CURRENT, STALL_SPEED, ConfigError, SimConfig, load, to_dict
from jaxtrav.distill.dagger import (
    DistillConfig,
    DistillError,
    Teacher,
    build_collect,
    decision_stats,
    distill,
    load_student,
    save_student,
)
from jaxtrav.distill.sense import hide_cells
from jaxtrav.distill.student import Student, to_numpy
from jaxtrav.env.traverse import FIRST_PROBE, STOP
from jaxtrav.sensing.observation import PROPRIO_NAMES, ObsSpec, current_unit, to_observation
from jaxtrav.terrain import split_families

SIM = SimConfig()
LAY = ObsSpec.of(SIM.sensing)
CONFIG_U = LAY.proprio_slice.start + PROPRIO_NAMES.index("config_U")   # U's one-hot in the raw input
TINY = {"num_envs": 4, "steps_per_round": 3, "rounds": 2, "beta_start": 1.0, "beta_decay": 0.0,
        "updates_per_round": 20, "batch_size": 16, "augment": 0.5, "eval_steps": 3, "recorded": 16,
        "save_dataset": True, "eval": {"per_family": 1, "suite": "val", "episodes_per_terrain": 1},
        "hazard_veto": True,     # the teacher has none: the override reaches the student and its record
        "v_veto_rise": 0.08,     # nor a rise: likewise, its drop kept
        "stall": True,           # nor the stall rule: likewise, at config.STALL_SPEED and its agent.stall_current
        "acting_configs": ["I", "L", "U"],   # it acts in all four, from the tracks' plane: likewise, V left out
        "veto_reference": "contact",         # and the vetoes' heights from its robot's lowest contact
        "stall_escape": "U",                 # and a stall drives the best other configuration: likewise, U
        "shield_fast": True,                 # and its shield has no fast window: likewise, above 0.4 m/s
        "shield_fast_columns": "wide"}       # on every column but the centre line's, as the default


def _teacher():
    """A random teacher (small networks): the mechanics do not depend on its quality. It acts with the track
    shield, its window from line 12 probed at its furthest cell, and the V veto's drop, which the student then
    computes too (with the rise the distillation config adds)."""
    from jaxtrav.agents.runner import RLConfig
    agent = Agent.make(SIM.sensing, (32,), (16,), shield=True, shield_line=12, shield_probe="furthest",
                       v_veto_drop=0.25)
    params = agent.init(jax.random.PRNGKey(1), 2 * LAY.n_dem + LAY.n_arm + 18)
    return Teacher("tests/random_teacher", 0, RLConfig(sim=SIM), agent, params, {})


def test_config_file_loads_and_errors_name_the_key():
    cfg = load(DistillConfig, "configs/distill.yaml")
    assert cfg.job == "distill" and cfg.teacher == "checkpoints/rl_quick"
    assert Student(LAY, cfg.hidden).n_params() <= cfg.max_params <= 20000
    with pytest.raises(ConfigError, match="'hidden'.*parameters"):
        load(DistillConfig, None, ["hidden=[256, 256]"])
    with pytest.raises(ConfigError, match="'bogus'"):
        load(DistillConfig, None, ["bogus=1"])
    with pytest.raises(ConfigError, match="'beta_decay'"):
        load(DistillConfig, None, ["beta_decay=2"])
    with pytest.raises(ConfigError, match="'eval.suite'"):
        load(DistillConfig, None, ["eval.suite=nope"])
    for key in ("v_veto_drop", "v_veto_rise"):
        with pytest.raises(ConfigError, match=f"'{key}'"):
            load(DistillConfig, None, [f"{key}=-0.1"])
    with pytest.raises(ConfigError, match="'stall'"):
        load(DistillConfig, None, ["stall=0.1"])
    assert load(DistillConfig, None, ["stall=false"]).stall is False and load(DistillConfig, None, []).stall is None
    for bad in ('["I", "X"]', '["I", "I"]', "[]", "I", "[1, 2]"):
        with pytest.raises(ConfigError, match="'acting_configs'"):
            load(DistillConfig, None, [f"acting_configs={bad}"])
    for bad in ("ground", "true", "[contact]"):
        with pytest.raises(ConfigError, match="'veto_reference'"):
            load(DistillConfig, None, [f"veto_reference={bad}"])
    ok = load(DistillConfig, None, ["acting_configs=[U, I]", "veto_reference=contact"])
    assert (ok.acting_configs, ok.veto_reference) == (["U", "I"], "contact")
    assert (load(DistillConfig, None, []).acting_configs, load(DistillConfig, None, []).veto_reference) == (None, None)
    assert load(DistillConfig, None, ["teacher=checkpoints/x"]).out_dir().as_posix() == "checkpoints/x_student"


def test_distill_config_stall_escape_names_its_key():
    """``stall_escape``: null (as the teacher acts), best or a configuration's name, one of ``acting_configs``
    where they are set, and not with the stall rule off; anything else is a ConfigError naming the key."""
    assert load(DistillConfig, None, []).stall_escape is None
    for ok in (["stall_escape=U"], ["stall_escape=best", "stall=false"], ["stall_escape=L", "acting_configs=[I, L]"],
               ["stall_escape=V", "stall=true"]):
        assert load(DistillConfig, None, ok).stall_escape == ok[0].split("=")[1]
    for bad in (["stall_escape=X"], ["stall_escape=u"], ["stall_escape=[U]"], ["stall_escape=true"],
                ["stall_escape=V", "acting_configs=[I, L, U]"], ["stall_escape=U", "stall=false"]):
        with pytest.raises(ConfigError, match="'stall_escape'"):
            load(DistillConfig, None, bad)


def test_student_size_and_nan_handling():
    st = Student(LAY, (64, 32))
    assert st.n_params() == 18686 and st.sizes() == [243, 64, 32, 30]
    net = st.init(jax.random.PRNGKey(0))
    x = jnp.full((3, LAY.n_inputs), jnp.nan).at[:, LAY.n_dem:].set(0.0)    # nothing known
    q, g, qc, m = st.heads(net, st.default_norm(), x)
    assert np.isfinite(np.asarray(q)).all() and np.isfinite(np.asarray(g)).all() and np.isfinite(np.asarray(qc)).all()
    assert np.asarray(m).all()                                               # every arm cell probeable
    x = x.at[:, LAY.failed_slice.start + 2].set(1.0)                         # cell 2 failed: not probeable
    assert not np.asarray(st.heads(net, st.default_norm(), x)[3])[:, 2].any()


def test_raw_input_is_the_sensing_and_rebuilds_the_teachers_observation(native_env):
    env = native_env.env
    b = len(env.bank)
    sense = jax.jit(jax.vmap(env.sense))
    st = native_env.vreset(jax.random.split(jax.random.PRNGKey(4), b))
    for a in (None, FIRST_PROBE + 12, 2):
        if a is not None:
            st = native_env.vstep(st, jnp.full(b, a, jnp.int32))
        x = np.asarray(sense(st.pipeline_state))
        obs = np.asarray(st.obs)
        assert x.shape == (b, 143)
        known = obs[:, LAY.n_dem:2 * LAY.n_dem] > 0.5
        np.testing.assert_array_equal(~np.isnan(x[:, :LAY.n_dem]), known)      # NaN exactly where unknown
        np.testing.assert_array_equal(x[:, LAY.failed_slice], obs[:, 2 * LAY.n_dem:2 * LAY.n_dem + LAY.n_arm])
        np.testing.assert_allclose(np.asarray(to_observation(env.cfg, jnp.asarray(x))), obs, atol=1e-6)
        np.testing.assert_array_equal(np.asarray(LAY.input_probe_mask(x)),
                                      np.asarray(Agent.make(SIM.sensing).layout.probe_mask(jnp.asarray(obs))))
        assert np.isnan(x).any()


def test_hide_cells_only_adds_unknown_cells():
    from jaxtrav.distill.testvec import synthetic_inputs
    x = synthetic_inputs(LAY, 64, seed=2)
    hide = jax.jit(lambda x, k: hide_cells(LAY, SIM.sensing.front_first_line, x, k))
    xa = np.asarray(hide(jnp.asarray(x), jax.random.PRNGKey(0)))
    was, now = np.isnan(x[:, :LAY.n_dem]), np.isnan(xa[:, :LAY.n_dem])
    assert (now | ~was).all() and (now & ~was).any(1).mean() > 0.5      # never reveals, usually hides more
    keep = ~now
    np.testing.assert_array_equal(xa[:, :LAY.n_dem][keep], x[:, :LAY.n_dem][keep])
    np.testing.assert_array_equal(xa[:, LAY.n_dem:], x[:, LAY.n_dem:])


def test_decision_stats():
    t = np.array([0, 1, STOP, FIRST_PROBE, FIRST_PROBE + 3, FIRST_PROBE])
    s = np.array([0, 2, STOP, FIRST_PROBE, FIRST_PROBE + 1, 3])
    d = decision_stats(s, t)
    assert d["agreement"] == pytest.approx(3 / 6)
    assert d["probe_recall"] == pytest.approx(2 / 3) and d["probe_precision"] == pytest.approx(1.0)
    assert d["same_cell_when_both_probe"] == pytest.approx(0.5) and d["stop_recall"] == 1.0


@pytest.fixture(scope="module")
def tiny_run(native_env, tmp_path_factory):
    out = tmp_path_factory.mktemp("student")
    cfg = load(DistillConfig, None, [f"{k}={json.dumps(v)}" for k, v in TINY.items()] + [f"out={out}"])
    teacher = _teacher()
    summary = distill(cfg, teacher=teacher, out=out, log=lambda m: None, env=native_env.env)
    return {"cfg": cfg, "out": out, "summary": summary, "teacher": teacher, "env": native_env.env}


def test_dagger_labels_the_states_the_student_visits(tiny_run):
    """Round 0 is the teacher's (beta 1), round 1 the student's own (beta 0): the dataset grows by each
    round's visited states plus their augmented copies, and in round 1 every decision taken was the
    student's, on exactly the states recorded, each labelled by the teacher."""
    out, cfg = tiny_run["out"], tiny_run["cfg"]
    d = np.load(out / "dataset.npz")
    per_round = cfg.num_envs * cfg.steps_per_round
    n_aug = round(cfg.augment * per_round)
    rows = [json.loads(line) for line in (out / "metrics.jsonl").read_text().splitlines()]
    assert [r["dataset"] for r in rows] == [per_round + n_aug, 2 * (per_round + n_aug)]
    visited = ~d["augmented"]
    r0, r1 = visited & (d["round"] == 0), visited & (d["round"] == 1)
    assert r0.sum() == r1.sum() == per_round
    assert not d["student_acted"][r0].any() and d["student_acted"][r1].all()
    np.testing.assert_array_equal(d["action"][r0], d["a_teacher"][r0])
    np.testing.assert_array_equal(d["action"][r1], d["a_student"][r1])
    assert (d["action"][~visited] == -1).all()
    # teacher labels of the recorded states: recompute them from the raw inputs
    t = tiny_run["teacher"]
    q, g, qc, _ = t.agent.heads(t.params, to_observation(SIM, jnp.asarray(d["x"])))
    np.testing.assert_allclose(np.asarray(q), d["q"], atol=1e-5)
    np.testing.assert_allclose(np.asarray(g), d["gate"], atol=1e-5)
    np.testing.assert_allclose(np.asarray(qc), d["q_cells"], atol=1e-5)
    assert rows[1]["student_share"] == 1.0 and rows[0]["student_share"] == 0.0


def test_collect_with_beta_zero_runs_the_students_decisions(tiny_run):
    env, teacher = tiny_run["env"], tiny_run["teacher"]
    st, net, norm, _ = load_student(tiny_run["out"])
    cfg = tiny_run["cfg"]
    n_aug = round(cfg.augment * cfg.num_envs * cfg.steps_per_round)
    reset, collect = build_collect(env, teacher.agent, st, cfg.num_envs, cfg.steps_per_round, n_aug)
    s0 = reset(jax.random.PRNGKey(9))
    _, data, aug, _ = collect(net, norm, teacher.params, s0, jax.random.PRNGKey(1), 0.0)
    assert aug["x"].shape == (n_aug, LAY.n_inputs)
    again = np.asarray(st.act(net, norm, jnp.asarray(data["x"])))
    np.testing.assert_array_equal(np.asarray(data["action"]), again)        # the student drove
    assert np.asarray(data["student_acted"]).all()


def test_run_directory_and_side_by_side_eval(tiny_run):
    out, s = tiny_run["out"], tiny_run["summary"]
    for f in ("student.npz", "config.json", "metrics.jsonl", "eval.json", "recorded_inputs.npz"):
        assert (out / f).exists(), f
    rec = json.loads((out / "config.json").read_text())
    assert rec["student"]["params"] == 18686 and rec["teacher"]["run"] == "tests/random_teacher"
    assert rec["config"]["job"] == "distill" and "versions" in rec
    ev = json.loads((out / "eval.json").read_text())
    assert set(ev) >= {"teacher", "student", "retention"}
    val_families = split_families(SIM.terrain, "val")          # one episode a val terrain, one terrain a family
    assert ev["teacher"]["overall"]["episodes"] == ev["student"]["overall"]["episodes"] == len(val_families)
    assert set(ev["teacher"]["per_family"]) == set(val_families)
    r = ev["retention"]
    assert r["unsafe_student"] == ev["student"]["overall"]["unsafe_moves"] and "success_ratio" in r
    assert r["success_teacher"] == ev["teacher"]["overall"]["success_rate"]
    assert s["retention"] == r
    st, net, norm, _ = load_student(out)
    assert rec["student"]["veto_drop"] == st.veto_drop == SIM.terrain.hazard_drop
    assert rec["student"]["shield"] is True and st.shield                  # the teacher's shield, recorded
    assert rec["student"]["shield_line"] == st.shield_line == 12
    assert rec["student"]["shield_probe"] == st.shield_probe == "furthest"
    assert rec["student"]["v_veto_drop"] == st.v_veto_drop == 0.25            # the teacher's V veto, recorded
    assert rec["student"]["v_veto_rise"] == st.v_veto_rise == 0.08
    from jaxtrav.distill.evaluate import as_distilled           # evaluate's teacher acts as its student was
    t = as_distilled(tiny_run["teacher"], st)                   # distilled: with the config's added rise
    assert (t.agent.v_veto_drop, t.agent.v_veto_rise) == (0.25, 0.08) and tiny_run["teacher"].agent.v_veto_rise is None
    # the config's stall rule, recorded in N m, and evaluate's teacher acting with it in observation units
    assert rec["student"]["stall_speed"] == st.stall_speed == STALL_SPEED
    assert rec["student"]["stall_current"] == st.stall_current == STALL_CURRENT
    assert t.agent.stall_speed == STALL_SPEED and tiny_run["teacher"].agent.stall_speed is None
    assert t.agent.stall_current == pytest.approx(STALL_CURRENT / current_unit(SIM))
    # the config's acting configurations and the vetoes' plane, recorded by name with the contact's geometry,
    # and evaluate's teacher acting with them
    from jaxtrav.agents.runner import lowest_contact
    assert rec["student"]["acting_configs"] == ["I", "L", "U"] and st.acting_configs == (0, 2, 3)
    assert rec["student"]["veto_reference"] == "contact" and st.contact == lowest_contact(SIM)
    assert rec["student"]["contact"] == {"roller_s": list(st.contact.roller_s),
                                         "roller_excess": list(st.contact.roller_excess)}
    assert (t.agent.acting_configs, t.agent.contact) == (st.acting_configs, st.contact)
    assert (tuple(t.cfg.agent.acting_configs), t.cfg.agent.veto_reference) == (("I", "L", "U"), "contact")
    assert tiny_run["teacher"].agent.acting_configs is None and tiny_run["teacher"].agent.contact is None
    # the config's stall escape, recorded by name, and evaluate's teacher acting with it
    assert rec["student"]["stall_escape"] == "U" and st.stall_escape == 3
    assert (t.agent.stall_escape, t.cfg.agent.stall_escape) == (3, "U")
    assert tiny_run["teacher"].agent.stall_escape is None
    # the config's fast window, recorded in m/s, and evaluate's teacher acting with it
    assert rec["student"]["shield_fast"] == st.shield_fast == pytest.approx(0.4)
    assert t.agent.shield_fast == pytest.approx(0.4) and t.cfg.agent.shield_fast
    assert tiny_run["teacher"].agent.shield_fast is None
    assert rec["student"]["shield_fast_columns"] == [0, 1, 3, 4] and st.shield_fast_columns == (0, 1, 3, 4)
    assert t.agent.shield_fast_columns == (0, 1, 3, 4) and t.cfg.agent.shield_fast_columns == "wide"
    z = np.load(out / "recorded_inputs.npz")
    np.testing.assert_allclose(np.asarray(st.heads(net, norm, jnp.asarray(z["x"]))[0]), z["q_configs"], atol=1e-6)
    np.testing.assert_array_equal(np.asarray(st.act(net, norm, jnp.asarray(z["x"]))), z["action"])   # veto, shield
    with pytest.raises(DistillError, match="already holds a run"):
        distill(tiny_run["cfg"], teacher=tiny_run["teacher"], out=out, log=lambda m: None)


def test_the_teacher_with_the_stall_rule_and_its_student_leave_out_the_same_configuration():
    """Teacher.with_stall gives the agent the stall current in the observation's units: on the same inputs
    its choice (after its V veto) is the student's, which reads the raw input in N m, and the stall rule
    leaves a configuration out of it in some rows; the speed and the current are checked by key."""
    from jaxtrav.agents.qat import without_stalled
    from jaxtrav.distill.testvec import synthetic_inputs
    t = _teacher()
    s = t.with_stall(STALL_SPEED)
    assert t.agent.stall_speed is None and s.agent.stall_speed == STALL_SPEED        # t unchanged
    assert s.agent.stall_current == pytest.approx(STALL_CURRENT / current_unit(SIM))
    assert t.with_stall(0.2, 3.0).agent.stall_current == pytest.approx(3.0 / current_unit(SIM))
    assert s.with_stall(None).agent.stall_speed is None
    for bad, key in (((1.5,), "agent.stall_speed"), ((0.1, -1.0), "agent.stall_current")):
        with pytest.raises(ConfigError, match=key):
            t.with_stall(*bad)
    x = synthetic_inputs(LAY, 256, seed=29)
    p = LAY.proprio_slice.start
    x[::2, p + 4:p + 6] = np.random.default_rng(1).uniform(0.0, 2.4, (128, 2))      # main tracks about the current
    x[::3, p + 2] = 0.0                                                             # more rows at a standstill
    q = jnp.asarray(np.random.default_rng(0).normal(size=(len(x), 4)), jnp.float32)
    obs = to_observation(SIM, jnp.asarray(x))
    on_obs = np.asarray(s.agent.choosable(q, obs))
    xj = jnp.asarray(x)
    on_x = np.asarray(without_stalled(t.agent.choosable(q, obs), LAY.input_stalled(xj, STALL_SPEED, STALL_CURRENT),
                                      LAY.input_config_onehot(xj)))
    np.testing.assert_array_equal(on_x, on_obs)
    out = np.isinf(on_obs) & ~np.isinf(np.asarray(t.agent.choosable(q, obs)))
    assert 0 < out.any(1).sum() < len(x) and (out.sum(1) <= 1).all()
    assert (out.argmax(1) == x[:, p + 10:p + 14].argmax(1))[out.any(1)].all()     # the configuration driven


def saved_pre_rule_student(tmp_path):
    """(student, params, norm, record, the student loaded back) of a record written before the stall rule and
    the acting rules: no keys for either."""
    st = Student(LAY, (8,))
    net, norm = to_numpy(st.init(jax.random.PRNGKey(0))), st.default_norm()
    rec = {"job": "distill", "sensing": to_dict(SIM.sensing), "teacher": {"run": None, "seed": 0},
           "student": {"hidden": [8], "eps": st.eps}}
    save_student(tmp_path / "old", net, norm, rec)
    return st, net, norm, rec, load_student(tmp_path / "old")[0]


def test_a_student_record_without_the_stall_keys_has_no_stall_rule(tmp_path):
    st, net, norm, rec, old = saved_pre_rule_student(tmp_path)
    assert old.stall_speed is None and old.v_veto_drop is None
    rec["student"].update(stall_speed=0.2, stall_current=2.5)
    save_student(tmp_path / "new", net, norm, rec)
    new = load_student(tmp_path / "new")[0]
    assert (new.stall_speed, new.stall_current) == (0.2, 2.5)


def test_evaluate_stall_flag_sets_teacher_and_student_alike():
    """``--stall``: run as the student's record, on (at its speed and current, or config.STALL_SPEED and the
    teacher's agent.stall_current where it has none) or off, the teacher with the student."""
    from jaxtrav.distill.evaluate import as_distilled, stall_line, with_stall_flag
    t = _teacher()
    unit = current_unit(SIM)
    for st, flag, speed, current in ((Student(LAY, (8,)), "run", None, None),
                                     (Student(LAY, (8,)), "on", STALL_SPEED, STALL_CURRENT),
                                     (Student(LAY, (8,)), "off", None, None),
                                     (Student(LAY, (8,), stall_speed=0.2, stall_current=2.0), "run", 0.2, 2.0),
                                     (Student(LAY, (8,), stall_speed=0.2, stall_current=2.0), "on", 0.2, 2.0),
                                     (Student(LAY, (8,), stall_speed=0.2, stall_current=2.0), "off", None, None)):
        tt, ss = with_stall_flag(as_distilled(t, st), st, flag)
        assert tt.agent.stall_speed == ss.stall_speed == speed, (flag, st.stall_speed)
        assert current is None or (ss.stall_current == current
                                   and tt.agent.stall_current == pytest.approx(current / unit))
        assert stall_line(ss).startswith("stall rule: on" if speed else "stall rule: off")
    with pytest.raises(ValueError, match="--stall"):
        with_stall_flag(t, Student(LAY, (8,)), "maybe")


def student_acts_as_agent(teacher, x: np.ndarray, seed: int):
    """The student of ``teacher``'s rule (:func:`jaxtrav.distill.dagger.student_of`) on the raw inputs x [N, n] and
    the teacher's agent on their observations, both from the same random heads: asserts they act alike and returns
    (heads, obs, the actions [N])."""
    from jaxtrav.distill.dagger import student_of
    rng = np.random.default_rng(seed)
    heads = (jnp.asarray(rng.normal(0.3, 1.0, (len(x), 4)), jnp.float32),
             jnp.asarray(rng.normal(0.0, 0.5, len(x)), jnp.float32),
             jnp.asarray(rng.normal(size=(len(x), LAY.n_arm)), jnp.float32), LAY.input_probe_mask(jnp.asarray(x)))
    obs = to_observation(SIM, jnp.asarray(x))
    on_x = np.asarray(student_of(teacher, (8,)).acting(*heads, jnp.asarray(x)))
    np.testing.assert_array_equal(on_x, np.asarray(teacher.agent.acting(*heads, obs)))
    return heads, obs, on_x


def test_the_teacher_with_the_acting_rule_and_its_student_act_alike():
    """Teacher.with_acting gives the agent the acting configurations as indices and the lowest contact of its
    robot, its config in step (names and plane), and a bad value fails naming the key; the student built from
    that agent's fields acts as the agent on the same states and heads, and each rule changes some actions
    (in U over known steps, and where the network ranks V first)."""
    from jaxtrav.agents.runner import lowest_contact
    from jaxtrav.distill.testvec import posed_inputs, synthetic_inputs
    t = _teacher().with_hazard_veto(True)
    s = t.with_acting(["I", "L", "U"], "contact")
    assert t.agent.acting_configs is None and t.agent.contact is None                  # t unchanged
    assert s.agent.acting_configs == (0, 2, 3) and s.agent.contact == lowest_contact(SIM)
    assert (s.cfg.agent.acting_configs, s.cfg.agent.veto_reference) == (("I", "L", "U"), "contact")
    back = s.with_acting(("I", "V", "L", "U"), "tracks")
    assert back.agent.acting_configs is None and back.agent.contact is None
    for bad, key in (((["I", "X"], "tracks"), "agent.acting_configs"), (([], "tracks"), "agent.acting_configs"),
                     ((["I"], "ground"), "agent.veto_reference")):
        with pytest.raises(ConfigError, match=key):
            t.with_acting(*bad)
    a = s.agent
    x = np.concatenate([synthetic_inputs(LAY, 256, seed=31), posed_inputs(LAY, 192, seed=33,
                                                                           steps=(-0.05, -0.30, -0.50))])
    heads, obs, on_x = student_acts_as_agent(s, x, seed=3)
    for off in (t.agent, dataclasses.replace(a, acting_configs=None), dataclasses.replace(a, contact=None)):
        assert (np.asarray(off.acting(*heads, obs)) != on_x).sum() >= 8


def test_a_student_record_without_the_acting_keys_acts_in_all_four_from_the_tracks(tmp_path):
    """A record distilled before the acting configurations and the vetoes' plane loads with all four and the
    tracks' plane; one with them loads them (the contact's geometry as recorded); a malformed one is a
    DistillError naming the entry."""
    from jaxtrav.distill.dagger import acting_record
    st, net, norm, rec, old = saved_pre_rule_student(tmp_path)
    assert old.acting_configs is None and old.contact is None
    assert acting_record(old) == {"acting_configs": ["I", "V", "L", "U"], "veto_reference": "tracks", "contact": None,
                                  "stall_escape": "best"}
    geo = {"roller_s": [0.1, 0.2], "roller_excess": [0.004, -0.002]}
    rec["student"].update(acting_configs=["U", "I"], veto_reference="contact", contact=geo)
    save_student(tmp_path / "new", net, norm, rec)
    new = load_student(tmp_path / "new")[0]
    assert new.acting_configs == (0, 3) and new.contact.roller_s == (0.1, 0.2)
    assert new.contact.roller_excess == (0.004, -0.002) and acting_record(new)["contact"] == geo
    for bad, what in (({"acting_configs": ["X"]}, "student.acting_configs"),
                      ({"veto_reference": "ground"}, "student.veto_reference"),
                      ({"contact": None}, "student.contact"), ({"contact": {"roller_s": [0.1]}}, "student.contact"),
                      ({"contact": {**geo, "roller_excess": [0.0]}}, "student.contact")):
        save_student(tmp_path / "bad", net, norm, {**rec, "student": {**rec["student"], **bad}})
        with pytest.raises(DistillError, match=what):
            load_student(tmp_path / "bad")


def test_the_teacher_with_the_stall_escape_and_its_student_act_alike():
    """Teacher.with_acting gives the agent the stall escape as an index, its config in step (the name);
    Teacher.with_stall without the rule makes it ``best`` in both; an escape outside the acting configurations
    or without the stall rule fails naming the key. The student built from that agent's fields acts as the agent
    on the same states and heads (stalled in each configuration, and not), and the escape changes some actions."""
    from jaxtrav.distill.testvec import stalled_inputs, synthetic_inputs
    t = _teacher().with_stall(STALL_SPEED)
    s = t.with_acting(["I", "L", "U"], "tracks", "U")
    assert t.agent.stall_escape is None and t.cfg.agent.stall_escape == "best"            # t unchanged
    assert (s.agent.stall_escape, s.cfg.agent.stall_escape) == (3, "U")
    assert s.with_acting(["I", "L", "U"], "tracks").agent.stall_escape == 3               # None: the teacher's own
    back = s.with_acting(["I", "L", "U"], "tracks", "best")
    assert (back.agent.stall_escape, back.cfg.agent.stall_escape) == (None, "best")
    off = s.with_stall(None)                                     # no stall rule: nowhere it drives
    assert (off.agent.stall_escape, off.cfg.agent.stall_escape, off.agent.stall_speed) == (None, "best", None)
    assert s.with_stall(0.2).agent.stall_escape == 3            # another speed keeps it
    for teacher, args in ((t, (["I", "L"], "tracks", "U")), (s, (["I", "L"], "tracks")), (t, (["I"], "tracks", "X")),
                          (_teacher(), (["I", "L", "U"], "tracks", "U"))):
        with pytest.raises(ConfigError, match="agent.stall_escape"):
            teacher.with_acting(*args)
    x = np.concatenate([stalled_inputs(LAY, 128, seed=35), synthetic_inputs(LAY, 128, seed=37)])
    heads, obs, on_x = student_acts_as_agent(s, x, seed=5)
    assert (np.asarray(back.agent.acting(*heads, obs)) != on_x).sum() >= 8


def test_a_student_record_without_the_stall_escape_drives_the_best_other_one(tmp_path):
    """A record distilled before the stall escape loads with none (``best``); one with it loads its index; a
    malformed one (no configuration, one the rule leaves out, or no stall rule) is a DistillError naming it."""
    from jaxtrav.distill.dagger import acting_record
    st, net, norm, rec, old = saved_pre_rule_student(tmp_path)
    assert old.stall_escape is None and acting_record(old)["stall_escape"] == "best"
    rec["student"].update(stall_speed=0.2, stall_current=2.5)
    save_student(tmp_path / "stall", net, norm, rec)
    assert load_student(tmp_path / "stall")[0].stall_escape is None        # the stall rule, still no escape
    rec["student"].update(stall_escape="U")
    save_student(tmp_path / "new", net, norm, rec)
    new = load_student(tmp_path / "new")[0]
    assert new.stall_escape == 3 and acting_record(new)["stall_escape"] == "U"
    assert load_student(tmp_path / "new")[3]["student"]["stall_escape"] == "U"
    for bad in ({"stall_escape": "X"}, {"stall_escape": "V", "acting_configs": ["I", "L", "U"]},
                {"stall_escape": None}, {"stall_escape": "U", "stall_speed": None}):
        save_student(tmp_path / "bad", net, norm, {**rec, "student": {**rec["student"], **bad}})
        with pytest.raises(DistillError, match="stall_escape"):
            load_student(tmp_path / "bad")


def test_evaluate_stall_escape_flag_sets_teacher_and_student_alike():
    """``--stall-escape``: run as the student's record, best or a configuration's name, the teacher with the
    student; ``--stall off`` leaves no escape; a bad value, or an escape without the stall rule, names its flag,
    and one the acting configurations leave out its key."""
    from jaxtrav.distill.evaluate import as_distilled, stall_line, with_acting_flags, with_stall_flag
    t = _teacher()
    escaping = Student(LAY, (8,), stall_speed=0.2, stall_current=2.0, acting_configs=(0, 2, 3), stall_escape=3)
    for st, flag, want in ((escaping, "run", 3), (escaping, "best", None), (escaping, "L", 2),
                           (Student(LAY, (8,), stall_speed=0.2, stall_current=2.0), "run", None),
                           (Student(LAY, (8,), stall_speed=0.2, stall_current=2.0), "U", 3)):
        tt, ss = with_acting_flags(as_distilled(t, st), st, "run", "run", flag)
        assert tt.agent.stall_escape == ss.stall_escape == want, (flag, st.stall_escape)
        assert tt.cfg.agent.stall_escape == ("best" if want is None else "IVLU"[want])
        assert ("a stall drives" in stall_line(ss)) == (want is not None)
    assert as_distilled(t, escaping).agent.stall_escape == 3           # run: as the student was distilled
    tt, ss = with_stall_flag(as_distilled(t, escaping), escaping, "off")
    assert tt.agent.stall_escape is ss.stall_escape is None and tt.cfg.agent.stall_escape == "best"
    assert with_acting_flags(tt, ss, "run", "run", "run")[1].stall_escape is None
    for st, flag in ((escaping, "X"), (Student(LAY, (8,)), "U"), (ss, "U")):
        with pytest.raises(ValueError, match="--stall-escape"):
            with_acting_flags(as_distilled(t, st), st, "run", "run", flag)
    with pytest.raises(ConfigError, match="agent.stall_escape"):
        with_acting_flags(as_distilled(t, escaping), escaping, "I,L", "run")      # the recorded U left out


def test_distill_config_stall_hold_names_its_key():
    """``stall_hold``: null (as the teacher acts), false (no hold) or a fraction in (0, 1], not where the escape is
    best or the stall rule off; anything else is a ConfigError naming the key."""
    assert load(DistillConfig, None, []).stall_hold is None
    for ok, want in ((["stall_hold=0.5"], 0.5), (["stall_hold=false"], False), (["stall_hold=1", "stall_escape=U"], 1),
                     (["stall_hold=false", "stall_escape=best"], False)):
        assert load(DistillConfig, None, ok).stall_hold == want
    for bad in (["stall_hold=0"], ["stall_hold=1.5"], ["stall_hold=true"], ["stall_hold=U"],
                ["stall_hold=0.5", "stall_escape=best"], ["stall_hold=0.5", "stall=false"]):
        with pytest.raises(ConfigError, match="'stall_hold'"):
            load(DistillConfig, None, bad)


def test_the_teacher_holding_its_stall_escape_and_its_student_act_alike():
    """Teacher.with_stall_hold gives the agent the hold, its config in step; with the escape best or the stall rule
    off it is none in both, and a hold without an escape, or out of (0, 1], fails naming the key. The student built
    from that agent's fields (:func:`jaxtrav.distill.dagger.student_of`) acts as the agent on the same states and
    heads, and otherwise than without the hold in some rows; on values ranking V, L, I, U (V left out) both drive U
    in U while slower than the hold, stalled or not, and L at speed, where the student without the hold drives L."""
    from jaxtrav.distill.dagger import student_of
    from jaxtrav.distill.testvec import held_inputs, synthetic_inputs
    t = _teacher().with_stall(STALL_SPEED).with_acting(["I", "L", "U"], "tracks", "U")
    h = t.with_stall_hold(0.5)
    assert t.agent.stall_hold is t.cfg.agent.stall_hold is None                      # t unchanged
    assert (h.agent.stall_hold, h.cfg.agent.stall_hold, student_of(h, (8,)).stall_hold) == (0.5, 0.5, 0.5)
    assert h.with_acting(["I", "L", "U"], "tracks", "L").agent.stall_hold == 0.5      # it holds the new escape
    back = h.with_acting(["I", "L", "U"], "tracks", "best")
    assert back.agent.stall_hold is back.cfg.agent.stall_hold is None                # nothing to hold
    off = h.with_stall(None)
    assert off.agent.stall_hold is off.cfg.agent.stall_hold is None
    assert h.with_stall_hold(None).agent.stall_hold is None
    for teacher, hold in ((back, 0.5), (t, 1.5), (t, 0.0)):
        with pytest.raises(ConfigError, match="agent.stall_hold"):
            teacher.with_stall_hold(hold)
    x = np.concatenate([held_inputs(LAY, 160, seed=71), synthetic_inputs(LAY, 128, seed=73)])
    heads, obs, on_x = student_acts_as_agent(h, x, seed=7)
    assert (np.asarray(t.agent.acting(*heads, obs)) != on_x).sum() >= 8
    xs = held_inputs(LAY, 40, seed=75)
    q = jnp.tile(jnp.asarray([[0.5, 0.9, 0.8, 0.1]], jnp.float32), (40, 1))
    fixed = (q, jnp.full(40, -9.0), jnp.zeros((40, LAY.n_arm)), jnp.zeros((40, LAY.n_arm), bool))
    i = np.arange(40)                                  # held_inputs: slow at its first three speeds, stalled at
    in_u, slow, stalled = xs[:, CONFIG_U] > 0.5, (i // 4) % 5 < 3, ((i // 4) % 5 == 0) & ((i // 20) % 2 == 0)  # 0
    student = student_of(h, (8,))
    a = np.asarray(student.acting(*fixed, jnp.asarray(xs)))
    np.testing.assert_array_equal(a, np.where((in_u & slow) | stalled, 3, 2))   # stalled elsewhere: the escape
    np.testing.assert_array_equal(a, np.asarray(h.agent.acting(*fixed, to_observation(SIM, jnp.asarray(xs)))))
    unheld = np.asarray(dataclasses.replace(student, stall_hold=None).acting(*fixed, jnp.asarray(xs)))
    np.testing.assert_array_equal(unheld, np.where(stalled & ~in_u, 3, 2))
    assert (in_u & slow).sum() >= 4 and (in_u & stalled).sum() >= 1


def test_a_student_record_without_the_stall_hold_has_none(tmp_path):
    """A record distilled before the hold loads with none; one with it loads it; a malformed one (out of (0, 1], or
    without an escape) is a DistillError naming it."""
    st, net, norm, rec, old = saved_pre_rule_student(tmp_path)
    assert old.stall_hold is None
    rec["student"].update(stall_speed=0.2, stall_current=2.5, stall_escape="U")
    save_student(tmp_path / "escape", net, norm, rec)
    assert load_student(tmp_path / "escape")[0].stall_hold is None
    rec["student"].update(stall_hold=0.5)
    save_student(tmp_path / "new", net, norm, rec)
    assert load_student(tmp_path / "new")[0].stall_hold == 0.5
    for bad in ({"stall_hold": 0.0}, {"stall_hold": 2.0}, {"stall_hold": True}, {"stall_escape": "best"}):
        save_student(tmp_path / "bad", net, norm, {**rec, "student": {**rec["student"], **bad}})
        with pytest.raises(DistillError, match="stall_hold"):
            load_student(tmp_path / "bad")


def test_evaluate_stall_hold_flag_sets_teacher_and_student_alike():
    """``--stall-hold``: run as the student's record (none where the escape acted with is best), off or a fraction,
    the teacher with the student; ``--stall off`` leaves no hold; a value that is not a number, or a hold without an
    escape, names its flag, and one out of range its key."""
    from jaxtrav.distill.evaluate import as_distilled, stall_line, with_acting_flags, with_stall_flag
    t = _teacher()
    holding = Student(LAY, (8,), stall_speed=0.2, stall_current=2.0, acting_configs=(0, 2, 3), stall_escape=3,
                      stall_hold=0.5)
    escaping = dataclasses.replace(holding, stall_hold=None)
    assert as_distilled(t, holding).agent.stall_hold == 0.5            # run: as the student was distilled
    for st, escape, flag, want in ((holding, "run", "run", 0.5), (holding, "run", "off", None),
                                   (holding, "run", "0.25", 0.25), (holding, "L", "run", 0.5),
                                   (holding, "best", "run", None), (escaping, "run", "run", None),
                                   (escaping, "run", "0.5", 0.5)):
        tt, ss = with_acting_flags(as_distilled(t, st), st, "run", "run", escape, stall_hold=flag)
        assert tt.agent.stall_hold == tt.cfg.agent.stall_hold == ss.stall_hold == want, (escape, flag)
        assert ("a drive goes in" in stall_line(ss)) == (want is not None)
    tt, ss = with_stall_flag(as_distilled(t, holding), holding, "off")
    assert tt.agent.stall_hold is ss.stall_hold is None
    for st, escape, flag in ((holding, "run", "half"), (holding, "best", "0.5"), (ss, "run", "0.5")):
        with pytest.raises(ValueError, match="--stall"):
            with_acting_flags(as_distilled(t, st), st, "run", "run", escape, stall_hold=flag)
    with pytest.raises(ConfigError, match="agent.stall_hold"):
        with_acting_flags(as_distilled(t, holding), holding, "run", "run", "run", stall_hold="1.5")


def test_evaluate_acting_flags_set_teacher_and_student_alike():
    """``--acting-configs`` and ``--veto-reference``: run as the student's record, all or the names given, and
    tracks or contact (the record's geometry, or the teacher robot's where it has none); the teacher with the
    student; a bad value names its flag."""
    from jaxtrav.agents.runner import lowest_contact
    from jaxtrav.distill.evaluate import acting_line, as_distilled, with_acting_flags
    t = _teacher()
    geo = lowest_contact(SIM)
    recorded = Student(LAY, (8,), acting_configs=(0, 2, 3), contact=geo)
    for st, configs, reference, want_configs, want_contact in (
            (Student(LAY, (8,)), "run", "run", None, None),
            (Student(LAY, (8,)), "I,L,U", "contact", (0, 2, 3), geo),
            (recorded, "run", "run", (0, 2, 3), geo),
            (recorded, "all", "tracks", None, None),
            (recorded, "U, I", "run", (0, 3), geo)):
        tt, ss = with_acting_flags(as_distilled(t, st), st, configs, reference)
        assert tt.agent.acting_configs == ss.acting_configs == want_configs, (configs, reference)
        assert tt.agent.contact == ss.contact == want_contact, (configs, reference)
        assert acting_line(ss).startswith("acting rule: " + ("all four" if want_configs is None else "only "))
        assert ("lowest contact" in acting_line(ss)) == (want_contact is not None)
    assert as_distilled(t, recorded).agent.acting_configs == (0, 2, 3)       # run: as the student was distilled
    for configs, reference, flag in (("I,X", "run", "--acting-configs"), ("I,I", "run", "--acting-configs"),
                                     ("", "run", "--acting-configs"), ("run", "ground", "--veto-reference")):
        with pytest.raises(ValueError, match=flag):
            with_acting_flags(t, Student(LAY, (8,)), configs, reference)


def test_the_teacher_with_the_fast_shield_and_its_student_act_alike():
    """Teacher.with_shield_fast gives the agent the fast window's speed (0.4 m/s: two 0.1 m cells a 0.5 s
    decision), its config in step, and off takes it away; without the shield, on fails naming the key. The student
    built from that agent (dagger.student_of) acts as the agent on the same raw inputs and heads at 0.45 m/s
    commanded, otherwise than the teacher without the window in some rows, and as both at 0.40 m/s."""
    from jaxtrav.agents.runner import RLConfig
    from jaxtrav.distill.dagger import student_of
    from jaxtrav.distill.testvec import fast_inputs
    t = _teacher().with_hazard_veto(True)
    s = t.with_shield_fast(True)
    assert t.agent.shield_fast is None and not t.cfg.agent.shield_fast                   # t unchanged
    assert s.agent.shield_fast == pytest.approx(0.4) and s.cfg.agent.shield_fast
    assert student_of(s, (8,)).shield_fast == s.agent.shield_fast and student_of(t, (8,)).shield_fast is None
    off = s.with_shield_fast(False)
    assert off.agent.shield_fast is None and not off.cfg.agent.shield_fast
    bare = Teacher("tests/random_teacher", 0, RLConfig(sim=SIM), Agent.make(SIM.sensing, (32,), (16,)), {}, {})
    with pytest.raises(ConfigError, match="agent.shield_fast"):
        bare.with_shield_fast(True)
    assert bare.with_shield_fast(False).agent.shield_fast is None
    x = fast_inputs(LAY, 256, seed=39, speeds=(0.45,))
    slow = x.copy()
    slow[:, LAY.proprio_slice.start + PROPRIO_NAMES.index("v_cmd")] = 0.40
    heads, obs, on_x = student_acts_as_agent(s, x, seed=7)
    assert (np.asarray(t.agent.acting(*heads, obs)) != on_x).sum() >= 8
    heads, obs, on_slow = student_acts_as_agent(s, slow, seed=7)
    np.testing.assert_array_equal(np.asarray(t.agent.acting(*heads, obs)), on_slow)


def test_the_teacher_with_the_outer_shield_columns_and_its_student_act_alike(tmp_path):
    """Teacher.with_shield_columns moves the agent's shield to the DEM's outermost columns, its config in step, and
    back; other columns, or outer without the shield, fail naming the key. The student built from that agent acts
    as the agent on the same raw inputs, otherwise than the inner shield in some rows; its record keeps the columns
    and one without them loads the track columns."""
    from jaxtrav.agents.runner import RLConfig
    from jaxtrav.distill.dagger import student_of
    from jaxtrav.distill.testvec import fast_inputs
    t = _teacher().with_hazard_veto(True)
    o = t.with_shield_columns(LAY.outer_columns)
    assert t.agent.shield_columns is None and t.cfg.agent.shield_columns == "inner"
    assert o.agent.shield_columns == (0, 4) and o.cfg.agent.shield_columns == "outer"
    assert o.with_shield_columns(None).agent.shield_columns is None
    assert student_of(o, (8,)).shield_columns == (0, 4) and student_of(t, (8,)).shield_columns is None
    with pytest.raises(ConfigError, match="agent.shield_columns"):
        t.with_shield_columns((0, 3))
    bare = Teacher("tests/random_teacher", 0, RLConfig(sim=SIM), Agent.make(SIM.sensing, (32,), (16,)), {}, {})
    with pytest.raises(ConfigError, match="agent.shield_columns"):
        bare.with_shield_columns((0, 4))
    x = fast_inputs(LAY, 256, seed=41, speeds=(0.3,))
    heads, obs, on_x = student_acts_as_agent(o, x, seed=7)
    assert (np.asarray(t.agent.acting(*heads, obs)) != on_x).sum() >= 8
    w = t.with_shield_fast(True).with_shield_fast_columns(LAY.wide_columns)     # and the fast window on all four
    assert w.agent.shield_fast_columns == (0, 1, 3, 4) and w.cfg.agent.shield_fast_columns == "wide"
    assert w.with_shield_fast(False).agent.shield_fast_columns is None
    with pytest.raises(ConfigError, match="agent.shield_fast_columns"):
        t.with_shield_fast_columns(LAY.wide_columns)                               # no fast window
    assert student_of(w, (8,)).shield_fast_columns == (0, 1, 3, 4)
    fast_x = fast_inputs(LAY, 256, seed=43, speeds=(0.45,))
    heads, obs, on_w = student_acts_as_agent(w, fast_x, seed=7)
    assert (np.asarray(t.with_shield_fast(True).agent.acting(*heads, obs)) != on_w).sum() >= 4
    st, net, norm, rec, old = saved_pre_rule_student(tmp_path)
    assert old.shield_columns is None and old.shield_fast_columns is None
    rec["student"].update(shield=True, shield_line=13, shield_probe="furthest", shield_columns=[0, 4],
                          shield_fast=0.4, shield_fast_columns=[0, 1, 3, 4])
    save_student(tmp_path / "outer", net, norm, rec)
    assert load_student(tmp_path / "outer")[0].shield_columns == (0, 4)
    assert load_student(tmp_path / "outer")[0].shield_fast_columns == (0, 1, 3, 4)
    save_student(tmp_path / "bad", net, norm, {**rec, "student": {**rec["student"], "shield_columns": [7]}})
    with pytest.raises(DistillError, match="shield_columns"):
        load_student(tmp_path / "bad")


def test_a_student_record_without_shield_fast_has_no_fast_window(tmp_path):
    """A record distilled before the fast window loads without it; one with it (m/s) loads it; one with it but no
    shield, or not a speed, is a DistillError naming it."""
    st, net, norm, rec, old = saved_pre_rule_student(tmp_path)
    assert old.shield_fast is None
    rec["student"].update(shield=True, shield_line=13, shield_probe="furthest", shield_fast=0.4)
    save_student(tmp_path / "new", net, norm, rec)
    assert load_student(tmp_path / "new")[0].shield_fast == 0.4
    rec["student"]["shield_fast"] = None
    save_student(tmp_path / "null", net, norm, rec)
    assert load_student(tmp_path / "null")[0].shield_fast is None
    for bad in ({"shield_fast": 0.4, "shield": False}, {"shield_fast": "fast"}, {"shield_fast": 0.0},
                {"shield_fast": True}):
        save_student(tmp_path / "bad", net, norm, {**rec, "student": {**rec["student"], **bad}})
        with pytest.raises(DistillError, match="shield_fast"):
            load_student(tmp_path / "bad")
    assert load(DistillConfig, None, ["shield_fast=true"]).shield_fast is True
    with pytest.raises(ConfigError, match="'shield_fast'"):
        load(DistillConfig, None, ["shield_fast=maybe"])
    got = load(DistillConfig, None, ["shield_fast=true", "shield_columns=inner", "shield_fast_columns=wide"])
    assert (got.shield_columns, got.shield_fast_columns) == ("inner", "wide")
    for bad, key in ((["shield_columns=middle"], "'shield_columns'"), (["shield_fast_columns=all"], "'shield_fast_columns'"),
                     (["shield_fast=false", "shield_fast_columns=wide"], "'shield_fast_columns'")):
        with pytest.raises(ConfigError, match=key):
            load(DistillConfig, None, bad)


def test_evaluate_shield_fast_flag_sets_teacher_and_student_alike():
    """``--shield-fast``: run as the student's record, on (at the teacher's speed, 0.4 m/s) or off, the teacher with
    the student, and the header line says when it is on; on without the shield in either fails naming the key, a
    bad value names the flag."""
    from jaxtrav.agents.runner import RLConfig
    from jaxtrav.distill.evaluate import acting_line, as_distilled, main, with_acting_flags
    t = _teacher()
    shielded = Student(LAY, (8,), shield=True, shield_line=12, shield_probe="furthest")
    fast = dataclasses.replace(shielded, shield_fast=0.4)
    assert as_distilled(t, fast).agent.shield_fast == pytest.approx(0.4)   # run: as the student was distilled
    assert as_distilled(t.with_shield_fast(True), shielded).agent.shield_fast is None
    for st, flag, want in ((shielded, "run", None), (shielded, "on", 0.4), (shielded, "off", None),
                           (fast, "run", 0.4), (fast, "on", 0.4), (fast, "off", None)):
        tt, ss = with_acting_flags(as_distilled(t, st), st, "run", "run", "run", flag)
        assert tt.agent.shield_fast == ss.shield_fast == (None if want is None else pytest.approx(want)), (flag, st)
        assert tt.cfg.agent.shield_fast == (want is not None)
        assert ("at speed, the shield also reads" in acting_line(ss)) == (want is not None)
    bare = Teacher("tests/random_teacher", 0, RLConfig(sim=SIM), Agent.make(SIM.sensing, (32,), (16,)), {}, {})
    for teacher, st in ((t, Student(LAY, (8,))), (bare, shielded)):
        with pytest.raises(ConfigError, match="agent.shield_fast"):
            with_acting_flags(teacher, st, "run", "run", "run", "on")
    assert with_acting_flags(bare, fast, "run", "run", "run", "run")[0].agent.shield_fast is None   # no shield
    with pytest.raises(ValueError, match="--shield-fast"):
        with_acting_flags(t, shielded, "run", "run", "run", "maybe")
    with pytest.raises(SystemExit):
        main(["--checkpoint", "nowhere", "--shield-fast", "maybe"])


def test_student_policy_reads_the_pipeline_state_not_the_obs(native_env):
    env = native_env.env
    b = len(env.bank)
    st = Student(LAY, (64, 32))
    params = {"net": to_numpy(st.init(jax.random.PRNGKey(2))), "norm": st.default_norm()}
    state = native_env.vreset(jax.random.split(jax.random.PRNGKey(5), b))
    pol = jax.jit(st.policy(env))
    a = pol(params, state.obs, state, jax.random.PRNGKey(0))
    a_garbage = pol(params, jnp.full_like(state.obs, 7.0), state, jax.random.PRNGKey(0))
    np.testing.assert_array_equal(np.asarray(a), np.asarray(a_garbage))


def test_missing_teacher_is_a_clear_error(tmp_path):
    cfg = load(DistillConfig, None, [f"teacher={tmp_path / 'nope'}", f"out={tmp_path / 'o'}"])
    with pytest.raises(DistillError, match="teacher: .*no config.json"):
        distill(cfg, log=lambda m: None)


def test_evaluate_cli_names_a_missing_teacher(tiny_run, capsys):
    from jaxtrav.distill.evaluate import main
    assert main(["--checkpoint", str(tiny_run["out"])]) == 2          # its teacher was not a run directory
    assert "teacher:" in capsys.readouterr().err


def _reading(t_success, s_success, families, dynamics="shifted", t_flipped=0):
    """A reading as ``jaxtrav.distill.evaluate --json`` writes it (only what the pooling reads)."""
    from jaxtrav.eval.metrics import bootstrap_ci

    def role(succ, flipped):
        n = len(succ)
        return {"episode_outcomes": {"success": list(succ), "family": list(families)},
                "overall": {"success_rate": float(np.mean(succ)), "success_ci": bootstrap_ci(succ, families),
                            "flipovers": flipped, "falls": 0, "unsafe_moves": n}}
    t, s = role(t_success, t_flipped), role(s_success, 0)
    ratio = s["overall"]["success_rate"] / t["overall"]["success_rate"] if t["overall"]["success_rate"] > 0 else None
    return {"teacher": t, "student": s, "retention": {"success_ratio": ratio}, "setup": {"dynamics": dynamics}}


def test_pooled_readings_known_answers_and_bad_files(tmp_path, capsys):
    """Known answers: per pair retention, the pooled rates over every episode, the worst pair; the CLI reads
    .json and .json.gz, ends in a JSON line, and refuses a file that is not a reading or mixed dynamics."""
    import gzip

    from jaxtrav.distill import pool
    fam = ["a", "a", "b", "b"]
    r0 = _reading([1, 1, 1, 0], [1, 0, 1, 0], fam, t_flipped=1)       # teacher 75 %, student 50 %
    r1 = _reading([1, 1, 1, 1], [1, 1, 1, 1], fam)                    # 100 % both
    res = pool.pool([r0, r1])
    assert res["retained_per_pair"] == [pytest.approx(2 / 3), 1.0] and res["retained_worst"] == pytest.approx(2 / 3)
    assert res["teacher_success"] == pytest.approx(7 / 8) and res["student_success"] == pytest.approx(6 / 8)
    assert res["retained"] == pytest.approx(6 / 7) and res["crashes_teacher"] == 1 and res["crashes_student"] == 0
    assert res["unsafe_teacher"] == 8 and res["dynamics"] == "shifted"
    lo, hi = res["student_success_ci"]
    assert lo <= 6 / 8 <= hi and lo < hi
    # Episodes are resampled within pair and family: where each of those is all success or all failure,
    # the interval has no width.
    assert pool.pool([_reading([1, 1, 0, 0], [1, 1, 0, 0], fam)])["student_success_ci"] == [0.5, 0.5]
    assert pool.pool([_reading([0, 0], [1, 0], ["a", "b"])])["retained"] is None    # nothing to retain
    with pytest.raises(pool.ReadingError, match="different dynamics"):
        pool.pool([r0, _reading([1] * 4, [1] * 4, fam, dynamics="nominal")])
    other_suite = dict(_reading([1] * 4, [1] * 4, fam), retention={"suite": "val"})
    with pytest.raises(pool.ReadingError, match="different suites"):
        pool.pool([r0, other_suite])
    f0, f1 = tmp_path / "s0.json", tmp_path / "s1.json.gz"
    f0.write_text(json.dumps(r0))
    f1.write_bytes(gzip.compress(json.dumps(r1).encode()))
    assert pool.main([str(f0), str(f1), "--json", str(tmp_path / "out.json")]) == 0
    out = capsys.readouterr().out.strip().splitlines()
    assert "**pooled**" in out[-2] and json.loads(out[-1])["retained"] == pytest.approx(6 / 7)
    assert json.loads((tmp_path / "out.json").read_text())["per_pair"][1]["retained"] == 1.0
    bad = tmp_path / "bad.json"
    bad.write_text(json.dumps({"teacher": {}}))
    assert pool.main([str(f0), str(bad)]) == 2
    assert "bad.json" in capsys.readouterr().err
    assert pool.main([str(tmp_path / "none.json")]) == 2


def test_the_choice_is_taught_among_the_acting_configurations():
    """Where the teacher values V best and L second, a student acting in I, L, U is taught L: ranking L above I
    costs less than the reverse, with V on top either way; with all four configurations both rankings miss V
    alike. Drive-or-stop follows the allowed values: a teacher whose only positive value is V's teaches STOP."""
    import jax.numpy as jnp
    from jaxtrav.distill.dagger import choice_loss
    q_t = jnp.array([[0.1, 0.5, 0.3, -1.0]])
    favours_l, favours_i = jnp.array([[0.0, 0.9, 0.4, -1.0]]), jnp.array([[0.4, 0.9, 0.0, -1.0]])
    w = jnp.ones(1)
    ce_l, _ = choice_loss(favours_l, q_t, (0, 2, 3), 0.1, w)
    ce_i, _ = choice_loss(favours_i, q_t, (0, 2, 3), 0.1, w)
    assert float(ce_l) < float(ce_i)
    all_l, _ = choice_loss(favours_l, q_t, None, 0.1, w)
    all_i, _ = choice_loss(favours_i, q_t, None, 0.1, w)
    assert abs(float(all_l) - float(all_i)) < 1e-4
    only_v = jnp.array([[-0.1, 0.5, -0.3, -1.0]])
    _, stop_taught = choice_loss(jnp.array([[-0.5, 0.9, -0.5, -1.0]]), only_v, (0, 2, 3), 0.1, w)
    _, drive_taught = choice_loss(jnp.array([[0.5, 0.9, 0.5, -1.0]]), only_v, (0, 2, 3), 0.1, w)
    assert float(stop_taught) < float(drive_taught)


def test_a_teacher_that_learned_among_the_acting_configurations_distils_to_a_finite_loss():
    """A teacher trained with agent.learn_acting_configs values the left-out configurations -inf; a student
    acting among the same configurations regresses only theirs, so its loss and gradient stay finite, and they
    do not depend on the left-out values at all."""
    from jaxtrav.distill.dagger import distill_loss
    st = Student(LAY, (8,), acting_configs=(0, 2, 3))
    net, norm = st.init(jax.random.PRNGKey(0)), st.default_norm()
    x = jnp.full((6, LAY.n_inputs), jnp.nan).at[:, LAY.n_dem:].set(0.0)
    q_t = jnp.tile(jnp.array([[0.2, -jnp.inf, 0.4, -0.3]]), (6, 1))
    batch = {"x": x, "q": q_t, "gate": jnp.full(6, -1.0), "q_cells": jnp.zeros((6, LAY.n_arm)),
             "a_teacher": jnp.full(6, 2, jnp.int32)}
    cfg = load(DistillConfig, None, ["teacher=checkpoints/x"])
    (loss, _), grads = jax.value_and_grad(lambda n: distill_loss(st, cfg, n, norm, batch), has_aux=True)(net)
    assert bool(jnp.isfinite(loss)) and all(bool(jnp.all(jnp.isfinite(g))) for g in jax.tree.leaves(grads))
    other = distill_loss(st, cfg, net, norm, dict(batch, q=q_t.at[:, 1].set(5.0)))[0]
    assert float(other) == pytest.approx(float(loss))
