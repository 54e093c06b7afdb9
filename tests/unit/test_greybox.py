"""The grey-box forecaster (uam_pinn.models.greybox) and the forecaster's physics variants
(uam_pinn.training.greybox): the held-force integrator against analytic motion, invariances,
step-mean force targets, force R2, pretraining on recorded forces and the EoM-residual loss."""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pandas as pd
import pytest
import torch
from test_train_forecaster import SMALL, segments

from uam_pinn.data.schema import FORCES_MOMENTS, STATES, TRUE_STATES
from uam_pinn.models.forecaster import FeatureConfig, FeatureNorm, NetworkConfig
from uam_pinn.models.greybox import (
    ForceNorm,
    GreyBoxForecaster,
    build_greybox_head,
    own_frame,
    physics_increment,
    rk4_held,
)
from uam_pinn.physics.eom import state_derivative
from uam_pinn.sim.vehicle import LiftCruiseVehicle
from uam_pinn.training import greybox as tg
from uam_pinn.training.forecaster import (
    ForecasterTrainConfig,
    build_sequences,
    fit_norm,
    forecaster_loss,
)

BODY = LiftCruiseVehicle().body


def trim_forces(states: np.ndarray) -> np.ndarray:
    """Forces and moments (..., 6) that hold u v w p q r of ``states`` (..., 12) constant."""
    sd0 = state_derivative(states, np.zeros(states.shape[:-1] + (6,)), BODY)
    forces = -BODY.mass * sd0[..., 3:6]
    moments = -np.einsum("ij,...j->...i", np.asarray(BODY.inertia), sd0[..., 6:9])
    return np.concatenate([forces, moments], -1)


def with_forces(frame: pd.DataFrame) -> pd.DataFrame:
    out = frame.copy()
    out[list(FORCES_MOMENTS)] = trim_forces(frame[list(TRUE_STATES)].to_numpy())
    return out


def _state(u=60.0, w=2.0, q=0.0, r=0.0, phi=0.0, theta=0.03, x=0.0, y=0.0, z=-300.0, psi=0.0):
    return torch.tensor([x, y, z, u, 0.0, w, 0.0, q, r, phi, theta, psi], dtype=torch.float64)


def test_rk4_held_reproduces_uniform_acceleration_exactly() -> None:
    """Level, no rates, forces that leave a constant body acceleration a along x: u(t) = u0 +
    a t and x(t) = u0 t + a t^2 / 2 (RK4 is exact on polynomials of degree <= 4)."""
    s0 = _state(u=50.0, w=0.0, theta=0.0)
    a = 3.0
    fm = torch.from_numpy(trim_forces(s0.numpy()))
    fm[0] += BODY.mass * a
    end = rk4_held(s0, fm, BODY, 0.4, 3)
    assert float(end[3]) == pytest.approx(50.0 + a * 0.4, abs=1e-10)
    assert float(end[0]) == pytest.approx(50.0 * 0.4 + 0.5 * a * 0.4 ** 2, abs=1e-10)
    np.testing.assert_allclose(end[[1, 2, 4, 5, 6, 7, 8, 9, 10, 11]].numpy(),
                               s0[[1, 2, 4, 5, 6, 7, 8, 9, 10, 11]].numpy(), atol=1e-10)
    with pytest.raises(ValueError, match="substeps"):
        rk4_held(s0, fm, BODY, 0.1, 0)


def test_rk4_held_converges_at_fourth_order_in_a_steady_turn() -> None:
    """Trim forces of a coordinated-ish level turn: the rates stay constant, the heading
    advances by r t, and halving the sub-step cuts the position error ~16x."""
    s0 = _state(u=80.0, w=0.0, theta=0.0, r=0.2)
    fm = torch.from_numpy(trim_forces(s0.numpy()))
    exact_psi = 0.2 * 1.0
    ends = [rk4_held(s0, fm, BODY, 1.0, n) for n in (2, 4, 8)]
    for e in ends:
        assert float(e[11]) == pytest.approx(exact_psi, abs=1e-12)
        assert float(e[8]) == pytest.approx(0.2, abs=1e-12)
    # exact circle: x = u/r sin(r t), y = u/r (1 - cos(r t))
    exact = np.array([80 / 0.2 * math.sin(0.2), 80 / 0.2 * (1 - math.cos(0.2))])
    errs = [np.linalg.norm(e[:2].numpy() - exact) for e in ends]
    assert errs[0] / errs[1] > 12 and errs[1] / errs[2] > 12, errs


