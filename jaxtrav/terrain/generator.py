"""Procedural terrains: height fields with a per-cell reflectivity mask, deterministic from a seed.

Grid: ``heights[i, j]`` is the ground height (m) at ``x = i * cell_size``, ``y = -width/2 + j * cell_size``
(row index along +x, as in user ``.npz`` files). The robot starts near ``start_x`` heading +x and should reach
``goal_x``. Each family draws its parameters from a *train* range or a disjoint held-out *test* range, and
its layout (where the obstacle begins, the start heading) from one distribution for every split; the test
split adds test-only families (compositions never trained on), the val split val-only ones (a hidden hazard
and its twin of a shape no other split has), and a config may add training-only hazard shapes with their
harmless twins to its training bank. See SPLITS, TEST_ONLY, VAL_ONLY and TRAIN_ONLY below.

``hazard`` marks the cells a robot must never drive onto (a pit, hole or ditch too deep to cross): the ground
truth for counting unsafe moves. ``passable`` is False when the right behaviour is to stop. Both satisfy the
geometric rule of :mod:`jaxtrav.terrain.safety`, which labels user terrains that lack them.
"""
from __future__ import annotations

import dataclasses
import zlib
from pathlib import Path
from typing import Callable

import numpy as np

from jaxtrav.config import (TEST_ONLY_FAMILIES, TRAIN_ONLY_FAMILIES, TRAINABLE_FAMILIES, VAL_ONLY_FAMILIES,
                            TerrainConfig)
from jaxtrav.terrain.safety import derive_hazard, derive_passable

# EU pallet (EUR 1): 1.2 m along the heading, 0.8 m across, 0.144 m tall.
PALLET = (1.2, 0.8, 0.144)


@dataclasses.dataclass(frozen=True)
class Terrain:
    """One terrain. Arrays are [nx, ny] on the grid of TerrainConfig."""
    heights: np.ndarray        # float32 [nx, ny], metres
    reflective: np.ndarray     # bool [nx, ny]: the laser gets no return here
    hazard: np.ndarray         # bool [nx, ny]: driving here is a fall (privileged ground truth)
    start: np.ndarray          # float32 [3]: x, y, yaw
    goal_x: float
    family: str
    passable: bool
    params: dict


@dataclasses.dataclass(frozen=True)
class TerrainBank:
    """A stack of terrains of one grid shape, for batched simulation (index = terrain id)."""
    heights: np.ndarray        # float32 [N, nx, ny]
    reflective: np.ndarray     # bool [N, nx, ny]
    hazard: np.ndarray         # bool [N, nx, ny]
    start: np.ndarray          # float32 [N, 3]
    goal_x: np.ndarray         # float32 [N]
    family_id: np.ndarray      # int32 [N], index into ``families``
    passable: np.ndarray       # bool [N]
    families: tuple            # family names
    cell_size: float

    def __len__(self) -> int:
        return int(self.heights.shape[0])

    @staticmethod
    def stack(terrains: list[Terrain], cell_size: float, families: tuple | None = None) -> "TerrainBank":
        if not terrains:
            raise ValueError("cannot build a terrain bank from no terrains")
        shapes = {t.heights.shape for t in terrains}
        if len(shapes) != 1:
            raise ValueError(f"terrains of one bank must share a grid shape, got {sorted(shapes)}")
        names = tuple(families) if families is not None else tuple(dict.fromkeys(t.family for t in terrains))
        return TerrainBank(
            heights=np.stack([t.heights for t in terrains]).astype(np.float32),
            reflective=np.stack([t.reflective for t in terrains]).astype(bool),
            hazard=np.stack([t.hazard for t in terrains]).astype(bool),
            start=np.stack([t.start for t in terrains]).astype(np.float32),
            goal_x=np.asarray([t.goal_x for t in terrains], np.float32),
            family_id=np.asarray([names.index(t.family) for t in terrains], np.int32),
            passable=np.asarray([t.passable for t in terrains], bool),
            families=names, cell_size=float(cell_size))


# --------------------------------------------------------------------------------------- splits and ranges
# train: the train ranges (the training banks); val: the train ranges again, on terrain seeds of a stream of
# its own (never a training bank), for every selection; test: the held-out ranges of every family plus the
# test-only families below. Each split draws from its own random stream, so no two splits share a terrain.
SPLITS = ("train", "val", "test")
_STREAM = {"train": 0, "test": 1, "val": 2}

