"""The direct forecaster: one network call per forecast, every horizon at once.

The multi-step forecaster (``models.forecaster``) chains a learned 0.1 s step 150 times to
reach 15 s, so one forecast costs 150 sequential network calls. The direct forecaster reads
the same own-frame history buffer (``buffer_features`` of ``subsample``: positions relative
to the latest one rotated by -psi, heading differences and angles as sin/cos, body velocities
and rates) and, for a plan model, the flight plan at ``plan_lookahead_s`` after the origin
(``plan_features``), and predicts for each trained horizon h the local-frame increment
(``local_increment``) from the latest buffered state to the state h seconds on, as a Gaussian
per state, in one call of an M-member ensemble (``BatchedMLP``). The position part of the
increment is learned as the residual over a prior (``DirectConfig.prior``): constant velocity
(the latest state's body velocity rotated into its heading-aligned level frame, times h) or,
for a plan model, the planned position at h; the other states are learned whole.
The state at h is the exact ``compose`` of the increment: shifting a history by any distance
and rotating it by any heading moves the forecast by the same shift and rotation.

Moments (``ForecastResult``): ``mean`` = mean over members of their composed mean states;
``epistemic_var`` = their variance over members; ``aleatoric_var`` = the mean over members of
each member's predicted variance, its horizontal position block rotated from the local frame to
NED (the local axes' variances are taken as uncorrelated). No sampling and no recursion: the
forecast is deterministic, and it cannot leave the network's output range.

Horizons: only those it was trained on (``horizons_s`` of the config); others give a one-line
error.
"""

from __future__ import annotations

import copy
import json
from collections.abc import Sequence
from dataclasses import asdict, dataclass, field
from pathlib import Path

import numpy as np
import torch
from safetensors import SafetensorError, safe_open
from safetensors.torch import load_file

from uam_pinn.io import write_json
from uam_pinn.models.ensemble import BatchedMLP, GaussianHead
from uam_pinn.models.forecaster import (
    N_PLAN,
    N_STATES,
    FeatureConfig,
    ForecastInputError,
    ForecastResult,
    NetworkConfig,
    StateForecast,
    _check_history,
    _check_horizons,
    _numpy64,
    compose,
    kinematic_step,
    step_inputs,
    subsample,
)
from uam_pinn.models.options import Activation, DirectPrior
from uam_pinn.models.store import (
    CONFIG,
    DIGEST_KEY,
    check_tensors,
    save_tensors,
    tensor_digest,
)
from uam_pinn.physics.backend import namespace
from uam_pinn.physics.frames import Array

#: Smallest normalisation std (a constant feature maps to 0).
MIN_STD = 1e-6
FORMAT = "direct-forecaster-v1"
WEIGHTS = "direct.safetensors"
#: The position priors (``DirectConfig.prior``; one Enum, ``models.options.DirectPrior``).
PRIORS = tuple(p.value for p in DirectPrior)


