"""The observation, defined once: what the robot senses (the raw input ``x``) and the policies' NaN-free
observation ``obs`` made from it, with their names, units, sizes and bounds.

The raw input ``x`` float32 [n_inputs] (143 with the default sensing), in this order:

  dem_h_lLL_cC   [lines * cols]  DEM heights (m) relative to the robot's ground plane, line-major (line 1 the
                                 rearmost, lines 11.. ahead; column 1 on the left); NaN where the cell is unknown
                                 (never seen by the laser nor probed, or probed in vain). Not clipped.
  arm_failed_lLL_cC [n_arm]      1.0 where the arm probed the cell and found no ground in reach, else 0.0
                                 (arm lines, line-major)
  pitch, roll                    rad (body Euler angles; pitch > 0 nose down)
  v_real, v_cmd                  m/s: forward speed over the last decision; the operator's commanded speed
  cur_main_l .. cur_rr [6]       N m: the simulator's proxy of the six track-motor currents (|torque| of each
                                 main track's rollers; each flipper's servo plus its rollers)
  config_I .. config_U [4]       one-hot of the configuration being driven
  angle_front_left .. [4]        rad: flipper angles (FLIPPERS order)

It is what the robot's own software has: the distilled student reads it. The observation ``obs`` float32
[n_obs] (243) that the env returns and the teacher reads is made from it by :func:`to_observation`:

  heights [lines * cols]   x's heights with unknown cells at 0, clipped to +-HEIGHT_CLIP m
  known   [lines * cols]   1.0 where the height is known
  failed  [n_arm]          the arm_failed flags
  proprio [18]             pitch, roll, v_real, v_cmd as sensed; currents / (CURRENT_PER_TRACK_TORQUE *
                           robot.track_torque); the one-hot; flipper angles / ANGLE_SCALE
"""
from __future__ import annotations

import dataclasses

import jax
import jax.numpy as jnp

from jaxtrav.config import CONFIG_NAMES, SHIELD_COLUMNS, SensingConfig, SimConfig
from jaxtrav.robot.mjcf import FLIPPERS
from jaxtrav.sensing.dem import DEM_X0

HEIGHT_CLIP = 1.0                 # m
ANGLE_SCALE = 3.0                 # rad per unit of the observation's flipper angles
CURRENT_PER_TRACK_TORQUE = 4      # the observation's currents are in units of this many track torques
# The track shield's window: one of each track column's this many arm lines known (0.2 m at 0.1 m cells,
# about one drive and a half at the operator's speed); where the window starts is the shield's first line.
SHIELD_LINES = 2
# Which of a blind track column's window cells the shield probes: the nearest, or the furthest, which stays in
# the window longest, so that one probe a track serves the window's whole length of driving (0.2 m) instead of
# one line of it (0.1 m at speeds under 0.2 m a decision).
SHIELD_PROBES = ("nearest", "furthest")
# m/s over the fast shield's speed (:func:`shield_fast_speed`) before it applies: training's top commanded speed
# is that speed exactly, and float32 rounding must not switch the window there.
FAST_SPEED_MARGIN = 1e-3

PROPRIO = (("pitch", "rad"), ("roll", "rad"), ("v_real", "m/s"), ("v_cmd", "m/s"),
           ("cur_main_l", "N m"), ("cur_main_r", "N m"), ("cur_fl", "N m"), ("cur_fr", "N m"),
           ("cur_rl", "N m"), ("cur_rr", "N m")) + tuple((f"config_{c}", "one-hot") for c in CONFIG_NAMES) \
    + tuple((f"angle_{f}", "rad") for f in FLIPPERS)
PROPRIO_NAMES = tuple(name for name, _ in PROPRIO)
_V_REAL, _V_CMD = 2, 3            # the speeds inside PROPRIO
_CUR = slice(4, 10)               # the currents inside PROPRIO
_MAIN = slice(4, 6)               # the two main tracks' currents inside PROPRIO
_CONFIG = slice(10, 14)           # the configuration's one-hot inside PROPRIO
_ANGLES = slice(14, 18)           # the flipper angles inside PROPRIO


def known_hazard(heights_arm, known_arm, failed_arm, drop: float) -> jax.Array:
    """[...] bool: the arm's reach holds ground the robot knows it must not drive onto: a cell probed in vain
    (deeper than the stick reaches) or a known cell more than ``drop`` m below the tracks. heights_arm
    [..., n_arm] (m; any value where unknown), known_arm, failed_arm [..., n_arm] bool. It reads sensed
    cells only, whatever their shape: a rule of the robot, not of the training terrains."""
    return jnp.any(failed_arm | (known_arm & (heights_arm < -drop)), axis=-1)


