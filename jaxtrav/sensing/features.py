"""The thesis's feature vectors: F (210 values) and F_H "Model 4" (20 values), with MATLAB's NaN semantics.

F layout (1-based, as the thesis): F(1:100) DEM heights in line-major order (line 1 columns 1..5, then
line 2, ...; the thesis's F2DEM is not given, this order is our choice), F(101) pitch, F(102) real forward
speed, F(103) commanded speed, F(104:109) track currents (main left, main right, then flippers front-left,
front-right, rear-left, rear-right), F(110) roll, F(111:210) point counts in the DEM's order.

All functions take one sample; ``jax.vmap`` them for batches.
"""
from __future__ import annotations

import jax
import jax.numpy as jnp

F_SIZE = 210
FH_SIZE = 20
FH_NAMES = (["PITCH", "ROLL"] + [f"LIN_AVG_{l}" for l in range(9, 17)] + ["LIN_AVGS_STD"]
            + [f"NAN_INFO_{l}" for l in range(11, 15)]
            + ["GRAD_MAX", "GRAD_MAX_nan", "GRAD_MIN", "GRAD_MIN_nan", "GRAD_MEAN"])


def build_f(dem: jax.Array, counts: jax.Array, pitch, v_real, v_cmd, currents: jax.Array, roll) -> jax.Array:
    """F [210] from dem [20, 5] (NaN unknown), counts [20, 5], scalars and currents [6]."""
    return jnp.concatenate([
        dem.reshape(-1), jnp.stack([pitch, v_real, v_cmd]), currents, jnp.reshape(roll, (1,)),
        counts.reshape(-1).astype(dem.dtype)])


def f_to_dem(f: jax.Array, lines: int = 20, cols: int = 5) -> jax.Array:
    return f[: lines * cols].reshape(lines, cols)


def nanmean(x: jax.Array) -> jax.Array:
    """MATLAB nanmean over all of x: NaN when every value is NaN."""
    ok = ~jnp.isnan(x)
    n = ok.sum()
    return jnp.where(n > 0, jnp.where(ok, x, 0.0).sum() / jnp.maximum(n, 1), jnp.nan)


def nanstd(x: jax.Array) -> jax.Array:
    """MATLAB nanstd (N-1 normalisation): 0 for one valid value, NaN for none."""
    ok = ~jnp.isnan(x)
    n = ok.sum()
    mu = nanmean(x)
    ss = jnp.where(ok, (x - mu) ** 2, 0.0).sum()
    return jnp.where(n > 1, jnp.sqrt(ss / jnp.maximum(n - 1, 1)), jnp.where(n == 1, 0.0, jnp.nan))


def model4(f: jax.Array) -> jax.Array:
    """F_H Model 4 (Appendix A.1.1) from F [210] -> [20].

    The appendix's ``LIN_AVGS(isfinite(LIN_AVGS(3:end)))`` indexes with a mask shorter than the vector;
    we reproduce its intent: the finite values of LIN_AVGS(3:end), i.e. of lines 11..16, in order.
    """
    dem = f_to_dem(f)
    pitch, roll = f[100], jnp.abs(f[109])
    lines = dem[8:16]                                          # DEM lines 9..16
    n_nan = jnp.isnan(lines).sum(axis=1)
    lin_avgs = jnp.where(n_nan > 3, jnp.nan, jax.vmap(nanmean)(lines))   # [8]
    lin_std = nanstd(lin_avgs)
    nan_info = jnp.isnan(lin_avgs[2:6]).astype(f.dtype)       # lines 11..14
    tail = lin_avgs[2:]                                        # lines 11..16, [6]
    fin = jnp.isfinite(tail)
    # Compact the finite values to the front (stable order), then diff consecutive finite values.
    order = jnp.argsort(~fin, stable=True)
    vals = tail[order]
    n_fin = fin.sum()
    grad = vals[1:] - vals[:-1]                                # [5]
    gvalid = jnp.arange(5) < (n_fin - 1)
    has = gvalid.any()
    gmax = jnp.where(has, jnp.max(jnp.where(gvalid, grad, -jnp.inf)), jnp.nan)
    gmin = jnp.where(has, jnp.min(jnp.where(gvalid, grad, jnp.inf)), jnp.nan)
    gmean = jnp.where(has, jnp.where(gvalid, grad, 0.0).sum() / jnp.maximum(gvalid.sum(), 1), jnp.nan)
    flag = jnp.where(has, 0.0, 1.0)
    return jnp.concatenate([jnp.stack([pitch, roll]), lin_avgs, jnp.stack([lin_std]), nan_info,
                            jnp.stack([gmax, flag, gmin, flag, gmean])]).astype(f.dtype)
