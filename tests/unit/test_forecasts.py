"""The forecast protocol on a split (uam_pinn.evaluation.forecasts): origins, truth at the
horizons, recursive rollouts with sampled aleatoric noise, scoring."""

from __future__ import annotations

import numpy as np
import pandas as pd
import pytest

from uam_pinn.data.schema import PLAN, STATE_DOTS, STATES
from uam_pinn.evaluation import forecasts as fcs
from uam_pinn.evaluation.protocol import ProtocolConfig
from uam_pinn.models.predictor import Prediction, Predictor

DT = 0.005
CFG = ProtocolConfig(origin_step_s=0.5, history_s=1.0, horizons_s=(0.5, 1.0, 3.0), dt_s=DT)


def _frame(n_seg: int = 2, n: int = 801, u: float = 100.0) -> pd.DataFrame:
    """Straight level flight north at ``u`` ft/s; measured = truth + 1 ft in z (told apart)."""
    rows = []
    for sid in range(n_seg):
        t = np.arange(n) * DT
        d = {"segment_id": np.full(n, sid), "t": t, "regime": ["cruise"] * n}
        true = np.zeros((n, 12))
        true[:, 0] = 1000.0 * sid + u * t
        true[:, 2] = -500.0
        true[:, 3] = u
        for j, s in enumerate(STATES):
            d[f"{s}_true"] = true[:, j]
            d[s] = true[:, j] + (1.0 if s == "z" else 0.0)
        for s in STATE_DOTS:
            d[s] = np.zeros(n)
        d["u_dot"] = np.full(n, 2.0 + sid)
        rows.append(pd.DataFrame(d))
    return pd.concat(rows, ignore_index=True)


class _Drift(Predictor):
    """x advances by u * dt per 5 ms step; optional aleatoric variance on x per step."""

    name = "drift"
    horizon_steps = 1

    def __init__(self, var_x: float | None = None) -> None:
        self.var_x = var_x

    def predict(self, states: np.ndarray) -> Prediction:
        mean = np.array(states, dtype=np.float64)
        mean[:, 0] += mean[:, 3] * DT
        if self.var_x is None:
            return Prediction(mean)
        var = np.zeros_like(mean)
        var[:, 0] = self.var_x
        return Prediction(mean, aleatoric_var=var)


def test_origin_set_origins_history_and_truth() -> None:
    o = fcs.origin_set(_frame(), CFG)
    # origins every 100 samples from sample 200 (1 s of history) while 0.5 s still fits
    per_seg = np.arange(200, 801 - 100, 100)
    assert len(o) == 2 * len(per_seg)
    np.testing.assert_array_equal(o.origin_index[: len(per_seg)], per_seg)
    assert o.history.shape == (len(o), 201, 12)
    # the history ends at the origin and holds measured states (z offset of 1 ft)
    np.testing.assert_allclose(o.history[:, -1, 2], -499.0)
    np.testing.assert_allclose(o.history[0, -1, 0], 100.0 * 200 * DT)
    # truth at each horizon; NaN where the segment ends first (3 s from an origin past 1 s)
    h3 = o.truth[:, 2, 0]
    assert np.isnan(h3[o.origin_index > 800 - 600]).all()
    assert np.isfinite(h3[o.origin_index <= 800 - 600]).all()
    np.testing.assert_allclose(o.truth[0, 1, 0], 100.0 * (200 + 200) * DT)
    np.testing.assert_allclose(o.truth_vel_ned[0, 0], [100.0, 0.0, 0.0], atol=1e-12)
    np.testing.assert_allclose(o.accel, np.where(o.segment_ids == 0, 2.0, 3.0))


def test_deterministic_rollout_is_exact_and_has_no_band() -> None:
    o = fcs.origin_set(_frame(), CFG)
    fc = fcs.model_forecast(_Drift(), o, CFG, np.random.default_rng(0), n_paths=4,
                            progress=False)
    assert fc.pos_var is None
    ok = np.isfinite(o.truth[..., 0])
    # measured start (z + 1 ft), exact drift in x: the error is the 1 ft measurement offset
    err = np.linalg.norm(fc.pos_mean - o.truth[..., :3], axis=-1)
    np.testing.assert_allclose(err[ok], 1.0, atol=1e-6)
    assert np.isnan(fc.pos_mean[~ok]).all()


