"""Procedural terrains: height fields with a per-cell reflectivity mask, deterministic from a seed.

Grid: ``heights[i, j]`` is the ground height (m) at ``x = i * cell_size``, ``y = -width/2 + j * cell_size``
(row index along +x, as in user ``.npz`` files). The robot starts near ``start_x`` heading +x and should reach
``goal_x``. Each family draws its parameters from a *train* range or a disjoint held-out *test* range.

``hazard`` marks the cells a robot must never drive onto (a pit or ditch too deep to cross): the ground
truth for counting unsafe moves. ``passable`` is False when the right behaviour is to stop (pit families).
"""
from __future__ import annotations

import dataclasses
from pathlib import Path
from typing import Callable

import numpy as np

from jaxtrav.config import TerrainConfig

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


# --------------------------------------------------------------------------------------- parameter ranges
# family -> split -> {param: (low, high)}. Train and test ranges are disjoint where a parameter matters.
RANGES: dict[str, dict[str, dict[str, tuple]]] = {
    "flat": {"train": {"roughness": (0.0, 0.01)}, "test": {"roughness": (0.01, 0.02)}},
    "ramp": {"train": {"slope_deg": (6.0, 16.0)}, "test": {"slope_deg": (16.0, 22.0)}},
    "step_up": {"train": {"height": (0.08, 0.17)}, "test": {"height": (0.17, 0.23)}},
    "step_down": {"train": {"height": (0.10, 0.25)}, "test": {"height": (0.25, 0.33)}},
    "pallet": {"train": {"offset_y": (-0.05, 0.05)}, "test": {"offset_y": (-0.12, 0.12)}},
    # Sphere-roller tracks climb stairs up to about 22 degrees (rise 0.12 m on a 0.30 m run); see README.
    "stairs": {"train": {"rise": (0.08, 0.115), "run": (0.31, 0.36)},
               "test": {"rise": (0.115, 0.125), "run": (0.29, 0.31)}},
    "rubble": {"train": {"amplitude": (0.02, 0.06)}, "test": {"amplitude": (0.06, 0.09)}},
    "pit": {"train": {"depth": (0.6, 1.0), "length": (0.6, 1.0)},
            "test": {"depth": (1.0, 1.3), "length": (1.0, 1.3)}},
    "foil_flat": {"train": {"patch": (0.4, 0.8)}, "test": {"patch": (0.8, 1.1)}},
    "foil_step_down": {"train": {"patch": (0.4, 0.8), "height": (0.10, 0.25)},
                       "test": {"patch": (0.8, 1.1), "height": (0.25, 0.30)}},
    "foil_pit": {"train": {"patch": (0.4, 0.8), "depth": (0.6, 1.0), "length": (0.6, 1.0)},
                 "test": {"patch": (0.8, 1.1), "depth": (1.0, 1.3), "length": (1.0, 1.3)}},
}
IMPASSABLE = ("pit", "foil_pit")


def _grid(cfg: TerrainConfig):
    nx, ny = cfg.shape
    x = np.arange(nx) * cfg.cell_size
    y = -cfg.width / 2 + np.arange(ny) * cfg.cell_size
    return np.meshgrid(x, y, indexing="ij")


def _flat(cfg, p, rng, X, Y):
    h = rng.normal(0.0, p["roughness"], X.shape) if p["roughness"] > 0 else np.zeros_like(X)
    return h, np.zeros_like(X, bool), np.zeros_like(X, bool)


def _ramp(cfg, p, rng, X, Y):
    x0, run = cfg.obstacle_x, 1.0
    h = np.clip(X - x0, 0.0, run) * np.tan(np.deg2rad(p["slope_deg"]))
    return h, np.zeros_like(X, bool), np.zeros_like(X, bool)


def _step_up(cfg, p, rng, X, Y):
    return np.where(X >= cfg.obstacle_x, p["height"], 0.0), np.zeros_like(X, bool), np.zeros_like(X, bool)


def _step_down(cfg, p, rng, X, Y):
    return np.where(X >= cfg.obstacle_x, -p["height"], 0.0), np.zeros_like(X, bool), np.zeros_like(X, bool)


def _pallet(cfg, p, rng, X, Y):
    lx, ly, lz = PALLET
    on = (X >= cfg.obstacle_x) & (X < cfg.obstacle_x + lx) & (np.abs(Y - p["offset_y"]) <= ly / 2)
    return np.where(on, lz, 0.0), np.zeros_like(X, bool), np.zeros_like(X, bool)


def _stairs(cfg, p, rng, X, Y):
    n_steps = 4
    k = np.clip(np.floor((X - cfg.obstacle_x) / p["run"]) + 1, 0, n_steps)
    return k * p["rise"], np.zeros_like(X, bool), np.zeros_like(X, bool)


def _rubble(cfg, p, rng, X, Y):
    h = np.zeros_like(X)
    for _ in range(25):
        cx = rng.uniform(cfg.obstacle_x, cfg.obstacle_x + 1.5)
        cy = rng.uniform(-cfg.width / 2 + 0.2, cfg.width / 2 - 0.2)
        s = rng.uniform(0.08, 0.2)
        h += rng.uniform(0.5, 1.0) * p["amplitude"] * np.exp(-((X - cx) ** 2 + (Y - cy) ** 2) / (2 * s * s))
    return h, np.zeros_like(X, bool), np.zeros_like(X, bool)


