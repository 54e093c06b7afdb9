"""PINN losses: Gaussian NLL data term plus equation-of-motion residuals (docs/design.md).

The predictor maps the physical state s_t to a Gaussian over s_{t+h}. Along a trajectory the
prediction moves as d s_hat(t+h)/dt = J_f(s_t) s_dot(t) (forward-mode AD with the recorded
derivative as tangent; ``ensemble.forward_with_tangent`` writes it out for the MLP, equal to
``torch.func.jvp`` and ~6x faster on CPU); for the exact flow map this equals the EoM right-hand side
at (s(t+h), F(t+h)). The residual of that identity on u, v, w (L_trans) and p, q, r (L_rot),
in physical units divided by the training std of each derivative, is the physics loss. The EoM
is ``uam_pinn.physics.eom.state_derivative``, the same function the simulator integrates.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import NamedTuple

import torch
from torch import nn

from uam_pinn.models import target as targets
from uam_pinn.models.ensemble import GaussianHead, MeanHead
from uam_pinn.models.options import DataLoss, PhysicsDerivative, Target
from uam_pinn.physics.eom import RigidBody, state_derivative

TRANS = slice(3, 6)  # u, v, w
ROT = slice(6, 9)  # p, q, r


def trapezoid_residual(s_t, s_hat, sdot_t, fm_next, horizon_s: float, body: RigidBody):
    """Finite-difference EoM residual of a predicted next state, physical units per second:

        r = (s_hat - s_t) / h - (s_dot(t) + EoM(s_hat, F(t + h))) / 2,

    the difference quotient against the trapezoid of the EoM over [t, t + h] (second-order
    accurate at the mid-point; the end-point EoM alone would be first order). States (..., 12)
    in physical units, forces/moments (..., 6) in lbf and ft lbf, ``h`` in s; numpy arrays or
    torch tensors. The one definition: the PINN's finite-difference loss and the evaluation's
    physics-consistency score of every model both call it."""
    return (s_hat - s_t) / horizon_s - 0.5 * (sdot_t + state_derivative(s_hat, fm_next, body))


@dataclass(frozen=True)
class Normalisation:
    """Statistics of the training split (physical units), as tensors of shape (12,).

    Attributes:
        centre, half_range: min-max scaler of the states (input normalisation).
        delta_std: std of s_{t+h} - s_t (delta target scale).
        deriv_std: std of each state derivative (physics residual scale).
    """

    centre: torch.Tensor
    half_range: torch.Tensor
    delta_std: torch.Tensor
    deriv_std: torch.Tensor

    def to(self, device: torch.device | str, dtype: torch.dtype) -> "Normalisation":
        return Normalisation(*(t.to(device=device, dtype=dtype) for t in (
            self.centre, self.half_range, self.delta_std, self.deriv_std)))


class PairBatch(NamedTuple):
    """A batch of training pairs in physical units, each (M, B, ...) or (B, ...)."""

    s_t: torch.Tensor  # (.., 12) state at t
    s_next: torch.Tensor  # (.., 12) state at t + h
    sdot_t: torch.Tensor  # (.., 12) recorded derivative at t
    fm_next: torch.Tensor  # (.., 6) recorded forces/moments at t + h
    fm_t: torch.Tensor  # (.., 6) recorded forces/moments at t (finite-difference option)


class StatePredictor(nn.Module):
    """Physical s_t -> (mean, variance) of s_{t+h}, physical units; normalisation inside.

    With a ``MeanHead`` (no variance head) the variance is ``None``.
    """

    def __init__(self, head: GaussianHead | MeanHead, norm: Normalisation, target: Target) -> None:
        super().__init__()
        self.head = head
        self.norm = norm
        self.target = Target(target)

    def output_scale(self) -> torch.Tensor:
        return targets.target_scale(self.target, self.norm.half_range, self.norm.delta_std)

    def normalised(self, s_t: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor | None]:
        """Network mean and variance in the target space (normalised units)."""
        return self.head((s_t - self.norm.centre) / self.norm.half_range)

    def to_physical(self, s_t: torch.Tensor, mean_n: torch.Tensor) -> torch.Tensor:
        return targets.to_physical(self.target, s_t, mean_n, self.norm.centre,
                                   self.output_scale())

    def target_normalised(self, s_t: torch.Tensor, s_next: torch.Tensor) -> torch.Tensor:
        return targets.normalise_target(self.target, s_t, s_next, self.norm.centre,
                                        self.output_scale())

    def forward(self, s_t: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor | None]:
        mean_n, var_n = self.normalised(s_t)
        var = None if var_n is None else var_n * self.output_scale() ** 2
        return self.to_physical(s_t, mean_n), var

    def mean_and_tangent(self, s_t: torch.Tensor, tangent: torch.Tensor
                         ) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor, torch.Tensor]:
        """Physical mean, its derivative J_f(s_t) tangent (physical), and the normalised
        mean/variance. Forward-mode through the normalisation (linear) and the network."""
        mean_n, var_n, dmean_n = self.head.forward_with_tangent(
            (s_t - self.norm.centre) / self.norm.half_range, tangent / self.norm.half_range)
        if self.target is Target.delta:
            dmean = tangent + dmean_n * self.norm.delta_std
        else:
            dmean = dmean_n * self.norm.half_range
        return self.to_physical(s_t, mean_n), dmean, mean_n, var_n


def data_loss(mean_n: torch.Tensor, var_n: torch.Tensor | None, y_n: torch.Tensor,
              kind: DataLoss, beta: float = 0.5) -> torch.Tensor:
    """Per-member data loss (M,), averaged over batch and state components."""
    err2 = (y_n - mean_n) ** 2
    if var_n is None and kind is not DataLoss.mse:
        raise ValueError(f"data_loss {kind.value!r} needs a variance head; a mean-only "
                         "network trains with 'mse'")
    if kind is DataLoss.mse:
        per = err2
    else:
        per = 0.5 * (torch.log(var_n) + err2 / var_n)
        if kind is DataLoss.beta_nll:
            per = per * var_n.detach() ** beta
    return per.mean(dim=(-2, -1))


def loss_terms(predictor: StatePredictor, batch: PairBatch, body: RigidBody, lam: float,
               data_kind: DataLoss = DataLoss.nll, derivative: PhysicsDerivative =
               PhysicsDerivative.jvp, horizon_s: float = 0.005, beta: float = 0.5
               ) -> dict[str, torch.Tensor]:
    """Named loss terms per member, each of shape (M,): data, trans, rot, total.

    ``total = data + lam * (trans + rot)``; with ``lam == 0`` the physics terms are still
    reported (for monitoring) but detached, so they contribute nothing to the gradient.
    """
    if derivative is PhysicsDerivative.jvp:
        s_hat, ds_hat, mean_n, var_n = predictor.mean_and_tangent(batch.s_t, batch.sdot_t)
        res = (ds_hat - state_derivative(s_hat, batch.fm_next, body)) / predictor.norm.deriv_std
    else:
        mean_n, var_n = predictor.normalised(batch.s_t)
        s_hat = predictor.to_physical(batch.s_t, mean_n)
        res = trapezoid_residual(batch.s_t, s_hat, batch.sdot_t, batch.fm_next, horizon_s,
                                 body) / predictor.norm.deriv_std
    y_n = predictor.target_normalised(batch.s_t, batch.s_next)
    terms = {
        "data": data_loss(mean_n, var_n, y_n, data_kind, beta),
        "trans": (res[..., TRANS] ** 2).mean(dim=(-2, -1)),
        "rot": (res[..., ROT] ** 2).mean(dim=(-2, -1)),
    }
    if lam == 0.0:
        terms["trans"], terms["rot"] = terms["trans"].detach(), terms["rot"].detach()
        terms["total"] = terms["data"]
    else:
        terms["total"] = terms["data"] + lam * (terms["trans"] + terms["rot"])
    return terms
