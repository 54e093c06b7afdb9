"""The failure analysis of benchmarks/forecast_failures.py: the plan offset at an origin, the
error table by offset bin and the list of diverged forecasts, on hand-made cases."""

from __future__ import annotations

import sys
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[2] / "benchmarks"))
import forecast_failures as ff  # noqa: E402

from uam_pinn.evaluation import forecasts as fcs  # noqa: E402


def _origins(pos: np.ndarray, plan0: np.ndarray, segs: list[int]) -> fcs.OriginSet:
    n = len(pos)
    history = np.zeros((n, 3, 12))
    history[:, -1, 0:3] = pos
    history[:, 0, 0:3] = pos + 1000.0  # an older sample: must not matter
    plan = np.zeros((n, 4, 12))
    plan[:, 0, 0:3] = plan0
    plan[:, 1:, 0:3] = plan0[:, None] + 500.0  # later plan samples: must not matter
    return fcs.OriginSet(history=history, truth=np.zeros((n, 2, 12)),
                         truth_vel_ned=np.zeros((n, 2, 3)), segment_ids=np.array(segs),
                         origin_index=np.arange(n), regime=np.array(["hover"] * n, dtype=object),
                         accel=np.zeros(n), plan=plan)


def test_plan_offset_is_the_distance_to_the_plan_at_the_origin_only() -> None:
    pos = np.array([[0.0, 0.0, 0.0], [100.0, -50.0, -300.0]])
    plan0 = pos + np.array([[3.0, 4.0, 0.0], [0.0, 0.0, 12.0]])
    np.testing.assert_allclose(ff.plan_offset_ft(_origins(pos, plan0, [0, 1])), [5.0, 12.0])


def test_offset_table_bins_counts_and_medians() -> None:
    offset = np.array([1.0, 2.0, 4.0, 10.0, 60.0, 70.0])
    segs = np.array([0, 0, 1, 2, 3, 3])
    err = np.array([[1.0, 10.0], [3.0, np.nan], [2.0, 30.0],
                    [5.0, 50.0], [7.0, np.inf], [9.0, np.nan]])
    rows = ff.offset_table(offset, segs, {"m": err}, bins=(0.0, 5.0, 20.0, 50.0, np.inf))
    assert [r["n"] for r in rows] == [3, 1, 0, 2]
    assert [r["n_segments"] for r in rows] == [2, 1, 0, 1]
    np.testing.assert_allclose([r["share"] for r in rows], [0.5, 1 / 6, 0.0, 1 / 3])
    assert rows[0]["median_ft"]["m"] == [2.0, 20.0]     # NaN left out of the 2nd horizon
    assert rows[1]["median_ft"]["m"] == [5.0, 50.0]
    assert rows[2]["median_ft"]["m"] == [None, None]   # an empty bin
    assert rows[3]["median_ft"]["m"] == [8.0, None]    # inf and NaN: nothing finite left
    assert rows[3]["hi_ft"] is None and rows[2]["hi_ft"] == 50.0


def test_diverged_cases_only_valid_horizons_largest_first() -> None:
    pos = np.zeros((3, 3))
    origins = _origins(pos, pos + np.array([[1.0, 0, 0], [0, 2.0, 0], [0, 0, 3.0]]), [5, 6, 7])
    err = np.array([[50.0, 400.0], [2.0, np.nan], [30.0, 1.0]])
    cv = np.array([[1.0, 20.0], [0.1, 1.0], [1.0, 1.0]])
    valid = np.array([[True, True], [True, True], [True, False]])
    rules = {r: np.zeros((3, 2), dtype=bool) for r in ff.RULES}
    rules["cv_ratio"][[0, 0, 1], [0, 1, 0]] = True      # 50 > 10, 400 > 200, 2 > 1
    rules["non_finite"][1, 1] = True
    rules["cv_ratio"][2, 1] = True                        # not a valid horizon: not listed
    cases = ff.diverged_cases(err, cv, rules, valid, (1.0, 5.0), origins,
                              ff.plan_offset_ft(origins))
    assert [(c["rule"], c["segment_id"], c["horizon_s"]) for c in cases] == [
        ("non_finite", 6, 5.0), ("cv_ratio", 5, 5.0), ("cv_ratio", 5, 1.0),
        ("cv_ratio", 6, 1.0)]
    assert cases[0]["error_ft"] is None and cases[1]["error_ft"] == 400.0
    assert cases[1]["cv_error_ft"] == 20.0 and cases[3]["plan_offset_ft"] == 2.0


def test_markdown_names_every_split_model_and_bin() -> None:
    res = {"n_origins": 2, "n_segments": 1, "plan_offset_ft": {"median": 1.0, "p90": 2.0,
                                                               "p99": 3.0},
           "diverged": {"forecaster": [], "forecaster_plan": [
               {"rule": "cv_ratio", "horizon_s": 1.0, "error_ft": 12.0, "cv_error_ft": 0.5,
                "regime": "cruise", "segment_id": 1, "origin_index": 0,
                "plan_offset_ft": 300.0}]},
           "offset_bins": ff.offset_table(np.array([1.0, 60.0]), np.array([1, 1]), {
               k: np.array([[1.0], [2.0]]) for k in (*ff.MODELS, *ff.BASELINES)})}
    text = ff.markdown({"horizons_s": [1.0], "splits": {"test": res},
                        "provenance": {"when": "d", "machine": "m", "commit": "c",
                                       "data_md5": {"test": "x"}, "seconds": 1.0}})
    assert "## test split: 2 origins, 1 segments" in text
    assert "| forecaster (no plan) | 0 |" in text
    assert "| forecaster + flight plan | 1 | cv_ratio 1 | 1 | 1 | 12 / 12 | 0.5 / 0.5 | 300 |" in text
    assert "| [50, inf) | 1 (50.0%) | 1 | 2 | 2 | 2 | 2 |" in text
