"""Gymnasium interfaces over :class:`TraverseEnv`: a registered single env and a batched ``VectorEnv``.

Both take and return numpy. ``gymnasium.make("jaxtrav/Traverse-v0", **kwargs)`` (registered by ``import
jaxtrav``) builds the single env on a bank of train-range terrains; the kwargs are those of
:class:`TraverseGymEnv` (``per_family``, ``split``, ``seed``, ``cfg``, ``bank``). :class:`TraverseVectorEnv`
steps ``num_envs`` of them in one jitted call and resets finished ones in the same step (gymnasium's
SAME_STEP autoreset: the terminal observation is in ``infos["final_obs"]``).

The observation space is a Box with per-feature bounds (:func:`observation_bounds`).
"""
from __future__ import annotations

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
from jaxtrav.env import dynamics  # noqa: E402
from jaxtrav.env.traverse import AutoReset, TraverseEnv  # noqa: E402
from jaxtrav.sensing import observation  # noqa: E402
from jaxtrav.sensing.observation import ObsSpec  # noqa: E402
from jaxtrav.terrain import TerrainBank, make_bank  # noqa: E402


def _default_env(cfg: SimConfig | None, bank: TerrainBank | None, split: str, per_family: int, seed: int):
    cfg = cfg or SimConfig()
    bank = bank if bank is not None else make_bank(cfg.terrain, split, per_family, seed)
    return TraverseEnv(cfg, bank)


def observation_bounds(env: TraverseEnv) -> tuple[np.ndarray, np.ndarray]:
    """(low, high) float32 [observation_size] of ``env.observe``, from the constants of
    :mod:`jaxtrav.sensing.observation`:

    - DEM heights: +-HEIGHT_CLIP (the observation's clip); known mask, failed flags, one-hot: 0 .. 1;
    - pitch +-pi/2, roll +-pi: the ranges of the arcsin / arctan2 taken of the body quaternion;
    - v_real: +-``env.divergence_speed`` (a decision that ends faster counts as diverged and reports 0;
      only a body that went faster inside one decision and slowed down again could exceed it);
    - v_cmd: ``env.speed_range`` (under domain randomisation, the speeds its draw can take);
    - track currents: 0 .. every actuator of the group at its force limit (MuJoCo clamps actuator forces
      to forcerange; the flipper servos' limit is the largest configuration torque), in the observation's
      units;
    - flipper angles: +-pi / ANGLE_SCALE (the hinges are limited well inside +-pi).

    The computed proprioceptive bounds other than 0 are widened by one float32 step, so that rounding never
    puts an observation outside; the clip and the 0 / 1 entries are exact.
    """
    cfg, spec = env.cfg, ObsSpec.of(env.cfg.sensing)
    low = np.zeros(spec.n_obs, np.float32)
    high = np.ones(spec.n_obs, np.float32)                  # masks, flags and one-hots: 0 .. 1
    low[:spec.n_dem], high[:spec.n_dem] = -observation.HEIGHT_CLIP, observation.HEIGHT_CLIP
    force = np.abs(np.asarray(env.physics.mj_model.actuator_forcerange, np.float64)).max(axis=1)
    force[:4] = np.asarray(env.config_torque).max(axis=0)    # flipper servos
    speeds = tuple(cfg.env.speed_range)
    reach = dynamics.reach(cfg.dynamics)
    if reach is not None:                                    # randomised limits and speeds, at their largest
        force[:4] *= reach.servo_torque[1]
        force[4:] *= reach.roller[1]
        speeds = tuple(reach.speed)
    cur_max = np.zeros(6)
    np.add.at(cur_max, np.asarray(env.roller_group), force[4:])
    cur_max[2:] += force[:4]
    cur_max /= cfg.robot.track_torque * observation.CURRENT_PER_TRACK_TORQUE
    ranges = {"pitch": (-np.pi / 2, np.pi / 2), "roll": (-np.pi, np.pi),
              "v_real": (-cfg.env.divergence_speed, cfg.env.divergence_speed), "v_cmd": speeds}
    for i, name in enumerate(("cur_main_l", "cur_main_r", "cur_fl", "cur_fr", "cur_rl", "cur_rr")):
        ranges[name] = (0.0, cur_max[i])
    for name in observation.PROPRIO_NAMES:
        if name.startswith("angle_"):
            ranges[name] = (-np.pi / observation.ANGLE_SCALE, np.pi / observation.ANGLE_SCALE)
    for name, (lo, hi) in ranges.items():
        low[spec.proprio_at(name)], high[spec.proprio_at(name)] = lo, hi
    at = [spec.proprio_at(name) for name in ranges]          # computed bounds: widened
    low[at] = np.where(low[at] == 0, low[at], np.nextafter(low[at], np.float32(-np.inf)))
    high[at] = np.where(high[at] == 0, high[at], np.nextafter(high[at], np.float32(np.inf)))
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
