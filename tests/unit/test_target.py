"""The one definition of the one-step target (models.target) and of the finite-difference EoM
residual (models.pinn.trapezoid_residual): analytic cases, numpy = torch, and both users of
each (PINN / GMR, PINN loss / evaluation score) reading the same definition."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from uam_pinn.evaluation.onestep import physics_residual
from uam_pinn.models import target as targets
from uam_pinn.models.config import ModelConfig, build_predictor
from uam_pinn.models.gmr import fit_gmr
from uam_pinn.models.options import PhysicsDerivative, Target
from uam_pinn.models.pinn import Normalisation, PairBatch, loss_terms, trapezoid_residual
from uam_pinn.sim.vehicle import LiftCruiseVehicle
from uam_pinn.training.gmr import GmrConfig

RNG = np.random.default_rng(4)
CENTRE, HALF, DSTD = RNG.normal(size=12), RNG.uniform(1, 3, 12), RNG.uniform(0.1, 0.5, 12)
BODY = LiftCruiseVehicle().body


@pytest.mark.parametrize("target", list(Target))
def test_round_trip_recovers_the_next_state_in_numpy_and_torch(target: Target) -> None:
    s_t, s_next = RNG.normal(size=(50, 12)) * 10, RNG.normal(size=(50, 12)) * 10
    scale = targets.target_scale(target, HALF, DSTD)
    y = targets.normalise_target(target, s_t, s_next, CENTRE, scale)
    np.testing.assert_allclose(targets.to_physical(target, s_t, y, CENTRE, scale), s_next,
                               rtol=0, atol=1e-12)
    t = [torch.from_numpy(a) for a in (s_t, s_next, CENTRE, scale)]
    y_torch = targets.normalise_target(target, t[0], t[1], t[2], t[3])
    np.testing.assert_array_equal(y_torch.numpy(), y)


def test_analytic_values_of_each_target() -> None:
    s_t = RNG.normal(size=(3, 12))
    # delta: one increment std ahead is 1 in every component, whatever the centre
    y = targets.normalise_target("delta", s_t, s_t + DSTD, CENTRE, targets.target_scale(
        "delta", HALF, DSTD))
    np.testing.assert_allclose(y, 1.0, rtol=1e-12)
    # absolute: the centre is 0 and centre + half range is 1, whatever s_t
    scale = targets.target_scale("absolute", HALF, DSTD)
    np.testing.assert_array_equal(scale, HALF)
    y = targets.normalise_target("absolute", s_t, np.stack([CENTRE, CENTRE + HALF]), CENTRE, scale)
    np.testing.assert_allclose(y, [[0.0] * 12, [1.0] * 12], atol=1e-12)
    with pytest.raises(ValueError):
        targets.target_scale("increment", HALF, DSTD)


@pytest.mark.parametrize("target", ["delta", "absolute"])
def test_the_pinn_predictor_uses_the_shared_target(target: str) -> None:
    norm = Normalisation(*(torch.from_numpy(a).float() for a in (CENTRE, HALF, DSTD, DSTD)))
    pred = build_predictor([0, 1], ModelConfig(hidden=(8, 8), target=target), norm, seed=0)
    s_t = torch.randn(20, 12)
    s_next = s_t + 0.3 * torch.randn(20, 12)
    y = pred.target_normalised(s_t, s_next)
    # an output equal to the target reproduces the next state: the two directions agree
    torch.testing.assert_close(pred.to_physical(s_t, y), s_next, rtol=0, atol=1e-4)
    expected = (s_next - (s_t if target == "delta" else norm.centre)) / (
        norm.delta_std if target == "delta" else norm.half_range)
    torch.testing.assert_close(y, expected)


def _flight(n: int = 40) -> tuple[np.ndarray, ...]:
    s = RNG.normal(size=(n, 12))
    s[:, 3] += 100.0  # forward flight
    return s, s + 0.01 * RNG.normal(size=(n, 12)), RNG.normal(size=(n, 12)), \
        RNG.normal(size=(n, 6)) * 50


def test_trapezoid_residual_is_the_same_in_numpy_and_torch() -> None:
    s_t, s_hat, sdot, fm = _flight()
    res = trapezoid_residual(s_t, s_hat, sdot, fm, 0.005, BODY)
    res_t = trapezoid_residual(*(torch.from_numpy(a) for a in (s_t, s_hat, sdot, fm)), 0.005, BODY)
    np.testing.assert_allclose(res_t.numpy(), res, rtol=1e-12, atol=1e-9)
    # s_hat = s_t + h * (sdot + EoM(s_hat))/2 would be exact; moving s_hat by e moves r by e/h
    shifted = trapezoid_residual(s_t, s_hat + 1e-3, sdot, fm, 0.005, BODY)
    assert not np.allclose(shifted, res)


def test_pinn_loss_and_evaluation_score_read_the_same_residual() -> None:
    """The PINN's finite-difference physics terms are the mean squares of the residual that
    the evaluation reports as RMS, on the same prediction and scale."""
    s_t, s_next, sdot, fm = _flight(64)
    std = RNG.uniform(0.5, 2.0, 12)
    norm = Normalisation(*(torch.from_numpy(a) for a in (CENTRE, HALF, DSTD, std)))
    pred = build_predictor([0], ModelConfig(hidden=(8, 8)), norm, seed=1).double()
    batch = PairBatch(*(torch.from_numpy(a) for a in (s_t, s_next, sdot, fm, fm)))
    terms = loss_terms(pred, batch, BODY, 1.0, derivative=PhysicsDerivative.finite_difference)
    with torch.no_grad():
        s_hat = pred(batch.s_t)[0][0].numpy()  # member 0: (64, 12)
    score = physics_residual(s_t, s_hat, sdot, fm, 0.005, BODY, std)
    assert float(terms["trans"][0]) == pytest.approx(score["rms_trans"] ** 2, rel=1e-9)
    assert float(terms["rot"][0]) == pytest.approx(score["rms_rot"] ** 2, rel=1e-9)


def test_gmr_config_and_fit_take_keywords_only() -> None:
    with pytest.raises(TypeError):
        GmrConfig(1)  # type: ignore[misc]
    x = RNG.normal(size=(40, 12))
    with pytest.raises(TypeError):
        fit_gmr(x, x, 2, "full", 10, 1e-6, 0)  # type: ignore[misc]
