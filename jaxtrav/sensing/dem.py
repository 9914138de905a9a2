"""Laser scanning, the world-frame terrain memory, the robot-frame DEM, and the arm probe.

Frames. The DEM follows the robot's position and heading with pitch and roll removed (the thesis's
``stab_base_link``). Line l (1-based, 1..20) has its centre ``x_rel = dem_x0 + (l - 0.5) * cell`` ahead of
the body centre, column c (1..5) ``y_rel = (mid - c) * cell`` (column 1 on the robot's left). With the
defaults, lines 1..10 cover the robot and behind it, line 11 starts just ahead of the chassis, and the arm
reaches lines 11..15 (0.30..0.70 m ahead). DEM heights are relative to the robot's ground plane: world
height minus (body z - NOMINAL_CLEARANCE), so flat ground under a level robot reads 0.

Laser. Each front cell (lines front_first_line..20) is hit by ``points_per_cell`` rays from the scanner (on
the body, tilting with it). A ray returns a point unless it is out of range, lands on reflective ground,
or is occluded: the terrain rises above the ray somewhere between scanner and point. A cell's height is
the mean of its returned points (plus noise) and its count the number of points; no point -> NaN, count 0.

Memory. A world-aligned grid at the DEM resolution (cell k centred on x = k * cell) keeps, per cell, the latest mean height and count of
laser points, and whether an arm probe failed there. Cells seen or probed once stay known as the robot
moves; the DEM samples the memory at its cell centres.
"""
from __future__ import annotations

import dataclasses
import math

import jax
import jax.numpy as jnp

from jaxtrav.config import SensingConfig, TerrainConfig

NOMINAL_CLEARANCE = 0.11   # m: body-centre height above flat ground on the main tracks (-(track_z - roller radius))
DEM_X0 = -0.75             # m: rear edge of DEM line 1 relative to the body centre


@jax.tree_util.register_dataclass
@dataclasses.dataclass(frozen=True)
class Memory:
    """World-frame terrain memory, [mx, my] cells of ``dem_cell`` metres centred on x = i * cell,
    y = -width/2 + j * cell."""
    height: jax.Array    # float32, NaN where unknown (world metres)
    count: jax.Array     # int32 laser points (a probe counts 1)
    failed: jax.Array    # bool: a probe here found no floor within reach


def memory_shape(t: TerrainConfig, s: SensingConfig) -> tuple:
    return (int(round(t.length / s.dem_cell)) + 1, int(round(t.width / s.dem_cell)) + 1)


def empty_memory(t: TerrainConfig, s: SensingConfig) -> Memory:
    shape = memory_shape(t, s)
    return Memory(height=jnp.full(shape, jnp.nan, jnp.float32), count=jnp.zeros(shape, jnp.int32),
                  failed=jnp.zeros(shape, bool))


def terrain_height(heights: jax.Array, cell: float, width: float, x, y):
    """Bilinear ground height (m) of a terrain [nx, ny] at world (x, y); clamps at the borders."""
    nx, ny = heights.shape
    u = jnp.clip(x / cell, 0.0, nx - 1.000001)
    v = jnp.clip((y + width / 2) / cell, 0.0, ny - 1.000001)
    i, j = jnp.floor(u).astype(jnp.int32), jnp.floor(v).astype(jnp.int32)
    a, b = u - i, v - j
    h00, h10 = heights[i, j], heights[i + 1, j]
    h01, h11 = heights[i, j + 1], heights[i + 1, j + 1]
    return (1 - a) * (1 - b) * h00 + a * (1 - b) * h10 + (1 - a) * b * h01 + a * b * h11


def nearest_index(shape: tuple, cell: float, width: float, x, y):
    """(i, j) of the terrain cell [nx, ny] nearest to world (x, y); clamps at the borders."""
    nx, ny = shape
    i = jnp.clip(jnp.round(x / cell).astype(jnp.int32), 0, nx - 1)
    j = jnp.clip(jnp.round((y + width / 2) / cell).astype(jnp.int32), 0, ny - 1)
    return i, j


def nearest(mask: jax.Array, cell: float, width: float, x, y):
    i, j = nearest_index(mask.shape, cell, width, x, y)
    return mask[i, j]


def quat_to_rpy(q):
    """(w, x, y, z) -> roll, pitch, yaw (rad), ZYX convention. Pitch is positive nose-down."""
    w, x, y, z = q[0], q[1], q[2], q[3]
    roll = jnp.arctan2(2 * (w * x + y * z), 1 - 2 * (x * x + y * y))
    pitch = jnp.arcsin(jnp.clip(2 * (w * y - z * x), -1.0, 1.0))
    yaw = jnp.arctan2(2 * (w * z + x * y), 1 - 2 * (y * y + z * z))
    return roll, pitch, yaw


def quat_rotate(q, v):
    w, r = q[0], q[1:]
    return v + 2 * jnp.cross(r, jnp.cross(r, v) + w * v)


