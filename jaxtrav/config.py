"""Typed, validated configuration.

Every setting lives in a frozen dataclass with its default and unit. A YAML file (or a plain dict) is
turned into these dataclasses by :func:`from_dict`, which fails at once, naming the key, on an unknown key,
a wrong type or an impossible value. ``--set a.b=c`` overrides go through the same path.
"""
from __future__ import annotations

import dataclasses
import types
import typing
from pathlib import Path
from typing import Any, get_type_hints

import yaml

CONFIG_NAMES = ("I", "V", "L", "U")  # thesis Fig. 6.2, in the thesis's order


class ConfigError(ValueError):
    """A configuration problem; the message names the offending key."""


# eq. 6.4's eps: the NaN gate's threshold (return units), the thesis's value. The one default of every rule.
EPS = 0.25
# The stall rule's default reading (agent.stall_speed, agent.stall_current; jaxtrav.agents.qat.without_stalled):
# stalled while the last decision's speed is under this fraction of the commanded one and a main track's
# current is above this many N m (0.08 of one track's torque limit; from the second decision of a stand on
# level ground the currents read about 0).
STALL_SPEED = 0.1
STALL_CURRENT = 1.2
STALL_CHOICES = ("run", "on", "off")   # the --stall flags: as the run was configured, with it, without it
# Where the stall rule drives (agent.stall_escape): the best other configuration, or the one named.
STALL_ESCAPES = ("best",) + CONFIG_NAMES
# Where the hazard veto's drop and the V veto's drop and rise are measured from (agent.veto_reference): the main
# tracks' plane (the DEM's zero), or the robot's lowest contact (jaxtrav.robot.mjcf.LowestContact: lower in U).
VETO_REFERENCES = ("tracks", "contact")
# Which DEM columns the track shield reads: those beside the centre line ("inner", ObsSpec.track_columns in
# jaxtrav.sensing.observation), or the outermost ones ("outer", ObsSpec.outer_columns), under the flippers' contact
# line (y = +-0.23 m) and the main tracks' outer edge (+-0.15 m, the columns' boundary at 0.1 m cells).
SHIELD_COLUMNS = ("inner", "outer")
# Which DEM columns the fast window reads: the shield's own ("shield"), or every column but the centre line's
# ("wide", ObsSpec.wide_columns): faster, the robot's outer contacts reach unseen ground within a drive too.
SHIELD_FAST_COLUMNS = ("shield", "wide")
SHIELD_FAST_CHOICES = ("run", "on", "off")   # the --shield-fast flags: as the run was configured, with it, without it


def acting_description(configs, reference) -> str:
    """The words every table uses for a rule's acting configurations and vetoes' plane ("" for the defaults:
    all four, the tracks' plane; None for a record that has neither)."""
    out = ""
    if configs is not None and tuple(configs) != CONFIG_NAMES:
        out += f"; drives only in {', '.join(configs)}"
    if reference == "contact":
        out += "; the vetoes' heights from the lowest contact"
    return out


def shield_fast_description(on) -> str:
    """The words every table adds to a shield's when its fast window is on ("" off or for a record without it)."""
    return "; at speed, the shield also reads the arm's last lines, no cell probeable" if on else ""


def shield_columns_description(outer: bool, wide: bool) -> str:
    """The words every table adds to a shield's when it reads the outermost DEM columns (``outer``) or its fast window
    every column but the centre line's (``wide``); "" for neither."""
    return (("; the shield reads the outermost DEM columns" if outer else "")
            + ("; the fast window reads every column but the centre line's" if wide else ""))


def stall_escape_description(escape) -> str:
    """The words every table adds to a stall rule's for where it drives ("" for ``best`` or a record without one)."""
    return "" if escape in (None, "best") else f"; a stall drives {escape} (unless stalled in {escape})"


def stall_hold_description(hold, escape) -> str:
    """The words every table adds to a stall rule's escape when it holds ("" without a hold or for a record without
    one)."""
    return ("" if hold is None or escape in (None, "best") else
            f"; in {escape}, every arm cell known and slower than {hold:g} of the commanded speed, a drive goes in "
            f"{escape}")


