"""Gaussian mixture regression (the paper's GMR baseline, Section III.E).

A Gaussian mixture is fitted by EM (scikit-learn's ``GaussianMixture``) to the joint density of
(x, y): x the min-max normalised state s_t, y the network target in normalised units (the
increment (s_{t+h} - s_t) / its training std for ``model.target: delta``, the min-max
normalised s_{t+h} for ``absolute``). For ``delta`` this is an affine reparametrisation of the
joint density of (s_t, s_{t+h}); it keeps ``reg_covar`` meaningful, where the raw pair at 5 ms
is nearly singular (s_{t+h} ~ s_t).

Conditioning, vectorised over samples: component k gives y | x ~ N(m_k(x), C_k) with
m_k = mu_y + S_yx S_xx^-1 (x - mu_x), C_k = S_yy - S_yx S_xx^-1 S_xy, weighted by the
responsibilities w_k(x) ~ pi_k N(x; mu_x, S_xx). The predictive mean is sum_k w_k m_k and the
variance (law of total variance) sum_k w_k (diag C_k + (m_k - mean)^2), non-negative by
construction. Saved as ``gmr.npz`` (plain arrays, loaded with ``allow_pickle=False``).
"""

from __future__ import annotations

import hashlib
import time
import zipfile
from pathlib import Path

import numpy as np
from scipy.special import logsumexp

from uam_pinn.io import atomic_path, write_json
from uam_pinn.models import target as targets
from uam_pinn.models.predictor import Prediction, Predictor, read_config

FORMAT = "uam-pinn gmr v1"
ARRAYS = "gmr.npz"
_D = 12


#: ``info`` entries left out of the saved config (they differ between identical runs).
TIMING_KEYS = ("fit_time_s",)
#: config.json key of the digest of the arrays in gmr.npz (:func:`array_digest`).
DIGEST_KEY = "arrays_sha256"
_ARRAY_NAMES = ("weights", "means", "covariances", "centre", "half_range", "out_scale")


def array_digest(arrays: dict[str, np.ndarray]) -> str:
    """sha256 over each array's name, dtype, shape and C-order bytes, in name order."""
    h = hashlib.sha256()
    for name in sorted(arrays):
        a = np.ascontiguousarray(arrays[name])
        h.update(f"{name}\0{a.dtype.str}\0{a.shape}\0".encode())
        h.update(a.tobytes())
    return h.hexdigest()