def dem_cell_centres(s: SensingConfig):
    """Robot-frame (x_rel, y_rel) of every DEM cell: two arrays [lines, cols] (m)."""
    lines = jnp.arange(s.dem_lines)
    cols = jnp.arange(s.dem_cols)
    xr = DEM_X0 + (lines + 0.5) * s.dem_cell
    yr = ((s.dem_cols - 1) / 2 - cols) * s.dem_cell
    return jnp.meshgrid(xr, yr, indexing="ij")


def to_world(body_xy, yaw, xr, yr):
    c, s = jnp.cos(yaw), jnp.sin(yaw)
    return body_xy[0] + c * xr - s * yr, body_xy[1] + s * xr + c * yr


def memory_index(t: TerrainConfig, s: SensingConfig, x, y):
    mx, my = memory_shape(t, s)
    # Cell k is centred on k * dem_cell, so a robot on y = 0 sees its DEM columns aligned with the memory.
    ix = jnp.round(x / s.dem_cell).astype(jnp.int32)
    iy = jnp.round((y + t.width / 2) / s.dem_cell).astype(jnp.int32)
    inside = (ix >= 0) & (ix < mx) & (iy >= 0) & (iy < my)
    return jnp.clip(ix, 0, mx - 1), jnp.clip(iy, 0, my - 1), inside


@jax.tree_util.register_dataclass
@dataclasses.dataclass(frozen=True)
class Laser:
    """One episode's laser, under domain randomisation (None in :func:`scan`: the config's, nothing lost)."""
    noise: jax.Array           # [] m: std of one return
    dropout: jax.Array         # [] probability that a point is lost (per point and scan)
    reflect_return: jax.Array  # [] probability that a reflective terrain cell returns (per cell, all episode)
    cells: jax.Array           # PRNG key of the episode's draw of which reflective cells return


def scan(t: TerrainConfig, s: SensingConfig, mem: Memory, heights, reflective, qpos, key,
         laser: Laser | None = None) -> Memory:
    """One laser scan from the robot's pose qpos [>=7]; returns the memory with the scan merged in.
    ``laser``: the episode's noise, dropout and partial reflectivity (None: ``s.height_noise``, no dropout,
    reflective ground never returns)."""
    pos, quat = qpos[:3], qpos[3:7]
    _, _, yaw = quat_to_rpy(quat)
    xr, yr = dem_cell_centres(s)
    first = s.front_first_line - 1
    xr, yr = xr[first:], yr[first:]                                   # [nf, cols]
    # Sub-cell sample pattern: a k x k grid inside each cell (k*k >= points_per_cell), first P used.
    k = math.ceil(math.sqrt(s.points_per_cell))
    offs = (jnp.arange(k) + 0.5) / k - 0.5
    ox, oy = jnp.meshgrid(offs, offs, indexing="ij")
    ox, oy = ox.reshape(-1)[: s.points_per_cell] * s.dem_cell, oy.reshape(-1)[: s.points_per_cell] * s.dem_cell
    px_r = xr[..., None] + ox                                          # [nf, cols, P]
    py_r = yr[..., None] + oy
    px, py = to_world(pos[:2], yaw, px_r, py_r)
    pz = terrain_height(heights, t.cell_size, t.width, px, py)
    scanner = pos + quat_rotate(quat, jnp.array([0.0, 0.0, s.scanner_height]))
    d = jnp.sqrt((px - scanner[0]) ** 2 + (py - scanner[1]) ** 2 + (pz - scanner[2]) ** 2)
    ts = jnp.arange(1, s.rays_per_point) / s.rays_per_point * 0.97     # exclude the end point itself
    rx = scanner[0] + ts[:, None, None, None] * (px - scanner[0])
    ry = scanner[1] + ts[:, None, None, None] * (py - scanner[1])
    rz = scanner[2] + ts[:, None, None, None] * (pz - scanner[2])
    occluded = jnp.any(terrain_height(heights, t.cell_size, t.width, rx, ry) > rz + 0.005, axis=0)
    refl = nearest(reflective, t.cell_size, t.width, px, py)
    ix, iy, inside = memory_index(t, s, px, py)
    noise = s.height_noise
    if laser is not None:
        # A reflective cell returns or not for the whole episode: one uniform per terrain cell, from the
        # episode's key and the cell's index; the dropout key is folded off the noise key, so the noise
        # itself is the nominal draw's.
        ci, cj = nearest_index(reflective.shape, t.cell_size, t.width, px, py)
        flat_cell = (ci * reflective.shape[1] + cj).reshape(-1)
        cell_u = jax.vmap(lambda c: jax.random.uniform(jax.random.fold_in(laser.cells, c)))(flat_cell)
        refl = refl & (cell_u.reshape(pz.shape) >= laser.reflect_return)
        lost = jax.random.uniform(jax.random.fold_in(key, 2), pz.shape) < laser.dropout
        noise = laser.noise
    ok = inside if s.oracle else (~occluded) & (~refl) & (d <= s.scanner_range) & inside
    if laser is not None and not s.oracle:
        ok = ok & ~lost
    z = pz + noise * jax.random.normal(key, pz.shape)
    shape = mem.height.shape
    flat = (ix * shape[1] + iy).reshape(-1)
    okf = ok.reshape(-1)
    hsum = jnp.zeros(shape[0] * shape[1]).at[flat].add(jnp.where(okf, z.reshape(-1), 0.0)).reshape(shape)
    cnt = jnp.zeros(shape[0] * shape[1], jnp.int32).at[flat].add(okf.astype(jnp.int32)).reshape(shape)
    seen = cnt > 0
    return Memory(height=jnp.where(seen, hsum / jnp.maximum(cnt, 1), mem.height),
                  count=jnp.where(seen, cnt, mem.count), failed=mem.failed & ~seen)