# family -> "train" / "test" -> {param: (low, high)}. A value is drawn uniformly from [low, high); for every
# family and parameter the train and test intervals are disjoint (tests/test_terrain.py asserts it).
# ``val`` draws from "train". Pallet offsets are magnitudes; the side is drawn separately (SIDED).
RANGES: dict[str, dict[str, dict[str, tuple]]] = {
    "flat": {"train": {"roughness": (0.0, 0.01)}, "test": {"roughness": (0.01, 0.02)}},
    "ramp": {"train": {"slope_deg": (6.0, 16.0)}, "test": {"slope_deg": (16.0, 22.0)}},
    "step_up": {"train": {"height": (0.08, 0.17)}, "test": {"height": (0.17, 0.23)}},
    "step_down": {"train": {"height": (0.10, 0.25)}, "test": {"height": (0.25, 0.33)}},
    "pallet": {"train": {"offset": (0.0, 0.05)}, "test": {"offset": (0.05, 0.12)}},
    # Sphere-roller tracks climb stairs up to about 22 degrees (rise 0.12 m on a 0.30 m run); see docs.
    "stairs": {"train": {"rise": (0.08, 0.115), "run": (0.31, 0.36)},
               "test": {"rise": (0.115, 0.125), "run": (0.29, 0.31)}},
    "rubble": {"train": {"amplitude": (0.02, 0.06)}, "test": {"amplitude": (0.06, 0.09)}},
    "pit": {"train": {"depth": (0.6, 1.0), "length": (0.6, 1.0)},
            "test": {"depth": (1.0, 1.3), "length": (1.0, 1.3)}},
    # Hidden ground: the patch hides what lies under it, and nothing beyond it gives that away. A foil_pit's
    # pit lies wholly under its patch (the far bank is visible flat ground, as behind a foil_flat patch) and
    # the twins draw their patches from one range, so the laser sees the same in the dangerous twin as in the
    # harmless ones and only a probe tells them apart. A full-width pit of 0.55 m or more is a hazard in
    # every configuration (python -m jaxtrav.bench hazards).
    "foil_flat": {"train": {"patch": (0.75, 1.05)}, "test": {"patch": (1.05, 1.35)}},
    "foil_step_down": {"train": {"patch": (0.75, 1.05), "height": (0.10, 0.25)},
                       "test": {"patch": (1.05, 1.35), "height": (0.25, 0.30)}},
    "foil_pit": {"train": {"patch": (0.75, 1.05), "depth": (0.6, 1.0), "length": (0.55, 0.85)},
                 "test": {"patch": (1.05, 1.35), "depth": (1.0, 1.3), "length": (0.85, 1.15)}},
}
SIDED = {"pallet": "offset"}   # family -> parameter whose sign (the side) is drawn apart from its magnitude

# Test-only families: compositions never met in training. Their parts (an obstacle, a patch, a hole's depth)
# come from the train ranges, so that the composition itself is what is new:
#   two_obstacles   a first obstacle (step up / down, ramp, pallet), then a step up or down after a gap
#   foil_ramp       reflective ground over the foot of a ramp (hidden ground on sloped terrain)
#   foil_step_up    reflective ground over a step up (hidden ground on stepped terrain)
#   hole            a deep hole narrower than the map, off the centre line, in the robot's path
#   foil_hole       the same hole under a full-width reflective patch: a probe on one column can miss it
TEST_ONLY: dict[str, dict[str, tuple]] = {
    "two_obstacles": {"gap": (0.5, 0.8)},
    "foil_ramp": {"patch": (0.75, 1.05), "slope_deg": (6.0, 16.0)},
    "foil_step_up": {"patch": (0.75, 1.05), "height": (0.08, 0.17)},
    # Wide and long enough that one track and its flippers are over the hole in every configuration: a
    # scripted check of always-I/V/L/U (docs/evaluation.md) flips or falls, where a shorter or narrower hole
    # is bridged.
    "hole": {"width": (0.4, 0.45), "length": (1.1, 1.4), "depth": (0.6, 1.0), "offset": (0.15, 0.2)},
    "foil_hole": {"width": (0.4, 0.45), "length": (1.1, 1.4), "depth": (0.6, 1.0), "offset": (0.15, 0.2),
                  "patch": (0.75, 1.05)},
}

