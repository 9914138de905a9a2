"""The scripted prober's rule on hand-made observations."""
import jax.numpy as jnp
import numpy as np

from jaxtrav.sensing.observation import ObsSpec
from jaxtrav.baseline.scripted import DRIVE, scripted_policy
from jaxtrav.config import SensingConfig, TerrainConfig
from jaxtrav.env.traverse import FIRST_PROBE, STOP

S = SensingConfig()
LAY = ObsSpec.of(S)
N_OBS = LAY.n_obs


def _obs(unknown=(), failed=(), heights=None):
    """Every DEM cell known at height 0, but the arm cells ``unknown`` (arm indices, line-major) and the
    ``failed`` ones; ``heights``: {arm index: m}."""
    o = np.zeros(N_OBS, np.float32)
    o[LAY.n_dem:2 * LAY.n_dem] = 1.0
    for k in unknown:
        o[LAY.n_dem + LAY.arm_first + k] = 0.0
    for k in failed:
        o[LAY.n_dem + LAY.arm_first + k] = 0.0
        o[2 * LAY.n_dem + k] = 1.0
    for k, h in (heights or {}).items():
        o[LAY.arm_first + k] = h
    return o


def test_probes_the_centre_then_stops_at_a_failed_probe_or_a_drop_else_drives():
    pol = scripted_policy(S, TerrainConfig().hazard_drop)
    c, cols = S.dem_cols // 2, S.dem_cols
    obs = jnp.asarray(np.stack([
        _obs(unknown=(c, cols + c)),                      # nothing known ahead on the centre line: probe
        _obs(unknown=(cols + c,)),                        # the first line's centre known: no probe
        _obs(unknown=(c, cols + c, 0), failed=(1,)),      # a failed probe, the centre still unknown: probe first
        _obs(failed=(1,)),                                # a failed probe: STOP
        _obs(heights={7: -0.6}),                          # a visible drop of 0.6 m: STOP
        _obs(heights={7: -0.3}),                          # a step down: drive
    ]))
    np.testing.assert_array_equal(np.asarray(pol(obs, None, None)),
                                  [FIRST_PROBE + c, DRIVE, FIRST_PROBE + c, STOP, STOP, DRIVE])


def test_column_prober_probes_its_columns_nearest_line_first_and_stops_at_a_hazard():
    from jaxtrav.baseline.scripted import column_prober, columns_mask, probe_order
    pol = column_prober(S, TerrainConfig().hazard_drop)
    c, cols = S.dem_cols // 2, S.dem_cols
    order = np.asarray(probe_order(S))
    assert sorted(order.tolist()) == list(range(LAY.n_arm)) and order[0] == c       # every cell once, centre first
    every, tracks = columns_mask(S, range(cols)), columns_mask(S, (c - 1, c + 1))
    obs = jnp.asarray(np.stack([
        _obs(unknown=(3 * cols, cols + 4)),               # the nearest unknown line first
        _obs(unknown=(cols + c, cols + c - 1)),           # within a line: the centre first
        _obs(unknown=(4 * cols + 4,)),                    # the farthest line's edge cell: still probed
        _obs(unknown=(cols,), failed=(2 * cols,)),        # a failed probe: STOP, whatever is unknown
        _obs(heights={7: -0.6}),                          # a visible drop: STOP
        _obs(heights={7: -0.3}),                          # nothing unknown, a step down: drive
    ]))
    np.testing.assert_array_equal(np.asarray(pol(every, obs, None, None)),
                                  [FIRST_PROBE + cols + 4, FIRST_PROBE + cols + c, FIRST_PROBE + 4 * cols + 4,
                                   STOP, STOP, DRIVE])
    # over the track columns only, an unknown cell of another column does not hold it
    np.testing.assert_array_equal(np.asarray(pol(tracks, obs, None, None)),
                                  [DRIVE, FIRST_PROBE + cols + c - 1, DRIVE, STOP, STOP, DRIVE])


def test_probing_every_column_never_drives_while_an_arm_cell_is_unknown():
    from jaxtrav.baseline.scripted import column_prober, columns_mask
    pol = column_prober(S, TerrainConfig().hazard_drop)
    rng = np.random.default_rng(0)
    obs = []
    for _ in range(256):
        cells = np.flatnonzero(rng.random(LAY.n_arm) < 0.03)
        failed = tuple(k for k in cells if rng.random() < 0.2)
        obs.append(_obs(unknown=tuple(k for k in cells if k not in failed), failed=failed,
                        heights={int(rng.integers(LAY.n_arm)): -float(rng.uniform(0, 0.5))}))
    obs = jnp.asarray(np.stack(obs))
    act = np.asarray(pol(columns_mask(S, range(S.dem_cols)), obs, None, None))
    any_unknown = ~np.asarray(LAY.known_arm(obs)).all(axis=-1)
    assert any_unknown.sum() > 80 and (act == DRIVE).sum() > 80
    assert not np.any((act < STOP) & any_unknown)                     # no drive while a cell is unknown
    probed = act >= FIRST_PROBE
    assert np.all(np.asarray(LAY.probe_mask(obs))[probed, act[probed] - FIRST_PROBE])   # only probeable cells


