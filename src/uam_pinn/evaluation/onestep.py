"""One-step evaluation of any ``Predictor``: point errors, uncertainty, physics consistency.

Pairs (s_t, s_{t+h}) are taken inside each test (or OOD) segment, every ``stride`` samples, never
across a boundary. Point errors are given in the paper's normalised units (min-max scaler of the
training split: error / half-range) and in physical units; the position error is the Euclidean
NED distance (ft). Physics consistency is the finite-difference residual of Eqs. 1-6 on the
predicted state, the same for every model (no gradients needed):

    r = (s_hat - s_t) / h - (s_dot(t) + EoM(s_hat, F(t+h))) / 2     on u, v, w and p, q, r,

divided by the training std of each derivative and reported as RMS (dimensionless). The
recorded next state gives the reference value: sensor noise on the recorded states makes it
non-zero.

Inputs are measured states; point and uncertainty scores are against the true next state
(``<state>_true``). The point scores against the measured next state are kept as a secondary,
labelled entry (``point_measured``): at 5 ms they are dominated by the sensor noise of the target.
"""

from __future__ import annotations

import time
from dataclasses import dataclass

import numpy as np
import pandas as pd

from uam_pinn.data.pairs import pair_starts
from uam_pinn.data.schema import FORCES_MOMENTS, STATE_DOTS, STATES, TRUE_STATES, UNITS
from uam_pinn.evaluation import uncertainty
from uam_pinn.models.pinn import ROT, TRANS, trapezoid_residual
from uam_pinn.models.predictor import Prediction, Predictor
from uam_pinn.physics.eom import RigidBody

EVAL_COLUMNS = ("segment_id", "t", "regime") + STATES + TRUE_STATES + STATE_DOTS + FORCES_MOMENTS


@dataclass(frozen=True)
class EvalPairs:
    """One-step evaluation pairs, physical units; arrays (N, .) and labels (N,)."""

    s_t: np.ndarray
    s_next: np.ndarray  # measured
    s_next_true: np.ndarray
    sdot_t: np.ndarray
    fm_next: np.ndarray
    segment_id: np.ndarray
    t: np.ndarray
    regime: np.ndarray

    def __len__(self) -> int:
        return len(self.s_t)


def eval_pairs(df: pd.DataFrame, horizon_steps: int, stride: int) -> EvalPairs:
    """Pairs every ``stride`` samples of each segment (rows contiguous, in time order)."""
    parts: dict[str, list] = {k: [] for k in EvalPairs.__dataclass_fields__}
    for _, sid, seg, i in pair_starts(df, horizon_steps, stride):
        s = seg[list(STATES)].to_numpy(np.float64)
        parts["s_t"].append(s[i])
        parts["s_next"].append(s[i + horizon_steps])
        parts["s_next_true"].append(seg[list(TRUE_STATES)].to_numpy(np.float64)[i + horizon_steps])
        parts["sdot_t"].append(seg[list(STATE_DOTS)].to_numpy(np.float64)[i])
        parts["fm_next"].append(seg[list(FORCES_MOMENTS)].to_numpy(np.float64)[i + horizon_steps])
        parts["segment_id"].append(np.full(len(i), sid))
        parts["t"].append(seg["t"].to_numpy()[i])
        parts["regime"].append(seg["regime"].astype(str).to_numpy()[i])
    return EvalPairs(**{k: np.concatenate(v) for k, v in parts.items()})


def point_metrics(mean: np.ndarray, truth: np.ndarray, half_range: np.ndarray) -> dict:
    """MSE/RMSE/MAE normalised (overall = mean over the 12 states) and per state."""
    err = mean - truth
    err_n = err / half_range
    per_state = {}
    for j, name in enumerate(STATES):
        e, en = err[:, j], err_n[:, j]
        per_state[name] = {"mse_n": float(np.mean(en ** 2)), "rmse_n": float(np.sqrt(np.mean(en ** 2))),
                           "mae_n": float(np.mean(np.abs(en))), "rmse": float(np.sqrt(np.mean(e ** 2))),
                           "mae": float(np.mean(np.abs(e))), "unit": UNITS[name]}
    pos = np.linalg.norm(err[:, :3], axis=1)
    return {"mse_n": float(np.mean(err_n ** 2)), "rmse_n": float(np.sqrt(np.mean(err_n ** 2))),
            "mae_n": float(np.mean(np.abs(err_n))), "position_error_ft_mean": float(pos.mean()),
            "position_error_ft_rms": float(np.sqrt(np.mean(pos ** 2))), "per_state": per_state}


