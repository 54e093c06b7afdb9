"""Claim rules: pure functions from bootstrap intervals to a verdict (docs/design.md,
"Evaluation protocol" and "Honesty rules for results").

Intervals are of model minus other (``bootstrap.paired_interval``) or of model over other
(``bootstrap.paired_ratio_interval``), for a metric where lower is better unless stated
(errors in ft, CRPS, NLL). A claim about a trained model needs at least ``MIN_SEEDS`` seeds;
"beats" also requires beating the best naive baseline.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Literal

from uam_pinn.evaluation.bootstrap import Interval

#: Seeds a claim about a trained model needs.
MIN_SEEDS = 3

Label = Literal["holds", "does not hold", "inconclusive"]
HOLDS: Label = "holds"
DOES_NOT_HOLD: Label = "does not hold"
INCONCLUSIVE: Label = "inconclusive"


@dataclass(frozen=True)
class Verdict:
    """A claim's label and the reason for it (one line, for the report)."""

    label: Label
    reason: str


def _finite(iv: Interval) -> bool:
    return all(math.isfinite(v) for v in (iv.estimate, iv.lo, iv.hi))


def _favours(iv: Interval, lower_is_better: bool) -> bool:
    """The difference interval excludes zero in the model's favour."""
    return iv.hi < 0.0 if lower_is_better else iv.lo > 0.0


def _against(iv: Interval, lower_is_better: bool) -> bool:
    return iv.lo > 0.0 if lower_is_better else iv.hi < 0.0


def _seeds_reason(n_seeds: int, trained: bool) -> str | None:
    if trained and n_seeds < MIN_SEEDS:
        return f"{n_seeds} seed{'' if n_seeds == 1 else 's'}; needs >= {MIN_SEEDS}"
    return None


def _fmt(iv: Interval) -> str:
    return f"{iv.estimate:.4g} [{iv.lo:.4g}, {iv.hi:.4g}]"


def beats(model_vs_other: Interval, model_vs_best_naive: Interval, n_seeds: int,
          trained: bool, lower_is_better: bool = True) -> Verdict:
    """Whether the model beats another model.

    "holds" only if the interval of model minus other excludes zero in the model's favour,
    the model also beats the best naive baseline (its interval excludes zero in the model's
    favour) and, for a trained model, ``n_seeds >= MIN_SEEDS``. "does not hold" when the
    interval against the other excludes zero against the model. Otherwise "inconclusive".

    Args:
        model_vs_other: interval of stat(model) - stat(other).
        model_vs_best_naive: interval of stat(model) - stat(best naive baseline).
        n_seeds: seeds the model's numbers pool.
        trained: whether the model is trained (seed rule applies).
        lower_is_better: the metric's direction.
    """
    if not _finite(model_vs_other):
        return Verdict(INCONCLUSIVE, f"interval not finite: {_fmt(model_vs_other)}")
    if _against(model_vs_other, lower_is_better):
        return Verdict(DOES_NOT_HOLD, f"interval excludes zero against the model: "
                                      f"{_fmt(model_vs_other)}")
    if not _favours(model_vs_other, lower_is_better):
        return Verdict(INCONCLUSIVE, f"interval includes zero: {_fmt(model_vs_other)}")
    if not (_finite(model_vs_best_naive) and _favours(model_vs_best_naive, lower_is_better)):
        return Verdict(INCONCLUSIVE, f"does not beat the best naive baseline: "
                                     f"{_fmt(model_vs_best_naive)}")
    seeds = _seeds_reason(n_seeds, trained)
    if seeds:
        return Verdict(INCONCLUSIVE, seeds)
    return Verdict(HOLDS, f"interval excludes zero in the model's favour: "
                          f"{_fmt(model_vs_other)}; beats the best naive baseline")


def relative_reduction_at_least(ratio: Interval, target: float, n_seeds: int, trained: bool
                                ) -> Verdict:
    """Whether stat(model) is at least ``target`` (a fraction: 0.2 = 20 %) lower than
    stat(other), from the interval of the ratio stat(model) / stat(other) (lower is better).

    "holds" when the whole interval is at or below ``1 - target`` (and the seed rule is met),
    "does not hold" when the whole interval is above it, otherwise "inconclusive".
    """
    if not 0.0 < target < 1.0:
        raise ValueError(f"target reduction {target}: must be in (0, 1)")
    bound = 1.0 - target
    if not _finite(ratio):
        return Verdict(INCONCLUSIVE, f"ratio interval not finite: {_fmt(ratio)}")
    if ratio.lo > bound:
        return Verdict(DOES_NOT_HOLD, f"ratio {_fmt(ratio)} is above {bound:.3g}: the "
                                      f"reduction is under {target:.0%}")
    if ratio.hi > bound:
        return Verdict(INCONCLUSIVE, f"ratio interval {_fmt(ratio)} straddles {bound:.3g}")
    seeds = _seeds_reason(n_seeds, trained)
    if seeds:
        return Verdict(INCONCLUSIVE, seeds)
    return Verdict(HOLDS, f"ratio {_fmt(ratio)} <= {bound:.3g}: at least {target:.0%} lower")
