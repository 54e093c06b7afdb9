"""Interacting-multiple-model (IMM) Kalman baseline: constant velocity (CV), constant
acceleration (CA) and coordinated turn (CT) on one common state.

State (10,), NED, ft, s, rad: ``[x, vx, ax, y, vy, ay, z, vz, az, omega]``: position (ft),
velocity (ft/s), acceleration (ft/s^2) per axis, and the horizontal turn rate omega (rad/s,
positive = heading increasing, a right turn seen from above).

Models (T = step, s):
- CV: positions advance with the velocity, acceleration reset to zero; white-acceleration
  process noise of spectral density ``q_cv`` (ft^2/s^3) per axis.
- CA: constant acceleration; white-jerk noise ``q_ca`` (ft^2/s^5). Its omega is the turn
  rate its horizontal velocity and acceleration imply, (vx ay - vy ax) / |v_h|^2, so that
  mixing hands the CT mode a current turn rate (a held omega would go stale and, with CA
  dominating in a turn, drag CT's estimate back towards it).
- CT: constant turn rate and horizontal speed (exact rotation of the horizontal velocity by
  omega T), constant vertical speed, the acceleration set to the centripetal omega x v;
  white-acceleration noise ``q_ct`` per axis. It is nonlinear in omega, so it is an extended
  Kalman filter: the covariance is propagated with the Jacobian at the current estimate
  (central differences; exact enough and shared by both implementations).
- omega is a random walk of spectral density ``q_omega`` (rad^2/s^3) in every model (CV
  carries it unchanged).

Measurements: the NED position (variance ``r_pos``, ft^2: the 0.1 ft sensor noise squared)
and, with ``measure_velocity``, the NED velocity rotated from the measured body velocity with
the measured attitude (variance ``r_vel``; its default 0.25^2 (ft/s)^2 covers the 0.05 ft/s
velocity noise plus the attitude noise rotated at cruise speed). Each origin's measured
history is subsampled to ``rate_hz`` (every k-th sample ending at the origin), the filter
initialised on the first kept sample and run predict/update over the rest. Each horizon h is
then forecast by propagating every mode's x and P over h in one step with its own F(h) and
Q(h), and combined by the final mode probabilities (mixture mean and covariance).

Two implementations of the same equations: ``imm_forecast`` runs all origins at once in
numpy (the one to use: filterpy's per-update Python cost, about 1.6 ms per IMM cycle, makes
10,000 origins x 40 updates take about 11 minutes, the numpy version about 13 s, both on one
core); ``imm_forecast_filterpy`` runs
``filterpy.kalman.IMMEstimator`` one origin at a time and is the reference the tests compare
against.
"""

from __future__ import annotations

from dataclasses import dataclass, replace
from itertools import product

import numpy as np
from filterpy.kalman import IMMEstimator, KalmanFilter

from uam_pinn.models.kinematic import Forecast
from uam_pinn.physics.frames import body_to_ned

DIM = 10
POS, VEL, ACC, OMEGA = (0, 3, 6), (1, 4, 7), (2, 5, 8), 9
MODELS = ("cv", "ca", "ct")
#: (ft/s)^2 added to the squared horizontal speed when CA derives a turn rate (hover).
MIN_SPEED_SQ = 1.0


@dataclass(frozen=True, kw_only=True)
class ImmConfig:
    """IMM settings (units in the module docstring). The default densities are small because
    CT is exact for a steady turn and CA nearly so over one 0.05 s step: with larger ones the
    tighter-noise model takes all the probability and the forecast inherits its errors; they
    were set on analytic turns and straight lines, and ``tune`` refits them on validation data.

    Attributes:
        rate_hz: filter update rate; the 200 Hz history is subsampled to it.
        q_cv, q_ca, q_ct: process-noise spectral densities of the three models.
        q_omega: turn-rate random-walk density.
        r_pos: position measurement variance (ft^2).
        measure_velocity: also measure the NED velocity from body velocity and attitude.
        r_vel: NED velocity measurement variance ((ft/s)^2).
        p_stay: diagonal of the mode transition matrix (the rest split evenly).
        init_acc_var: initial acceleration variance ((ft/s^2)^2).
        init_omega_var: initial turn-rate variance ((rad/s)^2).
        init_vel_var: initial velocity variance without a velocity measurement ((ft/s)^2).
    """

    rate_hz: float = 20.0
    q_cv: float = 0.02
    q_ca: float = 0.01
    q_ct: float = 0.002
    q_omega: float = 1e-5
    r_pos: float = 0.1**2
    measure_velocity: bool = True
    r_vel: float = 0.25**2
    p_stay: float = 0.95
    init_acc_var: float = 25.0
    init_omega_var: float = 0.1**2
    init_vel_var: float = 400.0


