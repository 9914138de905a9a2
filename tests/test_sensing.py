"""Laser DEM, terrain memory and the arm probe on hand-made terrains."""

import jax
import jax.numpy as jnp
import numpy as np

from jaxtrav.config import SensingConfig, TerrainConfig
from jaxtrav.sensing import dem as D
from jaxtrav.terrain import make_terrain

T, S = TerrainConfig(), SensingConfig()
KEY = jax.random.PRNGKey(0)


def pose(x, y=0.0, yaw=0.0, ground=0.0):
    q = np.zeros(7, np.float32)
    q[:3] = [x, y, ground + D.NOMINAL_CLEARANCE]
    q[3:7] = [np.cos(yaw / 2), 0, 0, np.sin(yaw / 2)]
    return jnp.asarray(q)


def scan_at(terrain, q, mem=None):
    mem = mem if mem is not None else D.empty_memory(T, S)
    mem = D.scan(T, S, mem, jnp.asarray(terrain.heights), jnp.asarray(terrain.reflective), q, KEY)
    return mem, D.read_dem(T, S, mem, q)


def front(a):
    return np.asarray(a)[S.front_first_line - 1:]


def test_flat_ground_is_seen_at_zero_height():
    t = make_terrain(T, "flat", {"roughness": 0.0}, 0)
    _, (h, n, failed) = scan_at(t, pose(1.0))
    assert np.all(front(n) > 0) and np.all(np.abs(front(h)) < 0.03)
    # Nothing scanned under or behind yet (the last line before the front may share a world-memory cell
    # with line 11's points, since the memory grid is world-aligned and the DEM follows the robot).
    assert np.all(np.isnan(np.asarray(h)[: S.front_first_line - 2]))
    assert not np.asarray(failed).any()


def test_step_up_heights_in_the_right_lines():
    t = make_terrain(T, "step_up", {"height": 0.15}, 0)
    q = pose(T.obstacle_x - 0.6)          # the step edge is 0.6 m ahead: between lines 13 and 14
    _, (h, n, _) = scan_at(t, q)
    lines = np.nanmean(np.asarray(h), axis=1)
    x_rel = D.DEM_X0 + (np.arange(S.dem_lines) + 0.5) * S.dem_cell
    # (the cell at the edge mixes both heights: the height field ramps over one 0.05 m cell)
    assert np.all(np.abs(lines[(x_rel < 0.45) & (x_rel > 0.25)]) < 0.03)
    assert np.all(np.abs(lines[(x_rel > 0.7) & (x_rel < 1.2)] - 0.15) < 0.03)


def test_reflective_cells_are_nan_with_zero_count():
    t = make_terrain(T, "foil_flat", {"patch": 0.6}, 0)
    q = pose(T.obstacle_x - 0.6)
    _, (h, n, _) = scan_at(t, q)
    assert np.isnan(front(h)).any()
    assert np.all(front(n)[np.isnan(front(h))] == 0)


def test_oracle_sensing_sees_the_true_ground_under_foil_and_in_shadow():
    """sensing.oracle (the oracle upper bound): reflective and occluded cells return their true height."""
    import dataclasses
    oracle = dataclasses.replace(S, oracle=True)
    for t, q in ((make_terrain(T, "foil_pit", {"patch": 0.6, "depth": 0.8, "length": 0.8}, 0), pose(T.obstacle_x - 0.6)),
                 (make_terrain(T, "step_down", {"height": 0.3}, 0), pose(T.obstacle_x - 0.8))):
        mem = D.scan(T, oracle, D.empty_memory(T, oracle), jnp.asarray(t.heights), jnp.asarray(t.reflective), q, KEY)
        h, n, _ = D.read_dem(T, oracle, mem, q)
        assert not np.isnan(front(h)).any() and np.all(front(n) > 0)
        _, (h_laser, _, _) = scan_at(t, q)
        assert np.isnan(front(h_laser)).any()            # the same pose with the real laser has unknown cells
    assert np.nanmin(front(h)) < -0.25                    # the lower ground behind the step, seen


def test_ground_behind_a_step_down_is_occluded():
    t = make_terrain(T, "step_down", {"height": 0.3}, 0)
    _, (h, _, _) = scan_at(t, pose(T.obstacle_x - 0.8))
    x_rel = D.DEM_X0 + (np.arange(S.dem_lines) + 0.5) * S.dem_cell
    # The scanner is 0.57 m above the ground, 0.8 m before the edge: the ray grazing the edge drops 0.3 m
    # in 0.42 m, so the lower ground from about 0.8 to 1.05 m ahead is in the edge's shadow.
    just_past = (x_rel > 0.75) & (x_rel < 1.05)
    assert np.isnan(np.asarray(h)[just_past]).all()


