"""Gymnasium interfaces over :class:`TraverseEnv`: a registered single env and a batched ``VectorEnv``.

Both take and return numpy. ``gymnasium.make("jaxtrav/Traverse-v0", **kwargs)`` (registered by ``import
jaxtrav``) builds the single env on a bank of train-range terrains; the kwargs are those of
:class:`TraverseGymEnv` (``per_family``, ``split``, ``seed``, ``cfg``, ``bank``). :class:`TraverseVectorEnv`
steps ``num_envs`` of them in one jitted call and resets finished ones in the same step (gymnasium's
SAME_STEP autoreset: the terminal observation is in ``infos["final_obs"]``).

The observation space is a Box with per-feature bounds (:func:`observation_bounds`).
"""
from __future__ import annotations

import dataclasses

from jaxtrav import console

console.quiet_warp_import()  # before brax / mujoco.mjx load (jaxtrav.configure_xla does the same)

import gymnasium  # noqa: E402
import jax  # noqa: E402
import jax.numpy as jnp  # noqa: E402
import numpy as np  # noqa: E402
from gymnasium import spaces  # noqa: E402
from gymnasium.vector import AutoresetMode, VectorEnv  # noqa: E402
from gymnasium.vector.utils import batch_space  # noqa: E402

from jaxtrav import ENV_ID  # noqa: E402,F401  (re-exported: jaxtrav.env.gym.ENV_ID)
from jaxtrav.config import SimConfig  # noqa: E402
from jaxtrav.env.traverse import PROPRIO_NAMES, AutoReset, SimState, TraverseEnv  # noqa: E402
from jaxtrav.sensing import dem as dem_lib  # noqa: E402
from jaxtrav.terrain import TerrainBank, make_bank  # noqa: E402


def _default_env(cfg: SimConfig | None, bank: TerrainBank | None, split: str, per_family: int, seed: int):
    cfg = cfg or SimConfig()
    bank = bank if bank is not None else make_bank(cfg.terrain, split, per_family, seed)
    return TraverseEnv(cfg, bank)


_BIG = 1e30  # "very high ground" for observe; a bound that comes back this large means observe does not clip


def _extreme_obs(env: TraverseEnv) -> tuple[np.ndarray, np.ndarray]:
    """``env.observe`` of two made-up states: every DEM cell known at -_BIG / +_BIG m, the flipper hinges at
    -pi / +pi, the actuator forces at 0 / their limits (the model's forcerange for the rollers, the largest
    configuration torque for the flipper servos, as ``Physics.advance`` sets it)."""
    cfg, lay = env.cfg, env.layout
    tmpl = jax.eval_shape(env.reset, jax.random.PRNGKey(0)).pipeline_state
    zeros = {f.name: np.zeros(getattr(tmpl, f.name).shape, getattr(tmpl, f.name).dtype)
             for f in dataclasses.fields(SimState) if f.name != "memory"}
    mshape = dem_lib.memory_shape(cfg.terrain, cfg.sensing)
    qpos = np.asarray(env.qpos0, np.float32).copy()
    qpos[0:3] = (cfg.terrain.length / 2, 0.0, 0.0)       # mid-map: the DEM cells lie inside the memory
    qpos[3:7] = (1.0, 0.0, 0.0, 0.0)
    f_max = np.abs(np.asarray(env.physics.mj_model.actuator_forcerange, np.float32)).max(axis=1)
    f_max[:4] = np.asarray(env.config_torque).max(axis=0)
    states = []
    for sign in (-1.0, 1.0):
        q = qpos.copy()
        q[list(lay.flipper_qpos)] = sign * np.pi
        mem = dem_lib.Memory(height=np.full(mshape, sign * _BIG, np.float32), count=np.ones(mshape, np.int32),
                             failed=np.zeros(mshape, bool))
        force = f_max if sign > 0 else np.zeros_like(f_max)
        states.append(SimState(**dict(zeros, qpos=q, memory=mem, force=force.astype(zeros["force"].dtype))))
    both = jax.tree.map(lambda *x: np.stack(x), *states)
    lo, hi = np.asarray(jax.jit(jax.vmap(env.observe))(both))
    return lo, hi


