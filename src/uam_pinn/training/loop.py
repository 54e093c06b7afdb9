"""Training of one shard of the ensemble: pairs, per-member shuffles, checkpoints, resume.

Member i's minibatch order comes from a generator seeded by (seed, i, epoch) and its optional
bootstrap resample of training segments from (seed, i), so member i trains on the same batches
whatever shard it is in. Each epoch ends with an atomic checkpoint (model, optimiser, history);
a killed run resumes from it and ends with the same weights as an uninterrupted run.
"""

from __future__ import annotations

import math
import os
import warnings
from collections.abc import Callable
from dataclasses import asdict, dataclass
from pathlib import Path

import numpy as np
import torch

from uam_pinn.models.config import ModelConfig, build_predictor
from uam_pinn.models.options import DataLoss, PhysicsDerivative
from uam_pinn.models.pinn import Normalisation, PairBatch, StatePredictor, loss_terms
from uam_pinn.physics.eom import RigidBody
from uam_pinn.training.pairs import PairData

LOSS_NAMES = ("data", "trans", "rot", "total")


@dataclass(frozen=True, kw_only=True)
class TrainConfig:
    """Optimisation settings of one training run."""

    epochs: int = 100
    lr: float = 0.005
    batch_size: int = 256
    lam: float = 1.0
    data_loss: str = DataLoss.nll.value
    beta: float = 0.5
    derivative: str = PhysicsDerivative.jvp.value
    bootstrap: bool = False
    seed: int = 42
    dt_s: float = 0.005


def member_indices(pairs: PairData, member_ids: list[int], cfg: TrainConfig, epoch: int,
                   n_segments: int) -> torch.Tensor:
    """(M, N) sample indices of this epoch for each member (its own shuffle/bootstrap)."""
    rows = []
    seg_index = [torch.nonzero(pairs.segment == s).flatten() for s in range(n_segments)] \
        if cfg.bootstrap else None
    for member in member_ids:
        if cfg.bootstrap:
            gen_b = torch.Generator().manual_seed(int(cfg.seed * 1_000_003 + member))
            pick = torch.randint(0, n_segments, (n_segments,), generator=gen_b)
            pool = torch.cat([seg_index[int(s)] for s in pick])
            pool = pool[:len(pairs)] if len(pool) >= len(pairs) else torch.cat(
                [pool, pool[:len(pairs) - len(pool)]])
        else:
            pool = torch.arange(len(pairs))
        gen = torch.Generator().manual_seed(int((cfg.seed * 1_000_003 + member) * 1009 + epoch))
        rows.append(pool[torch.randperm(len(pool), generator=gen)])
    return torch.stack(rows)


def evaluate_losses(predictor: StatePredictor, pairs: PairData, body: RigidBody,
                    cfg: TrainConfig, model: ModelConfig, chunk: int = 4096) -> torch.Tensor:
    """Loss terms over all pairs (no parameter update): (M, 4) in LOSS_NAMES order."""
    device = predictor.norm.centre.device
    sums = None
    for start in range(0, len(pairs), chunk):
        idx = torch.arange(start, min(start + chunk, len(pairs)))
        b = PairBatch(*(t.to(device) for t in pairs.batch(idx)))
        with torch.no_grad():
            terms = loss_terms(predictor, b, body, cfg.lam, DataLoss(cfg.data_loss),
                               PhysicsDerivative(cfg.derivative),
                               model.horizon_steps * cfg.dt_s, cfg.beta)
        vals = torch.stack([terms[k] for k in LOSS_NAMES], dim=1) * len(idx)
        sums = vals if sums is None else sums + vals
    return (sums / len(pairs)).cpu()


def _save_checkpoint(path: Path, state: dict) -> None:
    tmp = path.with_name(f".{path.name}.tmp")
    torch.save(state, tmp)
    os.replace(tmp, path)


