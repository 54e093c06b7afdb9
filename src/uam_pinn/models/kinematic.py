"""Practitioners' kinematic baselines for multi-horizon forecasts, and the ``Forecast`` type.

Frames and units: positions in the NED inertial frame (ft), velocities NED (ft/s), attitude
3-2-1 Euler angles (rad). A history is ``(N, T, 12)`` *measured* states in the project's state
order (``data.schema.STATES``), its last sample being the forecast origin, sampled every ``dt``
seconds. Horizons are seconds after the origin.

Each baseline uses only the measured history's NED positions, fitted by least squares over the
last ``fit_window_s`` with time measured from the origin (t = 0 at the last sample):

- constant velocity (CV): line fit; the intercept is the smoothed origin position, the slope
  the velocity (estimated over the window, not from one noisy sample).
- constant acceleration (CA): quadratic fit; intercept, slope and twice the curvature are the
  position, velocity and acceleration at the origin.
- constant turn (CT): constant turn rate and horizontal speed, constant vertical speed. The turn
  rate is the heading change between the line-fit velocities of two consecutive windows
  (``[-2W, -W]`` and ``[-W, 0]``, or the two halves of a shorter history) divided by the time
  between their midpoints: a line fitted to a uniformly sampled circular arc is parallel to the
  tangent at the arc's midpoint, so this is exact for a noise-free turn. The heading at the
  origin is the last window's heading advanced by omega W/2; the origin position is the
  quadratic fit's intercept.

``GaussianSpread`` turns any deterministic forecast into a Gaussian one with a per-horizon,
per-axis variance fitted on validation forecasts.

This module also defines ``Forecast``, the one result type of every multi-horizon forecaster
(kinematic, Kalman, learned); ``evaluation.protocol`` re-exports it. It lives here because
models may not import evaluation (imports point down).
"""

from __future__ import annotations

from dataclasses import dataclass
from enum import Enum

import numpy as np

from uam_pinn.physics.frames import body_to_ned


@dataclass(frozen=True)
class Forecast:
    """Multi-horizon forecasts of N origins at H horizons.

    Attributes:
        pos_mean: (N, H, 3) NED position mean (ft).
        pos_var: (N, H, 3) total per-axis position variance (ft^2), or None (deterministic).
        vel_mean: (N, H, 3) NED velocity mean (ft/s), or None.
        att_mean: (N, H, 3) phi, theta, psi mean (rad), or None.
        pos_var_epistemic: (N, H, 3) epistemic part of ``pos_var`` (ft^2), or None.
        pos_var_aleatoric: (N, H, 3) aleatoric part of ``pos_var`` (ft^2), or None.
    """

    pos_mean: np.ndarray
    pos_var: np.ndarray | None = None
    vel_mean: np.ndarray | None = None
    att_mean: np.ndarray | None = None
    pos_var_epistemic: np.ndarray | None = None
    pos_var_aleatoric: np.ndarray | None = None

    def __post_init__(self) -> None:
        shape = np.shape(self.pos_mean)
        if len(shape) != 3 or shape[2] != 3:
            raise ValueError(f"pos_mean must be (N, H, 3), got {shape}")
        for name in ("pos_var", "vel_mean", "att_mean", "pos_var_epistemic",
                     "pos_var_aleatoric"):
            value = getattr(self, name)
            if value is not None and np.shape(value) != shape:
                raise ValueError(f"{name} has shape {np.shape(value)}, pos_mean {shape}")

    @property
    def n_origins(self) -> int:
        return int(self.pos_mean.shape[0])

    @property
    def n_horizons(self) -> int:
        return int(self.pos_mean.shape[1])


def forecast_from_states(mean: np.ndarray, var: np.ndarray | None = None,
                         epi: np.ndarray | None = None, ale: np.ndarray | None = None
                         ) -> Forecast:
    """``Forecast`` from full-state forecasts (N, H, 12) in the project's state order.

    The NED velocity is the mean body velocity (u, v, w) rotated with the mean attitude
    (phi, theta, psi); variances keep only the position block (x, y, z), in ft^2.
    """
    mean = np.asarray(mean, dtype=np.float64)
    if mean.ndim != 3 or mean.shape[2] != 12:
        raise ValueError(f"mean must be (N, H, 12), got {mean.shape}")
    att = mean[..., 9:12]
    vel = np.ascontiguousarray(body_to_ned(mean[..., 3:6], att[..., 0], att[..., 1],
                                           att[..., 2]))

    def pos(a: np.ndarray | None) -> np.ndarray | None:
        return None if a is None else np.asarray(a, dtype=np.float64)[..., 0:3].copy()

    return Forecast(pos_mean=mean[..., 0:3].copy(), pos_var=pos(var), vel_mean=vel,
                    att_mean=att.copy(), pos_var_epistemic=pos(epi),
                    pos_var_aleatoric=pos(ale))


