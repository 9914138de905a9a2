"""The student's input: what the robot senses, raw, NaN where the DEM is unknown.

One float32 vector ``x`` [n_dem + n_arm + 18] (143 with the default sensing), in this order:

  dem_h_lLL_cC   [lines * cols]  DEM heights (m) relative to the robot's ground plane, line-major (line 1 the
                                 rearmost, lines 11.. ahead; column 1 on the left); NaN where the cell is unknown
                                 (never seen by the laser nor probed, or probed in vain). Not clipped.
  arm_failed_lLL_cC [n_arm]      1.0 where the arm probed the cell and found no ground in reach, else 0.0
                                 (arm lines, line-major)
  pitch, roll                    rad (body Euler angles; pitch > 0 nose down, as the env's obs)
  v_real, v_cmd                  m/s: forward speed over the last decision; the operator's commanded speed
  cur_main_l .. cur_rr [6]       N m: the simulator's proxy of the six track-motor currents (|torque| of each
                                 main track's rollers; each flipper's servo plus its rollers), not normalised
  config_I .. config_U [4]       one-hot of the configuration being driven
  angle_front_left .. [4]        rad: flipper angles (FLIPPERS order), not normalised

It is built from the simulator state the way the robot's own software would build it (``sense``), not from
the env's NaN-free observation: the NaN cells are exactly the unknown ones (count 0), and the known
heights and proprioception are the same quantities the observation is made of, before its fill, clipping
and scaling. Everything else (masking, clipping, normalisation) happens inside the student.
"""
from __future__ import annotations

import dataclasses

import jax
import jax.numpy as jnp

from jaxtrav.config import CONFIG_NAMES, SensingConfig
from jaxtrav.env.traverse import N_CONFIGS
from jaxtrav.robot.mjcf import FLIPPERS
from jaxtrav.sensing import dem as dem_lib

PROPRIO = (("pitch", "rad"), ("roll", "rad"), ("v_real", "m/s"), ("v_cmd", "m/s"),
           ("cur_main_l", "N m"), ("cur_main_r", "N m"), ("cur_fl", "N m"), ("cur_fr", "N m"),
           ("cur_rl", "N m"), ("cur_rr", "N m")) + tuple((f"config_{c}", "one-hot") for c in CONFIG_NAMES) \
    + tuple((f"angle_{f}", "rad") for f in FLIPPERS)


@dataclasses.dataclass(frozen=True)
class SenseLayout:
    """Where the pieces of the raw input sit, and their names."""
    lines: int
    cols: int
    arm_first_line: int      # 1-based
    arm_last_line: int       # 1-based

    @staticmethod
    def of(s: SensingConfig) -> SenseLayout:
        return SenseLayout(s.dem_lines, s.dem_cols, s.arm_first_line, s.arm_last_line)

    @property
    def n_dem(self) -> int:
        return self.lines * self.cols

    @property
    def n_arm(self) -> int:
        return (self.arm_last_line - self.arm_first_line + 1) * self.cols

    @property
    def n_proprio(self) -> int:
        return len(PROPRIO)

    @property
    def n_inputs(self) -> int:
        return self.n_dem + self.n_arm + self.n_proprio

    @property
    def arm_dem_slice(self) -> slice:
        """The arm cells' heights inside the input (a contiguous block: the arm lines are whole lines)."""
        a = (self.arm_first_line - 1) * self.cols
        return slice(a, a + self.n_arm)

    @property
    def failed_slice(self) -> slice:
        return slice(self.n_dem, self.n_dem + self.n_arm)

    @property
    def proprio_slice(self) -> slice:
        return slice(self.n_dem + self.n_arm, self.n_inputs)

    def cell_names(self) -> list:
        """Arm cell k (probe action FIRST_PROBE + k) -> "lLL_cC" (1-based line and column)."""
        return [f"l{line:02d}_c{col}" for line in range(self.arm_first_line, self.arm_last_line + 1)
                for col in range(1, self.cols + 1)]

    def input_features(self) -> list:
        """[{name, unit, nan}] of every input, in order."""
        out = [{"name": f"dem_h_l{line:02d}_c{col}", "unit": "m", "nan": "unknown cell"}
               for line in range(1, self.lines + 1) for col in range(1, self.cols + 1)]
        out += [{"name": f"arm_failed_{c}", "unit": "flag 0/1", "nan": "not allowed"} for c in self.cell_names()]
        out += [{"name": n, "unit": u, "nan": "not allowed"} for n, u in PROPRIO]
        return out

    def input_names(self) -> list:
        return [f["name"] for f in self.input_features()]

    def probe_mask(self, x):
        """[..., n_arm] bool: probeable arm cells = unknown (NaN) and not already probed in vain (failed flag
        < 0.5); works on jax and numpy arrays alike."""
        return (x[..., self.arm_dem_slice] != x[..., self.arm_dem_slice]) & (x[..., self.failed_slice] < 0.5)


