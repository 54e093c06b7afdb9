"""Training the forecaster: multi-step unrolls on its own predictions, noisy measured inputs,
true-state targets, per-step Gaussian NLL, Adam, early stopping on a validation split.

A training *sequence* is one origin of one segment: the buffer of measured states ending at the
origin (``FeatureConfig.n_buffer`` states ``history_step_s`` apart; with
``FeatureConfig.history_fit_s`` each the line fit ending there, as at inference:
``models.forecaster.subsample``) and the true states at the
next ``unroll`` steps (and, for the plan model, the flight-plan points each step sees: the plan
``plan_lookahead_s`` after the step's start, held at the segment's last sample beyond its end,
as at inference). Origins are every ``origins_stride_s`` once the history window (and the line
fit before it) exists.
Sequences are stored in the origin's own frame (translated to the latest measured position,
rotated by its -psi): the features and the loss are invariant to that, and it keeps float32
exact enough at any distance from the NED origin.

The unroll: step k predicts, per member, the local increment from its current state (step 0:
the noisy measured one) to the *true* state k steps ahead (with the kinematic prior: the
increment less ``models.forecaster.kinematic_step`` of the current state); the loss is the Gaussian NLL of that
increment in normalised units (beta-NLL with ``beta`` > 0), summed over members, averaged over
batch, states and steps (step k weighted ``step_decay ** k``). The next state is the member's
mean prediction composed exactly; gradients flow through the whole unroll.
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable
from dataclasses import dataclass, field

import numpy as np
import pandas as pd
import torch

from uam_pinn.data.schema import FORCES_MOMENTS, PLAN, STATES, TRUE_STATES
from uam_pinn.models.forecaster import (
    FeatureConfig,
    FeatureNorm,
    Forecaster,
    NetworkConfig,
    build_head,
    causal_fit,
    compose,
    local_increment,
    prior_increment,
    step_inputs,
)
from uam_pinn.training.options import LrSchedule


@dataclass(frozen=True, kw_only=True)
class NoiseInjection:
    """Sensor-scale Gaussian noise added to the input buffer (per state group, sigma)."""

    position_ft: float = 0.1
    velocity_fps: float = 0.05
    rate_rps: float = 0.002
    angle_rad: float = 0.001

    def sigma(self) -> np.ndarray:
        """Per-state sigma (12,) in the project's state order."""
        return np.repeat([self.position_ft, self.velocity_fps, self.rate_rps, self.angle_rad], 3)


@dataclass(frozen=True, kw_only=True)
class ForecasterTrainConfig:
    """How the forecaster is trained (keyword-only; built from params by the pipeline)."""

    feature: FeatureConfig = field(default_factory=FeatureConfig)
    members: int = 10
    hidden: tuple[int, ...] = (128, 128)
    activation: str = "relu"
    epochs: int = 8
    lr: float = 1e-3
    batch_size: int = 512
    unroll: int = 5
    step_decay: float = 1.0
    beta: float = 0.0
    #: ``constant`` or ``cosine`` (``training.options.LrSchedule``).
    lr_schedule: LrSchedule = LrSchedule.constant
    origins_stride_s: float = 0.2
    noise_injection: bool = True
    noise: NoiseInjection = field(default_factory=NoiseInjection)
    patience: int = 3
    max_val_sequences: int = 20_000
    seed: int = 0
    threads: int = 0

    def __post_init__(self) -> None:
        for name in ("members", "epochs", "batch_size", "unroll", "patience"):
            if int(getattr(self, name)) < 1:
                raise ValueError(f"ForecasterTrainConfig.{name} = {getattr(self, name)!r}: must be >= 1")
        if not self.lr > 0 or not self.origins_stride_s > 0:
            raise ValueError("ForecasterTrainConfig: lr and origins_stride_s must be positive")
        try:
            object.__setattr__(self, "lr_schedule", LrSchedule(self.lr_schedule))
        except ValueError:
            raise ValueError(f"ForecasterTrainConfig.lr_schedule = {self.lr_schedule!r}: allowed "
                             f"{', '.join(x.value for x in LrSchedule)}") from None