def test_memory_keeps_cells_seen_earlier():
    t = make_terrain(T, "foil_flat", {"patch": 0.6}, 0)
    q1 = pose(1.0)
    mem, _ = scan_at(t, q1)
    q2 = pose(1.5)                                    # 0.5 m on: the first scan's cells are now under the robot
    h2, n2, _ = D.read_dem(T, S, mem, q2)
    lines_back = np.asarray(n2)[S.front_first_line - 6:S.front_first_line - 1]
    assert np.all(lines_back > 0)


def test_remember_behind_fills_lines_under_the_robot():
    t = make_terrain(T, "flat", {"roughness": 0.0}, 0)
    q = pose(1.0)
    mem = D.remember_behind(T, S, D.empty_memory(T, S), jnp.asarray(t.heights), q, KEY)
    _, n, _ = D.read_dem(T, S, mem, q)
    assert np.all(np.asarray(n)[: S.front_first_line - 1] > 0)


def test_probe_returns_true_height_within_noise_and_persists():
    t = make_terrain(T, "foil_step_down", {"patch": 0.8, "height": 0.2}, 0)
    q = pose(T.obstacle_x - 0.55)
    mem, (h, _, _) = scan_at(t, q)
    k = 4 * S.dem_cols + 2                            # line 15, middle column: past the edge, 0.2 m down
    line, col = D.probe_cell_index(S, k)
    assert np.isnan(np.asarray(h)[line, col])
    mem, ok = D.probe(T, S, mem, jnp.asarray(t.heights), q, k, KEY, clearance=D.NOMINAL_CLEARANCE)
    assert bool(ok)
    h, n, failed = D.read_dem(T, S, mem, q)
    assert abs(float(h[line, col]) - (-0.2)) < 4 * S.probe_noise and int(n[line, col]) == 1
    assert not bool(failed[line, col])


def test_probe_fails_over_a_pit_deeper_than_the_arm():
    t = make_terrain(T, "foil_pit", {"patch": 0.8, "depth": 0.8, "length": 0.8}, 0)
    q = pose(T.obstacle_x - 0.55)
    mem, _ = scan_at(t, q)
    k = 4 * S.dem_cols + 2
    mem, ok = D.probe(T, S, mem, jnp.asarray(t.heights), q, k, KEY, clearance=D.NOMINAL_CLEARANCE)
    line, col = D.probe_cell_index(S, k)
    h, n, failed = D.read_dem(T, S, mem, q)
    assert not bool(ok) and np.isnan(float(h[line, col])) and bool(failed[line, col])


def test_the_stick_reaches_as_deep_from_flippers_pushed_down_as_from_the_tracks():
    """The reach is measured from the robot's lowest contact: in U the flippers hold the body 0.14 m higher,
    and a hidden 0.3 m step down (which U descends) is still found; a pit deeper than the reach is not."""
    k = 4 * S.dem_cols + 2
    line, col = D.probe_cell_index(S, k)
    raised = 0.14
    for family, params, found in (("foil_step_down", {"patch": 0.8, "height": 0.3}, True),
                                  ("foil_pit", {"patch": 0.8, "depth": 0.8, "length": 0.8}, False)):
        t = make_terrain(T, family, params, 0)
        low = pose(T.obstacle_x - 0.55)
        high = low.at[2].add(raised)
        for q, clearance in ((low, D.NOMINAL_CLEARANCE), (high, D.NOMINAL_CLEARANCE + raised)):
            mem, _ = scan_at(t, q)
            mem, ok = D.probe(T, S, mem, jnp.asarray(t.heights), q, k, KEY, clearance=clearance)
            h, _, failed = D.read_dem(T, S, mem, q)
            assert bool(ok) == found and bool(failed[line, col]) != found, (family, clearance)
            if found:   # the DEM's heights stay relative to the body: 0.14 m lower seen from the raised body
                want = -0.3 - (clearance - D.NOMINAL_CLEARANCE)
                assert abs(float(h[line, col]) - want) < 4 * S.probe_noise
    # Measured from the raised body as if it stood on its tracks, the stick would miss the step's floor.
    t = make_terrain(T, "foil_step_down", {"patch": 0.8, "height": 0.3}, 0)
    high = pose(T.obstacle_x - 0.55).at[2].add(raised)
    mem, _ = scan_at(t, high)
    _, ok = D.probe(T, S, mem, jnp.asarray(t.heights), high, k, KEY, clearance=D.NOMINAL_CLEARANCE)
    assert not bool(ok)


def test_dem_follows_heading():
    t = make_terrain(T, "step_up", {"height": 0.15}, 0)
    # Turned 90 degrees left, the step (across x) is no longer ahead: the DEM front is flat.
    _, (h, _, _) = scan_at(t, pose(T.obstacle_x - 0.6, yaw=np.pi / 2))
    assert np.nanmax(np.abs(front(h))) < 0.03