def sense(env, sim) -> jax.Array:
    """The raw input [n_inputs] float32 of one env slot from its ``pipeline_state`` (a ``SimState``)."""
    s = env.cfg.sensing
    h, _, failed = env.dem(sim)                          # heights NaN where the count is 0
    roll, pitch, _ = dem_lib.quat_to_rpy(sim.qpos[3:7])
    arm = failed[s.arm_first_line - 1:s.arm_last_line].reshape(-1)
    angles = sim.qpos[jnp.array(env.layout.flipper_qpos)]
    proprio = jnp.concatenate([jnp.stack([pitch, roll, sim.v_real, sim.speed]), env.currents(sim),
                               jax.nn.one_hot(sim.config, N_CONFIGS), angles])
    return jnp.concatenate([h.reshape(-1), arm.astype(jnp.float32), proprio]).astype(jnp.float32)


def sense_batch(env, sims) -> jax.Array:
    """``sense`` over a batch of slots: [B, n_inputs]."""
    return jax.vmap(lambda s: sense(env, s))(sims)


def teacher_obs(cfg, x: jax.Array) -> jax.Array:
    """The env's NaN-free observation (``TraverseEnv.observe``) rebuilt from raw inputs x [..., n]: what the
    teacher sees of the same sensing. ``cfg`` is the SimConfig. Used to label inputs the env never produced
    (the augmented ones, with extra unknown cells); equal to ``env.observe`` on visited states."""
    lay = SenseLayout.of(cfg.sensing)
    h = x[..., :lay.n_dem]
    known = ~jnp.isnan(h)
    p = x[..., lay.proprio_slice]
    cur = p[..., 4:10] / jnp.float32(cfg.robot.track_torque * 4)
    proprio = jnp.concatenate([p[..., :4], cur, p[..., 10:14], p[..., 14:18] / 3.0], axis=-1)
    obs = jnp.concatenate([jnp.clip(jnp.where(known, h, 0.0), -1.0, 1.0), known.astype(jnp.float32),
                           x[..., lay.failed_slice], proprio], axis=-1)
    return jnp.nan_to_num(obs).astype(jnp.float32)


def hide_cells(lay: SenseLayout, front_first_line: int, x: jax.Array, key: jax.Array) -> jax.Array:
    """Augmentation: raw inputs x [M, n] with extra DEM cells made unknown (NaN), as a larger reflective
    patch, an occlusion behind an edge or scattered misses would leave them: per sample, with probability
    0.7 a rectangle of lines ahead (from a random line to a random later one, a random run of >= 2 columns),
    with 0.3 a rectangle of lines behind, with 0.3 a random dropout of up to 60 % of all cells (at least one
    of the three). Failed-probe flags and proprioception are kept."""
    m = x.shape[0]
    L, C, f = lay.lines, lay.cols, front_first_line - 1
    ks = jax.random.split(key, 10)
    lines = jnp.arange(L)[None, :, None]
    cols = jnp.arange(C)[None, None, :]

    def rect(k1, k2, k3, k4, lo, hi):
        l0 = jax.random.randint(k1, (m,), lo, hi)
        l1 = l0 + jnp.floor(jax.random.uniform(k2, (m,)) * (hi - l0)).astype(jnp.int32)
        width = jax.random.randint(k3, (m,), min(2, C), C + 1)
        c0 = jnp.floor(jax.random.uniform(k4, (m,)) * (C - width + 1)).astype(jnp.int32)
        r = lambda v: v[:, None, None]
        return (lines >= r(l0)) & (lines <= r(l1)) & (cols >= r(c0)) & (cols < r(c0 + width))

    front = rect(ks[0], ks[1], ks[2], ks[3], f, L)
    rear = rect(ks[4], ks[5], ks[6], ks[7], 0, max(f, 1))
    drop = jax.random.uniform(ks[8], (m, L, C)) < 0.6 * jax.random.uniform(ks[9], (m, 1, 1))
    u = jax.random.uniform(jax.random.fold_in(key, 1), (m, 3)) < jnp.array([0.7, 0.3, 0.3])
    u = u.at[:, 0].set(u[:, 0] | ~jnp.any(u, -1))
    hide = (u[:, 0, None, None] & front) | (u[:, 1, None, None] & rear) | (u[:, 2, None, None] & drop)
    h = jnp.where(hide.reshape(m, -1), jnp.nan, x[:, :lay.n_dem])
    return jnp.concatenate([h, x[:, lay.n_dem:]], axis=-1)
