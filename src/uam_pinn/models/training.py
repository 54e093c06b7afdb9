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
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Callable

import numpy as np
import pandas as pd
import torch

from uam_pinn.data.schema import FORCES_MOMENTS, STATE_DOTS, STATES
from uam_pinn.models.ensemble import Activation, BatchedMLP, GaussianHead, MeanHead
from uam_pinn.models.pinn import (
    DataLoss,
    Normalisation,
    PairBatch,
    PhysicsDerivative,
    StatePredictor,
    Target,
    loss_terms,
)
from uam_pinn.physics.eom import RigidBody

LOSS_NAMES = ("data", "trans", "rot", "total")


@dataclass(frozen=True)
class ModelConfig:
    """Architecture and output parameterisation of every member."""

    hidden: tuple[int, ...] = (128, 128)
    activation: str = Activation.relu.value
    target: str = Target.delta.value
    horizon_steps: int = 1
    variance_head: bool = True  # False: mean-only outputs (the standard NN baseline)


@dataclass(frozen=True)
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


@dataclass
class PairData:
    """Training pairs (physical units) with their segment of origin, as CPU tensors."""

    s_t: torch.Tensor
    s_next: torch.Tensor
    sdot_t: torch.Tensor
    fm_next: torch.Tensor
    fm_t: torch.Tensor
    segment: torch.Tensor  # (N,) segment index 0..n_segments-1
    sdot_next: torch.Tensor | None = None  # recorded derivative at t + h (residual scale only)

    def __len__(self) -> int:
        return self.s_t.shape[0]

    def batch(self, idx: torch.Tensor) -> PairBatch:
        return PairBatch(self.s_t[idx], self.s_next[idx], self.sdot_t[idx], self.fm_next[idx],
                         self.fm_t[idx])


def make_pairs(df: pd.DataFrame, horizon_steps: int, stride: int,
               n_segments: int | None = None) -> PairData:
    """Pairs (s_t, s_{t+h}) that never cross a segment boundary, every ``stride`` samples.

    Args:
        df: processed split (columns: segment_id, the states, ``<state>_dot``, X..N), rows of a
            segment contiguous and in time order.
        horizon_steps: h in samples.
        stride: keep every stride-th start sample.
        n_segments: use only the first n segments (sorted by id), all if None.
    """
    ids = np.sort(df["segment_id"].unique())
    if n_segments is not None:
        ids = ids[:n_segments]
    parts = {k: [] for k in ("s_t", "s_next", "sdot_t", "fm_next", "fm_t", "segment", "sdot_next")}
    for k, (_, seg) in enumerate(df[df["segment_id"].isin(ids)].groupby("segment_id", sort=True)):
        s = seg[list(STATES)].to_numpy()
        sd = seg[list(STATE_DOTS)].to_numpy()
        fm = seg[list(FORCES_MOMENTS)].to_numpy()
        n = len(seg) - horizon_steps
        if n <= 0:
            raise ValueError(f"horizon_steps {horizon_steps} is not shorter than segment "
                             f"{seg['segment_id'].iloc[0]} ({len(seg)} samples)")
        start = np.arange(0, n, stride)
        parts["s_t"].append(s[start])
        parts["s_next"].append(s[start + horizon_steps])
        parts["sdot_t"].append(sd[start])
        parts["sdot_next"].append(sd[start + horizon_steps])
        parts["fm_next"].append(fm[start + horizon_steps])
        parts["fm_t"].append(fm[start])
        parts["segment"].append(np.full(len(start), k))
    tensors = {k: torch.from_numpy(np.concatenate(v)) for k, v in parts.items()}
    return PairData(**{k: (v.float() if k != "segment" else v.long()) for k, v in tensors.items()})


def normalisation_from(scaler_json: dict, pairs: PairData,
                       residual_scale: str = "derivative") -> Normalisation:
    """Input scaler from ``scaler.json``, increment std from the training pairs.

    ``residual_scale`` picks what the physics residual is divided by (``Normalisation.deriv_std``):
    'derivative' = the training std of each state derivative (DESIGN.md), 'increment' = the
    training std of the derivative's change over the horizon, s_dot(t+h) - s_dot(t). The
    residual of a good predictor is of the size of that change, small against the derivative's
    spread at h = 5 ms, so with 'derivative' the physics term is a small part of the loss
    (0.02 against a data term of 0.27 on the default data) and with 'increment' it dominates;
    the measured effect of each on the predictions is in the train_pinn issue notes.
    """
    cols = scaler_json["columns"]
    lo = torch.tensor([cols[s]["min"] for s in STATES])
    hi = torch.tensor([cols[s]["max"] for s in STATES])
    half = torch.where(hi > lo, 0.5 * (hi - lo), torch.ones_like(hi))
    delta_std = (pairs.s_next - pairs.s_t).double().std(dim=0).float()
    if residual_scale == "derivative":
        scale = torch.tensor([scaler_json["derivative_std"][d] for d in STATE_DOTS])
    elif residual_scale == "increment":
        if pairs.sdot_next is None:
            raise ValueError("residual_scale 'increment' needs pairs made with sdot_next")
        scale = (pairs.sdot_next - pairs.sdot_t).double().std(dim=0).float()
    else:
        raise ValueError(f"residual_scale must be 'derivative' or 'increment', got {residual_scale!r}")
    # A derivative constant over the training split gets scale 1 rather than ~0 (no overflow).
    scale = torch.where(scale > 0, scale, torch.ones_like(scale))
    return Normalisation(0.5 * (hi + lo), half, delta_std.clamp_min(1e-12), scale)


def build_predictor(member_ids: list[int], model: ModelConfig, norm: Normalisation,
                    seed: int) -> StatePredictor:
    n = len(STATES)
    body = BatchedMLP(member_ids, n, model.hidden, 2 * n if model.variance_head else n,
                      Activation(model.activation), seed)
    head = GaussianHead(body, n) if model.variance_head else MeanHead(body, n)
    return StatePredictor(head, norm, Target(model.target))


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
    except Exception as err:  # torch raises pickle/zip/runtime errors for a damaged file
        warnings.warn(f"{checkpoint}: unreadable checkpoint ({type(err).__name__}); "
                      "training this shard from the start", stacklevel=2)
        return None


def train_shard(member_ids: list[int], pairs: PairData, norm: Normalisation, body: RigidBody,
                model: ModelConfig, cfg: TrainConfig, checkpoint: Path | None = None,
                device: str = "cpu", progress: Callable[[int], None] | None = None
                ) -> tuple[StatePredictor, np.ndarray]:
    """Train members ``member_ids`` together; resume from ``checkpoint`` when it exists.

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
        if progress is not None:
            progress(1)
    return predictor.cpu(), history
