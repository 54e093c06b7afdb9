"""Forecast scores on tiny hand-computed cases (NED ft, ft/s, rad) and the divergence rule."""

from __future__ import annotations

import math

import numpy as np
import pytest
from scipy import stats

from uam_pinn.evaluation.forecast_metrics import (
    RULES,
    Envelope,
    diverged,
    divergence_rules,
    score,
)
from uam_pinn.evaluation.protocol import Forecast

ENV = Envelope(max_speed_fps=300.0)


def test_envelope_defaults():
    assert ENV.max_angle_rad == pytest.approx(math.pi / 2)
    with pytest.raises(TypeError):
        Envelope(300.0)


def test_divergence_rule_case_by_case():
    n = 7
    pos = np.zeros((n, 1, 3))
    pos[:, 0, 0] = [1.0, 11.0, 1.0, 1.0, 1.0, 10.0, 1.0]
    att = np.zeros((n, 1, 3))
    att[2, 0, 0] = np.radians(100.0)        # roll beyond 90 deg
    att[6, 0, 2] = 10.0                      # a large (unwrapped) psi is fine
    vel = np.zeros((n, 1, 3))
    vel[3, 0, :] = [400.0, 0.0, 0.0]         # faster than the envelope
    var = np.ones((n, 1, 3))
    var[4, 0, 1] = np.nan                    # non-finite variance
    fc = Forecast(pos_mean=pos, pos_var=var, vel_mean=vel, att_mean=att)
    cv = np.ones((n, 1))
    got = diverged(fc, cv, np.zeros((n, 1, 3)), ENV)[:, 0]
    # 0 fine; 1 error 11 > 10 x 1; 2 roll; 3 speed; 4 NaN var; 5 exactly 10 x: not > ; 6 fine
    np.testing.assert_array_equal(got, [False, True, True, True, True, False, False])
    # without attitude and velocity only the error and finiteness rules apply
    bare = Forecast(pos_mean=pos)
    np.testing.assert_array_equal(diverged(bare, cv, np.zeros((n, 1, 3)), ENV)[:, 0],
                                  [False, True] + [False] * 5)
    inf = Forecast(pos_mean=np.full((1, 1, 3), np.inf))
    assert diverged(inf, np.ones((1, 1)), np.zeros((1, 1, 3)), ENV)[0, 0]


def test_each_diverged_forecast_is_counted_under_the_first_rule_it_breaks():
    n = 7
    pos = np.zeros((n, 1, 3))
    pos[:, 0, 0] = [1.0, 11.0, 50.0, 50.0, 1.0, 50.0, 1.0]
    vel = np.zeros((n, 1, 3))
    vel[2, 0, 0] = 400.0                     # faster than the envelope, error 50 > 10 x 1 too
    vel[3, 0, 0] = 400.0                     # the same, variance NaN as well
    var = np.ones((n, 1, 3))
    var[3, 0, 2] = np.nan
    var[4, 0, 0] = -1.0                      # a negative variance
    att = np.zeros((n, 1, 3))
    att[5, 0, 1] = np.radians(95.0)          # pitch beyond 90 deg, error 50 as well
    fc = Forecast(pos_mean=pos, pos_var=var, vel_mean=vel, att_mean=att)
    cv, truth = np.ones((n, 1)), np.zeros((n, 1, 3))
    rules = divergence_rules(fc, cv, truth, ENV)
    assert tuple(rules) == RULES
    got = {k: np.flatnonzero(v[:, 0]).tolist() for k, v in rules.items()}
    # 0 and 6 fine; 1 only the ratio; 2 and 5 the envelope (their ratio is not counted again);
    # 3 and 4 non-finite / negative variance first
    assert got == {"non_finite": [3, 4], "envelope": [2, 5], "cv_ratio": [1]}
    union = rules["non_finite"] | rules["envelope"] | rules["cv_ratio"]
    np.testing.assert_array_equal(union, diverged(fc, cv, truth, ENV))
    sc = score(fc, truth, np.zeros_like(truth), np.zeros_like(truth), cv, ENV,
               segment_ids=np.arange(n), accel=np.zeros(n))
    h = sc.horizons[0]
    assert h.n_diverged == 5
    assert h.n_diverged_by_rule == {"non_finite": 2, "envelope": 2, "cv_ratio": 1}


def _tiny():
    """4 origins, 2 horizons, truth at 0; origin 3 diverges at h0 and is invalid at h1."""
    pos = np.zeros((4, 2, 3))
    pos[:, 0] = [[3.0, 0, 0], [0, 4.0, 0], [0, 0, 1.0], [12.0, 0, 0]]
    pos[:, 1] = [[1.0, 0, 0]] * 4
    truth = np.zeros((4, 2, 3))
    truth[3, 1] = np.nan
    vel = np.zeros((4, 2, 3))
    vel[:, :, 1] = 2.0
    att = np.zeros((4, 2, 3))
    att[:, :, 2] = 2 * np.pi - 0.01          # psi wraps to -0.01 rad against 0
    att[0, :, 1] = 0.02                      # theta error 0.02 rad dominates for origin 0
    return pos, truth, vel, att


