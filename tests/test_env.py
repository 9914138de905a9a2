"""TraverseEnv: API, controls, probing, divergence, auto-reset."""
import dataclasses

import jax
import jax.numpy as jnp
import numpy as np

from jaxtrav.env.traverse import FIRST_PROBE, N_CONFIGS, STOP, AutoReset

KEY = jax.random.PRNGKey(0)
I, V, L, U = range(4)


def family_id(env, name):
    return int(np.flatnonzero(np.asarray(env.bank.family_id) == env.bank.families.index(name))[0])


def test_reset_and_step_shapes(native_env):
    env = native_env.env
    st = native_env.reset(KEY)
    assert st.obs.shape == (env.observation_size,) and st.obs.dtype == jnp.float32
    assert env.action_size == N_CONFIGS + 1 + env.cfg.sensing.arm_cells
    st = native_env.step(st, jnp.int32(I))
    assert np.isfinite(np.asarray(st.obs)).all() and np.isfinite(float(st.reward))
    assert st.info["privileged"].shape == (2 * 100,)
    f = env.f_vector(st.pipeline_state)
    assert f.shape == (210,)


def test_drives_forward_at_the_commanded_speed_on_flat_ground(native_env):
    env = native_env.env
    st = native_env.reset(KEY, jnp.int32(family_id(env, "flat")), jnp.int32(I))
    x0 = float(st.pipeline_state.qpos[0])
    for _ in range(6):
        st = native_env.step(st, jnp.int32(I))
    v = (float(st.pipeline_state.qpos[0]) - x0) / (6 * env.cfg.env.decision_dt)
    assert 0.7 * float(st.pipeline_state.speed) < v < 1.1 * float(st.pipeline_state.speed)


def test_flipper_switch_takes_servo_time(native_env):
    env = native_env.env
    st = native_env.reset(KEY, jnp.int32(family_id(env, "flat")), jnp.int32(I))
    st = native_env.step(st, jnp.int32(V))                  # I (0 rad) -> V (front -2.4 rad)
    front = float(st.pipeline_state.qpos[env.layout.flipper_qpos[0]])
    slew = env.cfg.robot.flipper_rate * env.cfg.env.decision_dt
    assert abs(front - (-slew)) < 0.15                      # moved at the slew rate, not all the way
    for _ in range(4):
        st = native_env.step(st, jnp.int32(V))
    assert abs(float(st.pipeline_state.qpos[env.layout.flipper_qpos[0]]) - env.cfg.robot.configs["V"].front_angle) < 0.1


def test_probe_halts_the_robot_and_costs_time(native_env):
    env = native_env.env
    st = native_env.reset(KEY, jnp.int32(family_id(env, "flat")), jnp.int32(I))
    st = native_env.step(st, jnp.int32(I))
    x, t = float(st.pipeline_state.qpos[0]), float(st.pipeline_state.time)
    st = native_env.step(st, jnp.int32(FIRST_PROBE + 7))
    assert abs(float(st.pipeline_state.qpos[0]) - x) < 0.03
    assert np.isclose(float(st.pipeline_state.time) - t, max(env.cfg.sensing.probe_time, env.cfg.env.decision_dt))
    assert float(st.metrics["probes"]) == 1 and float(st.metrics["reward/probe"]) < 0
    st = native_env.step(st, jnp.int32(STOP))
    assert float(st.metrics["probes"]) == 0 and float(st.metrics["reward/stuck"]) == 0


def test_standing_still_costs_the_operators_time(native_env):
    """env.reward.stand is paid per STOP and only per STOP (0 by default), and with stand_probes also per
    decision of time a probe holds the robot."""
    from jaxtrav.env.traverse import TraverseEnv
    env = native_env.env
    cfg = dataclasses.replace(env.cfg, env=dataclasses.replace(
        env.cfg.env, reward=dataclasses.replace(env.cfg.env.reward, stand=0.5)))
    paid = TraverseEnv(cfg, env.bank, physics=env.physics)
    step = jax.jit(paid.step)
    st = paid.reset(KEY, jnp.int32(family_id(env, "flat")), jnp.int32(I))
    stood, drove = step(st, jnp.int32(STOP)), step(st, jnp.int32(I))
    assert float(stood.metrics["reward/stand"]) == -0.5 and float(drove.metrics["reward/stand"]) == 0.0
    assert float(native_env.step(st, jnp.int32(STOP)).metrics["reward/stand"]) == 0.0
    assert float(step(st, jnp.int32(FIRST_PROBE + 7)).metrics["reward/stand"]) == 0.0
    # stand_probes: a probe holds the robot for probe_time (1 s, two decisions) and pays stand for each
    cfg = dataclasses.replace(cfg, env=dataclasses.replace(
        cfg.env, reward=dataclasses.replace(cfg.env.reward, stand_probes=True)))
    probed = jax.jit(TraverseEnv(cfg, env.bank, physics=env.physics).step)(st, jnp.int32(FIRST_PROBE + 7))
    held = max(cfg.sensing.probe_time, cfg.env.decision_dt) / cfg.env.decision_dt
    assert np.isclose(float(probed.metrics["reward/stand"]), -0.5 * held) and held == 2.0
    assert np.isclose(float(probed.metrics["reward/probe"]), -cfg.env.reward.probe)


