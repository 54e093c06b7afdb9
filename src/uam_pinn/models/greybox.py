"""The grey-box forecaster: a network predicts the body forces and moments, the simulator's own
equations of motion (``physics.eom``) integrate them over each learned step.

Everything about the inputs, the buffer, the rollouts and the uncertainty is the forecaster's
(``models.forecaster``: own-frame history features, a learned 0.1 s step, one sampled path per
member); only the *mean* increment differs. Per member, the network maps the step's features
to the aero-propulsive forces and moments ``X Y Z`` (lbf) ``L M N`` (ft*lbf) in body axes,
gravity excluded (normalised by training statistics, ``ForceNorm``), held constant over the
step, and ``rk4_held`` integrates ``physics.eom.state_derivative`` with ``substeps`` RK4 steps
from the current state put in its own frame (x = y = z = psi = 0: flat earth, so the dynamics
do not depend on them). The result *is* the local increment (``models.forecaster.
local_increment``): the mean prediction satisfies the equations of motion exactly for the
forces the network chose, so its physics residual is zero by construction, and the forecast is
equivariant to shifts and heading rotations exactly as the forecaster's.

The variance head predicts the increment's variance (normalised by the training std of the
truth's deviation from the kinematic step, ``FeatureNorm.inc_std``): the process noise the
forces held over a step cannot explain, sampled along the rollout as the forecaster's.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import torch

from uam_pinn.models.ensemble import BatchedMLP, GaussianHead
from uam_pinn.models.forecaster import (
    N_STATES,
    FeatureConfig,
    FeatureNorm,
    Forecaster,
    NetworkConfig,
    step_inputs,
)
from uam_pinn.physics.eom import RigidBody, state_derivative

#: Forces and moments the network predicts (``data.schema.FORCES_MOMENTS`` order).
N_FORCES = 6
#: Smallest force normalisation std (lbf or ft*lbf).
MIN_FORCE_STD = 1e-6


def own_frame(state: torch.Tensor) -> torch.Tensor:
    """The state (..., 12) with x = y = z = psi = 0: the start of an own-frame integration."""
    zero = torch.zeros_like(state[..., :3])
    return torch.cat([zero, state[..., 3:11], torch.zeros_like(state[..., 11:12])], -1)


def rk4_held(state: torch.Tensor, forces_moments: torch.Tensor, body: RigidBody,
             duration_s: float, substeps: int) -> torch.Tensor:
    """The state (..., 12) after ``duration_s`` of the equations of motion with the forces and
    moments (..., 6) held constant (zero-order hold), by ``substeps`` classical RK4 steps.
    Differentiable (autograd passes through ``physics.eom``)."""
    if substeps < 1:
        raise ValueError(f"substeps = {substeps!r}: must be >= 1")
    h = duration_s / substeps
    s = state
    for _ in range(substeps):
        k1 = state_derivative(s, forces_moments, body)
        k2 = state_derivative(s + 0.5 * h * k1, forces_moments, body)
        k3 = state_derivative(s + 0.5 * h * k2, forces_moments, body)
        k4 = state_derivative(s + h * k3, forces_moments, body)
        s = s + (h / 6.0) * (k1 + 2.0 * k2 + 2.0 * k3 + k4)
    return s


def physics_increment(base: torch.Tensor, forces_moments: torch.Tensor, body: RigidBody,
                      step_s: float, substeps: int) -> torch.Tensor:
    """Local-frame increment (..., 12) of one learned step from ``base`` (..., 12) with the
    forces held: the own-frame integration's end minus its start."""
    start = own_frame(base)
    return rk4_held(start, forces_moments, body, step_s, substeps) - start


