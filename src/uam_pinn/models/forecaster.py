"""The forecaster: own-frame history features, a learned 0.1 s step composed exactly, sampled
rollouts per ensemble member.

Frames and units: states in the project's order (``data.schema.STATES``), NED ft, body ft/s,
rad/s, rad (psi unwrapped). A *history* is measured states at 200 Hz, oldest first; the
forecaster keeps a *buffer* of ``FeatureConfig.n_buffer`` states spaced ``history_step_s``
apart, the last one the current state. With ``FeatureConfig.history_fit_s`` > 0 each buffered
state is not the raw sample but the value at its time of a least-squares straight line through
the measured samples of the ``history_fit_s`` before it (``causal_fit``: causal, unbiased for a
constant rate of change, the sensor noise cut to about sqrt(4 / n) of itself for n samples), so
the buffer holds estimates of the true state, as the rollout's predicted states are.

Features (``buffer_features``), per buffered sample k, relative to the latest sample L:
position R(-psi_L) (p_k - p_L) (horizontal rotation; z relative too), sin/cos(psi_k - psi_L),
sin/cos of phi_k and theta_k, and u v w p q r as they are. Nothing absolute in x, y or psi, so
a forecast is equivariant to shifts and heading rotations (up to float64 rounding).

With the flight plan (``FeatureConfig.plan_lookahead_s`` non-empty: the *plan model*), each
step also sees the plan (``data.schema.PLAN``: the reference position, NED velocity and heading
the controller tracks) at ``plan_lookahead_s`` after the step's start, relative to the step's
current state (``plan_features``): planned position minus the current one and planned NED
velocity, both rotated by -psi, and sin/cos of the planned minus the current heading. Still
nothing absolute, so the equivariance holds with the plan shifted and rotated alike.

The network (``models.ensemble``: M members, mean + softplus-variance head) predicts the
*local increment* over one step: R(-psi_L) (p' - p_L), then u v w p q r, phi theta and psi
differences (``local_increment``); with ``FeatureConfig.kinematic_prior`` only its residual over
``kinematic_step`` (the step the current body velocity and rates would give). ``compose`` is its exact inverse: the position increment is
rotated back with the exact rotation by the current psi and added. Inference runs in float64
(a float64 copy of the trained float32 weights), so a 5 km shift changes the forecast by
about 1e-10 ft rather than float32's 1e-3 ft. The frame algebra below is written once for numpy
arrays and torch tensors: training runs it in torch (with gradients), rollouts in numpy (a
quarter of torch's per-call cost on these small arrays), the network in torch either way.

Rollouts: per member a mean path (each step adds the member's mean increment) and, for the
aleatoric part, sampled paths (each step adds a draw from its predicted variance as well); each
step appends the new state to the buffer and drops the oldest. The point forecast is the mean
of the members' mean paths (``ForecastResult``).
Horizons that are not whole steps are rounded up and interpolated linearly between the two
neighbouring steps (step 0 is the buffer's latest state: the measured state at the origin, or
its line fit with ``history_fit_s``).
"""

from __future__ import annotations

import copy
import json
import math
from collections.abc import Sequence
from dataclasses import asdict, dataclass
from pathlib import Path

import numpy as np
import torch
from safetensors import SafetensorError, safe_open
from safetensors.torch import load_file

from uam_pinn.errors import UserError
from uam_pinn.io import write_json
from uam_pinn.models.ensemble import BatchedMLP, GaussianHead
from uam_pinn.models.kinematic import Forecast, forecast_from_states
from uam_pinn.models.options import Activation
from uam_pinn.models.store import (
    CONFIG,
    DIGEST_KEY,
    check_tensors,
    save_tensors,
    tensor_digest,
)
from uam_pinn.physics.backend import namespace
from uam_pinn.physics.frames import Array, body_to_ned, euler_rates

FORMAT = "forecaster-v1"
WEIGHTS = "forecaster.safetensors"
N_STATES = 12
#: Features per buffered sample: 3 position, 2 heading, 4 roll/pitch, 6 body velocity/rate.
PER_SAMPLE = 15
#: Flight-plan columns (``data.schema.PLAN`` order): ref_x ref_y ref_z (NED ft), ref_vn ref_ve
#: ref_vd (NED ft/s), ref_psi (rad).
N_PLAN = 7
#: Features per plan point: 3 relative position, 3 velocity, 2 heading.
PER_PLAN_POINT = 8
#: Origins rolled out together (bounds memory: paths x origins x buffer).
ORIGIN_CHUNK = 1024
#: Smallest normalisation std: a constant feature (the latest sample's zero offset) maps to 0.
MIN_STD = 1e-6


class ForecastInputError(UserError, ValueError):
    """A history, horizon list or buffer the forecaster cannot use (one line)."""


