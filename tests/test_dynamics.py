"""Domain randomisation: draws from the episode key inside their ranges, shifted draws outside them, every
drawn value reaching the physics or the sensing of both backends, and the nominal program unchanged."""
import dataclasses

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from jaxtrav.config import ConfigError, DynamicsConfig, DynamicsRanges, SimConfig, load
from jaxtrav.env import dynamics as D
from jaxtrav.env.traverse import STOP, TraverseEnv
from jaxtrav.physics.backends import MJXPhysics, ModelScale
from jaxtrav.terrain import TerrainBank, make_bank, make_terrain

KEYS = jax.random.split(jax.random.PRNGKey(0), 512)


def _record(dyn: D.Dynamics) -> dict:
    """The drawn values by DynamicsRanges name; the delay as ``delay_steps`` (physics steps)."""
    m = dyn.model
    return {"friction": m.friction, "body_mass": m.body_mass, "flipper_mass": m.flipper_mass,
            "com_x": m.com[..., 0], "com_y": m.com[..., 1], "servo_torque": dyn.servo_torque,
            "servo_gain": m.servo_gain, "roller": m.roller, "laser_noise": dyn.laser.noise,
            "laser_dropout": dyn.laser.dropout, "reflect_return": dyn.laser.reflect_return,
            "probe_noise": dyn.probe_noise, "speed": dyn.speed, "delay_steps": dyn.delay_steps}


def _draws(sim):
    rec = _record(jax.vmap(lambda k: D.draw(sim, k, k))(KEYS))
    return {k: np.asarray(v) for k, v in rec.items()}


def test_train_draws_fill_their_ranges_and_repeat_from_the_key():
    sim = SimConfig().under("train")
    got, again = _draws(sim), _draws(sim)
    r = sim.dynamics.train
    for name in D.FIELDS:
        lo, hi = getattr(r, name)
        v = got["delay_steps"] * sim.physics.timestep if name == "delay" else got[name]
        tol = sim.physics.timestep / 2 if name == "delay" else 1e-6
        assert v.min() >= lo - tol and v.max() <= hi + tol, name
        assert v.min() < lo + 0.1 * (hi - lo) + tol and v.max() > hi - 0.1 * (hi - lo) - tol, name  # spread
        np.testing.assert_array_equal(got[name if name != "delay" else "delay_steps"],
                                      again[name if name != "delay" else "delay_steps"])
    # The fields are drawn independently, not from one shared uniform.
    assert abs(np.corrcoef(got["friction"], got["roller"])[0, 1]) < 0.2


def test_shifted_draws_lie_outside_the_training_ranges():
    sim = SimConfig().under("shifted")
    got = _draws(sim)
    t, o = sim.dynamics.train, sim.dynamics.shifted
    for name in D.FIELDS:
        if name == "delay":
            continue
        (lo, hi), (olo, ohi) = getattr(t, name), getattr(o, name)
        v = got[name]
        assert np.all((v >= olo - 1e-6) & (v <= ohi + 1e-6)), name
        assert np.all((v <= lo + 1e-6) | (v >= hi - 1e-6)), name
        if olo < lo and hi < ohi:                 # room on both sides: both are drawn
            assert (v < lo).any() and (v > hi).any(), name
    steps = lambda r: [round(x / sim.physics.timestep) for x in r]
    (lo, hi), (olo, ohi) = steps(t.delay), steps(o.delay)
    d = got["delay_steps"]
    assert d.min() == hi + 1 and d.max() == ohi and set(np.unique(d)) == set(range(hi + 1, ohi + 1))
    assert set(np.unique(_draws(SimConfig().under("train"))["delay_steps"])) == set(range(lo, hi + 1))
    # A value whose bounds leave no room outside is drawn from its training range.
    narrow = dataclasses.replace(sim, dynamics=dataclasses.replace(
        sim.dynamics, shifted=dataclasses.replace(o, friction=t.friction)))
    f = _draws(narrow)["friction"]
    assert f.min() >= t.friction[0] and f.max() <= t.friction[1] and f.std() > 0.1


