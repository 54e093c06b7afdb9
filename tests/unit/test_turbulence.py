"""Tests for uam_pinn.sim.turbulence (Dryden turbulence, 1-cosine gusts, mean wind)."""

from __future__ import annotations

import math

import numpy as np
import pytest

from uam_pinn.sim.turbulence import (
    KT_TO_FPS,
    NOISE_DIM,
    STATE_DIM,
    TURBULENCE_W20_KT,
    DrydenFilter,
    draw_gusts,
    dryden_parameters,
    mean_wind_ned,
    one_minus_cosine_gusts,
    w20_fps,
)

W20_MODERATE = 30.0 * 1852.0 / 3600.0 / 0.3048  # ft/s, written out independently of the module


def _mil_f_8785c_low(h: float, w20: float) -> tuple[list[float], list[float]]:
    """MIL-F-8785C low-altitude formulas, scalar, written independently of the module."""
    sw = 0.1 * w20
    su = sw / (0.177 + 0.000823 * h) ** 0.4
    lu = h / (0.177 + 0.000823 * h) ** 1.2
    return [su, su, sw], [lu, lu, h]


def _rho_u(tau: float, length: float, v: float) -> float:
    return math.exp(-v * tau / length)


def _rho_vw(tau: float, length: float, v: float) -> float:
    x = v * tau / length
    return (1.0 - 0.5 * x) * math.exp(-x)


# --------------------------------------------------------------------------- parameters


def test_w20_table_and_units() -> None:
    assert TURBULENCE_W20_KT == {"none": 0.0, "light": 15.0, "moderate": 30.0, "severe": 45.0}
    assert "extreme" not in TURBULENCE_W20_KT
    assert KT_TO_FPS == pytest.approx(1.6878099, rel=1e-7)
    assert w20_fps("moderate") == pytest.approx(W20_MODERATE, rel=1e-12)


@pytest.mark.parametrize("h", [10.0, 100.0, 500.0, 1000.0])
def test_dryden_parameters_low_altitude_hand_values(h: float) -> None:
    sigma, length = dryden_parameters(np.array([h]), np.array([W20_MODERATE]))
    exp_sigma, exp_length = _mil_f_8785c_low(h, W20_MODERATE)
    assert sigma.shape == (1, 3) and length.shape == (1, 3)
    np.testing.assert_allclose(sigma[0], exp_sigma, rtol=1e-12)
    np.testing.assert_allclose(length[0], exp_length, rtol=1e-12)


def test_dryden_parameters_known_numbers() -> None:
    # Hand-computed at h = 100 ft, W20 = 30 kt: s = 0.2593, sigma_w = 5.0634 ft/s,
    # sigma_u = 5.0634 / 0.2593^0.4 = 8.6881 ft/s, L_u = 100 / 0.2593^1.2 = 505.17 ft.
    sigma, length = dryden_parameters(100.0, W20_MODERATE)
    np.testing.assert_allclose(sigma[0], [8.6881, 8.6881, 5.0634], rtol=2e-5)
    np.testing.assert_allclose(length[0], [505.17, 505.17, 100.0], rtol=2e-5)


def test_dryden_parameters_vectorised_and_clamped() -> None:
    h = np.array([-50.0, 0.0, 5.0, 10.0, 300.0])
    w20 = np.full(5, W20_MODERATE)
    sigma, length = dryden_parameters(h, w20)
    assert sigma.shape == (5, 3)
    # Below the 10 ft lower limit the parameters are those at 10 ft.
    for i in range(3):
        np.testing.assert_array_equal(sigma[i], sigma[3])
        np.testing.assert_array_equal(length[i], length[3])
    exp_sigma, exp_length = _mil_f_8785c_low(300.0, W20_MODERATE)
    np.testing.assert_allclose(sigma[4], exp_sigma, rtol=1e-12)
    np.testing.assert_allclose(length[4], exp_length, rtol=1e-12)


def test_zero_w20_gives_exactly_zero_sigma() -> None:
    sigma, length = dryden_parameters(np.array([5.0, 100.0, 1500.0, 5000.0]), np.zeros(4))
    assert np.all(sigma == 0.0)
    assert np.all(length > 0.0)