def segment_errors(mean: np.ndarray, truth: np.ndarray, half_range: np.ndarray,
                   segment_id: np.ndarray) -> dict:
    """Per-segment one-step errors, normalised (error / half-range), for the paired bootstrap
    over segments (``evaluation.segment_intervals``): for each segment, in order of first
    appearance, its id, its number of pairs ``n``, and the mean over its pairs and the 12
    states of the squared (``se_n``) and absolute (``ae_n``) normalised error. The pooled
    ``mse_n`` of ``point_metrics`` is the ``n``-weighted mean of ``se_n``."""
    err_n = (mean - truth) / half_range
    ids, first, codes = np.unique(segment_id, return_index=True, return_inverse=True)
    order = np.argsort(first)  # segments in the order the pairs list them
    n = np.bincount(codes, minlength=len(ids))
    se = np.bincount(codes, weights=np.mean(err_n ** 2, axis=1), minlength=len(ids)) / n
    ae = np.bincount(codes, weights=np.mean(np.abs(err_n), axis=1), minlength=len(ids)) / n
    return {"segment_id": [int(i) for i in ids[order]], "n": [int(k) for k in n[order]],
            "se_n": [float(v) for v in se[order]], "ae_n": [float(v) for v in ae[order]]}


def physics_residual(s_t: np.ndarray, s_hat: np.ndarray, sdot_t: np.ndarray,
                     fm_next: np.ndarray, horizon_s: float, body: RigidBody,
                     deriv_std: np.ndarray) -> dict:
    """RMS of the scaled finite-difference EoM residual (module docstring)."""
    res = trapezoid_residual(s_t, s_hat, sdot_t, fm_next, horizon_s, body) / deriv_std
    return {"rms_trans": float(np.sqrt(np.mean(res[:, TRANS] ** 2))),
            "rms_rot": float(np.sqrt(np.mean(res[:, ROT] ** 2)))}


def uncertainty_metrics(pred: Prediction, truth: np.ndarray, half_range: np.ndarray,
                        levels: list[float]) -> dict:
    """Scores of the combined, aleatoric and epistemic variances (those the model has)."""
    mu, y = pred.mean / half_range, truth / half_range
    out = {}
    for kind, var in (("combined", pred.total_var), ("aleatoric", pred.aleatoric_var),
                      ("epistemic", pred.epistemic_var)):
        if var is not None:
            out[kind] = uncertainty.score(mu, var / half_range ** 2, y, levels)
    return out


def sigma_profile(pred: Prediction, pairs: EvalPairs, half_range: np.ndarray) -> dict:
    """Where the combined sigma is large: mean normalised sigma per regime, and the ratio of
    its mean over the top decile of |body acceleration| to that over the bottom half."""
    sigma = np.sqrt(pred.total_var) / half_range
    per_sample = sigma.mean(axis=1)
    by_regime = {str(r): float(per_sample[pairs.regime == r].mean())
                 for r in np.unique(pairs.regime)}
    accel = np.linalg.norm(pairs.sdot_t[:, TRANS], axis=1)
    hi, lo = per_sample[accel >= np.quantile(accel, 0.9)], per_sample[accel <= np.median(accel)]
    return {"sigma_by_regime": by_regime, "sigma_accel_ratio": float(hi.mean() / lo.mean())}


def evaluate_model(model: Predictor, pairs: EvalPairs, half_range: np.ndarray,
                   deriv_std: np.ndarray, body: RigidBody, dt_s: float,
                   levels: list[float]) -> tuple[dict, Prediction]:
    """All one-step metrics of one model on one split, and its prediction."""
    model.predict(pairs.s_t[:64])  # warm-up (first torch call, allocations) outside the timing
    t0 = time.perf_counter()
    pred = model.predict(pairs.s_t)
    elapsed = time.perf_counter() - t0
    out = {"predict_time_s": elapsed, "predict_us_per_sample": 1e6 * elapsed / len(pairs),
           "point": point_metrics(pred.mean, pairs.s_next_true, half_range),
           "point_measured": point_metrics(pred.mean, pairs.s_next, half_range),
           "per_segment": segment_errors(pred.mean, pairs.s_next_true, half_range,
                                         pairs.segment_id),
           "physics": physics_residual(pairs.s_t, pred.mean, pairs.sdot_t, pairs.fm_next,
                                       model.horizon_steps * dt_s, body, deriv_std)}
    if pred.probabilistic:
        out["uncertainty"] = uncertainty_metrics(pred, pairs.s_next_true, half_range, levels)
        out.update(sigma_profile(pred, pairs, half_range))
    return out, pred