def _wna(q: float, t: float) -> np.ndarray:
    """White-noise-acceleration covariance of (position, velocity) over t."""
    return q * np.array([[t**3 / 3, t**2 / 2], [t**2 / 2, t]])


def process_noise(model: str, t: float, cfg: ImmConfig) -> np.ndarray:
    """Q (10, 10) of one model over a step of t seconds."""
    q = np.zeros((DIM, DIM))
    for p, v, a in zip(POS, VEL, ACC):
        if model == "ca":
            q[np.ix_((p, v, a), (p, v, a))] = cfg.q_ca * np.array(
                [[t**5 / 20, t**4 / 8, t**3 / 6], [t**4 / 8, t**3 / 3, t**2 / 2],
                 [t**3 / 6, t**2 / 2, t]])
        else:
            dens = cfg.q_cv if model == "cv" else cfg.q_ct
            q[np.ix_((p, v), (p, v))] = _wna(dens, t)
            q[a, a] = dens * t  # the acceleration is reset / derived: keep P positive definite
    q[OMEGA, OMEGA] = cfg.q_omega * t
    return q


def transition(model: str, x: np.ndarray, t: float) -> np.ndarray:
    """Propagate states (..., 10) over t seconds with one model (exact for the model)."""
    out = x.copy()
    px, vx, ax, py, vy, ay, pz, vz, _, w = (x[..., i] for i in range(DIM))
    if model == "ca":
        for p, v, a in zip(POS, VEL, ACC):
            out[..., p] = x[..., p] + t * x[..., v] + 0.5 * t**2 * x[..., a]
            out[..., v] = x[..., v] + t * x[..., a]
        # the turn rate its horizontal velocity and acceleration imply, so that mixing hands
        # the CT mode a current omega rather than a stale one
        out[..., OMEGA] = (out[..., 1] * ay - out[..., 4] * ax) / (
            out[..., 1] ** 2 + out[..., 4] ** 2 + MIN_SPEED_SQ)
        return out
    if model == "cv":
        for p, v, a in zip(POS, VEL, ACC):
            out[..., p] = x[..., p] + t * x[..., v]
            out[..., a] = 0.0
        return out
    if model != "ct":
        raise ValueError(f"unknown model {model!r}: one of {MODELS}")
    wt = w * t
    s_w = t * np.sinc(wt / np.pi)  # sin(wt)/w, smooth through w = 0
    c_w = 0.5 * w * t**2 * np.sinc(wt / (2 * np.pi)) ** 2  # (1 - cos wt)/w
    c, s = np.cos(wt), np.sin(wt)
    out[..., 0] = px + s_w * vx - c_w * vy
    out[..., 3] = py + c_w * vx + s_w * vy
    out[..., 1] = c * vx - s * vy
    out[..., 4] = s * vx + c * vy
    out[..., 2] = -w * out[..., 4]
    out[..., 5] = w * out[..., 1]
    out[..., 6] = pz + t * vz
    out[..., 8] = 0.0
    return out


def jacobian(model: str, x: np.ndarray, t: float) -> np.ndarray:
    """d transition / d x (..., 10, 10); central differences (exact for CV, whose
    Jacobian does not depend on x and is computed once)."""
    if model == "cv":
        f = _jacobian_fd(model, np.zeros((1, DIM)), t)[0]
        return np.broadcast_to(f, x.shape[:-1] + (DIM, DIM))
    return _jacobian_fd(model, x, t)