def test_high_altitude_and_interpolation() -> None:
    w20 = W20_MODERATE
    sigma, length = dryden_parameters(np.array([1500.0, 2000.0, 8000.0]), np.full(3, w20))
    np.testing.assert_allclose(sigma, 0.1 * w20, rtol=1e-12)  # isotropic, = sigma at 1000 ft
    np.testing.assert_allclose(length[0], 1375.0, rtol=1e-12)  # halfway between 1000 and 1750
    np.testing.assert_allclose(length[1:], 1750.0, rtol=1e-12)


@pytest.mark.parametrize("h_edge", [1000.0, 2000.0])
def test_dryden_parameters_continuous_at_band_edges(h_edge: float) -> None:
    eps = 1e-6
    h = np.array([h_edge - eps, h_edge + eps])
    sigma, length = dryden_parameters(h, np.full(2, W20_MODERATE))
    np.testing.assert_allclose(sigma[0], sigma[1], rtol=1e-6)
    np.testing.assert_allclose(length[0], length[1], rtol=1e-6)


# --------------------------------------------------------------------------- filter: exact checks


def _basis_response(
    dt: float, v: float, h: float, n_steps: int, exact: bool
) -> tuple[np.ndarray, np.ndarray]:
    """Exact second moments of the discrete filter by linearity (no Monte Carlo).

    Runs 0..4 start from the stationary state reached with unit reset noise e_j and get no
    further noise; runs 5.. start at zero and get one unit noise column at step 0. Then
    sum_j y_k^(j) y_0^(j) over the first group is the exact lag-k autocovariance, and the sum of
    y_1^2 over both groups is the exact output variance after one noisy step.
    """
    n_noise = STATE_DIM if exact else NOISE_DIM
    n = STATE_DIM + n_noise
    filt = DrydenFilter(n, dt)
    z0 = np.zeros((n, STATE_DIM))
    z0[:STATE_DIM] = np.eye(STATE_DIM)
    filt.reset(z0)
    V, hh, w = np.full(n, v), np.full(n, h), np.full(n, W20_MODERATE)
    out = np.empty((n_steps + 1, n, 3))
    for k in range(n_steps + 1):
        eta = np.zeros((n, n_noise))
        if k == 0:
            eta[STATE_DIM:] = np.eye(n_noise)
        out[k] = filt.step(eta, V, hh, w)
    return out[:, :STATE_DIM], out[:, STATE_DIM:]


@pytest.mark.parametrize("dt", [0.005, 0.02])
def test_exact_autocorrelation_of_discrete_filter(dt: float) -> None:
    v, h = 150.0, 300.0
    sigma, length = (a[0] for a in dryden_parameters(h, W20_MODERATE))
    n_steps = int(round(2.5 * length[0] / v / dt))
    free, _ = _basis_response(dt, v, h, n_steps, exact=True)
    acov = np.einsum("knc,nc->kc", free, free[0])  # lag-k autocovariance, (n_steps + 1, 3)
    tau = dt * np.arange(n_steps + 1)
    expected = np.stack(
        [
            sigma[0] ** 2 * np.exp(-v * tau / length[0]),
            sigma[1] ** 2 * (1 - v * tau / (2 * length[1])) * np.exp(-v * tau / length[1]),
            sigma[2] ** 2 * (1 - v * tau / (2 * length[2])) * np.exp(-v * tau / length[2]),
        ],
        axis=-1,
    )
    # Exact for piecewise-constant parameters: agreement to rounding.
    np.testing.assert_allclose(acov, expected, rtol=0, atol=1e-10 * sigma.max() ** 2)


@pytest.mark.parametrize("dt, h, exact, rtol", [
    (0.005, 300.0, True, 1e-12),
    (0.02, 300.0, True, 1e-12),
    (0.005, 300.0, False, 1e-6),  # rank-1 noise: variance error ~0.27 (V dt / L)^2 / 12
    (0.02, 10.0, False, 5e-3),  # L_w = 10 ft: V dt / L = 0.3, the worst low-altitude case
    (0.02, 10.0, True, 1e-12),
])
def test_exact_variance_after_one_step(dt: float, h: float, exact: bool, rtol: float) -> None:
    sigma = dryden_parameters(h, W20_MODERATE)[0][0]
    free, forced = _basis_response(dt, 150.0, h, 1, exact=exact)
    var0 = np.sum(free[0] ** 2, axis=0)
    var1 = np.sum(free[1] ** 2, axis=0) + np.sum(forced[1] ** 2, axis=0)
    np.testing.assert_allclose(var0, sigma**2, rtol=1e-12)  # stationary reset
    np.testing.assert_allclose(var1, sigma**2, rtol=rtol)  # stays stationary, whatever dt


