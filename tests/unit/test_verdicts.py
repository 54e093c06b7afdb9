"""Claim rules on crafted intervals (model minus other; lower is better unless stated)."""

from __future__ import annotations

import pytest

from uam_pinn.evaluation.bootstrap import Interval
from uam_pinn.evaluation.verdicts import beats, relative_reduction_at_least

BETTER = Interval(-5.0, -8.0, -2.0)
WORSE = Interval(4.0, 1.0, 7.0)
ZERO = Interval(-1.0, -3.0, 2.0)


def test_beats_holds_only_with_everything():
    v = beats(BETTER, BETTER, n_seeds=3, trained=True)
    assert v.label == "holds"
    assert beats(BETTER, BETTER, n_seeds=1, trained=False).label == "holds"


def test_beats_needs_three_seeds_for_a_trained_model():
    v = beats(BETTER, BETTER, n_seeds=1, trained=True)
    assert v.label == "inconclusive" and v.reason == "1 seed; needs >= 3"


def test_beats_needs_the_best_naive_baseline():
    for naive in (ZERO, WORSE):
        v = beats(BETTER, naive, n_seeds=5, trained=True)
        assert v.label == "inconclusive" and "naive" in v.reason


def test_beats_interval_with_zero_and_against():
    v = beats(ZERO, BETTER, n_seeds=5, trained=True)
    assert v.label == "inconclusive" and "includes zero" in v.reason
    assert beats(WORSE, BETTER, n_seeds=5, trained=True).label == "does not hold"
    nan = Interval(float("nan"), float("nan"), float("nan"))
    assert beats(nan, BETTER, n_seeds=5, trained=True).label == "inconclusive"


def test_beats_higher_is_better_flips():
    assert beats(WORSE, WORSE, n_seeds=3, trained=True, lower_is_better=False).label == "holds"
    assert beats(BETTER, WORSE, n_seeds=3, trained=True,
                 lower_is_better=False).label == "does not hold"


def test_relative_reduction():
    assert relative_reduction_at_least(Interval(0.7, 0.6, 0.78), 0.2, 3, True).label == "holds"
    assert relative_reduction_at_least(Interval(0.9, 0.85, 0.95), 0.2, 3,
                                       True).label == "does not hold"
    v = relative_reduction_at_least(Interval(0.8, 0.7, 0.9), 0.2, 3, True)
    assert v.label == "inconclusive" and "straddles" in v.reason
    v = relative_reduction_at_least(Interval(0.7, 0.6, 0.78), 0.2, 2, True)
    assert v.label == "inconclusive" and "2 seeds" in v.reason
    with pytest.raises(ValueError):
        relative_reduction_at_least(Interval(0.7, 0.6, 0.78), 20.0, 3, True)
