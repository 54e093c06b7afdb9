"""The forecaster model: shift/rotation equivariance, exact composition of the learned step,
file round trip, and one-line errors for bad inputs (synthetic data, no training)."""

from __future__ import annotations

import math

import numpy as np
import pytest
import torch

from uam_pinn.models import forecaster as fc
from uam_pinn.models.forecaster import (
    FeatureConfig,
    FeatureNorm,
    Forecaster,
    NetworkConfig,
    build_head,
    load_forecaster,
    save_forecaster,
)

DT = 0.005
SIGMA = np.repeat([0.1, 0.05, 0.002, 0.001], 3)


def turning_history(n: int, seconds: float = 1.5, seed: int = 0) -> np.ndarray:
    """(n, T, 12) noisy histories of level-ish turns at random speed, rate, heading, place."""
    rng = np.random.default_rng(seed)
    t = np.arange(round(seconds / DT) + 1) * DT
    out = []
    for _ in range(n):
        v, om, psi0 = rng.uniform(30, 120), rng.uniform(-0.2, 0.2), rng.uniform(-4, 4)
        psi = psi0 + om * t
        x = 100 + v / om * (np.sin(psi) - np.sin(psi0))
        y = -50 - v / om * (np.cos(psi) - np.cos(psi0))
        z = -300.0 + 2.0 * t
        phi = np.full_like(t, math.atan(v * om / 32.174))
        s = np.stack([x, y, z, np.full_like(t, v), 0 * t + 0.3, 0 * t + 2.0, 0 * t, 0 * t,
                      om * np.cos(phi), phi, 0 * t + 0.02, psi], 1)
        out.append(s + rng.standard_normal(s.shape) * SIGMA)
    return np.stack(out)


def random_forecaster(members: int = 3, seed: int = 0, history=None) -> Forecaster:
    """Untrained weights; normalisation fitted on features of turning histories so the
    network sees O(1) inputs and gives O(1) increments."""
    feature = FeatureConfig()
    net = NetworkConfig(members=members, hidden=(32, 32), seed=seed)
    hist = turning_history(16, seed=seed + 1) if history is None else history
    feats = fc.features(hist, feature)
    buf = torch.from_numpy(fc.subsample(hist, feature))
    inc = fc.local_increment(buf[:, -2, :], buf[:, -1, :]).numpy()
    return Forecaster(feature, net, build_head(feature, net), FeatureNorm.fit(feats, inc))


def transform(history: np.ndarray, angle: float, shift: tuple[float, float]) -> np.ndarray:
    """Rotate the horizontal positions about the NED origin by ``angle``, add ``angle`` to psi,
    then shift x and y."""
    out = history.copy()
    c, s = math.cos(angle), math.sin(angle)
    out[..., 0] = c * history[..., 0] - s * history[..., 1] + shift[0]
    out[..., 1] = s * history[..., 0] + c * history[..., 1] + shift[1]
    out[..., 11] = history[..., 11] + angle
    return out


@pytest.mark.parametrize("angle", [0.0, 0.7, -2.9, 3 * math.pi + 0.1])
@pytest.mark.parametrize("shift", [(5000.0, -5000.0), (-5000.0, 5000.0)])
def test_forecast_equivariant_to_shift_and_heading(angle: float, shift: tuple[float, float]) -> None:
    model = random_forecaster()
    hist = turning_history(4, seed=7)
    horizons = [0.05, 0.5, 1.0, 2.0, 5.0]
    a = model.rollout(hist, horizons, np.random.default_rng(3))
    b = model.rollout(transform(hist, angle, shift), horizons, np.random.default_rng(3))
    expected = transform(a.mean, angle, shift)
    # float64 throughout inference: rounding is ~1e-11 ft at 5 km, far inside 1e-6 ft
    np.testing.assert_allclose(b.mean[..., 0:3], expected[..., 0:3], rtol=0, atol=1e-6)
    np.testing.assert_allclose(b.mean[..., 3:], expected[..., 3:], rtol=0, atol=1e-9)
    # not trivially equal: the forecast moves and the horizontal positions really changed
    assert np.abs(a.mean[..., 0:2] - b.mean[..., 0:2]).max() > 1000.0
    np.testing.assert_allclose(b.var[..., 2:], a.var[..., 2:], rtol=1e-7, atol=1e-10)