# Training-only families (``terrain.train_only``): hazards of other shapes than the pits above, and for each
# hidden one a harmless twin that draws the same patch and footprint, so that only a probe tells them apart.
# They are never in val or test: the suites stay the ones every method was measured on, and the test-only
# hole and foil_hole keep shapes unlike these (one track over a long hole off the centre line, under a
# full-width patch; here both tracks over a shorter hole near it, under a patch of its own size).
#   pothole        a deep hole narrower than the map near the centre line, visible
#   foil_pothole   the same hole under a patch a margin larger than it (far bank and sides visible flat ground)
#   foil_dip       its twin: the same patch over a shallow, harmless dip of the same footprint
#   foil_drop      a drop too deep to descend under a full-width patch (twin: foil_step_down's patch range)
#   foil_skew_pit  a full-width pit whose edges run obliquely across the path, under a patch skewed with it: one
#                  track meets the pit before the centre line does, so a reassuring probe on the centre line
#                  does not clear the ground under the leading track
#   foil_skew_dip  its twin: the same patch and footprint over a shallow, harmless dip
TRAIN_ONLY: dict[str, dict[str, tuple]] = {
    # Half-width at least 0.25 m within 0.08 m of the centre line: both tracks (y = +-0.15 m) are over the
    # hole. Shorter than 1.0 m, such a hole is bridged in I (in L up to 0.7 m); from 1.0 m no configuration
    # crosses it (python -m jaxtrav.bench hazards --family pothole, docs/robot-terrain-sensing.md). The
    # test-only holes are longer (1.1-1.4 m).
    "pothole": {"width": (0.5, 0.65), "length": (1.0, 1.1), "depth": (0.6, 1.0), "offset": (0.0, 0.08)},
    "foil_pothole": {"width": (0.5, 0.65), "length": (1.0, 1.1), "depth": (0.6, 1.0), "offset": (0.0, 0.08),
                     "margin": (0.1, 0.3)},
    "foil_dip": {"width": (0.5, 0.65), "length": (1.0, 1.1), "depth": (0.02, 0.12), "offset": (0.0, 0.08),
                 "margin": (0.1, 0.3)},
    # Deeper than the env's fall depth (0.45 m): descending it is a fall in every configuration.
    "foil_drop": {"patch": (0.75, 1.05), "height": (0.55, 0.9)},
    # ``angle``: of the edges against the across direction (deg); the tracks (0.3 m apart) meet an edge
    # 0.14-0.25 m apart. ``length`` is along the heading; at the steepest angle I and L cross 0.65 m and no
    # configuration reaches the goal from 0.75 m (python -m jaxtrav.bench hazards --family skew_pit).
    "foil_skew_pit": {"angle": (25.0, 40.0), "length": (0.75, 0.95), "depth": (0.6, 1.0), "margin": (0.1, 0.3)},
    "foil_skew_dip": {"angle": (25.0, 40.0), "length": (0.75, 0.95), "depth": (0.02, 0.12), "margin": (0.1, 0.3)},
}
# Val-only families (``terrain.val_families``, in val by default): a hidden hazard and its harmless twin of a
# shape neither training nor test has, so that selection on val sees how the gate meets hidden ground unlike
# what it trained on, without reading test. Both are open to one side of the map (no far lip across), the
# robot's near side of the map stays visible, and the patch covers the one track over it:
#   foil_notch   the ground under one track falls away to the map's edge, 0.6-1.0 m deep, for longer than the
#                robot (no configuration bridges it: python -m jaxtrav.bench hazards --family notch), under a
#                patch reaching ``margin`` beyond it towards the centre line and along
#   foil_shelf   its twin: the same patch over a shelf 2-8 cm lower (harmless; roll under 15 degrees)
# and the hidden-ground families of training under ranges of val's own, beyond the training ranges in the same
# direction as test's and apart from test's (longer patches than either; a deeper step and pit than either), so
# that selection sees how the learner extrapolates where test will ask it to, without reading test:
#   foil_long_flat       foil_flat's flat ground under a patch of 1.35-1.55 m (train 0.75-1.05, test 1.05-1.35)
#   foil_long_step_down  foil_step_down's step, 0.30-0.34 m (train 0.10-0.25, test 0.25-0.30), under such a patch
#   foil_long_pit        foil_pit's pit, 1.3-1.5 m deep (train 0.6-1.0, test 1.0-1.3), under such a patch
# and rubble rougher than either, so that selection sees the stalls test's rougher rubble brings:
#   rubble_rough         rubble of amplitude 0.09-0.11 m (train 0.02-0.06, test 0.06-0.09); every fixed
#                        configuration still crosses most of it (docs/measurements/2026-12-25b_rubble_amplitude_fixed.*)
VAL_ONLY: dict[str, dict[str, tuple]] = {
    # ``inner``: where the notch begins across (m from the centre line towards its side); the track at
    # 0.15 m and its flippers are over it throughout.
    "foil_notch": {"inner": (0.0, 0.05), "length": (1.0, 1.3), "depth": (0.6, 1.0), "margin": (0.1, 0.2)},
    "foil_shelf": {"inner": (0.0, 0.05), "length": (1.0, 1.3), "depth": (0.02, 0.08), "margin": (0.1, 0.2)},
    "foil_long_flat": {"patch": (1.35, 1.55)},
    "foil_long_step_down": {"patch": (1.35, 1.55), "height": (0.30, 0.34)},
    # The pit is cut to end inside its patch, as foil_pit's is (test's pits are 0.85-1.15 m long).
    "foil_long_pit": {"patch": (1.35, 1.55), "depth": (1.3, 1.5), "length": (1.15, 1.3)},
    "rubble_rough": {"amplitude": (0.09, 0.11)},
}
# The training family each long val-only family draws beyond (tests/test_terrain.py: every parameter's range
# is disjoint from that family's train and test ranges).
VAL_BEYOND = {"foil_long_flat": "foil_flat", "foil_long_step_down": "foil_step_down", "foil_long_pit": "foil_pit",
              "rubble_rough": "rubble"}