@dataclass(frozen=True, kw_only=True)
class FeatureConfig:
    """History window and learned step (seconds). ``step_s`` must equal ``history_step_s``:
    each predicted state is appended to the buffer at the buffer's own spacing."""

    history_s: float = 1.0
    history_step_s: float = 0.1
    step_s: float = 0.1
    dt_s: float = 0.005
    #: Seconds after each step's start at which the flight plan is fed (empty: no plan input).
    plan_lookahead_s: tuple[float, ...] = ()
    #: The network predicts the increment's residual over ``kinematic_step`` (the step the
    #: current body velocity and rates would give) instead of the whole increment.
    kinematic_prior: bool = False
    #: Plan models: the prior is instead the plan's own motion over the step (the aircraft
    #: moves as its plan does); needs 0 and ``step_s`` among ``plan_lookahead_s``.
    plan_prior: bool = False
    #: Seconds of 200 Hz samples a least-squares line through which gives each buffered state
    #: (``causal_fit``); 0: the raw samples.
    history_fit_s: float = 0.0

    def __post_init__(self) -> None:
        object.__setattr__(self, "plan_lookahead_s", tuple(self.plan_lookahead_s))
        for name in ("kinematic_prior", "plan_prior"):
            if not isinstance(getattr(self, name), bool):
                raise ValueError(f"FeatureConfig.{name} = {getattr(self, name)!r}: must be true "
                                 "or false")
        if self.plan_prior and not (any(abs(v) < 1e-12 for v in self.plan_lookahead_s) and any(
                abs(v - self.step_s) < 1e-9 for v in self.plan_lookahead_s)):
            raise ValueError(f"FeatureConfig.plan_prior needs 0 and step_s ({self.step_s:g} s) "
                             f"among plan_lookahead_s, got {list(self.plan_lookahead_s)}")
        for i, value in enumerate(self.plan_lookahead_s):
            if not (isinstance(value, (int, float)) and math.isfinite(value) and value >= 0
                    and (value == 0 or _whole(value, self.dt_s))):
                raise ValueError(f"FeatureConfig.plan_lookahead_s[{i}] = {value!r}: must be a "
                                 f"non-negative whole number of dt_s ({self.dt_s:g} s)")
        fit = self.history_fit_s
        if not (isinstance(fit, (int, float)) and not isinstance(fit, bool) and math.isfinite(fit)
                and fit >= 0 and (fit == 0 or _whole(fit, self.dt_s) and fit >= self.dt_s)):
            raise ValueError(f"FeatureConfig.history_fit_s = {fit!r}: must be 0 or a whole "
                             f"number of dt_s ({self.dt_s:g} s), at least one")
        for name in ("history_s", "history_step_s", "step_s", "dt_s"):
            value = getattr(self, name)
            if not (isinstance(value, (int, float)) and math.isfinite(value) and value > 0):
                raise ValueError(f"FeatureConfig.{name} = {value!r}: must be a positive number")
        if not _whole(self.history_step_s, self.dt_s):
            raise ValueError(f"FeatureConfig.history_step_s = {self.history_step_s!r}: must be a "
                             f"whole number of samples of dt_s ({self.dt_s:g} s)")
        if not _whole(self.history_s, self.history_step_s):
            raise ValueError(f"FeatureConfig.history_s = {self.history_s!r}: must be a whole "
                             f"number of history_step_s ({self.history_step_s:g} s)")
        if abs(self.step_s - self.history_step_s) > 1e-9:
            raise ValueError(f"FeatureConfig.step_s = {self.step_s!r}: must equal history_step_s "
                             f"({self.history_step_s:g} s), the buffer's spacing")

    @property
    def stride(self) -> int:
        """Samples at ``dt_s`` between buffered states (= samples per learned step)."""
        return round(self.history_step_s / self.dt_s)

    @property
    def n_buffer(self) -> int:
        """States in the buffer (the history window's ends included)."""
        return round(self.history_s / self.history_step_s) + 1

    @property
    def fit_samples(self) -> int:
        """Samples of the line fit behind each buffered state (1: the raw sample)."""
        return round(self.history_fit_s / self.dt_s) + 1 if self.history_fit_s > 0 else 1

    @property
    def n_samples(self) -> int:
        """Samples at ``dt_s`` a history must hold at least."""
        return (self.n_buffer - 1) * self.stride + self.fit_samples

    @property
    def uses_plan(self) -> bool:
        return bool(self.plan_lookahead_s)

    @property
    def plan_offsets(self) -> np.ndarray:
        """(L,) plan lookaheads in samples of ``dt_s``."""
        return np.array([round(v / self.dt_s) for v in self.plan_lookahead_s], dtype=np.int64)

    @property
    def n_features(self) -> int:
        return self.n_buffer * PER_SAMPLE + len(self.plan_lookahead_s) * PER_PLAN_POINT


def _whole(value: float, unit: float) -> bool:
    return abs(value / unit - round(value / unit)) < 1e-6 and round(value / unit) >= 1


# --------------------------------------------------------------------------- frame algebra
def _stack(xs: Sequence[Array], axis: int = -1) -> Array:
    """Stack along the last axis with the library of the first element (numpy or torch).
    Unlike ``physics.backend.stack`` no layout trick: these arrays are small and many-axis,
    where one plain stack is the cheapest (each frame-algebra call runs once per learned
    step of a rollout)."""
    if isinstance(xs[0], torch.Tensor):
        return torch.stack(list(xs), dim=axis)
    return np.stack(xs, axis=axis)