def add_acting_args(parser, scope: str = "") -> None:
    """Add ``--acting-configs``, ``--veto-reference``, ``--stall-escape``, ``--stall-hold``, ``--shield-fast``,
    ``--shield-fast-columns`` and ``--shield-columns`` (read by
    :func:`jaxtrav.agents.trained.with_acting_flags`) to an argparse parser; ``scope`` prefixes their help
    (eval.py: ``"comparison: the RL columns' "``)."""
    parser.add_argument("--acting-configs", default="run",
                        help=f"{scope}configurations the acting rule chooses among: run (as the run was configured, "
                             "agent.acting_configs), all, or names separated by commas (I,L,U)")
    parser.add_argument("--veto-reference", default="run", choices=("run",) + VETO_REFERENCES,
                        help=f"{scope}plane the hazard veto's and the V veto's heights are measured from: run (as "
                             "the run was configured, agent.veto_reference), tracks (the main tracks') or contact "
                             "(the robot's lowest contact, from the flipper angles)")
    parser.add_argument("--stall-escape", default="run", choices=("run",) + STALL_ESCAPES,
                        help=f"{scope}where the stall rule drives: run (as the run was configured, "
                             "agent.stall_escape), best (the best other configuration) or a configuration's name "
                             "(that one, unless it is the one stalled in)")
    parser.add_argument("--stall-hold", default="run",
                        help=f"{scope}stall escape's hold: run (as the run was configured, agent.stall_hold), off, "
                             "or a fraction of the commanded speed (in the escape's configuration, every arm cell "
                             "known and the last decision slower than that, a drive goes in the escape; needs an "
                             "escape)")
    parser.add_argument("--shield-fast", default="run", choices=SHIELD_FAST_CHOICES,
                        help=f"{scope}the track shield's fast window: run (as the run was configured, "
                             "agent.shield_fast), on (above the commanded speed at which a decision's travel exceeds "
                             "the window, 0.4 m/s, the window is the arm's last lines and every cell of a track's "
                             "column there must be known) or off")
    parser.add_argument("--shield-fast-columns", default="run", choices=("run",) + SHIELD_FAST_COLUMNS,
                        help=f"{scope}the DEM columns the track shield's fast window reads: run (as the run was "
                             "configured, agent.shield_fast_columns), shield (the shield's own) or wide (every column "
                             "but the centre line's)")
    parser.add_argument("--shield-columns", default="run", choices=("run",) + SHIELD_COLUMNS,
                        help=f"{scope}the DEM columns the track shield reads: run (as the run was configured, "
                             "agent.shield_columns), inner (beside the centre line) or outer (the outermost, under the "
                             "flippers' contact lines)")


def check_key(cond: bool, key: str, msg: str) -> None:
    """Raise ConfigError naming ``key`` unless ``cond``: every config's ``validate`` uses it."""
    if not cond:
        raise ConfigError(f"config key '{key}': {msg}")


def check_at_least(cfg, p: str, minimums: dict) -> None:
    """check_key that every field ``name`` of ``cfg`` is >= ``minimums[name]``."""
    for name, low in minimums.items():
        check_key(getattr(cfg, name) >= low, f"{p}.{name}", f"must be >= {low}")


@dataclasses.dataclass(frozen=True)
class FlipperConfig:
    """One flipper configuration: target angles (rad, about +y) and servo torque limits (N m).

    A front flipper rises at negative angles, a rear one at positive angles. The torque limit is the
    servo's compliance: a flipper pushed harder than this gives way.
    """
    front_angle: float
    rear_angle: float
    front_torque: float
    rear_torque: float


def _default_flipper_configs() -> dict:
    return {
        "I": FlipperConfig(0.0, 0.0, 60.0, 60.0),
        "V": FlipperConfig(-2.4, 2.4, 40.0, 40.0),
        "L": FlipperConfig(-0.8, 0.0, 60.0, 60.0),
        "U": FlipperConfig(0.6, -0.6, 80.0, 80.0),
    }


@dataclasses.dataclass(frozen=True)
class RobotConfig:
    """Niftibot-like tracked robot. Lengths in metres, masses in kg, angles in rad.

    Stability note: a roller is a velocity servo on a light body, so it is stiff. With
    track_kv * timestep / (roller inertia + roller_armature) above 2 an explicit treatment of the servo
    oscillates; native MuJoCo (which drops the derivative of a saturated actuator) and MJX (which keeps it)
    then disagree. The defaults (kv 5, armature 0.05, dt 0.02) give 2.0, and both backends agree.
    """
    body_size: tuple = (0.5, 0.3, 0.15)       # chassis box, full extents x, y, z
    body_mass: float = 16.0
    chassis_collision: str = "spheres"        # "spheres" (a row along the belly) or "box"
    chassis_spheres: int = 3
    track_y: float = 0.15                     # lateral offset of the main-track roller line
    track_z: float = -0.06                    # roller axis height relative to the body centre
    track_length: float = 0.44                # distance between the first and last main roller axes
    main_rollers: int = 6                     # driven sphere rollers per main track
    main_roller_radius: float = 0.05
    flipper_y: float = 0.23                   # lateral offset of the flipper roller line
    flipper_length: float = 0.3
    flipper_rollers: int = 3                  # driven sphere rollers per flipper
    flipper_radius_root: float = 0.06         # roller radius at the hinge ...
    flipper_radius_tip: float = 0.04          # ... tapering to the tip
    flipper_mass: float = 0.6
    roller_mass: float = 0.1
    roller_armature: float = 0.05             # kg m^2; see the stability note below
    track_kv: float = 5.0                     # roller velocity-servo gain (N m s / rad)
    track_torque: float = 15.0                # roller torque limit (N m)
    flipper_kp: float = 600.0                 # flipper position-servo gain (N m / rad)
    flipper_damping: float = 4.0
    flipper_armature: float = 0.15            # kg m^2 (gearbox); keeps the servo at kv*dt/I < 2 too
    flipper_rate: float = 1.5                 # servo slew rate (rad/s): a switch takes time
    friction: float = 1.5
    configs: dict = dataclasses.field(default_factory=_default_flipper_configs)

    def validate(self, p: str) -> None:
        check_key(len(self.body_size) == 3 and all(v > 0 for v in self.body_size), f"{p}.body_size",
               "must be three positive lengths")
        for k in ("body_mass", "track_length", "main_roller_radius", "flipper_length", "flipper_radius_root",
                  "flipper_radius_tip", "flipper_mass", "roller_mass", "track_kv", "track_torque",
                  "flipper_kp", "flipper_rate", "friction"):
            check_key(getattr(self, k) > 0, f"{p}.{k}", f"must be > 0, got {getattr(self, k)}")
        check_key(self.chassis_collision in ("spheres", "box"), f"{p}.chassis_collision", "must be 'spheres' or 'box'")
        check_key(self.chassis_spheres >= 1, f"{p}.chassis_spheres", "must be >= 1")
        check_key(self.main_rollers >= 2, f"{p}.main_rollers", "must be >= 2")
        check_key(self.flipper_rollers >= 1, f"{p}.flipper_rollers", "must be >= 1")
        check_key(self.roller_armature > 0, f"{p}.roller_armature",
               "must be > 0 (without armature light rollers under velocity servos go unstable)")
        check_key(set(self.configs) == set(CONFIG_NAMES), f"{p}.configs",
               f"must define exactly {CONFIG_NAMES}, got {sorted(self.configs)}")
        for name, c in self.configs.items():
            check_key(c.front_torque > 0 and c.rear_torque > 0, f"{p}.configs.{name}", "torques must be > 0")

    @property
    def total_mass(self) -> float:
        rollers = 2 * self.main_rollers + 4 * self.flipper_rollers
        return self.body_mass + 4 * self.flipper_mass + rollers * self.roller_mass