def test_sampled_aleatoric_variance_accumulates_as_a_random_walk() -> None:
    """A per-step variance s2 sampled along k steps gives a band of variance k s2."""
    o = fcs.origin_set(_frame(n_seg=1), CFG)
    s2 = 0.01
    fc = fcs.model_forecast(_Drift(var_x=s2), o, CFG, np.random.default_rng(1), n_paths=400,
                            progress=False)
    ok = np.isfinite(o.truth[..., 0])
    for h, steps in enumerate((100, 200, 600)):
        v = fc.pos_var[ok[:, h], h, 0]
        assert np.median(v) == pytest.approx(steps * s2, rel=0.2), steps
        np.testing.assert_allclose(fc.pos_var[ok[:, h], h, 1], 0.0, atol=1e-12)


class _Blowup(Predictor):
    """x grows by ``growth[i]`` per 5 ms step for origin i (u holds the factor: a path with
    u > 1 leaves 1e12 ft after a few hundred steps), with per-step noise on x; records the
    number of states each call was given."""

    name = "blowup"
    horizon_steps = 1

    def __init__(self) -> None:
        self.calls: list[int] = []

    def predict(self, states: np.ndarray) -> Prediction:
        self.calls.append(len(states))
        mean = np.array(states, dtype=np.float64)
        mean[:, 0] = mean[:, 0] * mean[:, 3] + 1.0
        var = np.zeros_like(mean)
        var[:, 0] = 0.25
        return Prediction(mean, aleatoric_var=var)


def _reference_paths(model: Predictor, s0: np.ndarray, n_steps: int, n_paths: int,
                     rng: np.random.Generator) -> np.ndarray:
    """Every path advanced at every step, a diverged path set to NaN: (P, n_steps + 1, N, 12)."""
    states = np.broadcast_to(s0, (n_paths, *s0.shape)).copy()
    out = [states]
    with np.errstate(all="ignore"):
        for _ in range(n_steps):
            pred = model.predict(states.reshape(-1, 12))
            states = (pred.mean.reshape(states.shape) + np.sqrt(pred.aleatoric_var.reshape(
                states.shape)) * rng.standard_normal(states.shape))
            states[np.any(~(np.abs(states) <= 1e12), axis=-1)] = np.nan
            out.append(states)
    return np.stack(out, axis=1)


@pytest.mark.parametrize("last_factor", [1.0, 1.2])
def test_rollout_stops_advancing_diverged_origins_and_matches_advancing_all(
        last_factor: float) -> None:
    """Origins 1 and 3 blow up, 0 and 2 stay bounded (or all four, ``last_factor`` > 1 for
    0 and 2 too): the forecast means and variances equal those of advancing every path to
    the end, the generator's stream goes on the same, and the model stops seeing the
    diverged origins."""
    cfg = ProtocolConfig(origin_step_s=0.5, history_s=1.0, horizons_s=(0.5, 1.0, 3.0), dt_s=DT)
    n = 4
    s0 = np.zeros((n, 12))
    s0[:, 3] = [last_factor, 1.5, last_factor, 1.1]
    origins = fcs.OriginSet(history=s0[:, None, :], truth=np.zeros((n, 3, 12)),
                            truth_vel_ned=np.zeros((n, 3, 3)), segment_ids=np.arange(n),
                            origin_index=np.zeros(n, dtype=np.int64),
                            regime=np.full(n, "", dtype=object), accel=np.zeros(n))
    model = _Blowup()
    rng = np.random.default_rng(5)
    fc = fcs.model_forecast(model, origins, cfg, rng, n_paths=3, progress=False)
    ref_rng = np.random.default_rng(5)
    model_ref = _Blowup()
    model_ref.predict(s0[:1])  # model_forecast asks once whether the model is probabilistic
    # (P, N, 3 horizons, 12), as the rollout records them
    paths = _reference_paths(model_ref, s0, 600, 3, ref_rng)[:, [100, 200, 600]].swapaxes(1, 2)
    with np.errstate(all="ignore"):
        np.testing.assert_array_equal(fc.pos_mean, paths.mean(axis=0)[..., 0:3])
        np.testing.assert_array_equal(fc.pos_var, paths.var(axis=0)[..., 0:3])
    assert rng.random() == ref_rng.random()
    # the bounded origins are finite to the end, the others NaN at 3 s
    bounded = s0[:, 3] <= 1.0
    assert np.isfinite(fc.pos_mean[bounded, 2]).all()
    assert np.isnan(fc.pos_mean[~bounded, 2]).all()
    # 3 paths per origin: all four origins at first, only the bounded ones at the end
    calls = model.calls[1:]
    assert calls[0] == 3 * n
    if bounded.any():
        assert len(calls) == 600 and calls[-1] == 3 * int(bounded.sum())
    else:
        assert len(calls) < 600  # nothing left to advance: the rollout stops early


