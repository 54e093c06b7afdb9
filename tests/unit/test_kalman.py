"""IMM (CV + CA + coordinated turn) baseline against analytic trajectories (NED ft, s):
150 ft/s, 0.1 ft position noise and 0.05 ft/s body-velocity noise, 2 s histories at 200 Hz."""

from __future__ import annotations

from dataclasses import replace

import numpy as np

from uam_pinn.models.kalman import (
    ImmConfig,
    imm_forecast,
    imm_forecast_filterpy,
    transition,
    tune,
)
from uam_pinn.models.kinematic import constant_velocity

DT = 0.005
HORIZONS = (1.0, 5.0, 10.0)
N_T = 401
SPEED = 150.0


def _flight(omega: float, n: int, seed: int) -> tuple[np.ndarray, np.ndarray]:
    """Level coordinated turns (omega rad/s; 0 = straight) at SPEED with random headings:
    (n, N_T, 12) measured histories ending at t = 0 and (n, H, 3) true positions."""
    rng = np.random.default_rng(seed)
    t = (np.arange(N_T) - (N_T - 1)) * DT
    hist = np.zeros((n, N_T, 12))
    truth = np.zeros((n, len(HORIZONS), 3))

    def pos(tt, chi0):
        if omega == 0.0:
            return np.stack([SPEED * np.cos(chi0) * tt, SPEED * np.sin(chi0) * tt,
                             np.zeros_like(tt)], axis=-1)
        chi = chi0 + omega * tt
        return np.stack([SPEED * (np.sin(chi) - np.sin(chi0)) / omega,
                         -SPEED * (np.cos(chi) - np.cos(chi0)) / omega,
                         np.zeros_like(tt)], axis=-1)

    for k in range(n):
        chi0 = rng.uniform(-np.pi, np.pi)
        hist[k, :, 0:3] = pos(t, chi0) + 0.1 * rng.standard_normal((N_T, 3))
        hist[k, :, 3] = SPEED + 0.05 * rng.standard_normal(N_T)  # u; v = w = 0
        hist[k, :, 4:6] = 0.05 * rng.standard_normal((N_T, 2))
        hist[k, :, 11] = chi0 + omega * t                          # psi = track
        truth[k] = pos(np.asarray(HORIZONS), chi0)
    return hist, truth


def _err10(fc, truth) -> np.ndarray:
    return np.linalg.norm(fc.pos_mean[:, -1] - truth[:, -1], axis=-1)


def test_imm_beats_cv_in_a_turn():
    hist, truth = _flight(np.radians(3.0), 12, 0)
    e_imm = _err10(imm_forecast(hist, DT, HORIZONS), truth)
    e_cv = _err10(constant_velocity(hist, DT, HORIZONS), truth)
    # CV misses by ~ v omega h^2 / 2 = 390 ft; the IMM's CT mode follows the turn
    assert np.median(e_cv) > 300.0
    assert np.median(e_imm) < 0.25 * np.median(e_cv)


def test_imm_about_as_good_as_cv_on_a_straight_line():
    hist, truth = _flight(0.0, 12, 1)
    e_imm = _err10(imm_forecast(hist, DT, HORIZONS), truth)
    e_cv = _err10(constant_velocity(hist, DT, HORIZONS), truth)
    assert np.median(e_imm) < np.median(e_cv) + 1.5


def test_variance_grows_with_horizon_and_covers_straight_flight():
    hist, truth = _flight(0.0, 40, 2)
    fc = imm_forecast(hist, DT, HORIZONS)
    assert np.all(np.diff(fc.pos_var, axis=1) > 0)
    z = np.abs(fc.pos_mean - truth) / np.sqrt(fc.pos_var)
    assert np.mean(z[:, :, 0:2] < 1.96) > 0.8


def test_numpy_imm_matches_filterpy_imm_estimator():
    hist, _ = _flight(np.radians(2.0), 3, 3)
    for cfg in (ImmConfig(), replace(ImmConfig(), measure_velocity=False, rate_hz=10.0)):
        a = imm_forecast(hist, DT, HORIZONS, cfg)
        b = imm_forecast_filterpy(hist, DT, HORIZONS, cfg)
        np.testing.assert_allclose(a.pos_mean, b.pos_mean, atol=1e-5)
        np.testing.assert_allclose(a.pos_var, b.pos_var, rtol=1e-5)


def test_ct_transition_is_an_exact_turn_and_ca_carries_the_implied_turn_rate():
    w = np.radians(3.0)
    x = np.zeros(10)
    x[1], x[9] = SPEED, w  # heading north, turning right
    out = transition("ct", x[None], 10.0)[0]
    r = SPEED / w
    np.testing.assert_allclose(out[[0, 3]], [r * np.sin(w * 10), r * (1 - np.cos(w * 10))],
                               rtol=1e-9)
    np.testing.assert_allclose(np.hypot(out[1], out[4]), SPEED, rtol=1e-12)
    ca = x.copy()
    ca[5] = SPEED * w  # centripetal acceleration to the east
    np.testing.assert_allclose(transition("ca", ca[None], 0.0)[0, 9], w, rtol=1e-3)


def test_tune_picks_a_grid_point_with_the_lowest_nll():
    hist, truth = _flight(np.radians(3.0), 6, 4)
    res = tune(hist, truth, DT, HORIZONS, factors=(0.1, 10.0))
    assert len(res.grid) == 8
    nlls = [v for _, v in res.grid]
    chosen = (res.config.q_cv, res.config.q_ca, res.config.q_ct)
    assert dict(res.grid)[chosen] == min(nlls)
    assert max(nlls) > min(nlls)
