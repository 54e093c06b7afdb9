"""Post-hoc variance recalibration: the factor recovers a known miscalibration, coverage on
fresh data reaches the level, diverged forecasts are skipped, means are untouched."""

from __future__ import annotations

import numpy as np
import pytest

from uam_pinn.evaluation.recalibration import VarianceScale
from uam_pinn.models.kinematic import Forecast


def _forecast(n: int, sigma_pred: np.ndarray, sigma_true: np.ndarray, seed: int):
    """Zero-mean forecasts claiming ``sigma_pred`` (H, 3) whose errors have ``sigma_true``."""
    rng = np.random.default_rng(seed)
    h = sigma_pred.shape[0]
    truth = rng.standard_normal((n, h, 3)) * sigma_true
    var = np.broadcast_to(sigma_pred ** 2, (n, h, 3)).copy()
    return Forecast(pos_mean=np.zeros((n, h, 3)), pos_var=var, pos_var_aleatoric=var.copy()), truth


def _coverage(fc: Forecast, truth: np.ndarray) -> np.ndarray:
    return (np.abs(fc.pos_mean - truth) <= 1.959964 * np.sqrt(fc.pos_var)).mean(axis=0)


def test_factor_recovers_a_known_miscalibration_and_fixes_coverage() -> None:
    pred = np.array([[1.0, 1.0, 2.0], [3.0, 3.0, 1.0]])
    true = np.array([[2.0, 0.5, 2.0], [3.0, 6.0, 0.25]])     # factors 4, 0.25, 1 / 1, 4, 1/16
    fc, truth = _forecast(40_000, pred, true, seed=1)
    scale = VarianceScale.fit(fc, truth)
    np.testing.assert_allclose(scale.factor, (true / pred) ** 2, rtol=0.05)
    fresh, fresh_truth = _forecast(40_000, pred, true, seed=2)
    raw = _coverage(fresh, fresh_truth)
    assert raw.min() < 0.7 and raw.max() > 0.99            # miscalibrated before
    fixed = scale.apply(fresh)
    np.testing.assert_allclose(_coverage(fixed, fresh_truth), 0.95, atol=0.006)
    np.testing.assert_array_equal(fixed.pos_mean, fresh.pos_mean)
    np.testing.assert_allclose(fixed.pos_var_aleatoric, fresh.pos_var_aleatoric * scale.factor)


def test_diverged_and_invalid_origins_are_skipped() -> None:
    pred = np.ones((1, 3))
    fc, truth = _forecast(20_000, pred, 2 * pred, seed=3)
    truth[:500] = np.nan                                     # horizon not valid there
    mean = fc.pos_mean.copy()
    mean[500:700] = np.inf                                   # diverged forecasts
    fc = Forecast(pos_mean=mean, pos_var=fc.pos_var)
    np.testing.assert_allclose(VarianceScale.fit(fc, truth).factor, 4.0, rtol=0.06)


def test_refusals() -> None:
    with pytest.raises(ValueError, match="probabilistic"):
        VarianceScale.fit(Forecast(pos_mean=np.zeros((3, 1, 3))), np.zeros((3, 1, 3)))
    fc, truth = _forecast(10, np.ones((2, 3)), np.ones((2, 3)), seed=0)
    truth[:, 1] = np.nan
    with pytest.raises(ValueError, match="no finite validation forecast"):
        VarianceScale.fit(fc, truth)
    with pytest.raises(ValueError, match="level"):
        VarianceScale.fit(fc, np.zeros_like(truth), level=1.0)
    scale = VarianceScale(factor=np.ones((3, 3)), level=0.95)
    with pytest.raises(ValueError, match="horizons"):
        scale.apply(fc)