def test_absolute_input_would_break_equivariance() -> None:
    # Guards the test above: features of a shifted history are identical, of a perturbed
    # shape they are not.
    hist = turning_history(2, seed=2)
    f0 = fc.features(hist)
    np.testing.assert_allclose(fc.features(transform(hist, 1.1, (5000, -5000))), f0, atol=1e-9)
    bent = hist.copy()
    bent[:, -1, 0] += 1.0  # the origin sample: every relative position moves
    assert np.abs(fc.features(bent) - f0).max() > 0.1


def constant_increment_model(d_fwd: float, d_down: float, d_psi: float,
                             sigma_fwd: float = 0.0) -> Forecaster:
    """A forecaster whose every member predicts the same known local increment with tiny
    variance: zero weights, so the normalised mean is 0 and the increment is inc_mean. With
    ``sigma_fwd`` > 0 the forward increment has that standard deviation (ft per step)."""
    feature = FeatureConfig()
    net = NetworkConfig(members=2, hidden=(8,))
    head = build_head(feature, net)
    std = torch.full((12,), 1e-3, dtype=torch.float64)
    with torch.no_grad():
        for p in head.body.parameters():
            p.zero_()
        head.body.biases[-1][..., 12:] = -30.0  # softplus -> ~1e-13, +1e-6 floor
        if sigma_fwd > 0:  # normalised variance 1 - 1e-6 (softplus^-1), times std^2
            head.body.biases[-1][..., 12] = math.log(math.expm1(1.0 - 1e-6))
            std[0] = sigma_fwd
    inc = np.zeros(12)
    inc[[0, 2, 11]] = d_fwd, d_down, d_psi
    norm = FeatureNorm(torch.zeros(feature.n_features), torch.ones(feature.n_features),
                       torch.from_numpy(inc), std)
    return Forecaster(feature, net, head, norm)


def _history_at(x0: float, y0: float, z0: float, psi0: float) -> np.ndarray:
    h = np.zeros((1, 201, 12))
    h[..., 0], h[..., 1], h[..., 2], h[..., 11] = x0, y0, z0, psi0
    return h


def test_composition_is_exact_straight_and_turning() -> None:
    d, dz, a = 8.0, -0.3, 0.05  # ft per step forward, ft per step down, rad per step
    model = constant_increment_model(d, dz, a)
    x0, y0, psi0 = 1234.0, -987.0, 0.4
    horizons = np.array([0.1, 0.25, 1.0, 3.0])
    out = model.rollout(_history_at(x0, y0, -200.0, psi0), horizons, sample_aleatoric=False)
    # analytic: p_n = p_0 + d sum_k exp(i (psi0 + k a)) (a closed-form geometric series)
    def p(n: int) -> complex:
        return complex(x0, y0) + d * np.exp(1j * psi0) * (1 - np.exp(1j * n * a)) / (1 - np.exp(1j * a))
    expected = [p(1), 0.5 * (p(2) + p(3)), p(10), p(30)]  # 0.25 s: halfway between steps 2, 3
    got = out.mean[0, :, 0] + 1j * out.mean[0, :, 1]
    np.testing.assert_allclose(got, expected, rtol=0, atol=1e-9)
    np.testing.assert_allclose(out.mean[0, :, 2], -200.0 + dz * np.array([1, 2.5, 10, 30]), atol=1e-9)
    np.testing.assert_allclose(out.mean[0, :, 11], psi0 + a * np.array([1, 2.5, 10, 30]), atol=1e-12)
    # a circle: every point at the same distance from the turn centre
    r = d / (2 * math.sin(a / 2))
    centre = complex(x0, y0) + r * np.exp(1j * (psi0 - a / 2 + math.pi / 2))
    np.testing.assert_allclose(np.abs(got[[0, 2, 3]] - centre), r, rtol=1e-12)

    straight = constant_increment_model(d, 0.0, 0.0).rollout(
        _history_at(x0, y0, -200.0, psi0), [0.5, 7.0], sample_aleatoric=False)
    np.testing.assert_allclose(straight.mean[0, :, 0], x0 + d * np.array([5, 70]) * math.cos(psi0), atol=1e-9)
    np.testing.assert_allclose(straight.mean[0, :, 1], y0 + d * np.array([5, 70]) * math.sin(psi0), atol=1e-9)


