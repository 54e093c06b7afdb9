"""Typed, validated pipeline parameters (``params.yaml``).

Only stage scripts read ``params.yaml``; library code takes these objects or plain arguments.
Every section is a frozen pydantic model with unknown keys forbidden, strict types (no silent
"5" -> 5) and no NaN/inf, so a typo or a bad value stops a stage before it writes anything, with
one line naming the key, the value and what is allowed.
"""

from __future__ import annotations

import math
import re
from collections.abc import Hashable
from enum import Enum
from pathlib import Path
from typing import Annotated, Any, Literal

import yaml
from pydantic import BaseModel, ConfigDict, Field, ValidationError, model_validator

from uam_pinn.data.options import DerivativeMethod
from uam_pinn.data.schema import REFERENCES, REGIMES, TURBULENCE_LEVELS
from uam_pinn.errors import UserError
from uam_pinn.models.options import (
    Activation,
    CovarianceType,
    DataLoss,
    DirectPrior,
    PhysicsDerivative,
    Target,
)
from uam_pinn.pipeline.executors import Executor
from uam_pinn.training.options import Device, LrSchedule, ResidualScale


class ParamsError(UserError, ValueError):
    """A parameter file that cannot be used; the message is one line."""


class FieldError(ValueError):
    """Raised by cross-field validators so the message can name the dotted key and value."""

    def __init__(self, field: str, value: Any, message: str) -> None:
        super().__init__(f"{field or 'value'} = {value!r}: {message}")
        self.field, self.value, self.message = field, value, message


class _Section(BaseModel):
    model_config = ConfigDict(extra="forbid", strict=True, frozen=True, allow_inf_nan=False)


PositiveFloat = Annotated[float, Field(gt=0)]
NonNegFloat = Annotated[float, Field(ge=0)]
# [low, high]; a list because YAML has no tuples and strict mode would refuse the cast.
Range = Annotated[list[NonNegFloat], Field(min_length=2, max_length=2)]
PositiveRange = Annotated[list[PositiveFloat], Field(min_length=2, max_length=2)]


def choices(options: type[Enum]) -> Any:
    """The string values of a library Enum as a ``Literal`` type: params validation and the
    library share one definition of each string option, and params stay plain strings."""
    return Literal[tuple(o.value for o in options)]  # type: ignore[valid-type]


#: Where chunks/shards run: worker processes on this machine, or Ray tasks (``pip install -e
#: '.[ray]'``).
ExecutorChoice = choices(Executor)
#: Ray cluster to join: null starts a local Ray instance for the stage (stopped after it),
#: "auto" joins the cluster this machine is a node of, "ray://HOST:10001" connects a Ray Client.
RayAddress = Annotated[str | None, Field(min_length=1, pattern=r"^(auto|local|ray://\S+|[\w.-]+:\d+)$")]


def _check_range(name: str, r: list[float]) -> None:
    if r[0] > r[1]:
        raise FieldError(name, r, "must be [low, high] with low <= high")


class _Fractions(_Section):
    """Proportions over named categories; must be >= 0 and sum to 1.

    Categories left out of a given mapping are 0 (``{hover: 1.0}`` means hover only), not
    their defaults, so a partial mapping means what it says.
    """

    @model_validator(mode="before")
    @classmethod
    def _missing_are_zero(cls, data: Any) -> Any:
        if isinstance(data, dict) and data:  # an empty mapping keeps the defaults
            return {**{name: 0.0 for name in cls.model_fields}, **data}
        return data

    @model_validator(mode="after")
    def _sum_to_one(self) -> "_Fractions":
        values = self.model_dump()
        total = sum(values.values())
        if not math.isclose(total, 1.0, abs_tol=1e-6):
            raise FieldError("", values, f"fractions must sum to 1, got {total:g}")
        return self


class RegimeFractions(_Fractions):
    hover: NonNegFloat = 0.34
    transition: NonNegFloat = 0.33
    cruise: NonNegFloat = 0.33


class TurbulenceFractions(_Fractions):
    none: NonNegFloat = 0.25
    light: NonNegFloat = 0.25
    moderate: NonNegFloat = 0.25
    severe: NonNegFloat = 0.25


