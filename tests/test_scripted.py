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
