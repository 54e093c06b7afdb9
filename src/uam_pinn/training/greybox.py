"""The forecaster's two physics variants: the grey-box model (forces from a network, the
equations of motion integrate them) and the physics loss on the forecaster's own trajectory.

**Grey-box** (``train_greybox``, model ``models.greybox.GreyBoxForecaster``): the network is
first *pretrained* to predict the recorded body forces and moments averaged over the next
learned step from the measured history (MSE in normalised units, ``pretrain_epochs``: "forces
initialised from simulation data"), then *fine-tuned end to end* on the forecaster's
multi-step NLL: each unrolled step integrates ``physics.eom`` under the predicted forces, and
the gradient of the trajectory error flows through the integrator into the force network.

**Physics loss** (``physics_loss``): the forecaster's multi-step NLL plus ``lam`` times the mean
squared residual of the equations of motion along its predicted mean trajectory, with the
recorded step-mean forces:

    r_k = (s_{k+1} - s_k) / h - EoM((s_k + s_{k+1}) / 2, F_k)      on u v w p q r,

divided by the training std of those derivatives of the truth (midpoint rule over the learned
step h). ``lam = 0`` is the forecaster itself, so the two differ only by the physics term.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np
import pandas as pd
import torch

from uam_pinn.models.forecaster import (
    Forecaster,
    NetworkConfig,
    build_head,
    compose,
    local_increment,
)
from uam_pinn.models.greybox import (
    ForceNorm,
    GreyBoxForecaster,
    build_greybox_head,
    head_forces,
    physics_increment,
)
from uam_pinn.physics.eom import RigidBody, state_derivative
from uam_pinn.training.forecaster import (
    TIMING_INFO,
    ForecasterTrainConfig,
    LossFn,
    Sequences,
    fit_head,
    fit_norm,
    forecaster_loss,
    training_sequences,
    unroll_loss,
)

#: The dynamic states the physics residual is taken on (u v w p q r).
DYNAMIC = slice(3, 9)


@dataclass(frozen=True, kw_only=True)
class GreyBoxConfig:
    """How the grey-box model integrates and is pretrained."""

    substeps: int = 4
    pretrain_epochs: int = 3
    pretrain_lr: float = 1e-3

    def __post_init__(self) -> None:
        if int(self.substeps) < 1 or int(self.pretrain_epochs) < 0 or not self.pretrain_lr > 0:
            raise ValueError("GreyBoxConfig: substeps >= 1, pretrain_epochs >= 0, pretrain_lr > 0")


def force_r2(predicted: np.ndarray, recorded: np.ndarray) -> dict[str, float]:
    """Coefficient of determination 1 - SSE / SST per force/moment component and their mean
    (arrays (..., 6))."""
    p = np.asarray(predicted, np.float64).reshape(-1, 6)
    y = np.asarray(recorded, np.float64).reshape(-1, 6)
    sst = ((y - y.mean(0)) ** 2).sum(0)
    r2 = 1.0 - ((p - y) ** 2).sum(0) / np.maximum(sst, 1e-30)
    out = {name: float(v) for name, v in zip(("X", "Y", "Z", "L", "M", "N"), r2)}
    out["mean"] = float(np.mean(r2))
    return out


def greybox_loss(norm, force_norm: ForceNorm, body: RigidBody, config: ForecasterTrainConfig,
                 greybox: GreyBoxConfig) -> LossFn:
    """The multi-step NLL with the mean step integrated from the predicted forces."""
    feature = config.feature

    def loss(head, batch: Sequences) -> dict[str, torch.Tensor]:
        m = head.body.n_members
        buf = batch.buffer.unsqueeze(0).expand(m, -1, -1, -1)
        total, weights, sq, terms = 0.0, 0.0, 0.0, {}
        for k in range(batch.truth.shape[1]):
            base = buf[..., -1, :]
            points = None if batch.plan is None else batch.plan[:, k].unsqueeze(0).expand(
                m, -1, -1, -1)
            fm, var = head_forces(head, feature, norm, force_norm, buf, points)
            inc = physics_increment(base, fm, body, feature.step_s, greybox.substeps)
            err2 = ((local_increment(base, batch.truth[:, k, :].unsqueeze(0)) - inc)
                    / norm.inc_std) ** 2
            nll = 0.5 * (torch.log(var) + err2 / var)
            per_member = nll.mean(dim=(1, 2))
            w = config.step_decay ** k
            total, weights = total + w * per_member.sum(), weights + w
            sq = sq + err2.detach().mean()
            terms[f"nll_step_{k + 1}"] = per_member.detach().mean()
            nxt = compose(base, inc)
            buf = torch.cat([buf[..., 1:, :], nxt.unsqueeze(-2)], -2)
        terms["nll"] = total / weights
        terms["mse"] = sq / batch.truth.shape[1]
        return terms
    return loss


def _pretrain(head, norm, force_norm: ForceNorm, tr: Sequences, config: ForecasterTrainConfig,
              greybox: GreyBoxConfig) -> list[float]:
    """MSE of the normalised step-0 forces from the measured buffers (teacher forcing)."""
    opt = torch.optim.Adam(head.parameters(), lr=greybox.pretrain_lr)
    gen = torch.Generator().manual_seed(config.seed + 1)
    target = (tr.forces[:, 0] - force_norm.mean) / force_norm.std
    losses = []
    for _ in range(greybox.pretrain_epochs):
        perm = torch.randperm(len(tr), generator=gen)
        run, n = 0.0, 0
        for start in range(0, len(tr), config.batch_size):
            idx = perm[start:start + config.batch_size]
            fm, _ = head_forces(head, config.feature, norm, force_norm, tr.buffer[idx])
            err = ((fm - force_norm.mean) / force_norm.std - target[idx]) ** 2
            loss = err.mean(dim=(1, 2)).sum()
            opt.zero_grad(set_to_none=True)
            loss.backward()
            opt.step()
            run, n = run + float(loss.detach()) / head.body.n_members, n + 1
        losses.append(run / max(n, 1))
    return losses


def _residual_scale(tr: Sequences, body: RigidBody) -> torch.Tensor:
    """Training std (6,) of the truth's u v w p q r derivatives under the recorded forces."""
    sd = state_derivative(tr.truth.double(), tr.forces.double(), body)[..., DYNAMIC]
    return sd.reshape(-1, 6).std(0).clamp_min(1e-9).float()