class ReferenceFractions(_Fractions):
    ramp: NonNegFloat = 0.34
    sinusoid: NonNegFloat = 0.33
    bezier: NonNegFloat = 0.33


assert tuple(RegimeFractions.model_fields) == REGIMES
assert tuple(TurbulenceFractions.model_fields) == TURBULENCE_LEVELS
assert tuple(ReferenceFractions.model_fields) == REFERENCES


class WindParams(_Section):
    """Mean wind and discrete gusts of the training-distribution runs."""

    mean_speed_kt: Range = [0.0, 15.0]
    gusts_max: Annotated[int, Field(ge=0, le=10)] = 2
    gust_amplitude_fps: Range = [0.0, 10.0]
    gust_duration_s: PositiveRange = [1.0, 5.0]

    @model_validator(mode="after")
    def _ranges(self) -> "WindParams":
        _check_range("mean_speed_kt", self.mean_speed_kt)
        _check_range("gust_amplitude_fps", self.gust_amplitude_fps)
        _check_range("gust_duration_s", self.gust_duration_s)
        return self


class OodParams(_Section):
    """Out-of-distribution runs: wind and turbulence stronger than anything in training."""

    mean_speed_kt: Range = [20.0, 30.0]
    turbulence_scale: Annotated[float, Field(gt=1.0, le=5.0)] = 1.5
    gust_amplitude_fps: Range = [10.0, 20.0]

    @model_validator(mode="after")
    def _ranges(self) -> "OodParams":
        _check_range("mean_speed_kt", self.mean_speed_kt)
        _check_range("gust_amplitude_fps", self.gust_amplitude_fps)
        return self


class SensorNoiseParams(_Section):
    """Gaussian noise (1 sigma) added to the 12 recorded states when enabled."""

    enabled: bool = True
    position_ft: NonNegFloat = 0.1
    velocity_fps: NonNegFloat = 0.05
    rate_rps: NonNegFloat = 0.002
    angle_rad: NonNegFloat = 0.001


class GlitchParams(_Section):
    """Outliers injected into one recorded state at a time, flagged in ``injected_glitch``."""

    rate: Annotated[float, Field(ge=0.0, le=0.05)] = 5e-4
    magnitude_sigma: PositiveFloat = 8.0


class BaseParams(_Section):
    """Settings shared by every stage."""

    seed: Annotated[int, Field(ge=0, lt=2**32)] = 42
    # 0.1 ms to 50 ms: a finer step than 10 kHz only makes the runs longer (and a denormal one
    # overflows the step counts), a coarser one than 20 Hz no longer resolves the attitude loop.
    dt_s: Annotated[float, Field(ge=1e-4, le=0.05)] = 0.005


class SimulateParams(_Section):
    """The ``simulate`` stage."""

    n_segments: Annotated[int, Field(ge=1, le=100_000)] = 1000
    n_ood_segments: Annotated[int, Field(ge=1, le=100_000)] = 100  # dvc.yaml declares ood.parquet
    run_duration_s: Annotated[float, Field(gt=0.0, le=600.0)] = 80.0
    segment_duration_s: PositiveFloat = 20.0
    regime_fractions: RegimeFractions = RegimeFractions()
    turbulence_fractions: TurbulenceFractions = TurbulenceFractions()
    reference_fractions: ReferenceFractions = ReferenceFractions()
    # Share of hover runs that take off from / land on the ground (z = 0), half each.
    takeoff_landing_fraction: Annotated[float, Field(ge=0.0, le=1.0)] = 0.3
    wind: WindParams = WindParams()
    ood: OodParams = OodParams()
    sensor_noise: SensorNoiseParams = SensorNoiseParams()
    glitches: GlitchParams = GlitchParams()
    chunk_size: Annotated[int, Field(ge=1, le=5000)] = 600
    workers: Annotated[int, Field(ge=1, le=64)] = 2
    executor: ExecutorChoice = "local"
    ray_address: RayAddress = None
    ray_cpus_per_chunk: Annotated[float, Field(gt=0.0, le=256.0)] = 1.0

    @model_validator(mode="after")
    def _consistent(self) -> "SimulateParams":
        # 1e-9 s of slack: run - 1.0 is rounded in binary (4.004 - 1.0 = 3.0039999999999996),
        # and a window of exactly run - 1 s must pass.
        if self.segment_duration_s > self.run_duration_s - 1.0 + 1e-9:
            raise FieldError("segment_duration_s", self.segment_duration_s,
                             f"must be at most run_duration_s - 1 ({self.run_duration_s - 1.0:g}) "
                             "so a window fits in a run")
        if self.ood.mean_speed_kt[0] <= self.wind.mean_speed_kt[1]:
            raise FieldError("ood.mean_speed_kt", self.ood.mean_speed_kt,
                             f"must lie above the training wind.mean_speed_kt {self.wind.mean_speed_kt}")
        if self.ood.gust_amplitude_fps[0] < self.wind.gust_amplitude_fps[1]:
            raise FieldError("ood.gust_amplitude_fps", self.ood.gust_amplitude_fps,
                             "must start at or above the training wind.gust_amplitude_fps "
                             f"{self.wind.gust_amplitude_fps}")
        return self