def _cat(parts: Sequence[Array]) -> Array:
    """Concatenate along the last axis (numpy or torch, see ``_stack``)."""
    if isinstance(parts[0], torch.Tensor):
        return torch.cat(list(parts), dim=-1)
    return np.concatenate(parts, axis=-1)


def buffer_features(buffer: Array) -> Array:
    """Own-frame features (..., K * 15) of buffers (..., K, 12), latest state last (numpy
    arrays or torch tensors, like every function of this section)."""
    xp = namespace(buffer)
    last = buffer[..., -1:, :]
    psi_l = last[..., 11]
    c, s = xp.cos(psi_l), xp.sin(psi_l)
    dx = buffer[..., 0] - last[..., 0]
    dy = buffer[..., 1] - last[..., 1]
    dz = buffer[..., 2] - last[..., 2]
    dpsi = buffer[..., 11] - psi_l
    phi, theta = buffer[..., 9], buffer[..., 10]
    per = _stack([c * dx + s * dy, -s * dx + c * dy, dz, xp.sin(dpsi), xp.cos(dpsi),
                 xp.sin(phi), xp.cos(phi), xp.sin(theta), xp.cos(theta)], -1)
    per = _cat([per, buffer[..., 3:9]])
    return per.reshape(*per.shape[:-2], -1)


def plan_features(state: Array, points: Array) -> Array:
    """Own-frame features (..., L * 8) of flight-plan points (..., L, 7) seen from states
    (..., 12): planned position minus the state's, rotated by -psi horizontally (z relative);
    planned NED velocity rotated by -psi (vd as it is); sin/cos of planned minus actual
    heading. Shift- and heading-invariant like ``buffer_features``."""
    xp = namespace(state)
    psi = state[..., 11:12]
    c, s = xp.cos(psi), xp.sin(psi)
    dx = points[..., 0] - state[..., 0:1]
    dy = points[..., 1] - state[..., 1:2]
    dz = points[..., 2] - state[..., 2:3]
    vn, ve = points[..., 3], points[..., 4]
    dpsi = points[..., 6] - psi
    per = _stack([c * dx + s * dy, -s * dx + c * dy, dz, c * vn + s * ve, -s * vn + c * ve,
                 points[..., 5], xp.sin(dpsi), xp.cos(dpsi)], -1)
    return per.reshape(*per.shape[:-2], -1)


def step_inputs(buffer: Array, points: Array | None) -> Array:
    """The network's raw input (..., F): buffer features, then the plan features of
    ``points`` (..., L, 7) seen from the buffer's latest state (None: no plan input)."""
    feats = buffer_features(buffer)
    if points is None:
        return feats
    return _cat([feats, plan_features(buffer[..., -1, :], points)])


def plan_points(plan: np.ndarray, config: FeatureConfig, n_steps: int) -> np.ndarray:
    """Plan points (..., n_steps, L, 7) fed at each learned step of a rollout from a 200 Hz
    plan (..., P, 7) whose sample 0 is at the origin: step k (0-based) starts at k * stride
    samples and sees the plan ``plan_offsets`` after that; beyond the plan's end the last
    sample is held (documented: a plan shorter than horizon + lookahead is extended flat)."""
    n_p = plan.shape[-2]
    idx = (config.stride * np.arange(n_steps)[:, None] + config.plan_offsets[None, :])
    return plan[..., np.minimum(idx, n_p - 1), :]


def kinematic_step(base: Array, dt_s: float) -> Array:
    """Local-frame increment (..., 12) over ``dt_s`` if the body velocity and rates of ``base``
    (..., 12) held (one Euler step of the kinematics, no forces): position = dt x the body
    velocity rotated into the heading-aligned level frame (``physics.frames.body_to_ned`` with
    psi = 0), phi theta psi = dt x ``physics.frames.euler_rates``; u v w p q r unchanged. Uses no
    absolute x, y or psi, so the forecaster stays equivariant."""
    xp = namespace(base)
    phi, theta = base[..., 9], base[..., 10]
    pos = body_to_ned(base[..., 3:6], phi, theta, xp.zeros_like(phi))
    rates = _stack(euler_rates(base[..., 6], base[..., 7], base[..., 8], phi, theta), -1)
    return _cat([pos * dt_s, xp.zeros_like(base[..., 3:9]), rates * dt_s])


def plan_step(base: Array, points: Array, config: FeatureConfig) -> Array:
    """Local-frame increment (..., 12) the plan makes over one step: the planned position at
    +step_s minus that at +0 (plan points (..., L, 7) of ``plan_features``), rotated by
    -psi(base) horizontally, and the planned heading change; the other states unchanged."""
    look = config.plan_lookahead_s
    i0 = next(i for i, v in enumerate(look) if abs(v) < 1e-12)
    i1 = next(i for i, v in enumerate(look) if abs(v - config.step_s) < 1e-9)
    d = points[..., i1, :] - points[..., i0, :]
    xp = namespace(base)
    psi = base[..., 11]
    c, s = xp.cos(psi), xp.sin(psi)
    zeros = xp.zeros_like(base[..., 3:11])
    return _cat([_stack([c * d[..., 0] + s * d[..., 1], -s * d[..., 0] + c * d[..., 1],
                          d[..., 2]], -1), zeros, d[..., 6:7]])