@dataclass(frozen=True, kw_only=True)
class DirectConfig:
    """What the direct forecaster sees and predicts.

    ``feature``: the history buffer (``history_s``, ``history_step_s``, ``history_fit_s``;
    ``step_s`` is unused but must equal ``history_step_s``) and, for a plan model, the seconds
    after the origin at which the plan is fed (``plan_lookahead_s``). ``horizons_s``: the
    horizons predicted, seconds after the origin, ascending.
    """

    feature: FeatureConfig = field(default_factory=FeatureConfig)
    horizons_s: tuple[float, ...] = (0.5, 1.0, 2.0, 5.0, 10.0, 15.0)
    #: What the position part is learned as the residual over: ``cv`` (constant velocity),
    #: ``plan`` (the planned position at each horizon) or ``blend`` (per horizon h,
    #: cv + w_h (plan - cv): w_h = 1 from ``plan_from_s`` on, below it the least-squares
    #: weight on the training samples, ``training.direct.blend_weights``, kept in
    #: ``DirectNorm.plan_weight``); ``plan`` and ``blend`` need every horizon among
    #: ``feature.plan_lookahead_s``.
    prior: str = "cv"
    #: ``blend``: the horizon (s) from which the prior is the plan itself (inf: none).
    plan_from_s: float = float("inf")

    def __post_init__(self) -> None:
        hz = tuple(float(h) for h in self.horizons_s)
        if not hz or any(not np.isfinite(h) or h <= 0 for h in hz) or list(hz) != sorted(set(hz)):
            raise ValueError(f"DirectConfig.horizons_s = {list(self.horizons_s)!r}: must be "
                             "positive seconds, ascending, each once")
        object.__setattr__(self, "horizons_s", hz)
        if self.prior not in PRIORS:
            raise ValueError(f"DirectConfig.prior = {self.prior!r}: allowed {', '.join(PRIORS)}")
        if self.prior != "cv":
            look = self.feature.plan_lookahead_s
            gone = [h for h in hz if not any(abs(v - h) < 1e-9 for v in look)]
            if gone:
                raise ValueError(f"DirectConfig.prior = {self.prior!r} needs every horizon among "
                                 f"feature.plan_lookahead_s; missing {gone}")

    def plan_index(self) -> list[int]:
        """Index in ``feature.plan_lookahead_s`` of each horizon (plan prior)."""
        look = self.feature.plan_lookahead_s
        return [next(i for i, v in enumerate(look) if abs(v - h) < 1e-9)
                for h in self.horizons_s]

    @property
    def n_horizons(self) -> int:
        return len(self.horizons_s)


def _rotated(d: Array, psi: Array) -> Array:
    """(..., H, 3) NED offsets rotated by -psi (..., 1) horizontally."""
    xp = namespace(d)
    c, s = xp.cos(psi), xp.sin(psi)
    rot = [c * d[..., 0] + s * d[..., 1], -s * d[..., 0] + c * d[..., 1], d[..., 2]]
    return torch.stack(rot, -1) if isinstance(d, torch.Tensor) else np.stack(rot, -1)


def prior_positions(base: Array, config: DirectConfig, points: Array | None = None
                    ) -> tuple[Array, Array | None]:
    """Local-frame position increments (..., H, 3) of constant velocity
    (``kinematic_step``'s position part) and, with plan points (..., L, 7), of the plan (the
    planned position at each horizon minus the state's, rotated by -psi; else None)."""
    parts = [kinematic_step(base, float(h))[..., 0:3] for h in config.horizons_s]
    cv = torch.stack(parts, -2) if isinstance(base, torch.Tensor) else np.stack(parts, -2)
    if points is None or config.prior == "cv":
        return cv, None
    d = points[..., config.plan_index(), 0:3] - base[..., None, 0:3]
    return cv, _rotated(d, base[..., 11:12])


def direct_prior(base: Array, config: DirectConfig, points: Array | None = None,
                 plan_weight: Array | None = None) -> Array:
    """(..., H, 12): the part of each horizon's local increment the network does not learn,
    by ``config.prior`` (``blend``: ``plan_weight`` (H,) the weight of the plan); zero for
    the states other than the position."""
    cv, plan = prior_positions(base, config, points)
    if config.prior == "plan":
        pos = plan
    elif config.prior == "blend":
        w = plan_weight[:, None]
        pos = cv + w * (plan - cv)
    else:
        pos = cv
    if isinstance(base, torch.Tensor):
        return torch.cat([pos, torch.zeros((*pos.shape[:-1], N_STATES - 3), dtype=pos.dtype)],
                         -1)
    return np.concatenate([pos, np.zeros((*pos.shape[:-1], N_STATES - 3))], -1)