class FilterParams(_Section):
    """Outlier filter: Tukey fences on the deviation from a centred moving average."""

    window: Annotated[int, Field(ge=3, le=1001)] = 21
    k: Annotated[float, Field(gt=0.0, le=100.0)] = 4.0
    k_sweep: Annotated[list[Annotated[float, Field(gt=0.0, le=100.0)]], Field(max_length=20)] = [
        1.5, 2.0, 3.0, 4.0, 6.0]
    sweep_segments: Annotated[int, Field(ge=0, le=100_000)] = 50
    max_flagged_fraction: Annotated[float, Field(gt=0.0, le=1.0)] = 0.05
    smoothing_window: Annotated[int, Field(ge=0, le=1001)] = 0

    @model_validator(mode="after")
    def _odd(self) -> "FilterParams":
        if self.window % 2 == 0:
            raise FieldError("window", self.window, "must be odd (a centred window)")
        if self.smoothing_window > 1 and self.smoothing_window % 2 == 0:
            raise FieldError("smoothing_window", self.smoothing_window, "must be 0, 1 or odd")
        return self


class DerivativeParams(_Section):
    """Numerical differentiation of the cleaned states (``<state>_dot_num``)."""

    method: choices(DerivativeMethod) = "savgol"
    window: Annotated[int, Field(ge=3, le=1001)] = 11
    order: Annotated[int, Field(ge=1, le=6)] = 3

    @model_validator(mode="after")
    def _fits(self) -> "DerivativeParams":
        if self.window % 2 == 0 or self.order >= self.window:
            raise FieldError("window", self.window, f"must be odd and > order ({self.order})")
        return self


class PreprocessParams(_Section):
    """The ``preprocess`` stage."""

    filter: FilterParams = FilterParams()
    derivative: DerivativeParams = DerivativeParams()
    train_fraction: Annotated[float, Field(gt=0.0, lt=1.0)] = 0.8
    validation_fraction: Annotated[float, Field(gt=0.0, lt=1.0)] = 0.125
    chunk_segments: Annotated[int, Field(ge=1, le=10_000)] = 100


class ModelParams(_Section):
    """Architecture and output of every network (PINN members, physics-free members, NN)."""

    hidden: Annotated[list[Annotated[int, Field(ge=1, le=4096)]], Field(min_length=1, max_length=8)] = [128, 128]
    activation: choices(Activation) = "relu"
    target: choices(Target) = "delta"
    horizon_steps: Annotated[int, Field(ge=1)] = 1
    data_loss: choices(DataLoss) = "nll"
    beta: Annotated[float, Field(ge=0.0, le=1.0)] = 0.5


class PhysicsParams(_Section):
    """Physics loss: L = L_data + lambda (L_trans + L_rot)."""

    lam: Annotated[float, Field(ge=0.0, le=1e6)] = 1.0
    derivative: choices(PhysicsDerivative) = "jvp"
    residual_scale: choices(ResidualScale) = "derivative"


