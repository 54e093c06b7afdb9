"""Params -> the forecaster's training config (stages ``train_forecaster`` and
``train_forecaster_plan``), apart from ``train_config`` so that the PINN and baseline stages do
not import (and depend on) the forecaster's code."""

from __future__ import annotations

from uam_pinn.models.forecaster import FeatureConfig
from uam_pinn.pipeline.params import Params
from uam_pinn.training.forecaster import ForecasterTrainConfig, NoiseInjection


def forecaster_config(params: Params, *, plan: bool = False) -> ForecasterTrainConfig:
    """The forecaster: ``forecaster.*``, seed ``base.seed``, sample step ``base.dt_s``; with
    ``plan`` the plan model, fed the flight plan at ``forecaster_plan.lookahead_s``, with noise
    injection as ``forecaster_plan.noise_injection`` says (``forecaster.noise.enabled`` is the
    forecaster's)."""
    f = params.forecaster
    feature = FeatureConfig(history_s=f.history_s, history_step_s=f.history_step_s,
                            step_s=f.step_s, dt_s=params.base.dt_s,
                            plan_lookahead_s=tuple(params.forecaster_plan.lookahead_s)
                            if plan else (), kinematic_prior=f.kinematic_prior,
                            plan_prior=plan and params.forecaster_plan.plan_prior,
                            history_fit_s=f.history_fit_s)
    noise = NoiseInjection(position_ft=f.noise.position_ft, velocity_fps=f.noise.velocity_fps,
                           rate_rps=f.noise.rate_rps, angle_rad=f.noise.angle_rad)
    return ForecasterTrainConfig(
        feature=feature, members=f.members, hidden=tuple(f.hidden), activation=f.activation,
        epochs=f.epochs, lr=f.lr, lr_schedule=f.lr_schedule, batch_size=f.batch_size, unroll=f.unroll,
        step_decay=f.step_decay, beta=f.beta, origins_stride_s=f.origins_stride_s,
        noise_injection=params.forecaster_plan.noise_injection if plan else f.noise.enabled,
        noise=noise, patience=f.patience, max_val_sequences=f.max_val_sequences,
        seed=params.base.seed, threads=f.threads)
