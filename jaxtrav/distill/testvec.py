"""Synthetic raw inputs for parity checks and benchmarks (numpy only): plausible values, with every amount
of unknown DEM (none, some, most, all), heights beyond the clip, failed probes and every configuration."""
from __future__ import annotations

import numpy as np

from jaxtrav.config import CONFIG_NAMES


def synthetic_inputs(layout, n: int, seed: int = 0) -> np.ndarray:
    """[n, layout.n_inputs] float32; sample i has a NaN fraction of (0, 0.3, 0.7, 1.0)[i % 4] in its DEM."""
    rng = np.random.default_rng(seed)
    nd, na = layout.n_dem, layout.n_arm
    x = np.zeros((n, layout.n_inputs), np.float32)
    h = rng.normal(0.0, 0.15, (n, nd))
    h[rng.random((n, nd)) < 0.05] *= 15.0                      # some beyond the +-1 m clip
    frac = np.array([0.0, 0.3, 0.7, 1.0])[np.arange(n) % 4]
    unknown = rng.random((n, nd)) < frac[:, None]
    h[unknown] = np.nan
    x[:, :nd] = h
    arm = layout.arm_dem_slice
    failed = unknown[:, arm] & (rng.random((n, na)) < 0.3)     # failed probes leave their cell unknown
    x[:, layout.failed_slice] = failed
    p = layout.proprio_slice.start
    x[:, p + 0:p + 2] = rng.normal(0.0, 0.2, (n, 2))           # pitch, roll
    x[:, p + 2] = rng.uniform(-0.05, 0.4, n)                   # v_real
    x[:, p + 3] = rng.uniform(0.25, 0.35, n)                   # v_cmd
    x[:, p + 4:p + 10] = rng.uniform(0.0, 40.0, (n, 6))        # currents (N m)
    conf = rng.integers(0, len(CONFIG_NAMES), n)
    x[np.arange(n), p + 10 + conf] = 1.0
    x[:, p + 14:p + 18] = rng.uniform(-2.4, 2.4, (n, 4))       # flipper angles (rad)
    return x