def prior_increment(base: Array, config: FeatureConfig,
                    points: Array | None = None) -> Array | float:
    """The part of the local increment the network does not learn: with ``config.plan_prior``
    the plan's motion over the step (``plan_step`` of ``points``), else with
    ``config.kinematic_prior`` ``kinematic_step`` over one learned step, else 0."""
    if config.plan_prior:
        return plan_step(base, points, config)
    return kinematic_step(base, config.step_s) if config.kinematic_prior else 0.0


def local_increment(base: Array, nxt: Array) -> Array:
    """Local-frame increment (..., 12) from states ``base`` to ``nxt`` (..., 12): position
    difference rotated by -psi(base) horizontally, plain differences for the rest."""
    xp = namespace(base)
    psi = base[..., 11]
    c, s = xp.cos(psi), xp.sin(psi)
    d = nxt - base
    return _cat([_stack([c * d[..., 0] + s * d[..., 1], -s * d[..., 0] + c * d[..., 1]], -1),
                   d[..., 2:]])


def compose(base: Array, inc: Array) -> Array:
    """The state after a local increment (exact inverse of ``local_increment``)."""
    xp = namespace(base)
    psi = base[..., 11]
    c, s = xp.cos(psi), xp.sin(psi)
    dxy = _stack([c * inc[..., 0] - s * inc[..., 1], s * inc[..., 0] + c * inc[..., 1]], -1)
    return _cat([base[..., :2] + dxy, base[..., 2:] + inc[..., 2:]])


def fit_weights(n: int) -> np.ndarray:
    """(n,) weights, oldest sample first, of the value at the newest of n equally spaced
    samples of the least-squares straight line through them (n = 1: [1]). They sum to 1 and
    reproduce any straight line exactly; white noise of std s comes out with std
    s sqrt(sum w^2) = s sqrt(2 (2n - 1) / (n (n + 1)))."""
    if n == 1:
        return np.ones(1)
    t = np.arange(n, dtype=np.float64) - (n - 1)  # sample times, newest at 0
    return 1.0 / n - (t.mean() * (t - t.mean())) / ((t - t.mean()) ** 2).sum()


def causal_fit(history: np.ndarray, n: int) -> np.ndarray:
    """(..., T - n + 1, 12): at each sample from the n-th on, the value there of the
    least-squares line through it and the n - 1 samples before (``fit_weights``) of a history
    (..., T, 12), along axis -2 (training's whole segments; ``subsample`` fits only the
    buffered samples)."""
    if n == 1:
        return history
    w = fit_weights(n)
    m = history.shape[-2] - n + 1
    out = w[0] * history[..., 0:m, :]
    for j in range(1, n):
        out = out + w[j] * history[..., j:j + m, :]
    return out


def subsample(history: np.ndarray | torch.Tensor, config: FeatureConfig):
    """The buffer (..., K, 12) of a 200 Hz history (..., T, 12): its last sample and every
    ``stride``-th before it, oldest first; with ``config.history_fit_s`` each one the line
    fit of ``causal_fit`` ending there."""
    n_t = history.shape[-2]
    if n_t < config.n_samples:
        raise ForecastInputError(f"history holds {n_t} samples; the forecaster needs at least "
                                 f"{config.n_samples} ({config.history_s:g} s at "
                                 f"{config.dt_s:g} s"
                                 + (f", plus {config.history_fit_s:g} s for its line fit)"
                                    if config.history_fit_s > 0 else ")"))
    idx = n_t - 1 - config.stride * np.arange(config.n_buffer - 1, -1, -1)
    n = config.fit_samples
    if n == 1:
        return history[..., idx, :]
    if isinstance(history, torch.Tensor):
        return torch.from_numpy(subsample(history.numpy(), config))
    windows = history[..., idx[:, None] - (n - 1) + np.arange(n)[None, :], :]  # (..., K, n, 12)
    return np.einsum("...knj,n->...kj", windows, fit_weights(n))


def features(history: np.ndarray, config: FeatureConfig = FeatureConfig()) -> np.ndarray:
    """Own-frame features (N, F) of measured histories (N, T, 12) at ``config.dt_s``."""
    hist = _check_history(history)[0]
    return buffer_features(torch.from_numpy(subsample(hist, config))).numpy()


# --------------------------------------------------------------------------- normalisation
@dataclass(frozen=True)
class FeatureNorm:
    """Training statistics: features (F,) and local increments (12,), physical units."""

    feat_mean: torch.Tensor
    feat_std: torch.Tensor
    inc_mean: torch.Tensor
    inc_std: torch.Tensor

    @classmethod
    def fit(cls, feats: np.ndarray, incs: np.ndarray) -> FeatureNorm:
        f, d = np.asarray(feats, np.float64), np.asarray(incs, np.float64)
        return cls(*(torch.from_numpy(a) for a in (
            f.mean(0), np.maximum(f.std(0), MIN_STD), d.mean(0), np.maximum(d.std(0), MIN_STD))))

    def to(self, dtype: torch.dtype) -> FeatureNorm:
        return FeatureNorm(*(getattr(self, k).to(dtype) for k in
                             ("feat_mean", "feat_std", "inc_mean", "inc_std")))

    def as_json(self) -> dict[str, list[float]]:
        return {k: getattr(self, k).double().tolist() for k in
                ("feat_mean", "feat_std", "inc_mean", "inc_std")}


