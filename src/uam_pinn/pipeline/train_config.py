"""Params -> the specs of the three trained networks, and where their shards run.

The PINN ensemble, the physics-free ensemble (the PINN spec with lambda = 0) and the standard NN
(one mean-only member, MSE, lambda = 0) differ only where the comparison needs it. Library code
never sees the params model: this is where it is translated.
"""

from __future__ import annotations

from dataclasses import replace

from uam_pinn.models.config import ModelConfig
from uam_pinn.models.options import DataLoss
from uam_pinn.pipeline.executors import RayMap
from uam_pinn.pipeline.params import Params
from uam_pinn.training.ensemble import EnsembleSpec
from uam_pinn.training.loop import TrainConfig


def ensemble_remote(params: Params) -> RayMap | None:
    """Ray tasks for ``ensemble.executor: ray`` (checks Ray is installed), else None."""
    ens = params.ensemble
    if ens.executor != "ray":
        return None
    return RayMap(address=ens.ray_address, key="ensemble.executor",
                  num_cpus=ens.ray_cpus_per_shard, num_gpus=ens.ray_gpus_per_shard)


def pinn_spec(params: Params) -> EnsembleSpec:
    """The paper's PINN ensemble: ``model.*``, ``train.*``, ``ensemble.*``, lambda =
    ``physics.lam``."""
    m, t, ens = params.model, params.train, params.ensemble
    model = ModelConfig(hidden=tuple(m.hidden), activation=m.activation, target=m.target,
                        horizon_steps=m.horizon_steps)
    train = TrainConfig(epochs=t.epochs, lr=t.lr, batch_size=t.batch_size, lam=params.physics.lam,
                        data_loss=m.data_loss, beta=m.beta, derivative=params.physics.derivative,
                        bootstrap=ens.bootstrap, seed=params.base.seed, dt_s=params.base.dt_s)
    return EnsembleSpec(name="pinn", model=model, train=train, members=ens.members,
                        shards=ens.shards, workers=ens.workers, stride=t.stride,
                        n_segments=t.n_segments, residual_scale=params.physics.residual_scale,
                        device=t.device, threads=t.threads)


def physics_free_spec(params: Params) -> EnsembleSpec:
    """The PINN spec with lambda = 0: the ablation separating physics from ensembling."""
    spec = pinn_spec(params)
    return replace(spec, name="physics_free", train=replace(spec.train, lam=0.0))


def standard_nn_spec(params: Params) -> EnsembleSpec:
    """The paper's NN baseline: one member of the same architecture, MSE, no physics, no
    variance head, the same optimiser settings and data (member 0's initial weights seed)."""
    spec = pinn_spec(params)
    return replace(spec, name="standard_nn", members=1, shards=1, workers=1,
                   model=replace(spec.model, variance_head=False),
                   train=replace(spec.train, lam=0.0, data_loss=DataLoss.mse.value,
                                 bootstrap=False))