def shield_fast_speed(sensing: SensingConfig, decision_dt: float) -> float:
    """m/s: the commanded speed at which one decision (``decision_dt`` s) carries the robot the shield window's
    length (SHIELD_LINES DEM cells: 0.4 m/s at 0.1 m cells and 0.5 s). Faster, the fast shield's window applies
    (:meth:`ObsSpec.blind_cells`)."""
    return SHIELD_LINES * float(sensing.dem_cell) / float(decision_dt)


def known_step(heights, known, drop: float | None, rise: float | None = None) -> jax.Array:
    """[...] bool: some known cell lies more than ``drop`` m below the tracks or more than ``rise`` m above
    them (None: no bound that way). heights [..., k] (m; any value where unknown), known [..., k] bool. The
    V veto's test (:func:`jaxtrav.agents.qat.without_v`)."""
    off = jnp.zeros(jnp.shape(heights), bool)
    if drop is not None:
        off = off | (heights < -drop)
    if rise is not None:
        off = off | (heights > rise)
    return jnp.any(known & off, axis=-1)


def stalled(v_real, v_cmd, current_main, known_arm, speed: float, current: float) -> jax.Array:
    """[...] bool: the robot is stalled on sensed ground: over the last decision it moved slower than ``speed``
    times the commanded speed (v_real, v_cmd [...] m/s), a main track's current (current_main [..., 2], in the
    caller's units) is above ``current`` (the tracks pushed), and every arm cell is known (known_arm [..., n_arm]
    bool: on hidden ground a probe halts the robot and the gate decides). The stall rule's test
    (:func:`jaxtrav.agents.qat.without_stalled`). It reads what the robot senses only, whatever stalled it; the
    observation has no record of the last action, and the first decision after a halt reads as a stall too
    (the currents still hold the halt's braking; from the second decision of a stand on level ground they read
    about 0)."""
    return (v_real < speed * v_cmd) & (jnp.max(current_main, axis=-1) > current) & jnp.all(known_arm, axis=-1)


def current_unit(cfg: SimConfig) -> float:
    """N m per unit of the observation's currents (:func:`to_observation`)."""
    return float(cfg.robot.track_torque * CURRENT_PER_TRACK_TORQUE)


