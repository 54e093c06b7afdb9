"""Tests for one-step evaluation, uncertainty scoring and recursive rollouts.

Covers ``uam_pinn.evaluation.uncertainty`` (log score, CRPS, coverage, calibration, sigma/error rank
correlation), ``uam_pinn.evaluation.onestep`` (pairs, point errors, EoM residual, uncertainty and sigma
profiles), ``uam_pinn.evaluation.rollout`` (rollouts, horizon metrics), ``ensemble_moments`` and
``evaluation.finite_or_none``.

References are independent of the code under test: closed forms written out with scipy's
normal cdf/pdf, Monte Carlo estimates, draws from a known Gaussian, hand-written loops, a fine
RK4 integration of the equations of motion, and analytic systems (a linear map, straight
flight) whose exact trajectories are known.

Units: ft, ft/s, rad/s, rad. State order: x y z u v w p q r phi theta psi.
"""

from __future__ import annotations

import json
import math

import numpy as np
import pandas as pd
import pytest
from scipy import stats

from uam_pinn.data.schema import FORCES_MOMENTS, STATE_DOTS, STATES, UNITS
from uam_pinn.evaluation import uncertainty
from uam_pinn.evaluation.onestep import (
    EVAL_COLUMNS,
    EvalPairs,
    eval_pairs,
    physics_residual,
    point_metrics,
    sigma_profile,
    uncertainty_metrics,
)
from uam_pinn.evaluation.rollout import (
    Rollout,
    final_position_error,
    horizon_metrics,
    rollout,
    segment_starts_and_truth,
)
from uam_pinn.evaluation.suite import finite_or_none
from uam_pinn.models.naive import ConstantVelocity, Persistence
from uam_pinn.models.predictor import Prediction, Predictor, ensemble_moments
from uam_pinn.physics.eom import state_derivative
from uam_pinn.sim.vehicle import LiftCruiseVehicle

Z95 = 1.959963984540054  # standard normal 0.975 quantile


# --------------------------------------------------------------------------- log score, CRPS

def _nll_closed(m: float, s: float, y: float) -> float:
    return 0.5 * math.log(2.0 * math.pi * s * s) + (y - m) ** 2 / (2.0 * s * s)


def _crps_closed(m: float, s: float, y: float) -> float:
    z = (y - m) / s
    cdf = 0.5 * (1.0 + math.erf(z / math.sqrt(2.0)))
    pdf = math.exp(-0.5 * z * z) / math.sqrt(2.0 * math.pi)
    return s * (z * (2.0 * cdf - 1.0) + 2.0 * pdf - 1.0 / math.sqrt(math.pi))


SCALAR_CASES = [(0.0, 1.0, 0.0), (0.0, 1.0, 1.5), (2.0, 0.5, 1.0), (-3.0, 4.0, 5.0),
                (10.0, 0.01, 10.02)]


@pytest.mark.parametrize("m,s,y", SCALAR_CASES)
def test_nll_and_crps_match_closed_forms(m, s, y):
    a = lambda v: np.array([v])  # noqa: E731
    assert uncertainty.gaussian_nll(a(m), a(s), a(y)) == pytest.approx(_nll_closed(m, s, y),
                                                                      rel=1e-10, abs=1e-12)
    assert uncertainty.crps(a(m), a(s), a(y)) == pytest.approx(_crps_closed(m, s, y),
                                                              rel=1e-8, abs=1e-12)


def test_nll_and_crps_are_means_over_elements():
    mu = np.array([[m for m, _, _ in SCALAR_CASES]])
    sg = np.array([[s for _, s, _ in SCALAR_CASES]])
    y = np.array([[v for _, _, v in SCALAR_CASES]])
    assert uncertainty.gaussian_nll(mu, sg, y) == pytest.approx(
        np.mean([_nll_closed(*c) for c in SCALAR_CASES]), rel=1e-10)
    assert uncertainty.crps(mu, sg, y) == pytest.approx(
        np.mean([_crps_closed(*c) for c in SCALAR_CASES]), rel=1e-8)


@pytest.mark.parametrize("m,s,y", [(0.0, 1.0, 0.3), (1.0, 2.0, -2.5), (0.0, 0.2, 1.0)])
def test_crps_matches_monte_carlo(m, s, y):
    """CRPS = E|X - y| - 0.5 E|X - X'| with X, X' independent draws of N(m, s^2)."""
    rng = np.random.default_rng(11)
    n = 200_000
    x, x2 = rng.normal(m, s, n), rng.normal(m, s, n)
    terms = np.abs(x - y) - 0.5 * np.abs(x - x2)
    est, se = terms.mean(), terms.std(ddof=1) / math.sqrt(n)
    got = uncertainty.crps(np.array([m]), np.array([s]), np.array([y]))
    assert abs(got - est) < 4.0 * se, (got, est, se)


