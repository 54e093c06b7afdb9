"""Conflict probability, its scores and the ``uam-pinn conflict`` command."""

from __future__ import annotations

import numpy as np
import pandas as pd
import pytest

from uam_pinn.conflict import scoring
from uam_pinn.conflict.probability import (
    TimeCorrelation,
    TrackSamples,
    loss_of_separation,
)
from uam_pinn.data.schema import STATES
from uam_pinn.models.kinematic import Forecast
from uam_pinn.serving import cli

H = np.arange(1, 31) * 0.5  # 0.5 .. 15 s
NMI_FT = 6076.12


def straight(p0, v, sigma_per_s=2.0) -> Forecast:
    """Straight-line forecasts of N aircraft, spread growing linearly with time."""
    p0, v = np.atleast_2d(p0).astype(float), np.atleast_2d(v).astype(float)
    mean = p0[:, None, :] + H[None, :, None] * v[:, None, :]
    var = np.broadcast_to(((sigma_per_s * H) ** 2)[None, :, None], mean.shape).copy()
    return Forecast(pos_mean=mean, pos_var=var)


def p_los(own, intr, **kw) -> np.ndarray:
    return loss_of_separation(own, intr, times_s=H, h_min_ft=500.0, v_min_ft=100.0, **kw).p_los


def test_head_on_same_altitude_is_near_one() -> None:
    own = straight([0, 0, -1000], [200, 0, 0])
    intr = straight([5000, 0, -1000], [-200, 0, 0])
    est = loss_of_separation(own, intr, times_s=H, h_min_ft=500, v_min_ft=100)
    assert est.p_los[0] > 0.99
    assert est.t_cpa_s[0] == pytest.approx(12.5, abs=0.3)  # 5000 ft at 400 ft/s closure
    assert est.miss_ft[0] < 100.0
    assert est.t_cpa_band[0, 0] <= est.t_cpa_s[0] <= est.t_cpa_band[0, 1]


def test_parallel_tracks_five_nmi_apart_is_near_zero() -> None:
    own = straight([0, 0, -1000], [200, 0, 0])
    intr = straight([0, 5 * NMI_FT, -1000], [200, 0, 0])
    est = loss_of_separation(own, intr, times_s=H, h_min_ft=500, v_min_ft=100)
    assert est.p_los[0] < 1e-3
    assert est.miss_ft[0] == pytest.approx(5 * NMI_FT, rel=0.01)


def test_vertical_offset_alone_separates() -> None:
    own = straight([0, 0, -1000], [200, 0, 0], sigma_per_s=0.1)
    intr = straight([5000, 0, -1300], [-200, 0, 0], sigma_per_s=0.1)
    assert p_los(own, intr)[0] < 1e-3


def test_probability_is_monotone_in_planned_miss_distance() -> None:
    """A family of crossing encounters (one vectorised call), miss 0 .. 1500 ft."""
    miss = np.linspace(0.0, 1500.0, 16)
    own = straight(np.tile([0.0, 0.0, -1000.0], (16, 1)), np.tile([200.0, 0, 0], (16, 1)), 4.0)
    # intruder flies north, crossing the ownship's track; at t = 8 s it is `miss` ft ahead
    p0 = np.stack([1600.0 + miss, -1600.0 * np.ones(16), -1000.0 * np.ones(16)], axis=1)
    intr = straight(p0, np.tile([0.0, 200.0, 0.0], (16, 1)), 4.0)
    p = p_los(own, intr, n_samples=4000)
    assert p[0] > 0.95 and p[-1] < 0.05
    assert np.all(np.diff(p) <= 0.02), p  # Monte Carlo noise allowance only
    assert p[4] > p[8] > p[12]


def test_the_pass_between_grid_points_is_not_missed() -> None:
    """Closure 1600 ft/s: between 0.5 s grid points the pair moves 800 ft, more than the
    1000 ft circle's chord would allow a point check to see every time."""
    own = straight([0, 0, -1000], [800, 0, 0], 0.0)
    intr = straight([10200, 0, -1000], [-800, 0, 0], 0.0)  # meet at 6.375 s, off-grid
    est = loss_of_separation(own, intr, times_s=H, h_min_ft=100, v_min_ft=100)
    assert est.p_los[0] == 1.0
    assert est.t_cpa_s[0] == pytest.approx(6.375, abs=1e-6)