@dataclass(frozen=True)
class DirectNorm:
    """Training statistics, physical units: features (F,), and the increments less the prior
    (H, 12); ``plan_weight`` (H,) the ``blend`` prior's weight of the plan (else None)."""

    feat_mean: torch.Tensor
    feat_std: torch.Tensor
    out_mean: torch.Tensor
    out_std: torch.Tensor
    plan_weight: torch.Tensor | None = None

    @classmethod
    def fit(cls, feats: np.ndarray, residuals: np.ndarray,
            plan_weight: np.ndarray | None = None) -> DirectNorm:
        """From features (S, F) and residuals (S, H, 12), NaN where a horizon is not valid."""
        f = np.asarray(feats, np.float64)
        r = np.asarray(residuals, np.float64)
        return cls(*(torch.from_numpy(a) for a in (
            f.mean(0), np.maximum(f.std(0), MIN_STD), np.nanmean(r, 0),
            np.maximum(np.nanstd(r, 0), MIN_STD))),
            None if plan_weight is None else torch.as_tensor(plan_weight, dtype=torch.float64))

    def to(self, dtype: torch.dtype) -> DirectNorm:
        return DirectNorm(*(None if getattr(self, k) is None else getattr(self, k).to(dtype)
                            for k in ("feat_mean", "feat_std", "out_mean", "out_std",
                                      "plan_weight")))


def build_direct_head(config: DirectConfig, net: NetworkConfig) -> GaussianHead:
    """The ensemble: features -> mean and variance of the (H x 12) normalised residuals."""
    d = config.n_horizons * N_STATES
    body = BatchedMLP(range(net.members), config.feature.n_features, net.hidden, 2 * d, Activation(net.activation),
                      net.seed)
    return GaussianHead(body, d)


def _rotate_var_to_ned(var: np.ndarray, psi: np.ndarray) -> np.ndarray:
    """Local-frame variances (..., 12) to NED: the horizontal position block rotated by psi
    (uncorrelated local axes); the other states as they are."""
    c2, s2 = np.cos(psi) ** 2, np.sin(psi) ** 2
    out = var.copy()
    out[..., 0] = c2 * var[..., 0] + s2 * var[..., 1]
    out[..., 1] = s2 * var[..., 0] + c2 * var[..., 1]
    return out