# --------------------------------------------------------------------------- filter: Monte Carlo


def _simulate(n_runs: int, dt: float, duration: float, seed: int, stride: int = 1,
              v: float = 150.0, h: float = 300.0) -> np.ndarray:
    """Outputs (n_records, n_runs, 3) of a stationary-started filter at constant V, h, moderate."""
    rng = np.random.default_rng(seed)
    filt = DrydenFilter(n_runs, dt)
    filt.reset(rng.standard_normal((n_runs, STATE_DIM)))
    V, hh, w = np.full(n_runs, v), np.full(n_runs, h), np.full(n_runs, W20_MODERATE)
    n_steps = int(round(duration / dt))
    rec = []
    for k in range(n_steps):
        y = filt.step(rng.standard_normal((n_runs, NOISE_DIM)), V, hh, w)
        if k % stride == 0:
            rec.append(y)
    return np.array(rec)


def _check_mean(per_run: np.ndarray, expected: np.ndarray, n_se: float, se_max: np.ndarray) -> None:
    """Runs are independent: compare the across-run mean to expected within n_se standard errors.

    The standard error is estimated from the across-run spread; se_max guards against a broken
    filter passing only because its statistics are very noisy.
    """
    mean = per_run.mean(axis=0)
    se = per_run.std(axis=0, ddof=1) / np.sqrt(per_run.shape[0])
    assert np.all(se < se_max), f"standard error too large: {se}"
    assert np.all(np.abs(mean - expected) < n_se * se), f"mean {mean}, expected {expected}, se {se}"


def test_monte_carlo_std_and_autocorrelation() -> None:
    dt, v, h, stride = 0.005, 150.0, 300.0, 10
    sigma, length = (a[0] for a in dryden_parameters(h, W20_MODERATE))
    y = _simulate(n_runs=2000, dt=dt, duration=20.0, seed=1, stride=stride) / sigma  # unit variance
    # Per-run mean square -> variance ratio; expected 1 for every component.
    _check_mean(np.mean(y**2, axis=0), np.ones(3), n_se=5.0, se_max=np.full(3, 0.03))

    dt_rec = dt * stride
    lags = {0: [1.0, 2.0], 1: [0.5, 1.0], 2: [0.5, 1.0]}  # in units of L / V
    for c, factors in lags.items():
        for f in factors:
            lag = int(round(f * length[c] / v / dt_rec))
            tau = lag * dt_rec
            rho = _rho_u(tau, length[c], v) if c == 0 else _rho_vw(tau, length[c], v)
            per_run = np.mean(y[:-lag, :, c] * y[lag:, :, c], axis=0)
            _check_mean(per_run[:, None], np.array([rho]), n_se=5.0, se_max=np.array([0.03]))


@pytest.mark.parametrize("dt", [0.005, 0.02])
def test_monte_carlo_std_independent_of_dt(dt: float) -> None:
    sigma = dryden_parameters(300.0, W20_MODERATE)[0][0]
    y = _simulate(n_runs=2000, dt=dt, duration=10.0, seed=2, stride=max(1, int(0.05 / dt)))
    _check_mean(np.mean((y / sigma) ** 2, axis=0), np.ones(3), n_se=5.0, se_max=np.full(3, 0.03))


def test_stationary_reset_has_no_warm_up() -> None:
    # Ensemble std across 20000 runs at fixed times from t = 0; se of the std ratio ~ 1/sqrt(2n)
    # = 0.5 %, tolerance 3 % (6 se).
    n, dt = 20000, 0.005
    sigma = dryden_parameters(300.0, W20_MODERATE)[0][0]
    y = _simulate(n_runs=n, dt=dt, duration=1.0, seed=3)
    for k in (0, 1, 20, len(y) - 1):
        np.testing.assert_allclose(y[k].std(axis=0) / sigma, 1.0, atol=0.03)
    # Without reset the state starts at zero: the first output is exactly 0 (warm-up).
    filt = DrydenFilter(4, dt)
    out = filt.step(np.ones((4, 3)), np.full(4, 150.0), np.full(4, 300.0), np.full(4, W20_MODERATE))
    assert np.all(out == 0.0)