def _jacobian_fd(model: str, x: np.ndarray, t: float) -> np.ndarray:
    step = 1e-5 * np.maximum(1.0, np.abs(x))
    cols = []
    for i in range(DIM):
        e = np.zeros_like(x)
        e[..., i] = step[..., i]
        cols.append((transition(model, x + e, t) - transition(model, x - e, t))
                    / (2 * step[..., i : i + 1]))
    return np.stack(cols, axis=-1)


def transition_matrix(cfg: ImmConfig) -> np.ndarray:
    """Mode transition matrix M[i, j] = P(mode i -> mode j)."""
    n = len(MODELS)
    m = np.full((n, n), (1.0 - cfg.p_stay) / (n - 1))
    np.fill_diagonal(m, cfg.p_stay)
    return m


def _measurements(history: np.ndarray, dt: float, cfg: ImmConfig
                  ) -> tuple[np.ndarray, float]:
    """(N, K, nz) measurements at ``rate_hz`` ending at the origin, and their spacing (s)."""
    history = np.asarray(history, dtype=np.float64)
    if history.ndim != 3 or history.shape[2] != 12:
        raise ValueError(f"history must be (N, T, 12), got {history.shape}")
    k = max(1, round(1.0 / (cfg.rate_hz * dt)))
    idx = np.arange(history.shape[1] - 1, -1, -k)[::-1]
    if idx.size < 2:
        raise ValueError("history too short for two filter updates")
    h = history[:, idx, :]
    z = h[..., 0:3]
    if cfg.measure_velocity:
        vel = np.asarray(body_to_ned(h[..., 3:6], h[..., 9], h[..., 10], h[..., 11]))
        z = np.concatenate([z, vel], axis=-1)
    return z, k * dt


def _h_r(cfg: ImmConfig) -> tuple[np.ndarray, np.ndarray]:
    rows = list(POS) + (list(VEL) if cfg.measure_velocity else [])
    h = np.zeros((len(rows), DIM))
    h[np.arange(len(rows)), rows] = 1.0
    r = np.diag([cfg.r_pos] * 3 + ([cfg.r_vel] * 3 if cfg.measure_velocity else []))
    return h, r


def _initial(z0: np.ndarray, cfg: ImmConfig) -> tuple[np.ndarray, np.ndarray]:
    """Initial state (N, 10) and covariance (N, 10, 10) from the first measurement."""
    n = z0.shape[0]
    x = np.zeros((n, DIM))
    x[:, POS] = z0[:, 0:3]
    var = np.zeros(DIM)
    var[list(POS)] = cfg.r_pos
    var[list(ACC)] = cfg.init_acc_var
    var[OMEGA] = cfg.init_omega_var
    if cfg.measure_velocity:
        x[:, VEL] = z0[:, 3:6]
        var[list(VEL)] = cfg.r_vel
    else:
        var[list(VEL)] = cfg.init_vel_var
    return x, np.broadcast_to(np.diag(var), (n, DIM, DIM)).copy()


def _forecast(xs: np.ndarray, ps: np.ndarray, mu: np.ndarray, horizons_s: tuple[float, ...],
              cfg: ImmConfig) -> Forecast:
    """Mixture forecast from mode states (M, N, 10), covariances (M, N, 10, 10) and mode
    probabilities (N, M)."""
    n_h = len(horizons_s)
    n = xs.shape[1]
    pos, var, vel = (np.zeros((n, n_h, 3)) for _ in range(3))
    for j, h in enumerate(horizons_s):
        xh = np.stack([transition(m, xs[i], h) for i, m in enumerate(MODELS)])
        ph = []
        for i, m in enumerate(MODELS):
            f = jacobian(m, xs[i], h)
            ph.append(f @ ps[i] @ np.swapaxes(f, -1, -2) + process_noise(m, h, cfg))
        ph = np.stack(ph)
        mean = np.einsum("nm,mnd->nd", mu, xh)
        d = xh[..., list(POS)] - mean[None, :, list(POS)]
        pvar = np.diagonal(ph, axis1=-2, axis2=-1)[..., list(POS)]
        var[:, j] = np.einsum("nm,mnd->nd", mu, pvar + d**2)
        pos[:, j] = mean[:, list(POS)]
        vel[:, j] = mean[:, list(VEL)]
    return Forecast(pos_mean=pos, pos_var=var, vel_mean=vel, pos_var_aleatoric=var.copy())


