"""Recursive rollouts: a model fed its own predictions over a whole segment.

From the first recorded state of each segment, every member of a model advances its own state
(``Predictor.step``): member m's next input is member m's previous output. The rollout mean is
the average over members and its band is mean +/- z * std over members, i.e. the spread of the
member trajectories (epistemic). The per-step aleatoric variance is not propagated: the recorded
states carry sensor noise that does not accumulate, so sampling it at every step would turn
measurement noise into a random walk. Single-path models (NN, GMR mean, naive) have no band.

A member whose state becomes non-finite stays non-finite; a segment counts as diverged when its
rollout mean is non-finite at the last step.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import pandas as pd
from tqdm import tqdm

from uam_pinn.data.schema import STATES, TRUE_STATES
from uam_pinn.evaluation.uncertainty import interval_z
from uam_pinn.models.predictor import Predictor


@dataclass(frozen=True)
class Rollout:
    """Rollout of N segments over K model steps (index k is time k * h * dt).

    Attributes:
        mean: (N, K + 1, 12) member-mean trajectory, physical units.
        std: (N, K + 1, 12) std over members (None for single-path models).
    """

    mean: np.ndarray
    std: np.ndarray | None


def rollout(model: Predictor, s0: np.ndarray, n_steps: int, progress: bool = False) -> Rollout:
    """Advance (N, 12) initial states ``n_steps`` model steps with every member."""
    m = model.n_members
    s0 = np.asarray(s0, dtype=np.float64)
    states = np.broadcast_to(s0, (m, *s0.shape)).copy()
    mean = np.empty((s0.shape[0], n_steps + 1, s0.shape[1]))
    std = np.empty_like(mean) if m > 1 else None
    mean[:, 0] = states.mean(axis=0)
    if std is not None:
        std[:, 0] = 0.0
    with np.errstate(all="ignore"):
        for k in tqdm(range(1, n_steps + 1), desc=f"rollout {model.name}", unit="step",
                      disable=not progress, mininterval=2.0):
            states = np.asarray(model.step(states), dtype=np.float64)
            states[~np.all(np.isfinite(states), axis=-1)] = np.nan
            mean[:, k] = states.mean(axis=0)
            if std is not None:
                std[:, k] = states.std(axis=0)
    return Rollout(mean, std)


def segment_starts_and_truth(df: pd.DataFrame, n_segments: int = 0
                             ) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """First measured state, the true trajectory (S, T, 12), segment ids and regimes of the
    first ``n_segments`` segments by id (0 = all). Segments are cut to the shortest length."""
    groups = list(df.groupby("segment_id", sort=True))
    if n_segments:
        groups = groups[:n_segments]
    length = min(len(g) for _, g in groups)
    truth = np.stack([g[list(TRUE_STATES)].to_numpy(np.float64)[:length] for _, g in groups])
    s0 = np.stack([g[list(STATES)].to_numpy(np.float64)[0] for _, g in groups])
    ids = np.array([sid for sid, _ in groups])
    regimes = np.array([str(g["regime"].iloc[0]) for _, g in groups])
    return s0, truth, ids, regimes


def horizon_metrics(roll: Rollout, truth: np.ndarray, horizon_steps: int, dt_s: float,
                    horizons_s: list[float], level: float = 0.95) -> dict:
    """Position error (ft) and band coverage at each horizon that fits in the segment.

    Args:
        truth: (N, T, 12) recorded states; rollout step k compares with sample k * horizon_steps.
    """
    z = interval_z(level)
    out = {"position_error_ft_median": {}, "position_error_ft_mean": {}}
    if roll.std is not None:
        out["band_coverage_95"] = {}
    for h in horizons_s:
        k = int(round(h / (horizon_steps * dt_s)))
        if k < 1 or k >= roll.mean.shape[1] or k * horizon_steps >= truth.shape[1]:
            continue
        err = roll.mean[:, k, :3] - truth[:, k * horizon_steps, :3]
        dist = np.linalg.norm(err, axis=1)
        dist = np.where(np.isfinite(dist), dist, np.inf)
        key = f"{h:g}"
        out["position_error_ft_median"][key] = float(np.median(dist))
        finite = dist[np.isfinite(dist)]
        out["position_error_ft_mean"][key] = float(finite.mean()) if len(finite) else float("inf")
        if roll.std is not None:
            inside = np.abs(err) <= z * roll.std[:, k, :3]
            out["band_coverage_95"][key] = float(np.mean(inside))
    out["diverged"] = int(np.sum(~np.all(np.isfinite(roll.mean[:, -1]), axis=-1)))
    return out


def final_position_error(roll: Rollout, truth: np.ndarray, horizon_steps: int) -> np.ndarray:
    """(N,) position error (ft) at the last rollout step that has a recorded sample."""
    k = min(roll.mean.shape[1] - 1, (truth.shape[1] - 1) // horizon_steps)
    d = np.linalg.norm(roll.mean[:, k, :3] - truth[:, k * horizon_steps, :3], axis=1)
    return np.where(np.isfinite(d), d, np.inf)