def remember_behind(t: TerrainConfig, s: SensingConfig, mem: Memory, heights, qpos, key, noise=None) -> Memory:
    """At reset: the robot drove here, so the ground under and behind it (lines 1..front_first-1) is in
    memory already (with laser noise: ``noise`` m, or ``s.height_noise``), as the thesis's octomap holds it."""
    _, _, yaw = quat_to_rpy(qpos[3:7])
    xr, yr = dem_cell_centres(s)
    back = s.front_first_line - 1
    x, y = to_world(qpos[:2], yaw, xr[:back], yr[:back])
    noise = s.height_noise if noise is None else noise
    z = terrain_height(heights, t.cell_size, t.width, x, y) + noise * jax.random.normal(key, x.shape)
    ix, iy, inside = memory_index(t, s, x, y)
    ix, iy = jnp.where(inside, ix, 0), jnp.where(inside, iy, 0)
    h = mem.height.at[ix, iy].set(jnp.where(inside, z, mem.height[ix, iy]))
    c = mem.count.at[ix, iy].set(jnp.where(inside, s.points_per_cell, mem.count[ix, iy]))
    return dataclasses.replace(mem, height=h, count=c)


def read_dem(t: TerrainConfig, s: SensingConfig, mem: Memory, qpos):
    """The DEM at pose qpos: heights [lines, cols] (relative, NaN unknown), counts [lines, cols] (int32) and
    probe-failed flags [lines, cols] (bool)."""
    _, _, yaw = quat_to_rpy(qpos[3:7])
    xr, yr = dem_cell_centres(s)
    x, y = to_world(qpos[:2], yaw, xr, yr)
    ix, iy, inside = memory_index(t, s, x, y)
    ground = qpos[2] - NOMINAL_CLEARANCE
    h = jnp.where(inside & (mem.count[ix, iy] > 0), mem.height[ix, iy] - ground, jnp.nan)
    return h, jnp.where(inside, mem.count[ix, iy], 0), inside & mem.failed[ix, iy]


def true_dem(t: TerrainConfig, s: SensingConfig, heights, qpos):
    """Privileged: the true relative heights [lines, cols] at the DEM cell centres."""
    _, _, yaw = quat_to_rpy(qpos[3:7])
    xr, yr = dem_cell_centres(s)
    x, y = to_world(qpos[:2], yaw, xr, yr)
    return terrain_height(heights, t.cell_size, t.width, x, y) - (qpos[2] - NOMINAL_CLEARANCE)


def probe_cell_index(s: SensingConfig, k):
    """Probe action k (0-based over the arm's cells, line-major) -> (line, col), 0-based DEM indices."""
    return s.arm_first_line - 1 + k // s.dem_cols, k % s.dem_cols


def stick_floor(s: SensingConfig, body_z, clearance):
    """[...] m: the deepest floor the stick finds from a body centre at height body_z [...] (m) standing
    ``clearance`` [...] m above the robot's lowest contact: ``arm_depth`` below that contact."""
    return body_z - clearance - s.arm_depth


def probe(t: TerrainConfig, s: SensingConfig, mem: Memory, heights, qpos, k, key, *, clearance,
          noise=None) -> tuple[Memory, jax.Array]:
    """Touch arm cell k with the stick. Returns (memory, success). The stick returns the true height plus
    noise (std ``noise`` m, or ``s.probe_noise``); where the floor lies more than ``arm_depth`` below the
    ground the robot stands on it finds nothing, and the cell stays unknown, flagged ``failed``.
    ``clearance`` [] (m): the body centre's height above the robot's lowest contact
    (:meth:`jaxtrav.robot.mjcf.RobotLayout.clearance`), so that the reach is the same on the tracks as on
    flippers pushed down (U), which raise the body about 0.135 m."""
    line, col = probe_cell_index(s, k)
    _, _, yaw = quat_to_rpy(qpos[3:7])
    xr, yr = dem_cell_centres(s)
    x, y = to_world(qpos[:2], yaw, xr[line, col], yr[line, col])
    z = terrain_height(heights, t.cell_size, t.width, x, y)
    ix, iy, inside = memory_index(t, s, x, y)
    reached = inside & (z >= stick_floor(s, qpos[2], clearance))
    zn = z + (s.probe_noise if noise is None else noise) * jax.random.normal(key)
    mem = Memory(height=mem.height.at[ix, iy].set(jnp.where(reached, zn, mem.height[ix, iy])),
                 count=mem.count.at[ix, iy].set(jnp.where(reached, 1, mem.count[ix, iy])),
                 failed=mem.failed.at[ix, iy].set(jnp.where(inside, ~reached, mem.failed[ix, iy])))
    return mem, reached
