"""Train a whole ensemble from params: the specs of the PINN and of its network baselines.

Three networks are trained with the same code and differ only where the comparison needs it
(``pinn_spec``, ``physics_free_spec``, ``standard_nn_spec``):

- PINN ensemble: ``model.*``, ``train.*``, ``ensemble.*``, lambda = ``physics.lam``.
- physics-free ensemble: the PINN spec with lambda = 0 (same members, seeds, head, epochs).
- standard NN: one member of the same architecture, mean-only output, MSE, lambda = 0.

Shards run in worker processes (``ensemble.workers``), one after another, or as Ray tasks
(``ensemble.executor: ray``, see ``uam_pinn.ray_tasks``); each is resumable from its checkpoint
(keyed by the spec and the training data, so a changed run starts afresh). For the same seeds
and the same torch thread count per shard (``train.threads``) the executors give the same bytes.
"""

from __future__ import annotations

import hashlib
import json
import os
import time
from concurrent.futures import ProcessPoolExecutor
from dataclasses import asdict, dataclass, replace
from pathlib import Path

import numpy as np
import pandas as pd
import torch

from uam_pinn.data.schema import FORCES_MOMENTS, STATE_DOTS, STATES
from uam_pinn.data.validate import check_finite, load_scaler_json, open_segments
from uam_pinn.models import store
from uam_pinn.models.pinn import DataLoss
from uam_pinn.models.training import (
    LOSS_NAMES, ModelConfig, TrainConfig, make_pairs, normalisation_from, train_shard)
from uam_pinn.params import Params
from uam_pinn.vehicle import LiftCruiseVehicle

COLUMNS = ("segment_id",) + STATES + STATE_DOTS + FORCES_MOMENTS


@dataclass(frozen=True)
class EnsembleSpec:
    """Everything that defines one trained ensemble (besides the data)."""

    name: str
    model: ModelConfig
    train: TrainConfig
    members: int
    shards: int
    workers: int
    stride: int
    n_segments: int
    residual_scale: str
    device: str
    threads: int
    executor: str = "local"
    ray_address: str | None = None
    ray_cpus_per_shard: float = 1.0
    ray_gpus_per_shard: float = 0.0

    def shard_members(self) -> list[list[int]]:
        per = self.members // self.shards
        return [list(range(k * per, (k + 1) * per)) for k in range(self.shards)]


def pinn_spec(params: Params) -> EnsembleSpec:
    m, t = params.model, params.train
    model = ModelConfig(tuple(m.hidden), m.activation, m.target, m.horizon_steps)
    cfg = TrainConfig(t.epochs, t.lr, t.batch_size, params.physics.lam, m.data_loss, m.beta,
                      params.physics.derivative, params.ensemble.bootstrap, params.base.seed,
                      params.base.dt_s)
    ens = params.ensemble
    return EnsembleSpec("pinn", model, cfg, ens.members, ens.shards, ens.workers, t.stride,
                        t.n_segments, params.physics.residual_scale, t.device, t.threads,
                        ens.executor, ens.ray_address, ens.ray_cpus_per_shard,
                        ens.ray_gpus_per_shard)


def physics_free_spec(params: Params) -> EnsembleSpec:
    """The PINN spec with lambda = 0: the ablation separating physics from ensembling."""
    spec = pinn_spec(params)
    return replace(spec, name="physics_free", train=replace(spec.train, lam=0.0))


def standard_nn_spec(params: Params) -> EnsembleSpec:
    """The paper's NN baseline: one member of the same architecture, MSE, no physics, no
    variance head, the same optimiser settings and data (member 0's initial weights seed)."""
    spec = pinn_spec(params)
    return replace(spec, name="standard_nn", members=1, shards=1, workers=1, executor="local",
                   model=replace(spec.model, variance_head=False),
                   train=replace(spec.train, lam=0.0, data_loss=DataLoss.mse.value,
                                 bootstrap=False))


def pick_device(choice: str) -> str:
    if choice == "cuda" and not torch.cuda.is_available():
        raise ValueError("train.device = 'cuda' but no CUDA device is available; use 'auto' or 'cpu'")
    return "cuda" if choice in ("auto", "cuda") and torch.cuda.is_available() else "cpu"


def _fit_shard(job: tuple) -> tuple[int, torch.nn.Module, np.ndarray, float]:
    """Train one shard (a local process or a Ray task): (shard, predictor, history, wall s)."""
    shard, ids, pairs, norm, model, cfg, ckpt, device, threads, label = job
    torch.set_num_threads(threads)
    from tqdm import tqdm

    if ckpt is not None:  # a Ray node without the driver's disk trains without a checkpoint
        try:
            ckpt.parent.mkdir(parents=True, exist_ok=True)
        except OSError:
            ckpt = None
    t0 = time.perf_counter()
    with tqdm(total=cfg.epochs, desc=f"{label} shard {shard} ({len(ids)} members)",
              unit="epoch", position=shard, leave=True) as bar:
        predictor, history = train_shard(ids, pairs, norm, LiftCruiseVehicle().body, model, cfg,
                                         ckpt, pick_device(device), bar.update)
    return shard, predictor, history, time.perf_counter() - t0


def _train_one(job: tuple) -> tuple[int, np.ndarray, float]:
    """Local worker: train a shard and write its file."""
    *fit_job, out_dir = job
    shard, predictor, history, wall = _fit_shard(tuple(fit_job))
    store.save_shard(out_dir, shard, predictor)
    return shard, history, wall