def _score(var=None):
    pos, truth, vel, att = _tiny()
    fc = Forecast(pos_mean=pos, pos_var=var, vel_mean=vel, att_mean=att)
    return score(fc, truth, np.zeros_like(truth), np.zeros_like(truth), np.ones((4, 2)), ENV,
                 segment_ids=np.array([0, 0, 1, 1]), accel=np.arange(4.0),
                 horizons_s=(0.5, 1.0))


def test_errors_diverged_counts_in_medians_not_means():
    s = _score()
    h0, h1 = s.horizons
    assert (h0.n, h0.n_diverged, h1.n, h1.n_diverged) == (4, 1, 3, 0)
    assert h0.n_diverged_by_rule == {"non_finite": 0, "envelope": 0, "cv_ratio": 1}
    assert sum(h1.n_diverged_by_rule.values()) == 0
    assert h0.pos_err_median_ft == pytest.approx(3.5)           # median(3, 4, 1, inf)
    assert h0.pos_err_mean_ft == pytest.approx(8.0 / 3.0)
    assert h0.horiz_err_median_ft == pytest.approx(3.5)         # median(3, 4, 0, inf)
    assert h0.horiz_err_mean_ft == pytest.approx(7.0 / 3.0)
    assert h0.vert_err_median_ft == pytest.approx(0.5)          # median(0, 0, 1, inf)
    assert h0.vert_err_mean_ft == pytest.approx(1.0 / 3.0)
    assert h1.pos_err_median_ft == pytest.approx(1.0) and h1.pos_err_mean_ft == 1.0
    assert h0.vel_err_median_fps == pytest.approx(2.0) and h0.vel_err_mean_fps == 2.0
    # sorted (0.01, 0.01, 0.02, inf) rad: median 0.015 rad
    assert h0.att_err_median_deg == pytest.approx(np.degrees(0.015))
    assert h0.att_err_mean_deg == pytest.approx(np.degrees(0.04 / 3))
    assert h0.horizon_s == 0.5
    assert h0.coverage is None and h0.crps_ft is None and s.covered is None
    assert np.isinf(s.pos_error[3, 0]) and np.isnan(s.pos_error[3, 1])
    assert s.diverged[3, 0] and not s.diverged[3, 1]


def test_probabilistic_scores_by_hand():
    s = _score(np.ones((4, 2, 3)))
    h0 = s.horizons[0]
    z = stats.norm.ppf(0.975)
    # x: |3| out, 0, 0 in, diverged out; y: 0 in, |4| out, 0 in, out; z: in, in, |1| in, out
    assert h0.coverage == pytest.approx((0.5, 0.5, 0.75))
    assert h0.band_width_ft == pytest.approx((2 * z,) * 3)
    np.testing.assert_array_equal(s.covered[:, 0], [False, False, True, False])
    assert not s.covered[3, 1]                                   # invalid: never covered
    e = np.array([[3.0, 0, 0], [0, 4.0, 0], [0, 0, 1.0]])       # non-diverged errors, sigma 1
    crps = np.mean(e * (2 * stats.norm.cdf(e) - 1) + 2 * stats.norm.pdf(e) - 1 / np.sqrt(np.pi))
    assert h0.crps_ft == pytest.approx(crps, rel=1e-9)
    assert h0.nll == pytest.approx(np.mean(0.5 * np.log(2 * np.pi) + e**2 / 2), rel=1e-9)
    # equal sigmas: no rank correlation defined
    assert h0.spearman is None or math.isnan(h0.spearman)


def test_diverged_forecast_is_never_covered_even_with_a_huge_band():
    pos, truth, _, _ = _tiny()
    var = np.full((4, 2, 3), 1e6)
    fc = Forecast(pos_mean=pos, pos_var=var)
    s = score(fc, truth, None, None, np.ones((4, 2)), ENV, np.zeros(4), np.zeros(4))
    assert s.diverged[3, 0] and not s.covered[3, 0] and s.covered[:3, 0].all()
    assert s.horizons[0].coverage == pytest.approx((0.75, 0.75, 0.75))


def test_spearman_and_sigma_ratio():
    n = 20
    err = np.arange(1.0, n + 1)
    pos = np.zeros((n, 1, 3))
    pos[:, 0, 0] = err
    accel = np.arange(n, dtype=float)
    sigma = np.where(accel >= np.quantile(accel, 0.9), 6.0, 3.0)
    sigma = sigma + 1e-3 * err                  # monotone in the error: Spearman 1
    var = np.repeat((sigma**2 / 3.0)[:, None, None], 3, axis=2)   # sigma_3d = sigma
    fc = Forecast(pos_mean=pos, pos_var=var)
    s = score(fc, np.zeros((n, 1, 3)), None, None, np.full((n, 1), 100.0), ENV,
              np.arange(n), accel)
    h = s.horizons[0]
    assert h.spearman == pytest.approx(1.0)
    # manoeuvring (top decile: accel 18, 19) over steady (bottom half: accel 0..9)
    want = np.median(sigma[18:]) / np.median(sigma[:10])
    assert h.sigma_ratio == pytest.approx(want)
    assert h.sigma_ratio > 1.9
