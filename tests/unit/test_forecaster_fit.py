"""The forecaster's history line fit (``FeatureConfig.history_fit_s``, models.forecaster
``fit_weights`` / ``causal_fit`` / ``subsample``): analytic cases, noise, the same buffers in
training and at inference, equivariance, and the history it needs."""

from __future__ import annotations

import numpy as np
import pandas as pd
import pytest
from test_forecaster import DT, random_forecaster, transform, turning_history

from uam_pinn.data.schema import STATES
from uam_pinn.models import forecaster as fc
from uam_pinn.models.forecaster import FeatureConfig, ForecastInputError, Forecaster
from uam_pinn.training import forecaster as tf

FIT = FeatureConfig(history_fit_s=0.2)  # 41 samples per fit


@pytest.mark.parametrize("n", [2, 5, 41])
def test_fit_weights_reproduce_a_line_and_cut_white_noise_as_derived(n: int) -> None:
    w = fit_weights = fc.fit_weights(n)
    t = np.arange(n) - (n - 1.0)  # newest sample at t = 0
    assert w.sum() == pytest.approx(1.0, abs=1e-12)
    assert w @ (3.0 + 2.0 * t) == pytest.approx(3.0, abs=1e-12)   # the line's value at t = 0
    assert w @ t == pytest.approx(0.0, abs=1e-12)
    # least squares: the weights are the first row of the normal-equation solution
    X = np.stack([np.ones(n), t], 1)
    np.testing.assert_allclose(fit_weights, np.linalg.solve(X.T @ X, X.T)[0], atol=1e-12)
    # white noise: std factor sqrt(2 (2n - 1) / (n (n + 1))), measured on 200,000 draws
    noise = np.random.default_rng(n).standard_normal((200_000, n))
    factor = np.sqrt(2 * (2 * n - 1) / (n * (n + 1)))
    assert np.std(noise @ w) == pytest.approx(factor, rel=0.01)


def test_fit_of_a_straight_flight_is_its_truth_and_cuts_the_noise() -> None:
    # Straight climbing flight: every state linear in time. The line fit of the noisy
    # measurements at each buffered time estimates the true state there without lag, with
    # the noise cut to sqrt(2 * 81 / (41 * 42)) = 0.31 of the raw samples'.
    t = np.arange(241) * DT
    truth = np.zeros((241, 12))
    truth[:, 0], truth[:, 1], truth[:, 2] = 1000 + 80 * t, -500 + 30 * t, -300 - 5 * t
    truth[:, 3], truth[:, 11] = 85.0, 0.36 + 0.05 * t
    exact = fc.subsample(truth[None], FIT)[0]
    np.testing.assert_allclose(exact, truth[240 - 20 * np.arange(10, -1, -1)], atol=1e-9)
    rng = np.random.default_rng(0)
    noisy = truth[None] + 0.1 * rng.standard_normal((4000, 241, 12))
    fitted = fc.subsample(noisy, FIT)
    raw = fc.subsample(noisy, FeatureConfig())
    ratio = np.std(fitted - exact) / np.std(raw - exact)
    assert ratio == pytest.approx(np.sqrt(2 * 81 / (41 * 42)), rel=0.02)


def test_history_needs_the_fit_window_too() -> None:
    assert FeatureConfig().n_samples == 201
    assert FIT.n_samples == 241 and FIT.fit_samples == 41
    hist = turning_history(1, seconds=1.1, seed=1)  # 221 samples
    with pytest.raises(ForecastInputError, match=r"at least 241 .* plus 0.2 s for its line fit"):
        fc.subsample(hist, FIT)


@pytest.mark.parametrize("bad", [-0.1, 0.0123, float("nan"), True])
def test_bad_fit_window_refused(bad) -> None:
    with pytest.raises(ValueError, match="history_fit_s"):
        FeatureConfig(history_fit_s=bad)


def test_training_sequences_hold_the_buffers_inference_builds() -> None:
    # build_sequences fits whole segments (causal_fit), subsample only the buffered samples:
    # the features of each training sequence equal those of the history ending at its origin.
    hist = turning_history(1, seconds=4.0, seed=3)[0]
    n = len(hist)
    d = {"segment_id": np.zeros(n, int), "t": np.arange(n) * DT}
    for j, s in enumerate(STATES):
        d[s], d[f"{s}_true"] = hist[:, j], hist[:, j]
    seq = tf.build_sequences(pd.DataFrame(d), FIT, unroll=1, origins_stride_s=0.5)
    first = FIT.n_samples - 1  # the first origin: the history window and its fit exist
    origins = first + 100 * np.arange(len(seq))
    assert origins[-1] + FIT.stride < n <= origins[-1] + 100 + FIT.stride
    want = fc.features(np.stack([hist[o - first:o + 1] for o in origins]), FIT)
    got = fc.buffer_features(seq.buffer.double()).numpy()
    np.testing.assert_allclose(got, want, atol=2e-5)  # float32 storage
    # and not the raw samples' features
    raw = fc.features(np.stack([hist[o - 200:o + 1] for o in origins]), FeatureConfig())
    assert np.abs(got - raw).max() > 1e-3


@pytest.mark.parametrize("angle", [0.0, 2.2])
def test_forecast_with_the_fit_stays_equivariant(angle: float) -> None:
    base = random_forecaster()
    model = Forecaster(FeatureConfig(history_fit_s=0.2, kinematic_prior=True), base.net,
                       base.head, base.norm)
    hist = turning_history(3, seconds=1.5, seed=9)
    a = model.rollout(hist, [1.0, 5.0], np.random.default_rng(2))
    b = model.rollout(transform(hist, angle, (5000.0, -5000.0)), [1.0, 5.0],
                      np.random.default_rng(2))
    want = transform(a.mean, angle, (5000.0, -5000.0))
    np.testing.assert_allclose(b.mean[..., 0:3], want[..., 0:3], rtol=0, atol=1e-6)
    np.testing.assert_allclose(b.mean[..., 3:], want[..., 3:], rtol=0, atol=1e-9)
    plain = Forecaster(FeatureConfig(kinematic_prior=True), base.net, base.head, base.norm)
    assert np.abs(plain.rollout(hist, [1.0], sample_aleatoric=False).mean
                  - model.rollout(hist, [1.0], sample_aleatoric=False).mean).max() > 1e-4