def test_physics_increment_ignores_position_and_heading() -> None:
    base = _state(q=0.05, r=-0.1, phi=0.1)
    fm = torch.from_numpy(trim_forces(base.numpy())) + torch.tensor([30.0, -20, 50, 40, -10, 5])
    inc = physics_increment(base, fm, BODY, 0.1, 4)
    moved = base.clone()
    moved[[0, 1, 2, 11]] = torch.tensor([5280.0, -3000.0, -900.0, 2.5], dtype=torch.float64)
    np.testing.assert_allclose(physics_increment(moved, fm, BODY, 0.1, 4).numpy(), inc.numpy(),
                               atol=1e-12)
    assert float(own_frame(moved)[[0, 1, 2, 11]].abs().max()) == 0.0


def _untrained_greybox(feature: FeatureConfig) -> GreyBoxForecaster:
    net = NetworkConfig(members=3, hidden=(16,), seed=4)
    head = build_greybox_head(feature, net)
    f = feature.n_features
    norm = FeatureNorm(torch.zeros(f, dtype=torch.float64), torch.full((f,), 10.0,
                       dtype=torch.float64), torch.zeros(12, dtype=torch.float64),
                       torch.full((12,), 0.01, dtype=torch.float64))
    trim = trim_forces(_state().numpy())
    force_norm = ForceNorm(torch.from_numpy(trim), torch.full((6,), 50.0, dtype=torch.float64))
    return GreyBoxForecaster(feature, net, head, norm, force_norm, BODY, substeps=4)


def test_greybox_forecast_is_equivariant_to_shifts_and_heading_rotations() -> None:
    model = _untrained_greybox(FeatureConfig())
    rng = np.random.default_rng(0)
    n_t = FeatureConfig().n_samples
    t = np.arange(n_t) * 0.005
    hist = np.zeros((2, n_t, 12))
    hist[:, :, 3], hist[:, :, 5], hist[:, :, 10] = 60.0, 2.0, 0.03
    hist[:, :, 0] = 60.0 * t
    hist += rng.normal(size=hist.shape) * 1e-3
    out = model.forecast(hist, [0.5, 2.0], seed=1)
    shift, rot = np.array([5000.0, -5000.0]), 1.3
    c, s = math.cos(rot), math.sin(rot)
    moved = hist.copy()
    moved[..., 0] = c * hist[..., 0] - s * hist[..., 1] + shift[0]
    moved[..., 1] = s * hist[..., 0] + c * hist[..., 1] + shift[1]
    moved[..., 11] = hist[..., 11] + rot
    out2 = model.forecast(moved, [0.5, 2.0], seed=1)
    x, y = out.mean[..., 0], out.mean[..., 1]
    np.testing.assert_allclose(out2.mean[..., 0], c * x - s * y + shift[0], atol=1e-6)
    np.testing.assert_allclose(out2.mean[..., 1], s * x + c * y + shift[1], atol=1e-6)
    np.testing.assert_allclose(out2.mean[..., 2:11], out.mean[..., 2:11], atol=1e-8)
    np.testing.assert_allclose(out2.mean[..., 11], out.mean[..., 11] + rot, atol=1e-9)
    assert np.all(out.total_var > 0) and np.isfinite(out.mean).all()


def test_greybox_mean_step_is_the_equations_of_motion_under_its_forces() -> None:
    """The physics residual of the mean step is zero by construction: the step from the
    network's forces equals integrating physics.eom with those forces (a 10x finer RK4 agrees
    to 1e-6 ft, so the 4 sub-steps are converged too)."""
    model = _untrained_greybox(FeatureConfig())
    buf = torch.zeros(2, FeatureConfig().n_buffer, 12, dtype=torch.float64)
    buf[..., 3], buf[..., 10], buf[..., 11] = 60.0, 0.03, 0.7
    fm = model.forces(buf)  # (3, 2, 6)
    nxt = model.step(buf)  # no noise: the mean
    fine = physics_increment(buf[:, -1].expand(3, -1, -1), fm, BODY, 0.1, 40)
    from uam_pinn.models.forecaster import local_increment

    inc = local_increment(buf[:, -1].expand(3, -1, -1), nxt)
    np.testing.assert_allclose(inc.numpy(), fine.numpy(), atol=1e-6)
    with pytest.raises(ValueError, match="kinematic_prior and plan_prior must be off"):
        GreyBoxForecaster(FeatureConfig(kinematic_prior=True), model.net, model.head, model.norm,
                          model.force_norm, BODY)


