"""Keyword-only settings of a simulated data set (what ``sim.dataset`` needs to draw runs).

Built by the pipeline from the validated ``simulate`` params (``uam_pinn.pipeline.sim_config``);
library code never sees the params model. Units as in the field names (kt, ft/s, s, rad).
"""

from __future__ import annotations

from dataclasses import dataclass, field


@dataclass(frozen=True, kw_only=True)
class WindConfig:
    """Mean wind and discrete gusts of the training-distribution runs."""

    mean_speed_kt: tuple[float, float] = (0.0, 15.0)
    gusts_max: int = 2
    gust_amplitude_fps: tuple[float, float] = (0.0, 10.0)
    gust_duration_s: tuple[float, float] = (1.0, 5.0)


@dataclass(frozen=True, kw_only=True)
class OodConfig:
    """Out-of-distribution runs: wind and turbulence stronger than anything in training."""

    mean_speed_kt: tuple[float, float] = (20.0, 30.0)
    turbulence_scale: float = 1.5
    gust_amplitude_fps: tuple[float, float] = (10.0, 20.0)


@dataclass(frozen=True, kw_only=True)
class SensorNoiseConfig:
    """Gaussian sensor noise (1 sigma) on the recorded states."""

    enabled: bool = True
    position_ft: float = 0.1
    velocity_fps: float = 0.05
    rate_rps: float = 0.002
    angle_rad: float = 0.001


@dataclass(frozen=True, kw_only=True)
class GlitchConfig:
    """Outliers injected into one recorded state at a time."""

    rate: float = 5e-4
    magnitude_sigma: float = 8.0


@dataclass(frozen=True, kw_only=True)
class DatasetConfig:
    """One simulated data set: how many runs, how long, in which conditions.

    Fractions map category names (in ``data.schema`` order) to proportions summing to 1.
    """

    n_segments: int = 1000
    n_ood_segments: int = 100
    run_duration_s: float = 80.0
    segment_duration_s: float = 20.0
    regime_fractions: dict[str, float] = field(default_factory=dict)
    turbulence_fractions: dict[str, float] = field(default_factory=dict)
    reference_fractions: dict[str, float] = field(default_factory=dict)
    #: Share of the hover runs that are a take-off from or a landing onto the ground (half
    #: each; ``sim.reference.ground_variant``).
    takeoff_landing_fraction: float = 0.3
    wind: WindConfig = WindConfig()
    ood: OodConfig = OodConfig()
    sensor_noise: SensorNoiseConfig = SensorNoiseConfig()
    glitches: GlitchConfig = GlitchConfig()
    chunk_size: int = 600
