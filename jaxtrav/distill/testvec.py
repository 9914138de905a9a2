"""Synthetic raw inputs for parity checks and benchmarks (numpy only): plausible values, with every amount
of unknown DEM (none, some, most, all), heights beyond the clip, failed probes and every configuration; and
posed ones (:func:`posed_inputs`: in U over known steps) on which the vetoes differ by the plane their heights are
measured from; and stalled ones (:func:`stalled_inputs`) on which the stall rule fires in every configuration; and
slow ones (:func:`held_inputs`) about the speed under which the stall escape holds; and fast ones (:func:`fast_inputs`) about the speed above which the track shield reads its fast window."""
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


# U's flipper angles (rad, FLIPPERS order): the flipper tips 0.139 m below the main tracks' plane with the
# default robot (jaxtrav.robot.mjcf.LowestContact), where the vetoes' two planes differ most
U_ANGLES = (0.6, 0.6, -0.6, -0.6)
STEPS = (-0.50, -0.30)   # m below the tracks: one known arm cell a sample at one of these


def posed_inputs(layout, n: int, seed: int = 0, angles=U_ANGLES, steps=STEPS) -> np.ndarray:
    """[n, layout.n_inputs] float32: :func:`synthetic_inputs` with every sample's flipper angles at ``angles``,
    no failed probe, the V veto's cells (from under the body centre to the arm's last line) known and level to
    +-0.02 m but one arm cell (sample i's: arm cell i % n_arm) at steps[i % len(steps)] m. In U the default steps
    read differently from the tracks' plane and from the lowest contact (0.139 m lower): 0.50 m down is a hazard
    at the hazard veto's 0.45 m from the tracks only, 0.30 m down leaves V out at a V veto drop of 0.25 m from the
    tracks only, and the level cells (0.139 m above the contact) leave V out at a rise of 0.08 m from the contact
    only. No arm cell is probeable: the rule drives or stops."""
    x = synthetic_inputs(layout, n, seed)
    rng = np.random.default_rng(seed + 1)
    ahead, arm = layout.ahead_slice, layout.arm_dem_slice
    x[:, ahead] = rng.uniform(-0.02, 0.02, (n, ahead.stop - ahead.start))
    x[:, layout.failed_slice] = 0.0
    i = np.arange(n)
    x[i, arm.start + i % layout.n_arm] = np.asarray(steps, np.float32)[i % len(steps)]
    p = layout.proprio_slice.start
    x[:, p + 14:p + 18] = np.asarray(angles, np.float32)
    return x


def stalled_inputs(layout, n: int, seed: int = 0, current: float = 2.0) -> np.ndarray:
    """[n, layout.n_inputs] float32: :func:`posed_inputs` with the flippers level and no step (every cell from under
    the body centre to the arm's reach known and level to +-0.02 m: neither veto nor the shield acts), stalled: v_real
    0 of a commanded 0.3 m/s, the left main track at ``current`` N m (over config.STALL_CURRENT), in configuration
    i % 4 (sample i's). The stall rule fires on every sample; with an escape it drives there from the three other
    configurations."""
    x = posed_inputs(layout, n, seed, angles=(0.0, 0.0, 0.0, 0.0), steps=(0.0,))
    p = layout.proprio_slice.start
    x[:, p + 2], x[:, p + 3], x[:, p + 4] = 0.0, 0.3, current
    x[:, p + 10:p + 14] = np.eye(len(CONFIG_NAMES), dtype=np.float32)[np.arange(n) % len(CONFIG_NAMES)]
    return x


# the last decision's speed in held_inputs, as fractions of the hold's speed (the hold times the commanded one)
HOLD_SPEEDS = (0.0, 0.5, 0.9, 1.1, 2.0)


def held_inputs(layout, n: int, seed: int = 0, hold: float = 0.5, current: float = 2.0) -> np.ndarray:
    """[n, layout.n_inputs] float32: :func:`stalled_inputs` (level known ground, nothing probeable, in configuration
    i % 4) with the last decision's speed at HOLD_SPEEDS[(i // 4) % 5] times ``hold`` times the commanded 0.3 m/s, and
    in every other twenty samples ((i // 20) % 2 == 1) both main tracks' currents at 0.5 N m (under
    config.STALL_CURRENT: not stalled). The stall escape's hold at ``hold`` fires in the escape's configuration at the
    first three speeds, stalled or not, and never at the last two; the stall rule fires at speed 0 only, and only with
    the currents up."""
    x = stalled_inputs(layout, n, seed, current)
    p = layout.proprio_slice.start
    i = np.arange(n)
    x[:, p + 2] = np.float32(hold * 0.3) * np.asarray(HOLD_SPEEDS, np.float32)[(i // 4) % len(HOLD_SPEEDS)]
    idle = (i // 20) % 2 == 1
    x[idle, p + 4:p + 6] = 0.5
    return x


# m/s commanded: above the fast shield's speed (0.4 m/s at 0.1 m cells and 0.5 s decisions, plus its margin), and
# at it, where the usual shield applies
FAST_SPEEDS = (0.45, 0.40)


def fast_inputs(layout, n: int, seed: int = 0, speeds=FAST_SPEEDS, unknown: float = 0.35,
                failed: float = 0.25) -> np.ndarray:
    """[n, layout.n_inputs] float32: :func:`posed_inputs` with the flippers level and no step (every cell from under
    the body centre to the arm's reach known and level to +-0.02 m: no known height fires either veto) but each arm
    cell unknown with probability ``unknown``, commanded at speeds[i % len(speeds)] m/s (sample i's). In every other
    pair of samples (i // 2 odd) an unknown cell is failed, so not probeable (and a hazard to the veto), with
    probability ``failed``; the others have no failed probe. Both shield windows, the usual one and the fast one (the
    arm's last lines), are blind in some samples, either alone in others and neither in the rest."""
    x = posed_inputs(layout, n, seed, angles=(0.0, 0.0, 0.0, 0.0), steps=(0.0,))
    rng = np.random.default_rng(seed + 2)
    na = layout.n_arm
    hide = rng.random((n, na)) < unknown
    arm = x[:, layout.arm_dem_slice]           # a view: the arm cells' heights
    arm[hide] = np.nan
    x[:, layout.failed_slice] = hide & (rng.random((n, na)) < failed) & ((np.arange(n) // 2) % 2 == 1)[:, None]
    p = layout.proprio_slice.start
    x[:, p + 3] = np.asarray(speeds, np.float32)[np.arange(n) % len(speeds)]
    return x
