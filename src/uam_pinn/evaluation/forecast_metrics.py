"""Scores of multi-horizon forecasts (docs/design.md, "Evaluation protocol").

Inputs are per forecast origin (N) and horizon (H), in NED: positions ft, velocities ft/s,
attitude rad (phi, theta, psi). Truth is NaN where a horizon is not valid for an origin
(``protocol.valid``): those entries are masked out, never counted.

Divergence (``diverged``): position error > 10x constant velocity's at the same origin and
horizon, or |phi| or |theta| > ``max_angle_rad``, or speed > ``max_speed_fps``, or any
non-finite mean or variance. A diverged forecast counts as an error and as not covered:
its errors are +inf, so medians include it while means are taken over the non-diverged
forecasts (with the count reported); it is never inside its band. Probabilistic means
(CRPS, NLL, band width, Spearman, sigma ratio) are over the valid, non-diverged forecasts.
Models without a variance get None for every probabilistic metric.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from uam_pinn.evaluation.uncertainty import (
    crps,
    gaussian_nll,
    interval_z,
    sigma_error_spearman,
)
from uam_pinn.models.kinematic import Forecast

#: Position error above this multiple of constant velocity's marks a forecast as diverged.
CV_ERROR_FACTOR = 10.0


@dataclass(frozen=True, kw_only=True)
class Envelope:
    """Physical envelope outside which a forecast counts as diverged.

    Attributes:
        max_speed_fps: NED speed limit (ft/s); the caller passes 2x the fastest training
            sample.
        max_angle_rad: limit on |phi| and |theta| (rad).
    """

    max_speed_fps: float
    max_angle_rad: float = np.pi / 2


@dataclass(frozen=True)
class HorizonScores:
    """Scores at one horizon. Errors in ft (position), ft/s (velocity), deg (attitude);
    None where the forecast lacks the quantity (velocity, attitude, variance) or no forecast
    is valid; ``spearman`` is NaN where sigma or the error is constant. Axis tuples are
    (x, y, z) = (north, east, down)."""

    horizon_index: int
    horizon_s: float | None
    n: int
    n_diverged: int
    pos_err_median_ft: float | None
    pos_err_mean_ft: float | None
    horiz_err_median_ft: float | None
    horiz_err_mean_ft: float | None
    vert_err_median_ft: float | None
    vert_err_mean_ft: float | None
    vel_err_median_fps: float | None
    vel_err_mean_fps: float | None
    att_err_median_deg: float | None
    att_err_mean_deg: float | None
    coverage: tuple[float, float, float] | None
    band_width_ft: tuple[float, float, float] | None
    crps_ft: float | None
    nll: float | None
    spearman: float | None
    sigma_ratio: float | None
    n_diverged_by_rule: dict[str, int] | None = None   # ``divergence_rules``: sums to n_diverged


@dataclass(frozen=True)
class ForecastScores:
    """Per-horizon scores and the per-forecast arrays the paired bootstrap needs.

    Attributes:
        horizons: one ``HorizonScores`` per forecast horizon.
        pos_error: (N, H) 3-D position error (ft); +inf where diverged, NaN where not valid.
        covered: (N, H) bool, all three axes inside their ``level`` band (False where
            diverged or not valid); None without a variance.
        covered_axes: (N, H, 3) bool, per axis; None without a variance.
        diverged: (N, H) bool (False where not valid).
        valid: (N, H) bool, horizons with a finite truth.
        segment_ids: (N,) segment of each origin (the bootstrap's groups).
        level: nominal coverage of the bands.
    """

    horizons: tuple[HorizonScores, ...]
    pos_error: np.ndarray
    covered: np.ndarray | None
    covered_axes: np.ndarray | None
    diverged: np.ndarray
    valid: np.ndarray
    segment_ids: np.ndarray
    level: float


def _finite_all(a: np.ndarray | None) -> np.ndarray | bool:
    return np.True_ if a is None else np.all(np.isfinite(a), axis=-1)


#: The divergence rules, in the order a forecast is assigned to one (``divergence_rules``).
RULES = ("non_finite", "envelope", "cv_ratio")


def divergence_rules(fc: Forecast, cv_pos_error: np.ndarray, truth_pos: np.ndarray,
                     envelope: Envelope) -> dict[str, np.ndarray]:
    """(N, H) bool per rule of the module docstring, each forecast under the first rule of
    ``RULES`` it breaks, so the masks are disjoint and their union is ``diverged``:
    ``non_finite`` (a non-finite mean or variance, or a negative variance), ``envelope``
    (|phi| or |theta| or the NED speed beyond ``envelope``), ``cv_ratio`` (position error above
    ``CV_ERROR_FACTOR`` x constant velocity's, nothing else broken).

    Args:
        fc: the forecasts.
        cv_pos_error: (N, H) 3-D position error (ft) of constant velocity at the same origins
            and horizons (NaN where not valid: the ratio rule is then not applied).
        truth_pos: (N, H, 3) true NED positions (ft), NaN where not valid.
        envelope: speed and angle limits.
    """
    err = np.linalg.norm(fc.pos_mean - truth_pos, axis=-1)
    with np.errstate(invalid="ignore"):
        ratio = err > CV_ERROR_FACTOR * np.asarray(cv_pos_error)  # False where NaN truth
    bad = ~_finite_all(fc.pos_mean) | ~_finite_all(fc.pos_var)
    outside = np.zeros(err.shape, dtype=bool)
    if fc.att_mean is not None:
        with np.errstate(invalid="ignore"):
            outside |= np.any(np.abs(fc.att_mean[..., 0:2]) > envelope.max_angle_rad, axis=-1)
        bad = bad | ~_finite_all(fc.att_mean)
    if fc.vel_mean is not None:
        with np.errstate(invalid="ignore"):
            outside |= np.linalg.norm(fc.vel_mean, axis=-1) > envelope.max_speed_fps
        bad = bad | ~_finite_all(fc.vel_mean)
    if fc.pos_var is not None:
        with np.errstate(invalid="ignore"):
            bad = bad | np.any(fc.pos_var < 0, axis=-1)
    bad = np.broadcast_to(np.asarray(bad, dtype=bool), err.shape)
    return {"non_finite": bad.copy(), "envelope": outside & ~bad,
            "cv_ratio": np.asarray(ratio, dtype=bool) & ~outside & ~bad}


def diverged(fc: Forecast, cv_pos_error: np.ndarray, truth_pos: np.ndarray,
             envelope: Envelope) -> np.ndarray:
    """(N, H) bool: which forecasts diverged (any rule of ``divergence_rules``)."""
    rules = divergence_rules(fc, cv_pos_error, truth_pos, envelope)
    return np.asarray(rules["non_finite"] | rules["envelope"] | rules["cv_ratio"], dtype=bool)


def _median_mean(err: np.ndarray, div: np.ndarray) -> tuple[float | None, float | None]:
    """Median with diverged as +inf, mean over the non-diverged (None when empty)."""
    if err.size == 0:
        return None, None
    med = float(np.median(np.where(div, np.inf, err)))
    ok = err[~div]
    return med, (float(np.mean(ok)) if ok.size else None)


def _wrap(a: np.ndarray) -> np.ndarray:
    return (a + np.pi) % (2.0 * np.pi) - np.pi


def _sigma_ratio(sigma3: np.ndarray, accel: np.ndarray) -> float | None:
    """Median sigma of manoeuvring origins (top decile of accel) over the steady ones'
    (bottom half)."""
    if sigma3.size < 2:
        return None
    hi, mid = np.quantile(accel, 0.9), np.quantile(accel, 0.5)
    man, steady = sigma3[accel >= hi], sigma3[accel <= mid]
    if man.size == 0 or steady.size == 0 or np.median(steady) <= 0:
        return None
    return float(np.median(man) / np.median(steady))


def score(fc: Forecast, truth_pos: np.ndarray, truth_vel_ned: np.ndarray | None,
          truth_att: np.ndarray | None, cv_pos_error: np.ndarray, envelope: Envelope,
          segment_ids: np.ndarray, accel: np.ndarray, level: float = 0.95, *,
          horizons_s: tuple[float, ...] | None = None) -> ForecastScores:
    """Score forecasts against the truth at every horizon.

    Args:
        fc: forecasts of N origins at H horizons.
        truth_pos: (N, H, 3) true NED positions (ft), NaN where the horizon is not valid.
        truth_vel_ned: (N, H, 3) true NED velocity (ft/s), or None.
        truth_att: (N, H, 3) true phi, theta, psi (rad), or None.
        cv_pos_error: (N, H) constant velocity's 3-D position error (ft).
        envelope: the divergence envelope.
        segment_ids: (N,) segment of each origin.
        accel: (N,) acceleration magnitude at each origin (any consistent unit).
        level: nominal level of the central bands.
        horizons_s: (H,) horizon lengths, only recorded in the result.

    Returns:
        ``ForecastScores`` (see the module docstring for the divergence rule).
    """
    truth_pos = np.asarray(truth_pos, dtype=np.float64)
    n, n_h, _ = fc.pos_mean.shape
    if truth_pos.shape != (n, n_h, 3):
        raise ValueError(f"truth_pos {truth_pos.shape}, forecast {fc.pos_mean.shape}")
    accel = np.asarray(accel, dtype=np.float64).reshape(n)
    ok = np.all(np.isfinite(truth_pos), axis=-1)
    rules = {k: v & ok for k, v in divergence_rules(fc, cv_pos_error, truth_pos,
                                                     envelope).items()}
    div = rules["non_finite"] | rules["envelope"] | rules["cv_ratio"]
    with np.errstate(invalid="ignore"):
        e = fc.pos_mean - truth_pos
        err3 = np.linalg.norm(e, axis=-1)
        errh = np.linalg.norm(e[..., 0:2], axis=-1)
        errv = np.abs(e[..., 2])
    pos_error = np.where(ok, np.where(div, np.inf, err3), np.nan)

    vel_err = att_err = None
    if fc.vel_mean is not None and truth_vel_ned is not None:
        vel_err = np.linalg.norm(fc.vel_mean - truth_vel_ned, axis=-1)
    if fc.att_mean is not None and truth_att is not None:
        att_err = np.degrees(np.max(np.abs(_wrap(fc.att_mean - truth_att)), axis=-1))

    probabilistic = fc.pos_var is not None
    z = interval_z(level)
    covered_axes = covered = None
    if probabilistic:
        sigma = np.sqrt(np.where(np.isfinite(fc.pos_var), np.maximum(fc.pos_var, 0.0), np.inf))
        with np.errstate(invalid="ignore"):
            covered_axes = (np.abs(e) <= z * sigma) & (ok & ~div)[..., None]
        covered = np.all(covered_axes, axis=-1)

    rows = []
    for j in range(n_h):
        m = ok[:, j]
        d = div[m, j]
        keep = m & ~div[:, j]
        med3, mean3 = _median_mean(err3[m, j], d)
        medh, meanh = _median_mean(errh[m, j], d)
        medv, meanv = _median_mean(errv[m, j], d)
        mv = (None, None)
        if vel_err is not None:
            mvel = m & np.isfinite(vel_err[:, j]) | (m & div[:, j])
            mv = _median_mean(np.nan_to_num(vel_err[mvel, j], nan=np.inf), div[mvel, j])
        ma = (None, None)
        if att_err is not None:
            matt = m & np.isfinite(att_err[:, j]) | (m & div[:, j])
            ma = _median_mean(np.nan_to_num(att_err[matt, j], nan=np.inf), div[matt, j])
        cov = width = crps_ft = nll = rho = ratio = None
        if probabilistic and m.any():
            cov = tuple(float(c) for c in np.mean(covered_axes[m, j], axis=0))
        if probabilistic and keep.any():
            s, mu, y = sigma[keep, j], fc.pos_mean[keep, j], truth_pos[keep, j]
            width = tuple(float(w) for w in np.mean(2.0 * z * s, axis=0))
            crps_ft, nll = crps(mu, s, y), gaussian_nll(mu, s, y)
            sigma3 = np.sqrt(np.sum(s**2, axis=-1))
            rho = sigma_error_spearman(np.zeros((len(s), 1)), sigma3[:, None],
                                       err3[keep, j][:, None])
            ratio = _sigma_ratio(sigma3, accel[keep])
        rows.append(HorizonScores(
            horizon_index=j, horizon_s=None if horizons_s is None else float(horizons_s[j]),
            n=int(m.sum()), n_diverged=int(d.sum()),
            pos_err_median_ft=med3, pos_err_mean_ft=mean3, horiz_err_median_ft=medh,
            horiz_err_mean_ft=meanh, vert_err_median_ft=medv, vert_err_mean_ft=meanv,
            vel_err_median_fps=mv[0], vel_err_mean_fps=mv[1], att_err_median_deg=ma[0],
            att_err_mean_deg=ma[1], coverage=cov, band_width_ft=width, crps_ft=crps_ft,
            nll=nll, spearman=rho, sigma_ratio=ratio,
            n_diverged_by_rule={k: int(v[m, j].sum()) for k, v in rules.items()}))
    return ForecastScores(horizons=tuple(rows), pos_error=pos_error, covered=covered,
                          covered_axes=covered_axes, diverged=div, valid=ok,
                          segment_ids=np.asarray(segment_ids).reshape(n), level=level)
