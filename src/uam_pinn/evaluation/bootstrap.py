"""Paired cluster bootstrap intervals for differences (and ratios) of forecast statistics.

Two models' per-forecast errors ``err_a`` and ``err_b`` (any unit, same shape: the same
origins and horizons, so the pairs are kept together) are resampled by whole groups
(segments) with replacement, because forecasts of one segment are correlated. Pairs where
either error is NaN (a horizon not valid for an origin) are dropped; +inf errors (diverged
forecasts) are kept and handled: the median of a sample with a few +inf is finite.

The percentile interval is returned. For ``stat=np.median`` the resamples are evaluated as
weighted medians (each forecast weighted by how often its group was drawn), vectorised over
all resamples: 1000 resamples of 10,000 forecasts take well under a second. ``np.mean`` and
``MeanThen(f)`` (a function of the mean, e.g. the root of a mean square) are weighted means,
vectorised the same way. Other statistics loop over resamples in Python.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

import numpy as np


@dataclass(frozen=True)
class Interval:
    """A point estimate and its ``level`` bootstrap interval ``[lo, hi]``."""

    estimate: float
    lo: float
    hi: float

    def excludes(self, value: float = 0.0) -> bool:
        """Whether the interval lies entirely on one side of ``value``."""
        return bool(self.lo > value or self.hi < value)


@dataclass(frozen=True)
class MeanThen:
    """The statistic ``f(mean(x))`` (``MeanThen(np.sqrt)``: the root of a mean square), which
    the bootstrap evaluates as a weighted mean over all resamples at once."""

    f: Callable[[np.ndarray], np.ndarray]

    def __call__(self, x: np.ndarray) -> float:
        return float(self.f(np.mean(x)))


def _pairs(err_a: np.ndarray, err_b: np.ndarray, groups: np.ndarray
           ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    a = np.asarray(err_a, dtype=np.float64)
    b = np.asarray(err_b, dtype=np.float64)
    if a.shape != b.shape:
        raise ValueError(f"unpaired errors: {a.shape} vs {b.shape}")
    g = np.asarray(groups)
    if g.shape != a.shape:  # one group per origin: broadcast over the trailing axes
        g = g.reshape(g.shape + (1,) * (a.ndim - g.ndim))
        g = np.broadcast_to(g, a.shape)
    a, b, g = a.ravel(), b.ravel(), g.ravel()
    keep = ~(np.isnan(a) | np.isnan(b))
    if not keep.any():
        raise ValueError("no pair of finite-or-inf errors")
    _, codes = np.unique(g[keep], return_inverse=True)
    return a[keep], b[keep], codes


def _weighted_median(x: np.ndarray, codes: np.ndarray, counts: np.ndarray) -> np.ndarray:
    """Median of the sample that repeats each x[i] counts[r, codes[i]] times, per resample r
    (the same value ``np.median`` gives on the expanded sample)."""
    order = np.argsort(x, kind="stable")
    xs, cs = x[order], codes[order]
    n, n_groups = x.size, counts.shape[1]
    total = counts @ np.bincount(codes, minlength=n_groups)
    k_lo, k_hi = (total - 1) // 2, total // 2
    if n * n_groups <= MAX_TABLE:
        # ranks[i, g]: how many of the first i + 1 sorted values belong to group g, so the
        # cumulative weight at sorted index i of resample r is counts[r] @ ranks[i]; the
        # k-th order statistic (0-based) is the first index whose cumulative weight > k,
        # found by bisection for all resamples at once
        ranks = np.zeros((n, n_groups), dtype=np.int32)
        ranks[np.arange(n), cs] = 1
        np.cumsum(ranks, axis=0, out=ranks)
        i_lo, i_hi = (_first_above(ranks, counts, k) for k in (k_lo, k_hi))
    else:  # too many groups for the table: cumulative weights row by row
        cum = np.cumsum(counts[:, cs], axis=1)
        i_lo = np.array([np.searchsorted(c, k, side="right") for c, k in zip(cum, k_lo)])
        i_hi = np.array([np.searchsorted(c, k, side="right") for c, k in zip(cum, k_hi)])
    lo, hi = xs[i_lo], xs[i_hi]
    with np.errstate(invalid="ignore"):
        return np.where(lo == hi, lo, (lo + hi) / 2.0)


def _weighted_mean(x: np.ndarray, codes: np.ndarray, counts: np.ndarray) -> np.ndarray:
    """Mean of the sample that repeats each x[i] counts[r, codes[i]] times, per resample r
    (``np.mean`` of the expanded sample up to rounding; +inf or -inf in a drawn group gives
    that infinity, both give NaN, as ``np.mean`` does)."""
    n_groups = counts.shape[1]
    finite = np.isfinite(x)
    sums = np.bincount(codes, weights=np.where(finite, x, 0.0), minlength=n_groups)
    sizes = np.bincount(codes, minlength=n_groups).astype(np.float64)
    with np.errstate(invalid="ignore", divide="ignore"):
        out = (counts @ sums) / (counts @ sizes)
    pos = counts @ np.bincount(codes, weights=(x == np.inf), minlength=n_groups) > 0
    neg = counts @ np.bincount(codes, weights=(x == -np.inf), minlength=n_groups) > 0
    out[pos] = np.inf
    out[neg] = -np.inf
    out[pos & neg] = np.nan
    return out


#: Largest (forecasts x groups) rank table ``_weighted_median`` builds (int32 entries).
MAX_TABLE = 20_000_000


def _first_above(ranks: np.ndarray, counts: np.ndarray, k: np.ndarray) -> np.ndarray:
    """Per resample r, the first index i with counts[r] @ ranks[i] > k[r]."""
    lo = np.zeros(k.shape, dtype=np.int64)
    hi = np.full(k.shape, ranks.shape[0] - 1, dtype=np.int64)
    while np.any(lo < hi):
        mid = (lo + hi) // 2
        above = np.einsum("rg,rg->r", counts, ranks[mid]) > k
        hi = np.where(above, mid, hi)
        lo = np.where(above, lo, mid + 1)
    return lo


def _resampled(a: np.ndarray, b: np.ndarray, codes: np.ndarray, stat: Callable,
               n_boot: int, seed: int) -> tuple[np.ndarray, np.ndarray]:
    """stat(a) and stat(b) on ``n_boot`` group resamples (the same groups for both)."""
    n_groups = int(codes.max()) + 1
    rng = np.random.default_rng(seed)
    draws = rng.integers(0, n_groups, size=(n_boot, n_groups))
    if stat is np.median or stat is np.mean or isinstance(stat, MeanThen):
        counts = np.zeros((n_boot, n_groups), dtype=np.int64)
        np.add.at(counts, (np.arange(n_boot)[:, None], draws), 1)
        if stat is np.median:
            return _weighted_median(a, codes, counts), _weighted_median(b, codes, counts)
        ma, mb = _weighted_mean(a, codes, counts), _weighted_mean(b, codes, counts)
        if isinstance(stat, MeanThen):
            with np.errstate(invalid="ignore"):
                return (np.asarray(stat.f(ma), dtype=np.float64),
                        np.asarray(stat.f(mb), dtype=np.float64))
        return ma, mb
    order = np.argsort(codes, kind="stable")
    starts = np.searchsorted(codes[order], np.arange(n_groups + 1))
    members = [order[starts[k]:starts[k + 1]] for k in range(n_groups)]
    sa, sb = np.empty(n_boot), np.empty(n_boot)
    for r in range(n_boot):
        idx = np.concatenate([members[k] for k in draws[r]])
        sa[r], sb[r] = stat(a[idx]), stat(b[idx])
    return sa, sb


def _interval(estimate: float, boots: np.ndarray, level: float) -> Interval:
    if not 0.0 < level < 1.0:
        raise ValueError(f"level {level}: must be in (0, 1)")
    alpha = (1.0 - level) / 2.0
    # order statistics, not interpolation: interpolating next to an inf gives NaN
    lo = np.quantile(boots, alpha, method="lower")
    hi = np.quantile(boots, 1.0 - alpha, method="higher")
    return Interval(float(estimate), float(lo), float(hi))


def paired_interval(err_a: np.ndarray, err_b: np.ndarray, groups: np.ndarray,
                    stat: Callable[[np.ndarray], float] = np.median, n_boot: int = 1000,
                    level: float = 0.95, seed: int = 0) -> Interval:
    """Bootstrap interval of ``stat(err_a) - stat(err_b)`` over paired forecasts.

    Args:
        err_a, err_b: per-forecast errors of two models on the same forecasts (any shape,
            e.g. (N,) or (N, H)); NaN pairs dropped, +inf kept.
        groups: the resampling unit (segment id) of each forecast: the errors' shape, or
            (N,) for (N, ...) errors.
        stat: the statistic (``np.median`` is vectorised).
        n_boot: number of resamples.
        level: interval level.
        seed: random seed.

    Returns:
        ``Interval``: the full-sample difference and its percentile interval. A difference of
        two infinite statistics is NaN (and so is an interval built on it).
    """
    a, b, codes = _pairs(err_a, err_b, groups)
    sa, sb = _resampled(a, b, codes, stat, n_boot, seed)
    with np.errstate(invalid="ignore"):
        return _interval(stat(a) - stat(b), sa - sb, level)


def paired_ratio_interval(err_a: np.ndarray, err_b: np.ndarray, groups: np.ndarray,
                          stat: Callable[[np.ndarray], float] = np.median,
                          n_boot: int = 1000, level: float = 0.95, seed: int = 0) -> Interval:
    """Bootstrap interval of ``stat(err_a) / stat(err_b)`` (arguments as ``paired_interval``);
    0.8 means a is 20 % lower than b."""
    a, b, codes = _pairs(err_a, err_b, groups)
    sa, sb = _resampled(a, b, codes, stat, n_boot, seed)
    with np.errstate(invalid="ignore", divide="ignore"):
        return _interval(stat(a) / stat(b), sa / sb, level)