class EnsembleParams(_Section):
    """Ensemble size and how it is split into shards trained in parallel processes."""

    members: Annotated[int, Field(ge=1, le=1000)] = 50
    shards: Annotated[int, Field(ge=1, le=1000)] = 2
    workers: Annotated[int, Field(ge=1, le=64)] = 1
    bootstrap: bool = False
    executor: ExecutorChoice = "local"
    ray_address: RayAddress = None
    ray_cpus_per_shard: Annotated[float, Field(gt=0.0, le=256.0)] = 1.0
    ray_gpus_per_shard: Annotated[float, Field(ge=0.0, le=16.0)] = 0.0

    @model_validator(mode="after")
    def _divisible(self) -> "EnsembleParams":
        if self.shards > self.members:
            raise FieldError("shards", self.shards, f"must not exceed members ({self.members})")
        if self.members % self.shards:
            raise FieldError("members", self.members, f"must be divisible by shards ({self.shards})")
        return self


class TrainParams(_Section):
    """Optimisation (paper Table 2 defaults)."""

    epochs: Annotated[int, Field(ge=1, le=100_000)] = 100
    lr: Annotated[float, Field(gt=0.0, le=1.0)] = 0.005
    batch_size: Annotated[int, Field(ge=1, le=1_000_000)] = 256
    stride: Annotated[int, Field(ge=1)] = 100
    n_segments: Annotated[int, Field(ge=1)] = 1000
    device: choices(Device) = "auto"
    threads: Annotated[int, Field(ge=0, le=256)] = 0


class GmrParams(_Section):
    """Gaussian mixture regression baseline (scikit-learn ``GaussianMixture`` fit by EM)."""

    n_components: Annotated[int, Field(ge=1, le=256)] = 8
    covariance_type: choices(CovarianceType) = "full"
    max_samples: Annotated[int, Field(ge=10, le=10_000_000)] = 20_000
    max_iter: Annotated[int, Field(ge=1, le=10_000)] = 300
    reg_covar: Annotated[float, Field(gt=0.0, le=1.0)] = 1e-6


class BaselinesParams(_Section):
    """The ``train_baselines`` stage (the networks reuse ``model``, ``train``, ``ensemble``)."""

    gmr: GmrParams = GmrParams()


Level = Annotated[float, Field(gt=0.0, lt=1.0)]


class EvaluateParams(_Section):
    """The ``evaluate`` stage."""

    stride: Annotated[int, Field(ge=1)] = 10
    rollout_segments: Annotated[int, Field(ge=0)] = 0
    # horizons longer than a segment are left out of the tables (and the report says so)
    rollout_horizons_s: Annotated[list[PositiveFloat], Field(min_length=1, max_length=20)] = [
        0.1, 1.0, 5.0, 10.0, 20.0]
    coverage_levels: Annotated[list[Level], Field(min_length=1, max_length=50)] = [
        0.1, 0.2, 0.3, 0.4, 0.5, 0.6, 0.7, 0.8, 0.9, 0.95, 0.99]


class ForecastParams(_Section):
    """The ``forecast`` stage: the forecast protocol (docs/design.md) on test and OOD."""

    origin_step_s: PositiveFloat = 0.5
    history_s: Annotated[float, Field(gt=0.0, le=10.0)] = 2.0
    horizons_s: Annotated[list[PositiveFloat], Field(min_length=1, max_length=12)] = [
        0.5, 1.0, 2.0, 5.0, 10.0, 15.0]
    fit_window_s: Annotated[float, Field(gt=0.0, le=10.0)] = 1.0
    imm_rate_hz: Annotated[float, Field(gt=0.0, le=200.0)] = 20.0
    imm_tune_origins: Annotated[int, Field(ge=10, le=1_000_000)] = 2000
    n_paths: Annotated[int, Field(ge=2, le=1000)] = 8
    max_members: Annotated[int, Field(ge=1, le=10_000)] = 10
    n_boot: Annotated[int, Field(ge=100, le=100_000)] = 1000

    @model_validator(mode="after")
    def _history_holds_fit(self) -> "ForecastParams":
        if self.fit_window_s > self.history_s:
            raise FieldError("fit_window_s", self.fit_window_s,
                             f"must be at most history_s ({self.history_s:g} s)")
        return self


class ForecasterNoiseParams(_Section):
    """Sensor-scale Gaussian noise injected into the training inputs (sigma): ``enabled`` for
    the forecaster, ``forecaster_plan.noise_injection`` for the plan model (same sigmas)."""

    enabled: bool = True
    position_ft: NonNegFloat = 0.1
    velocity_fps: NonNegFloat = 0.05
    rate_rps: NonNegFloat = 0.002
    angle_rad: NonNegFloat = 0.001


