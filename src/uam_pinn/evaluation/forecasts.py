"""The forecast protocol run on a split: every model and baseline, scored against the truth.

Origins (``evaluation.protocol``): every ``origin_step_s`` of each segment once ``history_s`` of
measured history exists; horizons ``horizons_s``; a horizon is scored only where the segment
still holds the truth (so the 15 s horizon is scored on the origins of the first 5 s after the
history, the 0.5 s one on nearly all). Every forecaster sees the measured states only: the
kinematic baselines and the IMM the whole history window, the paper's one-step models
(PINN, physics-free ensemble, NN, GMR) the measured state at the origin, rolled out recursively.

Learned rollouts carry both parts of the uncertainty: every path is advanced by its member's
mean plus a draw from that member's predicted (aleatoric) variance at every step, one path per
ensemble member (``n_paths`` sample paths for a single probabilistic model, one path for a
deterministic one). For the paper's one-step models the forecast is the mean over paths and its
variance the variance over paths (epistemic spread and sampled aleatoric noise together). The
multi-step forecasters forecast the mean of their members' mean paths (no draws), with the
variance of those paths (epistemic) plus the spread of one sampled path per member about its
member's mean path (aleatoric; ``models.forecaster.ForecastResult``).

Deterministic kinematic baselines get a Gaussian spread per horizon and axis fitted on the
validation split; the IMM's noise densities are tuned on the validation split; nothing is
fitted on the test or OOD split.
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field

import numpy as np
import pandas as pd
from tqdm import tqdm

from uam_pinn.data.schema import PLAN, STATE_DOTS, STATES, TRUE_STATES
from uam_pinn.evaluation import bootstrap
from uam_pinn.evaluation.forecast_metrics import Envelope, ForecastScores, score
from uam_pinn.evaluation.protocol import (
    ProtocolConfig,
    horizon_steps,
    origin_indices,
    valid_mask,
)
from uam_pinn.evaluation.recalibration import VarianceScale
from uam_pinn.models import kalman, kinematic
from uam_pinn.models.forecaster import Forecaster
from uam_pinn.models.kinematic import Forecast, GaussianSpread, forecast_from_states
from uam_pinn.models.predictor import EnsemblePredictor, Predictor
from uam_pinn.physics.frames import body_to_ned

#: The kinematic baselines: name -> forecaster(history, dt, horizons_s, fit_window_s).
KINEMATIC = {"constant_velocity": kinematic.constant_velocity,
             "constant_acceleration": kinematic.constant_acceleration,
             "constant_turn": kinematic.constant_turn}
#: The naive baseline that knows the flight plan (scored where the origins carry it).
PLAN_FOLLOWING = "plan_following"
#: Suffix of a recalibrated forecaster's row.
RECAL = "_recal"
FORECAST_COLUMNS = ("segment_id", "t", "regime") + STATES + TRUE_STATES + STATE_DOTS + PLAN


@dataclass(frozen=True, kw_only=True)
class ForecastSettings:
    """How the protocol is run (stage ``forecast``)."""

    protocol: ProtocolConfig = ProtocolConfig()
    fit_window_s: float = 1.0        # kinematic baselines' least-squares window (s)
    imm: kalman.ImmConfig = kalman.ImmConfig()
    imm_tune_origins: int = 2000     # validation origins the IMM grid search sees
    n_paths: int = 8                 # sample paths of a single probabilistic model (GMR)
    max_members: int = 10            # one-step ensembles roll out their first max_members
    level: float = 0.95
    n_boot: int = 1000
    seed: int = 0


@dataclass(frozen=True)
class OriginSet:
    """Forecast origins of one split.

    Attributes:
        history: (N, W, 12) measured states, the last one at the origin (W = history + 1).
        truth: (N, H, 12) true states at the horizons, NaN where the horizon is not valid.
        truth_vel_ned: (N, H, 3) true NED velocity (ft/s), NaN where not valid.
        segment_ids, origin_index, regime: (N,) labels.
        accel: (N,) |true body-axis acceleration| (u_dot, v_dot, w_dot) at the origin (ft/s^2).
        plan: (N, P, 7) the flight plan (``data.schema.PLAN``) from the origin on, 200 Hz,
            held at the segment's last sample beyond its end; None unless asked for.
    """

    history: np.ndarray
    truth: np.ndarray
    truth_vel_ned: np.ndarray
    segment_ids: np.ndarray
    origin_index: np.ndarray
    regime: np.ndarray
    accel: np.ndarray
    plan: np.ndarray | None = None

    def __len__(self) -> int:
        return len(self.segment_ids)

    def take(self, idx: np.ndarray) -> OriginSet:
        return OriginSet(*(None if getattr(self, f) is None else getattr(self, f)[idx]
                           for f in self.__dataclass_fields__))


def origin_set(df: pd.DataFrame, cfg: ProtocolConfig, plan_samples: int = 0) -> OriginSet:
    """All forecast origins of a split's DataFrame (rows of a segment contiguous, in time);
    with ``plan_samples`` > 0 also each origin's flight plan, that many samples from the
    origin on (the plan model's input; ``df`` must hold the ``ref_*`` columns)."""
    hs = horizon_steps(cfg)
    parts: dict[str, list] = {k: [] for k in OriginSet.__dataclass_fields__}
    for sid, seg in df.groupby("segment_id", sort=True):
        meas = seg[list(STATES)].to_numpy(np.float64)
        true = seg[list(TRUE_STATES)].to_numpy(np.float64)
        n = len(seg)
        org = origin_indices(n, cfg)
        if not len(org):
            continue
        ok = valid_mask(org, n, cfg)
        win = np.arange(-cfg.history_steps, 1)
        parts["history"].append(meas[org[:, None] + win[None, :]])
        at = np.minimum(org[:, None] + hs[None, :], n - 1)
        tr = np.where(ok[..., None], true[at], np.nan)
        parts["truth"].append(tr)
        parts["truth_vel_ned"].append(body_to_ned(tr[..., 3:6], tr[..., 9], tr[..., 10],
                                                  tr[..., 11]))
        parts["segment_ids"].append(np.full(len(org), sid))
        parts["origin_index"].append(org)
        parts["regime"].append(np.full(len(org), str(seg["regime"].iloc[0]), dtype=object))
        dots = seg[[STATE_DOTS[3], STATE_DOTS[4], STATE_DOTS[5]]].to_numpy(np.float64)
        parts["accel"].append(np.linalg.norm(dots[org], axis=1))
        if plan_samples > 0:
            ref = seg[list(PLAN)].to_numpy(np.float64)
            parts["plan"].append(ref[np.minimum(org[:, None] + np.arange(plan_samples), n - 1)])
    if not parts["history"]:
        raise ValueError(f"no segment is long enough for one forecast origin "
                         f"({cfg.history_s:g} s history + {min(cfg.horizons_s):g} s horizon)")
    return OriginSet(**{k: np.concatenate(v) if v else None for k, v in parts.items()})


def plan_samples_needed(forecasters: dict[str, Forecaster], cfg: ProtocolConfig) -> int:
    """Plan samples from the origin that the plan models need (0 without one): the longest
    horizon plus the longest lookahead."""
    need = [int(horizon_steps(cfg).max()) + int(f.feature.plan_offsets.max()) + 1
            for f in forecasters.values() if f.uses_plan]
    return max(need, default=0)


def _record_rollout(model: Predictor, s0: np.ndarray, record: np.ndarray,
                    rng: np.random.Generator, n_paths: int) -> np.ndarray:
    """Sample paths of a one-step model from the (N, 12) measured states ``s0``.

    Returns (P, N, len(record), 12): the path states at model steps ``record`` (sorted).

    A path that leaves the numbers (non-finite, or beyond 1e12 in any state) has diverged;
    from then on its origin's paths are all NaN, because the forecast is their mean and
    variance, which are NaN once one path is. Such an origin is no longer advanced: the
    network sees only the origins whose paths are all alive. The noise is still drawn for
    every path at every step, so that each alive path gets the draw it would get if none
    had diverged and the generator's stream goes on the same for the next call."""
    ensemble = isinstance(model, EnsemblePredictor)
    if ensemble:
        p = model.n_members
    else:
        p = n_paths if model.predict(s0[:1]).aleatoric_var is not None else 1
    states = np.broadcast_to(s0, (p, *s0.shape)).astype(np.float64).copy()
    out = np.full((p, s0.shape[0], len(record), 12), np.nan)
    noise = np.empty_like(states)
    alive = np.arange(s0.shape[0])  # the origins whose paths are all finite
    k_rec = 0
    if record[0] == 0:
        out[:, :, 0] = states
        k_rec = 1
    last, probabilistic = int(record[-1]), False
    with np.errstate(all="ignore"):
        for k in range(1, last + 1):
            if not len(alive):
                if probabilistic:  # the rest of this rollout's draws, for the stream
                    for _ in range(k, last + 1):
                        rng.standard_normal(out=noise)
                break
            if ensemble:
                mean, var = model.member_outputs(states)
            else:
                pred = model.predict(states.reshape(-1, 12))
                mean = pred.mean.reshape(states.shape)
                var = (None if pred.aleatoric_var is None
                       else pred.aleatoric_var.reshape(states.shape))
            states = np.asarray(mean, dtype=np.float64)
            probabilistic = var is not None
            if probabilistic:
                rng.standard_normal(out=noise)
                states = states + np.sqrt(np.maximum(var, 0.0)) * noise[:, alive]
            # a path far outside any flight stops being advanced (it has diverged anyway)
            ok = np.all(np.abs(states) <= 1e12, axis=(0, 2))  # False for NaN and inf too
            if not ok.all():
                alive, states = alive[ok], states[:, ok]
            while k_rec < len(record) and record[k_rec] == k:
                out[:, alive, k_rec] = states
                k_rec += 1
    return out


def model_forecast(model: Predictor, origins: OriginSet, cfg: ProtocolConfig,
                   rng: np.random.Generator, n_paths: int, progress: bool = True) -> Forecast:
    """Recursive rollouts of a one-step model from every origin, grouped by origin index so
    that each group rolls only as far as its longest valid horizon."""
    steps = horizon_steps(cfg) // model.horizon_steps
    n, h = len(origins), len(steps)
    mean = np.full((n, h, 12), np.nan)
    var = np.full((n, h, 12), np.nan)
    ok = np.isfinite(origins.truth[..., 0])
    groups = np.unique(origins.origin_index)
    for o in tqdm(groups, desc=f"forecast {model.name}", unit="origin", disable=not progress,
                  mininterval=5.0):
        rows = np.flatnonzero(origins.origin_index == o)
        valid_h = np.flatnonzero(ok[rows].any(axis=0))
        if not len(valid_h):
            continue
        paths = _record_rollout(model, origins.history[rows, -1], steps[valid_h], rng, n_paths)
        with np.errstate(all="ignore"):
            mean[np.ix_(rows, valid_h)] = paths.mean(axis=0)
            var[np.ix_(rows, valid_h)] = paths.var(axis=0) if paths.shape[0] > 1 else np.nan
    probabilistic = not np.all(np.isnan(var))
    return forecast_from_states(mean, var if probabilistic else None)


def envelope_from(train: pd.DataFrame) -> Envelope:
    """Twice the fastest true speed of the training split (and |phi|, |theta| < 90 deg)."""
    uvw = train[["u_true", "v_true", "w_true"]].to_numpy(np.float64)
    return Envelope(max_speed_fps=2.0 * float(np.linalg.norm(uvw, axis=1).max()))


@dataclass
class SplitForecasts:
    """Scores of every forecaster on one split, and the pairwise intervals."""

    n_origins: int
    n_segments: int
    scores: dict[str, ForecastScores] = field(default_factory=dict)
    seconds: dict[str, float] = field(default_factory=dict)


@dataclass
class ForecastResult:
    """The protocol on the test and OOD splits, with what was chosen on validation."""

    splits: dict[str, SplitForecasts]
    chosen: dict
    horizons_s: tuple[float, ...]
    envelope: Envelope


def _kinematic(history: np.ndarray, settings: ForecastSettings) -> dict[str, Forecast]:
    p = settings.protocol
    return {name: fn(history, p.dt_s, p.horizons_s, settings.fit_window_s)
            for name, fn in KINEMATIC.items()}


def fit_on_validation(val: OriginSet, settings: ForecastSettings
                      ) -> tuple[dict[str, GaussianSpread], kalman.ImmConfig, dict]:
    """The kinematic baselines' spreads and the IMM's noise densities, from validation only."""
    truth_pos = val.truth[..., 0:3]
    spreads = {name: GaussianSpread.fit(fc, truth_pos)
               for name, fc in _kinematic(val.history, settings).items()}
    if val.plan is not None:  # the plan-following baseline of the plan model's comparison
        spreads[PLAN_FOLLOWING] = GaussianSpread.fit(
            kinematic.plan_following(val.plan, settings.protocol.dt_s,
                                     settings.protocol.horizons_s), truth_pos)
    rng = np.random.default_rng([settings.seed, 0x1AA])
    sub = rng.permutation(len(val))[:settings.imm_tune_origins]
    t0 = time.perf_counter()
    tuned = kalman.tune(val.history[sub], truth_pos[sub], settings.protocol.dt_s,
                        settings.protocol.horizons_s, settings.imm)
    chosen = {"imm": {"q_cv": tuned.config.q_cv, "q_ca": tuned.config.q_ca,
                      "q_ct": tuned.config.q_ct, "tune_origins": len(sub),
                      "tune_seconds": time.perf_counter() - t0,
                      "grid_points": len(tuned.grid)},
              "spread_var_ft2": {name: s.var.tolist() for name, s in spreads.items()},
              "n_val_origins": len(val)}
    return spreads, tuned.config, chosen


def forecaster_forecast(name: str, model: Forecaster, origins: OriginSet, cfg: ProtocolConfig,
                        rng: np.random.Generator) -> Forecast:
    """A multi-step forecaster's own rollout from the last ``history_s`` of each origin's
    measured history (and its flight plan, for a plan model): the mean of the members' mean
    paths, the aleatoric part from one sampled path per member.

    Like ``model_forecast``, each origin rolls only as far as its longest valid horizon: the
    origins are grouped by that horizon (in ascending order, one rollout each, drawing from
    ``rng`` in turn) and every horizon not valid for an origin is NaN, as its truth is."""
    hist = origins.history[:, -model.feature.n_samples:]
    plan = origins.plan if model.uses_plan else None
    if model.uses_plan and plan is None:
        raise ValueError(f"forecaster {name!r} takes the flight plan; build the origins "
                         "with plan_samples (plan_samples_needed)")
    hz = np.asarray(cfg.horizons_s, dtype=np.float64)
    ok = np.isfinite(origins.truth[..., 0])
    longest = np.where(ok, hz[None, :], -np.inf).max(axis=1)  # -inf: no valid horizon
    mean = np.full((len(origins), len(hz), 12), np.nan)
    var = np.full_like(mean, np.nan)
    for h_max in np.unique(longest[np.isfinite(longest)]):
        rows = np.flatnonzero(longest == h_max)
        cols = np.flatnonzero(hz <= h_max)
        part = model.rollout(hist[rows], hz[cols], rng=rng,
                             flight_plan=None if plan is None else plan[rows])
        mean[np.ix_(rows, cols)] = part.mean
        var[np.ix_(rows, cols)] = part.var
    mean[~ok], var[~ok] = np.nan, np.nan
    return forecast_from_states(mean, var)


def fit_recalibration(val: OriginSet, forecasters: dict[str, Forecaster],
                      settings: ForecastSettings) -> tuple[dict[str, VarianceScale], dict]:
    """Per-horizon, per-axis variance factors of each multi-step forecaster, fitted on its
    validation forecasts (``evaluation.recalibration``)."""
    scales, chosen = {}, {}
    for i, (name, model) in enumerate(forecasters.items()):
        rng = np.random.default_rng([settings.seed, 0xCA, i])
        fc = forecaster_forecast(name, model, val, settings.protocol, rng)
        scales[name] = VarianceScale.fit(fc, val.truth[..., 0:3], settings.level)
        chosen[name] = {"level": settings.level,
                        "variance_factor_NED": scales[name].factor.tolist()}
    return scales, chosen


def forecast_split(origins: OriginSet, models: dict[str, Predictor],
                   spreads: dict[str, GaussianSpread], imm_cfg: kalman.ImmConfig,
                   envelope: Envelope, settings: ForecastSettings, split: str,
                   forecasters: dict[str, Forecaster] | None = None,
                   scales: dict[str, VarianceScale] | None = None
                   ) -> tuple[SplitForecasts, dict[str, Forecast]]:
    """Every forecaster on one split's origins, scored against the truth: the baselines, the
    one-step ``models`` rolled out, and the multi-step ``forecasters`` (their own rollout from
    the last ``history_s`` of each origin's measured history: ``forecaster_forecast``);
    with ``scales``, also each forecaster recalibrated (``<name>_recal``: the same means, the
    validation-fitted variance factors)."""
    p = settings.protocol
    truth = origins.truth
    forecasts: dict[str, Forecast] = {}
    seconds: dict[str, float] = {}
    t0 = time.perf_counter()
    for name, fc in _kinematic(origins.history, settings).items():
        forecasts[name] = spreads[name].apply(fc)
    if origins.plan is not None and PLAN_FOLLOWING in spreads:
        forecasts[PLAN_FOLLOWING] = spreads[PLAN_FOLLOWING].apply(
            kinematic.plan_following(origins.plan, p.dt_s, p.horizons_s))
    seconds["kinematic"] = time.perf_counter() - t0
    t0 = time.perf_counter()
    forecasts["imm"] = kalman.imm_forecast(origins.history, p.dt_s, p.horizons_s, imm_cfg)
    seconds["imm"] = time.perf_counter() - t0
    for i, (name, model) in enumerate(models.items()):
        t0 = time.perf_counter()
        rng = np.random.default_rng([settings.seed, 0xF0, i, 0 if split == "test" else 1])
        if isinstance(model, EnsemblePredictor):
            model = model.first_members(settings.max_members)
        forecasts[name] = model_forecast(model, origins, p, rng, settings.n_paths)
        seconds[name] = time.perf_counter() - t0
    for i, (name, fc_model) in enumerate((forecasters or {}).items()):
        t0 = time.perf_counter()
        rng = np.random.default_rng([settings.seed, 0xFC, i, 0 if split == "test" else 1])
        forecasts[name] = forecaster_forecast(name, fc_model, origins, p, rng)
        seconds[name] = time.perf_counter() - t0
        if scales and name in scales:
            forecasts[name + RECAL] = scales[name].apply(forecasts[name])
    cv_err = np.linalg.norm(forecasts["constant_velocity"].pos_mean - truth[..., 0:3], axis=-1)
    out = SplitForecasts(n_origins=len(origins),
                         n_segments=len(np.unique(origins.segment_ids)), seconds=seconds)
    for name, fc in forecasts.items():
        out.scores[name] = score(fc, truth[..., 0:3], origins.truth_vel_ned, truth[..., 9:12],
                                 cv_err, envelope, origins.segment_ids, origins.accel,
                                 settings.level, horizons_s=p.horizons_s)
    return out, forecasts


def interval_vs(result: SplitForecasts, a: str, b: str, h: int, settings: ForecastSettings,
                ratio: bool = False) -> bootstrap.Interval:
    """Paired bootstrap interval (over segments) of median 3-D error of ``a`` minus (or over)
    ``b`` at horizon index ``h``, on the origins valid for both."""
    ea, eb = result.scores[a].pos_error[:, h], result.scores[b].pos_error[:, h]
    fn = bootstrap.paired_ratio_interval if ratio else bootstrap.paired_interval
    return fn(ea, eb, result.scores[a].segment_ids, n_boot=settings.n_boot,
              seed=settings.seed + h)


def best_naive(result: SplitForecasts, h: int) -> str:
    """The kinematic baseline with the lowest median error at horizon ``h`` (finite first)."""
    meds = {name: result.scores[name].horizons[h].pos_err_median_ft for name in KINEMATIC}
    meds = {k: (v if v is not None and np.isfinite(v) else np.inf) for k, v in meds.items()}
    return min(meds, key=meds.get)