@dataclasses.dataclass(frozen=True)
class ObsSpec:
    """Where the pieces of the raw input and of the observation sit, and their names."""
    lines: int
    cols: int
    arm_first_line: int      # 1-based
    arm_last_line: int       # 1-based
    body_line: int = 8       # 1-based: the DEM line under the body centre (DEM_X0 and the cell size)

    @staticmethod
    def of(s: SensingConfig) -> ObsSpec:
        return ObsSpec(s.dem_lines, s.dem_cols, s.arm_first_line, s.arm_last_line,
                       int(round(-DEM_X0 / s.dem_cell + 0.5)))

    # ------------------------------------------------------------------------------------------ sizes
    @property
    def n_dem(self) -> int:
        return self.lines * self.cols

    @property
    def n_arm(self) -> int:
        return (self.arm_last_line - self.arm_first_line + 1) * self.cols

    @property
    def arm_first(self) -> int:
        """Flat index of the first arm cell in the DEM (line-major)."""
        return (self.arm_first_line - 1) * self.cols

    @property
    def n_proprio(self) -> int:
        return len(PROPRIO)

    @property
    def n_inputs(self) -> int:
        return self.n_dem + self.n_arm + self.n_proprio

    @property
    def n_obs(self) -> int:
        return 2 * self.n_dem + self.n_arm + self.n_proprio

    # ------------------------------------------------------------------------------------ raw input x
    @property
    def arm_dem_slice(self) -> slice:
        """The arm cells' heights inside x (a contiguous block: the arm lines are whole lines)."""
        return slice(self.arm_first, self.arm_first + self.n_arm)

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
        """[{name, unit, nan}] of every entry of x, in order."""
        out = [{"name": f"dem_h_l{line:02d}_c{col}", "unit": "m", "nan": "unknown cell"}
               for line in range(1, self.lines + 1) for col in range(1, self.cols + 1)]
        out += [{"name": f"arm_failed_{c}", "unit": "flag 0/1", "nan": "not allowed"} for c in self.cell_names()]
        out += [{"name": n, "unit": u, "nan": "not allowed"} for n, u in PROPRIO]
        return out

    def input_names(self) -> list:
        return [f["name"] for f in self.input_features()]

    def input_probe_mask(self, x):
        """[..., n_arm] bool from x: probeable arm cells = unknown (NaN) and not already probed in vain
        (failed flag < 0.5); jax and numpy arrays alike."""
        return (x[..., self.arm_dem_slice] != x[..., self.arm_dem_slice]) & (x[..., self.failed_slice] < 0.5)

    # ---------------------------------------------------------------------------------- observation
    def known_arm(self, obs: jax.Array) -> jax.Array:
        """[..., n_arm] bool: the arm cell's height is known."""
        start = self.n_dem + self.arm_first
        return obs[..., start:start + self.n_arm] > 0.5

    def failed_arm(self, obs: jax.Array) -> jax.Array:
        """[..., n_arm] bool: the stick found nothing there (deeper than it reaches)."""
        start = 2 * self.n_dem
        return obs[..., start:start + self.n_arm] > 0.5

    def flipper_angles(self, obs):
        """[..., 4] rad: the flipper angles (FLIPPERS order) in obs [..., n_obs]; jax and numpy arrays alike."""
        return self.proprio(obs)[..., _ANGLES] * ANGLE_SCALE

    def probe_mask(self, obs: jax.Array) -> jax.Array:
        """[..., n_arm] bool: cells worth probing = unknown and not already probed in vain. Known cells
        would reveal nothing; failed ones would fail again."""
        return ~self.known_arm(obs) & ~self.failed_arm(obs)

    def known_hazard(self, obs: jax.Array, drop: float, lift=0.0) -> jax.Array:
        """[...] bool: :func:`known_hazard` of obs [..., n_obs] (its heights are 0 where unknown), the heights
        raised by ``lift`` [...] m (measured from a lower plane than the tracks')."""
        heights = obs[..., self.arm_first:self.arm_first + self.n_arm] + jnp.asarray(lift)[..., None]
        return known_hazard(heights, self.known_arm(obs), self.failed_arm(obs), drop)

    def proprio(self, obs):
        """[..., n_proprio] the observation's proprioception (module docstring, ``proprio``)."""
        return obs[..., 2 * self.n_dem + self.n_arm:]

    def config_onehot(self, obs):
        """[..., 4] the one-hot of the configuration being driven, in obs [..., n_obs]."""
        return self.proprio(obs)[..., _CONFIG]

    def speeds(self, obs):
        """(v_real [...], v_cmd [...]): the last decision's speed and the commanded one (m/s, as the raw input's),
        in obs [..., n_obs]."""
        p = self.proprio(obs)
        return p[..., _V_REAL], p[..., _V_CMD]

    def stalled(self, obs: jax.Array, speed: float, current: float) -> jax.Array:
        """[...] bool: :func:`stalled` of obs [..., n_obs], ``current`` in the observation's units
        (:func:`current_unit`)."""
        return stalled(*self.speeds(obs), self.proprio(obs)[..., _MAIN], self.known_arm(obs), speed, current)

    def input_config_onehot(self, x):
        """[..., 4] the one-hot of the configuration being driven, in the raw input x [..., n_inputs]."""
        return x[..., self.proprio_slice][..., _CONFIG]

    def input_speeds(self, x):
        """(v_real [...], v_cmd [...]) m/s: the last decision's speed and the commanded one, in the raw input
        x [..., n_inputs]."""
        p = x[..., self.proprio_slice]
        return p[..., _V_REAL], p[..., _V_CMD]

    def input_stalled(self, x, speed: float, current: float):
        """[...] bool: :func:`stalled` of the raw input x [..., n_inputs] (NaN unknown), ``current`` in N m."""
        h = x[..., self.arm_dem_slice]
        return stalled(*self.input_speeds(x), x[..., self.proprio_slice][..., _MAIN], ~jnp.isnan(h), speed, current)

    @property
    def ahead_slice(self) -> slice:
        """The DEM cells (flat, line-major) of the lines from the body centre's to the arm's last: the ground
        the robot drives onto in the next decisions, under its front half and in the arm's reach. The V veto
        reads them."""
        return slice((self.body_line - 1) * self.cols, self.arm_last_line * self.cols)

    def known_step_ahead(self, obs: jax.Array, drop: float | None, rise: float | None = None,
                         lift=0.0) -> jax.Array:
        """[...] bool: :func:`known_step` of obs [..., n_obs] over :attr:`ahead_slice`, the heights raised by
        ``lift`` [...] m."""
        cells = self.ahead_slice
        return known_step(obs[..., cells] + jnp.asarray(lift)[..., None], obs[..., self.n_dem:][..., cells] > 0.5,
                          drop, rise)

    def input_step_ahead(self, x, drop: float | None, rise: float | None = None, lift=0.0):
        """[...] bool: :func:`known_step` of the raw input x [..., n_inputs] (NaN unknown) over
        :attr:`ahead_slice`, the heights raised by ``lift`` [...] m."""
        h = x[..., self.ahead_slice]
        return known_step(h + jnp.asarray(lift)[..., None], ~jnp.isnan(h), drop, rise)

    def input_flipper_angles(self, x):
        """[..., 4] rad: the flipper angles (FLIPPERS order) in the raw input x [..., n_inputs]."""
        return x[..., self.proprio_slice][..., _ANGLES]

    @property
    def track_columns(self) -> tuple:
        """The DEM columns (0-based) beside the centre line: under the tracks (0.15 m either side of it)."""
        return (self.cols // 2 - 1, self.cols // 2 + 1)

    @property
    def outer_columns(self) -> tuple:
        """The DEM's outermost columns (0-based): under the flippers' contact lines."""
        return (0, self.cols - 1)

    @property
    def wide_columns(self) -> tuple:
        """Every DEM column (0-based) but the centre line's: under both contact lines of both sides."""
        return tuple(c for c in range(self.cols) if c != self.cols // 2)

    def shield_columns(self, which: str = "inner") -> tuple:
        """The DEM columns (0-based) the shield reads, by name (SHIELD_COLUMNS)."""
        if which not in SHIELD_COLUMNS:
            raise ValueError(f"track shield: columns {which!r} is not one of {SHIELD_COLUMNS}")
        return self.track_columns if which == "inner" else self.outer_columns

    def shield_first_line(self, first_line: int | None = None) -> int:
        """The shield window's first DEM line (1-based): ``first_line``, or the arm's first line if None."""
        return self.arm_first_line if first_line is None else int(first_line)

    def shield_cells(self, columns=None, lines: int = SHIELD_LINES, first_line: int | None = None,
                     probe: str = "nearest") -> tuple:
        """The track shield's arm cells: for each DEM column in ``columns`` (0-based; default
        :attr:`track_columns`), the arm indices of its ``lines`` cells from DEM line ``first_line`` (1-based;
        default the arm's first line) on, in the order the shield probes them (``probe``, one of
        :data:`SHIELD_PROBES`: nearest first, or furthest first): a tuple of ``len(columns)`` tuples of
        ``lines`` ints. The first cell of a column is the one its probe takes."""
        if probe not in SHIELD_PROBES:
            raise ValueError(f"track shield: probe {probe!r} is not one of {SHIELD_PROBES}")
        cols = tuple(int(c) for c in (self.track_columns if columns is None else columns))
        first = self.shield_first_line(first_line)
        skip = first - self.arm_first_line
        if (not cols or not all(0 <= c < self.cols for c in cols) or lines < 1 or skip < 0
                or first + lines - 1 > self.arm_last_line):
            raise ValueError(f"track shield: columns {cols}, {lines} lines from line {first}: outside the arm's "
                             f"lines {self.arm_first_line}..{self.arm_last_line} x {self.cols} columns")
        order = range(lines) if probe == "nearest" else range(lines - 1, -1, -1)
        return tuple(tuple((skip + li) * self.cols + c for li in order) for c in cols)

    def fast_cells(self, columns=None, lines: int = SHIELD_LINES) -> tuple:
        """The fast shield's arm cells: :meth:`shield_cells` of the arm's last ``lines`` lines, furthest first."""
        return self.shield_cells(columns, lines, self.arm_last_line - lines + 1, "furthest")

    def blind_cells(self, can: jax.Array, columns=None, lines: int = SHIELD_LINES,
                    first_line: int | None = None, probe: str = "nearest",
                    fast: jax.Array | None = None, fast_columns=None) -> tuple[jax.Array, jax.Array]:
        """:meth:`blind_ahead` on a probe mask ``can`` [..., n_arm] (unknown and not failed) instead of an
        observation: the form the student reads from its raw input. ``fast`` [...] bool (None: nowhere): where
        set, the fast window (:meth:`fast_cells` of ``fast_columns``, default ``columns``) is read as well: a column
        of it is blind while any of its cells is probeable, and where one is, the cell is the furthest probeable
        one of the first such column (else the usual window's)."""
        idx = jnp.asarray(self.shield_cells(columns, lines, first_line, probe), jnp.int32)   # [C, lines]
        col_blind = jnp.all(can[..., idx], axis=-1)                            # [..., C]
        first = jnp.argmax(col_blind, axis=-1)
        blind, cell = jnp.any(col_blind, axis=-1), idx[first, 0]
        if fast is None:
            return blind, cell
        far = jnp.asarray(self.fast_cells(columns if fast_columns is None else fast_columns, lines),
                          jnp.int32)                                           # [C', lines], furthest first
        m = can[..., far]                                                      # [..., C', lines]
        far_blind = jnp.any(m, axis=-1)                                        # [..., C]
        far_first = jnp.argmax(far_blind, axis=-1)
        row = jnp.take_along_axis(m, far_first[..., None, None], axis=-2)[..., 0, :]   # [..., lines]
        far_cell = far[far_first, jnp.argmax(row, axis=-1)]
        use = fast & jnp.any(far_blind, axis=-1)
        return blind | use, jnp.where(use, far_cell, cell)

    def blind_ahead(self, obs: jax.Array, columns=None, lines: int = SHIELD_LINES,
                    first_line: int | None = None, probe: str = "nearest",
                    fast_speed: float | None = None, fast_columns=None) -> tuple[jax.Array, jax.Array]:
        """Where the ground ahead of a track is unknown: of each DEM column in ``columns`` (0-based;
        default :attr:`track_columns`), are all of its ``lines`` arm cells from DEM line ``first_line`` on
        (default the arm's first line) probeable (unknown, not failed)? obs [..., n_obs] -> (blind [...] bool:
        some column is, cell [...] int32: the arm index of the first such column's cell the shield probes,
        its nearest or its furthest by ``probe``; meaningless where not blind). With ``fast_speed`` (m/s,
        :func:`shield_fast_speed`), where the commanded speed is above it (:func:`is_fast`) the fast window is
        read as well, on ``fast_columns`` (default ``columns``; :meth:`blind_cells`): faster, one drive carries
        the robot past the usual window."""
        fast = None if fast_speed is None else is_fast(self.proprio(obs)[..., _V_CMD], fast_speed)
        return self.blind_cells(self.probe_mask(obs), columns, lines, first_line, probe, fast, fast_columns)

    def input_blind_ahead(self, x, first_line: int | None = None, probe: str = "nearest",
                          fast_speed: float | None = None, columns=None,
                          fast_columns=None) -> tuple[jax.Array, jax.Array]:
        """:meth:`blind_ahead` of the raw input x [..., n_inputs] (NaN unknown): the student's shield."""
        fast = None if fast_speed is None else is_fast(x[..., self.proprio_slice][..., _V_CMD], fast_speed)
        return self.blind_cells(self.input_probe_mask(x), columns, first_line=first_line, probe=probe, fast=fast,
                                fast_columns=fast_columns)

    def proprio_at(self, name: str) -> int:
        """Index of proprioceptive entry ``name`` (PROPRIO_NAMES) inside the observation."""
        return 2 * self.n_dem + self.n_arm + PROPRIO_NAMES.index(name)


def is_fast(v_cmd, fast_speed: float):
    """[...] bool: the commanded speed v_cmd [...] (m/s) is above ``fast_speed`` by FAST_SPEED_MARGIN."""
    return v_cmd > fast_speed + FAST_SPEED_MARGIN


def raw_input(heights, failed_arm, pitch, roll, v_real, v_cmd, currents, config, angles) -> jax.Array:
    """x [n_inputs] float32 from its pieces: heights [lines, cols] (m, NaN unknown), failed_arm [n_arm] bool,
    pitch, roll (rad), v_real, v_cmd (m/s), currents [6] (N m), config [] int32, flipper angles [4] (rad)."""
    proprio = jnp.concatenate([jnp.stack([pitch, roll, v_real, v_cmd]), currents,
                               jax.nn.one_hot(config, len(CONFIG_NAMES)), angles])
    return jnp.concatenate([heights.reshape(-1), failed_arm.astype(jnp.float32), proprio]).astype(jnp.float32)


def to_observation(cfg: SimConfig, x: jax.Array) -> jax.Array:
    """The NaN-free observation [..., n_obs] of raw inputs x [..., n_inputs] (module docstring)."""
    spec = ObsSpec.of(cfg.sensing)
    h = x[..., :spec.n_dem]
    known = ~jnp.isnan(h)
    p = x[..., spec.proprio_slice]
    cur = p[..., _CUR] / jnp.float32(cfg.robot.track_torque * CURRENT_PER_TRACK_TORQUE)
    proprio = jnp.concatenate([p[..., :_CUR.start], cur, p[..., _CUR.stop:_ANGLES.start],
                               p[..., _ANGLES] / ANGLE_SCALE], axis=-1)
    obs = jnp.concatenate([jnp.clip(jnp.where(known, h, 0.0), -HEIGHT_CLIP, HEIGHT_CLIP), known.astype(jnp.float32),
                           x[..., spec.failed_slice], proprio], axis=-1)
    return jnp.nan_to_num(obs).astype(jnp.float32)