def test_time_correlation_and_samples_inputs() -> None:
    own = straight([0, 0, -1000], [200, 0, 0], 15.0)
    intr = straight([0, 1500, -1000], [200, 0, 0], 15.0)
    full = p_los(own, intr, n_samples=4000)[0]
    indep = p_los(own, intr, n_samples=4000, time_correlation=TimeCorrelation.INDEPENDENT)[0]
    assert indep > full  # independent draws at 30 times overstate the chance of one entry
    rng = np.random.default_rng(0)
    z = rng.standard_normal((1, 50, 1, 3))
    samples = TrackSamples(own.pos_mean[:, None] + np.sqrt(own.pos_var)[:, None] * z)
    p = loss_of_separation(samples, intr, times_s=H, h_min_ft=500, v_min_ft=100).p_los[0]
    assert 0.0 <= p <= 1.0


def test_bad_inputs_are_refused() -> None:
    own = straight([0, 0, -1000], [200, 0, 0])
    with pytest.raises(ValueError):
        loss_of_separation(own, own, times_s=H[:-1], h_min_ft=500, v_min_ft=100)
    with pytest.raises(ValueError):
        loss_of_separation(own, own, times_s=H[::-1], h_min_ft=500, v_min_ft=100)


# ---- scores against hand-computed values

def test_brier_and_log_score_by_hand() -> None:
    p, y = [0.9, 0.2, 0.6, 0.0], [1, 0, 0, 0]
    assert scoring.brier(p, y) == pytest.approx((0.01 + 0.04 + 0.36 + 0.0) / 4)
    want = -(np.log(0.9) + np.log(0.8) + np.log(0.4) + np.log(1 - 1e-4)) / 4
    assert scoring.log_score(p, y) == pytest.approx(want)


def test_auc_by_hand() -> None:
    # positives 0.8, 0.4; negatives 0.5, 0.1: pairs (0.8>0.5, 0.8>0.1, 0.4<0.5, 0.4>0.1) = 3/4
    assert scoring.roc_auc([0.8, 0.4, 0.5, 0.1], [1, 1, 0, 0]) == pytest.approx(0.75)
    assert scoring.roc_auc([0.8, 0.4], [1, 1]) is None


def test_false_alert_at_detection_by_hand() -> None:
    p = [0.9, 0.8, 0.7, 0.6, 0.5, 0.3, 0.2, 0.1, 0.05, 0.0]
    y = [1, 0, 1, 0, 1, 0, 0, 0, 0, 0]
    r = scoring.false_alert_at_detection(p, y, detection=0.9)  # must catch all 3: t = 0.5
    assert r.threshold == 0.5 and r.detection == 1.0
    assert r.false_positive_rate == pytest.approx(2 / 7)
    assert r.false_discovery == pytest.approx(2 / 5)


def test_reliability_bins_and_wilson() -> None:
    p = np.r_[np.full(40, 0.05), np.full(40, 0.95)]
    y = np.r_[np.zeros(38), np.ones(2), np.ones(39), np.zeros(1)]
    bins = scoring.reliability(p, y, n_bins=10)
    assert bins[0].count == 40 and bins[0].observed == pytest.approx(0.05)
    assert bins[9].observed == pytest.approx(39 / 40)
    lo, hi = scoring.wilson(2, 40)
    assert lo == pytest.approx(0.01381, abs=1e-4) and hi == pytest.approx(0.16502, abs=1e-4)
    s = scoring.score_all(p, y, min_bin_count=30)
    assert s["max_reliability_gap"] == pytest.approx(0.025)
    with pytest.raises(ValueError):
        scoring.brier([1.2], [1])


# ---- the CLI

def _history_file(path, p0, v, n=401, dt=0.005, nan_row=None):
    t = np.arange(n) * dt
    data = {"t": t}
    for i, s in enumerate(STATES):
        data[s] = np.zeros(n)
    speed = np.hypot(v[0], v[1])
    for i, s in enumerate("xyz"):
        data[s] = p0[i] + v[i] * t
    data["u"] = np.full(n, speed)
    data["psi"] = np.full(n, np.arctan2(v[1], v[0]))
    frame = pd.DataFrame(data)
    if nan_row is not None:
        frame.loc[nan_row, "x"] = np.nan
    frame.to_parquet(path)
    return path


