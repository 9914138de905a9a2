"""F and F_H Model 4 against hand-computed values (MATLAB NaN semantics)."""
import jax.numpy as jnp
import numpy as np

from jaxtrav.sensing.features import FH_NAMES, build_f, model4, nanmean, nanstd

nan = np.nan


def make_f(dem, pitch=0.1, roll=-0.2):
    return np.asarray(build_f(jnp.asarray(dem, jnp.float32), jnp.ones((20, 5)), jnp.float32(pitch), 0.3, 0.3,
                              jnp.zeros(6), jnp.float32(roll)))


def fh(dem, **kw):
    return dict(zip(FH_NAMES, np.asarray(model4(jnp.asarray(make_f(dem, **kw))))))


def test_f_layout():
    dem = np.arange(100, dtype=np.float32).reshape(20, 5)
    f = make_f(dem, pitch=0.1, roll=-0.2)
    assert f.shape == (210,)
    assert f[0] == 0 and f[5] == 5          # line-major: line 2 starts at F(6)
    assert np.isclose(f[100], 0.1) and np.isclose(f[109], -0.2)
    assert np.all(f[110:] == 1)


def test_matlab_nan_helpers():
    assert np.isnan(nanmean(jnp.array([nan, nan])))
    assert np.isclose(nanmean(jnp.array([1.0, nan, 3.0])), 2.0)
    assert np.isclose(nanstd(jnp.array([1.0, nan, 3.0])), np.sqrt(2.0))   # N-1 normalisation
    assert nanstd(jnp.array([5.0, nan])) == 0.0                            # one value: 0
    assert np.isnan(nanstd(jnp.array([nan, nan])))


def test_model4_hand_computed():
    dem = np.zeros((20, 5), np.float32)
    # lines 9..16 (1-based) -> rows 8..15; give line l the mean height l/100.
    for l in range(9, 17):
        dem[l - 1] = l / 100.0
    dem[12 - 1, :3] = nan            # line 12: 3 NaN -> still averaged over the 2 valid values
    dem[13 - 1, :4] = nan            # line 13: 4 NaN -> NaN
    out = fh(dem, pitch=0.1, roll=-0.2)
    assert np.isclose(out["PITCH"], 0.1) and np.isclose(out["ROLL"], 0.2)
    lin = [out[f"LIN_AVG_{l}"] for l in range(9, 17)]
    expect = [0.09, 0.10, 0.11, 0.12, nan, 0.14, 0.15, 0.16]
    np.testing.assert_allclose(lin, expect, atol=1e-6)
    assert np.isclose(out["LIN_AVGS_STD"], np.nanstd(np.array(expect), ddof=1), atol=1e-6)
    assert [out[f"NAN_INFO_{l}"] for l in range(11, 15)] == [0, 0, 1, 0]
    # finite values of lines 11..16: .11 .12 .14 .15 .16 -> diffs .01 .02 .01 .01
    assert np.isclose(out["GRAD_MAX"], 0.02, atol=1e-6) and out["GRAD_MAX_nan"] == 0
    assert np.isclose(out["GRAD_MIN"], 0.01, atol=1e-6) and out["GRAD_MIN_nan"] == 0
    assert np.isclose(out["GRAD_MEAN"], 0.0125, atol=1e-6)


def test_model4_empty_gradient_flags():
    dem = np.zeros((20, 5), np.float32)
    dem[10:16] = nan                 # lines 11..16 unknown
    dem[10, 0] = 0.5                 # line 11 has 1 value, 4 NaN -> still NaN
    out = fh(dem)
    assert np.isnan(out["GRAD_MAX"]) and out["GRAD_MAX_nan"] == 1
    assert np.isnan(out["GRAD_MIN"]) and out["GRAD_MIN_nan"] == 1
    assert np.isnan(out["GRAD_MEAN"])
    assert [out[f"NAN_INFO_{l}"] for l in range(11, 15)] == [1, 1, 1, 1]
    assert np.isclose(out["LIN_AVGS_STD"], 0.0)           # lines 9, 10 both 0


def test_model4_single_finite_line_has_no_gradient():
    dem = np.full((20, 5), nan, np.float32)
    dem[10] = 0.2                    # only line 11 known
    out = fh(dem)
    assert out["GRAD_MAX_nan"] == 1 and np.isnan(out["GRAD_MEAN"])
    assert out["LIN_AVGS_STD"] == 0.0 and np.isclose(out["LIN_AVG_11"], 0.2)
