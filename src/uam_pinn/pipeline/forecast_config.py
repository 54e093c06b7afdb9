"""Params -> the forecast protocol's settings (stage ``forecast`` and
``benchmarks/forecast_seeds.py``, which must score exactly as the stage does)."""

from __future__ import annotations

from uam_pinn.evaluation.forecasts import ForecastSettings
from uam_pinn.evaluation.protocol import ProtocolConfig
from uam_pinn.models.kalman import ImmConfig
from uam_pinn.pipeline.params import Params


def forecast_settings(params: Params) -> ForecastSettings:
    """The protocol of ``forecast.*``: origins, horizons (s) and sample step ``base.dt_s``, the
    baselines' fit window, the IMM's rate, the rollout sizes and the bootstrap; seed
    ``base.seed``."""
    f = params.forecast
    return ForecastSettings(
        protocol=ProtocolConfig(origin_step_s=f.origin_step_s, history_s=f.history_s,
                                horizons_s=tuple(f.horizons_s), dt_s=params.base.dt_s),
        fit_window_s=f.fit_window_s, imm=ImmConfig(rate_hz=f.imm_rate_hz),
        imm_tune_origins=f.imm_tune_origins, n_paths=f.n_paths, max_members=f.max_members,
        n_boot=f.n_boot, seed=params.base.seed)