class GmrPredictor(Predictor):
    """Conditional Gaussian of y given x from a fitted joint mixture.

    Args:
        weights (K,), means (K, 24), covariances (K, 24, 24): the joint mixture (normalised).
        centre, half_range: min-max scaler of the states (physical units), (12,).
        out_scale: physical size of one normalised output unit, (12,).
        target: 'delta' or 'absolute' (see module docstring).
    """

    def __init__(self, weights: np.ndarray, means: np.ndarray, covariances: np.ndarray,
                 centre: np.ndarray, half_range: np.ndarray, out_scale: np.ndarray,
                 target: str, horizon_steps: int, info: dict | None = None) -> None:
        if target not in ("delta", "absolute"):
            raise ValueError(f"GMR target {target!r}: must be 'delta' or 'absolute'")
        self.name = "gmr"
        self.horizon_steps = int(horizon_steps)
        self.weights, self.means, self.covariances = weights, means, covariances
        self.centre, self.half_range, self.out_scale = centre, half_range, out_scale
        self.target = target
        self.info = info or {}
        sxx = covariances[:, :_D, :_D]
        syx = covariances[:, _D:, :_D]
        self._chol = np.linalg.cholesky(sxx)                                  # (K, 12, 12)
        # L^-1 once per model: each step then costs one batched matrix product per component
        # (a solve per state and component took ~20 ms per rollout step of 2 x 900 states)
        self._chol_inv = np.linalg.inv(self._chol)                            # (K, 12, 12)
        self._logdet = 2.0 * np.log(np.diagonal(self._chol, axis1=1, axis2=2)).sum(axis=1)
        self._gain = np.linalg.solve(sxx, np.swapaxes(syx, 1, 2)).swapaxes(1, 2)  # S_yx S_xx^-1
        cond = covariances[:, _D:, _D:] - self._gain @ covariances[:, :_D, _D:]
        self._cond_var = np.clip(np.diagonal(cond, axis1=1, axis2=2), 0.0, None)  # (K, 12)

    def conditional(self, x: np.ndarray, chunk: int = 65536) -> tuple[np.ndarray, np.ndarray]:
        """Normalised x (N, 12) -> mean and variance of y | x, each (N, 12)."""
        means, variances = [], []
        for start in range(0, len(x), chunk):
            xc = x[start:start + chunk]
            diff = xc[:, None, :] - self.means[None, :, :_D]                  # (N, K, 12)
            diff_k = diff.transpose(1, 0, 2)                                  # (K, N, 12)
            z = diff_k @ self._chol_inv.transpose(0, 2, 1)                    # L^-1 (x - mu)
            log_p = (np.log(self.weights)[None] - 0.5 * (
                (z ** 2).sum(-1).T + self._logdet[None] + _D * np.log(2 * np.pi)))
            resp = np.exp(log_p - logsumexp(log_p, axis=1, keepdims=True))   # (N, K)
            m_k = self.means[None, :, _D:] + (
                diff_k @ self._gain.transpose(0, 2, 1)).transpose(1, 0, 2)   # (N, K, 12)
            mean = (resp[:, None, :] @ m_k)[:, 0]                             # sum_k resp m_k
            var = (resp[:, None, :] @ (self._cond_var[None] + (m_k - mean[:, None]) ** 2))[:, 0]
            means.append(mean)
            variances.append(var)
        return np.concatenate(means), np.concatenate(variances)

    def predict(self, states: np.ndarray) -> Prediction:
        s = np.asarray(states, dtype=np.float64)
        mean_n, var_n = self.conditional((s - self.centre) / self.half_range)
        return Prediction(targets.to_physical(self.target, s, mean_n, self.centre, self.out_scale),
                          var_n * self.out_scale ** 2)

    def save(self, directory: str | Path) -> None:
        directory = Path(directory)
        directory.mkdir(parents=True, exist_ok=True)
        arrays = {k: np.asarray(getattr(self, k), dtype=np.float64) for k in _ARRAY_NAMES}
        with atomic_path(directory / ARRAYS, suffix=".npz") as tmp, open(tmp, "wb") as fh:
            np.savez(fh, **arrays)
        write_json(directory / "config.json", {
            "format": FORMAT, "kind": "gmr", "target": self.target,
            "horizon_steps": self.horizon_steps, "n_components": int(len(self.weights)),
            # the fit's wall time is a measurement, not part of the model: it would make two
            # identical fits differ (it is in reports/metrics/train_baselines.json)
            **{k: v for k, v in self.info.items() if k not in TIMING_KEYS},
            DIGEST_KEY: array_digest(arrays)})

    @classmethod
    def load(cls, directory: str | Path) -> "GmrPredictor":
        config = read_config(directory)
        path = Path(directory) / ARRAYS
        try:
            with np.load(path, allow_pickle=False) as z:
                arrays = {k: z[k] for k in _ARRAY_NAMES}
        except (OSError, ValueError, KeyError, EOFError, zipfile.BadZipFile) as err:
            raise ValueError(f"{path}: cannot read GMR arrays ({err})") from None
        n = arrays["weights"].shape[0] if arrays["weights"].ndim else 0  # mixture components
        shapes = {"weights": (n,), "means": (n, 2 * _D), "covariances": (n, 2 * _D, 2 * _D),
                  "centre": (_D,), "half_range": (_D,), "out_scale": (_D,)}
        for name, want in shapes.items():
            if arrays[name].shape != want:
                raise ValueError(f"{path}: array {name} has shape {arrays[name].shape}, expected "
                                 f"{want} ({n} components of the joint 12 + 12 state density)")
        if config.get("n_components", n) != n:
            raise ValueError(f"{path}: holds {n} components, {Path(directory) / 'config.json'} "
                             f"says n_components = {config['n_components']}; the two files come "
                             "from different fits")
        _check_arrays(path, arrays, config.get(DIGEST_KEY))
        info = {k: v for k, v in config.items()
                if k not in ("format", "kind", "target", "horizon_steps", "n_components",
                             DIGEST_KEY)}
        return cls(**arrays, target=config["target"], horizon_steps=config["horizon_steps"],
                   info=info)




def _check_arrays(path: Path, arrays: dict[str, np.ndarray], stored: str | None) -> None:
    """Refuse arrays that do not hash to the digest in config.json, a config without one, or a
    NaN/inf entry (one-line ValueError naming the file)."""
    config = path.parent / "config.json"
    if stored is None:
        raise ValueError(f"{config}: no {DIGEST_KEY} (written before model files carried a "
                         "digest); retrain the model (dvc repro train_baselines)")
    if array_digest(arrays) != stored:
        raise ValueError(f"{path}: arrays do not match the digest in {config} ({DIGEST_KEY} "
                         f"{stored[:12]}...); the files are corrupt or from different fits: "
                         "restore them (dvc checkout) or retrain")
    for name in _ARRAY_NAMES:
        n_bad = int((~np.isfinite(arrays[name])).sum())
        if n_bad:
            raise ValueError(f"{path}: array {name} holds {n_bad} NaN/inf value(s); every "
                             "value must be finite (retrain)")


def fit_gmr(x: np.ndarray, y: np.ndarray, *, n_components: int, covariance_type: str,
            max_iter: int, reg_covar: float, seed: int) -> tuple[np.ndarray, np.ndarray,
                                                                    np.ndarray, dict]:
    """EM fit of the joint mixture of normalised (x, y), each (N, 12).

    Returns:
        weights (K,), means (K, 24), full covariances (K, 24, 24), and fit statistics
        (time, iterations, convergence, mean log-likelihood per sample).
    """
    from sklearn.mixture import GaussianMixture

    data = np.hstack([x, y])
    gm = GaussianMixture(n_components=n_components, covariance_type=covariance_type,
                         max_iter=max_iter, reg_covar=reg_covar, random_state=seed)
    t0 = time.perf_counter()
    gm.fit(data)
    fit_s = time.perf_counter() - t0
    cov = gm.covariances_
    if covariance_type == "diag":
        cov = np.stack([np.diag(c) for c in cov])
    info = {"fit_time_s": fit_s, "n_iter": int(gm.n_iter_), "converged": bool(gm.converged_),
            "mean_log_likelihood": float(gm.score(data)), "n_samples": int(len(data)),
            "covariance_type": covariance_type, "reg_covar": reg_covar}
    return gm.weights_.astype(np.float64), gm.means_.astype(np.float64), cov.astype(np.float64), info