def test_reflect_none_mixes_invisible_foil_into_training_draws_only():
    base = SimConfig().under("train")
    with_mix = lambda p: dataclasses.replace(base, dynamics=dataclasses.replace(base.dynamics, reflect_none=p))
    plain, half, all_none = _draws(base), _draws(with_mix(0.5)), _draws(with_mix(1.0))
    assert np.all(all_none["reflect_return"] == 0.0)
    none = half["reflect_return"] == 0.0
    assert 0.4 < none.mean() < 0.6                                  # about half the episodes see no return
    # The rest keep the range's own draws, and every other value is the draw it is without the mixture.
    np.testing.assert_array_equal(half["reflect_return"][~none], plain["reflect_return"][~none])
    for name in plain:
        if name != "reflect_return":
            np.testing.assert_array_equal(half[name], plain[name], err_msg=name)
    shifted = lambda p: with_mix(p).under("shifted")
    np.testing.assert_array_equal(_draws(shifted(1.0))["reflect_return"], _draws(shifted(0.0))["reflect_return"])


def test_nominal_draw_is_the_config_and_speed_as_before():
    sim = SimConfig()
    dyn = D.draw(sim, KEYS[0], KEYS[1])
    assert float(dyn.model.friction) == 1.0 and float(dyn.servo_torque) == 1.0 and int(dyn.delay_steps) == 0
    assert float(dyn.laser.noise) == pytest.approx(sim.sensing.height_noise)
    lo, hi = sim.env.speed_range
    want = jax.random.uniform(KEYS[1], (), minval=lo, maxval=hi)
    assert float(dyn.speed) == float(want)


@pytest.mark.parametrize("override, match", [
    ("dynamics.draw=random", "sim.dynamics.draw"),
    ("dynamics.train.friction=[1.3, 0.7]", "sim.dynamics.train.friction"),
    ("dynamics.train.laser_dropout=[0.0, 1.5]", "sim.dynamics.train.laser_dropout"),
    ("dynamics.train.roller=[0.5, 1.6]", "sim.dynamics.shifted.roller"),
    ("dynamics.shifted.delay=[0.0, 0.6]", "sim.dynamics.shifted.delay"),
    ("dynamics.train.speed=[0.2]", "sim.dynamics.train.speed"),
    ("dynamics.reflect_none=1.5", "sim.dynamics.reflect_none"),
])
def test_bad_dynamics_configs_name_the_key(override, match):
    from jaxtrav.agents.runner import RLConfig
    with pytest.raises(ConfigError, match=match.replace(".", r"\.")):
        load(RLConfig, None, ["sim." + override])


def _collapsed(sim: SimConfig) -> SimConfig:
    """Randomised, with every training range collapsed onto the nominal value."""
    s = sim.sensing
    r = DynamicsRanges(friction=(1.0, 1.0), body_mass=(1.0, 1.0), flipper_mass=(1.0, 1.0), com_x=(0.0, 0.0),
                       com_y=(0.0, 0.0), servo_torque=(1.0, 1.0), servo_gain=(1.0, 1.0), roller=(1.0, 1.0),
                       laser_noise=(s.height_noise,) * 2, laser_dropout=(0.0, 0.0), reflect_return=(0.0, 0.0),
                       probe_noise=(s.probe_noise,) * 2, speed=(0.3, 0.3), delay=(0.0, 0.0))
    env = dataclasses.replace(sim.env, speed_range=(0.3, 0.3))
    return dataclasses.replace(sim, env=env, dynamics=DynamicsConfig(draw="train", train=r))


def _rollout(sim, bank, actions, key=3):
    env = TraverseEnv(sim, bank)
    b = actions.shape[1]
    st = jax.vmap(env.reset)(jax.random.split(jax.random.PRNGKey(key), b))
    step = jax.jit(jax.vmap(env.step))
    out = []
    for a in actions:
        st = step(st, a)
        out.append((st.obs, st.reward, st.pipeline_state.qpos))
    return jax.tree.map(np.asarray, out)


