"""The string options of the models, one Enum each (params validation offers exactly these).

Kept free of torch so that reading params does not import the models.
"""

from __future__ import annotations

from enum import Enum


class Target(str, Enum):
    """What the network outputs (params ``model.target``)."""

    delta = "delta"  # (s_{t+h} - s_t) / training std of the increment
    absolute = "absolute"  # min-max normalised s_{t+h} (the paper's literal setting)


class DataLoss(str, Enum):
    """Data term (params ``model.data_loss``)."""

    nll = "nll"  # Gaussian NLL, paper Eq. 13
    beta_nll = "beta_nll"  # Seitzer et al. 2022: NLL weighted by var^beta (stop-gradient)
    mse = "mse"  # mean only (variance head ignored)


class PhysicsDerivative(str, Enum):
    """How d s_hat/dt is obtained (params ``physics.derivative``)."""

    jvp = "jvp"  # J_f(s_t) s_dot(t), forward-mode AD (default)
    finite_difference = "finite_difference"  # (s_hat - s_t)/h vs trapezoid of the EoM (ablation)


class Activation(str, Enum):
    """Hidden-layer activation (params ``model.activation``)."""

    relu = "relu"
    tanh = "tanh"
    silu = "silu"
    gelu = "gelu"


class CovarianceType(str, Enum):
    """Covariance of each mixture component (params ``baselines.gmr.covariance_type``)."""

    full = "full"
    diag = "diag"


class DirectPrior(str, Enum):
    """What the direct forecaster's position is learned as the residual over (params
    ``direct.plan_prior``; ``models.direct.DirectConfig.prior``)."""

    cv = "cv"  # constant velocity of the latest buffered state
    plan = "plan"  # the planned position at each horizon
    blend = "blend"  # cv + w_h (plan - cv), w_h fitted per horizon (1 from plan_from_s on)
