"""Training the direct forecaster (``models.direct``): Gaussian NLL of every horizon at once.

A training *sample* is one origin of one segment: the buffer of measured states ending at the
origin (as the multi-step forecaster's sequences: ``subsample``'s line-fitted states,
``history_step_s`` apart), the true states at each horizon after it (NaN where the segment
ends first: that horizon is left out of the loss) and, for a plan model, the flight plan at
``plan_lookahead_s`` after the origin (held at the segment's last sample beyond its end, as at
inference). Origins are every ``origins_stride_s`` once the history window exists. Samples are
stored in the origin's own frame (``training.forecaster``'s sequences are too).

The loss: per member, the Gaussian NLL of the normalised residual (the local increment to the
truth at each horizon, less the prior's position (``DirectConfig.prior``), standardised per horizon and
state), averaged over the valid horizons and states of the batch, summed over members. Adam,
the learning-rate schedule, sensor-scale noise on the input buffers and early stopping on the
validation NLL are the multi-step forecaster's (``training.forecaster.fit_head``), with the
same ``ForecasterTrainConfig`` (its ``unroll``, ``step_decay`` and ``beta`` are not used).
"""

from __future__ import annotations

import dataclasses
from collections.abc import Callable, Sequence

import numpy as np
import pandas as pd
import torch

from uam_pinn.data.schema import PLAN, STATES, TRUE_STATES
from uam_pinn.models.direct import (
    DirectConfig,
    DirectForecaster,
    DirectNorm,
    build_direct_head,
    direct_prior,
    prior_positions,
)
from uam_pinn.models.forecaster import (
    N_STATES,
    NetworkConfig,
    causal_fit,
    local_increment,
    step_inputs,
)
from uam_pinn.training.forecaster import (
    TIMING_INFO,
    ForecasterTrainConfig,
    Sequences,
    _plan_to_origin_frame,
    _subset,
    _to_origin_frame,
    fit_head,
)


def build_direct_samples(frame: pd.DataFrame, config: DirectConfig,
                         origins_stride_s: float) -> Sequences:
    """Samples of every segment of ``frame`` (columns ``segment_id``, ``t``, measured and true
    states, and ``ref_*`` for a plan model; rows at ``feature.dt_s``): ``buffer`` (S, K, 12),
    ``truth`` (S, H, 12) NaN where not valid, ``plan`` (S, 1, L, 7) or None; float32.

    Raises:
        ValueError: missing columns, or no segment long enough for one sample.
    """
    feature = config.feature
    plan_cols = list(PLAN) if feature.uses_plan else []
    missing = [c for c in ("segment_id", "t", *STATES, *TRUE_STATES, *plan_cols)
               if c not in frame.columns]
    if missing:
        raise ValueError(f"direct forecaster training data lack columns {missing}")
    stride, n_fit = feature.stride, feature.fit_samples
    origin_step = max(1, round(origins_stride_s / feature.dt_s))
    lag = stride * np.arange(feature.n_buffer - 1, -1, -1)
    ahead = np.array([round(h / feature.dt_s) for h in config.horizons_s])
    bufs, truths, plans = [], [], []
    for _, seg in frame.sort_values(["segment_id", "t"]).groupby("segment_id", sort=True):
        n = len(seg)
        fitted = causal_fit(seg[list(STATES)].to_numpy(np.float64), n_fit)
        true = seg[list(TRUE_STATES)].to_numpy(np.float64)
        origins = np.arange(lag[0] + n_fit - 1, n - ahead[0], origin_step)
        if origins.size == 0:
            continue
        raw_buf = fitted[origins[:, None] - lag - (n_fit - 1)]
        at = origins[:, None] + ahead[None, :]
        tr = np.where((at < n)[..., None], true[np.minimum(at, n - 1)], np.nan)
        b, t = _to_origin_frame(raw_buf, tr)
        bufs.append(b)
        truths.append(t)
        if plan_cols:
            ref = seg[plan_cols].to_numpy(np.float64)
            idx = np.minimum(origins[:, None, None] + feature.plan_offsets[None, None, :], n - 1)
            plans.append(_plan_to_origin_frame(raw_buf, ref[idx]))
    if not bufs:
        raise ValueError(f"no segment holds {feature.history_s:g} s of history plus "
                         f"{config.horizons_s[0]:g} s")
    return Sequences(torch.from_numpy(np.concatenate(bufs)).float(),
                     torch.from_numpy(np.concatenate(truths)).float(),
                     torch.from_numpy(np.concatenate(plans)).float() if plans else None)


def _increment(buffer: torch.Tensor, truth: torch.Tensor) -> torch.Tensor:
    """(B, H, 12) local increment from the latest buffered state to the truth (NaN where
    invalid)."""
    base = buffer[:, -1, :]
    return local_increment(base[:, None, :].expand(-1, truth.shape[1], -1), truth)