def test_randomised_program_at_nominal_values_is_the_nominal_program():
    """The randomised paths (model fields set per slot, laser dropout and reflectivity, probe noise, the
    delay) with every value at its nominal one give the nominal episodes bit for bit on the native backend."""
    nominal = dataclasses.replace(SimConfig(), env=dataclasses.replace(SimConfig().env, speed_range=(0.3, 0.3)))
    bank = make_bank(nominal.terrain, "val", 1, 0, families=("foil_flat", "step_up", "rubble"))
    actions = jax.random.randint(jax.random.PRNGKey(1), (5, 6), 0, TraverseEnv(nominal, bank).action_size)
    a, b = _rollout(nominal, bank, actions), _rollout(_collapsed(nominal), bank, actions)
    for x, y in zip(jax.tree.leaves(a), jax.tree.leaves(b)):
        np.testing.assert_array_equal(x, y)


# One decision from one state, driving from I into U on flat ground: a nominal slot, one slot per model
# value far off nominal, the flipper torque limits cut (servo_torque), and every value moderately off.
CASES = {"nominal": ({}, 1.0), "friction": ({"friction": 0.15}, 1.0), "body_mass": ({"body_mass": 3.0}, 1.0),
         "flipper_mass": ({"flipper_mass": 6.0}, 1.0), "com": ({"com": [0.15, 0.0]}, 1.0),
         "servo_gain": ({"servo_gain": 0.05}, 1.0), "roller": ({"roller": 0.1}, 1.0), "servo_torque": ({}, 0.2),
         "all": ({"friction": 0.8, "body_mass": 1.2, "flipper_mass": 1.3, "com": [0.03, -0.01], "servo_gain": 0.7,
                  "roller": 0.75}, 0.8)}


def _scales():
    rows = [dataclasses.replace(ModelScale.nominal(), **{k: jnp.asarray(v, jnp.float32) for k, v in kw.items()})
            for kw, _ in CASES.values()]
    return jax.tree.map(lambda *x: jnp.stack(x), *rows), jnp.asarray([t for _, t in CASES.values()], jnp.float32)


def _decisions(physics, env, scale=True) -> np.ndarray:
    """[case, 4 + rollers]: x, z (m), the front-left flipper's angle (rad), the flipper servos' summed mean
    |torque| and every roller's (N m) after the decision, one row per CASES entry (scale=False: the MJCF's
    own model in every slot)."""
    st = env.reset(jax.random.PRNGKey(0), jnp.int32(0), jnp.int32(0))
    ps = st.pipeline_state
    ctrl = env._controls(ps, env.config_angles[3], ps.speed)
    scales, torque = _scales()
    b = len(CASES)
    rep = lambda x: jnp.broadcast_to(x, (b,) + jnp.shape(x))
    args = (rep(ps.terrain_id), rep(ps.qpos), rep(ps.qvel), rep(ctrl), env.config_torque[3] * torque[:, None])
    res = jax.jit(jax.vmap(physics.advance))(*args, scales) if scale else \
        jax.jit(jax.vmap(physics.advance))(*args[:4], rep(env.config_torque[3]))
    q, f = np.asarray(res.qpos), np.abs(np.asarray(res.actuator_force))
    return np.concatenate([q[:, [0, 2, env.layout.flipper_qpos[0]]], f[:, :4].sum(1, keepdims=True), f[:, 4:]], 1)


@pytest.fixture(scope="module")
def flat_env():
    sim = SimConfig()
    bank = TerrainBank.stack([make_terrain(sim.terrain, "flat", {"roughness": 0.0}, 0)], sim.terrain.cell_size)
    return sim, bank, TraverseEnv(sim, bank)