def _train_on_ray(spec: "EnsembleSpec", jobs: list[tuple], out_dir: Path
                  ) -> list[tuple[int, np.ndarray, float]]:
    """Shards as Ray tasks (``ensemble.ray_*``); the driver writes each shard's file."""
    from uam_pinn.ray_tasks import map_tasks

    def arrived(_: int, result: tuple) -> None:
        store.save_shard(out_dir, result[0], result[1])

    results = map_tasks(_fit_shard, [job[:-1] for job in jobs], address=spec.ray_address,
                        key="ensemble.executor", num_cpus=spec.ray_cpus_per_shard,
                        num_gpus=spec.ray_gpus_per_shard, on_result=arrived)
    return [(shard, history, wall) for shard, _, history, wall in results]


def train_ensemble(spec: EnsembleSpec, data_dir: Path, out_dir: Path, ckpt_dir: Path,
                   only_shard: int | None = None, extra_config: dict | None = None) -> dict:
    """Train (all or one) shards of ``spec``; returns histories, timings and sizes.

    Writes ``out_dir/shard_KKK.safetensors`` per shard and, when all shards are trained,
    ``out_dir/config.json`` (architecture, seeds, normalisation, scaler hash, the spec).
    """
    if spec.executor == "ray":
        from uam_pinn.ray_tasks import require_ray

        require_ray("ensemble.executor")  # before any work
    train_path = data_dir / "train.parquet"
    open_segments(train_path, COLUMNS)
    df = pd.read_parquet(train_path, columns=list(COLUMNS))
    check_finite(df, train_path, COLUMNS[1:])
    scaler_path = data_dir / "scaler.json"
    scaler = load_scaler_json(scaler_path, df, train_path)
    pairs = make_pairs(df, spec.model.horizon_steps, spec.stride, spec.n_segments)
    norm = normalisation_from(scaler, pairs, spec.residual_scale)
    shards = spec.shard_members()
    if only_shard is not None and not 0 <= only_shard < spec.shards:
        raise ValueError(f"--shard {only_shard}: must be in 0..{spec.shards - 1}")
    todo = range(spec.shards) if only_shard is None else [only_shard]
    where = ("executor", "ray_address", "ray_cpus_per_shard", "ray_gpus_per_shard")
    what = {k: v for k, v in asdict(spec).items() if k not in where}  # a run resumes anywhere
    key = hashlib.sha256(json.dumps([what, store.sha256_file(train_path)],
                                    default=str).encode()).hexdigest()[:16]
    ckpt_root = ckpt_dir / key
    ckpt_root.mkdir(parents=True, exist_ok=True)
    out_dir.mkdir(parents=True, exist_ok=True)
    device = pick_device(spec.device)
    workers = min(spec.workers, len(todo))
    if spec.executor == "ray":
        threads = spec.threads or max(1, int(spec.ray_cpus_per_shard))
    else:
        threads = spec.threads or max(1, (os.cpu_count() or 1) // workers)
    # A Ray task picks its own device (a GPU node may differ from the driver): pass the choice.
    task_device = spec.device if spec.executor == "ray" else device
    jobs = [(k, shards[k], pairs, norm, spec.model, spec.train, ckpt_root / f"shard_{k:03d}.ckpt",
             task_device, threads, spec.name, out_dir) for k in todo]
    t0 = time.perf_counter()
    if spec.executor == "ray":
        results = _train_on_ray(spec, jobs, out_dir)
    elif workers > 1:
        with ProcessPoolExecutor(max_workers=workers) as pool:
            results = list(pool.map(_train_one, jobs))
    else:
        results = [_train_one(j) for j in jobs]
    wall = time.perf_counter() - t0
    if only_shard is None:
        store.save_config(out_dir, spec.model, norm, spec.members, shards, spec.train.seed,
                          store.sha256_file(scaler_path),
                          {"kind": spec.name, "lambda": spec.train.lam,
                           "train": asdict(spec.train), "n_pairs": len(pairs),
                           "stride": spec.stride, "n_segments": spec.n_segments,
                           **(extra_config or {})})
    history = np.concatenate([h for _, h, _ in sorted(results, key=lambda r: r[0])], axis=1)
    return {"history": history, "wall_s": wall, "n_pairs": len(pairs), "device": device,
            "member_samples_per_s": len(pairs) * spec.train.epochs * history.shape[1] / wall}


def loss_rows(history: np.ndarray) -> list[dict]:
    """Per-epoch member mean and std of each loss term (rows for ``dvc plots``)."""
    rows = []
    for e in range(history.shape[0]):
        row: dict = {"epoch": e}
        for k, name in enumerate(LOSS_NAMES):
            row[f"{name}_mean"] = float(history[e, :, k].mean())
            row[f"{name}_std"] = float(history[e, :, k].std())
        rows.append(row)
    return rows


def loss_metrics(history: np.ndarray, info: dict) -> dict:
    """Table 1's ITL (epoch 0, before any step) and FTL (last epoch), member means."""
    total = LOSS_NAMES.index("total")
    metrics = {"ITL": float(history[0, :, total].mean()),
               "FTL": float(history[-1, :, total].mean()),
               "FTL_member_std": float(history[-1, :, total].std()),
               "wall_time_s": info["wall_s"], "n_pairs": info["n_pairs"],
               "member_samples_per_s": info["member_samples_per_s"]}
    for k, name in enumerate(LOSS_NAMES):
        metrics[f"final_{name}"] = float(history[-1, :, k].mean())
    return metrics
