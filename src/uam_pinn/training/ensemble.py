"""Train a whole ensemble: the PINN and its network baselines differ only in their spec.

The specs (``EnsembleSpec``) are built from params by ``uam_pinn.pipeline.train_config``: the PINN
ensemble, the physics-free ensemble (the PINN spec with lambda = 0) and the standard NN (one
mean-only member, MSE, lambda = 0).

Shards run in worker processes (``spec.workers``), one after another, or through ``remote`` (a
task map such as ``uam_pinn.pipeline.executors.RayMap``); each is resumable from its
checkpoint (keyed by the spec and the training data, so a changed run starts afresh). For the
same seeds and the same torch thread count per shard (``spec.threads``) every executor gives
the same bytes.

``on_epoch(shard, epoch, losses)`` (optional) reports each shard's member-mean losses per epoch
to the caller's process while training runs: in-process shards call it directly, pool workers
send it through a queue that a thread of the caller drains, and Ray shards (whose tasks may run
on other machines) replay their history when their result arrives.
"""

from __future__ import annotations

import hashlib
import json
import multiprocessing
import os
import threading
import time
from collections.abc import Callable
from concurrent.futures import ProcessPoolExecutor
from dataclasses import asdict, dataclass
from pathlib import Path

import numpy as np
import torch

from uam_pinn.models import store
from uam_pinn.models.config import ModelConfig
from uam_pinn.models.pinn import Normalisation
from uam_pinn.sim.vehicle import LiftCruiseVehicle
from uam_pinn.training.loop import LOSS_NAMES, TrainConfig, train_shard
from uam_pinn.training.pairs import PairData, load_training_pairs

#: ``on_epoch(shard, epoch, {loss name: mean over the shard's members})``; epoch 0 is the loss
#: before any step (history row 0), as in ``loss_rows``.
EpochHook = Callable[[int, int, dict[str, float]], None]

#: Runs ``fn`` over ``jobs`` elsewhere, results in job order, ``on_result(i, result)`` as each
#: arrives; ``num_cpus`` / ``num_gpus`` per task as attributes (``pipeline.executors.RayMap``).
TaskMap = Callable[..., list]


@dataclass(frozen=True, kw_only=True)
class EnsembleSpec:
    """Everything that defines one trained ensemble (besides the data and where it runs)."""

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

    def shard_members(self) -> list[list[int]]:
        per = self.members // self.shards
        return [list(range(k * per, (k + 1) * per)) for k in range(self.shards)]


@dataclass(frozen=True, kw_only=True)
class ShardJob:
    """One shard's training job, as sent to a worker process or a remote task."""

    shard: int
    member_ids: list[int]
    pairs: PairData
    norm: Normalisation
    model: ModelConfig
    train: TrainConfig
    checkpoint: Path | None
    device: str
    threads: int
    label: str




def pick_device(choice: str) -> str:
    if choice == "cuda" and not torch.cuda.is_available():
        raise ValueError("train.device = 'cuda' but no CUDA device is available; use 'auto' or 'cpu'")
    return "cuda" if choice in ("auto", "cuda") and torch.cuda.is_available() else "cpu"


def shard_means(losses: np.ndarray) -> dict[str, float]:
    """One epoch's (M, 4) member losses -> ``{loss name: member mean}``."""
    return {name: float(losses[:, k].mean()) for k, name in enumerate(LOSS_NAMES)}


def _fit_shard(job: ShardJob, on_epoch: EpochHook | None = None
               ) -> tuple[int, torch.nn.Module, np.ndarray, float]:
    """Train one shard (a local process or a remote task): (shard, predictor, history, wall s)."""
    torch.set_num_threads(job.threads)
    from tqdm import tqdm

    ckpt = job.checkpoint
    if ckpt is not None:  # a Ray node without the driver's disk trains without a checkpoint
        try:
            ckpt.parent.mkdir(parents=True, exist_ok=True)
        except OSError:
            ckpt = None
    report = None if on_epoch is None else (
        lambda epoch, losses: on_epoch(job.shard, epoch, shard_means(losses)))
    t0 = time.perf_counter()
    with tqdm(total=job.train.epochs, desc=f"{job.label} shard {job.shard} "
              f"({len(job.member_ids)} members)", unit="epoch", position=job.shard,
              leave=True) as bar:
        predictor, history = train_shard(job.member_ids, job.pairs, job.norm,
                                         LiftCruiseVehicle().body, job.model, job.train, ckpt,
                                         pick_device(job.device), bar.update, report)
    return job.shard, predictor, history, time.perf_counter() - t0


def _train_one(job: ShardJob, out_dir: Path, on_epoch: EpochHook | None = None
               ) -> tuple[int, np.ndarray, float]:
    """Local worker: train a shard and write its file."""
    shard, predictor, history, wall = _fit_shard(job, on_epoch)
    store.save_shard(out_dir, shard, predictor)
    return shard, history, wall


_EPOCH_QUEUE = None  # set in each pool worker by ``_init_worker`` when the caller wants epochs


def _init_worker(epoch_queue) -> None:
    global _EPOCH_QUEUE
    _EPOCH_QUEUE = epoch_queue


def _queue_epoch(shard: int, epoch: int, losses: dict[str, float]) -> None:
    _EPOCH_QUEUE.put((shard, epoch, losses))


def _train_pooled(job: ShardJob, out_dir: Path) -> tuple[int, np.ndarray, float]:
    """Pool worker: ``_train_one``, its epochs sent to the caller's queue if there is one."""
    return _train_one(job, out_dir, _queue_epoch if _EPOCH_QUEUE is not None else None)