@dataclasses.dataclass(frozen=True)
class PhysicsConfig:
    """Simulation settings shared by both physics backends."""
    backend: str = "native"        # "native" (MuJoCo C engine via callback) or "mjx" (MuJoCo XLA)
    timestep: float = 0.02         # s; passes the behaviour matrix in both backends (docs/physics.md, model variants)
    # s: the step of every evaluation (SimConfig.under); training's rollouts, its selection and its greedy checks
    # step at ``timestep``. Finer, because at 0.02 s a flipper switch under out-of-range dynamics can launch the
    # robot off flat ground, a contact artefact (docs/physics.md, the time step and flipper switches).
    eval_timestep: float = 0.01
    iterations: int = 6            # constraint-solver iterations
    ls_iterations: int = 6
    solver: str = "Newton"
    cone: str = "pyramidal"
    mjx_max_contacts: int = 32     # MJX only: keep the N deepest contacts (-1: all); native ignores it
    native_threads: int = 2        # threads of the native backend's pool (0: os.cpu_count())
    # Native only: storage of the constraint Jacobian. The same equations; MuJoCo's "auto" picks dense below
    # 60 dofs, but sparse solved this 34-dof model's contacts 1.3x faster (python -m jaxtrav.bench sim).
    native_jacobian: str = "sparse"

    def validate(self, p: str) -> None:
        check_key(self.backend in ("native", "mjx"), f"{p}.backend", f"must be 'native' or 'mjx', got {self.backend!r}")
        check_key(0 < self.timestep <= 0.02, f"{p}.timestep", "must be in (0, 0.02] s")
        check_key(0 < self.eval_timestep <= 0.02, f"{p}.eval_timestep", "must be in (0, 0.02] s")
        check_key(self.eval_timestep <= self.timestep, f"{p}.eval_timestep",
                  f"must be at most timestep ({self.timestep} s): an evaluation steps at least as finely as training")
        check_key(self.iterations >= 1, f"{p}.iterations", "must be >= 1")
        check_key(self.ls_iterations >= 1, f"{p}.ls_iterations", "must be >= 1")
        check_key(self.solver in ("Newton", "CG"), f"{p}.solver", "must be 'Newton' or 'CG'")
        check_key(self.cone in ("pyramidal", "elliptic"), f"{p}.cone", "must be 'pyramidal' or 'elliptic'")
        check_key(self.mjx_max_contacts == -1 or self.mjx_max_contacts >= 4, f"{p}.mjx_max_contacts",
               "must be -1 (all) or >= 4")
        check_key(self.native_threads >= 0, f"{p}.native_threads", "must be >= 0")
        check_key(self.native_jacobian in ("auto", "dense", "sparse"), f"{p}.native_jacobian",
               f"must be 'auto', 'dense' or 'sparse', got {self.native_jacobian!r}")


# The terrain families by name: what a config may ask for. jaxtrav/terrain builds each of them (its FAMILIES,
# TEST_ONLY and TRAIN_ONLY must name exactly these; it checks on import).
TRAINABLE_FAMILIES = ("flat", "ramp", "step_up", "step_down", "pallet", "stairs", "rubble", "pit", "foil_flat",
                      "foil_step_down", "foil_pit")
TEST_ONLY_FAMILIES = ("two_obstacles", "foil_ramp", "foil_step_up", "hole", "foil_hole")
# Training-only shapes of hidden and visible hazards, with harmless twins: in a training bank when a config asks
# (``terrain.train_only``), never in val or test, so every suite stays the one each method was measured on.
TRAIN_ONLY_FAMILIES = ("pothole", "foil_pothole", "foil_dip", "foil_drop", "foil_skew_pit", "foil_skew_dip")
# Val-only shapes of a hidden hazard and its harmless twin, unlike every training and test shape: in the val
# split only, so that selection sees hidden ground the learner never met, without reading test; and the
# training families' hidden ground beyond both the training and the test ranges (longer patches, deeper ground),
# and rubble rougher than both.
VAL_ONLY_FAMILIES = ("foil_notch", "foil_shelf", "foil_long_flat", "foil_long_step_down", "foil_long_pit",
                     "rubble_rough")