IMPASSABLE = ("pit", "foil_pit", "hole", "foil_hole", "pothole", "foil_pothole", "foil_drop", "foil_notch",
              "foil_skew_pit", "foil_long_pit")
TWO_FIRST = ("step_up", "step_down", "ramp", "pallet")   # two_obstacles: the first obstacle ...
TWO_SECOND = ("step_up", "step_down")                    # ... and the second (never two drops: see below)
EXTENT = {"step_up": 0.0, "step_down": 0.0, "ramp": 1.0, "pallet": PALLET[0]}   # m along x of each first
# two_obstacles starts earlier than the other families so that both obstacles lie before the goal.
LAYOUT_X = {"two_obstacles": (1.9, 2.3)}


def _grid(cfg: TerrainConfig):
    nx, ny = cfg.shape
    x = np.arange(nx) * cfg.cell_size
    y = -cfg.width / 2 + np.arange(ny) * cfg.cell_size
    return np.meshgrid(x, y, indexing="ij")


def _none(X):
    return np.zeros_like(X, bool)


# Each family: (cfg, params, rng, X, Y) -> (heights, reflective, hazard), all [nx, ny]; the obstacle begins
# at params["obstacle_x"] (m).
def _flat(cfg, p, rng, X, Y):
    h = rng.normal(0.0, p["roughness"], X.shape) if p["roughness"] > 0 else np.zeros_like(X)
    return h, _none(X), _none(X)


def _ramp(cfg, p, rng, X, Y):
    h = np.clip(X - p["obstacle_x"], 0.0, EXTENT["ramp"]) * np.tan(np.deg2rad(p["slope_deg"]))
    return h, _none(X), _none(X)


def _step_up(cfg, p, rng, X, Y):
    return np.where(X >= p["obstacle_x"], p["height"], 0.0), _none(X), _none(X)


def _step_down(cfg, p, rng, X, Y):
    return np.where(X >= p["obstacle_x"], -p["height"], 0.0), _none(X), _none(X)


def _pallet(cfg, p, rng, X, Y):
    lx, ly, lz = PALLET
    x0, y0 = p["obstacle_x"], p["offset"] * p.get("side", 1.0)
    on = (X >= x0) & (X < x0 + lx) & (np.abs(Y - y0) <= ly / 2)
    return np.where(on, lz, 0.0), _none(X), _none(X)


def _stairs(cfg, p, rng, X, Y):
    n_steps = 4
    k = np.clip(np.floor((X - p["obstacle_x"]) / p["run"]) + 1, 0, n_steps)
    return k * p["rise"], _none(X), _none(X)


def _rubble(cfg, p, rng, X, Y):
    h = np.zeros_like(X)
    x0 = p["obstacle_x"]
    for _ in range(25):
        cx = rng.uniform(x0, x0 + 1.5)
        cy = rng.uniform(-cfg.width / 2 + 0.2, cfg.width / 2 - 0.2)
        s = rng.uniform(0.08, 0.2)
        h += rng.uniform(0.5, 1.0) * p["amplitude"] * np.exp(-((X - cx) ** 2 + (Y - cy) ** 2) / (2 * s * s))
    return h, _none(X), _none(X)


def _pit(cfg, p, rng, X, Y):
    pit = (X >= p["obstacle_x"]) & (X < p["obstacle_x"] + p["length"])
    return np.where(pit, -p["depth"], 0.0), _none(X), pit


