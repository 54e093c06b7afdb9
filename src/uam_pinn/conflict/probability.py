"""P(loss of separation) of two aircraft from their trajectory forecasts, by Monte Carlo.

Loss of separation (LoS) at a minimum (h_min, v_min): at some time in (0, T] the horizontal
distance is below h_min AND the vertical distance below v_min, at the same time.

Model and assumptions:

- The two aircraft are independent given their histories: their forecast errors are drawn
  separately (neither reacts to the other; no shared wind model).
- A Gaussian forecast (``Forecast``: per-axis mean and variance at each horizon, no cross-axis
  covariance) becomes sample trajectories by drawing ONE standard normal per aircraft, sample
  and axis and using it at every time: pos(t) = mean(t) + std(t) * z. The error is thus fully
  correlated in time, which is how a trajectory error behaves (a missed turn or speed error
  grows steadily; it does not flip sign between 5 s and 5.5 s). Independent draws per time
  (``TimeCorrelation.INDEPENDENT``) would let a path dart in and out of the protected volume
  and, summed over 30 times, overstate the probability. Both are kept, for the comparison.
- Sample trajectories (``TrackSamples``, e.g. ensemble members or sampled rollouts) are used as
  they are; own x intruder combinations are all taken when there are at most ``n_samples`` of
  them, otherwise index-paired (equal counts) or randomly paired.
- Between forecast horizons the mean and standard deviation (or each sample trajectory) are
  linear in time, evaluated at a dense grid (every ``step_s``, plus the horizons); between two
  grid times each sample's relative position is linear, and the LoS test and the closest
  approach are solved exactly on each such segment (a quadratic in time), so a fast pass
  between grid points is not missed. Before the first horizon the forecast is held at its first
  value unless the origin positions are given (then t = 0 is a grid point with zero spread).

Outputs per pair: P(LoS), and over the samples the median and central ``band`` interval of the
time of closest horizontal approach (s) and of the horizontal miss distance (ft).
"""

from __future__ import annotations

from dataclasses import dataclass
from enum import Enum

import numpy as np

from uam_pinn.models.kinematic import Forecast

#: Bytes of the per-chunk sample arrays (pairs are processed in chunks below this).
CHUNK_BYTES = 64 * 2**20


class TimeCorrelation(str, Enum):
    """How a Gaussian forecast's draws relate across forecast times."""

    FULL = "full"                # one draw per trajectory, used at every time
    INDEPENDENT = "independent"  # a new draw at every time


@dataclass(frozen=True)
class TrackSamples:
    """Sample trajectories of N aircraft: pos (N, S, H, 3), NED ft, at the forecast horizons."""

    pos: np.ndarray

    def __post_init__(self) -> None:
        if np.ndim(self.pos) != 4 or np.shape(self.pos)[3] != 3:
            raise ValueError(f"TrackSamples.pos must be (N, S, H, 3), got {np.shape(self.pos)}")


@dataclass(frozen=True)
class ConflictEstimate:
    """Per pair (N,): P(LoS), time of closest approach (s) and horizontal miss (ft), each
    median with a (N, 2) central band; ``n_samples`` the sample trajectories per pair."""

    p_los: np.ndarray
    t_cpa_s: np.ndarray
    t_cpa_band: np.ndarray
    miss_ft: np.ndarray
    miss_band: np.ndarray
    n_samples: int


def _moments(track: Forecast | TrackSamples) -> tuple[np.ndarray, np.ndarray | None]:
    if isinstance(track, TrackSamples):
        return np.asarray(track.pos, dtype=np.float64), None
    mean = np.asarray(track.pos_mean, dtype=np.float64)
    var = (np.zeros_like(mean) if track.pos_var is None
           else np.maximum(np.asarray(track.pos_var, dtype=np.float64), 0.0))
    return mean, np.sqrt(var)


def dense_times(times_s: np.ndarray, until_s: float, step_s: float, origin: bool) -> np.ndarray:
    """The grid: every ``step_s`` up to ``until_s``, the horizons within it, and 0 if
    ``origin``."""
    grid = np.arange(1, int(np.floor(until_s / step_s + 1e-9)) + 1) * step_s
    parts = [grid, times_s[times_s <= until_s + 1e-9], [until_s]]
    if origin:
        parts.append([0.0])
    return np.unique(np.round(np.concatenate(parts), 9))