@dataclasses.dataclass(frozen=True)
class TerrainConfig:
    """Height-field grid shared by all terrains (row index along +x), the layout distribution and the
    geometric safety rule (:mod:`jaxtrav.terrain.safety`)."""
    cell_size: float = 0.05        # m; MJX blew up with cells finer than the rollers
    length: float = 6.0            # m along +x
    width: float = 2.0             # m along y, centred on y = 0
    start_x: float = 1.0           # robot start (m)
    goal_x: float = 4.6            # success when the body centre passes it (m)
    obstacle_x: float = 2.4        # where the obstacle of a family begins, at the centre of its range (m)
    obstacle_jitter: float = 0.4   # the obstacle begins at obstacle_x +- this, drawn per terrain (m)
    start_yaw: float = 0.2         # start heading drawn per terrain in +- this (rad); the operator holds +x
    hazard_drop: float = 0.45      # ground this far below its lip is a hazard (m; the env's fall_depth)
    path_half_width: float = 0.35  # half-width of the robot's path for passability (m)
    families: tuple = TRAINABLE_FAMILIES
    # Test-only compositions, added to the test split only (never trained on); see jaxtrav/terrain.
    test_families: tuple = TEST_ONLY_FAMILIES
    # Training-only families, added to the train split only (never to val or test); see jaxtrav/terrain.
    train_only: tuple = ()
    # Val-only families, added to the val split only (never trained on, never in test); see jaxtrav/terrain.
    val_families: tuple = VAL_ONLY_FAMILIES

    def validate(self, p: str) -> None:
        check_key(0.02 <= self.cell_size <= 0.2, f"{p}.cell_size", "must be in [0.02, 0.2] m")
        check_key(self.length >= 3.0 and self.width >= 1.0, f"{p}.length", "terrain must be at least 3 x 1 m")
        check_key(0 < self.start_x < self.obstacle_x < self.goal_x < self.length - 0.5, f"{p}.goal_x",
               "need 0 < start_x < obstacle_x < goal_x < length - 0.5")
        check_key(0 <= self.obstacle_jitter and self.start_x + 0.5 < self.obstacle_x - self.obstacle_jitter
               and self.obstacle_x + self.obstacle_jitter < self.goal_x, f"{p}.obstacle_jitter",
               "need start_x + 0.5 < obstacle_x - obstacle_jitter and obstacle_x + obstacle_jitter < goal_x")
        check_key(0 <= self.start_yaw <= 0.5, f"{p}.start_yaw", "must be in [0, 0.5] rad")
        check_key(self.hazard_drop > 0, f"{p}.hazard_drop", "must be > 0")
        check_key(self.path_half_width > 0, f"{p}.path_half_width", "must be > 0")
        check_key(len(self.families) > 0, f"{p}.families", "must not be empty")
        for f in self.families:
            check_key(f in TRAINABLE_FAMILIES, f"{p}.families",
                      f"unknown or test-only family {f!r}; trainable: {sorted(TRAINABLE_FAMILIES)}")
        for f in self.test_families:
            check_key(f in TEST_ONLY_FAMILIES, f"{p}.test_families",
                      f"unknown test-only family {f!r}; known: {sorted(TEST_ONLY_FAMILIES)}")
        for f in self.train_only:
            check_key(f in TRAIN_ONLY_FAMILIES, f"{p}.train_only",
                      f"unknown training-only family {f!r}; known: {sorted(TRAIN_ONLY_FAMILIES)}")
        check_key(len(set(self.train_only)) == len(self.train_only), f"{p}.train_only", "names a family twice")
        for f in self.val_families:
            check_key(f in VAL_ONLY_FAMILIES, f"{p}.val_families",
                      f"unknown val-only family {f!r}; known: {sorted(VAL_ONLY_FAMILIES)}")
        check_key(len(set(self.val_families)) == len(self.val_families), f"{p}.val_families",
                  "names a family twice")

    @property
    def shape(self) -> tuple:
        return (int(round(self.length / self.cell_size)) + 1, int(round(self.width / self.cell_size)) + 1)