def _read_checkpoint(checkpoint: Path | None, device: str) -> dict | None:
    """The saved state, or None when there is none or it cannot be read (a damaged checkpoint
    is a cache miss: the shard is trained afresh, with a warning)."""
    if checkpoint is None or not checkpoint.exists():
        return None
    try:
        return torch.load(checkpoint, weights_only=True, map_location=device)
    except Exception as err:  # noqa: BLE001 - torch raises pickle/zip/runtime errors here
        warnings.warn(f"{checkpoint}: unreadable checkpoint ({type(err).__name__}); "
                      "training this shard from the start", stacklevel=2)
        return None


def train_shard(member_ids: list[int], pairs: PairData, norm: Normalisation, body: RigidBody,
                model: ModelConfig, cfg: TrainConfig, checkpoint: Path | None = None,
                device: str = "cpu", progress: Callable[[int], None] | None = None,
                on_epoch: Callable[[int, np.ndarray], None] | None = None
                ) -> tuple[StatePredictor, np.ndarray]:
    """Train members ``member_ids`` together; resume from ``checkpoint`` when it exists.

    ``progress(1)`` is called after each epoch trained here; ``on_epoch(e, losses)`` with a
    copy of history row e, (M, 4), for every row: 0 and (on resume) the epochs the checkpoint
    already holds first, then each epoch as it ends (after its checkpoint). Neither changes
    the training.

    Returns:
        (trained predictor on CPU, history (epochs + 1, M, 4): row 0 is the initial total loss
        before any step, row e the mean of epoch e's minibatch losses).
    """
    predictor = build_predictor(member_ids, model, norm.to(device, torch.float32), cfg.seed)
    predictor.to(device)
    opt = torch.optim.Adam(predictor.parameters(), lr=cfg.lr)
    n_segments = int(pairs.segment.max()) + 1
    history = np.zeros((cfg.epochs + 1, len(member_ids), len(LOSS_NAMES)))
    start_epoch = 1
    state = _read_checkpoint(checkpoint, device)
    if state is not None:
        if list(state["member_ids"]) != list(member_ids) or int(state["epochs"]) != cfg.epochs:
            raise ValueError(f"{checkpoint}: checkpoint is from another configuration")
        predictor.load_state_dict(state["model"])
        opt.load_state_dict(state["optimizer"])
        history = state["history"].numpy()
        start_epoch = int(state["epoch"]) + 1
    else:
        history[0] = evaluate_losses(predictor, pairs, body, cfg, model).numpy()
    if on_epoch is not None:  # the initial loss and the epochs a resumed run already has
        for done in range(start_epoch):
            on_epoch(done, history[done].copy())
    horizon_s = model.horizon_steps * cfg.dt_s
    n_batches = math.ceil(len(pairs) / cfg.batch_size)
    for epoch in range(start_epoch, cfg.epochs + 1):
        idx = member_indices(pairs, member_ids, cfg, epoch, n_segments)
        sums = torch.zeros(len(member_ids), len(LOSS_NAMES))
        for j in range(n_batches):
            cols = idx[:, j * cfg.batch_size:(j + 1) * cfg.batch_size]
            b = PairBatch(*(t.to(device) for t in pairs.batch(cols)))
            terms = loss_terms(predictor, b, body, cfg.lam, DataLoss(cfg.data_loss),
                               PhysicsDerivative(cfg.derivative), horizon_s, cfg.beta)
            opt.zero_grad(set_to_none=True)
            terms["total"].sum().backward()  # sum over members: gradients stay per member
            opt.step()
            sums += torch.stack([terms[k].detach() for k in LOSS_NAMES], 1).cpu() * cols.shape[1]
        history[epoch] = (sums / len(pairs)).numpy()
        if checkpoint is not None:
            _save_checkpoint(checkpoint, {
                "member_ids": torch.tensor(member_ids), "epochs": cfg.epochs, "epoch": epoch,
                "model": predictor.state_dict(), "optimizer": opt.state_dict(),
                "history": torch.from_numpy(history), "config": str(asdict(cfg))})
        if on_epoch is not None:
            on_epoch(epoch, history[epoch].copy())
        if progress is not None:
            progress(1)
    return predictor.cpu(), history
