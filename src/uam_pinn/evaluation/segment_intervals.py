"""Paired bootstrap intervals of one-step scores over test segments, pooled over seeds.

The one-step scores (``mse_n``, ``rmse_n``, ``mae_n``: normalised error = error / training
half-range, averaged over pairs and the 12 states) are compared between two models on the same
test pairs. Pairs of one segment are correlated, so the resampling unit is the segment
(``bootstrap.paired_interval``). The inputs are the per-segment summaries the evaluation writes
(``onestep.segment_errors``: segment ids, pairs per segment ``n``, mean squared ``se_n`` and
absolute ``ae_n`` normalised error). Each segment's mean is repeated ``n`` times, so the
full-sample statistic equals the pooled score of the evaluation exactly.

Several training seeds of one model are pooled by averaging, segment by segment, their
summaries (the same test segments); the interval then covers the sampling of segments for the
seed-averaged model, and the spread across seeds is reported beside it.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np

from uam_pinn.evaluation.bootstrap import (
    Interval,
    MeanThen,
    paired_interval,
    paired_ratio_interval,
)

#: score -> (per-segment summary it is built from, statistic over the pairs).
METRICS = {"mse_n": ("se_n", np.mean), "rmse_n": ("se_n", MeanThen(np.sqrt)),
           "mae_n": ("ae_n", np.mean)}


def _check_metric(metric: str) -> None:
    if metric not in METRICS:
        raise ValueError(f"metric {metric!r}: must be one of {', '.join(METRICS)}")


def _expanded(seg: dict, key: str) -> tuple[np.ndarray, np.ndarray]:
    n = np.asarray(seg["n"], dtype=np.int64)
    return np.repeat(np.asarray(seg[key], dtype=np.float64), n), np.repeat(seg["segment_id"], n)


def _aligned(a: dict, b: dict) -> None:
    if list(a["segment_id"]) != list(b["segment_id"]) or list(a["n"]) != list(b["n"]):
        raise ValueError("per-segment errors of two models are not on the same test pairs "
                         "(segment ids or pair counts differ)")


def score(seg: dict, metric: str) -> float:
    """The pooled score of one model from its per-segment summary."""
    _check_metric(metric)
    key, stat = METRICS[metric]
    values, _ = _expanded(seg, key)
    return float(stat(values))


def interval(a: dict, b: dict, metric: str, ratio: bool = False, n_boot: int = 1000,
             seed: int = 0) -> Interval:
    """Interval of score(a) - score(b), or score(a) / score(b) with ``ratio`` (lower is better
    for every metric here: a negative difference or a ratio below 1 favours ``a``)."""
    _check_metric(metric)
    _aligned(a, b)
    key, stat = METRICS[metric]
    va, groups = _expanded(a, key)
    vb, _ = _expanded(b, key)
    fn = paired_ratio_interval if ratio else paired_interval
    return fn(va, vb, groups, stat=stat, n_boot=n_boot, seed=seed)


def pool_seeds(per_seed: Sequence[dict]) -> dict:
    """One model's per-segment summary averaged over its training seeds (same segments)."""
    if not per_seed:
        raise ValueError("no seed to pool")
    first = per_seed[0]
    for other in per_seed[1:]:
        _aligned(first, other)
    return {"segment_id": list(first["segment_id"]), "n": list(first["n"]),
            **{k: np.mean([np.asarray(s[k], dtype=np.float64) for s in per_seed], axis=0).tolist()
               for k in ("se_n", "ae_n")}}
