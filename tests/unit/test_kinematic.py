"""Kinematic baselines against analytic trajectories (NED ft, s) with 0.1 ft position noise."""

from __future__ import annotations

import numpy as np
import pytest

from uam_pinn.models.kinematic import (
    Forecast,
    GaussianSpread,
    SpreadEstimator,
    constant_acceleration,
    constant_turn,
    constant_velocity,
    forecast_from_states,
    turn_rate,
)

DT = 0.005
HORIZONS = (0.5, 1.0, 5.0, 10.0)
N_T = 401  # 2 s of history


def _history(pos_fn, n: int, noise: float, seed: int) -> tuple[np.ndarray, np.ndarray]:
    """(n, N_T, 12) histories ending at t = 0 and (n, H, 3) true future positions; the
    position function takes (t, k) for trajectory k."""
    rng = np.random.default_rng(seed)
    t = (np.arange(N_T) - (N_T - 1)) * DT
    hist = np.zeros((n, N_T, 12))
    truth = np.zeros((n, len(HORIZONS), 3))
    for k in range(n):
        hist[k, :, 0:3] = pos_fn(t, k) + noise * rng.standard_normal((N_T, 3))
        truth[k] = pos_fn(np.asarray(HORIZONS), k)
    return hist, truth


def _line(t, k):
    v = np.array([120.0 * np.cos(k), 120.0 * np.sin(k), -5.0])
    return np.array([100.0, -50.0, -300.0]) + t[:, None] * v


def _accel(t, k):
    v, a = np.array([80.0, 10.0 * k, 2.0]), np.array([3.0, -2.0, 0.5])
    return t[:, None] * v + 0.5 * t[:, None] ** 2 * a


SPEED, OMEGA = 150.0, np.radians(3.0)


def _turn(t, k, omega=OMEGA):
    chi0 = 0.7 * k
    chi = chi0 + omega * t
    x = SPEED * (np.sin(chi) - np.sin(chi0)) / omega
    y = -SPEED * (np.cos(chi) - np.cos(chi0)) / omega
    return np.stack([x, y, -4.0 * t], axis=-1)


def _err(fc: Forecast, truth: np.ndarray) -> np.ndarray:
    return np.linalg.norm(fc.pos_mean - truth, axis=-1)


def test_cv_exact_on_a_straight_line():
    hist, truth = _history(_line, 8, 0.0, 0)
    fc = constant_velocity(hist, DT, HORIZONS)
    np.testing.assert_allclose(fc.pos_mean, truth, atol=1e-8)
    np.testing.assert_allclose(fc.vel_mean[0, 0], [120.0, 0.0, -5.0], atol=1e-8)
    noisy, _ = _history(_line, 8, 0.1, 1)
    # velocity fitted over 1 s: 10 s error ~ 10 * 0.1 * sqrt(12 / 200) / 1 s ~ 0.25 ft
    assert np.max(_err(constant_velocity(noisy, DT, HORIZONS), truth)[:, -1]) < 1.5


def test_ca_exact_on_constant_acceleration_and_cv_is_not():
    hist, truth = _history(_accel, 4, 0.0, 0)
    np.testing.assert_allclose(constant_acceleration(hist, DT, HORIZONS).pos_mean, truth,
                               atol=1e-7)
    fc = constant_acceleration(hist, DT, HORIZONS)
    np.testing.assert_allclose(fc.vel_mean[0, 1], [80.0 + 3.0, -2.0, 2.0 + 0.5], atol=1e-6)
    assert np.min(_err(constant_velocity(hist, DT, HORIZONS), truth)[:, -1]) > 100.0
    noisy, _ = _history(_accel, 4, 0.1, 2)
    assert np.median(_err(constant_acceleration(noisy, DT, HORIZONS), truth)[:, 1]) < 0.5


def test_ct_exact_on_a_coordinated_turn():
    hist, truth = _history(_turn, 6, 0.0, 0)
    np.testing.assert_allclose(turn_rate(hist, DT), OMEGA, rtol=1e-6)
    fc = constant_turn(hist, DT, HORIZONS)
    # noise-free: only the quadratic intercept's tiny bias on an arc remains
    assert np.max(_err(fc, truth)) < 0.02
    np.testing.assert_allclose(np.linalg.norm(fc.vel_mean[..., :2], axis=-1), SPEED, rtol=1e-7)
    noisy, truth = _history(_turn, 20, 0.1, 3)
    e_ct = _err(constant_turn(noisy, DT, HORIZONS), truth)[:, -1]
    e_cv = _err(constant_velocity(noisy, DT, HORIZONS), truth)[:, -1]
    # CV misses the turn by ~ v omega h^2 / 2 = 390 ft at 10 s; CT within a few ft
    assert np.median(e_cv) > 300.0
    assert np.median(e_ct) < 5.0


def test_ct_turn_rate_sign_and_straight_limit():
    left, _ = _history(lambda t, k: _turn(t, k, -OMEGA), 2, 0.0, 0)
    np.testing.assert_allclose(turn_rate(left, DT), -OMEGA, rtol=1e-6)
    line, truth = _history(_line, 3, 0.0, 0)
    np.testing.assert_allclose(constant_turn(line, DT, HORIZONS).pos_mean, truth, atol=1e-6)


def test_forecast_from_states_rotates_body_velocity():
    mean = np.zeros((1, 2, 12))
    mean[..., 3] = 100.0           # u
    mean[..., 11] = np.pi / 2      # psi = east
    fc = forecast_from_states(mean, np.ones((1, 2, 12)))
    np.testing.assert_allclose(fc.vel_mean[0, 0], [0.0, 100.0, 0.0], atol=1e-9)
    assert fc.pos_var.shape == (1, 2, 3) and fc.att_mean[0, 0, 2] == np.pi / 2
    with pytest.raises(ValueError):
        Forecast(pos_mean=np.zeros((2, 3, 3)), pos_var=np.zeros((2, 3, 2)))


def test_gaussian_spread_per_horizon_and_axis():
    rng = np.random.default_rng(0)
    truth = np.zeros((4000, 2, 3))
    sig = np.array([[1.0, 2.0, 0.5], [10.0, 20.0, 5.0]])
    fc = Forecast(pos_mean=rng.standard_normal(truth.shape) * sig)
    truth[:10, 1] = np.nan  # invalid horizons are skipped
    for est in SpreadEstimator:
        spread = GaussianSpread.fit(fc, truth, est)
        np.testing.assert_allclose(np.sqrt(spread.var), sig, rtol=0.05)
    out = GaussianSpread.fit(fc, truth).apply(fc)
    assert out.pos_var.shape == fc.pos_mean.shape
    np.testing.assert_allclose(out.pos_var[7], spread.var, rtol=0.1)