class ForecasterParams(_Section):
    """The forecaster (stage ``train_forecaster``): own-frame history, learned step, multi-step
    training. ``step_s`` must equal ``history_step_s``; seconds must be whole numbers of
    ``base.dt_s`` (checked by the library config)."""

    history_s: Annotated[float, Field(gt=0.0, le=10.0)] = 1.0
    history_step_s: Annotated[float, Field(gt=0.0, le=2.0)] = 0.1
    #: Each buffered state: the least-squares line through the samples of the last
    #: ``history_fit_s`` before it (0: the raw sample); ``models.forecaster.causal_fit``.
    history_fit_s: Annotated[float, Field(ge=0.0, le=2.0)] = 0.0
    step_s: Annotated[float, Field(gt=0.0, le=2.0)] = 0.1
    members: Annotated[int, Field(ge=1, le=200)] = 10
    hidden: Annotated[list[Annotated[int, Field(ge=1, le=4096)]], Field(min_length=1, max_length=8)] = [128, 128]
    activation: choices(Activation) = "relu"
    epochs: Annotated[int, Field(ge=1, le=10_000)] = 8
    lr: Annotated[float, Field(gt=0.0, le=1.0)] = 0.001
    lr_schedule: choices(LrSchedule) = "constant"
    batch_size: Annotated[int, Field(ge=1, le=1_000_000)] = 512
    unroll: Annotated[int, Field(ge=1, le=200)] = 5
    step_decay: Annotated[float, Field(gt=0.0, le=1.0)] = 1.0
    beta: Annotated[float, Field(ge=0.0, le=1.0)] = 0.0
    origins_stride_s: Annotated[float, Field(gt=0.0, le=20.0)] = 0.2
    patience: Annotated[int, Field(ge=1, le=10_000)] = 3
    max_val_sequences: Annotated[int, Field(ge=1, le=10_000_000)] = 20_000
    noise: ForecasterNoiseParams = ForecasterNoiseParams()
    kinematic_prior: bool = True
    threads: Annotated[int, Field(ge=0, le=256)] = 0

    @model_validator(mode="after")
    def _step_is_buffer_spacing(self) -> "ForecasterParams":
        if abs(self.step_s - self.history_step_s) > 1e-9:
            raise FieldError("step_s", self.step_s,
                             f"must equal history_step_s ({self.history_step_s:g} s)")
        if self.history_step_s > self.history_s:
            raise FieldError("history_step_s", self.history_step_s,
                             f"must be at most history_s ({self.history_s:g} s)")
        return self


class ForecasterPlanParams(_Section):
    """The plan model (stage ``train_forecaster_plan``): the forecaster of ``forecaster.*``
    also fed the flight plan (``ref_*``) at each learned step, ``lookahead_s`` after its start
    (whole numbers of ``base.dt_s``, checked by the library config)."""

    lookahead_s: Annotated[list[Annotated[float, Field(ge=0.0, le=30.0)]],
                           Field(min_length=1, max_length=16)] = [0.0, 0.1, 0.5, 1.0, 2.0]
    #: The prior is the plan's motion over each step (needs 0 and forecaster.step_s above).
    plan_prior: bool = True
    #: Noise at ``forecaster.noise``'s sigmas on the plan model's training inputs: its own
    #: switch, as validation chose it apart from the forecaster's (docs/design.md).
    noise_injection: bool = True