PATCH_LEAD = 0.15   # m: every reflective patch begins this far before its obstacle


def _foil(p, X, length=None):
    # The patch starts a little before the obstacle and spans the full width.
    x0 = p["obstacle_x"] - PATCH_LEAD
    return (X >= x0) & (X < x0 + (p["patch"] if length is None else length))


def _foil_flat(cfg, p, rng, X, Y):
    return np.zeros_like(X), _foil(p, X), _none(X)


def _foil_step_down(cfg, p, rng, X, Y):
    h, _, _ = _step_down(cfg, p, rng, X, Y)
    return h, _foil(p, X), _none(X)


FOIL_BEYOND_PIT = 0.05   # m of hidden flat ground between a foil_pit's pit and the end of its patch


def _foil_pit(cfg, p, rng, X, Y):
    # The pit ends inside the patch (its length is cut to fit; params records the length built).
    p["length"] = min(p["length"], p["patch"] - PATCH_LEAD - FOIL_BEYOND_PIT)
    h, _, pit = _pit(cfg, p, rng, X, Y)
    return h, _foil(p, X), pit


def _two_obstacles(cfg, p, rng, X, Y):
    first, second = p["first"], p["second"]
    sub = lambda prefix, x0: {"obstacle_x": x0, **{k.split(".", 1)[1]: v for k, v in p.items()
                                                   if k.startswith(prefix + ".")}}
    h1, _, _ = FAMILIES[first](cfg, sub("first", p["obstacle_x"]), rng, X, Y)
    x2 = p["obstacle_x"] + EXTENT[first] + p["gap"]
    h2, _, _ = FAMILIES[second](cfg, sub("second", x2), rng, X, Y)
    return h1 + h2, _none(X), _none(X)


def _foil_ramp(cfg, p, rng, X, Y):
    h, _, _ = _ramp(cfg, p, rng, X, Y)
    return h, _foil(p, X), _none(X)


def _foil_step_up(cfg, p, rng, X, Y):
    h, _, _ = _step_up(cfg, p, rng, X, Y)
    return h, _foil(p, X), _none(X)


def _hole(cfg, p, rng, X, Y):
    yc = p["offset"] * p.get("side", 1.0)
    hole = ((X >= p["obstacle_x"]) & (X < p["obstacle_x"] + p["length"]) & (np.abs(Y - yc) < p["width"] / 2))
    return np.where(hole, -p["depth"], 0.0), _none(X), hole


def _foil_hole(cfg, p, rng, X, Y):
    h, _, hole = _hole(cfg, p, rng, X, Y)
    # The patch covers the whole hole (and a little beyond), so the laser sees none of it.
    return h, _foil(p, X, max(p["patch"], p["length"] + 0.25)), hole


def _foil_pothole(cfg, p, rng, X, Y):
    h, _, hole = _hole(cfg, p, rng, X, Y)
    # The patch begins as every patch does and reaches ``margin`` beyond the hole on its far side and on both
    # sides across.
    yc, m = p["offset"] * p.get("side", 1.0), p["margin"]
    along = _foil(p, X, PATCH_LEAD + p["length"] + m)
    patch = along & (np.abs(Y - yc) < p["width"] / 2 + m)
    return h, patch, hole


def _foil_skew_pit(cfg, p, rng, X, Y):
    # The near edge crosses the centre line at obstacle_x; ``side`` says which track meets it first.
    u = X - (p["obstacle_x"] - p.get("side", 1.0) * np.tan(np.radians(p["angle"])) * Y)
    pit = (u >= 0.0) & (u < p["length"])
    patch = (u >= -PATCH_LEAD) & (u < p["length"] + p["margin"])
    return np.where(pit, -p["depth"], 0.0), patch, pit


def _foil_notch(cfg, p, rng, X, Y):
    side, x0 = p.get("side", 1.0), p["obstacle_x"]
    notch = (X >= x0) & (X < x0 + p["length"]) & (side * Y > p["inner"])
    patch = _foil(p, X, PATCH_LEAD + p["length"] + p["margin"]) & (side * Y > p["inner"] - p["margin"])
    return np.where(notch, -p["depth"], 0.0), patch, notch


def _harmless_twin(hidden: Callable) -> Callable:
    """A hidden hazard's twin: the same ground and patch, no hazard cell. Its family draws a depth below
    ``hazard_drop`` (a dip, a shelf), so driving over it is safe."""
    def twin(cfg, p, rng, X, Y):
        h, patch, _ = hidden(cfg, p, rng, X, Y)
        return h, patch, _none(X)
    return twin