@dataclass(frozen=True, kw_only=True)
class NetworkConfig:
    """The ensemble's architecture; member i is initialised from ``seed + i``."""

    members: int = 10
    hidden: tuple[int, ...] = (128, 128)
    activation: str = Activation.relu.value
    seed: int = 0


def build_head(feature: FeatureConfig, net: NetworkConfig) -> GaussianHead:
    body = BatchedMLP(range(net.members), feature.n_features, net.hidden, 2 * N_STATES,
                      Activation(net.activation), net.seed)
    return GaussianHead(body, N_STATES)


# --------------------------------------------------------------------------- results
@dataclass(frozen=True)
class StateForecast:
    """Full-state forecast of N origins at H horizons (physical units).

    Attributes:
        mean, var: (N, H, 12) the mean of the members' mean paths and the total variance
            (epistemic + aleatoric, see ``ForecastResult``).
        horizons_s: (H,) seconds after the origin.
    """

    mean: np.ndarray
    var: np.ndarray
    horizons_s: np.ndarray

    @property
    def forecast(self) -> Forecast:
        return forecast_from_states(self.mean, self.var)


@dataclass(frozen=True)
class ForecastResult:
    """``Forecaster.forecast``: each (N, H, 12), or (H, 12) for a (T, 12) history.

    Each member runs its *mean path* (its mean increment at every step, no draws) and S
    sampled paths (a draw from its predicted variance added at every step), in one batch.
    ``mean`` = the mean over members of their mean paths; ``epistemic_var`` = the variance over
    members of their mean paths; ``aleatoric_var`` = the mean over members and draws of the
    squared distance of a sampled path from its member's mean path; ``total_var`` = their sum
    (population variances). The point forecast is not the mean of the sampled paths: that
    carries the draws' sampling noise (about aleatoric / (M S)) and their drift through the
    nonlinear step, and on the validation split it was 25 % further from the truth at 5 s
    than the mean paths (docs/design.md, "The forecaster").
    """

    mean: np.ndarray
    epistemic_var: np.ndarray
    aleatoric_var: np.ndarray
    total_var: np.ndarray
    horizons_s: np.ndarray

    def as_forecast(self) -> Forecast:
        """The protocol's ``Forecast`` (needs the (N, H, 12) form)."""
        return forecast_from_states(self.mean, self.total_var, self.epistemic_var,
                                    self.aleatoric_var)