def imm_forecast(history: np.ndarray, dt: float, horizons_s: tuple[float, ...],
                 cfg: ImmConfig | None = None) -> Forecast:
    """IMM forecasts of N origins at once (numpy, the equations of filterpy's IMMEstimator).

    Args:
        history: (N, T, 12) measured states at ``dt``; the last sample is the origin.
        dt: sample spacing (s).
        horizons_s: (H,) horizons (s).
        cfg: filter settings (default ``ImmConfig()``).

    Returns:
        ``Forecast`` with pos_mean, pos_var (per-axis mixture variance, ft^2) and vel_mean.
    """
    cfg = cfg or ImmConfig()
    z, t = _measurements(history, dt, cfg)
    hm, r = _h_r(cfg)
    n, n_m = z.shape[0], len(MODELS)
    x0, p0 = _initial(z[:, 0], cfg)
    xs = np.stack([x0] * n_m)
    ps = np.stack([p0] * n_m)
    mu = np.full((n, n_m), 1.0 / n_m)
    trans = transition_matrix(cfg)
    qs = [process_noise(m, t, cfg) for m in MODELS]
    eye = np.eye(DIM)
    for k in range(1, z.shape[1]):
        # mixing: omega[n, i, j] = M[i, j] mu_i / cbar_j
        cbar = mu @ trans
        om = trans[None] * mu[:, :, None] / cbar[:, None, :]
        x_mix = np.einsum("nij,ind->jnd", om, xs)
        dev = xs[:, None] - x_mix[None]  # (i, j, n, d)
        p_mix = np.einsum("nij,ijnde->jnde", om,
                          ps[:, None] + dev[..., :, None] * dev[..., None, :])
        # predict each mode from its mixed initial condition
        new_x, new_p = [], []
        for j, m in enumerate(MODELS):
            f = jacobian(m, x_mix[j], t)
            new_x.append(transition(m, x_mix[j], t))
            new_p.append(f @ p_mix[j] @ np.swapaxes(f, -1, -2) + qs[j])
        xs, ps = np.stack(new_x), np.stack(new_p)
        # update (Joseph form, as filterpy's KalmanFilter)
        y = z[None, :, k] - xs @ hm.T
        s = hm @ ps @ hm.T + r
        s_inv = np.linalg.inv(s)
        gain = ps @ hm.T @ s_inv
        xs = xs + np.einsum("mnij,mnj->mni", gain, y)
        ikh = eye - gain @ hm
        ps = ikh @ ps @ np.swapaxes(ikh, -1, -2) + gain @ r @ np.swapaxes(gain, -1, -2)
        _, logdet = np.linalg.slogdet(s)
        loglik = -0.5 * (np.einsum("mni,mnij,mnj->mn", y, s_inv, y) + logdet
                         + y.shape[-1] * np.log(2 * np.pi))
        logmu = np.log(cbar) + loglik.T
        logmu -= logmu.max(axis=1, keepdims=True)
        mu = np.exp(logmu)
        mu /= mu.sum(axis=1, keepdims=True)
    return _forecast(xs, ps, mu, tuple(horizons_s), cfg)


