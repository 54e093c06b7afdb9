"""Score forecasters' conflict probabilities on encounters (arrays from ``sim.encounters``).

Every forecaster forecasts both aircraft of every pair from its measured history at the dense
horizons ``horizons_s`` (every ``step_s``); ``probability.loss_of_separation`` turns the two
forecasts into P(LoS) per separation minimum, scored against the realised outcomes with
``scoring.score_all``. Constant velocity gets a per-horizon, per-axis Gaussian spread and the
IMM its noise densities, both fitted on a separate validation set of encounters (never on the
scored set); the paper's one-step models are rolled out by ``evaluation.forecasts.model_forecast``
(ensemble members with sampled aleatoric noise; their sample mean and variance are used).
"""

from __future__ import annotations

import time
from dataclasses import dataclass

import numpy as np

from uam_pinn.conflict import scoring
from uam_pinn.conflict.probability import loss_of_separation
from uam_pinn.evaluation.forecasts import OriginSet, model_forecast
from uam_pinn.evaluation.protocol import ProtocolConfig
from uam_pinn.evaluation.recalibration import VarianceScale
from uam_pinn.models import kalman
from uam_pinn.models.forecaster import Forecaster
from uam_pinn.models.kinematic import (
    Forecast,
    GaussianSpread,
    constant_velocity,
    plan_following,
)
from uam_pinn.models.predictor import EnsemblePredictor, Predictor


@dataclass(frozen=True, kw_only=True)
class ConflictSettings:
    """How forecasts become probabilities and are scored (stage ``conflict``)."""

    horizon_s: float = 15.0
    step_s: float = 0.5
    dt_s: float = 0.005
    history_s: float = 2.0
    fit_window_s: float = 1.0
    separation: tuple[tuple[float, float], ...] = ((500.0, 100.0), (2000.0, 250.0))
    n_samples: int = 1000
    band: float = 0.9
    n_bins: int = 10
    level: float = 0.95
    detection: float = 0.9
    min_bin_count: int = 30
    n_paths: int = 8
    max_members: int = 10            # one-step ensembles roll out their first max_members
    imm_tune: bool = True
    seed: int = 0

    @property
    def horizons_s(self) -> tuple[float, ...]:
        n = int(round(self.horizon_s / self.step_s))
        return tuple(float(k * self.step_s) for k in range(1, n + 1))


def truth_at(t_future: np.ndarray, future_true: np.ndarray, horizons_s) -> np.ndarray:
    """True positions (..., H, 3) at the horizons from states sampled at ``t_future``."""
    idx = np.array([int(np.argmin(np.abs(t_future - h))) for h in horizons_s])
    if np.any(np.abs(t_future[idx] - np.asarray(horizons_s)) > 1e-6):
        raise ValueError("the stored horizon states do not hold every forecast horizon")
    return future_true[..., idx, 0:3]


def fit_baselines(val_history: np.ndarray, val_truth_pos: np.ndarray,
                  settings: ConflictSettings) -> tuple[GaussianSpread, kalman.ImmConfig, dict]:
    """CV spread and IMM densities from validation aircraft (N, T, 12) / (N, H, 3)."""
    h = settings.horizons_s
    cv = constant_velocity(val_history, settings.dt_s, h, settings.fit_window_s)
    spread = GaussianSpread.fit(cv, val_truth_pos)
    imm_cfg, grid = kalman.ImmConfig(), 0
    if settings.imm_tune:
        tuned = kalman.tune(val_history, val_truth_pos, settings.dt_s, h)
        imm_cfg, grid = tuned.config, len(tuned.grid)
    chosen = {"cv_spread_sigma_ft_at_horizon_end": np.sqrt(spread.var[-1]).tolist(),
              "imm": {"q_cv": imm_cfg.q_cv, "q_ca": imm_cfg.q_ca, "q_ct": imm_cfg.q_ct,
                      "grid_points": grid}, "n_val_aircraft": int(len(val_history))}
    return spread, imm_cfg, chosen


def origin_set(history: np.ndarray) -> OriginSet:
    """Forecast origins from histories (N, T, 12); every horizon counts as valid."""
    n = len(history)
    zeros = np.zeros((n, 1, 12))
    return OriginSet(history=history, truth=zeros, truth_vel_ned=zeros[..., 0:3],
                     segment_ids=np.arange(n), origin_index=np.zeros(n, dtype=np.int64),
                     regime=np.full(n, "", dtype=object), accel=np.zeros(n))


def forecast_models(history: np.ndarray, models: dict[str, Predictor],
                    settings: ConflictSettings) -> dict[str, Forecast]:
    """Rollouts of one-step models from the last measured state of each history."""
    proto = ProtocolConfig(history_s=settings.history_s, horizons_s=settings.horizons_s,
                           dt_s=settings.dt_s)
    origins = origin_set(history)
    origins = OriginSet(**{**origins.__dict__,
                           "truth": np.zeros((len(history), len(proto.horizons_s), 12))})
    out = {}
    for i, (name, model) in enumerate(models.items()):
        rng = np.random.default_rng([settings.seed, 0xC1, i])
        if isinstance(model, EnsemblePredictor):
            model = model.first_members(settings.max_members)
        out[name] = model_forecast(model, origins, proto, rng, settings.n_paths, progress=False)
    return out