class DirectParams(_Section):
    """The direct forecasters (stage ``train_direct``: ``direct`` and ``direct_plan``): the
    forecaster's own-frame history (``forecaster.history_s``, ``history_step_s``,
    ``history_fit_s``) read once, every horizon of ``forecast.horizons_s`` predicted in one
    network call. Optimiser, batch, schedule, patience and the noise sigmas are
    ``forecaster.*``'s; what differs is here (docs/design.md, "The direct forecaster")."""

    members: Annotated[int, Field(ge=1, le=200)] = 10
    hidden: Annotated[list[Annotated[int, Field(ge=1, le=4096)]], Field(min_length=1, max_length=8)] = [256, 256]
    epochs: Annotated[int, Field(ge=1, le=10_000)] = 20
    origins_stride_s: Annotated[float, Field(gt=0.0, le=20.0)] = 0.1
    #: Sensor-scale noise (``forecaster.noise``'s sigmas) on the training inputs of ``direct``.
    noise_injection: bool = False
    #: The plan model ``direct_plan``: the flight plan at these seconds after the origin ...
    plan_lookahead_s: Annotated[list[Annotated[float, Field(ge=0.0, le=30.0)]],
                                Field(min_length=1, max_length=32)] = [
        0.0, 0.5, 1.0, 2.0, 3.0, 5.0, 7.5, 10.0, 12.5, 15.0]
    #: ... its position prior (``plan`` and ``blend`` need every forecast horizon among
    #: ``plan_lookahead_s``, checked by the library config) ...
    plan_prior: choices(DirectPrior) = "blend"
    #: ... the horizon (s) from which the ``blend`` prior is the plan itself ...
    plan_from_s: Annotated[float, Field(ge=0.0, le=60.0)] = 5.0
    #: ... and noise injection on its training inputs.
    plan_noise_injection: bool = True


class SeparationParams(_Section):
    """One separation minimum: loss of separation = horizontal AND vertical below it."""

    h_ft: Annotated[float, Field(gt=0.0, le=100_000.0)]
    v_ft: Annotated[float, Field(gt=0.0, le=10_000.0)]


class EncountersParams(_Section):
    """The ``encounters`` stage: simulated pairs of aircraft (``sim.encounters``)."""

    n_pairs: Annotated[int, Field(ge=1, le=100_000)] = 500
    n_val_pairs: Annotated[int, Field(ge=1, le=100_000)] = 200
    horizon_s: Annotated[float, Field(gt=0.0, le=60.0)] = 15.0
    history_s: Annotated[float, Field(gt=0.0, le=10.0)] = 2.0
    lead_in_s: Annotated[float, Field(ge=0.0, le=60.0)] = 8.0
    future_step_s: Annotated[float, Field(gt=0.0, le=1.0)] = 0.05
    miss_h_ft: Annotated[float, Field(gt=0.0, le=100_000.0)] = 3000.0
    miss_v_ft: Annotated[float, Field(ge=0.0, le=10_000.0)] = 500.0
    miss_exponent: Annotated[float, Field(gt=0.0, le=10.0)] = 2.0
    cpa_time_s: PositiveRange = [4.0, 12.0]
    wind_speed_kt: Range = [0.0, 15.0]
    manoeuvre_fraction: Annotated[float, Field(ge=0.0, le=1.0)] = 0.5
    regime_fractions: RegimeFractions = RegimeFractions()
    turbulence_fractions: TurbulenceFractions = TurbulenceFractions()
    separation: Annotated[list[SeparationParams], Field(min_length=1, max_length=4)] = [
        SeparationParams(h_ft=500.0, v_ft=100.0), SeparationParams(h_ft=2000.0, v_ft=250.0)]
    chunk_pairs: Annotated[int, Field(ge=1, le=10_000)] = 100
    workers: Annotated[int, Field(ge=1, le=64)] = 2

    @model_validator(mode="after")
    def _ranges(self) -> "EncountersParams":
        _check_range("cpa_time_s", self.cpa_time_s)
        _check_range("wind_speed_kt", self.wind_speed_kt)
        if self.cpa_time_s[1] > self.horizon_s:
            raise FieldError("cpa_time_s", self.cpa_time_s,
                             f"must end within horizon_s ({self.horizon_s:g} s)")
        return self


class ConflictParams(_Section):
    """The ``conflict`` stage: P(loss of separation) of each forecaster, scored."""

    step_s: Annotated[float, Field(gt=0.0, le=5.0)] = 0.5
    fit_window_s: Annotated[float, Field(gt=0.0, le=10.0)] = 1.0
    n_samples: Annotated[int, Field(ge=10, le=100_000)] = 1000
    band: Annotated[float, Field(gt=0.0, lt=1.0)] = 0.9
    n_bins: Annotated[int, Field(ge=2, le=100)] = 10
    detection: Annotated[float, Field(gt=0.0, le=1.0)] = 0.9
    min_bin_count: Annotated[int, Field(ge=1)] = 30
    n_paths: Annotated[int, Field(ge=2, le=1000)] = 8
    max_members: Annotated[int, Field(ge=1, le=10_000)] = 10
    imm_tune: bool = True
    models: Annotated[list[Literal["pinn", "physics_free", "standard_nn", "gmr", "forecaster",
                                   "forecaster_plan"]],
                      Field(max_length=6)] = ["pinn", "forecaster", "forecaster_plan"]