def test_nll_matches_monte_carlo_expectation():
    """For y ~ N(m, s^2) the expected log score is 0.5 log(2 pi e s^2)."""
    rng = np.random.default_rng(12)
    n, s = 200_000, 0.7
    y = rng.normal(1.0, s, n)
    expected = 0.5 * math.log(2.0 * math.pi * math.e * s * s)
    # per-sample log score variance is 0.5 (chi^2_1 / 2): se = sqrt(0.5 / n)
    got = uncertainty.gaussian_nll(np.full(n, 1.0), np.full(n, s), y)
    assert abs(got - expected) < 4.0 * math.sqrt(0.5 / n)


# --------------------------------------------------------------------------- coverage, calibration

def test_interval_z_is_normal_quantile():
    assert uncertainty.interval_z(0.95) == pytest.approx(Z95, rel=1e-12)
    assert uncertainty.interval_z(0.5) == pytest.approx(0.6744897501960817, rel=1e-12)
    for bad in (0.0, 1.0, -0.1, 1.5):
        with pytest.raises(ValueError):
            uncertainty.interval_z(bad)


def test_calibrated_gaussian_covers_nominally():
    rng = np.random.default_rng(21)
    n = 100_000
    mu = rng.normal(0.0, 3.0, (n // 4, 4))
    sigma = rng.uniform(0.1, 2.0, mu.shape)  # heteroscedastic, but known exactly
    y = mu + sigma * rng.standard_normal(mu.shape)
    cov, width = uncertainty.coverage(mu, sigma, y, 0.95)
    se = math.sqrt(0.95 * 0.05 / n)
    assert abs(cov - 0.95) < 3.0 * se, cov
    assert width == pytest.approx(2.0 * Z95 * sigma.mean(), rel=1e-10)

    levels = [0.1, 0.25, 0.5, 0.68, 0.8, 0.9, 0.95, 0.99]
    curve = uncertainty.calibration_curve(mu, sigma, y, levels)
    assert list(curve) == [f"{lv:g}" for lv in levels]
    for lv in levels:
        se = math.sqrt(lv * (1.0 - lv) / n)
        assert abs(curve[f"{lv:g}"] - lv) < 4.0 * se, (lv, curve[f"{lv:g}"])

    # an over-confident model (half the true sigma): P(|Z| <= 1.96 / 2) = 0.6729
    cov_half, width_half = uncertainty.coverage(mu, sigma / 2.0, y, 0.95)
    expected_half = 2.0 * stats.norm.cdf(Z95 / 2.0) - 1.0
    assert abs(cov_half - expected_half) < 4.0 * math.sqrt(0.68 * 0.32 / n)
    assert cov_half < 0.7
    assert width_half == pytest.approx(width / 2.0, rel=1e-10)


def test_width_95_of_constant_sigma():
    sigma = 0.37
    y = np.linspace(-1, 1, 50)
    _, width = uncertainty.coverage(np.zeros(50), np.full(50, sigma), y, 0.95)
    assert width == pytest.approx(2.0 * 1.959964 * sigma, rel=1e-6)


def test_coverage_counts_by_hand():
    mu = np.zeros(4)
    sigma = np.ones(4)
    y = np.array([0.5, -1.9, 2.0, -3.0])  # inside, inside, outside, outside at 95 %
    assert uncertainty.coverage(mu, sigma, y, 0.95)[0] == pytest.approx(0.5)
    with pytest.raises(ValueError):
        uncertainty.coverage(mu, -sigma, y)
    with pytest.raises(ValueError):
        uncertainty.coverage(mu, sigma[:3], y)


# --------------------------------------------------------------------------- sigma vs |error|

def test_spearman_positive_when_errors_scale_with_sigma():
    rng = np.random.default_rng(31)
    n = 4000
    sigma = rng.uniform(0.05, 3.0, (n, 3))
    mu = rng.normal(0.0, 1.0, (n, 3))
    y = mu + sigma * rng.standard_normal((n, 3))
    rho = uncertainty.sigma_error_spearman(mu, sigma, y)
    assert rho > 0.3, rho


def test_spearman_zero_when_sigma_unrelated():
    rng = np.random.default_rng(32)
    n = 4000
    sigma = rng.uniform(0.05, 3.0, (n, 3))
    mu = np.zeros((n, 3))
    y = rng.standard_normal((n, 3))  # error independent of sigma
    assert abs(uncertainty.sigma_error_spearman(mu, sigma, y)) < 0.06


def test_spearman_is_per_column_not_pooled():
    """Columns with scales 1, 10, 100, 1000 in both sigma and error, no relation inside a
    column: pooled it would be strongly positive, per column it is ~0."""
    rng = np.random.default_rng(33)
    n = 3000
    scale = 10.0 ** np.arange(4)
    sigma = rng.uniform(0.5, 1.5, (n, 4)) * scale
    y = rng.standard_normal((n, 4)) * scale
    mu = np.zeros_like(y)
    pooled = stats.spearmanr(sigma.ravel(), np.abs(y).ravel()).statistic
    assert pooled > 0.5  # the trap the per-column rule avoids
    assert abs(uncertainty.sigma_error_spearman(mu, sigma, y)) < 0.06


def test_spearman_equals_mean_of_column_rank_correlations():
    rng = np.random.default_rng(34)
    sigma = rng.uniform(0.1, 1.0, (30, 3))
    y = rng.normal(0.0, 1.0, (30, 3)) * sigma ** 0.5
    mu = np.zeros_like(y)
    sigma[:, 2] = 0.4  # constant column: skipped
    rhos = []
    for j in range(2):
        a, b = stats.rankdata(sigma[:, j]), stats.rankdata(np.abs(y[:, j]))
        rhos.append(np.corrcoef(a, b)[0, 1])
    assert uncertainty.sigma_error_spearman(mu, sigma, y) == pytest.approx(np.mean(rhos),
                                                                            rel=1e-10)
    assert math.isnan(uncertainty.sigma_error_spearman(mu[:, 2:], sigma[:, 2:], y[:, 2:]))


# --------------------------------------------------------------------------- ensemble variance

def test_ensemble_moments_sum_to_mixture_variance():
    rng = np.random.default_rng(41)
    m_, n_ = 5, 7
    means = rng.normal(0.0, 2.0, (m_, n_, 12))
    variances = rng.uniform(0.01, 1.5, (m_, n_, 12))
    pred = ensemble_moments(means, variances)
    e_mu = sum(means[m] for m in range(m_)) / m_
    second = sum(variances[m] + means[m] ** 2 for m in range(m_)) / m_
    mixture_var = second - e_mu ** 2
    np.testing.assert_allclose(pred.mean, e_mu, rtol=1e-12)
    np.testing.assert_allclose(pred.total_var, mixture_var, rtol=1e-10, atol=1e-12)
    np.testing.assert_allclose(pred.aleatoric_var, sum(variances) / m_, rtol=1e-12)
    pop_var = sum((means[m] - e_mu) ** 2 for m in range(m_)) / m_  # population, not ddof=1
    np.testing.assert_allclose(pred.epistemic_var, pop_var, rtol=1e-10, atol=1e-14)
    assert pred.probabilistic

    # mixture variance also from Monte Carlo on one element
    draws = 200_000
    comp = rng.integers(0, m_, draws)
    x = means[comp, 3, 5] + np.sqrt(variances[comp, 3, 5]) * rng.standard_normal(draws)
    assert pred.total_var[3, 5] == pytest.approx(x.var(), rel=0.02)


def test_ensemble_moments_single_member_and_mean_only():
    rng = np.random.default_rng(42)
    means = rng.normal(size=(1, 4, 12))
    pred = ensemble_moments(means, None)
    assert pred.epistemic_var is None and pred.aleatoric_var is None
    assert pred.total_var is None and not pred.probabilistic
    pred = ensemble_moments(rng.normal(size=(3, 4, 12)), None)
    assert pred.aleatoric_var is None and pred.epistemic_var is not None
    np.testing.assert_array_equal(pred.total_var, pred.epistemic_var)


def test_uncertainty_metrics_kinds():
    rng = np.random.default_rng(43)
    n = 300
    half = np.linspace(1.0, 12.0, 12)
    truth = rng.normal(0.0, 1.0, (n, 12)) * half
    means = truth[None] + rng.normal(0.0, 0.1, (4, n, 12)) * half
    variances = np.full((4, n, 12), 0.05) * half ** 2
    levels = [0.5, 0.9]
    ens = ensemble_moments(means, variances)
    out = uncertainty_metrics(ens, truth, half, levels)
    assert set(out) == {"combined", "aleatoric", "epistemic"}
    for s in out.values():
        assert set(s) == {"nll_n", "crps_n", "coverage_95", "width_95_n",
                          "sigma_error_spearman", "calibration"}
        assert set(s["calibration"]) == {"0.5", "0.9"}
    # scored in normalised units: the aleatoric width is 2 z sqrt(0.05) whatever the half-range
    assert out["aleatoric"]["width_95_n"] == pytest.approx(2.0 * Z95 * math.sqrt(0.05), rel=1e-10)
    sig_c = np.sqrt(ens.total_var) / half
    assert out["combined"]["width_95_n"] == pytest.approx(2.0 * Z95 * sig_c.mean(), rel=1e-10)
    assert out["combined"]["nll_n"] == pytest.approx(
        np.mean(0.5 * np.log(2 * np.pi * sig_c ** 2)
                + ((ens.mean - truth) / half) ** 2 / (2 * sig_c ** 2)), rel=1e-9)

    single = Prediction(truth + 0.1, aleatoric_var=rng.uniform(0.1, 0.3, (n, 12)))
    out = uncertainty_metrics(single, truth, half, levels)
    assert set(out) == {"combined", "aleatoric"}
    assert out["combined"] == out["aleatoric"]
    assert uncertainty_metrics(Prediction(truth), truth, half, levels) == {}


# --------------------------------------------------------------------------- point metrics

def test_point_metrics_by_hand():
    rng = np.random.default_rng(51)
    n = 5
    truth = rng.normal(size=(n, 12)) * 10
    err = rng.normal(size=(n, 12))
    mean = truth + err
    half = np.arange(1.0, 13.0)
    out = point_metrics(mean, truth, half)

    sq = [[(err[i, j] / half[j]) ** 2 for j in range(12)] for i in range(n)]
    mse = sum(sum(r) for r in sq) / (12 * n)
    mae = sum(abs(err[i, j] / half[j]) for i in range(n) for j in range(12)) / (12 * n)
    pos = [math.sqrt(err[i, 0] ** 2 + err[i, 1] ** 2 + err[i, 2] ** 2) for i in range(n)]
    assert out["mse_n"] == pytest.approx(mse, rel=1e-12)
    assert out["rmse_n"] == pytest.approx(math.sqrt(mse), rel=1e-12)
    assert out["mae_n"] == pytest.approx(mae, rel=1e-12)
    assert out["position_error_ft_mean"] == pytest.approx(sum(pos) / n, rel=1e-12)
    assert out["position_error_ft_rms"] == pytest.approx(
        math.sqrt(sum(p * p for p in pos) / n), rel=1e-12)

    assert list(out["per_state"]) == list(STATES)
    for j, name in enumerate(STATES):
        ps = out["per_state"][name]
        col = [err[i, j] for i in range(n)]
        assert ps["mse_n"] == pytest.approx(sum((c / half[j]) ** 2 for c in col) / n, rel=1e-12)
        assert ps["rmse_n"] == pytest.approx(math.sqrt(ps["mse_n"]), rel=1e-12)
        assert ps["mae_n"] == pytest.approx(sum(abs(c) for c in col) / n / half[j], rel=1e-12)
        assert ps["rmse"] == pytest.approx(math.sqrt(sum(c * c for c in col) / n), rel=1e-12)
        assert ps["mae"] == pytest.approx(sum(abs(c) for c in col) / n, rel=1e-12)
        assert ps["unit"] == UNITS[name]
    assert out["per_state"]["x"]["unit"] == "ft"
    assert out["per_state"]["u"]["unit"] == "ft/s"
    assert out["per_state"]["q"]["unit"] == "rad/s"
    assert out["per_state"]["psi"]["unit"] == "rad"


def test_point_metrics_position_only_error():
    truth = np.zeros((2, 12))
    mean = truth.copy()
    mean[0, :3] = (3.0, 4.0, 0.0)  # 5 ft
    mean[1, :3] = (1.0, 2.0, 2.0)  # 3 ft
    out = point_metrics(mean, truth, np.ones(12))
    assert out["position_error_ft_mean"] == pytest.approx(4.0)
    assert out["position_error_ft_rms"] == pytest.approx(math.sqrt((25 + 9) / 2))
    assert out["per_state"]["u"]["rmse"] == 0.0


# --------------------------------------------------------------------------- physics residual

BODY = LiftCruiseVehicle().body


def _flight_states(n: int, seed: int) -> tuple[np.ndarray, np.ndarray]:
    rng = np.random.default_rng(seed)
    s = np.zeros((n, 12))
    s[:, 0:3] = rng.uniform(-500, 500, (n, 3))
    s[:, 3] = rng.uniform(20, 150, n)
    s[:, 4:6] = rng.uniform(-10, 10, (n, 2))
    s[:, 6:9] = rng.uniform(-0.5, 0.5, (n, 3))
    s[:, 9:11] = rng.uniform(-0.3, 0.3, (n, 2))
    s[:, 11] = rng.uniform(-3, 3, n)
    fm = np.column_stack([rng.uniform(-500, 500, n), rng.uniform(-200, 200, n),
                          rng.uniform(-7000, -4000, n), rng.uniform(-3000, 3000, (n, 3))])
    return s, fm


def _rk4(s: np.ndarray, fm: np.ndarray, h: float, substeps: int = 50) -> np.ndarray:
    dt = h / substeps
    for _ in range(substeps):
        k1 = state_derivative(s, fm, BODY)
        k2 = state_derivative(s + 0.5 * dt * k1, fm, BODY)
        k3 = state_derivative(s + 0.5 * dt * k2, fm, BODY)
        k4 = state_derivative(s + dt * k3, fm, BODY)
        s = s + dt / 6.0 * (k1 + 2 * k2 + 2 * k3 + k4)
    return s


def test_physics_residual_near_zero_for_exact_integration():
    s, fm = _flight_states(6, 61)
    sdot = state_derivative(s, fm, BODY)
    std = np.array([50.0, 50, 10, 5, 3, 4, 0.3, 0.2, 0.25, 0.1, 0.1, 0.1])
    h = 1e-3
    exact = physics_residual(s, _rk4(s, fm, h), sdot, fm, h, BODY, std)
    wrong = physics_residual(s, s.copy(), sdot, fm, h, BODY, std)
    for key in ("rms_trans", "rms_rot"):
        assert wrong[key] > 1e-3
        assert exact[key] < 1e-4 * wrong[key], (key, exact, wrong)

    # persistence: r = -sdot (the two derivative terms coincide), scaled by the std
    res = -sdot / std
    assert wrong["rms_trans"] == pytest.approx(np.sqrt(np.mean(res[:, 3:6] ** 2)), rel=1e-10)
    assert wrong["rms_rot"] == pytest.approx(np.sqrt(np.mean(res[:, 6:9] ** 2)), rel=1e-10)


def test_physics_residual_is_second_order_in_step():
    s, fm = _flight_states(6, 62)
    sdot = state_derivative(s, fm, BODY)
    ones = np.ones(12)
    r = [physics_residual(s, _rk4(s, fm, h), sdot, fm, h, BODY, ones) for h in (0.02, 0.01)]
    for key in ("rms_trans", "rms_rot"):
        ratio = r[0][key] / r[1][key]
        assert 3.5 < ratio < 4.5, (key, ratio)


# --------------------------------------------------------------------------- rollouts

class LinearModel(Predictor):
    """s_{t+h} = A^h s_t: an oracle of the system s_{j+1} = A s_j."""

    def __init__(self, a: np.ndarray, horizon_steps: int) -> None:
        self.name = "linear"
        self.horizon_steps = horizon_steps
        self.a_h = np.linalg.matrix_power(a, horizon_steps)

    def predict(self, states):
        return Prediction(states @ self.a_h.T)


def _stable_matrix(seed: int) -> np.ndarray:
    rng = np.random.default_rng(seed)
    q, _ = np.linalg.qr(rng.normal(size=(12, 12)))
    return 0.999 * q  # rotation-like, slowly contracting


def test_oracle_rollout_has_zero_error():
    a = _stable_matrix(71)
    h, n_seg, t_len = 2, 3, 41
    rng = np.random.default_rng(72)
    s0 = rng.normal(0.0, 100.0, (n_seg, 12))
    truth = np.empty((n_seg, t_len, 12))
    truth[:, 0] = s0
    for j in range(1, t_len):
        truth[:, j] = truth[:, j - 1] @ a.T
    model = LinearModel(a, h)
    roll = rollout(model, s0, (t_len - 1) // h)
    assert roll.std is None
    assert roll.mean.shape == (n_seg, 21, 12)
    np.testing.assert_allclose(roll.mean, truth[:, ::h], rtol=0, atol=1e-9)
    hm = horizon_metrics(roll, truth, h, 0.005, [0.01, 0.05, 0.1, 0.2])
    assert set(hm["position_error_ft_median"]) == {"0.01", "0.05", "0.1", "0.2"}
    for key in hm["position_error_ft_median"]:
        assert hm["position_error_ft_median"][key] < 1e-9
        assert hm["position_error_ft_mean"][key] < 1e-9
    assert hm["diverged"] == 0
    assert "band_coverage_95" not in hm
    assert np.all(final_position_error(roll, truth, h) < 1e-9)


def _straight_flight(n_seg: int, t_len: int, dt: float, speed_scale=None) -> np.ndarray:
    """Straight, unaccelerated flight at zero attitude: x advances by u dt per sample."""
    scale = np.ones(n_seg) if speed_scale is None else np.asarray(speed_scale, float)
    s0 = np.zeros((n_seg, 12))
    s0[:, 0] = np.arange(n_seg) * 100.0
    s0[:, 2] = -300.0
    s0[:, 3] = 80.0 + 10.0 * np.arange(n_seg)
    j = np.arange(t_len)
    truth = np.repeat(s0[:, None], t_len, axis=1)
    truth[:, :, 0] += (scale * s0[:, 3])[:, None] * dt * j[None]
    return truth


def test_constant_velocity_exact_and_persistence_stays_put():
    dt, h = 0.005, 2
    truth = _straight_flight(3, 41, dt)
    s0 = truth[:, 0]
    roll = rollout(ConstantVelocity(dt, h), s0, 20)
    np.testing.assert_allclose(roll.mean, truth[:, ::h], rtol=0, atol=1e-9)
    hm = horizon_metrics(roll, truth, h, dt, [0.05, 0.1, 0.2])
    assert max(hm["position_error_ft_median"].values()) < 1e-9

    still = rollout(Persistence(h), s0, 20)
    assert still.std is None
    for k in range(21):
        np.testing.assert_array_equal(still.mean[:, k], s0)
    hm = horizon_metrics(still, truth, h, dt, [0.1])
    expected = np.median([u * 0.1 for u in s0[:, 3]])  # distance flown in 0.1 s
    assert hm["position_error_ft_median"]["0.1"] == pytest.approx(expected, rel=1e-12)


class ScaledVelocityEnsemble(Predictor):
    """M members of dead reckoning at zero attitude; member m flies (1 + 0.01 m) times the
    body velocity. Optionally member ``nan_member`` returns NaN for segment ``nan_row`` from
    its ``nan_step``-th call on."""

    def __init__(self, dt: float, horizon_steps: int, members: int,
                 nan_member: int | None = None, nan_row: int = 0, nan_step: int = 1,
                 nan_value: float = np.nan, nan_column: int | None = None) -> None:
        self.name = "scaled_ensemble"
        self.dt, self.horizon_steps, self.n_members = dt, horizon_steps, members
        self.factors = 1.0 + 0.01 * np.arange(members)
        self.nan_member, self.nan_row, self.nan_step = nan_member, nan_row, nan_step
        self.nan_value, self.nan_column = nan_value, nan_column
        self.calls = 0

    def _advance(self, s: np.ndarray, factor: float) -> np.ndarray:
        out = np.array(s, dtype=np.float64, copy=True)
        out[..., 0:3] += self.horizon_steps * self.dt * factor * s[..., 3:6]
        return out

    def predict(self, states):
        means = np.stack([self._advance(states, f) for f in self.factors])
        return ensemble_moments(means, None)

    def step(self, states):
        assert states.shape[0] == self.n_members
        self.calls += 1
        out = np.stack([self._advance(states[m], f) for m, f in enumerate(self.factors)])
        if self.nan_member is not None and self.calls >= self.nan_step:
            if self.nan_column is None:
                out[self.nan_member, self.nan_row] = self.nan_value
            else:
                out[self.nan_member, self.nan_row, self.nan_column] = self.nan_value
        return out


def test_ensemble_rollout_mean_std_and_band():
    dt, h, m_ = 0.005, 2, 3
    # segment 1 really flies 10 % faster than its recorded body velocity says: outside the band
    truth = _straight_flight(3, 41, dt, speed_scale=[1.0, 1.10, 1.0])
    s0 = truth[:, 0]
    model = ScaledVelocityEnsemble(dt, h, m_)
    roll = rollout(model, s0, 20)
    assert roll.std is not None and roll.std.shape == roll.mean.shape

    k = np.arange(21)
    factors = [1.0 + 0.01 * m for m in range(m_)]
    members_x = np.stack([s0[:, 0, None] + f * s0[:, 3, None] * h * dt * k[None] for f in factors])
    mean_x = sum(members_x) / m_
    std_x = np.sqrt(sum((mx - mean_x) ** 2 for mx in members_x) / m_)
    np.testing.assert_allclose(roll.mean[:, :, 0], mean_x, rtol=1e-12, atol=1e-9)
    np.testing.assert_allclose(roll.std[:, :, 0], std_x, rtol=1e-9, atol=1e-9)
    np.testing.assert_array_equal(roll.std[:, 0], 0.0)
    assert np.all(roll.std[:, 1:, 0] > 0)
    np.testing.assert_allclose(roll.mean[:, :, 1:], np.repeat(s0[:, None, 1:], 21, axis=1))

    hm = horizon_metrics(roll, truth, h, dt, [0.1, 0.2])
    for key in ("0.1", "0.2"):
        cov = hm["band_coverage_95"][key]
        assert 0.0 <= cov <= 1.0
        kk = int(round(float(key) / (h * dt)))
        err = roll.mean[:, kk, :3] - truth[:, kk * h, :3]
        inside = [[abs(err[i, c]) <= Z95 * std_x[i, kk] * (c == 0) for c in range(3)]
                  for i in range(3)]
        assert cov == pytest.approx(sum(map(sum, inside)) / 9.0)
    # segments 0 and 2: all three axes inside; segment 1: x outside -> 8 of 9
    assert hm["band_coverage_95"]["0.2"] == pytest.approx(8.0 / 9.0)
    assert hm["diverged"] == 0


@pytest.mark.parametrize("bad", ["nan", "inf_one_column"])
def test_nan_member_diverges_only_its_segment(bad):
    dt, h = 0.005, 2
    truth = _straight_flight(3, 41, dt)
    s0 = truth[:, 0]
    kw = ({"nan_value": np.nan} if bad == "nan"
          else {"nan_value": np.inf, "nan_column": 4})
    model = ScaledVelocityEnsemble(dt, h, 3, nan_member=2, nan_row=1, nan_step=4, **kw)
    roll = rollout(model, s0, 20)
    # segment 1 is non-finite in every state from step 4 on; the others are untouched
    assert np.all(np.isfinite(roll.mean[1, :4]))
    assert np.all(np.isnan(roll.mean[1, 4:]))
    assert np.all(np.isfinite(roll.mean[[0, 2]]))
    clean = rollout(ScaledVelocityEnsemble(dt, h, 3), s0, 20)
    np.testing.assert_array_equal(roll.mean[[0, 2]], clean.mean[[0, 2]])

    hm = horizon_metrics(roll, truth, h, dt, [0.01, 0.1, 0.2])
    assert hm["diverged"] == 1
    # 0.01 s is step 1, before the NaN: finite everywhere
    for key in ("0.1", "0.2"):
        assert math.isfinite(hm["position_error_ft_median"][key])
        kk = int(round(float(key) / (h * dt)))
        d = np.linalg.norm(roll.mean[[0, 2], kk, :3] - truth[[0, 2], kk * h, :3], axis=1)
        assert hm["position_error_ft_mean"][key] == pytest.approx(d.mean(), rel=1e-12)
        # median of {d0, d2, inf} is the larger finite one
        assert hm["position_error_ft_median"][key] == pytest.approx(d.max(), rel=1e-12)
        assert 0.0 <= hm["band_coverage_95"][key] <= 1.0
    fpe = final_position_error(roll, truth, h)
    assert fpe[1] == np.inf and np.all(np.isfinite(fpe[[0, 2]]))


def test_horizon_metrics_maps_seconds_to_steps_and_skips_long_horizons():
    h, dt, t_len = 2, 0.005, 41  # samples 0..40 -> rollout steps 0..20 (0.2 s)
    truth = np.zeros((1, t_len, 12))
    truth[0, :, 0] = np.arange(t_len)  # sample j has x = j
    matched = np.zeros((1, 21, 12))
    matched[0, :, 0] = 2 * np.arange(21)  # step k has x = 2k = sample 2k
    hm = horizon_metrics(Rollout(matched, None), truth, h, dt, [0.001, 0.05, 0.1, 0.2, 0.25, 1.0])
    assert list(hm["position_error_ft_median"]) == ["0.05", "0.1", "0.2"]  # 0.001 -> k=0
    assert all(v == 0.0 for v in hm["position_error_ft_median"].values())

    zero = Rollout(np.zeros((1, 21, 12)), None)
    hm = horizon_metrics(zero, truth, h, dt, [0.05, 0.1, 0.2])
    assert hm["position_error_ft_median"] == {"0.05": 10.0, "0.1": 20.0, "0.2": 40.0}
    assert hm["position_error_ft_mean"] == {"0.05": 10.0, "0.1": 20.0, "0.2": 40.0}

    # a rollout shorter than the record: horizons beyond its last step are skipped too
    short = Rollout(np.zeros((1, 11, 12)), None)
    hm = horizon_metrics(short, truth, h, dt, [0.1, 0.15])
    assert list(hm["position_error_ft_median"]) == ["0.1"]
    # a record that ends one sample short of the 0.2 s horizon
    hm = horizon_metrics(Rollout(matched, None), truth[:, :40], h, dt, [0.1, 0.2])
    assert list(hm["position_error_ft_median"]) == ["0.1"]


def _segments_frame(lengths: dict[int, int], regimes: dict[int, str]) -> pd.DataFrame:
    """Rows of segment s, index i: every state/derivative/force column = 1000 s + i + offset."""
    frames = []
    for sid, n in lengths.items():
        i = np.arange(n, dtype=np.float64)
        cols = {"segment_id": np.full(n, sid), "t": i * 0.005, "regime": [regimes[sid]] * n}
        for c, name in enumerate(STATES + STATE_DOTS + FORCES_MOMENTS):
            cols[name] = 1000.0 * sid + i + 0.001 * c
        for c, name in enumerate(STATES):  # the truth: the measured value + 0.5 (told apart)
            cols[f"{name}_true"] = 1000.0 * sid + i + 0.001 * c + 0.5
        frames.append(pd.DataFrame(cols))
    df = pd.concat(frames, ignore_index=True)
    df["regime"] = df["regime"].astype("category")
    return df[list(EVAL_COLUMNS)]


def test_eval_pairs_stay_inside_segments_and_respect_stride():
    lengths = {7: 11, 2: 8, 5: 3}  # not in id order; segment 5 just longer than the horizon
    regimes = {7: "cruise", 2: "hover", 5: "transition"}
    df = _segments_frame(lengths, regimes)
    h, stride = 2, 3
    pairs = eval_pairs(df, h, stride)
    assert isinstance(pairs, EvalPairs)

    expected = []
    for sid in sorted(lengths):
        expected += [(sid, i) for i in range(0, lengths[sid] - h, stride)]
    assert len(pairs) == len(expected)  # 2: i=0,3; 5: i=0; 7: i=0,3,6
    assert len(pairs) == 6
    for row, (sid, i) in enumerate(expected):
        assert pairs.segment_id[row] == sid
        seg_t = np.floor(pairs.s_t[row] / 1000.0)
        seg_n = np.floor(pairs.s_next[row] / 1000.0)
        assert np.all(seg_t == sid) and np.all(seg_n == sid)
        np.testing.assert_allclose(pairs.s_t[row] - 1000 * sid, i + 0.001 * np.arange(12))
        np.testing.assert_allclose(pairs.s_next[row] - 1000 * sid, i + h + 0.001 * np.arange(12))
        # the scoring target is the truth at the same sample (not the measured value)
        np.testing.assert_allclose(pairs.s_next_true[row] - 1000 * sid,
                                   i + h + 0.001 * np.arange(12) + 0.5)
        np.testing.assert_allclose(pairs.sdot_t[row] - 1000 * sid,
                                   i + 0.001 * np.arange(12, 24))
        np.testing.assert_allclose(pairs.fm_next[row] - 1000 * sid,
                                   i + h + 0.001 * np.arange(24, 30))
        assert pairs.t[row] == pytest.approx(i * 0.005)
        assert pairs.regime[row] == regimes[sid]
    assert pairs.s_t.shape == pairs.s_next.shape == pairs.sdot_t.shape == (6, 12)
    assert pairs.fm_next.shape == (6, 6)

    with pytest.raises(ValueError, match="segment 5"):
        eval_pairs(df, 3, 1)


def test_segment_starts_and_truth_cut_to_shortest():
    df = _segments_frame({3: 9, 1: 6, 4: 12}, {3: "cruise", 1: "hover", 4: "transition"})
    s0, truth, ids, regimes = segment_starts_and_truth(df)
    assert list(ids) == [1, 3, 4]
    assert list(regimes) == ["hover", "cruise", "transition"]
    assert truth.shape == (3, 6, 12)
    # s0 is the first measured state (the model's input), truth the true trajectory
    np.testing.assert_array_equal(s0, truth[:, 0] - 0.5)
    np.testing.assert_allclose(truth[1, :, 0], 3000.5 + np.arange(6))
    s0, truth, ids, _ = segment_starts_and_truth(df, 2)
    assert list(ids) == [1, 3] and truth.shape == (2, 6, 12)


# --------------------------------------------------------------------------- JSON safety

def test_finite_or_none_recursive():
    obj = {"a": float("nan"), "b": [1.5, float("inf"), (np.float64(-np.inf), np.float32(2.5))],
           "c": {"d": np.int64(7), "e": np.float64(0.25), "f": "text", "g": None,
                 "h": {"i": [np.nan]}}, "j": 3, "k": True}
    out = finite_or_none(obj)
    assert out == {"a": None, "b": [1.5, None, [None, 2.5]],
                   "c": {"d": 7, "e": 0.25, "f": "text", "g": None, "h": {"i": [None]}},
                   "j": 3, "k": True}
    assert type(out["c"]["d"]) is int
    assert type(out["c"]["e"]) is float
    assert type(out["b"][2][1]) is float
    assert out["k"] is True and out["j"] == 3 and type(out["j"]) is int
    json.loads(json.dumps(out, allow_nan=False))  # strict JSON
    assert obj["a"] != obj["a"]  # input untouched


# --------------------------------------------------------------------------- sigma profile

def _profile_pairs(n: int, seed: int) -> tuple[EvalPairs, np.ndarray]:
    rng = np.random.default_rng(seed)
    regime = np.array(["hover", "transition", "cruise"] * (n // 3))
    accel = rng.uniform(0.0, 10.0, n)
    sdot = np.zeros((n, 12))
    direction = rng.normal(size=(n, 3))
    sdot[:, 3:6] = direction / np.linalg.norm(direction, axis=1, keepdims=True) * accel[:, None]
    sdot[:, 6:9] = rng.normal(0, 100.0, (n, 3))  # angular acceleration must not count
    pairs = EvalPairs(s_t=np.zeros((n, 12)), s_next=np.zeros((n, 12)),
                      s_next_true=np.zeros((n, 12)), sdot_t=sdot,
                      fm_next=np.zeros((n, 6)), segment_id=np.zeros(n, int),
                      t=np.arange(n) * 0.005, regime=regime)
    return pairs, accel


@pytest.mark.parametrize("direction", [1.0, -1.0])
def test_sigma_profile_regime_and_acceleration(direction):
    n = 300
    pairs, accel = _profile_pairs(n, 81)
    half = np.linspace(2.0, 5.0, 12)
    trans = (pairs.regime == "transition").astype(float)
    hover = (pairs.regime == "hover").astype(float)
    # normalised sigma per sample: base 1, x2 on transition rows (direction +1) or / 2
    # (direction -1), hover a little above cruise, and growing (or shrinking) with |accel|
    level = (2.0 ** (direction * trans)) * (1.0 + 0.1 * hover) * (1.0 + direction * 0.05 * accel)
    sigma_n = level[:, None] * np.linspace(0.5, 1.5, 12)[None]
    pred = Prediction(np.zeros((n, 12)), aleatoric_var=(sigma_n * half) ** 2)
    out = sigma_profile(pred, pairs, half)

    per_sample = sigma_n.mean(axis=1)
    by = out["sigma_by_regime"]
    assert set(by) == {"hover", "transition", "cruise"}
    for r in by:
        assert by[r] == pytest.approx(per_sample[pairs.regime == r].mean(), rel=1e-10)
    hi = per_sample[accel >= np.quantile(accel, 0.9)].mean()
    lo = per_sample[accel <= np.median(accel)].mean()
    assert out["sigma_accel_ratio"] == pytest.approx(hi / lo, rel=1e-10)
    if direction > 0:
        assert by["transition"] > by["hover"] > by["cruise"]
        assert out["sigma_accel_ratio"] > 1.0
    else:
        assert by["transition"] < by["cruise"] < by["hover"]
        assert out["sigma_accel_ratio"] < 1.0