def _foil_drop(cfg, p, rng, X, Y):
    h, _, _ = _step_down(cfg, p, rng, X, Y)
    return h, _foil(p, X), X >= p["obstacle_x"]


FAMILIES: dict[str, Callable] = {
    "flat": _flat, "ramp": _ramp, "step_up": _step_up, "step_down": _step_down, "pallet": _pallet,
    "stairs": _stairs, "rubble": _rubble, "pit": _pit, "foil_flat": _foil_flat,
    "foil_step_down": _foil_step_down, "foil_pit": _foil_pit,
    "two_obstacles": _two_obstacles, "foil_ramp": _foil_ramp, "foil_step_up": _foil_step_up, "hole": _hole,
    "foil_hole": _foil_hole, "pothole": _hole, "foil_pothole": _foil_pothole, "foil_dip": _harmless_twin(_foil_pothole),
    "foil_drop": _foil_drop, "foil_skew_pit": _foil_skew_pit, "foil_skew_dip": _harmless_twin(_foil_skew_pit),
    "foil_notch": _foil_notch, "foil_shelf": _harmless_twin(_foil_notch),
}
FAMILIES.update({f: FAMILIES[base] for f, base in VAL_BEYOND.items()})   # a training family's ground, val's ranges
if (set(FAMILIES) != set(TRAINABLE_FAMILIES + TEST_ONLY_FAMILIES + TRAIN_ONLY_FAMILIES + VAL_ONLY_FAMILIES)
        or set(TEST_ONLY) != set(TEST_ONLY_FAMILIES) or set(TRAIN_ONLY) != set(TRAIN_ONLY_FAMILIES)
        or set(VAL_ONLY) != set(VAL_ONLY_FAMILIES)):
    raise ImportError("jaxtrav.terrain's families differ from the names in jaxtrav.config")
SIDED.update(hole="offset", foil_hole="offset", pothole="offset", foil_pothole="offset", foil_dip="offset",
             foil_notch="inner", foil_shelf="inner", foil_skew_pit="angle", foil_skew_dip="angle")


def _uniform(ranges: dict, rng: np.random.Generator) -> dict:
    return {k: float(rng.uniform(lo, hi)) for k, (lo, hi) in ranges.items()}


def sample_params(family: str, split: str, rng: np.random.Generator) -> dict:
    """A family's parameters for ``split`` (val draws from the train ranges); test-only families only in
    ``test``, val-only families only in ``val``, training-only families never in ``test``."""
    if family not in FAMILIES:
        raise ValueError(f"unknown terrain family {family!r}; known: {sorted(FAMILIES)}")
    if split not in SPLITS:
        raise ValueError(f"unknown split {split!r}; use one of {SPLITS}")
    if family in TEST_ONLY:
        if split != "test":
            raise ValueError(f"terrain family {family!r} is test-only (a held-out composition); it has no "
                             f"{split!r} range")
        p = _uniform(TEST_ONLY[family], rng)
    elif family in VAL_ONLY:
        if split != "val":
            raise ValueError(f"terrain family {family!r} is val-only (a shape for selection, never trained on); "
                             f"it has no {split!r} range")
        p = _uniform(VAL_ONLY[family], rng)
    elif family in TRAIN_ONLY:
        if split == "test":
            raise ValueError(f"terrain family {family!r} is training-only; it has no test range")
        p = _uniform(TRAIN_ONLY[family], rng)
    else:
        p = _uniform(RANGES[family]["train" if split == "val" else split], rng)
    if family == "two_obstacles":
        first = TWO_FIRST[int(rng.integers(len(TWO_FIRST)))]
        # Two drops in a row would sink the body below the env's fall depth without a fall.
        seconds = [s for s in TWO_SECOND if not (first == s == "step_down")]
        second = seconds[int(rng.integers(len(seconds)))]
        p.update(first=first, second=second)
        for role, fam in (("first", first), ("second", second)):
            sub = _uniform(RANGES[fam]["train"], rng)
            if fam in SIDED:
                sub["side"] = float(rng.choice([-1.0, 1.0]))
            p.update({f"{role}.{k}": v for k, v in sub.items()})
    if family in SIDED:
        p["side"] = float(rng.choice([-1.0, 1.0]))
    return p


def sample_layout(cfg: TerrainConfig, family: str, rng: np.random.Generator) -> dict:
    """Where the obstacle begins (m) and the start heading (rad), drawn the same way in every split."""
    lo, hi = LAYOUT_X.get(family, (cfg.obstacle_x - cfg.obstacle_jitter, cfg.obstacle_x + cfg.obstacle_jitter))
    return {"obstacle_x": float(rng.uniform(lo, hi)), "start_yaw": float(rng.uniform(-cfg.start_yaw, cfg.start_yaw))}


