"""Outlier filtering, smoothing and numerical differentiation of recorded signals.

The paper's preprocessing (Section II.A): each sample is compared with a centred moving
average; samples whose deviation lies outside the Tukey fences [Q1 - k IQR, Q3 + k IQR] of that
segment's deviations are outliers, replaced by linear interpolation from their unflagged
neighbours so the 200 Hz grid is kept.

All functions work on one segment at a time, arrays of shape (n_t,) or (n_t, n_signals).
"""

from __future__ import annotations

import numpy as np
from scipy.ndimage import uniform_filter1d
from scipy.signal import savgol_filter

from uam_pinn.data.options import DerivativeMethod


def _end_pad(x: np.ndarray, half: int) -> np.ndarray:
    """``half`` samples before x[0] (axis 0), continuing the signal's local trend.

    A least-squares quadratic Q is fitted to samples 1..m (m ~ 2 half; the end sample itself is
    left out so a spike sitting on it cannot bend the pad), and the pad mirrors the residuals:
    pad(-k) = Q(-k) - (x_k - Q(k)). Linear and quadratic trends continue exactly; noise keeps
    its level instead of being amplified as a far polynomial extrapolation would.
    """
    n = x.shape[0]
    m = int(min(max(2 * half, 3), n - 1))
    tk = np.arange(1, m + 1, dtype=float)
    basis = np.stack([np.ones_like(tk), tk, tk * tk], axis=1)
    coef, *_ = np.linalg.lstsq(basis, x[1:m + 1].reshape(m, -1), rcond=None)
    k = np.arange(1, half + 1, dtype=float)
    kk = np.minimum(k, n - 1).astype(int)  # residual index (repeats for very short signals)
    q_neg = np.stack([np.ones_like(k), -k, k * k], 1) @ coef
    kf = kk.astype(float)
    q_pos = np.stack([np.ones_like(kf), kf, kf * kf], 1) @ coef
    resid = x[kk].reshape(half, -1) - q_pos
    return (q_neg - resid)[::-1].reshape((half,) + x.shape[1:])


def moving_average(x: np.ndarray, window: int) -> np.ndarray:
    """Centred moving average along axis 0, ends padded by ``_end_pad`` (trend-continuing).

    Plain 'nearest' or mirror padding would bias the average at the ends by up to half a
    window of slope (5 ft for a 200 ft/s position ramp) and make the end samples outliers.
    """
    half = window // 2
    n = x.shape[0]
    if half == 0 or n < 4:
        return np.array(x, dtype=float, copy=True)
    x = np.asarray(x, dtype=float)
    padded = np.concatenate([_end_pad(x, half), x, _end_pad(x[::-1], half)[::-1]], axis=0)
    return uniform_filter1d(padded, size=window, axis=0, mode="nearest")[half:half + n]


#: Floor of the deviation IQR relative to the signal's magnitude: on a noise-free polynomial
#: the deviations are pure float round-off (~1e-13 relative), and fences built on round-off
#: would flag half the samples.
IQR_FLOOR_REL = 1e-9


def flag_outliers(x: np.ndarray, window: int, k: float, iterations: int = 10) -> np.ndarray:
    """Boolean mask of outliers per column of ``x`` (n_t,) or (n_t, n_signals).

    The reference is the centred moving average with the sample itself left out. A large spike
    would still pull the average of its ``window - 1`` neighbours toward itself and get them
    flagged too, so the test is repeated (at most ``iterations`` times, stopping when nothing
    changes; two passes suffice for isolated spikes) with the flagged samples replaced by
    interpolation before averaging; the fences are always taken from the deviations of the
    original samples.
    """
    x = np.asarray(x, dtype=float)
    one_d = x.ndim == 1
    x2 = x[:, None] if one_d else x
    mask = np.zeros(x2.shape, dtype=bool)
    floor = IQR_FLOOR_REL * (np.max(np.abs(x2), axis=0) + 1e-300)
    for _ in range(max(iterations, 1)):
        base = interpolate_flagged(x2, mask) if mask.any() else x2
        mean_incl = moving_average(base, window)
        # Leave-one-out centred average: (window * mean - x) / (window - 1).
        ref = (window * mean_incl - base) / (window - 1)
        dev = x2 - ref
        q1, q3 = np.percentile(dev, [25.0, 75.0], axis=0)
        iqr = np.maximum(q3 - q1, floor)
        new = (dev < q1 - k * iqr) | (dev > q3 + k * iqr)
        if np.array_equal(new, mask):
            break
        mask = new
    return mask[:, 0] if one_d else mask


def interpolate_flagged(x: np.ndarray, mask: np.ndarray) -> np.ndarray:
    """Replace flagged samples by linear interpolation from unflagged neighbours, per column.

    Flagged samples before the first (after the last) good sample are extrapolated along the
    line through the two nearest good samples, so a ramp keeps its slope at the ends.
    """
    x = np.array(x, dtype=float, copy=True)
    one_d = x.ndim == 1
    x2, m2 = (x[:, None], mask[:, None]) if one_d else (x, mask)
    for j in np.flatnonzero(m2.any(axis=0)):
        good = np.flatnonzero(~m2[:, j])
        if good.size < 2:
            continue
        bad = np.flatnonzero(m2[:, j])
        x2[bad, j] = np.interp(bad, good, x2[good, j])
        for ends, (g0, g1) in ((bad[bad < good[0]], good[:2]), (bad[bad > good[-1]], good[-2:])):
            if ends.size:
                slope = (x2[g1, j] - x2[g0, j]) / (g1 - g0)
                x2[ends, j] = x2[g0, j] + slope * (ends - g0)
    return x2[:, 0] if one_d else x2


def differentiate(x: np.ndarray, dt: float, method: DerivativeMethod, window: int = 11,
                  order: int = 3) -> np.ndarray:
    """Time derivative along axis 0.

    Args:
        x: (n_t, ...) signal sampled every ``dt`` seconds.
        dt: sample step (s).
        method: central differences (error O(dt^2)) or Savitzky-Golay (``window`` samples,
            polynomial ``order``; smooths noise at the cost of bias on fast content).
    """
    if method is DerivativeMethod.central:
        return np.gradient(x, dt, axis=0, edge_order=2)
    return savgol_filter(x, window_length=window, polyorder=order, deriv=1, delta=dt, axis=0,
                         mode="interp")
