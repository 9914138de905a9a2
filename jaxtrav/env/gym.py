"""Gymnasium interfaces over :class:`TraverseEnv`: a registered single env and a batched ``VectorEnv``.

Both take and return numpy. ``gymnasium.make("jaxtrav/Traverse-v0")`` builds the single env on a bank of
train-range terrains; :class:`TraverseVectorEnv` steps ``num_envs`` of them in one jitted call and resets
finished ones in the same step (gymnasium's SAME_STEP autoreset: the terminal observation is in
``infos["final_obs"]``).
"""
from __future__ import annotations

import gymnasium
import jax
import jax.numpy as jnp
import numpy as np
from gymnasium import spaces
from gymnasium.vector import AutoresetMode, VectorEnv
from gymnasium.vector.utils import batch_space

from jaxtrav.config import SimConfig
from jaxtrav.env.traverse import AutoReset, TraverseEnv
from jaxtrav.terrain import TerrainBank, make_bank

ENV_ID = "jaxtrav/Traverse-v0"


def _default_env(cfg: SimConfig | None, bank: TerrainBank | None, split: str, per_family: int, seed: int):
    cfg = cfg or SimConfig()
    bank = bank if bank is not None else make_bank(cfg.terrain, split, per_family, seed)
    return TraverseEnv(cfg, bank)


def _spaces(env: TraverseEnv):
    obs = spaces.Box(-np.inf, np.inf, (env.observation_size,), np.float32)
    return obs, spaces.Discrete(env.action_size)


def _info(state) -> dict:
    m = state.metrics
    return {"success": bool(m["success"]), "flipped": bool(m["flipped"]), "fell": bool(m["fell"]),
            "diverged": bool(m["diverged"]), "unsafe": bool(m["unsafe"]), "x": float(m["x"])}


class TraverseGymEnv(gymnasium.Env):
    """One tracked robot, numpy in and out. Observation: ``TraverseEnv.observe``; action: Discrete."""

    metadata = {"render_modes": []}

    def __init__(self, cfg: SimConfig | None = None, bank: TerrainBank | None = None, split: str = "train",
                 per_family: int = 2, seed: int = 0, env: TraverseEnv | None = None):
        self.env = env or _default_env(cfg, bank, split, per_family, seed)
        self.observation_space, self.action_space = _spaces(self.env)
        self._reset = jax.jit(self.env.reset)
        self._step = jax.jit(self.env.step)
        self.state = None

    def reset(self, *, seed: int | None = None, options: dict | None = None):
        super().reset(seed=seed)
        key = jax.random.PRNGKey(int(self.np_random.integers(2**31 - 1)))
        self.state = self._reset(key)
        return np.asarray(self.state.obs), {"family": int(self.state.info["family"])}

    def step(self, action):
        if self.state is None:
            raise RuntimeError("call reset() before step()")
        if not self.action_space.contains(int(action)):
            raise ValueError(f"action {action!r} is not in {self.action_space}")
        self.state = self._step(self.state, jnp.int32(action))
        truncated = bool(self.state.info["truncation"])
        terminated = bool(self.state.done) and not truncated
        return (np.asarray(self.state.obs), float(self.state.reward), terminated, truncated, _info(self.state))


class TraverseVectorEnv(VectorEnv):
    """``num_envs`` robots stepped together in one jitted call; numpy in and out."""

    metadata = {"render_modes": [], "autoreset_mode": AutoresetMode.SAME_STEP}

    def __init__(self, num_envs: int, cfg: SimConfig | None = None, bank: TerrainBank | None = None,
                 split: str = "train", per_family: int = 2, seed: int = 0, env: TraverseEnv | None = None):
        self.env = env or _default_env(cfg, bank, split, per_family, seed)
        self.num_envs = num_envs
        self.single_observation_space, self.single_action_space = _spaces(self.env)
        self.observation_space = batch_space(self.single_observation_space, num_envs)
        self.action_space = batch_space(self.single_action_space, num_envs)
        self._batched = AutoReset(self.env, num_envs)
        self._reset = jax.jit(self._batched.reset)
        self._step = jax.jit(self._batched.step)
        self.state = None
        self._key = jax.random.PRNGKey(seed)

    def reset(self, *, seed: int | None = None, options: dict | None = None):
        if seed is not None:
            self._key = jax.random.PRNGKey(seed)
        self._key, k = jax.random.split(self._key)
        self.state = self._reset(k)
        return np.asarray(self.state.obs), {}

    def step(self, actions):
        actions = np.asarray(actions)
        if actions.shape != (self.num_envs,):
            raise ValueError(f"actions must have shape ({self.num_envs},), got {actions.shape}")
        if actions.min() < 0 or actions.max() >= self.single_action_space.n:
            raise ValueError(f"actions must be in [0, {self.single_action_space.n}), got {actions}")
        self.state = self._step(self.state, jnp.asarray(actions, jnp.int32))
        done = np.asarray(self.state.done).astype(bool)
        trunc = np.asarray(self.state.info["truncation"]).astype(bool) & done
        infos = {"final_obs": np.asarray(self.state.info["terminal_obs"]), "_final_obs": done,
                 "success": np.asarray(self.state.metrics["success"]).astype(bool)}
        return (np.asarray(self.state.obs), np.asarray(self.state.reward), done & ~trunc, trunc, infos)


def register() -> None:
    if ENV_ID not in gymnasium.registry:
        gymnasium.register(id=ENV_ID, entry_point="jaxtrav.env.gym:TraverseGymEnv")


register()