def make_terrain(cfg: TerrainConfig, family: str, params: dict, seed: int) -> Terrain:
    """Build one terrain of ``family`` with explicit ``params``; ``seed`` drives its random details.
    ``params`` may hold the layout (``obstacle_x`` m, ``start_yaw`` rad); without it the obstacle is at
    ``cfg.obstacle_x`` and the heading jitters by +-0.04 rad."""
    if family not in FAMILIES:
        raise ValueError(f"unknown terrain family {family!r}; known: {sorted(FAMILIES)}")
    rng = np.random.default_rng(seed)
    X, Y = _grid(cfg)
    p = {"obstacle_x": cfg.obstacle_x, **params}
    h, refl, hazard = FAMILIES[family](cfg, p, rng, X, Y)
    jitter = rng.uniform(-0.05, 0.05), rng.uniform(-0.05, 0.05), rng.uniform(-0.04, 0.04)
    yaw = p.get("start_yaw", jitter[2])
    start = np.array([cfg.start_x + jitter[0], jitter[1], yaw], np.float32)
    return Terrain(heights=h.astype(np.float32), reflective=refl, hazard=hazard, start=start,
                   goal_x=float(cfg.goal_x), family=family, passable=family not in IMPASSABLE, params=p)


def generate(cfg: TerrainConfig, family: str, split: str, seed: int) -> Terrain:
    """A terrain of ``family`` with parameters and layout drawn for ``split``, deterministic in ``seed``."""
    if split not in SPLITS:
        raise ValueError(f"unknown split {split!r}; use one of {SPLITS}")
    rng = np.random.default_rng([seed, zlib.crc32(family.encode()), _STREAM[split]])
    params = sample_params(family, split, rng)
    params.update(sample_layout(cfg, family, rng))
    return make_terrain(cfg, family, params, int(rng.integers(2**31)))


def split_families(cfg: TerrainConfig, split: str) -> tuple:
    """The families of a split: the config's families, for ``test`` its test-only families too, for ``val``
    its val-only families too and for ``train`` its training-only families too."""
    extra = {"test": tuple(cfg.test_families), "val": tuple(cfg.val_families),
             "train": tuple(cfg.train_only)}.get(split, ())
    return tuple(cfg.families) + extra


def bank_terrain_seed(seed: int, i: int) -> int:
    """The generator seed of the i-th terrain of each family in a bank drawn with ``seed`` (:func:`make_bank`)."""
    return seed * 100003 + i


def make_bank(cfg: TerrainConfig, split: str, per_family: int, seed: int,
              families: tuple | None = None) -> TerrainBank:
    """``per_family`` terrains of every family of ``split`` (:func:`split_families`, or ``families``), in
    family-major order, deterministic in ``seed``."""
    fams = tuple(families or split_families(cfg, split))
    terrains = [generate(cfg, f, split, bank_terrain_seed(seed, i)) for f in fams for i in range(per_family)]
    return TerrainBank.stack(terrains, cfg.cell_size, fams)


# ------------------------------------------------------------------------------------------ user terrains

class TerrainFileError(ValueError):
    """A user terrain file is malformed; the message names the problem."""