def physics_loss(norm, config: ForecasterTrainConfig, body: RigidBody, lam: float,
                 scale: torch.Tensor) -> LossFn:
    """The forecaster's NLL plus ``lam`` x the scaled EoM residual along its mean trajectory."""
    h = config.feature.step_s

    def loss(head, batch: Sequences) -> dict[str, torch.Tensor]:
        terms = unroll_loss(head, norm, batch.buffer, batch.truth, config.beta,
                            config.step_decay, batch.plan, config.feature, return_states=True)
        states = terms.pop("states")  # (M, B, U + 1, 12)
        s0, s1 = states[..., :-1, :], states[..., 1:, :]
        fd = (s1 - s0)[..., DYNAMIC] / h
        eom = state_derivative(0.5 * (s0 + s1), batch.forces.unsqueeze(0), body)[..., DYNAMIC]
        residual = (((fd - eom) / scale) ** 2).mean(dim=(1, 2, 3))  # (M,)
        terms["eom"] = residual.detach().mean()
        terms["nll"] = terms["nll"] + lam * residual.sum()
        return terms
    return loss


def train_physics_forecaster(train: pd.DataFrame, val: pd.DataFrame,
                             config: ForecasterTrainConfig, body: RigidBody, lam: float,
                             on_epoch: Callable[[dict], None] | None = None):
    """The forecaster trained with ``lam`` x the EoM residual (``physics_loss``); validation
    (early stopping) on the NLL alone, as the forecaster's. Returns (forecaster, info)."""
    if not lam >= 0:
        raise ValueError(f"lam = {lam!r}: must be >= 0")
    tr, va = training_sequences(train, val, config, with_forces=True)
    norm = fit_norm(tr, config.feature)
    norm32 = norm.to(torch.float32)
    net = _net(config)
    torch.manual_seed(config.seed)
    head = build_head(config.feature, net)
    info = fit_head(head, tr, va, config,
                    physics_loss(norm32, config, body, lam, _residual_scale(tr, body)),
                    forecaster_loss(norm32, config), on_epoch)
    summary = {k: v for k, v in info.items() if k not in TIMING_INFO}
    return Forecaster(config.feature, net, head, norm, {"training": summary, "lam": lam}), info


def _net(config: ForecasterTrainConfig) -> NetworkConfig:
    return NetworkConfig(members=config.members, hidden=tuple(config.hidden),
                         activation=config.activation, seed=config.seed)


def train_greybox(train: pd.DataFrame, val: pd.DataFrame, config: ForecasterTrainConfig,
                  body: RigidBody, greybox: GreyBoxConfig = GreyBoxConfig(),
                  on_epoch: Callable[[dict], None] | None = None):
    """Pretrain the force network on the recorded forces, fine-tune end to end on the
    multi-step NLL. ``config.feature`` must have no prior (the EoM are the mean step).

    Returns:
        (model, info): info as ``train_forecaster``'s plus ``pretrain_mse`` (per pretraining
        epoch) and ``force_r2_val_pretrained`` / ``force_r2_val`` (validation, step 0).
    """
    feature = dataclasses.replace(config.feature, kinematic_prior=False, plan_prior=False)
    config = dataclasses.replace(config, feature=feature)
    tr, va = training_sequences(train, val, config, with_forces=True)
    # features as the forecaster's; increments scaled by the truth's deviation from the
    # kinematic step (what the physics has to explain), not centred: the EoM give the mean
    norm = fit_norm(tr, dataclasses.replace(feature, kinematic_prior=True))
    norm = dataclasses.replace(norm, inc_mean=torch.zeros_like(norm.inc_mean))
    force_norm = ForceNorm.fit(tr.forces[:, 0].numpy())
    norm32, fn32 = norm.to(torch.float32), force_norm.to(torch.float32)
    net = _net(config)
    torch.manual_seed(config.seed)
    head = build_greybox_head(feature, net)
    pre = _pretrain(head, norm32, fn32, tr, config, greybox)

    def r2_val() -> dict[str, float]:
        with torch.no_grad():
            fm, _ = head_forces(head, feature, norm32, fn32, va.buffer)
        return force_r2(fm.mean(0).numpy(), va.forces[:, 0].numpy())

    r2_pre = r2_val()
    loss = greybox_loss(norm32, fn32, body, config, greybox)
    info = fit_head(head, tr, va, config, loss, loss, on_epoch)
    info.update(pretrain_mse=pre, force_r2_val_pretrained=r2_pre, force_r2_val=r2_val())
    summary = {k: v for k, v in info.items() if k not in TIMING_INFO}
    model = GreyBoxForecaster(feature, net, head, norm, force_norm, body, greybox.substeps,
                              {"training": summary})
    return model, info
