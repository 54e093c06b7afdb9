"""Scoring of Gaussian predictive distributions: NLL, CRPS, coverage, calibration, sharpness.

All functions take arrays of the same shape (any; typically (N, 12) in normalised units):
observations ``y``, predictive means ``mu`` and standard deviations ``sigma`` (> 0). The log
score and CRPS come from ``scoringrules`` (closed forms for the normal distribution); central
intervals use the normal quantile from scipy. The epistemic / aleatoric / combined split of an
ensemble is ``uam_pinn.models.predictor.ensemble_moments``.
"""

from __future__ import annotations

import numpy as np
import scoringrules as sr
from scipy import stats

#: Smallest sigma scored (normalised units): a zero epistemic sigma (one member, or members
#: that agree to float precision) would make the log score infinite.
MIN_SIGMA = 1e-12


def _clean(mu: np.ndarray, sigma: np.ndarray, y: np.ndarray
           ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    mu, sigma, y = (np.asarray(a, dtype=np.float64) for a in (mu, sigma, y))
    if not (mu.shape == sigma.shape == y.shape):
        raise ValueError(f"shapes differ: mu {mu.shape}, sigma {sigma.shape}, y {y.shape}")
    if np.any(sigma < 0):
        raise ValueError("sigma must be non-negative")
    return mu, np.maximum(sigma, MIN_SIGMA), y


def gaussian_nll(mu: np.ndarray, sigma: np.ndarray, y: np.ndarray) -> float:
    """Mean negative log-likelihood (log score) of y under N(mu, sigma^2), in nats."""
    mu, sigma, y = _clean(mu, sigma, y)
    return float(np.mean(sr.logs_normal(y, mu, sigma)))


def crps(mu: np.ndarray, sigma: np.ndarray, y: np.ndarray) -> float:
    """Mean continuous ranked probability score of N(mu, sigma^2) (units of y)."""
    mu, sigma, y = _clean(mu, sigma, y)
    return float(np.mean(sr.crps_normal(y, mu, sigma)))


def interval_z(level: float) -> float:
    """Half-width in sigmas of the central ``level`` interval (0.95 -> 1.95996)."""
    if not 0.0 < level < 1.0:
        raise ValueError(f"coverage level {level}: must be in (0, 1)")
    return float(stats.norm.ppf(0.5 + level / 2.0))


def coverage(mu: np.ndarray, sigma: np.ndarray, y: np.ndarray, level: float = 0.95
             ) -> tuple[float, float]:
    """Observed coverage of the central ``level`` interval and its mean width (units of y)."""
    mu, sigma, y = _clean(mu, sigma, y)
    z = interval_z(level)
    return float(np.mean(np.abs(y - mu) <= z * sigma)), float(np.mean(2.0 * z * sigma))


def calibration_curve(mu: np.ndarray, sigma: np.ndarray, y: np.ndarray,
                      levels: list[float]) -> dict[str, float]:
    """Observed coverage at each nominal level (keys are the levels as strings)."""
    return {f"{lv:g}": coverage(mu, sigma, y, lv)[0] for lv in levels}


def sigma_error_spearman(mu: np.ndarray, sigma: np.ndarray, y: np.ndarray) -> float:
    """Spearman rank correlation between predicted sigma and absolute error, computed per
    column (state) and averaged, so the states' different scales don't make it trivially
    positive. NaN for a column where sigma or the error is constant."""
    mu, sigma, y = _clean(mu, sigma, y)
    err = np.abs(y - mu).reshape(len(y), -1)
    sig = sigma.reshape(len(y), -1)
    rhos = []
    for j in range(err.shape[1]):
        if np.ptp(sig[:, j]) == 0 or np.ptp(err[:, j]) == 0:
            continue
        rhos.append(stats.spearmanr(sig[:, j], err[:, j]).statistic)
    return float(np.mean(rhos)) if rhos else float("nan")


def score(mu: np.ndarray, var: np.ndarray, y: np.ndarray, levels: list[float]) -> dict:
    """Every uncertainty metric of one predictive variance (see the module docstring)."""
    sigma = np.sqrt(np.maximum(var, 0.0))
    cov95, width95 = coverage(mu, sigma, y, 0.95)
    return {"nll_n": gaussian_nll(mu, sigma, y), "crps_n": crps(mu, sigma, y),
            "coverage_95": cov95, "width_95_n": width95,
            "sigma_error_spearman": sigma_error_spearman(mu, sigma, y),
            "calibration": calibration_curve(mu, sigma, y, levels)}