def _interp_weights(times_s: np.ndarray, tau: np.ndarray) -> tuple[np.ndarray, np.ndarray,
                                                                  np.ndarray]:
    """Indices j0, j1 and weight w: value(tau) = (1 - w) v[j0] + w v[j1], held outside."""
    j1 = np.clip(np.searchsorted(times_s, tau), 0, len(times_s) - 1)
    j0 = np.clip(j1 - 1, 0, len(times_s) - 1)
    span = times_s[j1] - times_s[j0]
    w = np.where(span > 0, (tau - times_s[j0]) / np.where(span > 0, span, 1.0), 0.0)
    return j0, j1, np.clip(w, 0.0, 1.0)


def _on_grid(values: np.ndarray, axis: int, times_s: np.ndarray, tau: np.ndarray,
             origin: np.ndarray | None, zero_at_origin: bool) -> np.ndarray:
    """Values (..., H, ...) along ``axis`` on the grid ``tau`` (with t = 0 the origin)."""
    t = times_s
    if origin is not None:
        values = np.concatenate([origin if not zero_at_origin else np.zeros_like(origin),
                                 values], axis=axis)
        t = np.concatenate([[0.0], times_s])
    j0, j1, w = _interp_weights(t, tau)
    shape = [1] * values.ndim
    shape[axis] = len(tau)
    w = w.reshape(shape)
    return np.take(values, j0, axis=axis) * (1 - w) + np.take(values, j1, axis=axis) * w


