"""The gymnasium interfaces."""
import os
import subprocess
import sys
import warnings
from pathlib import Path

import gymnasium
import numpy as np
import pytest
from gymnasium.utils.env_checker import check_env

from jaxtrav.env.gym import ENV_ID, TraverseGymEnv, TraverseVectorEnv, observation_bounds
from jaxtrav.sensing.observation import PROPRIO_NAMES

ROOT = Path(__file__).resolve().parents[1]
STEP_INFO = {"success", "flipped", "fell", "diverged", "unsafe", "x"}


def test_registered_single_env_passes_the_checker(native_env):
    assert ENV_ID in gymnasium.registry
    env = TraverseGymEnv(env=native_env.env)
    with warnings.catch_warnings(record=True) as w:
        warnings.simplefilter("always")
        check_env(env, skip_render_check=True)
    box = [str(x.message) for x in w if "Box" in str(x.message) or "observation space" in str(x.message)]
    assert not box, box
    obs, info = env.reset(seed=3)
    obs2, _ = env.reset(seed=3)
    np.testing.assert_array_equal(obs, obs2)
    obs, r, term, trunc, info = env.step(env.action_space.sample())
    assert env.observation_space.contains(obs) and isinstance(r, float)


def test_observation_box_is_bounded_and_holds_random_steps(native_env):
    env = TraverseGymEnv(env=native_env.env)
    space = env.observation_space
    assert np.all(np.isfinite(space.low)) and np.all(np.isfinite(space.high)) and np.all(space.low < space.high)
    s = native_env.env.cfg.sensing
    n_dem = s.dem_lines * s.dem_cols
    assert space.low[0] == -1.0 and space.high[0] == 1.0                 # observe's +-1 m height clip
    assert np.all(space.low[n_dem:2 * n_dem] == 0) and np.all(space.high[n_dem:2 * n_dem] == 1)   # known mask
    v_cmd = space.low.size - len(PROPRIO_NAMES) + PROPRIO_NAMES.index("v_cmd")
    lo, hi = native_env.env.cfg.env.speed_range
    assert space.low[v_cmd] <= lo and space.high[v_cmd] >= hi
    env.action_space.seed(0)
    obs, _ = env.reset(seed=1)
    seen = [obs]
    for _ in range(8):
        obs, _, term, trunc, _ = env.step(env.action_space.sample())
        seen.append(obs)
        if term or trunc:
            obs, _ = env.reset()
            seen.append(obs)
    for o in seen:
        out = np.flatnonzero((o < space.low) | (o > space.high))
        assert space.contains(o), [(int(i), float(o[i]), float(space.low[i]), float(space.high[i])) for i in out]
    low, high = observation_bounds(native_env.env)                    # a fresh array each call
    low[0] = 5.0
    assert observation_bounds(native_env.env)[0][0] == -1.0


def test_vector_env_numpy_in_and_out(native_env):
    venv = TraverseVectorEnv(3, env=native_env.env)
    assert venv.single_observation_space == TraverseGymEnv(env=native_env.env).observation_space
    obs, _ = venv.reset(seed=0)
    assert isinstance(obs, np.ndarray) and obs.shape == (3, native_env.env.observation_size)
    for _ in range(2):
        obs, rew, term, trunc, info = venv.step(np.array([0, 2, 3]))
    assert rew.shape == (3,) and term.dtype == bool and trunc.dtype == bool
    assert info["final_obs"].shape == obs.shape
    assert venv.observation_space.contains(obs)
    with pytest.raises(ValueError, match="shape"):
        venv.step(np.array([0, 1]))


def test_outside_client_loop_through_gymnasium_make():
    """What a stable-baselines3-style client does: make by id after a bare ``import jaxtrav``, reset with a
    seed, step with sampled actions until the episode ends, reset again."""
    import jaxtrav  # noqa: F401  (registers the id; all a client imports)
    env = gymnasium.make(ENV_ID, per_family=1)          # the conftest bank: its compiled reset/step are cached
    twin = gymnasium.make(ENV_ID, per_family=1)
    assert isinstance(env.observation_space, gymnasium.spaces.Box)
    assert isinstance(env.action_space, gymnasium.spaces.Discrete)
    obs, info = env.reset(seed=7)
    obs_twin, _ = twin.reset(seed=7)
    np.testing.assert_array_equal(obs, obs_twin)
    assert set(info) == {"family"}
    env.action_space.seed(7)
    steps, done = 0, False
    while not done:
        assert obs.dtype == np.float32 and obs.shape == env.observation_space.shape
        assert env.observation_space.contains(obs)
        obs, reward, terminated, truncated, info = env.step(env.action_space.sample())
        assert isinstance(reward, float) and isinstance(terminated, bool) and isinstance(truncated, bool)
        assert set(info) == STEP_INFO
        steps, done = steps + 1, terminated or truncated
        assert steps <= env.unwrapped.env.cfg.env.max_decisions
    assert env.observation_space.contains(obs)
    obs, info = env.reset()
    assert env.observation_space.contains(obs) and set(info) == {"family"}
    env.close()
    twin.close()


def test_make_with_module_prefix_needs_no_import():
    """``gymnasium.make("jaxtrav:jaxtrav/Traverse-v0")`` imports jaxtrav itself (a fresh process)."""
    code = ("import gymnasium, sys\n"
            "assert 'jaxtrav' not in sys.modules\n"
            "env = gymnasium.make('jaxtrav:jaxtrav/Traverse-v0', per_family=1)\n"
            "print(env.spec.id, env.observation_space.shape, env.action_space.n)\n")
    env = {k: v for k, v in os.environ.items()}
    env["PYTHONPATH"] = str(ROOT) + os.pathsep + env.get("PYTHONPATH", "")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=120, cwd=ROOT,
                         env=env, check=False)
    assert out.returncode == 0, out.stderr
    assert out.stdout.split()[0] == ENV_ID
    assert "Failed to import warp" not in out.stdout