@dataclasses.dataclass(frozen=True)
class SensingConfig:
    """DEM, laser and arm (thesis ch. 6.1.1, 6.2.2, 8.3.2). Line/column indices are 1-based like the thesis."""
    dem_lines: int = 20            # along the heading
    dem_cols: int = 5              # across
    dem_cell: float = 0.1          # m
    front_first_line: int = 11     # lines 11..20 are in front of the robot
    scanner_height: float = 0.45   # m above the body centre, at the body centre
    scanner_range: float = 1.6     # m; beyond it nothing returns
    points_per_cell: int = 4       # laser sample points per DEM cell at 1 m range (density falls with range)
    rays_per_point: int = 12       # occlusion samples along each laser ray
    height_noise: float = 0.005    # m, std of one laser return
    arm_first_line: int = 11       # arm reach: lines 11..15 (ch. 7.1.1)
    arm_last_line: int = 15
    arm_depth: float = 0.35        # m below the robot's lowest contact (tracks, or flippers pushed down) the stick reaches
    probe_noise: float = 0.01      # m, std of a probed height
    probe_time: float = 1.0        # s the robot halts for one probe
    # The oracle upper bound: the laser returns every DEM cell (no reflective, occluded or out-of-range
    # cells), so nothing is unknown and nothing is probed. For the oracle learner only, never deployed.
    oracle: bool = False

    def validate(self, p: str) -> None:
        check_key(self.dem_lines >= 4 and self.dem_cols >= 1, f"{p}.dem_lines", "DEM too small")
        check_key(self.dem_cell > 0, f"{p}.dem_cell", "must be > 0")
        check_key(1 <= self.front_first_line <= self.dem_lines, f"{p}.front_first_line", "out of the DEM")
        check_key(self.front_first_line <= self.arm_first_line <= self.arm_last_line <= self.dem_lines,
               f"{p}.arm_last_line", "need front_first_line <= arm_first_line <= arm_last_line <= dem_lines")
        check_key(self.scanner_range > 0 and self.scanner_height > 0, f"{p}.scanner_range", "must be > 0")
        check_key(self.points_per_cell >= 1 and self.rays_per_point >= 2, f"{p}.points_per_cell", "too few samples")
        check_key(self.height_noise >= 0 and self.probe_noise >= 0, f"{p}.probe_noise", "noise must be >= 0")
        check_key(self.arm_depth > 0, f"{p}.arm_depth", "must be > 0")
        check_key(self.probe_time > 0, f"{p}.probe_time", "must be > 0")

    @property
    def arm_cells(self) -> int:
        return (self.arm_last_line - self.arm_first_line + 1) * self.dem_cols


@dataclasses.dataclass(frozen=True)
class RewardConfig:
    """Reward scales: reward = sum_k scale_k * term_k (terms documented in jaxtrav/env/traverse.py).

    terminal must outweigh the progress a robot can bank before a pit (about 1.5 m from the start):
    otherwise driving into the pit pays.
    """
    progress: float = 5.0          # per metre of forward progress
    pitch_roll: float = 0.5        # per rad of |pitch| + |roll| above the comfort angle, per decision
    ang_rate: float = 0.05         # per rad/s of body angular speed
    terminal: float = 25.0         # flip-over or fall (subtracted once)
    stuck: float = 0.2             # per decision without progress while driving
    probe: float = 0.1             # per probe
    switch: float = 0.05           # per configuration change (discourages flicker)
    goal: float = 5.0              # reaching goal_x
    unsafe: float = 0.0            # per drive onto unknown ground that is truly hazardous (privileged)
    stand: float = 0.0             # per decision standing still (STOP): the operator waits. Keep
                                   # stand / (1 - gamma) far below terminal, or a pit pays again
    # Also charge stand for the time a probe holds the robot (sensing.probe_time, per decision_dt of it):
    # the operator waits as long as for STOP, and a probe priced at ``probe`` alone is the cheap way to wait.
    stand_probes: bool = False
    comfort_angle: float = 0.35    # rad of |pitch| or |roll| that costs nothing

    def validate(self, p: str) -> None:
        for f in dataclasses.fields(self):
            if f.type in (float, "float"):
                check_key(getattr(self, f.name) >= 0, f"{p}.{f.name}", "must be >= 0")


@dataclasses.dataclass(frozen=True)
class EnvConfig:
    decision_dt: float = 0.5       # s; the AT system decides at 2 Hz
    max_decisions: int = 60        # episode time limit (decisions)
    speed_range: tuple = (0.25, 0.35)  # operator's commanded forward speed (m/s), drawn per episode
    heading_gain: float = 0.6      # operator's heading hold: track-speed difference per rad of yaw (m/s)
    flip_angle: float = 1.4        # rad of |pitch| or |roll| that counts as flipped over
    fall_depth: float = 0.45       # m the body may sink below its start height on its tracks alone (not
                                   # raised on its flippers, as in U) before it counts as a fall
    stuck_patience: int = 8        # decisions without progress that end the episode
    stuck_progress: float = 0.01   # m per decision below which the robot counts as not moving
    divergence_speed: float = 50.0  # m/s or rad/s of any velocity that counts as physics divergence
    reward: RewardConfig = dataclasses.field(default_factory=RewardConfig)

    def validate(self, p: str) -> None:
        check_key(self.decision_dt > 0, f"{p}.decision_dt", "must be > 0")
        check_key(self.max_decisions >= 1, f"{p}.max_decisions", "must be >= 1")
        check_key(len(self.speed_range) == 2 and 0 < self.speed_range[0] <= self.speed_range[1] <= 1.0,
               f"{p}.speed_range", "need 0 < low <= high <= 1 m/s")
        check_key(0 < self.flip_angle < 3.2, f"{p}.flip_angle", "must be in (0, pi)")
        check_key(self.fall_depth > 0, f"{p}.fall_depth", "must be > 0")
        check_key(self.stuck_patience >= 1, f"{p}.stuck_patience", "must be >= 1")
        check_key(self.divergence_speed > 0, f"{p}.divergence_speed", "must be > 0")
        self.reward.validate(f"{p}.reward")


def _check_range(r: tuple, key: str, low: float | None = None, high: float | None = None) -> None:
    check_key(len(r) == 2 and r[0] <= r[1], key, f"must be a range [low, high] with low <= high, got {list(r)}")
    check_key(low is None or r[0] >= low, key, f"must be >= {low}, got {list(r)}")
    check_key(high is None or r[1] <= high, key, f"must be <= {high}, got {list(r)}")