def test_std_follows_changing_altitude_and_airspeed() -> None:
    # sigma(h) changes along the trajectory; the unit-variance state keeps the output std equal
    # to the local sigma with no transient. 10000 runs: std ratio se ~0.7 %, tolerance 4 %.
    n, dt, n_steps = 10000, 0.01, 300
    rng = np.random.default_rng(4)
    filt = DrydenFilter(n, dt)
    filt.reset(rng.standard_normal((n, STATE_DIM)))
    w = np.full(n, W20_MODERATE)
    for k in range(n_steps):
        h = np.full(n, 50.0 + 5.0 * k)  # climbs 50 -> 1545 ft
        V = np.full(n, 0.0 + 0.5 * k)  # from hover (floored) to 150 ft/s
        y = filt.step(rng.standard_normal((n, NOISE_DIM)), V, h, w)
    sigma = dryden_parameters(h[0], W20_MODERATE)[0][0]
    np.testing.assert_allclose(y.std(axis=0) / sigma, 1.0, atol=0.04)


def test_airspeed_floor_and_zero_intensity() -> None:
    n = 6
    rng = np.random.default_rng(5)
    z0 = rng.standard_normal((n, STATE_DIM))
    eta = rng.standard_normal((n, NOISE_DIM))
    outs = []
    for V in (0.0, 10.0):
        filt = DrydenFilter(n, 0.005, v_floor_fps=10.0)
        filt.reset(z0)
        h, w = np.full(n, 100.0), np.full(n, W20_MODERATE)
        filt.step(eta, np.full(n, V), h, w)
        outs.append(filt.step(eta, np.full(n, V), h, w))
    np.testing.assert_array_equal(outs[0], outs[1])  # V below the floor acts as the floor
    assert np.all(np.isfinite(outs[0]))
    filt = DrydenFilter(n, 0.005)
    filt.reset(z0)
    assert np.all(filt.step(eta, np.full(n, 100.0), np.full(n, 100.0), np.zeros(n)) == 0.0)


def test_deterministic_same_noise_same_bytes() -> None:
    n, steps = 7, 50
    rng = np.random.default_rng(6)
    z0 = rng.standard_normal((n, STATE_DIM))
    etas = rng.standard_normal((steps, n, NOISE_DIM))
    V = rng.uniform(0.0, 200.0, n)
    h = rng.uniform(0.0, 3000.0, n)
    w = rng.uniform(0.0, 2.0 * W20_MODERATE, n)

    def run() -> bytes:
        filt = DrydenFilter(n, 0.005)
        filt.reset(z0)
        return np.array([filt.step(e, V, h, w) for e in etas]).tobytes()

    assert run() == run()
    # A run's output does not depend on the other runs it is batched with.
    filt = DrydenFilter(1, 0.005)
    filt.reset(z0[2:3])
    single = np.array([filt.step(e[2:3], V[2:3], h[2:3], w[2:3]) for e in etas])
    batch = np.frombuffer(run()).reshape(steps, n, 3)
    assert single[:, 0].tobytes() == batch[:, 2].tobytes()


def test_bad_noise_shape_raises() -> None:
    filt = DrydenFilter(3, 0.005)
    with pytest.raises(ValueError):
        filt.reset(np.zeros((3, 3)))
    with pytest.raises(ValueError):
        filt.step(np.zeros((3, 4)), np.ones(3), np.ones(3), np.ones(3))


# --------------------------------------------------------------------------- gusts and mean wind