def forecast_forecasters(history: np.ndarray, forecasters: dict[str, Forecaster],
                         settings: ConflictSettings, plans: np.ndarray | None = None
                         ) -> dict[str, Forecast]:
    """The multi-step forecasters from the last ``history_s`` of each measured history (one
    sampled path per member, as in the forecast protocol); a plan model also gets ``plans``
    (one flight plan per history, (N, P, 7) at the history's step from its last sample)."""
    out = {}
    for i, (name, model) in enumerate(forecasters.items()):
        rng = np.random.default_rng([settings.seed, 0xC2, i])
        hist = history[:, -model.feature.n_samples:]
        if model.uses_plan and plans is None:
            raise ValueError(f"{name}: the plan model needs each aircraft's flight plan")
        plan = plans if model.uses_plan else None
        out[name] = model.rollout(hist, settings.horizons_s, rng=rng, flight_plan=plan).forecast
    return out


def recalibrate(val_history: np.ndarray, val_truth_pos: np.ndarray,
                forecasters: dict[str, Forecaster], settings: ConflictSettings,
                val_plans: np.ndarray | None = None) -> tuple[dict[str, VarianceScale], dict]:
    """Per-horizon, per-axis variance factors of each forecaster fitted on the validation
    aircraft (``evaluation.recalibration``, 95 % central bands), as constant velocity's spread
    is: the ``<name>_recal`` rows."""
    val_fc = forecast_forecasters(val_history, forecasters, settings, val_plans)
    scales = {name: VarianceScale.fit(fc, val_truth_pos) for name, fc in val_fc.items()}
    return scales, {name: s.factor.tolist() for name, s in scales.items()}


def forecast_baselines(history: np.ndarray, spread: GaussianSpread, imm_cfg: kalman.ImmConfig,
                       settings: ConflictSettings, plans: np.ndarray | None = None,
                       plan_spread: GaussianSpread | None = None) -> dict[str, Forecast]:
    """CV + its validation spread, the IMM and, given the plans and their validation spread,
    plan following (the naive forecast that knows the plan)."""
    h = settings.horizons_s
    out = {"constant_velocity": spread.apply(constant_velocity(history, settings.dt_s, h,
                                                               settings.fit_window_s)),
           "imm": kalman.imm_forecast(history, settings.dt_s, h, imm_cfg)}
    if plans is not None and plan_spread is not None:
        out["plan_following"] = plan_spread.apply(plan_following(plans, settings.dt_s, h))
    return out


def fit_plan_spread(val_plans: np.ndarray, val_truth_pos: np.ndarray,
                    settings: ConflictSettings) -> GaussianSpread:
    """Plan following's Gaussian spread per horizon and axis, from validation aircraft."""
    return GaussianSpread.fit(plan_following(val_plans, settings.dt_s, settings.horizons_s),
                              val_truth_pos)


def pair_probabilities(fc: Forecast, settings: ConflictSettings, origins: np.ndarray | None
                       = None) -> dict[str, dict[str, np.ndarray]]:
    """P(LoS) etc. per minimum from a forecast of 2P aircraft ordered (pair, aircraft)."""
    own = _take(fc, 0)
    intr = _take(fc, 1)
    out = {}
    for h_min, v_min in settings.separation:
        est = loss_of_separation(
            own, intr, times_s=settings.horizons_s, h_min_ft=h_min, v_min_ft=v_min,
            step_s=settings.step_s, n_samples=settings.n_samples, band=settings.band,
            seed=settings.seed, own_origin=None if origins is None else origins[0::2],
            intruder_origin=None if origins is None else origins[1::2])
        out[f"h{h_min:g}_v{v_min:g}"] = {"p_los": est.p_los, "t_cpa_s": est.t_cpa_s,
                                         "miss_ft": est.miss_ft}
    return out


def _take(fc: Forecast, aircraft: int) -> Forecast:
    var = fc.pos_var
    if var is None or not np.all(np.isfinite(var)):
        var = np.where(np.isfinite(var), var, 0.0) if var is not None else None
    return Forecast(pos_mean=fc.pos_mean[aircraft::2], pos_var=None if var is None
                    else var[aircraft::2])


def score(forecasts: dict[str, Forecast], outcomes: dict[str, np.ndarray],
          settings: ConflictSettings, origins: np.ndarray | None = None) -> dict:
    """Scores per forecaster and minimum, and the per-pair probabilities.

    Args:
        forecasts: name -> Forecast of 2P aircraft (pair-major, own then intruder).
        outcomes: minimum name (``h500_v100``) -> (P,) realised LoS.
        origins: optional (2P, 3) positions at the forecast time.

    Returns:
        ``{"models": {name: {level: scores}}, "probabilities": {name: {level: arrays}},
        "seconds": {name: s}}``; a forecast that is not finite for a pair (a diverged rollout)
        counts as P = 0.5 there (``n_nonfinite``).
    """
    res = {"models": {}, "probabilities": {}, "seconds": {}}
    for name, fc in forecasts.items():
        t0 = time.perf_counter()
        bad = ~np.all(np.isfinite(fc.pos_mean), axis=(1, 2))
        bad_pair = bad[0::2] | bad[1::2]
        mean = np.where(np.isfinite(fc.pos_mean), fc.pos_mean, 0.0)
        probs = pair_probabilities(Forecast(pos_mean=mean, pos_var=fc.pos_var), settings,
                                   origins)
        res["seconds"][name] = time.perf_counter() - t0
        res["models"][name] = {}
        for level, y in outcomes.items():
            p = np.where(bad_pair, 0.5, probs[level]["p_los"])
            probs[level]["p_los"] = p
            s = scoring.score_all(p, y, settings.n_bins, settings.level, settings.detection,
                                  settings.min_bin_count)
            s["n_nonfinite"] = int(bad_pair.sum())
            res["models"][name][level] = s
        res["probabilities"][name] = probs
    return res