@dataclasses.dataclass(frozen=True)
class DynamicsRanges:
    """Ranges [low, high] of the per-episode draws of the robot, the ground and the sensing. A scale
    multiplies the value the rest of the config sets (``robot.friction``, ``robot.body_mass``, ...); the
    other entries are the values themselves."""
    friction: tuple = (0.7, 1.3)        # scale of every geom's sliding friction (robot.friction)
    body_mass: tuple = (0.85, 1.15)     # scale of the chassis's mass and inertia
    flipper_mass: tuple = (0.75, 1.25)  # scale of each flipper arm's mass and inertia (rollers unchanged)
    com_x: tuple = (-0.02, 0.02)        # m: the chassis's centre of mass moved along the body's x
    com_y: tuple = (-0.01, 0.01)        # m: ... and y
    servo_torque: tuple = (0.85, 1.15)  # scale of the flipper servos' torque limits (every configuration's)
    servo_gain: tuple = (0.8, 1.2)      # scale of the flipper servos' kp and kv
    roller: tuple = (0.8, 1.2)          # scale of the roller servos' kv and torque limit (track strength)
    laser_noise: tuple = (0.0, 0.01)    # m: std of one laser return (sensing.height_noise)
    laser_dropout: tuple = (0.0, 0.05)  # probability that a laser point is lost
    reflect_return: tuple = (0.0, 0.3)  # probability that a point on reflective ground returns
    probe_noise: tuple = (0.005, 0.02)  # m: std of a probed height (sensing.probe_noise)
    speed: tuple = (0.2, 0.4)           # m/s: the operator's commanded speed (env.speed_range)
    delay: tuple = (0.0, 0.1)           # s from a decision to the servos acting on it

    def validate(self, p: str) -> None:
        for name in ("friction", "body_mass", "flipper_mass", "servo_torque", "servo_gain", "roller"):
            _check_range(getattr(self, name), f"{p}.{name}", low=0.05)
        _check_range(self.com_x, f"{p}.com_x", -0.2, 0.2)
        _check_range(self.com_y, f"{p}.com_y", -0.1, 0.1)
        _check_range(self.laser_noise, f"{p}.laser_noise", 0.0, 0.1)
        _check_range(self.probe_noise, f"{p}.probe_noise", 0.0, 0.1)
        for name in ("laser_dropout", "reflect_return"):
            _check_range(getattr(self, name), f"{p}.{name}", 0.0, 1.0)
        _check_range(self.speed, f"{p}.speed", 0.01, 1.0)
        _check_range(self.delay, f"{p}.delay", 0.0)


def _default_shifted() -> DynamicsRanges:
    # Outer bounds of the shifted suite: draws fall between these and the training ranges.
    return DynamicsRanges(friction=(0.5, 1.5), body_mass=(0.7, 1.3), flipper_mass=(0.5, 1.5), com_x=(-0.05, 0.05),
                          com_y=(-0.025, 0.025), servo_torque=(0.7, 1.3), servo_gain=(0.6, 1.4), roller=(0.6, 1.4),
                          laser_noise=(0.0, 0.02), laser_dropout=(0.0, 0.12), reflect_return=(0.0, 0.6),
                          probe_noise=(0.005, 0.035), speed=(0.15, 0.45), delay=(0.0, 0.2))


DYNAMICS_DRAWS = ("nominal", "train", "shifted")
# Which physics step a sim runs at (SimConfig.under): an evaluation's (physics.eval_timestep) or training's.
SIM_STEPS = ("eval", "train")


@dataclasses.dataclass(frozen=True)
class DynamicsConfig:
    """Per-episode domain randomisation, drawn from the episode key (runs stay bit-reproducible).

    ``draw``: ``nominal`` (no randomisation: the values of the rest of the config), ``train`` (each value
    uniform in its ``train`` range) or ``shifted`` (each value uniform on the part of its ``shifted`` bounds
    outside its ``train`` range: dynamics and sensing no training episode met; a value whose bounds leave
    no room outside is drawn from its training range). Evaluation sets the draw itself (nominal unless
    ``eval.py --dynamics shifted``), whatever the run trained with.
    """
    draw: str = "nominal"
    train: DynamicsRanges = dataclasses.field(default_factory=DynamicsRanges)
    shifted: DynamicsRanges = dataclasses.field(default_factory=_default_shifted)
    # Probability that a ``train`` draw's reflective ground returns nothing (the nominal foil) instead of
    # ``train.reflect_return``'s uniform value: a mixture that keeps invisible foil common in training while
    # the range teaches partly-returning foil. ``shifted`` draws ignore it.
    reflect_none: float = 0.0

    def validate(self, p: str, decision_dt: float, timestep: float) -> None:
        check_key(self.draw in DYNAMICS_DRAWS, f"{p}.draw", f"must be one of {DYNAMICS_DRAWS}, got {self.draw!r}")
        check_key(0.0 <= self.reflect_none <= 1.0, f"{p}.reflect_none", f"must be in [0, 1], got {self.reflect_none!r}")
        for which in ("train", "shifted"):
            steps = [v / timestep for v in getattr(self, which).delay]
            check_key(all(abs(s - round(s)) < 1e-6 for s in steps), f"{p}.{which}.delay",
                      f"must be whole physics steps ({timestep} s), got {list(getattr(self, which).delay)}")
        self.train.validate(f"{p}.train")
        self.shifted.validate(f"{p}.shifted")
        for f in dataclasses.fields(DynamicsRanges):
            (lo, hi), (olo, ohi) = getattr(self.train, f.name), getattr(self.shifted, f.name)
            check_key(olo <= lo and hi <= ohi, f"{p}.shifted.{f.name}",
                      f"must contain the training range {[lo, hi]}, got {[olo, ohi]}")
        check_key(self.shifted.delay[1] < decision_dt, f"{p}.shifted.delay",
                  f"must stay below a decision ({decision_dt} s)")

    @property
    def randomised(self) -> bool:
        return self.draw != "nominal"

    def check_trainable(self, p: str) -> None:
        """A training config draws ``nominal`` or ``train``; ``shifted`` is for evaluation only."""
        check_key(self.draw != "shifted", f"{p}.draw",
                  "'shifted' draws outside the training ranges: it is for evaluation (eval.py --dynamics "
                  "shifted); train with 'train' or 'nominal'")