def test_columns_mask_names_bad_columns():
    from jaxtrav.baseline.scripted import columns_mask
    import pytest
    with pytest.raises(ValueError, match="0-based DEM columns"):
        columns_mask(S, (S.dem_cols,))
    with pytest.raises(ValueError, match="0-based DEM columns"):
        columns_mask(S, ())


def test_blind_ahead_and_the_shield_turn_a_blind_drive_into_a_probe_of_the_nearest_track_cell():
    """Blind: both of a track column's nearest two arm cells unknown; a failed or known one is not blind. The
    shielded prober and the agents' shield probe the nearer; a drive elsewhere, probes and STOP pass."""
    from jaxtrav.agents.qat import shield_drives
    from jaxtrav.baseline.scripted import shielded_prober
    cols = S.dem_cols
    left, right = LAY.track_columns
    assert (left, right) == (S.dem_cols // 2 - 1, S.dem_cols // 2 + 1)
    obs = jnp.asarray(np.stack([
        _obs(unknown=(right, cols + right)),                       # right track blind: probe its nearest cell
        _obs(unknown=(cols + left, 2 * cols + left, 3 * cols)),    # line 1 of the left column known: not blind
        _obs(unknown=(left, cols + left, right, cols + right)),    # both blind: the left column first
        _obs(unknown=(right,), failed=(cols + right,)),            # one failed: a hazard, not blind
        _obs(unknown=(S.dem_cols // 2, cols + S.dem_cols // 2)),   # the centre column is no track's
    ]))
    blind, cell = LAY.blind_ahead(obs)
    np.testing.assert_array_equal(np.asarray(blind), [True, False, True, False, False])
    np.testing.assert_array_equal(np.asarray(cell)[[0, 2]], [right, left])
    act = jnp.asarray([DRIVE, 2, DRIVE, STOP, FIRST_PROBE + 7])
    np.testing.assert_array_equal(np.asarray(shield_drives(act, blind, cell)),
                                  [FIRST_PROBE + right, 2, FIRST_PROBE + left, STOP, FIRST_PROBE + 7])
    pol = shielded_prober(S, TerrainConfig().hazard_drop)
    np.testing.assert_array_equal(np.asarray(pol(obs, None, None)),
                                  [FIRST_PROBE + right, DRIVE, FIRST_PROBE + left, STOP, DRIVE])
    import pytest
    with pytest.raises(ValueError, match="track shield: columns"):
        LAY.blind_ahead(obs, lines=S.arm_last_line - S.arm_first_line + 2)


def test_hand_written_is_each_prober_in_one_compiled_function():
    """eval.py and the probe-budget study run every prober through one ParamPolicyFn: each kind acts as the
    prober on its own; bad params are refused by name."""
    import pytest
    from jaxtrav.baseline.scripted import (COLUMNS, PAIRS, SCRIPTED, column_prober, columns_mask, hand_written,
                                           prober_params, shielded_prober)
    drop = TerrainConfig().hazard_drop
    rng = np.random.default_rng(1)
    obs = jnp.asarray(np.stack([_obs(unknown=tuple(np.flatnonzero(rng.random(LAY.n_arm) < 0.3)))
                                for _ in range(64)]))
    pol = hand_written(S, drop)
    want = {SCRIPTED: scripted_policy(S, drop)(obs, None, None), PAIRS: shielded_prober(S, drop)(obs, None, None),
            COLUMNS: column_prober(S, drop)(columns_mask(S, (0, 4)), obs, None, None)}
    for kind, w in want.items():
        got = pol(prober_params(S, kind, (0, 4) if kind == COLUMNS else None), obs, None, None)
        np.testing.assert_array_equal(np.asarray(got), np.asarray(w))
    assert len({tuple(np.asarray(w).tolist()) for w in want.values()}) == 3          # three different rules
    with pytest.raises(ValueError, match="prober kind"):
        prober_params(S, 7)
    with pytest.raises(ValueError, match="columns"):
        prober_params(S, PAIRS, (1,))