def test_every_model_value_reaches_both_backends_and_they_agree(flat_env):
    sim, bank, env = flat_env
    out = {"native": _decisions(env.physics, env), "mjx": _decisions(MJXPhysics(sim, bank), env)}
    names = list(CASES)
    for backend, rows in out.items():
        nominal = rows[names.index("nominal")]
        for i, name in enumerate(names[1:], 1):
            rel = np.abs(rows[i] - nominal) / (np.abs(nominal) + 0.1)
            assert rel.max() > 0.02, (backend, name, nominal, rows[i])
    # The backends agree on the scaled model as closely as on the nominal one (x, z, flipper angle; this
    # manoeuvre, lifting the body onto the flippers, is a hard one: tests/test_backends.py has the typical).
    gap = np.abs(out["native"][:, :3] - out["mjx"][:, :3])
    assert np.all(gap[names.index("all")] <= 2 * gap[0] + 5e-3), gap[[0, names.index("all")]]


def test_native_slots_return_to_the_nominal_model(flat_env):
    """A native backend whose slots held randomised models gives, without a scale, what a fresh one gives."""
    sim, bank, env = flat_env
    _decisions(env.physics, env)                                      # every slot now holds a scaled model
    used = _decisions(env.physics, env, scale=False)
    fresh = _decisions(TraverseEnv(sim, bank).physics, env, scale=False)
    np.testing.assert_array_equal(used, fresh)


@pytest.fixture(scope="module")
def randomised():
    """A randomised env on a flat and a foil terrain, 8 slots each; tests set a slot's dynamics in its state."""
    sim = SimConfig().under("train")
    t = sim.terrain
    bank = TerrainBank.stack([make_terrain(t, "flat", {"roughness": 0.0}, 0),
                              make_terrain(t, "foil_flat", {"patch": 0.9}, 0)], t.cell_size)
    env = TraverseEnv(sim, bank)
    tid = jnp.repeat(jnp.arange(2), 8)
    st = jax.jit(jax.vmap(env.reset))(jax.random.split(jax.random.PRNGKey(2), 16), tid, jnp.zeros(16, jnp.int32))
    return env, st, jax.jit(jax.vmap(env.step))


def _set_dyn(st, **fields):
    """The batch of states with dynamics fields set (``laser=...`` etc.; values broadcast over slots)."""
    ps = st.pipeline_state
    dyn = ps.dyn
    for name, value in fields.items():
        if name in ("noise", "dropout", "reflect_return"):
            dyn = dataclasses.replace(dyn, laser=dataclasses.replace(
                dyn.laser, **{name: jnp.broadcast_to(jnp.asarray(value, jnp.float32), dyn.laser.noise.shape)}))
        else:
            old = getattr(dyn, name)
            dyn = dataclasses.replace(dyn, **{name: jnp.broadcast_to(jnp.asarray(value, old.dtype), old.shape)})
    return st.replace(pipeline_state=dataclasses.replace(ps, dyn=dyn))


def test_draws_differ_per_episode_and_stay_for_the_episode(randomised):
    env, st, step = randomised
    f = np.asarray(st.pipeline_state.dyn.model.friction)
    assert len(np.unique(f)) == 16                                   # each episode key, its own robot
    nxt = step(st, jnp.full(16, STOP, jnp.int32))
    for a, b in zip(jax.tree.leaves(st.pipeline_state.dyn), jax.tree.leaves(nxt.pipeline_state.dyn)):
        np.testing.assert_array_equal(np.asarray(a), np.asarray(b))


