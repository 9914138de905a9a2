"""The behaviour matrix: configurations matter as the thesis says (native backend; MJX in test_backends)."""
from jaxtrav.config import CONFIG_NAMES


def test_flat_ground_every_configuration_progresses(matrix_native):
    assert matrix_native["checks"]["flat: every configuration progresses >= 2 m"]


def test_step_up_is_climbed_in_L_not_V(matrix_native):
    assert matrix_native["checks"]["step up 0.2 m: climbed in L, not in V"]


def test_step_down_U_keeps_pitch_lower_than_V(matrix_native):
    assert matrix_native["checks"]["step down 0.3 m: U keeps |pitch| lower than V"]


def test_stairs_are_climbed_in_I_once_on_them(matrix_native):
    assert matrix_native["checks"]["stairs 0.12 x 0.30 m: climbed in I once on them"]


def test_pit_ends_the_episode_in_every_configuration(matrix_native):
    assert matrix_native["checks"]["pit: ends the episode (fall or flip) in every configuration"]


def test_reflective_patch_leaves_nan_cells_that_probes_fill(matrix_native):
    foil = matrix_native["foil"]
    assert foil["nan_arm_before"] > 0 and foil["nan_arm_after"] == 0


def test_impassable_families_are_never_successes_when_driving_blind(matrix_native):
    for name, row in matrix_native["table"].items():
        if name.startswith(("pit", "foil_pit")):
            assert all(cell["success"] == 0 for cell in row.values()), name


def test_no_physics_divergence_in_the_matrix(matrix_native):
    bad = [(name, c) for name, row in matrix_native["table"].items() for c, cell in row.items() if cell["diverged"]]
    assert not bad


def test_the_stick_is_measured_from_where_the_robot_stands(matrix_native):
    """The env's clearance (body centre above the lowest contact, from the flipper angles: where the stick's
    reach starts) is the body's height over flat ground as the physics settles it, in every configuration,
    U's flippers holding it about 0.135 m higher than the tracks do; and the env's probe reaches from there."""
    import dataclasses

    import jax
    import jax.numpy as jnp
    import numpy as np
    env, names = matrix_native["env"], matrix_native["names"]
    n = len(CONFIG_NAMES)
    configs = jnp.arange(n, dtype=jnp.int32)
    state = jax.jit(jax.vmap(env.reset))(jax.random.split(jax.random.PRNGKey(0), n),
                                         jnp.full(n, names.index("flat"), jnp.int32), configs)
    step = jax.jit(jax.vmap(env.step))
    for _ in range(2):
        state = step(state, configs)
    ps = state.pipeline_state
    clearance = np.asarray(jax.vmap(env.clearance)(ps))
    body = np.asarray(ps.qpos[:, 2])      # flat ground at height 0
    np.testing.assert_allclose(body, clearance, atol=0.01)
    assert clearance[CONFIG_NAMES.index("U")] - clearance[CONFIG_NAMES.index("I")] > 0.1

    # Through env.step: set down level 0.55 m before a foil patch (which the laser never sees) and lifted off
    # the ground, the robot probes a hidden cell 0.15 m into it. Lifted 0.25 m, the ground lies 0.25 m below
    # its lowest contact, inside the stick's reach (0.35 m) in every configuration (measured from the tracks'
    # plane, U's probe would fail); lifted 0.45 m it is out of reach in every one.
    from jaxtrav.env.traverse import FIRST_PROBE
    start = jax.jit(jax.vmap(env.reset))(jax.random.split(jax.random.PRNGKey(0), n),
                                         jnp.full(n, names.index("foil_flat"), jnp.int32), configs)
    k = 4 * env.cfg.sensing.dem_cols + 2            # DEM line 15, the middle column
    probe = jnp.full(n, FIRST_PROBE + k, jnp.int32)
    for lift, fails in ((0.25, False), (0.45, True)):
        ps0 = start.pipeline_state
        qpos = ps0.qpos.at[:, 0].set(env.cfg.terrain.obstacle_x - 0.55).at[:, 2].add(lift)
        lifted = start.replace(pipeline_state=dataclasses.replace(ps0, qpos=qpos))
        h = np.asarray(jax.vmap(env.dem)(lifted.pipeline_state)[0]).reshape(n, -1)
        assert np.isnan(h[:, (env.cfg.sensing.arm_first_line - 1) * env.cfg.sensing.dem_cols + k]).all()
        failed = np.asarray(step(lifted, probe).pipeline_state.memory.failed.reshape(n, -1).any(axis=1))
        assert (failed == fails).all(), (lift, dict(zip(CONFIG_NAMES, failed)))


def test_the_stall_test_reads_a_stall_and_not_driving_or_standing():
    """Through env.step (native physics): driving I into a 0.40 m step (higher than any configuration climbs)
    the robot stalls, and :meth:`ObsSpec.stalled` (the stall rule's test, at its default reading) then reads
    true; it reads true only after a decision with no progress, never while driving on flat ground in any
    configuration, nor after standing there for two decisions. After the first decision of a stand it reads
    true: the currents still hold the halt's braking (the rule's documented limit, docs/training.md)."""
    import jax
    import jax.numpy as jnp
    import numpy as np

    from jaxtrav.config import STALL_CURRENT, STALL_SPEED, SimConfig
    from jaxtrav.env.traverse import STOP, TraverseEnv
    from jaxtrav.sensing.observation import ObsSpec, current_unit
    from jaxtrav.terrain import TerrainBank
    from jaxtrav.terrain.generator import make_terrain
    sim = SimConfig()
    bank = TerrainBank.stack([make_terrain(sim.terrain, "flat", {"roughness": 0.0}, seed=1),
                              make_terrain(sim.terrain, "step_up", {"height": 0.40}, seed=1)], sim.terrain.cell_size)
    env, spec = TraverseEnv(sim, bank), ObsSpec.of(sim.sensing)
    n = len(CONFIG_NAMES)
    tids = jnp.array([0] * n + [1], jnp.int32)
    configs = jnp.array(list(range(n)) + [CONFIG_NAMES.index("I")], jnp.int32)
    state = jax.jit(jax.vmap(env.reset))(jax.random.split(jax.random.PRNGKey(0), n + 1), tids, configs)
    step = jax.jit(jax.vmap(env.step))
    current = STALL_CURRENT / current_unit(sim)
    stalled, progress, alive = [], [], []
    for t in range(18):
        x0, was_alive = state.pipeline_state.qpos[:, 0], state.done < 0.5
        state = step(state, configs if t < 16 else jnp.full(n + 1, STOP, jnp.int32))
        stalled.append(np.asarray(spec.stalled(state.obs, STALL_SPEED, current)))
        progress.append(np.asarray(state.pipeline_state.qpos[:, 0] - x0))
        alive.append(np.asarray(was_alive))
    stalled, progress, alive = np.array(stalled), np.array(progress), np.array(alive)
    assert not stalled[1:16, :n].any(), "read a stall while driving on flat ground"
    assert stalled[16, :n].all(), "the first decision of a stand no longer reads as a stall: update the docs"
    assert not stalled[17, :n].any(), "read a stall after standing for two decisions"
    at_step = stalled[:, n] & alive[:, n]
    assert at_step.any(), "no stall read at the 0.40 m step"
    assert (progress[at_step, n] < 0.01).all(), "read a stall after a decision that made progress"