@dataclasses.dataclass(frozen=True)
class SimConfig:
    """Everything the simulator needs: robot, physics, terrain, sensing and env."""
    robot: RobotConfig = dataclasses.field(default_factory=RobotConfig)
    physics: PhysicsConfig = dataclasses.field(default_factory=PhysicsConfig)
    terrain: TerrainConfig = dataclasses.field(default_factory=TerrainConfig)
    sensing: SensingConfig = dataclasses.field(default_factory=SensingConfig)
    env: EnvConfig = dataclasses.field(default_factory=EnvConfig)
    dynamics: DynamicsConfig = dataclasses.field(default_factory=DynamicsConfig)

    def validate(self, p: str = "sim") -> None:
        self.robot.validate(f"{p}.robot")
        self.physics.validate(f"{p}.physics")
        self.terrain.validate(f"{p}.terrain")
        self.sensing.validate(f"{p}.sensing")
        self.env.validate(f"{p}.env")
        for step in ("timestep", "eval_timestep"):
            dt = getattr(self.physics, step)
            n_sub = self.env.decision_dt / dt
            check_key(abs(n_sub - round(n_sub)) < 1e-6, f"{p}.physics.{step}",
                      "env.decision_dt must be a whole number of physics time steps")
            try:
                self.dynamics.validate(f"{p}.dynamics", self.env.decision_dt, dt)
            except ConfigError as e:
                raise ConfigError(f"{e} (at {p}.physics.{step})") from None
        if self.dynamics.randomised:
            # A randomised value's range holds the value the rest of the config sets for it.
            tr = self.dynamics.train
            for name, (lo, hi), key in (("laser_noise", (self.sensing.height_noise,) * 2, "sensing.height_noise"),
                                        ("probe_noise", (self.sensing.probe_noise,) * 2, "sensing.probe_noise"),
                                        ("speed", self.env.speed_range, "env.speed_range")):
                r = getattr(tr, name)
                check_key(r[0] <= lo and hi <= r[1], f"{p}.dynamics.train.{name}",
                          f"must contain {p}.{key} ({lo} .. {hi}) when randomised, got {list(r)}")
        t = self.terrain
        banked = self.env.reward.progress * (t.obstacle_x + t.obstacle_jitter + 0.5 - t.start_x)
        check_key(self.env.reward.terminal > banked, f"{p}.env.reward.terminal",
               f"must exceed the progress reward banked before an obstacle ({banked:.1f}), or a pit pays")

    @property
    def substeps(self) -> int:
        return int(round(self.env.decision_dt / self.physics.timestep))

    def under(self, draw: str, step: str = "eval") -> "SimConfig":
        """This config with its dynamics drawn as ``draw`` (``nominal``, ``train`` or ``shifted``) and its physics
        stepped at ``physics.eval_timestep`` (``step="eval"``: what an evaluation runs in, whatever the run
        trained with) or at ``physics.timestep`` (``"train"``: what training's own checks run in). Call it on the
        run's own config, once: an evaluation's sim has lost the training step."""
        check_key(draw in DYNAMICS_DRAWS, "dynamics.draw", f"must be one of {DYNAMICS_DRAWS}, got {draw!r}")
        check_key(step in SIM_STEPS, "step", f"must be one of {SIM_STEPS}, got {step!r}")
        physics = self.physics if step == "train" else dataclasses.replace(self.physics,
                                                                          timestep=self.physics.eval_timestep)
        return dataclasses.replace(self, physics=physics, dynamics=dataclasses.replace(self.dynamics, draw=draw))


@dataclasses.dataclass(frozen=True)
class DemoConfig:
    """Top-level config of the demo job (the behaviour matrix)."""
    job: str = "demo"
    sim: SimConfig = dataclasses.field(default_factory=SimConfig)
    episodes_per_cell: int = 4     # episodes per (configuration, family) cell
    split: str = "train"           # terrain split: "train", "val" or "test"
    seed: int = 0

    def validate(self, p: str = "") -> None:
        self.sim.validate("sim")
        check_key(self.job == "demo", "job", "must be 'demo' for this config")
        check_key(self.episodes_per_cell >= 1, "episodes_per_cell", "must be >= 1")
        check_key(self.split in ("train", "val", "test"), "split", "must be 'train', 'val' or 'test'")


# ----------------------------------------------------------------------------------------------- loading