def test_divergence_ends_only_that_episode(native_env):
    b = 2
    st = native_env.vreset(jax.random.split(KEY, b), jnp.array([0, 0]), jnp.array([I, I]))
    ps = st.pipeline_state
    poisoned = ps.qvel.at[1].set(jnp.full_like(ps.qvel[1], 1e9))
    st_bad = st.replace(pipeline_state=dataclasses.replace(ps, qvel=poisoned))
    out_bad = native_env.vstep(st_bad, jnp.array([I, I]))
    out_ok = native_env.vstep(st, jnp.array([I, I]))
    assert float(out_bad.metrics["diverged"][1]) == 1 and float(out_bad.done[1]) == 1
    assert float(out_bad.metrics["diverged"][0]) == 0 and float(out_bad.done[0]) == 0
    np.testing.assert_array_equal(np.asarray(out_bad.pipeline_state.qpos[0]), np.asarray(out_ok.pipeline_state.qpos[0]))
    assert np.isfinite(np.asarray(out_bad.obs)).all() and np.isfinite(np.asarray(out_bad.reward)).all()
    np.testing.assert_array_equal(np.asarray(out_bad.pipeline_state.qpos[1]), np.asarray(ps.qpos[1]))


def test_auto_reset_starts_new_episodes_on_fresh_terrains(native_env):
    env = native_env.env
    ar = AutoReset(env, 4)
    st = jax.jit(ar.reset)(KEY)
    ps = st.pipeline_state
    # Force every slot to be done after this step: put the robots past the goal.
    st = st.replace(pipeline_state=dataclasses.replace(ps, qpos=ps.qpos.at[:, 0].set(5.0)))
    nxt = jax.jit(ar.step)(st, jnp.zeros(4, jnp.int32))
    assert np.all(np.asarray(nxt.done) == 1)
    assert np.all(np.asarray(nxt.pipeline_state.time) == 0)            # new episodes
    assert np.all(np.asarray(nxt.pipeline_state.qpos[:, 0]) < 2.0)
    assert not np.array_equal(np.asarray(nxt.info["terminal_obs"]), np.asarray(nxt.obs))


def test_works_inside_brax_wrappers(native_env):
    from brax.envs.wrappers.training import EpisodeWrapper, VmapWrapper
    env = VmapWrapper(EpisodeWrapper(native_env.env, episode_length=10, action_repeat=1), batch_size=2)
    st = jax.jit(env.reset)(KEY)
    st = jax.jit(env.step)(st, jnp.array([I, L]))
    assert st.obs.shape == (2, native_env.env.observation_size)
    assert np.all(np.asarray(st.info["steps"]) == 1)


def test_the_fall_is_measured_from_the_tracks_in_every_start_configuration(native_env):
    """A fall is the body sinking fall_depth below where it would start on its main tracks: started in U (the
    body raised on its flippers) the reference is the one started in I has, so a robot that starts in U and
    lowers its flippers has the same margin before a step counts as a fall (else a 0.32 m step down, which
    I, L and U descend from an I start, was a fall from a U start)."""
    env = native_env.env
    flat = jnp.int32(family_id(env, "flat"))
    st_i, st_u = native_env.reset(KEY, flat, jnp.int32(I)), native_env.reset(KEY, flat, jnp.int32(U))
    z_i, z_u = float(st_i.pipeline_state.qpos[2]), float(st_u.pipeline_state.qpos[2])
    assert z_u > z_i + 0.1                                      # U holds the body higher
    assert float(st_u.pipeline_state.z_tracks) == float(st_i.pipeline_state.z_tracks)
    assert abs(float(st_i.pipeline_state.z_tracks) - z_i) < 0.01   # in I the body rests on its tracks