@dataclass(frozen=True)
class ForceNorm:
    """Training statistics (6,) of the step-mean recorded forces and moments."""

    mean: torch.Tensor
    std: torch.Tensor

    @classmethod
    def fit(cls, forces: np.ndarray) -> ForceNorm:
        f = np.asarray(forces, np.float64).reshape(-1, N_FORCES)
        return cls(torch.from_numpy(f.mean(0)), torch.from_numpy(np.maximum(f.std(0), MIN_FORCE_STD)))

    def to(self, dtype: torch.dtype) -> ForceNorm:
        return ForceNorm(self.mean.to(dtype), self.std.to(dtype))


def build_greybox_head(feature: FeatureConfig, net: NetworkConfig) -> GaussianHead:
    """Per member: 6 normalised force/moment means, then 12 increment variances."""
    body = BatchedMLP(range(net.members), feature.n_features, net.hidden, N_FORCES + N_STATES,
                      net.activation, net.seed)
    return GaussianHead(body, N_FORCES)


def head_forces(head: GaussianHead, feature: FeatureConfig, norm: FeatureNorm,
                force_norm: ForceNorm, buffer: torch.Tensor, points: torch.Tensor | None = None
                ) -> tuple[torch.Tensor, torch.Tensor]:
    """Per-member forces and moments (M, N, 6) in lbf / ft*lbf and normalised increment
    variances (M, N, 12) of buffers (M, N, K, 12) or (N, K, 12)."""
    x = (step_inputs(buffer, points) - norm.feat_mean) / norm.feat_std
    f_n, var = head(x)
    return f_n * force_norm.std + force_norm.mean, var


class GreyBoxForecaster(Forecaster):
    """A forecaster whose mean step is the equations of motion under predicted forces."""

    def __init__(self, feature: FeatureConfig, net: NetworkConfig, head: GaussianHead,
                 norm: FeatureNorm, force_norm: ForceNorm, body: RigidBody, substeps: int = 4,
                 info: dict | None = None) -> None:
        if feature.kinematic_prior or feature.plan_prior:
            raise ValueError("GreyBoxForecaster: the equations of motion are the whole mean "
                             "step; kinematic_prior and plan_prior must be off")
        super().__init__(feature, net, head, norm, info)
        self.force_norm, self.body, self.substeps = force_norm, body, int(substeps)
        self._force_norm64 = force_norm.to(torch.float64)

    @torch.no_grad()
    def forces(self, buffer: torch.Tensor, points: torch.Tensor | None = None) -> torch.Tensor:
        """Per-member forces and moments (M, N, 6) the network predicts for buffers."""
        buffer = torch.as_tensor(buffer, dtype=torch.float64)
        return head_forces(self._inference_head(), self.feature, self._norm64,
                           self._force_norm64, buffer, points)[0]

    @torch.no_grad()
    def increment(self, buffer: torch.Tensor, points: torch.Tensor | None = None
                  ) -> tuple[torch.Tensor, torch.Tensor]:
        """Per-member local increments (mean, var), each (M, N, 12), physical units: the mean
        by ``physics_increment`` of the predicted forces."""
        buffer = torch.as_tensor(buffer, dtype=torch.float64)
        if points is not None:
            points = torch.as_tensor(points, dtype=torch.float64)
        self._check_points(points)
        fm, var = head_forces(self._inference_head(), self.feature, self._norm64,
                              self._force_norm64, buffer, points)
        base = buffer[..., -1, :]
        if base.dim() < fm.dim():
            base = base.unsqueeze(0).expand(fm.shape[0], *base.shape)
        mean = physics_increment(base, fm, self.body, self.feature.step_s, self.substeps)
        return mean, var * self._norm64.inc_std ** 2

    def _increment64(self, buffer: np.ndarray, points: np.ndarray | None
                     ) -> tuple[np.ndarray, np.ndarray]:
        """The rollouts' numpy entry (``Forecaster._step64``): this model's torch ``increment``."""
        mean, var = self.increment(np.ascontiguousarray(buffer),
                                   None if points is None else np.ascontiguousarray(points))
        return mean.numpy(), var.numpy()