# --------------------------------------------------------------------------- the forecaster
class Forecaster:
    """A trained forecaster: feature config, ensemble head and normalisation (immutable once
    built; inference uses a float64 copy of the weights made on first use)."""

    def __init__(self, feature: FeatureConfig, net: NetworkConfig, head: GaussianHead,
                 norm: FeatureNorm, info: dict | None = None) -> None:
        self.feature, self.net, self.head, self.norm = feature, net, head, norm
        self.info = dict(info or {})
        self._head64: GaussianHead | None = None
        self._norm64 = norm.to(torch.float64)
        self._norm_np = tuple(getattr(norm, k).double().numpy() for k in
                              ("feat_mean", "feat_std", "inc_mean", "inc_std"))

    @property
    def n_members(self) -> int:
        return self.net.members

    def _inference_head(self) -> GaussianHead:
        if self._head64 is None:
            self._head64 = copy.deepcopy(self.head).double().eval()
        return self._head64

    @property
    def uses_plan(self) -> bool:
        return self.feature.uses_plan

    @torch.no_grad()
    def increment(self, buffer: np.ndarray | torch.Tensor, points=None
                  ) -> tuple[torch.Tensor, torch.Tensor]:
        """Per-member local increments of buffers (M, N, K, 12) or (N, K, 12), float64, with
        the plan ``points`` ((M, N, L, 7) or (N, L, 7)) of a plan model: (mean, var), each
        (M, N, 12), physical units."""
        buffer, points = self._inputs64(buffer, points)
        mean, var = self._increment64(buffer, points)
        return torch.from_numpy(mean), torch.from_numpy(var)

    def _inputs64(self, buffer, points) -> tuple[np.ndarray, np.ndarray | None]:
        """float64 numpy buffer and plan points, the points broadcast over the members of a
        per-member buffer (M, N, K, 12); one-line errors for points of the wrong kind."""
        buffer = _numpy64(buffer)
        if points is not None:
            points = _numpy64(points)
            if buffer.ndim == 4 and points.ndim == 3:
                points = np.broadcast_to(points[None], (buffer.shape[0], *points.shape))
        self._check_points(points)
        return buffer, points

    def _increment64(self, buffer: np.ndarray, points: np.ndarray | None
                     ) -> tuple[np.ndarray, np.ndarray]:
        """``increment`` without checks: float64 numpy in and out; the frame algebra in numpy
        (a few microseconds an operation on these small arrays, a quarter of torch's), the
        network in torch on the same memory."""
        feat_mean, feat_std, inc_mean, inc_std = self._norm_np
        x = (step_inputs(buffer, points) - feat_mean) / feat_std
        with torch.no_grad():
            mean, var = self._inference_head()(torch.from_numpy(np.ascontiguousarray(x)))
        prior = prior_increment(buffer[..., -1, :], self.feature, points)
        return mean.numpy() * inc_std + inc_mean + prior, var.numpy() * inc_std ** 2

    def _check_points(self, points) -> None:
        n_l = len(self.feature.plan_lookahead_s)
        if points is None and n_l:
            raise ForecastInputError("flight_plan: this forecaster was trained with the flight "
                                     "plan; pass the plan (ref_x ... ref_psi) of the forecast "
                                     "window")
        if points is not None and not n_l:
            raise ForecastInputError("flight_plan: this forecaster was trained without the "
                                     "flight plan; pass flight_plan=None")
        if points is not None and tuple(points.shape[-2:]) != (n_l, N_PLAN):
            raise ForecastInputError(f"plan points must be (..., {n_l}, {N_PLAN}), got "
                                     f"{tuple(points.shape)}")

    @torch.no_grad()
    def step(self, buffer: np.ndarray | torch.Tensor, noise=None, points=None) -> torch.Tensor:
        """Next states (M, N, 12) of buffers (M, N, K, 12) or (N, K, 12): each member's mean
        increment plus ``noise`` (standard normal, (M, N, 12)) scaled by its predicted sigma;
        ``points``: the plan points of this step (plan models only)."""
        if tuple(buffer.shape[-2:]) != (self.feature.n_buffer, N_STATES):
            raise ForecastInputError(f"buffer must be (..., {self.feature.n_buffer}, 12), got "
                                     f"{tuple(buffer.shape)}")
        buffer, points = self._inputs64(buffer, points)
        return torch.from_numpy(self._step64(
            buffer, None if noise is None else _numpy64(noise), points))

    def _step64(self, buffer: np.ndarray, noise: np.ndarray | None,
                points: np.ndarray | None) -> np.ndarray:
        """``step`` without checks, float64 numpy in and out (the rollouts' inner loop)."""
        mean, var = self._increment64(buffer, points)
        if noise is not None:
            mean = mean + noise * np.sqrt(var)
        if buffer.ndim == 3:
            buffer = np.broadcast_to(buffer[None], (self.n_members, *buffer.shape))
        return compose(buffer[..., -1, :], mean)

    def _paths(self, history: np.ndarray, horizons_s: np.ndarray, rng: np.random.Generator | None,
               samples_per_member: int, plan: np.ndarray | None = None,
               centre: bool = False) -> np.ndarray:
        """Sample paths (P, N, H, 12), P = members x R, member-major; ``rng`` None: mean
        increments only (R = 1, one deterministic path per member); else R =
        ``samples_per_member`` sampled paths per member, and with ``centre`` one more, first
        (R = 1 + samples_per_member): the member's mean path, run in the same batch with
        zero draws. ``plan`` (N, P, 7) at 200 Hz from the origin (plan models)."""
        steps = horizons_s / self.feature.step_s
        n_steps = int(np.ceil(steps.max() - 1e-9))
        lo = np.clip(np.floor(steps + 1e-9).astype(int), 0, n_steps)
        hi = np.clip(np.ceil(steps - 1e-9).astype(int), 0, n_steps)
        frac = (steps - lo)[:, None]
        keep = sorted(set(lo.tolist()) | set(hi.tolist()))  # only these steps are stored
        where = {k: i for i, k in enumerate(keep)}
        reps = samples_per_member + int(centre) if rng is not None else 1
        m = self.n_members
        out = []
        for start in range(0, history.shape[0], ORIGIN_CHUNK):
            buffer = subsample(history[start:start + ORIGIN_CHUNK], self.feature)
            n = buffer.shape[0]
            buf = np.broadcast_to(buffer[None], (m * reps, *buffer.shape)).reshape(
                m, reps * n, -1, N_STATES)
            pts = None
            if plan is not None:  # (n, n_steps, L, 7) -> (reps * n, n_steps, L, 7), path-major
                pts = np.tile(plan_points(plan[start:start + ORIGIN_CHUNK], self.feature,
                                          n_steps), (reps, 1, 1, 1))
            kept = [buf[..., -1, :]] if 0 in where else []
            for k in range(1, n_steps + 1):
                noise = None if rng is None else rng.standard_normal((m, reps * n, N_STATES))
                if noise is not None and centre:
                    noise[:, :n] = 0.0  # rep 0 of each member: its mean path
                step_pts = None if pts is None else np.broadcast_to(
                    pts[None, :, k - 1], (m, *pts[:, k - 1].shape))
                nxt = self._step64(buf, noise, step_pts)
                buf = np.concatenate([buf[..., 1:, :], nxt[..., None, :]], -2)
                if k in where:
                    kept.append(nxt)
            traj = np.stack(kept, -2).reshape(m * reps, n, len(keep), N_STATES)
            li, hi_ = [where[k] for k in lo], [where[k] for k in hi]
            out.append(traj[:, :, li] * (1.0 - frac) + traj[:, :, hi_] * frac)
        return np.concatenate(out, axis=1)

    def _moments(self, hist: np.ndarray, hz: np.ndarray, rng: np.random.Generator | None,
                 samples_per_member: int, plan: np.ndarray | None
                 ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(mean, epistemic, aleatoric) (N, H, 12) over the members' mean paths and their
        sampled paths (``rng`` None: no draws, aleatoric 0); see ``ForecastResult``."""
        m = self.n_members
        if rng is None:
            centre = self._paths(hist, hz, None, 1, plan)
            return centre.mean(0), centre.var(0), np.zeros_like(centre[0])
        paths = self._paths(hist, hz, rng, samples_per_member, plan, centre=True)
        paths = paths.reshape(m, 1 + samples_per_member, *paths.shape[1:])
        centre, draws = paths[:, 0], paths[:, 1:]
        ale = ((draws - centre[:, None]) ** 2).mean(axis=(0, 1))
        return centre.mean(0), centre.var(0), ale

    def rollout(self, history: np.ndarray, horizons_s: Sequence[float],
                rng: np.random.Generator | None = None, sample_aleatoric: bool = True,
                samples_per_member: int = 1, flight_plan: np.ndarray | None = None
                ) -> StateForecast:
        """Forecast (N, H, 12) from measured histories (N, T, 12) at 200 Hz: the mean of the
        members' mean paths, and the variance of ``ForecastResult`` (epistemic + aleatoric,
        the aleatoric part from ``samples_per_member`` sampled paths per member; without
        ``sample_aleatoric`` the epistemic part alone; ``rng`` None with ``sample_aleatoric``
        means ``default_rng(0)``). ``.forecast`` is the protocol's ``Forecast``.
        ``flight_plan``: see ``forecast``."""
        hist, _ = _check_history(history)
        hz = _check_horizons(horizons_s)
        plan = self._check_plan(flight_plan, hist.shape[0], False)
        if not (isinstance(samples_per_member, int) and samples_per_member >= 1):
            raise ForecastInputError(f"samples_per_member = {samples_per_member!r}: must be an "
                                     "integer >= 1")
        if sample_aleatoric and rng is None:
            rng = np.random.default_rng(0)
        mean, epi, ale = self._moments(hist, hz, rng if sample_aleatoric else None,
                                       samples_per_member, plan)
        return StateForecast(mean, epi + ale, hz)

    def forecast(self, history: np.ndarray, horizons_s: Sequence[float], flight_plan=None, *,
                 seed: int = 0, samples_per_member: int = 4) -> ForecastResult:
        """Mean and variances at each horizon of measured histories (N, T, 12) or (T, 12) at
        200 Hz, oldest first, physical units (see ``ForecastResult``). Seeded: the same call
        gives the same answer.

        ``flight_plan`` (plan models only, else None): the plan of the forecast window,
        (N, P, 7) or (P, 7) (a (T, 12) history takes (P, 7)), columns ref_x ref_y ref_z (NED
        ft) ref_vn ref_ve ref_vd (NED ft/s) ref_psi (rad), at the history's 200 Hz, sample 0 at
        the origin (the history's last sample). Past its end the last sample is held."""
        hist, single = _check_history(history)
        hz = _check_horizons(horizons_s)
        plan = self._check_plan(flight_plan, hist.shape[0], single)
        if not (isinstance(samples_per_member, int) and samples_per_member >= 1):
            raise ForecastInputError(f"samples_per_member = {samples_per_member!r}: must be an "
                                     "integer >= 1 (the aleatoric part is the spread of a "
                                     "member's sampled paths around its mean path)")
        mean, epi, ale = self._moments(hist, hz, np.random.default_rng(seed), samples_per_member,
                                       plan)
        out = [mean, epi, ale, epi + ale]
        if single:
            out = [a[0] for a in out]
        return ForecastResult(*out, horizons_s=hz)

    def _check_plan(self, flight_plan, n: int, single: bool) -> np.ndarray | None:
        """(N, P, 7) float64 of a plan model's flight plan, or None (one-line errors)."""
        if flight_plan is None:
            self._check_points(None)
            return None
        if not self.uses_plan:
            self._check_points(torch.zeros(0))
        try:
            plan = np.asarray(flight_plan, dtype=np.float64)
        except (TypeError, ValueError):
            raise ForecastInputError("flight_plan must be a numeric array (N, P, 7) or (P, 7)") from None
        want = 2 if single else 3
        if plan.ndim != want or plan.shape[-1] != N_PLAN or plan.shape[-2] < 1 or (
                not single and plan.shape[0] != n):
            shape = f"(P, {N_PLAN})" if single else f"({n}, P, {N_PLAN})"
            raise ForecastInputError(f"flight_plan must be {shape} (ref_x ... ref_psi, one "
                                     f"plan per history), got {plan.shape}")
        if not np.isfinite(plan).all():
            raise ForecastInputError(f"flight_plan holds {int((~np.isfinite(plan)).sum())} "
                                     "NaN/inf value(s); every plan value must be finite")
        return plan[None] if single else plan


def _numpy64(x) -> np.ndarray:
    """A float64 numpy array of a numpy array or (CPU) torch tensor."""
    if isinstance(x, torch.Tensor):
        return x.detach().to(torch.float64).numpy()
    return np.asarray(x, dtype=np.float64)


def _check_history(history) -> tuple[np.ndarray, bool]:
    """(N, T, 12) float64 of a (N, T, 12) or (T, 12) history, and whether it was (T, 12)."""
    try:
        arr = np.asarray(history, dtype=np.float64)
    except (TypeError, ValueError):
        raise ForecastInputError("history must be a numeric array (N, T, 12) or (T, 12)") from None
    if arr.ndim not in (2, 3) or arr.shape[-1] != N_STATES:
        raise ForecastInputError(f"history must be (N, T, 12) or (T, 12), got {arr.shape}")
    if arr.size == 0:
        raise ForecastInputError(f"history is empty (shape {arr.shape})")
    if not np.isfinite(arr).all():
        raise ForecastInputError(f"history holds {int((~np.isfinite(arr)).sum())} NaN/inf "
                                 "value(s); every state must be finite")
    return (arr[None] if arr.ndim == 2 else arr), arr.ndim == 2


def _check_horizons(horizons_s) -> np.ndarray:
    try:
        hz = np.asarray(horizons_s, dtype=np.float64)
    except (TypeError, ValueError):
        raise ForecastInputError(f"horizons_s must be positive seconds, got {horizons_s!r}") from None
    if hz.ndim != 1 or hz.size == 0 or not np.isfinite(hz).all() or (hz <= 0).any():
        raise ForecastInputError(f"horizons_s must be a non-empty list of positive seconds, got "
                                 f"{np.array2string(hz, threshold=8)}")
    return hz


# --------------------------------------------------------------------------- files
def save_forecaster(directory: str | Path, forecaster: Forecaster) -> Path:
    """Write ``forecaster.safetensors`` (weights, tensor digest in its metadata) and
    ``config.json`` (format ``forecaster-v1``, configs, normalisation, training info)."""
    directory = Path(directory)
    tensors = {k: v.detach().cpu().contiguous()
               for k, v in forecaster.head.body.state_dict().items()}
    save_tensors(directory / WEIGHTS, tensors, {DIGEST_KEY: tensor_digest(tensors)})
    write_json(directory / CONFIG, {
        "format": FORMAT,
        "feature": asdict(forecaster.feature),
        "network": {**asdict(forecaster.net), "hidden": list(forecaster.net.hidden)},
        "member_seeds": [forecaster.net.seed + i for i in range(forecaster.net.members)],
        "normalisation": forecaster.norm.as_json(),
        "info": forecaster.info,
    })
    return directory


def load_forecaster(path: str | Path) -> Forecaster:
    """Rebuild a forecaster from its folder (no pickle).

    Raises:
        ValueError: missing or corrupt files, another model format, or tensors that do not
            match the config (one line naming the file).
    """
    directory = Path(path)
    cfg_path = directory / CONFIG
    try:
        config = json.loads(cfg_path.read_text(encoding="utf-8"))
    except FileNotFoundError:
        raise ValueError(f"{cfg_path}: forecaster config not found") from None
    except (UnicodeDecodeError, json.JSONDecodeError):
        raise ValueError(f"{cfg_path}: not valid JSON") from None
    if not isinstance(config, dict) or config.get("format") != FORMAT:
        fmt = config.get("format") if isinstance(config, dict) else None
        raise ValueError(f"{cfg_path}: format {fmt!r}, expected {FORMAT!r}")
    try:
        feature = FeatureConfig(**config["feature"])  # plan_lookahead_s: () if absent
        net = NetworkConfig(**{**config["network"], "hidden": tuple(config["network"]["hidden"])})
        stats = config["normalisation"]
        norm = FeatureNorm(*(torch.tensor(stats[k], dtype=torch.float64) for k in
                             ("feat_mean", "feat_std", "inc_mean", "inc_std")))
        if norm.feat_mean.shape != (feature.n_features,) or norm.inc_mean.shape != (N_STATES,):
            raise ValueError("normalisation statistics do not match the feature config")
        head = build_head(feature, net)
    except KeyError as err:
        raise ValueError(f"{cfg_path}: missing key {err}; not a complete {FORMAT!r} config") from None
    except (TypeError, ValueError, RuntimeError) as err:
        msg = (str(err).splitlines() or [type(err).__name__])[0][:160]
        raise ValueError(f"{cfg_path}: invalid forecaster config ({msg})") from None
    wpath = directory / WEIGHTS
    try:
        tensors = load_file(str(wpath))
        with safe_open(str(wpath), framework="pt") as handle:
            meta = handle.metadata() or {}
    except (FileNotFoundError, SafetensorError, OSError) as err:
        raise ValueError(f"{wpath}: cannot read weights ({err})") from None
    expected = head.body.state_dict()
    if set(tensors) != set(expected) or any(
            tuple(tensors[k].shape) != tuple(v.shape) for k, v in expected.items()):
        raise ValueError(f"{wpath}: tensors do not match the config's architecture "
                         f"({net.members} members, hidden {list(net.hidden)})")
    check_tensors(wpath, tensors, meta.get(DIGEST_KEY))
    head.body.load_state_dict(tensors)
    head.eval()
    return Forecaster(feature, net, head, norm, config.get("info"))
