"""Per-segment one-step errors and their paired bootstrap over segments
(uam_pinn.evaluation.onestep.segment_errors, uam_pinn.evaluation.segment_intervals)."""

from __future__ import annotations

import numpy as np
import pytest

from uam_pinn.evaluation import onestep
from uam_pinn.evaluation import segment_intervals as si


def _pairs(rng: np.random.Generator, counts: list[int], scale: float = 1.0):
    ids = np.concatenate([np.full(n, 100 + k) for k, n in enumerate(counts)])
    truth = rng.normal(size=(ids.size, 12))
    mean = truth + scale * rng.normal(size=truth.shape)
    return mean, truth, ids


def test_segment_errors_pool_to_the_point_metrics_with_unequal_segments() -> None:
    rng = np.random.default_rng(0)
    mean, truth, ids = _pairs(rng, [5, 17, 9, 30])
    half = rng.uniform(0.5, 3.0, size=12)
    seg = onestep.segment_errors(mean, truth, half, ids)
    point = onestep.point_metrics(mean, truth, half)
    assert seg["segment_id"] == [100, 101, 102, 103] and seg["n"] == [5, 17, 9, 30]
    for metric in ("mse_n", "rmse_n", "mae_n"):
        assert si.score(seg, metric) == pytest.approx(point[metric], rel=1e-12)
    # a segment's own value: its pairs only
    first = ((mean[:5] - truth[:5]) / half) ** 2
    assert seg["se_n"][0] == pytest.approx(first.mean(), rel=1e-12)


def test_segments_listed_in_the_order_of_the_pairs() -> None:
    ids = np.array([7, 7, 3, 3, 3, 9])
    seg = onestep.segment_errors(np.ones((6, 12)), np.zeros((6, 12)), np.ones(12), ids)
    assert seg["segment_id"] == [7, 3, 9] and seg["n"] == [2, 3, 1]


def test_interval_covers_a_known_difference_and_a_ratio() -> None:
    rng = np.random.default_rng(1)
    n_seg = 60
    base = rng.uniform(1.0, 2.0, size=n_seg)
    a = {"segment_id": list(range(n_seg)), "n": [4] * n_seg, "se_n": list(0.5 * base),
         "ae_n": list(base)}
    b = {**a, "se_n": list(base), "ae_n": list(base + 0.3)}
    diff = si.interval(a, b, "mse_n")
    assert diff.estimate == pytest.approx(-0.5 * base.mean())
    assert diff.lo < diff.estimate < diff.hi < 0.0
    ratio = si.interval(a, b, "mse_n", ratio=True)
    assert ratio.estimate == pytest.approx(0.5) and ratio.lo == pytest.approx(0.5)
    mae = si.interval(a, b, "mae_n")
    assert mae.estimate == pytest.approx(-0.3) and mae.hi == pytest.approx(-0.3)
    rmse = si.interval(a, b, "rmse_n", ratio=True)
    assert rmse.estimate == pytest.approx(np.sqrt(0.5))


def test_interval_straddles_zero_for_two_equally_good_noisy_models() -> None:
    rng = np.random.default_rng(2)
    n_seg = 80
    a = {"segment_id": list(range(n_seg)), "n": [1] * n_seg,
         "se_n": list(rng.uniform(1, 2, n_seg)), "ae_n": list(rng.uniform(1, 2, n_seg))}
    b = {**a, "se_n": list(rng.uniform(1, 2, n_seg))}
    iv = si.interval(a, b, "mse_n")
    assert iv.lo < 0.0 < iv.hi


def test_pool_seeds_averages_segment_by_segment() -> None:
    s1 = {"segment_id": [1, 2], "n": [3, 3], "se_n": [1.0, 3.0], "ae_n": [2.0, 2.0]}
    s2 = {**s1, "se_n": [3.0, 5.0], "ae_n": [4.0, 0.0]}
    pooled = si.pool_seeds([s1, s2])
    assert pooled["se_n"] == [2.0, 4.0] and pooled["ae_n"] == [3.0, 1.0]
    assert pooled["segment_id"] == [1, 2] and pooled["n"] == [3, 3]


def test_unaligned_segments_and_bad_metric_are_refused() -> None:
    a = {"segment_id": [1, 2], "n": [3, 3], "se_n": [1.0, 3.0], "ae_n": [2.0, 2.0]}
    with pytest.raises(ValueError, match="same test pairs"):
        si.interval(a, {**a, "segment_id": [1, 3]}, "mse_n")
    with pytest.raises(ValueError, match="same test pairs"):
        si.pool_seeds([a, {**a, "n": [3, 4]}])
    with pytest.raises(ValueError, match="must be one of mse_n, rmse_n, mae_n"):
        si.interval(a, a, "nll")
    with pytest.raises(ValueError, match="no seed"):
        si.pool_seeds([])
