"""The seed pooling of benchmarks/forecast_seeds.py: several seeds' forecasts scored as one
set, bootstrapped by whole segments, and its "no worse" rule."""

from __future__ import annotations

import sys
from pathlib import Path

import numpy as np
import pytest

sys.path.insert(0, str(Path(__file__).resolve().parents[2] / "benchmarks"))
import forecast_seeds as fs  # noqa: E402

from uam_pinn.evaluation import forecasts as fcs  # noqa: E402
from uam_pinn.evaluation.bootstrap import Interval  # noqa: E402
from uam_pinn.evaluation.forecast_metrics import Envelope  # noqa: E402
from uam_pinn.evaluation.protocol import ProtocolConfig  # noqa: E402
from uam_pinn.models.kinematic import Forecast  # noqa: E402

H = (1.0, 5.0)
SETTINGS = fcs.ForecastSettings(protocol=ProtocolConfig(horizons_s=H), n_boot=200)


def _origins(n_seg: int = 6, per_seg: int = 5) -> fcs.OriginSet:
    n = n_seg * per_seg
    truth = np.zeros((n, len(H), 12))
    truth[:, :, 0] = np.arange(n)[:, None] * 10.0
    return fcs.OriginSet(history=np.zeros((n, 2, 12)), truth=truth,
                         truth_vel_ned=np.zeros((n, len(H), 3)),
                         segment_ids=np.repeat(np.arange(n_seg), per_seg),
                         origin_index=np.tile(np.arange(per_seg), n_seg),
                         regime=np.full(n, "", dtype=object), accel=np.zeros(n))


def _fc(origins: fcs.OriginSet, offset_ft: float, var: float | None = None) -> Forecast:
    pos = origins.truth[..., 0:3].copy()
    pos[..., 1] += offset_ft
    return Forecast(pos, None if var is None else np.full(pos.shape, var))


def test_pooled_split_stacks_the_seeds_and_keeps_their_errors() -> None:
    """Seed errors of 1 ft and 3 ft: the pooled median is their median over both seeds (2 ft,
    every origin counted once per seed); the baseline, the same in every seed, keeps its
    median; the pooled set has twice the forecasts, grouped by the same segments."""
    o = _origins()
    seeds = [{"constant_velocity": _fc(o, 10.0), "model": _fc(o, e, var=1.0)} for e in (1.0, 3.0)]
    pooled = fs.pooled_split(o, seeds, Envelope(max_speed_fps=1e4), SETTINGS)
    sc = pooled.scores["model"]
    assert sc.pos_error.shape == (2 * len(o), len(H))
    np.testing.assert_array_equal(sc.segment_ids, np.tile(o.segment_ids, 2))
    assert sc.horizons[0].pos_err_median_ft == pytest.approx(2.0)
    assert sc.horizons[0].n == 2 * len(o)
    assert pooled.scores["constant_velocity"].horizons[1].pos_err_median_ft == pytest.approx(10.0)
    assert pooled.n_origins == len(o) and pooled.n_segments == 6
    # the interval of model minus constant velocity is about the pooled difference, -8 ft
    iv = fcs.interval_vs(pooled, "model", "constant_velocity", 0, SETTINGS)
    assert iv.estimate == pytest.approx(-8.0) and iv.hi < 0


def test_pooled_forecast_drops_a_variance_one_seed_lacks() -> None:
    o = _origins()
    both = fs.pooled_forecast([_fc(o, 1.0, var=1.0), _fc(o, 2.0, var=2.0)])
    assert both.pos_var.shape == (2 * len(o), len(H), 3)
    assert fs.pooled_forecast([_fc(o, 1.0, var=1.0), _fc(o, 2.0)]).pos_var is None


@pytest.mark.parametrize(("lo", "hi", "label"), [(-2.0, -0.5, "holds"), (-1.0, 0.5, "inconclusive"),
                                                 (0.2, 1.0, "does not hold")])
def test_not_worse_reads_the_difference_interval(lo: float, hi: float, label: str) -> None:
    assert fs.not_worse(Interval((lo + hi) / 2, lo, hi)).label == label


def test_targets_need_three_seeds_to_hold() -> None:
    """The same pooled forecasts: a target met with 3 seeds reads 'holds', with 2 seeds
    'inconclusive' (a trained model's claim needs 3); one missed reads 'does not hold'
    either way."""
    o = _origins()
    seeds = [{"constant_velocity": _fc(o, 10.0), "imm": _fc(o, 10.0),
              "forecaster": _fc(o, 1.0, var=1.0)} for _ in range(3)]
    pooled = {"test": fs.pooled_split(o, seeds, Envelope(max_speed_fps=1e4), SETTINGS)}
    by_n = {n: {t["target"]: t for t in fs.targets(pooled, list(H), SETTINGS, n)} for n in (2, 3)}
    key = "median error <= 0.7 x constant velocity's at 5 s"
    assert by_n[3][key]["verdict"] == "holds"
    assert by_n[2][key]["verdict"] == "inconclusive" and "needs >= 3" in by_n[2][key]["reason"]
    cov = "95 % coverage per axis within [0.93, 0.97] at every horizon"
    assert by_n[3][cov]["verdict"] == by_n[2][cov]["verdict"] == "does not hold"