def _residual(buffer: torch.Tensor, truth: torch.Tensor, config: DirectConfig,
              points: torch.Tensor | None, plan_weight: torch.Tensor | None) -> torch.Tensor:
    """(B, H, 12) local increment to the truth less the prior's (NaN where invalid)."""
    return _increment(buffer, truth) - direct_prior(buffer[:, -1, :], config, points,
                                                    plan_weight)


def blend_weights(seq: Sequences, config: DirectConfig) -> np.ndarray:
    """(H,) the weight w_h of the plan in cv + w_h (plan - cv): at horizons from
    ``config.plan_from_s`` on 1 (the plan itself), below it the least-squares weight for the
    truth's position increment over the valid training samples and the three axes."""
    buf = seq.buffer.double()
    cv, plan = prior_positions(buf[:, -1, :], config, seq.plan[:, 0].double())
    d_t = (_increment(buf, seq.truth.double())[..., 0:3] - cv).numpy()
    d_p = (plan - cv).numpy()
    ok = np.isfinite(d_t)
    num = np.where(ok, d_t * d_p, 0.0).sum(axis=(0, 2))
    den = np.where(ok, d_p * d_p, 0.0).sum(axis=(0, 2))
    w = num / np.maximum(den, 1e-12)
    return np.where(np.asarray(config.horizons_s) >= config.plan_from_s - 1e-9, 1.0, w)


def fit_direct_norm(seq: Sequences, config: DirectConfig) -> DirectNorm:
    """Normalisation from the training samples (features; residuals per horizon and state;
    the ``blend`` prior's weights)."""
    buf = seq.buffer.double()
    points = None if seq.plan is None else seq.plan[:, 0].double()
    weight = blend_weights(seq, config) if config.prior == "blend" else None
    w = None if weight is None else torch.from_numpy(weight)
    return DirectNorm.fit(step_inputs(buf, points).numpy(),
                          _residual(buf, seq.truth.double(), config, points, w).numpy(), weight)


def direct_loss(norm: DirectNorm, config: DirectConfig
                ) -> Callable[[torch.nn.Module, Sequences], dict[str, torch.Tensor]]:
    """The loss of one batch: NLL per member over the valid (horizon, state) cells, summed
    over members (``nll``); the mean squared normalised error of the member means (``mse``)."""
    def loss(head, batch: Sequences) -> dict[str, torch.Tensor]:
        points = None if batch.plan is None else batch.plan[:, 0]
        x = (step_inputs(batch.buffer, points) - norm.feat_mean) / norm.feat_std
        mean, var = head(x)
        m, b = mean.shape[0], mean.shape[1]
        mean = mean.reshape(m, b, config.n_horizons, N_STATES)
        var = var.reshape(m, b, config.n_horizons, N_STATES)
        target = (_residual(batch.buffer, batch.truth, config, points, norm.plan_weight)
                  - norm.out_mean) / norm.out_std
        valid = torch.isfinite(target)
        target = torch.where(valid, target, torch.zeros_like(target))
        err2 = (mean - target) ** 2
        nll = 0.5 * (torch.log(var) + err2 / var)
        w = valid.to(nll.dtype)
        n_valid = w.sum().clamp_min(1.0)
        per_member = (nll * w).sum(dim=(1, 2, 3)) / n_valid
        return {"nll": per_member.sum(),
                "mse": ((err2 * w).sum() / (n_valid * m)).detach()}
    return loss


def train_direct(train: pd.DataFrame, val: pd.DataFrame, config: ForecasterTrainConfig,
                 horizons_s: Sequence[float] = DirectConfig().horizons_s, prior: str = "cv",
                 plan_from_s: float = float("inf"),
                 on_epoch: Callable[[dict], None] | None = None
                 ) -> tuple[DirectForecaster, dict]:
    """Fit a direct forecaster with ``config.feature``'s inputs at ``horizons_s``; keep the
    epoch with the lowest validation NLL. Returns (forecaster, info) as ``train_forecaster``."""
    if config.threads:
        torch.set_num_threads(config.threads)
    direct = DirectConfig(feature=config.feature, horizons_s=tuple(horizons_s), prior=prior,
                          plan_from_s=plan_from_s)
    tr = build_direct_samples(train, direct, config.origins_stride_s)
    va = _subset(build_direct_samples(val, direct, config.origins_stride_s),
                 config.max_val_sequences, config.seed)
    norm = fit_direct_norm(tr, direct)
    net = NetworkConfig(members=config.members, hidden=tuple(config.hidden),
                        activation=config.activation, seed=config.seed)
    torch.manual_seed(config.seed)
    head = build_direct_head(direct, net)
    loss = direct_loss(norm.to(torch.float32), direct)
    info = fit_head(head, tr, va, config, loss, loss, on_epoch)
    summary = {k: v for k, v in info.items() if k not in TIMING_INFO}
    model = DirectForecaster(direct, net, head, norm,
                             {"training": summary, "train_config": dataclasses.asdict(config)})
    return model, info