def test_aleatoric_spread_grows_with_horizon() -> None:
    model = random_forecaster(members=4)
    hist = turning_history(3, seed=9)
    out = model.forecast(hist, [0.5, 2.0, 5.0], samples_per_member=8)
    for k in ("mean", "epistemic_var", "aleatoric_var", "total_var"):
        assert getattr(out, k).shape == (3, 3, 12), k
    assert (out.aleatoric_var >= 0).all() and (out.epistemic_var >= 0).all()
    np.testing.assert_allclose(out.total_var, out.epistemic_var + out.aleatoric_var,
                               rtol=1e-12, atol=0)
    # the point forecast and the epistemic part come from the members' mean paths (no draws)
    centre = model.rollout(hist, [0.5, 2.0, 5.0], sample_aleatoric=False)
    np.testing.assert_allclose(out.mean, centre.mean, rtol=1e-12, atol=1e-9)
    np.testing.assert_allclose(out.epistemic_var, centre.var, rtol=1e-9, atol=1e-12)
    sampled = model.rollout(hist, [0.5, 2.0, 5.0], np.random.default_rng(0), samples_per_member=8)
    np.testing.assert_allclose(sampled.mean, centre.mean, rtol=1e-12, atol=1e-9)
    assert (sampled.var >= centre.var).all()
    assert (out.epistemic_var[..., 0] > 0).all() and (out.aleatoric_var[..., 0] > 0).all()
    sigma_z = np.sqrt(out.total_var[..., 2]).mean(0)
    assert sigma_z[0] < sigma_z[1] < sigma_z[2]


def test_aleatoric_part_of_a_random_walk_is_k_sigma_squared_and_the_mean_is_exact() -> None:
    # Straight flight at psi = 0, 8 ft per 0.1 s step forward with sigma 0.5 ft per step
    # (independent draws): after k steps x = x0 + 8 k + a sum of k draws, so the spread about
    # the mean path is 0.25 k ft^2 along x and nothing else; both members are the same, so the
    # epistemic part is 0; the point forecast is the noise-free path exactly (the mean of the
    # sampled paths would miss it by ~sqrt(0.25 k / (M S)) ft).
    model = constant_increment_model(8.0, 0.0, 0.0, sigma_fwd=0.5)
    hist = _history_at(1000.0, -500.0, -200.0, 0.0)
    horizons = [0.5, 1.0, 3.0]
    k = np.array([5, 10, 30])
    out = model.forecast(hist, horizons, seed=3, samples_per_member=2000)
    np.testing.assert_allclose(out.mean[0, :, 0], 1000.0 + 8.0 * k, rtol=0, atol=1e-9)
    np.testing.assert_allclose(out.epistemic_var[0, :, 0], 0.0, atol=1e-18)
    # M S = 4000 draws: the sample variance is within 3 x sqrt(2 / 4000) = 6.7 % of 0.25 k
    np.testing.assert_allclose(out.aleatoric_var[0, :, 0], 0.25 * k, rtol=0.067)
    assert out.aleatoric_var[0, :, 1].max() < 1e-6
    one = model.rollout(hist, horizons, np.random.default_rng(4), samples_per_member=2000)
    np.testing.assert_allclose(one.mean[0, :, 0], 1000.0 + 8.0 * k, rtol=0, atol=1e-9)
    np.testing.assert_allclose(one.var[0, :, 0], 0.25 * k, rtol=0.067)


def test_single_history_gives_horizon_by_state() -> None:
    model = random_forecaster()
    hist = turning_history(2, seed=4)
    one = model.forecast(hist[1], [1.0, 2.0], seed=5)
    both = model.forecast(hist, [1.0, 2.0], seed=5)
    assert one.mean.shape == (2, 12) and one.total_var.shape == (2, 12)
    assert both.mean.shape == (2, 2, 12)
    # the same seed and the same history give the same answer
    again = model.forecast(hist[1], [1.0, 2.0], seed=5)
    np.testing.assert_array_equal(one.mean, again.mean)


def test_origins_in_chunks_match_one_batch(monkeypatch) -> None:
    model = random_forecaster()
    hist = turning_history(5, seed=13)
    whole = model.rollout(hist, [0.3, 1.0, 2.5], sample_aleatoric=False)
    monkeypatch.setattr(fc, "ORIGIN_CHUNK", 2)
    parts = model.rollout(hist, [0.3, 1.0, 2.5], sample_aleatoric=False)
    np.testing.assert_allclose(parts.mean, whole.mean, rtol=1e-12, atol=1e-9)
    res = model.forecast(hist, [0.3, 1.0])
    f = res.as_forecast()
    assert f.pos_mean.shape == (5, 2, 3)
    np.testing.assert_array_equal(f.pos_var_epistemic, res.epistemic_var[..., 0:3])