def test_forecast_split_scores_every_baseline_and_model() -> None:
    df = _frame(n_seg=3)
    settings = fcs.ForecastSettings(protocol=CFG, fit_window_s=0.5, imm_tune_origins=10,
                                    n_boot=100)
    val = fcs.origin_set(df, CFG)
    spreads, imm_cfg, chosen = fcs.fit_on_validation(val, settings)
    assert chosen["imm"]["grid_points"] == 27
    env = fcs.envelope_from(df)
    assert env.max_speed_fps == pytest.approx(200.0)
    res, forecasts = fcs.forecast_split(val, {"drift": _Drift()}, spreads, imm_cfg, env,
                                        settings, "test")
    assert set(res.scores) == {"constant_velocity", "constant_acceleration", "constant_turn",
                               "imm", "drift"}
    cv = res.scores["constant_velocity"]
    # a straight line: constant velocity is near exact (the 1 ft z offset aside) and nothing
    # diverges
    assert cv.horizons[0].pos_err_median_ft == pytest.approx(1.0, abs=0.05)
    assert all(h.n_diverged == 0 for sc in res.scores.values() for h in sc.horizons)
    iv = fcs.interval_vs(res, "drift", "constant_velocity", 1, settings)
    assert np.isfinite(iv.estimate) and iv.lo <= iv.estimate <= iv.hi
    assert fcs.best_naive(res, 1) in fcs.KINEMATIC


def test_origin_set_plan_windows_start_at_the_origin_and_hold_the_end() -> None:
    df = _frame()
    for i, c in enumerate(PLAN):  # the plan value codes its sample index and column
        df[c] = df.groupby("segment_id").cumcount() + 10_000 * i
    plain = fcs.origin_set(df, CFG)
    assert plain.plan is None
    o = fcs.origin_set(df, CFG, plan_samples=300)
    assert o.plan.shape == (len(o), 300, 7)
    np.testing.assert_array_equal(o.plan[:, 0, 0], o.origin_index)       # sample 0: the origin
    np.testing.assert_array_equal(o.plan[:, 299, 0], np.minimum(o.origin_index + 299, 800))
    np.testing.assert_array_equal(o.plan[0, 5, :], 200 + 5 + 10_000 * np.arange(7))
    sub = o.take(np.array([1, 3]))
    np.testing.assert_array_equal(sub.plan, o.plan[[1, 3]])
    assert plain.take(np.array([0])).plan is None


def test_forecaster_rolls_each_origin_only_to_its_longest_valid_horizon() -> None:
    """Origins near a segment's end roll only as far as their longest valid horizon: the
    same mean paths as a rollout of every origin to the last horizon where valid, NaN where
    not, in fewer learned steps (counted on the real model's step)."""
    from test_forecaster import random_forecaster

    model = random_forecaster(seed=2)
    o = fcs.origin_set(_frame(n_seg=2), CFG)
    hist = o.history[:, -model.feature.n_samples:]
    ok = np.isfinite(o.truth[..., 0])
    assert (~ok).any() and ok.all(axis=1).any()  # both kinds of origin are there
    full = model.rollout(hist, CFG.horizons_s, sample_aleatoric=False)
    calls = []
    step = model._step64
    model._step64 = lambda *a: calls.append(a[0].shape[1]) or step(*a)
    fc = fcs.forecaster_forecast("f", model, o, CFG, np.random.default_rng(3))
    np.testing.assert_allclose(fc.pos_mean[ok], full.mean[..., 0:3][ok], rtol=0, atol=1e-9)
    assert np.isnan(fc.pos_mean[~ok]).all() and np.isnan(fc.pos_var[~ok]).all()
    assert np.isfinite(fc.pos_var[ok]).all() and (fc.pos_var[ok] > 0).all()
    # one rollout per longest valid horizon (0.5, 1 and 3 s here) of 5, 10 and 30 learned
    # steps, each step over that group's origins only (two paths per member and origin: its
    # mean path and one sampled path); rolling every origin to 3 s would take 30 steps of all
    longest = np.where(ok, np.asarray(CFG.horizons_s)[None], 0.0).max(axis=1)
    groups = sorted(set(longest.tolist()))
    assert groups == [0.5, 1.0, 3.0]
    want = [2 * int((longest == h).sum()) for h in groups for _ in range(round(h / 0.1))]
    assert calls == want