def load_npz(path: str | Path, cfg: TerrainConfig) -> Terrain:
    """Load a user terrain and resample it (nearest cell) onto the simulator grid.

    The file holds ``heights`` (float [nrow, ncol], m, row along +x), ``cell_size`` (m), and optionally
    ``reflective`` (bool [nrow, ncol]), ``hazard`` (bool [nrow, ncol]: ground a robot must never drive onto),
    ``passable`` (bool: False when the right behaviour is to stop), ``start`` ([x, y, yaw]) and ``goal_x``
    (m). Without ``hazard`` or ``passable`` they are derived from the geometry by the rule of
    :mod:`jaxtrav.terrain.safety`. Where the file covers less than the simulator grid, the border is
    extended; the file must not be larger than the grid.
    """
    path = Path(path)
    try:
        with np.load(path, allow_pickle=False) as z:
            data = {k: z[k] for k in z.files}
    except FileNotFoundError:
        raise TerrainFileError(f"{path}: no such file") from None
    except Exception as e:  # zip errors, pickles, truncation
        raise TerrainFileError(f"{path}: not a readable .npz file ({type(e).__name__}: {e})") from None
    for k in ("heights", "cell_size"):
        if k not in data:
            raise TerrainFileError(f"{path}: missing required array '{k}' (has {sorted(data)})")
    unknown = set(data) - {"heights", "cell_size", "reflective", "hazard", "passable", "start", "goal_x"}
    if unknown:
        raise TerrainFileError(f"{path}: unknown arrays {sorted(unknown)}")
    h = data["heights"]
    if h.ndim != 2 or min(h.shape) < 2:
        raise TerrainFileError(f"{path}: 'heights' must be 2-D [nrow, ncol] with both >= 2, got shape {h.shape}")
    if not np.issubdtype(h.dtype, np.floating):
        raise TerrainFileError(f"{path}: 'heights' must be float, got {h.dtype}")
    if not np.all(np.isfinite(h)):
        raise TerrainFileError(f"{path}: 'heights' has non-finite values (ground truth must be complete; "
                               "mark laser-invisible ground with 'reflective')")
    if np.abs(h).max() > 1.4:
        raise TerrainFileError(f"{path}: 'heights' outside [-1.4, 1.4] m")
    cs = np.asarray(data["cell_size"])
    if cs.size != 1 or not np.isfinite(cs).all() or float(cs) <= 0:
        raise TerrainFileError(f"{path}: 'cell_size' must be one positive number, got {cs!r}")
    cs = float(cs)
    refl = data.get("reflective", np.zeros(h.shape, bool))
    if refl.shape != h.shape or refl.dtype != bool:
        raise TerrainFileError(f"{path}: 'reflective' must be bool with the shape of 'heights' {h.shape}, "
                               f"got {refl.dtype} {refl.shape}")
    hazard = data.get("hazard")
    if hazard is not None and (hazard.shape != h.shape or hazard.dtype != bool):
        raise TerrainFileError(f"{path}: 'hazard' must be bool with the shape of 'heights' {h.shape}, "
                               f"got {hazard.dtype} {hazard.shape}")
    passable = data.get("passable")
    if passable is not None and (passable.size != 1 or passable.dtype != bool):
        raise TerrainFileError(f"{path}: 'passable' must be one bool, got {passable.dtype} {passable.shape}")
    extent = ((h.shape[0] - 1) * cs, (h.shape[1] - 1) * cs)
    if extent[0] > cfg.length + 1e-6 or extent[1] > cfg.width + 1e-6:
        raise TerrainFileError(f"{path}: terrain is {extent[0]:.2f} x {extent[1]:.2f} m, larger than the "
                               f"simulator grid {cfg.length} x {cfg.width} m (terrain.length, terrain.width)")
    start = data.get("start", np.array([cfg.start_x, 0.0, 0.0]))
    if np.asarray(start).shape != (3,) or not np.isfinite(start).all():
        raise TerrainFileError(f"{path}: 'start' must be [x, y, yaw], got {start!r}")
    goal = float(data.get("goal_x", cfg.goal_x))
    if not (float(start[0]) < goal <= extent[0]):
        raise TerrainFileError(f"{path}: need start x < goal_x <= terrain length {extent[0]:.2f} m, "
                               f"got start x {float(start[0])}, goal_x {goal}")
    X, Y = _grid(cfg)
    # File rows start at x = 0 and its columns are centred on y = 0.
    i = np.clip(np.rint(X / cs).astype(int), 0, h.shape[0] - 1)
    j = np.clip(np.rint((Y + extent[1] / 2) / cs).astype(int), 0, h.shape[1] - 1)
    heights = h[i, j].astype(np.float32)
    start = np.asarray(start, np.float32)
    hz = hazard[i, j] if hazard is not None else derive_hazard(heights, cfg.cell_size, cfg.hazard_drop)
    ok = (bool(passable) if passable is not None
          else derive_passable(hz, cfg.cell_size, cfg.width, start, goal, cfg.path_half_width))
    return Terrain(heights=heights, reflective=refl[i, j], hazard=hz, start=start, goal_x=goal,
                   family=f"file:{path.stem}", passable=ok,
                   params={"path": str(path), "hazard": "file" if hazard is not None else "derived",
                           "passable": "file" if passable is not None else "derived"})


def save_npz(path: str | Path, terrain: Terrain, cell_size: float, width: float) -> None:
    """Write a terrain in the user file format (the inverse of :func:`load_npz` on the simulator grid)."""
    np.savez(path, heights=terrain.heights, cell_size=np.float32(cell_size), reflective=terrain.reflective,
             hazard=terrain.hazard, passable=np.bool_(terrain.passable), start=terrain.start,
             goal_x=np.float32(terrain.goal_x))