class TrackingParams(_Section):
    """MLflow tracking of the stages (where: ``MLFLOW_TRACKING_URI`` or the repo's mlflow.db)."""

    # false: an unreachable tracking server gives one warning and the stage still writes all
    # its DVC outputs; true: the stage fails before doing any work.
    required: bool = False


class Params(_Section):
    """The whole ``params.yaml``."""

    base: BaseParams = BaseParams()
    simulate: SimulateParams = SimulateParams()
    preprocess: PreprocessParams = PreprocessParams()
    model: ModelParams = ModelParams()
    physics: PhysicsParams = PhysicsParams()
    ensemble: EnsembleParams = EnsembleParams()
    train: TrainParams = TrainParams()
    baselines: BaselinesParams = BaselinesParams()
    evaluate: EvaluateParams = EvaluateParams()
    forecast: ForecastParams = ForecastParams()
    forecaster: ForecasterParams = ForecasterParams()
    forecaster_plan: ForecasterPlanParams = ForecasterPlanParams()
    direct: DirectParams = DirectParams()
    encounters: EncountersParams = EncountersParams()
    conflict: ConflictParams = ConflictParams()
    tracking: TrackingParams = TrackingParams()

    @model_validator(mode="after")
    def _cross_section(self) -> "Params":
        dt = self.base.dt_s
        for name in ("run_duration_s", "segment_duration_s"):
            value = getattr(self.simulate, name)
            if abs(value / dt - round(value / dt)) > 1e-6:
                raise FieldError(f"simulate.{name}", value, f"must be a whole number of steps "
                                 f"of base.dt_s ({dt:g} s)")
        window = int(round(self.simulate.segment_duration_s / dt)) + 1
        if self.model.horizon_steps >= window:
            raise FieldError("model.horizon_steps", self.model.horizon_steps,
                             f"must be shorter than a segment ({window} samples = "
                             "simulate.segment_duration_s / base.dt_s + 1)")
        # evaluate skips a horizon that is under one model step or past a segment's end (as
        # rollout.horizon_metrics does); with none left its tables and figures would be empty.
        step = self.model.horizon_steps
        fits = [h for h in self.evaluate.rollout_horizons_s
                if 1 <= round(h / (step * dt)) and round(h / (step * dt)) * step < window]
        if not fits:
            raise FieldError("evaluate.rollout_horizons_s", self.evaluate.rollout_horizons_s,
                             f"at least one must lie between one model step ({step * dt:g} s = "
                             "model.horizon_steps x base.dt_s) and a segment "
                             f"({self.simulate.segment_duration_s:g} s = "
                             "simulate.segment_duration_s)")
        # the forecasters read the last history_s + history_fit_s of each origin's history
        needs = self.forecaster.history_s + self.forecaster.history_fit_s
        for name in ("forecast", "encounters"):
            have = getattr(self, name).history_s
            if have < needs - 1e-9:
                raise FieldError(f"{name}.history_s", have,
                                 f"must be at least forecaster.history_s + "
                                 f"forecaster.history_fit_s ({needs:g} s), the history the "
                                 "forecasters read")
        # direct_plan's plan and blend priors read the plan at every forecast horizon
        if self.direct.plan_prior != "cv":
            look = self.direct.plan_lookahead_s
            gone = [h for h in self.forecast.horizons_s if not any(abs(v - h) < 1e-9 for v in look)]
            if gone:
                raise FieldError("direct.plan_lookahead_s", look,
                                 f"must hold every forecast.horizons_s with plan_prior "
                                 f"{self.direct.plan_prior!r}; missing {gone}")
        return self