def test_laser_dropout_and_reflectivity():
    """Unit: a scan that loses every point knows nothing ahead; one whose foil returns knows the foil."""
    from jaxtrav.sensing import dem as dem_lib
    from jaxtrav.sensing.dem import Laser
    sim = SimConfig()
    t, s = sim.terrain, sim.sensing
    foil = make_terrain(t, "foil_flat", {"patch": 0.9}, 0)
    q = jnp.asarray(np.r_[foil.start[0], foil.start[1], 0.11, 1.0, 0.0, 0.0, 0.0], jnp.float32)
    q = q.at[0].set(float(np.argmax(foil.reflective.any(1))) * t.cell_size - 0.8)   # the foil just ahead
    known = {}
    las = lambda drop, ret, seed=0: Laser(jnp.float32(s.height_noise), jnp.float32(drop), jnp.float32(ret),
                                          jax.random.PRNGKey(seed))
    for name, laser in {"config": None, "nominal": las(0, 0), "lost": las(1, 0), "returns": las(0, 1),
                        "half": las(0, 0.5), "half_again": las(0, 0.5), "half_other": las(0, 0.5, 1)}.items():
        mem = dem_lib.scan(t, s, dem_lib.empty_memory(t, s), jnp.asarray(foil.heights), jnp.asarray(foil.reflective),
                           q, jax.random.PRNGKey(0), laser=laser)
        h, _, _ = dem_lib.read_dem(t, s, mem, q)
        known[name] = np.asarray(h)
    np.testing.assert_array_equal(known["config"], known["nominal"])
    assert np.isnan(known["lost"]).all()
    front = slice(s.front_first_line - 1, None)
    assert np.isnan(known["returns"][front]).mean() < np.isnan(known["nominal"][front]).mean() - 0.1
    # Which reflective cells return is the episode's draw: the same key, the same cells; another, others.
    np.testing.assert_array_equal(np.isnan(known["half"]), np.isnan(known["half_again"]))
    assert (np.isnan(known["half"]) != np.isnan(known["half_other"])).any()
    assert np.isnan(known["returns"][front]).mean() < np.isnan(known["half"][front]).mean() < \
        np.isnan(known["nominal"][front]).mean()


def test_the_env_scans_and_probes_with_the_episode_s_sensing(randomised):
    env, st, step = randomised
    s = env.cfg.sensing
    foil = slice(8, 16)
    # Reflective ground that returns: a robot standing 0.8 m before the foil sees more of it.
    x_foil = float(np.argmax(np.asarray(env.reflective[1]).any(1))) * env.cfg.terrain.cell_size
    ps = st.pipeline_state
    st_f = st.replace(pipeline_state=dataclasses.replace(ps, qpos=ps.qpos.at[:, 0].set(x_foil - 0.8)))
    unknown = {}
    for r in (0.0, 1.0):
        after = step(_set_dyn(st_f, reflect_return=r, dropout=0.0), jnp.full(16, STOP, jnp.int32))
        unknown[r] = np.isnan(np.asarray(jax.vmap(env.dem)(after.pipeline_state)[0]))[foil].mean()
    assert unknown[1.0] < unknown[0.0] - 0.05, unknown
    # The probe's noise is the episode's: on flat ground, the probed height's error has its std.
    from jaxtrav.sensing import dem as dem_lib
    errs = {}
    k = s.dem_cols + 2                                             # line 12, the middle column
    line, col = dem_lib.probe_cell_index(s, k)
    for noise in (0.0, 0.08):
        errs[noise] = []
        for rep in range(4):
            st_p = _set_dyn(st, probe_noise=noise, dropout=1.0)    # no scan after the probe overwrites it
            st_p = st_p.replace(pipeline_state=dataclasses.replace(
                st_p.pipeline_state, key=jax.random.split(jax.random.PRNGKey(rep), 16)))
            out = step(st_p, jnp.full(16, 5 + k, jnp.int32)).pipeline_state
            h = np.asarray(jax.vmap(env.dem)(out)[0])[:8, line, col]
            true = np.asarray(jax.vmap(lambda q: dem_lib.true_dem(env.cfg.terrain, s, env.heights[0], q))(out.qpos))
            errs[noise] += list(h - true[:8, line, col])
    assert np.std(errs[0.0]) < 0.005 and 0.05 < np.std(errs[0.08]) < 0.12, {n: np.std(e) for n, e in errs.items()}