class DirectForecaster:
    """A trained direct forecaster (see the module docstring). Inference runs on a float64
    copy of the weights made on first use."""

    def __init__(self, config: DirectConfig, net: NetworkConfig, head: GaussianHead,
                 norm: DirectNorm, info: dict | None = None) -> None:
        self.config, self.net, self.head, self.norm = config, net, head, norm
        self.info = dict(info or {})
        self._head64: GaussianHead | None = None
        self._norm_np = tuple(getattr(norm, k).double().numpy() for k in
                              ("feat_mean", "feat_std", "out_mean", "out_std"))
        self._plan_weight = (None if norm.plan_weight is None
                             else norm.plan_weight.double().numpy())

    @property
    def feature(self) -> FeatureConfig:
        return self.config.feature

    @property
    def n_members(self) -> int:
        return self.net.members

    @property
    def uses_plan(self) -> bool:
        return self.feature.uses_plan

    def _inference_head(self) -> GaussianHead:
        if self._head64 is None:
            self._head64 = copy.deepcopy(self.head).double().eval()
        return self._head64

    def _columns(self, horizons_s) -> np.ndarray:
        hz = _check_horizons(horizons_s)
        trained = np.asarray(self.config.horizons_s)
        idx = [int(np.flatnonzero(np.abs(trained - h) < 1e-9)[0]) if np.any(
            np.abs(trained - h) < 1e-9) else -1 for h in hz]
        if min(idx) < 0:
            bad = [f"{h:g}" for h, i in zip(hz, idx) if i < 0]
            raise ForecastInputError(f"horizons_s {', '.join(bad)} s: this direct forecaster "
                                     "predicts only "
                                     f"{', '.join(f'{h:g}' for h in trained)} s")
        return np.asarray(idx)

    def _plan_points(self, flight_plan, n: int) -> np.ndarray | None:
        if not self.uses_plan:
            if flight_plan is not None:
                raise ForecastInputError("flight_plan: this forecaster was trained without the "
                                         "flight plan; pass flight_plan=None")
            return None
        if flight_plan is None:
            raise ForecastInputError("flight_plan: this forecaster was trained with the flight "
                                     "plan; pass the plan (ref_x ... ref_psi) of the forecast "
                                     "window")
        plan = _numpy64(flight_plan)
        if plan.ndim != 3 or plan.shape[0] != n or plan.shape[-1] != N_PLAN:
            raise ForecastInputError(f"flight_plan must be ({n}, P, {N_PLAN}), got "
                                     f"{tuple(plan.shape)}")
        if not np.isfinite(plan).all():
            raise ForecastInputError("flight_plan holds NaN/inf values; every value must be "
                                     "finite")
        offsets = self.feature.plan_offsets
        return plan[:, np.minimum(offsets, plan.shape[1] - 1), :]

    def member_states(self, history: np.ndarray, flight_plan=None
                      ) -> tuple[np.ndarray, np.ndarray]:
        """Per-member mean states (M, N, H, 12) at every trained horizon, NED, and their
        predicted (aleatoric) variances (M, N, H, 12), NED, from histories (N, T, 12)."""
        hist, _ = _check_history(history)
        points = self._plan_points(flight_plan, hist.shape[0])
        buffer = subsample(hist, self.feature)
        feat_mean, feat_std, out_mean, out_std = self._norm_np
        x = (step_inputs(buffer, points) - feat_mean) / feat_std
        with torch.no_grad():
            mean, var = self._inference_head()(torch.from_numpy(np.ascontiguousarray(x)))
        m, n, hz = self.n_members, hist.shape[0], self.config.n_horizons
        mean = mean.numpy().reshape(m, n, hz, N_STATES)
        var = var.numpy().reshape(m, n, hz, N_STATES)
        base = buffer[:, -1, :]
        inc = mean * out_std + out_mean + direct_prior(base, self.config, points, self._plan_weight)[None]
        states = compose(np.broadcast_to(base[None, :, None, :], inc.shape), inc)
        return states, _rotate_var_to_ned(var * out_std ** 2, base[None, :, None, 11])

    def _moments(self, history, horizons_s, flight_plan):
        cols = self._columns(horizons_s)
        states, ale = self.member_states(history, flight_plan)
        states, ale = states[:, :, cols], ale[:, :, cols]
        return states.mean(0), states.var(0), ale.mean(0)

    def rollout(self, history: np.ndarray, horizons_s: Sequence[float],
                rng: np.random.Generator | None = None, sample_aleatoric: bool = True,
                samples_per_member: int = 1, flight_plan: np.ndarray | None = None
                ) -> StateForecast:
        """The protocol's entry point (``evaluation.forecasts.forecaster_forecast``), named
        like the multi-step forecaster's: the same (N, H, 12) mean and total variance (only
        the epistemic part without ``sample_aleatoric``). ``rng`` and
        ``samples_per_member`` are accepted and unused: nothing is sampled."""
        mean, epi, ale = self._moments(history, horizons_s, flight_plan)
        return StateForecast(mean, epi + ale if sample_aleatoric else epi,
                             _check_horizons(horizons_s))

    def forecast(self, history: np.ndarray, horizons_s: Sequence[float], flight_plan=None, *,
                 seed: int = 0, samples_per_member: int = 4) -> ForecastResult:
        """Mean and variances (N, H, 12), or (H, 12) for a (T, 12) history, of measured
        histories at 200 Hz, oldest first, physical units (``flight_plan``: (P, 7) or
        (N, P, 7) at 200 Hz from the origin, plan models only). ``seed`` and
        ``samples_per_member`` are the multi-step forecaster's; nothing is sampled here."""
        hist, single = _check_history(history)
        plan = flight_plan
        if plan is not None and single:
            plan = _numpy64(plan)[None]
        mean, epi, ale = self._moments(hist, horizons_s, plan)
        hz = _check_horizons(horizons_s)
        parts = [mean, epi, ale, epi + ale]
        if single:
            parts = [p[0] for p in parts]
        return ForecastResult(*parts, hz)