def observation_bounds(env: TraverseEnv) -> tuple[np.ndarray, np.ndarray]:
    """(low, high) float32 [observation_size] of ``env.observe``, slice by slice (``PROPRIO_NAMES`` order
    after the DEM), taken from observe's own clip and scale constants where it has them:

    - DEM heights: observe's clip (+-1 m), found by observing ground far above / below the robot;
    - known mask, probe-failed flags of the arm cells, configuration one-hot: 0 .. 1;
    - pitch +-pi/2, roll +-pi: the ranges of the arcsin / arctan2 that observe takes of the body quaternion;
    - v_real: +-``env.divergence_speed``. Not a clip: v_real is the forward distance over the decision over
      its duration, and a decision that ends faster than divergence_speed counts as diverged and reports 0;
      only a body that went faster than that inside one decision and slowed down again could exceed it;
    - v_cmd: ``env.speed_range``;
    - track currents: 0 .. observe of every actuator at its force limit (MuJoCo clamps actuator forces to
      forcerange; the flipper servos' limit is the configuration torque);
    - flipper angles: observe of the hinges at +-pi. The hinges are limited at the model's joint range, well
      inside +-pi; MuJoCo's limits are soft, so pi leaves room for a small overshoot.

    Computed bounds other than 0 are widened by one float32 step so that rounding never puts an observation
    outside.
    """
    cfg = env.cfg
    n_dem = cfg.sensing.dem_lines * cfg.sensing.dem_cols
    lo_obs, hi_obs = _extreme_obs(env)
    low = np.zeros(env.observation_size, np.float32)
    high = np.ones(env.observation_size, np.float32)       # masks and one-hots: 0 .. 1
    low[:n_dem], high[:n_dem] = lo_obs[:n_dem].min(), hi_obs[:n_dem].max()
    at = {name: 2 * n_dem + env.n_probe + i for i, name in enumerate(PROPRIO_NAMES)}
    half_pi, pi = np.float32(np.pi / 2), np.float32(np.pi)
    rounded = []
    for name, (lo, hi) in {"pitch": (-half_pi, half_pi), "roll": (-pi, pi),
                           "v_real": (-cfg.env.divergence_speed, cfg.env.divergence_speed),
                           "v_cmd": tuple(cfg.env.speed_range)}.items():
        low[at[name]], high[at[name]] = lo, hi
        rounded.append(at[name])
    for name in PROPRIO_NAMES:
        if name.startswith("cur_"):
            low[at[name]], high[at[name]] = lo_obs[at[name]], hi_obs[at[name]]   # 0 (|force|) .. limit
            rounded.append(at[name])
        elif name.startswith("angle_"):
            low[at[name]], high[at[name]] = lo_obs[at[name]], hi_obs[at[name]]
            rounded.append(at[name])
    m = env.physics.mj_model
    jr = np.asarray(m.jnt_range)[np.isin(m.jnt_qposadr, env.layout.flipper_qpos)]
    assert np.all(np.abs(jr) < np.pi), f"flipper joint range {jr} reaches +-pi: widen observation_bounds"
    for b, inf in ((low, -np.inf), (high, np.inf)):
        b[np.abs(b) >= _BIG / 2] = inf                     # a slice observe does not clip: unbounded
    idx = np.asarray(rounded)
    low[idx] = np.where(low[idx] == 0, low[idx], np.nextafter(low[idx], np.float32(-np.inf)))
    high[idx] = np.where(high[idx] == 0, high[idx], np.nextafter(high[idx], np.float32(np.inf)))
    return low, high


def _spaces(env: TraverseEnv):
    low, high = observation_bounds(env)
    obs = spaces.Box(low, high, (env.observation_size,), np.float32)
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
    """Register ``jaxtrav/Traverse-v0`` (``import jaxtrav`` already does; idempotent, never warns)."""
    import jaxtrav
    jaxtrav.register_envs()


register()