def _fit(pos: np.ndarray, dt: float, window_n: int, degree: int, end: int | None = None
         ) -> np.ndarray:
    """Least-squares polynomial coefficients (N, degree + 1, 3) of ``pos`` (N, T, 3) over the
    ``window_n`` samples ending at index ``end`` (exclusive; default T), in powers of t, with
    t = 0 at the origin (the history's last sample)."""
    n_t = pos.shape[1]
    end = n_t if end is None else end
    idx = np.arange(end - window_n, end)
    t = (idx - (n_t - 1)) * dt
    design = np.vander(t, degree + 1, increasing=True)  # (W, degree + 1)
    return np.einsum("kw,nwc->nkc", np.linalg.pinv(design), pos[:, idx, :])


def _window(history: np.ndarray, dt: float, fit_window_s: float, min_n: int) -> int:
    if history.ndim != 3 or history.shape[2] != 12:
        raise ValueError(f"history must be (N, T, 12), got {history.shape}")
    n = min(history.shape[1], round(fit_window_s / dt) + 1)
    if n < min_n:
        raise ValueError(f"history of {history.shape[1]} samples: need at least {min_n}")
    return n


def _horizons(horizons_s: tuple[float, ...] | np.ndarray) -> np.ndarray:
    h = np.asarray(horizons_s, dtype=np.float64).reshape(-1)
    if h.size == 0 or np.any(h <= 0):
        raise ValueError(f"horizons must be positive seconds, got {horizons_s}")
    return h


def constant_velocity(history: np.ndarray, dt: float, horizons_s: tuple[float, ...],
                      fit_window_s: float = 1.0) -> Forecast:
    """Constant-velocity forecast from a line fit of the last ``fit_window_s`` of positions.

    Args:
        history: (N, T, 12) measured states, last sample = origin.
        dt: sample spacing (s).
        horizons_s: (H,) horizons (s).
        fit_window_s: length of the fit window (s).

    Returns:
        ``Forecast`` with pos_mean and vel_mean (N, H, 3), NED ft and ft/s; no variance.
    """
    history = np.asarray(history, dtype=np.float64)
    h = _horizons(horizons_s)
    c = _fit(history[..., 0:3], dt, _window(history, dt, fit_window_s, 2), 1)
    pos = c[:, None, 0, :] + h[None, :, None] * c[:, None, 1, :]
    vel = np.broadcast_to(c[:, None, 1, :], pos.shape).copy()
    return Forecast(pos_mean=pos, vel_mean=vel)


def plan_following(plan: np.ndarray, dt: float, horizons_s: tuple[float, ...]) -> Forecast:
    """The naive forecast of a traffic service that knows the flight plan: the aircraft is
    where its plan says at each horizon.

    Args:
        plan: (N, P, 7) flight plans (``data.schema.PLAN``: NED position ft, NED velocity ft/s,
            heading rad) every ``dt`` s from the origin; past its end the last sample holds.
        dt: sample spacing (s).
        horizons_s: (H,) horizons (s).

    Returns:
        ``Forecast`` with pos_mean and vel_mean (N, H, 3); no variance.
    """
    plan = np.asarray(plan, dtype=np.float64)
    if plan.ndim != 3 or plan.shape[-1] != 7:
        raise ValueError(f"plan must be (N, P, 7), got {plan.shape}")
    idx = np.minimum(np.round(_horizons(horizons_s) / dt).astype(int), plan.shape[1] - 1)
    return Forecast(pos_mean=plan[:, idx, 0:3].copy(), vel_mean=plan[:, idx, 3:6].copy())


def constant_acceleration(history: np.ndarray, dt: float, horizons_s: tuple[float, ...],
                          fit_window_s: float = 1.0) -> Forecast:
    """Constant-acceleration forecast from a quadratic fit of the last ``fit_window_s`` of
    positions (arguments and result as ``constant_velocity``)."""
    history = np.asarray(history, dtype=np.float64)
    h = _horizons(horizons_s)[None, :, None]
    c = _fit(history[..., 0:3], dt, _window(history, dt, fit_window_s, 3), 2)
    p0, v0, a0 = c[:, None, 0, :], c[:, None, 1, :], 2.0 * c[:, None, 2, :]
    return Forecast(pos_mean=p0 + v0 * h + 0.5 * a0 * h**2, vel_mean=v0 + a0 * h)