def _format_error(err: ValidationError, source: str) -> str:
    first = err.errors()[0]
    loc = ".".join(str(p) for p in first["loc"])
    more = f" (+{len(err.errors()) - 1} more)" if len(err.errors()) > 1 else ""
    if first["type"] == "extra_forbidden":
        model: Any = Params
        for part in first["loc"][:-1]:
            field = model.model_fields.get(str(part))
            model = field.annotation if field is not None else None
        allowed = sorted(model.model_fields) if isinstance(model, type) and issubclass(
            model, BaseModel) else []
        return f"{source}: unknown key {loc!r}; allowed keys here: {', '.join(allowed)}"
    cause = first.get("ctx", {}).get("error")
    if isinstance(cause, FieldError):
        key = ".".join(part for part in (loc, cause.field) if part) or "(top level)"
        return f"{source}: {key} = {cause.value!r}: {cause.message}{more}"
    msg = first["msg"].replace("Value error, ", "")
    value = first.get("input")
    shown = repr(value)
    if len(shown) > 80:
        shown = shown[:77] + "..."
    return f"{source}: {loc or '(top level)'} = {shown}: {msg}{more}"


def parse_params(raw: Any, source: str = "params") -> Params:
    """Validate an already-parsed mapping.

    Raises:
        ParamsError: one-line message naming the key, the value and what is allowed.
    """
    if raw is None:
        raw = {}
    if not isinstance(raw, dict):
        raise ParamsError(f"{source}: top level must be a mapping of sections, got {type(raw).__name__}")
    try:
        return Params.model_validate(raw)
    except ValidationError as err:
        raise ParamsError(_format_error(err, source)) from None


class _UniqueKeyLoader(yaml.SafeLoader):
    """SafeLoader that refuses a key given twice in one mapping (YAML would keep the last) and
    reads floats as YAML 1.2 does: PyYAML (YAML 1.1) takes ``1e-5`` for a string, while DVC
    (ruamel, YAML 1.2) writes ``dvc exp run -S train.lr=1e-5`` exactly so."""

    def construct_mapping(self, node: yaml.MappingNode, deep: bool = False) -> dict:
        seen = set()
        for key_node, _ in node.value:
            key = self.construct_object(key_node, deep=deep)
            if not isinstance(key, Hashable):  # a YAML complex key (`? [1, 2]`)
                raise yaml.constructor.ConstructorError(
                    None, None, f"a key must be a plain name, not {type(key).__name__}",
                    key_node.start_mark)
            if key in seen:
                raise yaml.constructor.ConstructorError(
                    None, None, f"duplicate key {key!r}", key_node.start_mark)
            seen.add(key)
        return super().construct_mapping(node, deep)


# YAML 1.2 floats ("1e-5", "5E3" as well as YAML 1.1's "1.0e-05", ".inf"), replacing 1.1's rule.
_UniqueKeyLoader.yaml_implicit_resolvers = {
    k: [(tag, rx) for tag, rx in v if tag != "tag:yaml.org,2002:float"]
    for k, v in yaml.SafeLoader.yaml_implicit_resolvers.items()}
_UniqueKeyLoader.add_implicit_resolver(
    "tag:yaml.org,2002:float",
    re.compile(r"""^(?:[-+]?(?:\.[0-9]+|[0-9]+\.[0-9]*)(?:[eE][-+]?[0-9]+)?
                  |[-+]?[0-9]+[eE][-+]?[0-9]+
                  |[-+]?\.(?:inf|Inf|INF)|\.(?:nan|NaN|NAN))$""", re.X),
    list("-+0123456789."))


def load_params(path: str | Path) -> Params:
    """Read and validate a ``params.yaml``.

    Raises:
        ParamsError: missing/unreadable file, invalid YAML, or invalid values.
    """
    path = Path(path)
    try:
        raw = yaml.load(path.read_text(encoding="utf-8"), Loader=_UniqueKeyLoader)
    except FileNotFoundError:
        raise ParamsError(f"{path}: params file not found") from None
    except IsADirectoryError:
        raise ParamsError(f"{path}: is a directory, expected a params YAML file") from None
    except UnicodeDecodeError:
        raise ParamsError(f"{path}: not UTF-8 text") from None
    except OSError as err:
        raise ParamsError(f"{path}: cannot read ({err.strerror or err})") from None
    except yaml.YAMLError as err:
        mark = getattr(err, "problem_mark", None)
        where = f" (line {mark.line + 1})" if mark is not None else ""
        problem = getattr(err, "problem", None)
        raise ParamsError(f"{path}: not valid YAML{where}" + (f": {problem}" if problem else "")) from None
    return parse_params(raw, str(path))