@pytest.mark.parametrize("model", ["cv", "imm"])
def test_cli_head_on_prints_probability(tmp_path, capsys, model) -> None:
    a = _history_file(tmp_path / "a.parquet", [0, 0, -1000], [200, 0, 0])
    b = _history_file(tmp_path / "b.parquet", [6000, 0, -1000], [-200, 0, 0])
    rc = cli.main(["conflict", "--model", model, "--ownship", str(a), "--intruder", str(b),
                   "--horizon", "15"])
    out = capsys.readouterr().out
    assert rc == 0, out
    p = float(out.split("=")[1].split()[0])
    assert p > 0.9
    assert "time of closest approach" in out and "miss distance" in out


def test_cli_bad_inputs_exit_2(tmp_path, capsys) -> None:
    a = _history_file(tmp_path / "a.parquet", [0, 0, -1000], [200, 0, 0])
    cases = {
        "rate": _history_file(tmp_path / "r.parquet", [6000, 0, -1000], [-200, 0, 0], n=201,
                              dt=0.01),
        "short": _history_file(tmp_path / "s.parquet", [6000, 0, -1000], [-200, 0, 0], n=20),
        "nan": _history_file(tmp_path / "n.parquet", [6000, 0, -1000], [-200, 0, 0],
                             nan_row=7),
    }
    want = {"rate": "sampled every", "short": "need at least", "nan": "NaN"}
    for name, path in cases.items():
        rc = cli.main(["conflict", "--model", "cv", "--ownship", str(a), "--intruder",
                       str(path)])
        err = capsys.readouterr().err.strip()
        assert rc == 2, name
        assert err.startswith("error:") and "\n" not in err and want[name] in err, err
    rc = cli.main(["conflict", "--model", str(tmp_path / "nope"), "--ownship", str(a),
                   "--intruder", str(a)])
    assert rc == 2


@pytest.mark.parametrize("side_ft, expect_high", [(0.0, True), (30380.0, False)])
def test_cli_with_a_forecaster_folder(tmp_path, capsys, side_ft, expect_high) -> None:
    """A forecaster whose learned step is exactly 20 ft forward per 0.1 s (200 ft/s along its
    own heading, no spread; tests/unit/test_forecaster.py): head-on 6,000 ft apart it closes
    in 15 s (P near 1); the intruder 5 nmi to the side on a parallel track never does (P 0)."""
    from test_forecaster import constant_increment_model

    from uam_pinn.models.forecaster import save_forecaster

    folder = save_forecaster(tmp_path / "forecaster", constant_increment_model(20.0, 0.0, 0.0))
    a = _history_file(tmp_path / "a.parquet", [0, 0, -1000], [200, 0, 0])
    if expect_high:
        b = _history_file(tmp_path / "b.parquet", [6000, 0, -1000], [-200, 0, 0])
    else:
        b = _history_file(tmp_path / "b.parquet", [0, side_ft, -1000], [200, 0, 0])
    rc = cli.main(["conflict", "--model", str(folder), "--ownship", str(a), "--intruder",
                   str(b), "--horizon", "15"])
    out = capsys.readouterr().out
    assert rc == 0, out
    p = float(out.split("=")[1].split()[0])
    assert (p > 0.9) if expect_high else (p < 0.01), out
    assert "forecaster's sampled paths" in out


def test_plan_model_gets_each_aircrafts_plan_and_refuses_without_one() -> None:
    """forecast_forecasters hands the plan model one plan per history (pair-major, as the
    histories): the forecast equals the model's own rollout with that plan; no plan: refused."""
    from test_forecaster import turning_history
    from test_forecaster_plan import plan_forecaster, plan_of

    from uam_pinn.conflict import evaluate as cf

    model = plan_forecaster()
    settings = cf.ConflictSettings(horizon_s=3.0, step_s=0.5, history_s=1.0)
    hist = turning_history(4, seed=3)
    plans = plan_of(hist, 3.0, seed=4)
    got = cf.forecast_forecasters(hist, {"forecaster_plan": model}, settings, plans=plans)
    rng = np.random.default_rng([settings.seed, 0xC2, 0])
    want = model.rollout(hist[:, -model.feature.n_samples:], settings.horizons_s, rng=rng,
                         flight_plan=plans).forecast
    np.testing.assert_array_equal(got["forecaster_plan"].pos_mean, want.pos_mean)
    other = cf.forecast_forecasters(hist, {"forecaster_plan": model}, settings,
                                    plans=plans[::-1].copy())
    assert np.abs(other["forecaster_plan"].pos_mean - want.pos_mean).max() > 1e-3
    with pytest.raises(ValueError, match="flight plan"):
        cf.forecast_forecasters(hist, {"forecaster_plan": model}, settings)