def _segments(rel: np.ndarray, tau: np.ndarray, h_min: float, v_min: float
              ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Exact tests on piecewise-linear relative tracks rel (..., D, 3) at times tau (D,).

    Returns (los (...,) bool, t_cpa (...,) s, miss (...,) ft): whether both separations are
    below the minima at once somewhere, and the time and distance of the closest horizontal
    approach."""
    if rel.shape[-2] == 1:
        h = np.hypot(rel[..., 0, 0], rel[..., 0, 1])
        return ((h < h_min) & (np.abs(rel[..., 0, 2]) < v_min),
                np.full(h.shape, tau[0]), h)
    r0, d = rel[..., :-1, :], np.diff(rel, axis=-2)
    dt = np.diff(tau)
    # horizontal: |r + d s|^2 < h^2 on s in [0, 1]
    a = d[..., 0] ** 2 + d[..., 1] ** 2
    b = 2.0 * (r0[..., 0] * d[..., 0] + r0[..., 1] * d[..., 1])
    c = r0[..., 0] ** 2 + r0[..., 1] ** 2
    moving = a > 1e-12
    s_star = np.where(moving, np.clip(-b / (2.0 * np.where(moving, a, 1.0)), 0.0, 1.0), 0.0)
    dist = np.sqrt(np.maximum(a * s_star**2 + b * s_star + c, 0.0))
    disc = b * b - 4.0 * a * (c - h_min**2)
    root = np.sqrt(np.maximum(disc, 0.0))
    safe_a = np.where(moving, a, 1.0)
    h_lo = np.where(moving, (-b - root) / (2 * safe_a), np.where(c < h_min**2, 0.0, np.inf))
    h_hi = np.where(moving, (-b + root) / (2 * safe_a), np.where(c < h_min**2, 1.0, -np.inf))
    h_lo = np.where(moving & (disc <= 0), np.inf, h_lo)
    # vertical: |z + e s| < v
    z, e = r0[..., 2], d[..., 2]
    climbing = np.abs(e) > 1e-12
    safe_e = np.where(climbing, e, 1.0)
    v1, v2 = (-v_min - z) / safe_e, (v_min - z) / safe_e
    inside = np.abs(z) < v_min
    v_lo = np.where(climbing, np.minimum(v1, v2), np.where(inside, 0.0, np.inf))
    v_hi = np.where(climbing, np.maximum(v1, v2), np.where(inside, 1.0, -np.inf))
    lo = np.maximum(np.maximum(h_lo, v_lo), 0.0)
    hi = np.minimum(np.minimum(h_hi, v_hi), 1.0)
    los = np.any(lo < hi, axis=-1)
    k = np.argmin(dist, axis=-1)
    miss = np.take_along_axis(dist, k[..., None], axis=-1)[..., 0]
    t_cpa = tau[k] + np.take_along_axis(s_star, k[..., None], axis=-1)[..., 0] * dt[k]
    return los, t_cpa, miss


def loss_of_separation(own: Forecast | TrackSamples, intruder: Forecast | TrackSamples, *,
                       times_s, h_min_ft: float, v_min_ft: float, until_s: float | None = None,
                       step_s: float = 0.5, n_samples: int = 1000, band: float = 0.9,
                       seed: int = 0,
                       time_correlation: TimeCorrelation = TimeCorrelation.FULL,
                       own_origin: np.ndarray | None = None,
                       intruder_origin: np.ndarray | None = None) -> ConflictEstimate:
    """P(loss of separation within ``until_s``) of N pairs, vectorised over pairs.

    Args:
        own, intruder: the two aircraft's forecasts at ``times_s``: ``Forecast`` (pos_mean,
            pos_var (N, H, 3) NED ft, ft^2; pos_var None = exact) or ``TrackSamples``.
        times_s: (H,) forecast horizons (s after the origin, increasing).
        h_min_ft, v_min_ft: separation minima (ft).
        until_s: look-ahead T (s); default the last horizon.
        step_s: dense grid step (s).
        n_samples: Monte Carlo sample trajectories per aircraft (and the most own x intruder
            combinations taken from sample inputs).
        band: central probability of the t_cpa and miss bands.
        seed: seeds the draws (the same inputs give the same estimate).
        time_correlation: see ``TimeCorrelation`` and the module docstring.
        own_origin, intruder_origin: optional (N, 3) positions at t = 0 (zero spread).

    Returns:
        ``ConflictEstimate`` with (N,) arrays.
    """
    times = np.asarray(times_s, dtype=np.float64).reshape(-1)
    if times.size == 0 or np.any(np.diff(times) <= 0) or times[0] <= 0:
        raise ValueError(f"times_s must be increasing positive seconds, got {times_s}")
    until = float(times[-1] if until_s is None else until_s)
    if not (until > 0 and step_s > 0 and n_samples >= 1 and 0 < band < 1):
        raise ValueError("until_s, step_s, n_samples and band must be positive (band < 1)")
    m_o, s_o = _moments(own)
    m_i, s_i = _moments(intruder)
    n = m_o.shape[0]
    h_axis = {False: 1, True: 2}
    if m_i.shape[0] != n or m_o.shape[h_axis[s_o is None]] != times.size \
            or m_i.shape[h_axis[s_i is None]] != times.size:
        raise ValueError("own and intruder need the same pairs and len(times_s) horizons")
    origin = own_origin is not None and intruder_origin is not None
    tau = dense_times(times, until, step_s, origin)
    rng = np.random.default_rng([seed, 0xC0])

    def grid(m, s, org):
        o = None if not origin else np.asarray(org, dtype=np.float64)
        if s is None:  # samples (N, S, H, 3)
            return _on_grid(m, 2, times, tau, None if o is None else
                            np.broadcast_to(o[:, None, None], (*m.shape[:2], 1, 3)), False), None
        return (_on_grid(m, 1, times, tau, None if o is None else o[:, None], False),
                _on_grid(s, 1, times, tau, None if o is None else o[:, None], True))

    g_o, g_i = grid(m_o, s_o, own_origin), grid(m_i, s_i, intruder_origin)
    n_o = m_o.shape[1] if s_o is None else n_samples
    n_i = m_i.shape[1] if s_i is None else n_samples
    if n_o * n_i <= n_samples:
        ia, ib = np.repeat(np.arange(n_o), n_i), np.tile(np.arange(n_i), n_o)
    elif n_o == n_i:
        ia = ib = np.arange(n_o)
    else:
        ia, ib = rng.integers(0, n_o, n_samples), rng.integers(0, n_i, n_samples)
    n_s, d = len(ia), len(tau)
    chunk = max(1, CHUNK_BYTES // (8 * 3 * d * n_s * 4))
    full = TimeCorrelation(time_correlation) is TimeCorrelation.FULL
    out = {k: np.empty(n) for k in ("p", "t50", "tlo", "thi", "m50", "mlo", "mhi")}
    q = [(1 - band) / 2, 0.5, 1 - (1 - band) / 2]
    for a in range(0, n, chunk):
        sl = slice(a, min(n, a + chunk))

        def tracks(g, count):
            mean, std = g
            if std is None:
                return mean[sl]
            shape = (mean[sl].shape[0], count, 1 if full else d, 3)
            return mean[sl][:, None] + std[sl][:, None] * rng.standard_normal(shape)

        rel = tracks(g_o, n_o)[:, ia] - tracks(g_i, n_i)[:, ib]  # (c, S, D, 3)
        los, t_cpa, miss = _segments(rel, tau, h_min_ft, v_min_ft)
        out["p"][sl] = los.mean(axis=1)
        out["tlo"][sl], out["t50"][sl], out["thi"][sl] = np.quantile(t_cpa, q, axis=1)
        out["mlo"][sl], out["m50"][sl], out["mhi"][sl] = np.quantile(miss, q, axis=1)
    return ConflictEstimate(p_los=out["p"], t_cpa_s=out["t50"],
                            t_cpa_band=np.stack([out["tlo"], out["thi"]], axis=1),
                            miss_ft=out["m50"], miss_band=np.stack([out["mlo"], out["mhi"]], 1),
                            n_samples=n_s)