def test_delay_acts_on_the_last_decision_first(randomised):
    """Through a delay the rollers keep the last decision's speed and the flippers slew on toward its
    goal, at their full rate; then the new decision takes over."""
    env, st, step = randomised
    st = step(st, jnp.full(16, STOP, jnp.int32))                  # the last control: standing, rollers still
    ps = jax.tree.map(lambda x: x[0], _set_dyn(st, delay_steps=10).pipeline_state)
    ps = dataclasses.replace(ps, config=jnp.int32(1))              # its goal was V, its flippers still at I
    r = env.cfg.robot.flipper_rate * env.cfg.physics.timestep
    ctrl = np.asarray(env._controls(ps, env.config_angles[3], ps.speed))    # the new decision: drive in U
    k = np.arange(1, ctrl.shape[0] + 1)
    assert np.all(ctrl[:10, 4:] == 0.0) and np.all(ctrl[10:, 4:] > 0.0)
    front = np.asarray(ps.servo)[0] + np.where(k <= 10, -k * r, -10 * r + (k - 10) * r)   # toward V, then U
    np.testing.assert_allclose(ctrl[:, 0], np.minimum(front, float(env.config_angles[3, 0])), atol=1e-6)
    ps0 = dataclasses.replace(ps, dyn=dataclasses.replace(ps.dyn, delay_steps=jnp.int32(0)))
    ctrl0 = np.asarray(env._controls(ps0, env.config_angles[3], ps.speed))
    assert np.all(ctrl0[:, 4:] > 0.0) and np.all(np.diff(ctrl0[:, 0]) >= 0)     # no delay: U at once


def test_the_cost_bench_refuses_a_bad_config_by_key(capsys):
    from jaxtrav.bench.dynamics import main
    assert main(["--config", "configs/tiny.yaml", "--set", "sim.dynamics.train.friction=[2.0, 1.0]"]) == 2
    assert "sim.dynamics.train.friction" in capsys.readouterr().err


def test_gym_bounds_hold_the_randomised_speeds_and_limits():
    from jaxtrav.env.gym import observation_bounds
    from jaxtrav.sensing.observation import PROPRIO_NAMES
    sim = SimConfig()
    bank = make_bank(sim.terrain, "val", 1, 0, families=("flat",))
    lo_n, hi_n = observation_bounds(TraverseEnv(sim, bank))
    lo_s, hi_s = observation_bounds(TraverseEnv(sim.under("shifted"), bank))
    at = lambda name: lo_n.size - len(PROPRIO_NAMES) + PROPRIO_NAMES.index(name)
    v = at("v_cmd")
    assert lo_s[v] <= sim.dynamics.shifted.speed[0] and hi_s[v] >= sim.dynamics.shifted.speed[1]
    for name in ("cur_main_l", "cur_fl"):                    # stronger servos and tracks draw more current
        assert hi_s[at(name)] > hi_n[at(name)] * 1.2, name


def test_policy_json_records_the_ranges_the_policy_was_trained_under():
    from jaxtrav.agents.runner import RLConfig
    from jaxtrav.config import to_dict
    from jaxtrav.distill.export import _trained_under
    cfg = load(RLConfig, "configs/quick.yaml", ["sim.dynamics.draw=train", "sim.dynamics.train.friction=[0.6, 1.4]",
                                                "sim.dynamics.reflect_none=0.5"])
    rec = {"teacher": {"config": to_dict(cfg)}, "dynamics": to_dict(cfg.sim.dynamics)}
    got = _trained_under(rec)
    assert got["draw"] == "train" and got["ranges"]["friction"] == [0.6, 1.4] and got["reflect_none"] == 0.5
    assert got["nominal"]["friction"] == cfg.sim.robot.friction and got["nominal"]["flipper_torque_nm"]["U"] == [80.0, 80.0]
    nominal = load(RLConfig, "configs/quick.yaml", ["sim.dynamics.draw=nominal"])
    got = _trained_under({"teacher": {"config": to_dict(nominal)}})
    assert got["draw"] == "nominal" and "ranges" not in got
    with pytest.raises(ConfigError, match=r"sim\.dynamics\.draw"):      # shifted is for evaluation only
        load(RLConfig, "configs/quick.yaml", ["sim.dynamics.draw=shifted"])
    with pytest.raises(ConfigError, match=r"sim\.dynamics\.train\.laser_noise"):
        load(RLConfig, "configs/quick.yaml", ["sim.dynamics.draw=train", "sim.sensing.height_noise=0.05"])