def _convert(value: Any, tp: Any, key: str) -> Any:
    """Convert a YAML value to the annotated type, or fail naming the key."""
    origin = typing.get_origin(tp)
    if dataclasses.is_dataclass(tp):
        check_key(isinstance(value, dict), key, f"expected a mapping, got {type(value).__name__}")
        return from_dict(tp, value, key)
    if tp is bool:
        check_key(isinstance(value, bool), key, f"expected a bool, got {value!r}")
        return value
    if tp is int:
        check_key(isinstance(value, int) and not isinstance(value, bool), key, f"expected an int, got {value!r}")
        return value
    if tp is float:
        check_key(isinstance(value, (int, float)) and not isinstance(value, bool), key,
               f"expected a number, got {value!r}")
        return float(value)
    if tp is str:
        check_key(isinstance(value, str), key, f"expected a string, got {value!r}")
        return value
    if tp is tuple or origin is tuple:
        check_key(isinstance(value, (list, tuple)), key, f"expected a list, got {value!r}")
        return tuple(value)
    if tp is dict or origin is dict:
        check_key(isinstance(value, dict), key, f"expected a mapping, got {value!r}")
        return value
    if origin in (typing.Union, types.UnionType):
        return value
    return value


def from_dict(cls: type, data: dict | None, prefix: str = "") -> Any:
    """Build dataclass ``cls`` from ``data``, recursively; unknown keys and wrong types fail by name."""
    data = dict(data or {})
    hints = get_type_hints(cls)
    names = {f.name for f in dataclasses.fields(cls)}
    for k in data:
        full = f"{prefix}.{k}" if prefix else k
        check_key(k in names, full, f"unknown key; known keys here: {sorted(names)}")
    kwargs = {}
    default = cls() if all(f.default is not dataclasses.MISSING or f.default_factory is not dataclasses.MISSING
                           for f in dataclasses.fields(cls)) else None
    for f in dataclasses.fields(cls):
        full = f"{prefix}.{f.name}" if prefix else f.name
        if f.name not in data:
            continue
        value = data[f.name]
        if cls is RobotConfig and f.name == "configs":
            check_key(isinstance(value, dict), full, "expected a mapping of configuration name to settings")
            base = default.configs if default is not None else {}
            merged = dict(base)
            for name, spec in value.items():
                check_key(name in CONFIG_NAMES, f"{full}.{name}", f"unknown configuration; known: {CONFIG_NAMES}")
                prev = dataclasses.asdict(base[name]) if name in base else {}
                prev.update(spec or {})
                merged[name] = from_dict(FlipperConfig, prev, f"{full}.{name}")
            kwargs[f.name] = merged
            continue
        tp = hints[f.name]
        if dataclasses.is_dataclass(tp) and default is not None:
            # Nested sections merge over their defaults.
            base = dataclasses.asdict(getattr(default, f.name))
            check_key(isinstance(value, dict), full, f"expected a mapping, got {type(value).__name__}")
            kwargs[f.name] = _merge_into(tp, getattr(default, f.name), value, full)
            continue
        kwargs[f.name] = _convert(value, tp, full)
    try:
        return cls(**kwargs)
    except TypeError as e:  # a missing required field
        raise ConfigError(f"config section '{prefix or cls.__name__}': {e}") from None


def _merge_into(cls: type, base: Any, overrides: dict, prefix: str) -> Any:
    merged = {f.name: getattr(base, f.name) for f in dataclasses.fields(cls)}
    built = from_dict(cls, overrides, prefix)
    for k in overrides:
        merged[k] = getattr(built, k)
    return dataclasses.replace(base, **{k: merged[k] for k in overrides})


def apply_overrides(data: dict, overrides: list[str]) -> dict:
    """Apply ``key.sub=value`` strings (values parsed as YAML) to a nested dict, returning a new dict."""
    import copy
    data = copy.deepcopy(data)
    for item in overrides:
        if "=" not in item:
            raise ConfigError(f"override {item!r}: expected key=value")
        key, raw = item.split("=", 1)
        parts = key.strip().split(".")
        node = data
        for part in parts[:-1]:
            node = node.setdefault(part, {})
            if not isinstance(node, dict):
                raise ConfigError(f"config key '{key}': '{part}' is not a section")
        node[parts[-1]] = yaml.safe_load(raw)
    return data


def load(cls: type, path: str | Path | None = None, overrides: list[str] | None = None) -> Any:
    """Load ``cls`` from a YAML file plus overrides, validate it, and return it."""
    data: dict = {}
    if path is not None:
        path = Path(path)
        if not path.exists():
            raise ConfigError(f"config file {path} does not exist")
        loaded = yaml.safe_load(path.read_text())
        if loaded is not None and not isinstance(loaded, dict):
            raise ConfigError(f"config file {path}: top level must be a mapping")
        data = loaded or {}
    data = apply_overrides(data, overrides or [])
    cfg = from_dict(cls, data)
    cfg.validate()
    return cfg


def to_dict(cfg: Any) -> dict:
    """Plain-data form of a config (for saving next to results)."""
    def conv(v):
        if dataclasses.is_dataclass(v):
            return {f.name: conv(getattr(v, f.name)) for f in dataclasses.fields(v)}
        if isinstance(v, dict):
            return {k: conv(x) for k, x in v.items()}
        if isinstance(v, tuple):
            return [conv(x) for x in v]
        return v
    return conv(cfg)