def turn_rate(history: np.ndarray, dt: float, fit_window_s: float = 1.0) -> np.ndarray:
    """Horizontal turn rate (N,) in rad/s (positive = clockwise seen from above, i.e. heading
    increasing in NED) from the heading change of two consecutive line-fit windows."""
    history = np.asarray(history, dtype=np.float64)
    w = _window(history, dt, fit_window_s, 4)
    w = min(w, history.shape[1] // 2)
    pos = history[..., 0:3]
    v_late = _fit(pos, dt, w, 1)[:, 1, :]
    v_early = _fit(pos, dt, w, 1, end=history.shape[1] - w)[:, 1, :]
    # heading difference, wrapped, from the complex ratio of the horizontal velocities
    dpsi = np.angle((v_late[:, 0] + 1j * v_late[:, 1]) * np.conj(v_early[:, 0] + 1j * v_early[:, 1]))
    return dpsi / (w * dt)


def constant_turn(history: np.ndarray, dt: float, horizons_s: tuple[float, ...],
                  fit_window_s: float = 1.0) -> Forecast:
    """Constant turn rate and horizontal speed, constant vertical speed (see the module
    docstring; arguments and result as ``constant_velocity``)."""
    history = np.asarray(history, dtype=np.float64)
    h = _horizons(horizons_s)[None, :]
    w = _window(history, dt, fit_window_s, 4)
    pos = history[..., 0:3]
    omega = turn_rate(history, dt, fit_window_s)[:, None]
    p0 = _fit(pos, dt, w, 2)[:, 0, :]
    v_lin = _fit(pos, dt, w, 1)[:, 1, :]
    # a line fitted to an arc underestimates the speed by the factor
    # g = sum(t sin(omega t)) / (omega sum(t^2)) over the centred window times: undo it
    tc = (np.arange(w) - (w - 1) / 2.0) * dt
    wt = omega * tc[None, :]
    g = np.sum(tc * tc * np.sinc(wt / np.pi), axis=1) / np.sum(tc**2)
    speed = (np.hypot(v_lin[:, 0], v_lin[:, 1]) / g)[:, None]
    # the line fit's heading is the tangent's at the window midpoint, (W - 1) dt / 2 ago
    chi0 = np.arctan2(v_lin[:, 1], v_lin[:, 0])[:, None] + omega[:, 0:1] * (w - 1) * dt / 2.0
    chi = chi0 + omega * h
    small = np.abs(omega) < 1e-9
    safe = np.where(small, 1.0, omega)
    # exact integral of speed * (cos chi, sin chi) from 0 to h; straight line as omega -> 0
    dx = np.where(small, speed * np.cos(chi0) * h, speed * (np.sin(chi) - np.sin(chi0)) / safe)
    dy = np.where(small, speed * np.sin(chi0) * h, -speed * (np.cos(chi) - np.cos(chi0)) / safe)
    dz = v_lin[:, None, 2] * h
    pos_mean = p0[:, None, :] + np.stack([dx, dy, dz], axis=-1)
    vel = np.stack([speed * np.cos(chi), speed * np.sin(chi),
                    np.broadcast_to(v_lin[:, None, 2], chi.shape)], axis=-1)
    return Forecast(pos_mean=pos_mean, vel_mean=vel)


class SpreadEstimator(str, Enum):
    """How ``GaussianSpread`` turns validation errors e into a variance (ft^2)."""

    #: (1.4826 median|e|)^2: a robust second moment about zero (bias included), equal to
    #: sigma^2 for zero-mean Gaussian errors and insensitive to a few wild forecasts.
    MAD = "mad"
    #: mean(e^2): the plain second moment about zero.
    MSE = "mse"


@dataclass(frozen=True)
class GaussianSpread:
    """Per-horizon, per-axis Gaussian spread of a deterministic forecaster.

    Attributes:
        var: (H, 3) position variance (ft^2) per horizon and NED axis.
    """

    var: np.ndarray

    @classmethod
    def fit(cls, forecast: Forecast, truth_pos: np.ndarray,
            estimator: SpreadEstimator = SpreadEstimator.MAD) -> GaussianSpread:
        """Fit on validation forecasts against true positions (N, H, 3), NaN where a horizon
        is not valid for an origin (skipped)."""
        err = np.asarray(forecast.pos_mean - truth_pos, dtype=np.float64)
        err = np.where(np.isfinite(err), err, np.nan)
        if SpreadEstimator(estimator) is SpreadEstimator.MAD:
            var = (1.4826 * np.nanmedian(np.abs(err), axis=0)) ** 2
        else:
            var = np.nanmean(err**2, axis=0)
        if not np.all(np.isfinite(var)):
            raise ValueError("a horizon has no valid validation forecast")
        return cls(var=var)

    def apply(self, forecast: Forecast) -> Forecast:
        """The same forecast with ``pos_var`` (and its aleatoric part) set to the fitted
        variance at each horizon."""
        if forecast.pos_mean.shape[1:] != self.var.shape:
            raise ValueError(f"forecast has {forecast.pos_mean.shape[1]} horizons, "
                             f"spread {self.var.shape[0]}")
        var = np.broadcast_to(self.var, forecast.pos_mean.shape).copy()
        return Forecast(pos_mean=forecast.pos_mean, pos_var=var, vel_mean=forecast.vel_mean,
                        att_mean=forecast.att_mean, pos_var_aleatoric=var.copy())