def test_sequences_carry_the_step_mean_recorded_forces() -> None:
    df = with_forces(segments(2, seconds=2.0))
    rng = np.random.default_rng(3)
    df[list(FORCES_MOMENTS)] += rng.normal(size=(len(df), 6))
    seq = build_sequences(df, FeatureConfig(), unroll=3, origins_stride_s=0.5, with_forces=True)
    assert seq.forces.shape == (len(seq), 3, 6)
    seg0 = df[df.segment_id == 0][list(FORCES_MOMENTS)].to_numpy()
    # first sequence: origin at sample 200, step 1 covers samples 220 ... 239
    np.testing.assert_allclose(seq.forces[0, 1].numpy(), seg0[220:240].mean(0), rtol=1e-5)
    assert build_sequences(df, FeatureConfig(), 3, 0.5).forces is None
    with pytest.raises(ValueError, match="lack columns"):
        build_sequences(df.drop(columns=["Y"]), FeatureConfig(), 3, 0.5, with_forces=True)


def test_force_r2() -> None:
    y = np.random.default_rng(0).normal(size=(50, 6))
    assert tg.force_r2(y, y)["mean"] == pytest.approx(1.0)
    assert tg.force_r2(np.broadcast_to(y.mean(0), y.shape), y)["X"] == pytest.approx(0.0, abs=1e-12)
    assert tg.force_r2(y + 1.0, y)["N"] < 0.5


GB_CONFIG = dict(SMALL, feature=FeatureConfig(kinematic_prior=False))


def test_greybox_pretrains_on_the_recorded_forces_and_forecasts_turns() -> None:
    train, val = with_forces(segments(8, seed=11)), with_forces(segments(3, seed=12))
    config = ForecasterTrainConfig(epochs=3, patience=5, noise_injection=False, **GB_CONFIG)
    model, info = tg.train_greybox(train, val, config, BODY,
                                   tg.GreyBoxConfig(substeps=2, pretrain_epochs=15,
                                                    pretrain_lr=3e-3))
    # the side force of a turn is m r u: learnable from the history's turn rate and speed
    assert info["force_r2_val_pretrained"]["Y"] > 0.8, info["force_r2_val_pretrained"]
    assert info["pretrain_mse"][-1] < 0.5 * info["pretrain_mse"][0]
    test = segments(3, seconds=2.0, seed=13)
    hist = np.stack([g[list(STATES)].to_numpy()[:201] for _, g in test.groupby("segment_id")])
    truth = np.stack([g[list(TRUE_STATES)].to_numpy() for _, g in test.groupby("segment_id")])
    out = model.forecast(hist, [1.0], seed=0)
    err = np.linalg.norm(out.mean[:, 0, :3] - truth[:, 400, :3], axis=-1)
    flown = truth[:, 0, 3]
    assert (err < 0.05 * flown).all(), (err, flown)


def test_physics_loss_is_the_forecaster_loss_at_lambda_zero_and_zero_on_a_trim_hover() -> None:
    df = with_forces(segments(3, seed=21))
    config = ForecasterTrainConfig(**SMALL)
    seq = build_sequences(df, config.feature, config.unroll, 0.5, with_forces=True)
    norm = fit_norm(seq, config.feature).to(torch.float32)
    from uam_pinn.models.forecaster import build_head

    head = build_head(config.feature, NetworkConfig(members=2, hidden=(8,), seed=0))
    scale = torch.ones(6)
    plain = forecaster_loss(norm, config)(head, seq)["nll"]
    zero = tg.physics_loss(norm, config, BODY, 0.0, scale)(head, seq)
    assert torch.equal(zero["nll"], plain)
    one = tg.physics_loss(norm, config, BODY, 1.0, scale)(head, seq)
    assert float(one["eom"]) > 0 and float(one["nll"] - plain) == pytest.approx(
        2 * float(one["eom"]), rel=1e-4)  # summed over the 2 members
    # a hover at trim with a network that predicts no change: no residual at all
    hover = seq.take(torch.arange(4))
    state = torch.zeros(12)
    state[2] = -100.0
    buf = state.expand_as(hover.buffer).clone()
    trim = torch.from_numpy(trim_forces(state.double().numpy())).float()
    hover = dataclasses.replace(hover, buffer=buf, truth=state.expand_as(hover.truth).clone(),
                                forces=trim.expand(*hover.truth.shape[:2], 6).clone())
    still = dataclasses.replace(config, feature=dataclasses.replace(config.feature,
                                                                   kinematic_prior=False))
    zero_head = build_head(still.feature, NetworkConfig(members=2, hidden=(8,), seed=0))
    with torch.no_grad():
        zero_head.body.weights[-1].zero_()
        zero_head.body.biases[-1].zero_()
    hnorm = dataclasses.replace(norm, inc_mean=torch.zeros(12))
    terms = tg.physics_loss(hnorm, still, BODY, 1.0, scale)(zero_head, hover)
    assert float(terms["eom"]) < 1e-8