@dataclass(frozen=True)
class Sequences:
    """Training sequences in each origin's own frame: ``buffer`` (S, K, 12) measured states,
    ``truth`` (S, U, 12) true states at the next U steps, ``plan`` (S, U, L, 7) the plan points
    of each step (None without the plan), ``forces`` (S, U, 6) the recorded body forces and
    moments averaged over each step (None unless asked for; body axes, frame-invariant),
    float32."""

    buffer: torch.Tensor
    truth: torch.Tensor
    plan: torch.Tensor | None = None
    forces: torch.Tensor | None = None

    def take(self, idx: torch.Tensor) -> Sequences:
        return Sequences(self.buffer[idx], self.truth[idx],
                         None if self.plan is None else self.plan[idx],
                         None if self.forces is None else self.forces[idx])

    def __len__(self) -> int:
        return int(self.buffer.shape[0])


def _to_origin_frame(buf: np.ndarray, truth: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Translate by the latest measured position, rotate by its -psi, psi relative to it."""
    last = buf[:, -1:, :]
    psi = last[..., 11]
    c, s = np.cos(psi), np.sin(psi)
    out = []
    for arr in (buf, truth):
        a = arr.copy()
        dx, dy = arr[..., 0] - last[..., 0], arr[..., 1] - last[..., 1]
        a[..., 0], a[..., 1] = c * dx + s * dy, -s * dx + c * dy
        a[..., 2] = arr[..., 2] - last[..., 2]
        a[..., 11] = arr[..., 11] - psi
        out.append(a)
    return out[0], out[1]


def _plan_to_origin_frame(buf: np.ndarray, plan: np.ndarray) -> np.ndarray:
    """Plan points (S, U, L, 7) in the frame of ``_to_origin_frame``: positions translated
    and rotated, NED velocities rotated, heading relative."""
    last = buf[:, -1, :]
    psi = last[:, 11][:, None, None]
    c, s = np.cos(psi), np.sin(psi)
    a = plan.copy()
    dx, dy = plan[..., 0] - last[:, 0, None, None], plan[..., 1] - last[:, 1, None, None]
    a[..., 0], a[..., 1] = c * dx + s * dy, -s * dx + c * dy
    a[..., 2] = plan[..., 2] - last[:, 2, None, None]
    a[..., 3], a[..., 4] = c * plan[..., 3] + s * plan[..., 4], -s * plan[..., 3] + c * plan[..., 4]
    a[..., 6] = plan[..., 6] - psi
    return a


def build_sequences(frame: pd.DataFrame, feature: FeatureConfig, unroll: int,
                    origins_stride_s: float, with_forces: bool = False) -> Sequences:
    """Sequences of every segment of ``frame`` (columns ``segment_id``, ``t``, measured and
    true states, rows at ``feature.dt_s``; with ``with_forces`` also ``X Y Z L M N``: step k's
    force is the mean of the recorded samples from its start to the sample before its end).

    Raises:
        ValueError: missing columns, or no segment long enough for one sequence.
    """
    plan_cols = list(PLAN) if feature.uses_plan else []
    force_cols = list(FORCES_MOMENTS) if with_forces else []
    missing = [c for c in ("segment_id", "t", *STATES, *TRUE_STATES, *plan_cols, *force_cols)
               if c not in frame.columns]
    if missing:
        raise ValueError(f"forecaster training data lack columns {missing}")
    stride = feature.stride
    origin_step = max(1, round(origins_stride_s / feature.dt_s))
    lag = stride * np.arange(feature.n_buffer - 1, -1, -1)
    ahead = stride * np.arange(1, unroll + 1)
    # plan point l of step k (0-based) of an origin: origin + k * stride + offset_l
    plan_at = stride * np.arange(unroll)[:, None] + feature.plan_offsets[None, :]
    bufs, truths, plans, forces = [], [], [], []
    n_fit = feature.fit_samples
    for _, seg in frame.sort_values(["segment_id", "t"]).groupby("segment_id", sort=True):
        # with the line fit, row i of ``fitted`` is sample i + n_fit - 1's fit (causal_fit)
        fitted = causal_fit(seg[list(STATES)].to_numpy(np.float64), n_fit)
        true = seg[list(TRUE_STATES)].to_numpy(np.float64)
        origins = np.arange(lag[0] + n_fit - 1, len(seg) - ahead[-1], origin_step)
        if origins.size == 0:
            continue
        raw_buf = fitted[origins[:, None] - lag - (n_fit - 1)]
        b, t = _to_origin_frame(raw_buf, true[origins[:, None] + ahead])
        bufs.append(b)
        truths.append(t)
        if plan_cols:
            ref = seg[plan_cols].to_numpy(np.float64)
            idx = np.minimum(origins[:, None, None] + plan_at[None], len(seg) - 1)
            plans.append(_plan_to_origin_frame(raw_buf, ref[idx]))
        if force_cols:  # step k: samples origin + k * stride ... origin + (k + 1) * stride - 1
            cum = np.concatenate([np.zeros((1, 6)), np.cumsum(
                seg[force_cols].to_numpy(np.float64), axis=0)])
            start = origins[:, None] + stride * np.arange(unroll)[None, :]
            forces.append((cum[start + stride] - cum[start]) / stride)
    if not bufs:
        raise ValueError(f"no segment holds {feature.history_s:g} s of history plus {unroll} "
                         f"steps of {feature.step_s:g} s")
    return Sequences(torch.from_numpy(np.concatenate(bufs)).float(),
                     torch.from_numpy(np.concatenate(truths)).float(),
                     torch.from_numpy(np.concatenate(plans)).float() if plans else None,
                     torch.from_numpy(np.concatenate(forces)).float() if forces else None)


def fit_norm(seq: Sequences, feature: FeatureConfig = FeatureConfig()) -> FeatureNorm:
    """Normalisation from the training sequences: features of the measured buffers, one-step
    local increments from the latest measured state to the truth one step ahead (less the
    kinematic prior, when the feature config has it)."""
    buf = seq.buffer.double()
    inc = local_increment(buf[:, -1, :], seq.truth[:, 0, :].double())
    points = None if seq.plan is None else seq.plan[:, 0].double()
    inc = inc - prior_increment(buf[:, -1, :], feature, points)
    return FeatureNorm.fit(step_inputs(buf, points).numpy(), inc.numpy())


def unroll_loss(head, norm: FeatureNorm, buffer: torch.Tensor, truth: torch.Tensor,
                beta: float = 0.0, step_decay: float = 1.0, plan: torch.Tensor | None = None,
                feature: FeatureConfig = FeatureConfig(), return_states: bool = False
                ) -> dict[str, torch.Tensor]:
    """Multi-step loss of one batch: ``buffer`` (B, K, 12), ``truth`` (B, U, 12), ``plan``
    (B, U, L, 7) for the plan model; ``feature`` says whether the kinematic prior is added.

    Returns:
        {"nll": weighted mean per-step NLL summed over members (the loss),
         "nll_step_k": per-step NLL averaged over members (detached), "mse": mean squared
         normalised error of the member means over all steps (detached)}, and with
         ``return_states`` "states": the members' mean states (M, B, U + 1, 12), the current
         state first (with gradients; for a loss on the predicted trajectory).
    """
    m = head.body.n_members
    buf = buffer.unsqueeze(0).expand(m, -1, -1, -1)
    terms: dict[str, torch.Tensor] = {}
    total, weights, sq = 0.0, 0.0, 0.0
    states = [buf[..., -1, :]]
    for k in range(truth.shape[1]):
        base = buf[..., -1, :]
        points = None if plan is None else plan[:, k].unsqueeze(0).expand(m, -1, -1, -1)
        x = (step_inputs(buf, points) - norm.feat_mean) / norm.feat_std
        mean, var = head(x)
        prior = prior_increment(base, feature, points)
        target = (local_increment(base, truth[:, k, :].unsqueeze(0)) - prior - norm.inc_mean
                  ) / norm.inc_std
        err2 = (mean - target) ** 2
        nll = 0.5 * (torch.log(var) + err2 / var)
        if beta > 0:
            nll = nll * var.detach() ** beta
        per_member = nll.mean(dim=(1, 2))  # (M,)
        w = step_decay ** k
        total = total + w * per_member.sum()
        weights += w
        sq = sq + err2.detach().mean()
        terms[f"nll_step_{k + 1}"] = per_member.detach().mean()
        nxt = compose(base, mean * norm.inc_std + norm.inc_mean + prior)
        buf = torch.cat([buf[..., 1:, :], nxt.unsqueeze(-2)], -2)
        states.append(nxt)
    terms["nll"] = total / weights
    terms["mse"] = sq / truth.shape[1]
    if return_states:
        terms["states"] = torch.stack(states, -2)
    return terms


#: A training loss: (head, batch of sequences) -> terms with the scalar "nll" to minimise.
LossFn = Callable[[torch.nn.Module, Sequences], dict[str, torch.Tensor]]


def forecaster_loss(norm: FeatureNorm, config: ForecasterTrainConfig) -> LossFn:
    """The forecaster's multi-step loss (``unroll_loss``) with the config's settings."""
    def loss(head, batch: Sequences) -> dict[str, torch.Tensor]:
        return unroll_loss(head, norm, batch.buffer, batch.truth, config.beta, config.step_decay,
                           batch.plan, config.feature)
    return loss


@torch.no_grad()
def evaluate_loss(head, norm: FeatureNorm, seq: Sequences, config: ForecasterTrainConfig,
                  loss: LossFn | None = None) -> dict[str, float]:
    """Mean loss terms over ``seq`` (no noise injection), batch by batch (``loss``: the
    forecaster's own unless given)."""
    loss = loss or forecaster_loss(norm, config)
    sums: dict[str, float] = {}
    n = len(seq)
    for start in range(0, n, 4 * config.batch_size):
        sl = slice(start, start + 4 * config.batch_size)
        terms = loss(head, seq.take(torch.arange(n)[sl]))
        w = seq.buffer[sl].shape[0] / n
        for k, v in terms.items():
            if v.dim() == 0:
                sums[k] = sums.get(k, 0.0) + float(v) * w
    sums["nll"] /= config.members  # per member, comparable across ensemble sizes
    return sums


def _subset(seq: Sequences, max_n: int, seed: int) -> Sequences:
    if len(seq) <= max_n:
        return seq
    idx = torch.from_numpy(np.sort(np.random.default_rng(seed).choice(len(seq), max_n, replace=False)))
    return seq.take(idx)


def training_sequences(train: pd.DataFrame, val: pd.DataFrame, config: ForecasterTrainConfig,
                       with_forces: bool = False) -> tuple[Sequences, Sequences]:
    """The training sequences and the (subsampled) validation sequences of a config."""
    feature = config.feature
    tr = build_sequences(train, feature, config.unroll, config.origins_stride_s, with_forces)
    va = _subset(build_sequences(val, feature, config.unroll, config.origins_stride_s, with_forces),
                 config.max_val_sequences, config.seed)
    return tr, va


def fit_head(head, tr: Sequences, va: Sequences, config: ForecasterTrainConfig, loss: LossFn,
             val_loss: LossFn, on_epoch: Callable[[dict], None] | None = None) -> dict:
    """Adam on ``loss`` over ``tr`` (sensor-scale noise on the input buffers when
    ``config.noise_injection``; the learning rate by ``config.lr_schedule``, stepped per
    batch), early stopping on ``val_loss`` over ``va``; loads the best epoch's weights into
    ``head``. Returns the training info (``train_forecaster``)."""
    opt = torch.optim.Adam(head.parameters(), lr=config.lr)
    n_batches_per_epoch = math.ceil(len(tr) / config.batch_size)
    sched = (torch.optim.lr_scheduler.CosineAnnealingLR(opt, T_max=config.epochs * n_batches_per_epoch)
             if config.lr_schedule is LrSchedule.cosine else None)
    gen = torch.Generator().manual_seed(config.seed)
    sigma = torch.from_numpy(config.noise.sigma()).float()
    history: list[dict] = []
    best, best_epoch, best_state, bad = math.inf, 0, None, 0
    t_start, n_seen, t_train = time.perf_counter(), 0, 0.0
    for epoch in range(1, config.epochs + 1):
        t0 = time.perf_counter()
        head.train()
        perm = torch.randperm(len(tr), generator=gen)
        run, n_batches = 0.0, 0
        for start in range(0, len(tr), config.batch_size):
            batch = tr.take(perm[start:start + config.batch_size])
            if config.noise_injection:
                batch = Sequences(batch.buffer + torch.randn(batch.buffer.shape, generator=gen)
                                  * sigma, batch.truth, batch.plan, batch.forces)
            terms = loss(head, batch)
            opt.zero_grad(set_to_none=True)
            terms["nll"].backward()
            opt.step()
            if sched is not None:
                sched.step()
            run += float(terms["nll"].detach()) / config.members
            n_batches += 1
        dt = time.perf_counter() - t0
        t_train += dt
        n_seen += len(tr)
        head.eval()
        val_terms = evaluate_loss(head, None, va, config, val_loss)
        row = {"epoch": epoch, "train_nll": run / max(n_batches, 1),
               **{f"val_{k}": v for k, v in val_terms.items()},
               "lr": opt.param_groups[0]["lr"], "epoch_s": dt}
        history.append(row)
        if on_epoch is not None:
            on_epoch(row)
        if val_terms["nll"] < best - 1e-6:
            best, best_epoch, bad = val_terms["nll"], epoch, 0
            best_state = {k: v.detach().clone() for k, v in head.state_dict().items()}
        else:
            bad += 1
            if bad >= config.patience:
                break
    if best_state is not None:
        head.load_state_dict(best_state)
    head.eval()
    return {"history": history, "best_epoch": best_epoch, "best_val_nll": best,
            "epochs_run": len(history), "n_train_sequences": len(tr),
            "n_val_sequences": len(va), "sequences_per_s": n_seen / max(t_train, 1e-9),
            "train_s": time.perf_counter() - t_start, "threads": torch.get_num_threads()}


#: Training info keys that are wall-clock values: the model file keeps none of them, so two
#: runs write the same bytes.
TIMING_INFO = ("history", "sequences_per_s", "train_s", "threads")


def train_forecaster(train: pd.DataFrame, val: pd.DataFrame, config: ForecasterTrainConfig,
                     on_epoch: Callable[[dict], None] | None = None) -> tuple[Forecaster, dict]:
    """Fit the forecaster; keep the epoch with the lowest validation NLL. ``on_epoch`` is
    called with each epoch's row as soon as it is done (live metric logging).

    Returns:
        (forecaster, info): info holds ``history`` (one row per epoch: train/val loss terms,
        seconds), ``best_epoch``, ``n_train_sequences``, ``n_val_sequences``,
        ``sequences_per_s`` (training throughput) and ``train_s``.
    """
    if config.threads:
        torch.set_num_threads(config.threads)
    feature = config.feature
    tr, va = training_sequences(train, val, config)
    norm = fit_norm(tr, feature)
    norm32 = norm.to(torch.float32)
    net = NetworkConfig(members=config.members, hidden=tuple(config.hidden),
                        activation=config.activation, seed=config.seed)
    torch.manual_seed(config.seed)
    head = build_head(feature, net)
    loss = forecaster_loss(norm32, config)
    info = fit_head(head, tr, va, config, loss, loss, on_epoch)
    summary = {k: v for k, v in info.items() if k not in TIMING_INFO}
    return Forecaster(feature, net, head, norm, {"training": summary}), info
