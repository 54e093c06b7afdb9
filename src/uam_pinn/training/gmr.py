"""Fitting the GMR baseline (the paper's Section III.E) on the PINN's training pairs.

The mixture is fitted to the joint density of (x, y), x the min-max normalised state s_t and y
the one-step target in normalised units (``uam_pinn.models.target``), on a seeded subset of the
pairs the PINN trains on (same horizon, stride and segments).
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np

from uam_pinn.models import store
from uam_pinn.models import target as targets
from uam_pinn.models.gmr import GmrPredictor, fit_gmr
from uam_pinn.models.options import CovarianceType, Target
from uam_pinn.training.pairs import load_training_pairs


@dataclass(frozen=True, kw_only=True)
class GmrConfig:
    """The pairs (as the PINN's: ``horizon_steps`` samples ahead, every ``stride``-th start,
    the first ``n_segments`` training segments) and the EM settings of scikit-learn's
    ``GaussianMixture``; ``max_samples`` pairs at most, drawn with ``seed``."""

    horizon_steps: int
    target: Target = Target.delta
    stride: int = 1
    n_segments: int | None = None
    residual_scale: str = "derivative"
    n_components: int = 8
    covariance_type: CovarianceType = CovarianceType.full
    max_samples: int = 20_000
    max_iter: int = 300
    reg_covar: float = 1e-6
    seed: int = 0


def train_gmr(data_dir: Path, *, config: GmrConfig) -> GmrPredictor:
    """Fit the GMR on the pairs of ``data_dir/train.parquet`` (its ``scaler.json`` beside).

    The fit statistics (time, EM iterations, convergence, log-likelihood) and the scaler's
    sha256 are in the returned model's ``info``."""
    pairs, norm = load_training_pairs(data_dir, horizon_steps=config.horizon_steps,
                                      stride=config.stride, n_segments=config.n_segments,
                                      residual_scale=config.residual_scale)
    s_t, s_next = pairs.s_t.double().numpy(), pairs.s_next.double().numpy()
    centre, half = norm.centre.double().numpy(), norm.half_range.double().numpy()
    out_scale = targets.target_scale(config.target, half, norm.delta_std.double().numpy())
    y = targets.normalise_target(config.target, s_t, s_next, centre, out_scale)
    rng = np.random.default_rng([config.seed, 7])
    pick = np.sort(rng.choice(len(s_t), size=min(config.max_samples, len(s_t)), replace=False))
    weights, means, covs, info = fit_gmr(
        (s_t[pick] - centre) / half, y[pick], n_components=config.n_components,
        covariance_type=CovarianceType(config.covariance_type).value,
        max_iter=config.max_iter, reg_covar=config.reg_covar, seed=config.seed)
    info["scaler_sha256"] = store.sha256_file(data_dir / "scaler.json")
    return GmrPredictor(weights, means, covs, centre, half, out_scale,
                        Target(config.target).value, config.horizon_steps, info)