def test_one_minus_cosine_gust_shape_and_integral() -> None:
    t0, T = 2.0, 4.0
    amp = np.array([3.0, -1.0, 6.0])
    t_start, duration, amplitude = np.array([[t0]]), np.array([[T]]), amp[None, None, :]
    peak = one_minus_cosine_gusts(np.array([t0 + T / 2]), t_start, duration, amplitude)
    np.testing.assert_allclose(peak[0], amp, rtol=1e-12)
    for t in (0.0, t0 - 1e-9, t0, t0 + T, t0 + T + 1e-9, 100.0):
        np.testing.assert_allclose(one_minus_cosine_gusts(t, t_start, duration, amplitude)[0], 0.0,
                                   atol=1e-12)
    # Integral A T / 2 (trapezoid on a fine grid, exact to ~1e-7 for this smooth pulse).
    ts = np.linspace(0.0, 10.0, 100001)
    vals = np.array([one_minus_cosine_gusts(t, t_start, duration, amplitude)[0] for t in ts[::100]])
    vals_fine = one_minus_cosine_gusts(ts, np.full((ts.size, 1), t0), np.full((ts.size, 1), T),
                                       np.broadcast_to(amplitude, (ts.size, 1, 3)))
    np.testing.assert_allclose(vals, vals_fine[::100], rtol=0, atol=1e-12)  # scalar t == vector t
    integral = np.sum(0.5 * (vals_fine[1:] + vals_fine[:-1]) * np.diff(ts)[:, None], axis=0)
    np.testing.assert_allclose(integral, amp * T / 2.0, rtol=1e-6)


def test_gusts_superpose_and_handle_empty() -> None:
    t = np.array([1.0, 3.0])
    t_start = np.array([[0.0, 2.0], [0.0, 2.0]])
    duration = np.array([[2.0, 2.0], [4.0, 0.0]])  # zero duration: inactive slot
    amp = np.array([[[0, 0, 1.0], [5.0, 0, 0]], [[0, 2.0, 0], [9.0, 9.0, 9.0]]])
    out = one_minus_cosine_gusts(t, t_start, duration, amp)
    np.testing.assert_allclose(out[0], [0.0, 0.0, 1.0], atol=1e-12)  # second gust starts later
    expected_e = 2.0 * 0.5 * (1 - np.cos(2 * np.pi * 0.75))  # phase 3/4 of the 4 s gust
    np.testing.assert_allclose(out[1], [0.0, expected_e, 0.0], atol=1e-12)
    empty = one_minus_cosine_gusts(t, np.zeros((2, 0)), np.zeros((2, 0)), np.zeros((2, 0, 3)))
    assert empty.shape == (2, 3) and np.all(empty == 0.0)


def test_mean_wind_meteorological_convention() -> None:
    w = mean_wind_ned(np.array([20.0, 20.0, 10.0]), np.array([0.0, np.pi / 2, np.pi]))
    np.testing.assert_allclose(w[0], [-20.0, 0.0, 0.0], atol=1e-12)  # from north -> blows south
    np.testing.assert_allclose(w[1], [0.0, -20.0, 0.0], atol=1e-12)  # from east -> blows west
    np.testing.assert_allclose(w[2], [10.0, 0.0, 0.0], atol=1e-12)  # from south -> blows north
    assert np.all(w[:, 2] == 0.0)


def test_draw_gusts_one_run() -> None:
    k, run_s, amp_max = 4, 30.0, 15.0
    counts = set()
    for seed in range(40):
        t_start, duration, amp = draw_gusts(np.random.default_rng(seed), k, run_s, amp_max)
        assert t_start.shape == (k,) and duration.shape == (k,) and amp.shape == (k, 3)
        assert np.all((duration >= 1.0) & (duration <= 5.0))
        assert np.all(t_start >= 0.0) and np.all(t_start + duration <= run_s + 1e-12)
        assert np.all(np.linalg.norm(amp, axis=1) <= amp_max + 1e-12)
        counts.add(int(np.count_nonzero(np.linalg.norm(amp, axis=1))))
    assert counts <= set(range(k + 1)) and len(counts) > 1
    a = draw_gusts(np.random.default_rng(9), k, run_s, amp_max)
    b = draw_gusts(np.random.default_rng(9), k, run_s, amp_max)
    for x, y in zip(a, b):
        assert x.tobytes() == y.tobytes()
    # Usable directly as one row of one_minus_cosine_gusts' inputs.
    out = one_minus_cosine_gusts(5.0, a[0][None], a[1][None], a[2][None])
    assert out.shape == (1, 3)
    assert draw_gusts(np.random.default_rng(0), 0, run_s, amp_max)[2].shape == (0, 3)
