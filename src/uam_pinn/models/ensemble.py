"""Vectorised MLP ensemble: M members with batched weights, one forward/backward for all.

Member i is initialised from its own generator seeded with ``seed + i`` (the same
distribution as ``torch.nn.Linear``'s default), so a member's weights depend only on its global
index, never on how members are grouped into shards. Adam is element-wise, so one optimiser
over the batched parameters is exactly M independent optimisers (the loss is a sum of
per-member losses, so gradients do not mix).
"""

from __future__ import annotations

import math
from typing import Sequence

import torch
from torch import nn
from torch.nn import functional as F

from uam_pinn.models.options import Activation

_ACTIVATIONS = {
    Activation.relu: torch.relu,
    Activation.tanh: torch.tanh,
    Activation.silu: F.silu,
    Activation.gelu: F.gelu,
}

#: Smallest variance the head can output (normalised units^2): keeps the NLL bounded.
MIN_VARIANCE = 1e-6


class BatchedMLP(nn.Module):
    """M independent MLPs evaluated together with batched matrix products.

    Input (M, B, d_in) or (B, d_in) (shared by all members), output (M, B, d_out).
    """

    def __init__(self, member_ids: Sequence[int], d_in: int, hidden: Sequence[int], d_out: int,
                 activation: Activation = Activation.relu, seed: int = 0,
                 dtype: torch.dtype = torch.float32) -> None:
        super().__init__()
        self.member_ids = tuple(int(i) for i in member_ids)
        self.sizes = (d_in, *hidden, d_out)
        self.activation = Activation(activation)
        self.seed = int(seed)
        m = len(self.member_ids)
        self.weights = nn.ParameterList()
        self.biases = nn.ParameterList()
        for fan_in, fan_out in zip(self.sizes[:-1], self.sizes[1:]):
            self.weights.append(nn.Parameter(torch.empty(m, fan_in, fan_out, dtype=dtype)))
            self.biases.append(nn.Parameter(torch.empty(m, 1, fan_out, dtype=dtype)))
        self.reset_parameters()

    @torch.no_grad()
    def reset_parameters(self) -> None:
        """nn.Linear's default init, member by member from generator(seed + member id)."""
        for k, member in enumerate(self.member_ids):
            gen = torch.Generator().manual_seed(self.seed + member)
            for w, b in zip(self.weights, self.biases):
                bound = 1.0 / math.sqrt(w.shape[1])
                w[k].copy_(torch.empty(w.shape[1:], dtype=torch.float64).uniform_(
                    -bound, bound, generator=gen).to(w.dtype))
                b[k].copy_(torch.empty(b.shape[1:], dtype=torch.float64).uniform_(
                    -bound, bound, generator=gen).to(b.dtype))

    @property
    def n_members(self) -> int:
        return len(self.member_ids)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        if x.dim() == 2:
            x = x.unsqueeze(0).expand(self.n_members, -1, -1)
        act = _ACTIVATIONS[self.activation]
        last = len(self.weights) - 1
        for i, (w, b) in enumerate(zip(self.weights, self.biases)):
            x = torch.baddbmm(b, x, w)
            if i < last:
                x = act(x)
        return x


def _activation_slope(kind: Activation, z: torch.Tensor, a: torch.Tensor) -> torch.Tensor:
    """d act / dz at pre-activation z (a = act(z) already computed)."""
    if kind is Activation.relu:
        return (z > 0).to(z.dtype)
    if kind is Activation.tanh:
        return 1.0 - a * a
    if kind is Activation.silu:
        sig = torch.sigmoid(z)
        return sig * (1.0 + z * (1.0 - sig))
    # exact GELU: Phi(z) + z phi(z)
    return 0.5 * (1.0 + torch.erf(z / math.sqrt(2.0))) + z * torch.exp(-0.5 * z * z) / math.sqrt(
        2.0 * math.pi)


def forward_with_tangent(mlp: "BatchedMLP", x: torch.Tensor, t: torch.Tensor
                         ) -> tuple[torch.Tensor, torch.Tensor]:
    """Forward pass and its Jacobian-vector product J(x) t, propagated layer by layer.

    This is forward-mode AD written out for the MLP: one extra batched matmul per layer. It
    gives the same values as ``torch.func.jvp`` (tested) at about a sixth of the cost on CPU,
    where the generic dual-tensor machinery dominates for small layers.
    """
    if x.dim() == 2:
        x = x.unsqueeze(0).expand(mlp.n_members, -1, -1)
    if t.dim() == 2:
        t = t.unsqueeze(0).expand(mlp.n_members, -1, -1)
    act = _ACTIVATIONS[mlp.activation]
    last = len(mlp.weights) - 1
    for i, (w, b) in enumerate(zip(mlp.weights, mlp.biases)):
        z = torch.baddbmm(b, x, w)
        tz = torch.bmm(t, w)
        if i < last:
            x = act(z)
            t = tz * _activation_slope(mlp.activation, z, x)
        else:
            x, t = z, tz
    return x, t


class MeanHead(nn.Module):
    """Mean-only output (the standard NN baseline): the variance is ``None``."""

    def __init__(self, body: BatchedMLP, d_state: int) -> None:
        super().__init__()
        self.body = body
        self.d_state = d_state

    def forward(self, x: torch.Tensor) -> tuple[torch.Tensor, None]:
        return self.body(x), None

    def forward_with_tangent(self, x: torch.Tensor, t: torch.Tensor
                             ) -> tuple[torch.Tensor, None, torch.Tensor]:
        out, tout = forward_with_tangent(self.body, x, t)
        return out, None, tout


class GaussianHead(nn.Module):
    """Splits the MLP output into a mean and a softplus variance (``MIN_VARIANCE`` floor)."""

    def __init__(self, body: BatchedMLP, d_state: int) -> None:
        super().__init__()
        self.body = body
        self.d_state = d_state

    def forward(self, x: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        out = self.body(x)
        mean, raw = out[..., : self.d_state], out[..., self.d_state:]
        return mean, F.softplus(raw) + MIN_VARIANCE

    def forward_with_tangent(self, x: torch.Tensor, t: torch.Tensor
                             ) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
        """(mean, variance, d mean along t): the tangent of the mean head only."""
        out, tout = forward_with_tangent(self.body, x, t)
        mean, raw = out[..., : self.d_state], out[..., self.d_state:]
        return mean, F.softplus(raw) + MIN_VARIANCE, tout[..., : self.d_state]
