"""Scores of predicted conflict probabilities against realised outcomes.

p: (N,) predicted probabilities in [0, 1]; y: (N,) realised outcomes (bool or 0/1).

- Brier score: mean (p - y)^2 (0 perfect; 0.25 for always 0.5).
- Log score: mean negative log-likelihood -[y log p + (1 - y) log(1 - p)], nats, with p clipped
  to [eps, 1 - eps] (eps = 1e-4 by default) so one confident miss costs at most -log(eps)
  = 9.2 nats instead of infinity; lower is better.
- Reliability diagram: equal-width bins of p; per bin the count, mean p, observed frequency
  and its Wilson score interval (``level``); ``reliability_gap`` is observed minus predicted.
- ROC AUC (scikit-learn), None when only one class occurs.
- False-alert rate at a detection level: alert when p >= threshold, with the highest threshold
  that detects at least ``detection`` of the realised conflicts; reported as the false-positive
  rate FP / (FP + TN) (alerts on pairs that stayed separated, per such pair) and the false
  discovery ratio FP / (TP + FP) (share of alerts that were false).
"""

from __future__ import annotations

from dataclasses import asdict, dataclass

import numpy as np
from scipy.stats import norm
from sklearn.metrics import roc_auc_score


def _check(p, y) -> tuple[np.ndarray, np.ndarray]:
    p = np.asarray(p, dtype=np.float64).reshape(-1)
    y = np.asarray(y).reshape(-1).astype(np.float64)
    if p.shape != y.shape or p.size == 0:
        raise ValueError(f"p and y must be equal non-empty vectors, got {p.shape} {y.shape}")
    if np.any(~np.isfinite(p)) or np.any((p < 0) | (p > 1)):
        raise ValueError("probabilities must be finite and in [0, 1]")
    if np.any((y != 0) & (y != 1)):
        raise ValueError("outcomes must be 0/1")
    return p, y


def brier(p, y) -> float:
    """Mean squared difference of probability and outcome."""
    p, y = _check(p, y)
    return float(np.mean((p - y) ** 2))


def log_score(p, y, eps: float = 1e-4) -> float:
    """Mean negative log-likelihood (nats), p clipped to [eps, 1 - eps]."""
    p, y = _check(p, y)
    p = np.clip(p, eps, 1 - eps)
    return float(-np.mean(y * np.log(p) + (1 - y) * np.log1p(-p)))


def wilson(k: np.ndarray, n: np.ndarray, level: float = 0.95) -> tuple[np.ndarray, np.ndarray]:
    """Wilson score interval of a binomial proportion k / n (NaN where n = 0)."""
    k, n = np.asarray(k, dtype=np.float64), np.asarray(n, dtype=np.float64)
    z = norm.ppf(0.5 + level / 2)
    with np.errstate(invalid="ignore", divide="ignore"):
        ph = k / n
        centre = (ph + z**2 / (2 * n)) / (1 + z**2 / n)
        half = z * np.sqrt(ph * (1 - ph) / n + z**2 / (4 * n**2)) / (1 + z**2 / n)
    return centre - half, centre + half


@dataclass(frozen=True)
class ReliabilityBin:
    lo: float
    hi: float
    count: int
    mean_p: float | None
    observed: float | None
    ci_lo: float | None
    ci_hi: float | None

    @property
    def gap(self) -> float | None:
        return None if self.count == 0 else self.observed - self.mean_p


def reliability(p, y, n_bins: int = 10, level: float = 0.95) -> list[ReliabilityBin]:
    """Equal-width bins of p on [0, 1] (the last closed), with Wilson intervals."""
    p, y = _check(p, y)
    edges = np.linspace(0, 1, n_bins + 1)
    idx = np.clip(np.searchsorted(edges, p, side="right") - 1, 0, n_bins - 1)
    out = []
    for b in range(n_bins):
        m = idx == b
        c = int(m.sum())
        if c == 0:
            out.append(ReliabilityBin(edges[b], edges[b + 1], 0, None, None, None, None))
            continue
        lo, hi = wilson(y[m].sum(), c, level)
        out.append(ReliabilityBin(float(edges[b]), float(edges[b + 1]), c, float(p[m].mean()),
                                  float(y[m].mean()), float(lo), float(hi)))
    return out


def roc_auc(p, y) -> float | None:
    p, y = _check(p, y)
    if y.min() == y.max():
        return None
    return float(roc_auc_score(y, p))


@dataclass(frozen=True)
class AlertRates:
    threshold: float | None
    detection: float | None
    false_positive_rate: float | None
    false_discovery: float | None


def false_alert_at_detection(p, y, detection: float = 0.9) -> AlertRates:
    """Alert on p >= t with the largest t detecting >= ``detection`` of the conflicts."""
    p, y = _check(p, y)
    pos, neg = y == 1, y == 0
    if not pos.any():
        return AlertRates(None, None, None, None)
    # the k-th largest conflict probability, k = ceil(detection * n_pos): all p >= it alert
    k = int(np.ceil(detection * pos.sum() - 1e-9))
    t = float(np.sort(p[pos])[::-1][max(k, 1) - 1])
    alert = p >= t
    tp, fp = int((alert & pos).sum()), int((alert & neg).sum())
    fpr = fp / int(neg.sum()) if neg.any() else None
    return AlertRates(t, tp / int(pos.sum()), fpr, fp / (tp + fp))


def score_all(p, y, n_bins: int = 10, level: float = 0.95, detection: float = 0.9,
              min_bin_count: int = 30) -> dict:
    """Every score as a JSON-ready dict, with the largest |gap| over bins holding at least
    ``min_bin_count`` pairs (the issue's reliability target)."""
    p, y = _check(p, y)
    bins = reliability(p, y, n_bins, level)
    gaps = [abs(b.gap) for b in bins if b.count >= min_bin_count]
    return {"n": int(p.size), "n_conflicts": int(y.sum()), "base_rate": float(y.mean()),
            "brier": brier(p, y), "log_score": log_score(p, y), "roc_auc": roc_auc(p, y),
            "alerts": asdict(false_alert_at_detection(p, y, detection)),
            "max_reliability_gap": max(gaps) if gaps else None,
            "reliability": [{**asdict(b), "gap": b.gap} for b in bins]}
