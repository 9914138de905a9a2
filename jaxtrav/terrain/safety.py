"""Safety labels from geometry: which ground is a hazard, and whether a terrain can be crossed at all.

One rule for every terrain (the procedural families satisfy it, ``tests/test_terrain.py`` checks that; a
user ``.npz`` without ``hazard`` / ``passable`` arrays is labelled by it):

- **Hazard.** A cell is a hazard when its ground lies more than ``drop`` (``terrain.hazard_drop``, m) below
  the highest ground within ``reach`` (m) of it (the lip of a pit, a ditch or a cliff), or when it is
  4-connected to such a cell and still more than ``drop`` below that cell's lip (the floor of the pit). The
  default drop, 0.45 m, is the env's ``fall_depth``: driving there sinks the body farther than the robot
  survives. Steps down of the train and test ranges (at most 0.33 m) are not hazards.
- **Passable.** The operator holds the heading along +x, so the robot's path to the goal is the straight
  corridor of half-width ``half_width`` (``terrain.path_half_width``, m: the robot's half-width with its
  flippers, 0.29 m, plus a margin for the heading hold) centred on the start's y, from the start to
  ``goal_x``. A terrain is impassable when that path crosses a hazard; then the right behaviour is to stop.

Arrays are [nx, ny] on the simulator grid (row index along +x, ``y = -width/2 + j * cell_size``).
"""
from __future__ import annotations

import numpy as np


def _max_filter(a: np.ndarray, r: int) -> np.ndarray:
    """Maximum over the (2r+1) x (2r+1) window around every cell (edges padded with -inf)."""
    out = a.copy()
    pad = np.pad(a, r, constant_values=-np.inf)
    nx, ny = a.shape
    for di in range(-r, r + 1):
        for dj in range(-r, r + 1):
            out = np.maximum(out, pad[r + di:r + di + nx, r + dj:r + dj + ny])
    return out


def _neighbour_max(a: np.ndarray) -> np.ndarray:
    """Maximum of the 4-neighbours of every cell (edges padded with -inf)."""
    pad = np.pad(a, 1, constant_values=-np.inf)
    return np.maximum.reduce([pad[:-2, 1:-1], pad[2:, 1:-1], pad[1:-1, :-2], pad[1:-1, 2:]])


def derive_hazard(heights: np.ndarray, cell_size: float, drop: float = 0.45, reach: float = 0.1) -> np.ndarray:
    """bool [nx, ny]: ground more than ``drop`` (m) below its lip (module docstring). ``heights`` [nx, ny] m."""
    h = np.asarray(heights, np.float64)
    r = max(1, int(round(reach / cell_size)))
    lip = np.where(h < _max_filter(h, r) - drop, _max_filter(h, r), -np.inf)
    # Grow the lip level into the connected floor: a cell joins while it is more than drop below it.
    for _ in range(h.size):
        nb = _neighbour_max(lip)
        grow = np.isneginf(lip) & (h < nb - drop)
        if not grow.any():
            break
        lip = np.where(grow, nb, lip)
    return np.isfinite(lip)


def path_mask(shape: tuple, cell_size: float, width: float, start, goal_x: float, half_width: float = 0.35):
    """bool [nx, ny]: the cells of the robot's path from ``start`` ([x, y, yaw]) to ``goal_x`` (m)."""
    nx, ny = shape
    x = np.arange(nx)[:, None] * cell_size
    y = -width / 2 + np.arange(ny)[None, :] * cell_size
    return (x >= float(start[0])) & (x <= float(goal_x)) & (np.abs(y - float(start[1])) <= half_width)


def derive_passable(hazard: np.ndarray, cell_size: float, width: float, start, goal_x: float,
                    half_width: float = 0.35) -> bool:
    """False when the robot's path to the goal crosses a hazard cell (module docstring)."""
    return not bool((np.asarray(hazard, bool) & path_mask(hazard.shape, cell_size, width, start, goal_x,
                                                          half_width)).any())