def _train_pool(jobs: list[ShardJob], out_dir: Path, workers: int,
                on_epoch: EpochHook | None) -> list[tuple[int, np.ndarray, float]]:
    """Shards on a process pool; with ``on_epoch``, a thread here calls it as epochs arrive.

    Every report is delivered before this returns: the workers have exited (flushing their
    queue) when the pool closes, and the end marker put here after that comes last. An
    exception from ``on_epoch`` stops further calls and is raised once the shards are done."""
    if on_epoch is None:
        with ProcessPoolExecutor(max_workers=workers) as pool:
            return list(pool.map(_train_pooled, jobs, [out_dir] * len(jobs)))
    epochs = multiprocessing.get_context().Queue()
    failed: list[BaseException] = []

    def pump() -> None:
        while (item := epochs.get()) is not None:
            if not failed:
                try:
                    on_epoch(*item)
                except Exception as err:  # noqa: BLE001 - re-raised once the pool is done
                    failed.append(err)

    pumper = threading.Thread(target=pump, name="on_epoch", daemon=True)
    pumper.start()
    try:
        with ProcessPoolExecutor(max_workers=workers, initializer=_init_worker,
                                 initargs=(epochs,)) as pool:
            results = list(pool.map(_train_pooled, jobs, [out_dir] * len(jobs)))
    finally:
        epochs.put(None)
        pumper.join()
        epochs.close()
    if failed:
        raise failed[0]
    return results


def _train_remote(jobs: list[ShardJob], out_dir: Path, remote: TaskMap,
                  on_epoch: EpochHook | None = None) -> list[tuple[int, np.ndarray, float]]:
    """Shards as remote tasks; the driver writes each shard's file as it arrives (and replays
    its epochs to ``on_epoch``: a task on another machine has no channel back while it runs)."""

    def arrived(_: int, result: tuple) -> None:
        store.save_shard(out_dir, result[0], result[1])
        if on_epoch is not None:
            for epoch, losses in enumerate(result[2]):
                on_epoch(result[0], epoch, shard_means(losses))

    results = remote(_fit_shard, jobs, on_result=arrived)
    return [(shard, history, wall) for shard, _, history, wall in results]


def train_ensemble(spec: EnsembleSpec, data_dir: Path, out_dir: Path, ckpt_dir: Path,
                   only_shard: int | None = None, extra_config: dict | None = None, *,
                   remote: TaskMap | None = None, on_epoch: EpochHook | None = None) -> dict:
    """Train (all or one) shards of ``spec``; returns histories, timings and sizes.

    Writes ``out_dir/shard_KKK.safetensors`` per shard and, when all shards are trained,
    ``out_dir/config.json`` (architecture, seeds, normalisation, scaler hash, the spec).

    ``on_epoch(shard, epoch, losses)`` is called in this process for every shard trained and
    every epoch 0..epochs (a resumed shard first replays the epochs its checkpoint holds), with
    the shard's member means of ``LOSS_NAMES``; at most one call at a time, all before this
    returns. In-process shards call it as each epoch ends, pool shards from a helper thread as
    their epochs arrive, Ray shards only when the shard's result arrives. It sees copies: the
    model files and histories are the same bytes with or without it.
    """
    train_path = data_dir / "train.parquet"
    pairs, norm = load_training_pairs(data_dir, horizon_steps=spec.model.horizon_steps,
                                      stride=spec.stride, n_segments=spec.n_segments,
                                      residual_scale=spec.residual_scale)
    shards = spec.shard_members()
    if only_shard is not None and not 0 <= only_shard < spec.shards:
        raise ValueError(f"--shard {only_shard}: must be in 0..{spec.shards - 1}")
    todo = range(spec.shards) if only_shard is None else [only_shard]
    # The spec holds nothing about where shards run, so a run resumes on any executor.
    key = hashlib.sha256(json.dumps([asdict(spec), store.sha256_file(train_path)],
                                    default=str).encode()).hexdigest()[:16]
    ckpt_root = ckpt_dir / key
    ckpt_root.mkdir(parents=True, exist_ok=True)
    out_dir.mkdir(parents=True, exist_ok=True)
    device = pick_device(spec.device)
    workers = min(spec.workers, len(todo))
    if remote is not None:
        threads = spec.threads or max(1, int(getattr(remote, "num_cpus", 1)))
    else:
        threads = spec.threads or max(1, (os.cpu_count() or 1) // workers)
    # A remote task picks its own device (a GPU node may differ from the driver): pass the choice.
    task_device = spec.device if remote is not None else device
    jobs = [ShardJob(shard=k, member_ids=shards[k], pairs=pairs, norm=norm, model=spec.model,
                     train=spec.train, checkpoint=ckpt_root / f"shard_{k:03d}.ckpt",
                     device=task_device, threads=threads, label=spec.name) for k in todo]
    t0 = time.perf_counter()
    if remote is not None:
        results = _train_remote(jobs, out_dir, remote, on_epoch)
    elif workers > 1:
        results = _train_pool(jobs, out_dir, workers, on_epoch)
    else:
        results = [_train_one(j, out_dir, on_epoch) for j in jobs]
    wall = time.perf_counter() - t0
    if only_shard is None:
        store.save_config(out_dir, spec.model, norm, spec.members, shards, spec.train.seed,
                          store.sha256_file(data_dir / "scaler.json"),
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