# --------------------------------------------------------------------------- files
def save_direct(directory: str | Path, model: DirectForecaster) -> Path:
    """Write ``direct.safetensors`` (weights, tensor digest in its metadata) and
    ``config.json`` (format ``direct-forecaster-v1``: configs, normalisation, training info)."""
    directory = Path(directory)
    tensors = {k: v.detach().cpu().contiguous() for k, v in model.head.body.state_dict().items()}
    save_tensors(directory / WEIGHTS, tensors, {DIGEST_KEY: tensor_digest(tensors)})
    norm = {k: getattr(model.norm, k).double().tolist() for k in
            ("feat_mean", "feat_std", "out_mean", "out_std")}
    if model.norm.plan_weight is not None:
        norm["plan_weight"] = model.norm.plan_weight.double().tolist()
    cfg = asdict(model.config)
    if not np.isfinite(cfg["plan_from_s"]):
        cfg["plan_from_s"] = None  # JSON has no infinity
    write_json(directory / CONFIG, {
        "format": FORMAT, "direct": cfg,
        "network": {**asdict(model.net), "hidden": list(model.net.hidden)},
        "member_seeds": [model.net.seed + i for i in range(model.net.members)],
        "normalisation": norm, "info": _jsonable(model.info)})
    return directory


def _jsonable(value):
    """Training info as JSON values (enums by value, tuples as lists)."""
    if isinstance(value, dict):
        return {str(k): _jsonable(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [_jsonable(v) for v in value]
    if hasattr(value, "value") and not isinstance(value, (int, float, str, bool)):
        return value.value
    return value


def load_direct(path: str | Path) -> DirectForecaster:
    """Rebuild a direct forecaster from its folder (no pickle).

    Raises:
        ValueError: missing or corrupt files, another model format, or tensors that do not
            match the config (one line naming the file).
    """
    directory = Path(path)
    cfg_path = directory / CONFIG
    try:
        doc = json.loads(cfg_path.read_text(encoding="utf-8"))
    except FileNotFoundError:
        raise ValueError(f"{cfg_path}: direct forecaster config not found") from None
    except (UnicodeDecodeError, json.JSONDecodeError):
        raise ValueError(f"{cfg_path}: not valid JSON") from None
    if not isinstance(doc, dict) or doc.get("format") != FORMAT:
        fmt = doc.get("format") if isinstance(doc, dict) else None
        raise ValueError(f"{cfg_path}: format {fmt!r}, expected {FORMAT!r}")
    try:
        raw = dict(doc["direct"])
        feature = FeatureConfig(**raw.pop("feature"))
        if raw.get("plan_from_s") is None:
            raw["plan_from_s"] = float("inf")
        config = DirectConfig(feature=feature, **raw)
        net = NetworkConfig(**{**doc["network"], "hidden": tuple(doc["network"]["hidden"])})
        stats = doc["normalisation"]
        norm = DirectNorm(*(torch.tensor(stats[k], dtype=torch.float64) for k in
                            ("feat_mean", "feat_std", "out_mean", "out_std")),
                          torch.tensor(stats["plan_weight"], dtype=torch.float64)
                          if "plan_weight" in stats else None)
        if (norm.feat_mean.shape != (feature.n_features,)
                or norm.out_mean.shape != (config.n_horizons, N_STATES)
                or (config.prior == "blend") != (norm.plan_weight is not None)):
            raise ValueError("normalisation statistics do not match the config")
        head = build_direct_head(config, net)
    except KeyError as err:
        raise ValueError(f"{cfg_path}: missing key {err}; not a complete {FORMAT!r} config") from None
    except (TypeError, ValueError, RuntimeError) as err:
        msg = (str(err).splitlines() or [type(err).__name__])[0][:160]
        raise ValueError(f"{cfg_path}: invalid direct forecaster config ({msg})") from None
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
    return DirectForecaster(config, net, head, norm, doc.get("info"))
