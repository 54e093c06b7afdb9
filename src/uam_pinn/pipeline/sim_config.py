"""The ``simulate`` params as the simulator's keyword-only config, and where its chunks run.

Library code never sees the params model: this is where it is translated.
"""

from __future__ import annotations

from uam_pinn.pipeline.executors import RayMap
from uam_pinn.pipeline.params import SimulateParams
from uam_pinn.sim.config import (
    DatasetConfig,
    GlitchConfig,
    OodConfig,
    SensorNoiseConfig,
    WindConfig,
)


def _ranges(section) -> dict:
    """A params section as keyword arguments, [low, high] lists as tuples."""
    return {k: tuple(v) if isinstance(v, list) else v for k, v in section.model_dump().items()}


def dataset_config(sim: SimulateParams) -> DatasetConfig:
    """The ``simulate`` params as the simulator's data-set config (executor settings left out:
    they never change the data)."""
    return DatasetConfig(
        n_segments=sim.n_segments, n_ood_segments=sim.n_ood_segments,
        run_duration_s=sim.run_duration_s, segment_duration_s=sim.segment_duration_s,
        regime_fractions=sim.regime_fractions.model_dump(),
        turbulence_fractions=sim.turbulence_fractions.model_dump(),
        reference_fractions=sim.reference_fractions.model_dump(),
        takeoff_landing_fraction=sim.takeoff_landing_fraction,
        wind=WindConfig(**_ranges(sim.wind)), ood=OodConfig(**_ranges(sim.ood)),
        sensor_noise=SensorNoiseConfig(**sim.sensor_noise.model_dump()),
        glitches=GlitchConfig(**sim.glitches.model_dump()), chunk_size=sim.chunk_size)


def simulate_remote(sim: SimulateParams) -> RayMap | None:
    """Ray tasks for ``simulate.executor: ray`` (checks Ray is installed), else None."""
    if sim.executor != "ray":
        return None
    return RayMap(address=sim.ray_address, key="simulate.executor",
                  num_cpus=sim.ray_cpus_per_chunk)