class _ExtendedKF(KalmanFilter):
    """filterpy KalmanFilter whose predict() propagates x with one of this module's
    (nonlinear) transitions and P with its Jacobian at the current estimate."""

    def __init__(self, model: str, t: float, cfg: ImmConfig, dim_z: int) -> None:
        super().__init__(dim_x=DIM, dim_z=dim_z)
        self.model, self.t = model, t
        self.Q = process_noise(model, t, cfg)

    def predict(self, u=None, B=None, F=None, Q=None) -> None:
        x = self.x[:, 0]
        self.F = jacobian(self.model, x, self.t)
        self.x = transition(self.model, x, self.t)[:, None]
        self.P = self.F @ self.P @ self.F.T + self.Q
        self.x_prior, self.P_prior = self.x.copy(), self.P.copy()


def imm_forecast_filterpy(history: np.ndarray, dt: float, horizons_s: tuple[float, ...],
                          cfg: ImmConfig | None = None) -> Forecast:
    """The same forecasts as ``imm_forecast`` with ``filterpy.kalman.IMMEstimator``, one
    origin at a time (slow: the reference implementation)."""
    cfg = cfg or ImmConfig()
    z, t = _measurements(history, dt, cfg)
    hm, r = _h_r(cfg)
    n, n_m = z.shape[0], len(MODELS)
    xs, ps = np.zeros((n_m, n, DIM)), np.zeros((n_m, n, DIM, DIM))
    mus = np.zeros((n, n_m))
    for o in range(n):
        x0, p0 = _initial(z[o : o + 1, 0], cfg)
        filters = []
        for m in MODELS:
            kf = _ExtendedKF(m, t, cfg, hm.shape[0])
            kf.x, kf.P, kf.H, kf.R = x0[0][:, None].copy(), p0[0].copy(), hm, r
            filters.append(kf)
        imm = IMMEstimator(filters, np.full(n_m, 1.0 / n_m), transition_matrix(cfg))
        for k in range(1, z.shape[1]):
            imm.predict()
            imm.update(z[o, k][:, None])
        for i, kf in enumerate(filters):
            xs[i, o], ps[i, o] = kf.x[:, 0], kf.P
        mus[o] = imm.mu
    return _forecast(xs, ps, mus, tuple(horizons_s), cfg)


@dataclass(frozen=True)
class TuneResult:
    """The chosen settings and the objective (mean Gaussian NLL, nats) at every grid point,
    as ``((q_cv, q_ca, q_ct), nll)`` pairs."""

    config: ImmConfig
    grid: tuple[tuple[tuple[float, float, float], float], ...]


def tune(histories: np.ndarray, truths: np.ndarray, dt: float, horizons_s: tuple[float, ...],
         base: ImmConfig | None = None, factors: tuple[float, ...] = (0.1, 1.0, 10.0)
         ) -> TuneResult:
    """Grid search of q_cv, q_ca, q_ct (each ``base`` value times ``factors``: 27 points by
    default) minimising the mean Gaussian NLL of the forecast positions over all horizons and
    axes (validation data only; the NLL rewards both accuracy and calibrated variance).

    Args:
        histories: (N, T, 12) measured validation histories.
        truths: (N, H, 3) true NED positions at the horizons; NaN where not valid (skipped).
        dt, horizons_s: as ``imm_forecast``.
        base: the settings scaled (default ``ImmConfig()``).
        factors: multipliers of each q.
    """
    base = base or ImmConfig()
    truths = np.asarray(truths, dtype=np.float64)
    ok = np.isfinite(truths)
    results = []
    for fa, fb, fc in product(factors, repeat=3):
        cfg = replace(base, q_cv=base.q_cv * fa, q_ca=base.q_ca * fb, q_ct=base.q_ct * fc)
        fc_ = imm_forecast(histories, dt, horizons_s, cfg)
        var = np.maximum(fc_.pos_var[ok], 1e-12)
        nll = float(np.mean(0.5 * (np.log(2 * np.pi * var)
                                   + (truths[ok] - fc_.pos_mean[ok]) ** 2 / var)))
        results.append(((cfg.q_cv, cfg.q_ca, cfg.q_ct), nll, cfg))
    best = min(results, key=lambda t: t[1] if np.isfinite(t[1]) else np.inf)
    return TuneResult(config=best[2], grid=tuple((q, v) for q, v, _ in results))
