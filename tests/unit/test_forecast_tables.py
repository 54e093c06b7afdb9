"""Forecast request and answer tables (``uam_pinn.serving.forecasts``): histories grouped by
the ``history`` column, the ``t`` grid checked, horizons parsed, one-line errors."""

from __future__ import annotations

import numpy as np
import pandas as pd
import pytest

from uam_pinn.data.schema import STATES
from uam_pinn.models.forecaster import ForecastResult
from uam_pinn.serving import forecasts

RNG = np.random.default_rng(4)


def table(n_hist: int, n_t: int, ids=None, t: bool = False) -> pd.DataFrame:
    ids = list(range(n_hist)) if ids is None else ids
    parts = []
    for k in ids:
        part = pd.DataFrame(RNG.normal(size=(n_t, 12)), columns=list(STATES))
        part.insert(0, "history", k)
        if t:
            part.insert(1, "t", 10.0 + np.arange(n_t) * 0.005)
        parts.append(part)
    return pd.concat(parts, ignore_index=True)


def test_rows_grouped_by_history_in_first_appearance_order() -> None:
    frame = table(3, 6, ids=["c", "a", "b"])
    shuffled = pd.concat([frame.iloc[6:12], frame.iloc[:6], frame.iloc[12:]])  # a, c, b
    hist, ids = forecasts.histories_from_table(shuffled, 5, 0.005)
    assert ids == ["a", "c", "b"] and hist.shape == (3, 6, 12)
    np.testing.assert_array_equal(hist[1], frame.iloc[:6][list(STATES)].to_numpy())


def test_without_a_history_column_the_table_is_one_history() -> None:
    frame = table(1, 7).drop(columns="history")
    hist, ids = forecasts.histories_from_table(frame, 7, 0.005)
    assert ids == [0] and hist.shape == (1, 7, 12)


@pytest.mark.parametrize("change, needle", [
    (lambda f: f.drop(columns="psi"), "missing psi"),
    (lambda f: f.assign(altitude=1.0), "unexpected altitude"),
    (lambda f: f.iloc[:-1], "different lengths"),
    (lambda f: f.assign(history=f["history"].where(f.index != 3)), "missing values"),
    (lambda f: f.assign(t=f["t"].where(f.index != 4, 99.0)), "steps of 0.005 s"),
    (lambda f: f.assign(u=np.where(f.index == 2, np.inf, f["u"])), "NaN/inf"),
    (lambda f: f.groupby("history").head(4), "needs at least 5"),
])
def test_bad_table_is_one_line_naming_the_problem(change, needle) -> None:
    with pytest.raises(ValueError, match=None) as err:
        forecasts.histories_from_table(change(table(2, 6, t=True)), 5, 0.005)
    assert needle in str(err.value) and len(str(err.value).splitlines()) == 1, str(err.value)


@pytest.mark.parametrize("value, expected", [("1,5,10", [1.0, 5.0, 10.0]), ([0.5], [0.5]),
                                             (" 2 , 3 ", [2.0, 3.0]), ((120,), [120.0])])
def test_horizons_parsed(value, expected) -> None:
    assert forecasts.parse_horizons(value) == expected


@pytest.mark.parametrize("value", ["", "1,x", [0], [-1], [float("nan")], [121], "inf",
                                   list(range(1, 66)), None])
def test_bad_horizons_refused(value) -> None:
    with pytest.raises(ValueError, match="horizons"):
        forecasts.parse_horizons(value)


def test_answer_has_one_row_per_history_and_horizon_with_sigmas() -> None:
    n, h = 2, 3
    mean = RNG.normal(size=(n, h, 12))
    epi, ale = RNG.uniform(1, 2, size=(n, h, 12)), RNG.uniform(0, 1, size=(n, h, 12))
    res = ForecastResult(mean, epi, ale, epi + ale, np.array([1.0, 5.0, 10.0]))
    out = forecasts.answer_frame(res, ["a", "b"])
    assert list(out.columns) == list(forecasts.ANSWER_COLUMNS) and len(out) == n * h
    assert out["history"].tolist() == ["a"] * 3 + ["b"] * 3
    assert out["horizon_s"].tolist() == [1.0, 5.0, 10.0] * 2
    row = out.iloc[4]  # history b, 5 s
    assert row["theta_mean"] == mean[1, 1, STATES.index("theta")]
    assert row["theta_sigma_epistemic"] == pytest.approx(np.sqrt(epi[1, 1, 10]))
    assert row["theta_sigma_combined"] ** 2 == pytest.approx(epi[1, 1, 10] + ale[1, 1, 10])
    assert forecasts.answer_frame(res, [3, 4])["history"].dtype == np.int64
