"""The coverage-precision analysis of benchmarks/recalibration_spread.py on hand-made cases: the
calibrated chance against the binomial sum, the segment bootstrap on segments whose coverage is
known, and the validation cross-fit on forecasts whose bands are right by construction."""

from __future__ import annotations

import math
import sys
from pathlib import Path

import numpy as np
import pytest

sys.path.insert(0, str(Path(__file__).resolve().parents[2] / "benchmarks"))
import recalibration_spread as rs  # noqa: E402

from uam_pinn.evaluation import forecasts as fcs  # noqa: E402
from uam_pinn.evaluation.forecast_metrics import Envelope  # noqa: E402
from uam_pinn.models import kinematic  # noqa: E402


def test_calibrated_chance_is_the_binomial_sum() -> None:
    for n in (1, 20, 57, 400):
        k_lo, k_hi = math.ceil(0.93 * n - 1e-9), math.floor(0.97 * n + 1e-9)
        want = sum(math.comb(n, k) * 0.95 ** k * 0.05 ** (n - k) for k in range(k_lo, k_hi + 1))
        assert rs.calibrated_chance(np.array([n]))[0] == pytest.approx(want, rel=1e-9), n
    # more forecasts: a calibrated band is in the target more often
    p = rs.calibrated_chance(np.array([100, 400, 1800]))
    assert p[0] < p[1] < p[2] <= 1.0


def test_segment_bootstrap_resamples_whole_segments() -> None:
    # segment 0: 3 forecasts, all covered; segment 1: 1 forecast, not covered (one horizon)
    covered = np.array([True, True, True, False])[:, None, None].repeat(3, axis=2)
    sc = rs.Scored(covered_axes=covered, valid=np.ones((4, 1), bool),
                   segment_ids=np.array([0, 0, 0, 1]))
    assert sc.coverage[0].tolist() == [0.75, 0.75, 0.75]
    boot = rs.segment_bootstrap(sc, 2000, np.random.default_rng(0))
    # two segments drawn twice: {0, 0} -> 1, {0, 1} -> 3/4, {1, 1} -> 0, in 1:2:1 proportion
    values, counts = np.unique(boot[:, 0, 0], return_counts=True)
    assert values.tolist() == [0.0, 0.75, 1.0]
    assert counts / counts.sum() == pytest.approx([0.25, 0.5, 0.25], abs=0.04)


def _calibrated_val(n_seg: int, per_seg: int, sigma_ft: float, rng) -> tuple:
    """Origins whose true position error is N(0, sigma^2) per axis, and forecasts that say
    (sigma / 2)^2: bands half as wide as they should be, which a fit must widen 4x."""
    n, n_h = n_seg * per_seg, 2
    truth = np.zeros((n, n_h, 12))
    truth[..., 0:3] = rng.normal(0.0, sigma_ft, (n, n_h, 3))
    origins = fcs.OriginSet(history=np.zeros((n, 3, 12)), truth=truth,
                            truth_vel_ned=np.zeros((n, n_h, 3)),
                            segment_ids=np.repeat(np.arange(n_seg), per_seg),
                            origin_index=np.arange(n), regime=np.array(["hover"] * n, object),
                            accel=np.zeros(n))
    fc = kinematic.Forecast(pos_mean=np.zeros((n, n_h, 3)),
                            pos_var=np.full((n, n_h, 3), (sigma_ft / 2.0) ** 2))
    cv_err = np.full((n, n_h), 1e6)  # constant velocity far off: the ratio rule never fires
    return origins, fc, cv_err


def test_cross_fit_recovers_the_level_and_its_spread_shrinks_with_data() -> None:
    """Bands half as wide as the errors (raw coverage P(|Z| < 0.98) = 0.67): fitted on one
    half, the other half is covered 95 % on average; ten times the segments, a spread over the
    halvings well under half as wide."""
    env = Envelope(max_speed_fps=1e9)
    spread = []
    for n_seg in (20, 200):
        origins, fc, cv_err = _calibrated_val(n_seg, 10, 3.0, np.random.default_rng(n_seg))
        raw = rs.scored(fc, origins, cv_err, env, 0.95).coverage
        assert raw == pytest.approx(np.full((2, 3), 0.673), abs=0.06)
        cf = rs.cross_fit(fc, origins, cv_err, env, 0.95, 20, np.random.default_rng(0))
        assert cf.shape == (40, 2, 3)
        assert cf.mean() == pytest.approx(0.95, abs=0.01)
        spread.append(np.percentile(cf, 97.5) - np.percentile(cf, 2.5))
    assert spread[1] < spread[0] / 2, spread


def test_take_keeps_every_field_of_the_chosen_origins() -> None:
    fc = kinematic.Forecast(pos_mean=np.arange(12.0).reshape(2, 2, 3),
                            pos_var=np.ones((2, 2, 3)), pos_var_epistemic=np.zeros((2, 2, 3)))
    one = rs.take(fc, np.array([1]))
    assert one.pos_mean.tolist() == [fc.pos_mean[1].tolist()]
    assert one.pos_var.shape == (1, 2, 3) and one.pos_var_epistemic.shape == (1, 2, 3)
    assert one.vel_mean is None and one.pos_var_aleatoric is None