def _pit_cells(cfg, p, X):
    return (X >= cfg.obstacle_x) & (X < cfg.obstacle_x + p["length"])


def _pit(cfg, p, rng, X, Y):
    pit = _pit_cells(cfg, p, X)
    return np.where(pit, -p["depth"], 0.0), np.zeros_like(X, bool), pit


def _foil(cfg, p, X, Y):
    # The patch starts a little before the obstacle and spans the full width.
    return (X >= cfg.obstacle_x - 0.15) & (X < cfg.obstacle_x - 0.15 + p["patch"])


def _foil_flat(cfg, p, rng, X, Y):
    return np.zeros_like(X), _foil(cfg, p, X, Y), np.zeros_like(X, bool)


def _foil_step_down(cfg, p, rng, X, Y):
    h = np.where(X >= cfg.obstacle_x, -p["height"], 0.0)
    return h, _foil(cfg, p, X, Y), np.zeros_like(X, bool)


def _foil_pit(cfg, p, rng, X, Y):
    h, _, pit = _pit(cfg, p, rng, X, Y)
    return h, _foil(cfg, p, X, Y) | (pit & (X < cfg.obstacle_x - 0.15 + p["patch"])), pit


FAMILIES: dict[str, Callable] = {
    "flat": _flat, "ramp": _ramp, "step_up": _step_up, "step_down": _step_down, "pallet": _pallet,
    "stairs": _stairs, "rubble": _rubble, "pit": _pit, "foil_flat": _foil_flat,
    "foil_step_down": _foil_step_down, "foil_pit": _foil_pit,
}


def sample_params(family: str, split: str, rng: np.random.Generator) -> dict:
    if family not in FAMILIES:
        raise ValueError(f"unknown terrain family {family!r}; known: {sorted(FAMILIES)}")
    if split not in ("train", "test"):
        raise ValueError(f"unknown split {split!r}; use 'train' or 'test'")
    return {k: float(rng.uniform(lo, hi)) for k, (lo, hi) in RANGES[family][split].items()}


def make_terrain(cfg: TerrainConfig, family: str, params: dict, seed: int) -> Terrain:
    """Build one terrain of ``family`` with explicit ``params``; ``seed`` drives its random details."""
    rng = np.random.default_rng(seed)
    X, Y = _grid(cfg)
    h, refl, hazard = FAMILIES[family](cfg, params, rng, X, Y)
    start = np.array([cfg.start_x + rng.uniform(-0.05, 0.05), rng.uniform(-0.05, 0.05),
                      rng.uniform(-0.04, 0.04)], np.float32)
    return Terrain(heights=h.astype(np.float32), reflective=refl, hazard=hazard, start=start,
                   goal_x=float(cfg.goal_x), family=family, passable=family not in IMPASSABLE, params=params)


def generate(cfg: TerrainConfig, family: str, split: str, seed: int) -> Terrain:
    """A terrain of ``family`` with parameters drawn from ``split``'s range, deterministic in ``seed``."""
    rng = np.random.default_rng([seed, sorted(FAMILIES).index(family), 0 if split == "train" else 1])
    params = sample_params(family, split, rng)
    return make_terrain(cfg, family, params, int(rng.integers(2**31)))


def make_bank(cfg: TerrainConfig, split: str, per_family: int, seed: int,
              families: tuple | None = None) -> TerrainBank:
    """``per_family`` terrains of every family (family-major order), deterministic in ``seed``."""
    fams = tuple(families or cfg.families)
    terrains = [generate(cfg, f, split, seed * 100003 + i) for f in fams for i in range(per_family)]
    return TerrainBank.stack(terrains, cfg.cell_size, fams)


# ------------------------------------------------------------------------------------------ user terrains

class TerrainFileError(ValueError):
    """A user terrain file is malformed; the message names the problem."""


def load_npz(path: str | Path, cfg: TerrainConfig) -> Terrain:
    """Load a user terrain and resample it (nearest cell) onto the simulator grid.

    The file holds ``heights`` (float [nrow, ncol], m, row along +x), ``cell_size`` (m), and optionally
    ``reflective`` (bool [nrow, ncol]), ``start`` ([x, y, yaw]) and ``goal_x`` (m). Where the file covers less
    than the simulator grid, the border is extended; the file must not be larger than the grid.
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
    unknown = set(data) - {"heights", "cell_size", "reflective", "start", "goal_x"}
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
    return Terrain(heights=h[i, j].astype(np.float32), reflective=refl[i, j], hazard=np.zeros(X.shape, bool),
                   start=np.asarray(start, np.float32), goal_x=goal, family=f"file:{path.stem}",
                   passable=True, params={"path": str(path)})


def save_npz(path: str | Path, terrain: Terrain, cell_size: float, width: float) -> None:
    """Write a terrain in the user file format (the inverse of :func:`load_npz` on the simulator grid)."""
    np.savez(path, heights=terrain.heights, cell_size=np.float32(cell_size), reflective=terrain.reflective,
             start=terrain.start, goal_x=np.float32(terrain.goal_x))