def test_save_load_round_trip_identical(tmp_path) -> None:
    model = random_forecaster(members=3, seed=11)
    model.info["note"] = "round trip"
    save_forecaster(tmp_path / "m", model)
    loaded = load_forecaster(tmp_path / "m")
    hist = turning_history(3, seed=12)
    a = model.forecast(hist, [0.5, 1.0, 5.0], seed=1)
    b = loaded.forecast(hist, [0.5, 1.0, 5.0], seed=1)
    for k in ("mean", "epistemic_var", "aleatoric_var", "total_var"):
        np.testing.assert_array_equal(getattr(a, k), getattr(b, k))
    assert loaded.info["note"] == "round trip" and loaded.n_members == 3
    import json
    cfg = json.loads((tmp_path / "m" / "config.json").read_text())
    assert cfg["format"] == "forecaster-v1"


def test_corrupt_or_foreign_files_refused(tmp_path) -> None:
    save_forecaster(tmp_path / "m", random_forecaster())
    weights = tmp_path / "m" / fc.WEIGHTS
    raw = bytearray(weights.read_bytes())
    raw[-5] ^= 0xFF  # a weight byte (the tensor data sit at the end of the file)
    weights.write_bytes(bytes(raw))
    with pytest.raises(ValueError, match="digest") as info:
        load_forecaster(tmp_path / "m")
    assert "\n" not in str(info.value)
    (tmp_path / "n").mkdir()
    (tmp_path / "n" / "config.json").write_text('{"format": "uam-pinn ensemble v1"}')
    with pytest.raises(ValueError, match="forecaster-v1"):
        load_forecaster(tmp_path / "n")
    with pytest.raises(ValueError, match="not found"):
        load_forecaster(tmp_path / "missing")


@pytest.mark.parametrize("history, match", [
    (np.zeros((201, 11)), r"\(N, T, 12\)"),
    (np.zeros((2, 201, 12, 1)), r"\(N, T, 12\)"),
    (np.zeros((2, 150, 12)), "at least 201"),
    (np.zeros((0, 201, 12)), "empty"),
    (np.full((201, 12), np.nan), "NaN"),
    ("history", "numeric"),
])
def test_bad_history_one_line_error(history, match: str) -> None:
    model = random_forecaster()
    with pytest.raises(ValueError, match=match) as info:
        model.forecast(history, [1.0])
    assert "\n" not in str(info.value)


@pytest.mark.parametrize("horizons", [[], [0.0], [-1.0], [[1.0]], [float("nan")], ["a"]])
def test_bad_horizons_one_line_error(horizons) -> None:
    model = random_forecaster()
    with pytest.raises(ValueError, match="horizons_s") as info:
        model.forecast(np.zeros((201, 12)), horizons)
    assert "\n" not in str(info.value)


def test_flight_plan_refused_and_bad_config() -> None:
    model = random_forecaster()
    with pytest.raises(ValueError, match="flight_plan"):
        model.forecast(np.zeros((201, 12)), [1.0], flight_plan=np.zeros((10, 7)))
    with pytest.raises(ValueError, match="step_s"):
        FeatureConfig(step_s=0.2)
    with pytest.raises(ValueError, match="history_step_s"):
        FeatureConfig(history_step_s=0.0123, step_s=0.0123)
    with pytest.raises(ValueError, match=r"\(\.\.\., 11, 12\)"):
        model.step(np.zeros((2, 5, 12)))


# --------------------------------------------------------------------------- kinematic prior
def test_kinematic_step_matches_hand_computed_cases() -> None:
    s = torch.zeros(2, 12, dtype=torch.float64)
    s[:, 3] = 100.0                                    # u = 100 ft/s
    s[1, 10] = 0.1                                     # pitched up 0.1 rad
    s[1, 8] = 0.2                                      # yaw rate 0.2 rad/s
    s[:, 11] = 2.0                                     # any heading: the step is local
    k = fc.kinematic_step(s, 0.1).numpy()
    np.testing.assert_allclose(k[0], [10.0] + [0.0] * 11, atol=1e-12)
    want = np.zeros(12)
    want[0], want[2] = 10.0 * math.cos(0.1), -10.0 * math.sin(0.1)   # climbing: z decreases
    want[11] = 0.1 * 0.2 / math.cos(0.1)                             # psi_dot = r / cos(theta)
    want[9] = 0.1 * 0.2 * math.tan(0.1)                              # phi_dot = r tan(theta)
    np.testing.assert_allclose(k[1], want, atol=1e-12)


