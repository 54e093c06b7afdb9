"""Paired cluster bootstrap: exactness of the vectorised median, coverage, width, speed."""

from __future__ import annotations

import time

import numpy as np

from uam_pinn.evaluation.bootstrap import (
    MeanThen,
    _weighted_mean,
    _weighted_median,
    paired_interval,
    paired_ratio_interval,
)


def _pair(rng, n_groups: int, per: int, delta: float):
    """a = u_g + e, b = u_g + e' - delta with symmetric noise: median(a) - median(b) = delta
    in the population; u_g is a shared segment effect (pairs are correlated)."""
    g = np.repeat(np.arange(n_groups), per)
    u = rng.standard_normal(n_groups)[g] * 2.0
    a = u + rng.standard_normal(g.size)
    b = u + rng.standard_normal(g.size) - delta
    return a, b, g


def test_weighted_median_equals_median_of_the_expanded_sample():
    rng = np.random.default_rng(0)
    x = rng.standard_normal(50)
    x[3] = np.inf
    codes = rng.integers(0, 7, 50)
    counts = rng.integers(0, 4, (20, 7))
    counts[:, 0] += 1
    got = _weighted_median(x, codes, counts)
    want = [np.median(np.repeat(x, counts[r, codes])) for r in range(20)]
    np.testing.assert_array_equal(got, want)


def test_weighted_mean_equals_mean_of_the_expanded_sample_infinities_included():
    rng = np.random.default_rng(7)
    x = rng.standard_normal(60)
    codes = rng.integers(0, 8, 60)
    codes[:8] = np.arange(8)  # every group has a member
    x[codes == 2] = np.where(rng.random((codes == 2).sum()) < 0.5, np.inf, 1.0)
    x[np.flatnonzero(codes == 5)[0]] = -np.inf
    counts = rng.integers(0, 3, (40, 8))
    counts[:, 0] += 1
    counts[:3, 2], counts[:3, 5] = 1, 1   # both infinities drawn: NaN, as np.mean gives
    counts[3:6, 2], counts[3:6, 5] = 0, 0  # neither drawn: finite
    got = _weighted_mean(x, codes, counts)
    with np.errstate(invalid="ignore"):
        want = np.array([np.mean(np.repeat(x, counts[r, codes])) for r in range(40)])
    np.testing.assert_allclose(got, want, rtol=1e-12, atol=0)
    assert np.isnan(got[:3]).all() and np.isfinite(got[3:6]).all()


def test_vectorised_mean_statistics_equal_the_loop_over_resamples():
    """``np.mean`` and ``MeanThen`` take the weighted-mean path; a plain callable takes the
    loop over resamples. Same seed, same draws: the same interval up to rounding."""
    rng = np.random.default_rng(8)
    a, b, g = _pair(rng, 25, 12, 0.3)
    a, b = a ** 2, b ** 2
    for fast, slow in ((np.mean, lambda x: float(np.mean(x))),
                       (MeanThen(np.sqrt), lambda x: float(np.sqrt(np.mean(x))))):
        for fn in (paired_interval, paired_ratio_interval):
            iv = fn(a, b, g, stat=fast, n_boot=300, seed=3)
            ref = fn(a, b, g, stat=slow, n_boot=300, seed=3)
            np.testing.assert_allclose([iv.estimate, iv.lo, iv.hi], [ref.estimate, ref.lo, ref.hi],
                                       rtol=1e-12, atol=1e-15)
            assert iv.lo < iv.estimate < iv.hi


def test_coverage_about_95_percent():
    rng = np.random.default_rng(1)
    delta, hits = 0.5, 0
    for rep in range(200):
        a, b, g = _pair(rng, 40, 25, delta)
        iv = paired_interval(a, b, g, n_boot=400, seed=rep)
        hits += iv.lo <= delta <= iv.hi
    assert 0.90 <= hits / 200 <= 0.99


def test_shrinks_with_more_groups_and_estimate_is_the_full_sample_difference():
    rng = np.random.default_rng(2)
    a, b, g = _pair(rng, 10, 20, 1.0)
    small = paired_interval(a, b, g)
    assert small.estimate == np.median(a) - np.median(b)
    a, b, g = _pair(rng, 160, 20, 1.0)
    big = paired_interval(a, b, g)
    assert (big.hi - big.lo) < 0.5 * (small.hi - small.lo)
    assert big.lo <= 1.0 <= big.hi


def test_pairing_beats_ignoring_it():
    """The shared segment effect cancels in the paired difference: a group-resampled interval
    is far narrower than the spread of either median."""
    rng = np.random.default_rng(3)
    a, b, g = _pair(rng, 30, 30, 0.3)
    iv = paired_interval(a, b, g)
    own = paired_interval(a, np.zeros_like(a), g)
    assert (iv.hi - iv.lo) < 0.5 * (own.hi - own.lo)


def test_inf_and_nan_handling_and_other_statistics():
    rng = np.random.default_rng(4)
    a, b, g = _pair(rng, 30, 20, 0.0)
    a[:5] = np.inf            # a few diverged forecasts: the median stays finite
    a[5:10] = np.nan          # invalid horizons are dropped with their pair
    iv = paired_interval(a, b, g)
    assert np.isfinite([iv.estimate, iv.lo, iv.hi]).all()
    ok = ~np.isnan(a)
    assert iv.estimate == np.median(a[ok]) - np.median(b[ok])
    m = paired_interval(np.abs(b) + 1.0, np.abs(b), g, stat=np.mean, n_boot=200)
    np.testing.assert_allclose([m.estimate, m.lo, m.hi], 1.0, rtol=1e-12)
    r = paired_ratio_interval(2.0 * (np.abs(b) + 1), np.abs(b) + 1, g)
    np.testing.assert_allclose([r.estimate, r.lo, r.hi], 2.0, rtol=1e-12)


def test_groups_per_origin_broadcast_over_horizons():
    rng = np.random.default_rng(5)
    a = rng.standard_normal((100, 3))
    seg = np.repeat(np.arange(10), 10)
    iv1 = paired_interval(a, a * 0, seg)
    iv2 = paired_interval(a, a * 0, np.repeat(seg[:, None], 3, axis=1))
    assert iv1 == iv2


def test_fast_enough():
    rng = np.random.default_rng(6)
    a, b, g = _pair(rng, 100, 100, 0.2)
    t0 = time.perf_counter()
    paired_interval(a, b, g, n_boot=1000)
    assert time.perf_counter() - t0 < 1.0
