"""The gymnasium interfaces."""
import gymnasium
import numpy as np
from gymnasium.utils.env_checker import check_env

from jaxtrav.env.gym import ENV_ID, TraverseGymEnv, TraverseVectorEnv


def test_registered_single_env_passes_the_checker(native_env):
    assert ENV_ID in gymnasium.registry
    env = TraverseGymEnv(env=native_env.env)
    check_env(env, skip_render_check=True)
    obs, info = env.reset(seed=3)
    obs2, _ = env.reset(seed=3)
    np.testing.assert_array_equal(obs, obs2)
    obs, r, term, trunc, info = env.step(env.action_space.sample())
    assert env.observation_space.contains(obs) and isinstance(r, float)


def test_vector_env_numpy_in_and_out(native_env):
    venv = TraverseVectorEnv(3, env=native_env.env)
    obs, _ = venv.reset(seed=0)
    assert isinstance(obs, np.ndarray) and obs.shape == (3, native_env.env.observation_size)
    for _ in range(2):
        obs, rew, term, trunc, info = venv.step(np.array([0, 2, 3]))
    assert rew.shape == (3,) and term.dtype == bool and trunc.dtype == bool
    assert info["final_obs"].shape == obs.shape
    import pytest
    with pytest.raises(ValueError, match="shape"):
        venv.step(np.array([0, 1]))