def zero_residual_model(feature: FeatureConfig) -> Forecaster:
    """Zero weights, zero increment mean, unit increment std, ~1e-6 variance: every step is
    the feature config's prior alone (or no motion without one)."""
    net = NetworkConfig(members=2, hidden=(8,))
    head = build_head(feature, net)
    with torch.no_grad():
        for p in head.body.parameters():
            p.zero_()
        head.body.biases[-1][..., 12:] = -30.0
    norm = FeatureNorm(torch.zeros(feature.n_features), torch.ones(feature.n_features),
                       torch.zeros(12, dtype=torch.float64), torch.ones(12, dtype=torch.float64))
    return Forecaster(feature, net, head, norm)


def test_zero_residual_with_the_prior_flies_a_straight_line_exactly() -> None:
    # Zero weights and zero increment mean: the forecast is the kinematic prior alone, which
    # is exact for steady straight flight at any heading and climb angle.
    feature = FeatureConfig(kinematic_prior=True)
    model = zero_residual_model(feature)
    net, head, norm = model.net, model.head, model.norm
    t = np.arange(201) * DT
    theta, psi, u = 0.05, 0.8, 90.0
    vel = u * np.array([math.cos(theta) * math.cos(psi), math.cos(theta) * math.sin(psi),
                        -math.sin(theta)])
    hist = np.zeros((201, 12))
    hist[:, 0:3] = np.array([3000.0, -4000.0, -500.0]) + t[:, None] * vel
    hist[:, 3], hist[:, 10], hist[:, 11] = u, theta, psi
    out = model.rollout(hist[None], [0.5, 5.0, 15.0], sample_aleatoric=False)
    for i, h in enumerate([0.5, 5.0, 15.0]):
        np.testing.assert_allclose(out.mean[0, i, 0:3], hist[-1, 0:3] + h * vel, atol=1e-8)
    # without the prior the same zero network stands still: the prior is what moves it
    still = Forecaster(FeatureConfig(), net, head, norm).rollout(hist[None], [5.0],
                                                                 sample_aleatoric=False)
    np.testing.assert_allclose(still.mean[0, 0, 0:3], hist[-1, 0:3], atol=1e-8)


@pytest.mark.parametrize("angle", [0.9, -2.2])
def test_forecast_with_the_prior_stays_equivariant(angle: float) -> None:
    base = random_forecaster()
    feature = FeatureConfig(kinematic_prior=True)
    model = Forecaster(feature, base.net, base.head, base.norm)
    hist = turning_history(3, seed=8)
    a = model.rollout(hist, [1.0, 5.0], np.random.default_rng(2))
    b = model.rollout(transform(hist, angle, (5000.0, 5000.0)), [1.0, 5.0],
                      np.random.default_rng(2))
    np.testing.assert_allclose(b.mean[..., 0:3], transform(a.mean, angle, (5000.0, 5000.0))[..., 0:3],
                               rtol=0, atol=1e-6)


def test_training_with_the_prior_learns_a_smaller_residual() -> None:
    # On steady turning flight most of each increment is the kinematic step: the residual the
    # network must learn (the normalisation's increment std) is far smaller than the increment.
    from test_forecaster_plan import _frame

    from uam_pinn.training import forecaster as tf

    frame = _frame(2, 3.0)
    plain = tf.build_sequences(frame, FeatureConfig(), 2, 0.5)
    std_plain = tf.fit_norm(plain, FeatureConfig()).inc_std.numpy()
    std_prior = tf.fit_norm(plain, FeatureConfig(kinematic_prior=True)).inc_std.numpy()
    assert std_prior[0] < 0.2 * std_plain[0]            # forward position increment
    cfg = tf.ForecasterTrainConfig(feature=FeatureConfig(kinematic_prior=True), members=2,
                                   hidden=(16,), epochs=1, unroll=2, origins_stride_s=0.5,
                                   batch_size=64)
    model, _ = tf.train_forecaster(frame, frame, cfg)
    assert model.feature.kinematic_prior
