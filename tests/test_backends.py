"""MJX and native MuJoCo are one simulator: the same behaviour, the same short rollouts, any terrain mix."""
import dataclasses

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from jaxtrav.config import DemoConfig, SimConfig
from jaxtrav.env.traverse import TraverseEnv
from jaxtrav.eval import behaviour
from jaxtrav.physics.backends import MJXPhysics
from jaxtrav.studies.backend_agreement import compare, record_states
from jaxtrav.terrain import TerrainBank, make_bank, make_terrain


def _sim(backend, **env):
    cfg = SimConfig()
    return dataclasses.replace(cfg, physics=dataclasses.replace(cfg.physics, backend=backend),
                               env=dataclasses.replace(cfg.env, **env),
                               terrain=dataclasses.replace(cfg.terrain, families=("flat",)))


@pytest.fixture(scope="module")
def matrix_mjx():
    sim = _sim("mjx", max_decisions=40)
    cfg = DemoConfig(sim=sim, episodes_per_cell=1)
    bank, names = behaviour.build_bank(cfg)
    return behaviour.run_matrix(cfg, TraverseEnv(sim, bank), bank, names)


@pytest.mark.parametrize("check", [
    "flat: every configuration progresses >= 2 m",
    "step up 0.2 m: climbed in L, not in V",
    "step down 0.3 m: U keeps |pitch| lower than V",
    "stairs 0.12 x 0.30 m: climbed in I once on them",
    "pit: ends the episode (fall or flip) in every configuration",
])
def test_mjx_reproduces_the_behaviour_matrix(matrix_mjx, check):
    assert matrix_mjx["checks"][check], behaviour.format_table(matrix_mjx)


def test_short_rollouts_agree_between_backends():
    res = compare(SimConfig(), n_states=64, batch=32, seed=1, per_family=1)
    assert res["diverged_mjx"] == 0 and res["diverged_native"] == 0
    assert res["pos_cm"]["median"] < 0.2 and res["ang_deg"]["median"] < 0.2, res
    assert res["within_1cm_1deg_pct"] >= 85.0, res


def test_recorded_states_span_whole_episodes():
    cfg = SimConfig()
    env = TraverseEnv(cfg, make_bank(cfg.terrain, "train", 1, 0, families=("flat", "stairs")))
    sims = record_states(env, n_states=48, batch=8, seed=0, horizon=24)
    assert sims.qpos.shape[0] == 48
    # Drawn from all 24 decisions, not only the first ones: late-episode clocks are there too.
    assert float(sims.time.max()) >= 8.0 and float(sims.time.min()) <= 2.0, sims.time
    with pytest.raises(ValueError, match="n_states"):
        record_states(env, n_states=500, batch=8, seed=0, horizon=24)


def test_native_sparse_jacobian_is_the_same_physics():
    """The native backend's Jacobian storage (a speed option) does not change the dynamics beyond rounding,
    on calm states (a robot settling and driving on flat ground)."""
    cfg = SimConfig()
    bank = make_bank(cfg.terrain, "train", 1, 0, families=("flat",))
    out = {}
    for jac in ("dense", "sparse"):
        sim = dataclasses.replace(cfg, physics=dataclasses.replace(cfg.physics, native_jacobian=jac))
        env = TraverseEnv(sim, bank)
        st = jax.vmap(env.reset)(jax.random.split(jax.random.PRNGKey(3), 4), jnp.zeros(4, jnp.int32))
        x0 = np.asarray(st.pipeline_state.qpos[:, 0])
        step = jax.jit(jax.vmap(env.step))
        for _ in range(3):
            st = step(st, jnp.zeros(4, jnp.int32))
        out[jac] = np.asarray(st.pipeline_state.qpos)
        assert np.all(out[jac][:, 0] > x0 + 0.2), (jac, x0, out[jac][:, 0])       # the robots drove
    np.testing.assert_allclose(out["dense"], out["sparse"], atol=1e-4)


@pytest.fixture(scope="module")
def two_terrains():
    cfg = SimConfig()
    # Explicit parameters: the step begins at the nominal obstacle_x (2.4 m), not at a drawn layout.
    bank = TerrainBank.stack([make_terrain(cfg.terrain, "flat", {"roughness": 0.0}, 0),
                              make_terrain(cfg.terrain, "step_up", {"height": 0.15}, 0)], cfg.terrain.cell_size)
    env = TraverseEnv(cfg, bank)
    states = jax.vmap(env.reset)(jax.random.split(jax.random.PRNGKey(0), 2), jnp.array([0, 1]), jnp.array([2, 2]))
    sim = jax.tree.map(np.asarray, states.pipeline_state)
    sim = dataclasses.replace(sim, qpos=sim.qpos.copy())
    sim.qpos[:, 0] = 2.2                      # both robots just before x = 2.4, where the step begins
    ctrl = jax.vmap(env._controls)(sim, env.config_angles[sim.config], sim.speed)
    args = (jnp.asarray(sim.terrain_id), jnp.asarray(sim.qpos), jnp.asarray(sim.qvel), ctrl,
            env.config_torque[sim.config])
    return cfg, bank, env, args


@pytest.mark.parametrize("backend", ["native", "mjx"])
def test_different_terrains_in_one_batch(two_terrains, backend):
    cfg, bank, env, args = two_terrains
    phys = env.physics if backend == "native" else MJXPhysics(cfg, bank)
    f = jax.jit(jax.vmap(phys.advance))
    tid, rest = args[0], args[1:]
    mixed = f(tid, *rest)                                  # [flat, step_up]
    flat = f(jnp.array([0, 0]), *rest)
    step = f(jnp.array([1, 1]), *rest)
    # Each slot sees exactly its own terrain: a mixed batch gives what uniform batches give, bit for bit.
    np.testing.assert_array_equal(np.asarray(mixed.qpos[0]), np.asarray(flat.qpos[0]))
    np.testing.assert_array_equal(np.asarray(mixed.qpos[1]), np.asarray(step.qpos[1]))
    # And the terrain matters: the robot before the step is lifted by it, the one on the flat is not.
    assert float(mixed.qpos[1, 2]) > float(flat.qpos[1, 2]) + 0.01


def test_native_backend_is_deterministic(two_terrains):
    _, _, env, args = two_terrains
    f = jax.jit(jax.vmap(env.physics.advance))
    a, b = f(*args), f(*args)
    for x, y in zip(jax.tree.leaves(a), jax.tree.leaves(b)):
        np.testing.assert_array_equal(np.asarray(x), np.asarray(y))
