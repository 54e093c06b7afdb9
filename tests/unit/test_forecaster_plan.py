"""The plan model (forecaster + flight plan): which plan points each step sees, equivariance
with the plan shifted and rotated alike, the plan really steering the forecast, the training
sequences' plan frame, and one-line errors (synthetic data, untrained or tiny models)."""

from __future__ import annotations

import math

import numpy as np
import pandas as pd
import pytest
import torch
from test_forecaster import (
    random_forecaster,
    transform,
    turning_history,
    zero_residual_model,
)

from uam_pinn.data.schema import PLAN, STATES, TRUE_STATES
from uam_pinn.models import forecaster as fc
from uam_pinn.models.forecaster import (
    FeatureConfig,
    FeatureNorm,
    Forecaster,
    NetworkConfig,
    build_head,
    load_forecaster,
    save_forecaster,
)
from uam_pinn.training import forecaster as tf

DT = 0.005
LOOK = (0.0, 0.5, 1.0)


def plan_of(history: np.ndarray, seconds: float, seed: int = 0) -> np.ndarray:
    """(N, P, 7) plans starting at each history's last sample: straight lines a random few ft
    sideways and above or below it, at a random heading offset, speed and climb rate (the plan is not the
    state)."""
    rng = np.random.default_rng(seed)
    n = history.shape[0]
    t = np.arange(round(seconds / DT) + 1) * DT
    last = history[:, -1]
    psi = last[:, 11][:, None] + rng.uniform(-0.3, 0.3, (n, 1))
    off = rng.uniform(-20, 20, (n, 1))
    speed, vd = rng.uniform(60, 100, (n, 1)), rng.uniform(-3, 3, (n, 1))
    x = last[:, 0:1] + speed * np.cos(psi) * t - off * np.sin(psi)
    y = last[:, 1:2] + speed * np.sin(psi) * t + off * np.cos(psi)
    z = last[:, 2:3] + rng.uniform(-10, 10, (n, 1)) + vd * t
    vn, ve = speed * np.cos(psi), speed * np.sin(psi)
    return np.stack(np.broadcast_arrays(x, y, z, vn, ve, vd, psi + 0 * x), -1)


def plan_forecaster(members: int = 3, seed: int = 0) -> Forecaster:
    """Untrained plan model; normalisation fitted on features of turning histories and plans."""
    feature = FeatureConfig(plan_lookahead_s=LOOK)
    net = NetworkConfig(members=members, hidden=(32, 32), seed=seed)
    hist = turning_history(64, seed=seed + 1)
    plan = plan_of(hist, 3.0, seed)
    buf = torch.from_numpy(fc.subsample(hist, feature))
    pts = torch.from_numpy(fc.plan_points(plan, feature, 1)[:, 0])
    feats = fc.step_inputs(buf, pts).numpy()
    inc = fc.local_increment(buf[:, -2, :], buf[:, -1, :]).numpy()
    return Forecaster(feature, net, build_head(feature, net), FeatureNorm.fit(feats, inc))


def transform_plan(plan: np.ndarray, angle: float, shift: tuple[float, float]) -> np.ndarray:
    """``transform`` for plans: positions rotated and shifted, NED velocity rotated, heading
    turned."""
    out = plan.copy()
    c, s = math.cos(angle), math.sin(angle)
    out[..., 0] = c * plan[..., 0] - s * plan[..., 1] + shift[0]
    out[..., 1] = s * plan[..., 0] + c * plan[..., 1] + shift[1]
    out[..., 3] = c * plan[..., 3] - s * plan[..., 4]
    out[..., 4] = s * plan[..., 3] + c * plan[..., 4]
    out[..., 6] = plan[..., 6] + angle
    return out


def test_plan_points_index_each_step_and_hold_the_end() -> None:
    feature = FeatureConfig(plan_lookahead_s=(0.0, 0.5))
    plan = np.arange(300, dtype=float)[:, None] * np.ones(7)   # value = sample index
    pts = fc.plan_points(plan, feature, n_steps=4)
    assert pts.shape == (4, 2, 7)
    # step k starts 20 k samples (0.1 s) after the origin and sees +0 and +100 samples
    np.testing.assert_array_equal(pts[:, 0, 0], [0, 20, 40, 60])
    np.testing.assert_array_equal(pts[:, 1, 0], [100, 120, 140, 160])
    short = fc.plan_points(plan[:130], feature, n_steps=4)     # ends at sample 129
    np.testing.assert_array_equal(short[:, 1, 0], [100, 120, 129, 129])


def test_plan_features_match_a_hand_computed_case() -> None:
    state = torch.zeros(12, dtype=torch.float64)
    state[0], state[1], state[2], state[11] = 100.0, 200.0, -50.0, math.pi / 2  # heading east
    point = torch.tensor([[100.0, 230.0, -60.0, 0.0, 80.0, -2.0, math.pi / 2 + 0.1]],
                         dtype=torch.float64)
    f = fc.plan_features(state, point).numpy()
    # 30 ft east is 30 ft ahead, 10 ft up is dz = -10; 80 ft/s east is 80 ft/s forward
    np.testing.assert_allclose(f, [30.0, 0.0, -10.0, 80.0, 0.0, -2.0, math.sin(0.1),
                                   math.cos(0.1)], atol=1e-12)


@pytest.mark.parametrize("angle", [0.0, 1.3, -2.5])
@pytest.mark.parametrize("shift", [(5000.0, -5000.0), (-5000.0, 5000.0)])
def test_plan_forecast_equivariant_to_shift_and_heading(angle: float, shift) -> None:
    model = plan_forecaster()
    hist = turning_history(4, seed=5)
    plan = plan_of(hist, 6.0, seed=2)
    horizons = [0.5, 2.0, 5.0]
    a = model.rollout(hist, horizons, np.random.default_rng(1), flight_plan=plan)
    b = model.rollout(transform(hist, angle, shift), horizons, np.random.default_rng(1),
                      flight_plan=transform_plan(plan, angle, shift))
    expected = transform(a.mean, angle, shift)
    np.testing.assert_allclose(b.mean[..., 0:3], expected[..., 0:3], rtol=0, atol=1e-6)
    np.testing.assert_allclose(b.mean[..., 3:], expected[..., 3:], rtol=0, atol=1e-9)
    assert np.abs(a.mean[..., 0:2] - b.mean[..., 0:2]).max() > 1000.0


def test_the_plan_steers_the_forecast() -> None:
    # Guards the test above: a plan that is rotated alone (not the history) changes the
    # forecast, so the plan features are really read.
    model = plan_forecaster()
    hist = turning_history(3, seed=9)
    plan = plan_of(hist, 6.0, seed=3)
    a = model.rollout(hist, [2.0], None, sample_aleatoric=False, flight_plan=plan)
    moved = plan.copy()
    moved[..., 0:2] += 300.0
    b = model.rollout(hist, [2.0], None, sample_aleatoric=False, flight_plan=moved)
    assert np.abs(a.mean - b.mean).max() > 1e-3


def test_sequence_plan_frame_gives_the_same_features_as_the_world_frame() -> None:
    # The training sequences store the plan in the origin's frame; the features seen from
    # the origin state must equal those of the world-frame plan seen from the world state.
    hist = turning_history(5, seed=4)
    feature = FeatureConfig(plan_lookahead_s=LOOK)
    buf = fc.subsample(hist, feature)
    plan = plan_of(hist, 3.0, seed=1)
    pts = fc.plan_points(plan, feature, 2)                       # (N, 2, L, 7)
    framed_buf, _ = tf._to_origin_frame(buf, buf[:, -1:, :])
    framed_pts = tf._plan_to_origin_frame(buf, pts)
    for k in range(2):
        world = fc.plan_features(torch.from_numpy(buf[:, -1]), torch.from_numpy(pts[:, k]))
        local = fc.plan_features(torch.from_numpy(framed_buf[:, -1]),
                                 torch.from_numpy(framed_pts[:, k]))
        np.testing.assert_allclose(local.numpy(), world.numpy(), atol=1e-9)


def _frame(n_seg: int = 3, seconds: float = 4.0) -> pd.DataFrame:
    """Segments of measured = true = a turning flight, with a straight plan."""
    rows = []
    for sid in range(n_seg):
        h = turning_history(1, seconds, seed=sid)[0]
        plan = plan_of(h[None, :1], seconds, seed=sid)[0]
        df = pd.DataFrame(h, columns=list(STATES))
        for s, t in zip(STATES, TRUE_STATES):
            df[t] = df[s]
        for i, c in enumerate(PLAN):
            df[c] = plan[:, i]
        df.insert(0, "t", np.arange(len(h)) * DT)
        df.insert(0, "segment_id", sid)
        rows.append(df)
    return pd.concat(rows, ignore_index=True)


def test_plan_model_trains_saves_and_reloads(tmp_path) -> None:
    frame = _frame()
    cfg = tf.ForecasterTrainConfig(feature=FeatureConfig(plan_lookahead_s=LOOK), members=2,
                                   hidden=(16,), epochs=2, unroll=2, origins_stride_s=0.5,
                                   batch_size=64)
    model, info = tf.train_forecaster(frame, frame, cfg)
    assert model.uses_plan and info["n_train_sequences"] > 0
    assert model.norm.feat_mean.shape == (cfg.feature.n_features,)
    assert cfg.feature.n_features == FeatureConfig().n_features + len(LOOK) * fc.PER_PLAN_POINT
    save_forecaster(tmp_path, model)
    back = load_forecaster(tmp_path)
    assert back.feature.plan_lookahead_s == LOOK
    hist = turning_history(2, seed=11)
    plan = plan_of(hist, 3.0)
    a = model.forecast(hist, [1.0, 2.0], flight_plan=plan)
    b = back.forecast(hist, [1.0, 2.0], flight_plan=plan)
    np.testing.assert_array_equal(a.mean, b.mean)


def test_plan_columns_required_for_training() -> None:
    frame = _frame(1).drop(columns=["ref_psi"])
    with pytest.raises(ValueError, match="ref_psi"):
        tf.build_sequences(frame, FeatureConfig(plan_lookahead_s=LOOK), 2, 0.5)


@pytest.mark.parametrize(("plan", "match"), [
    (None, "trained with the flight plan"),
    (np.zeros((3, 7)), r"flight_plan must be \(2, P, 7\)"),
    (np.zeros((2, 10, 6)), r"flight_plan must be \(2, P, 7\)"),
    (np.full((2, 10, 7), np.nan), "NaN"),
    ("abc", "numeric"),
])
def test_bad_plan_one_line_error(plan, match: str) -> None:
    model = plan_forecaster()
    hist = turning_history(2, seed=1)
    with pytest.raises(ValueError, match=match) as info:
        model.forecast(hist, [1.0], flight_plan=plan)
    assert "\n" not in str(info.value)


def test_single_history_takes_a_single_plan() -> None:
    model = plan_forecaster()
    hist = turning_history(1, seed=1)
    plan = plan_of(hist, 3.0)
    one = model.forecast(hist[0], [1.0], flight_plan=plan[0])
    many = model.forecast(hist, [1.0], flight_plan=plan)
    assert one.mean.shape == (1, 12)
    np.testing.assert_allclose(one.mean, many.mean[0], atol=1e-12)


@pytest.mark.parametrize("bad", [-0.5, 0.0123, math.nan])
def test_bad_lookahead_refused(bad: float) -> None:
    with pytest.raises(ValueError, match=r"plan_lookahead_s\[1\]"):
        FeatureConfig(plan_lookahead_s=(0.0, bad))


# --------------------------------------------------------------------------- tables and CLI
def _plan_table(plan: np.ndarray, ids: list) -> pd.DataFrame:
    parts = []
    for k, p in zip(ids, plan):
        part = pd.DataFrame(p, columns=list(PLAN))
        part.insert(0, "history", k)
        parts.append(part)
    return pd.concat(parts, ignore_index=True)


def test_plans_from_table_follow_the_history_ids() -> None:
    from uam_pinn.serving import forecasts

    plan = plan_of(turning_history(3, seed=2), 1.0)
    table = _plan_table(plan, ["a", "b", "c"])
    got = forecasts.plans_from_table(table.iloc[::-1].iloc[::-1], ["c", "a", "b"])
    np.testing.assert_array_equal(got, plan[[2, 0, 1]])
    single = forecasts.plans_from_table(table[table.history == "b"].drop(columns="history"), [0])
    np.testing.assert_array_equal(single[0], plan[1])


@pytest.mark.parametrize(("change", "needle"), [
    (lambda t: t.drop(columns="ref_vd"), "missing ref_vd"),
    (lambda t: t.assign(extra=1.0), "unexpected extra"),
    (lambda t: t.assign(ref_x=np.nan), "non-finite"),
    (lambda t: t[t.history != "b"], "no rows for history 'b'"),
    (lambda t: t.iloc[:-1], "different lengths"),
])
def test_bad_plan_table_is_one_line(change, needle: str) -> None:
    from uam_pinn.serving import forecasts

    table = _plan_table(plan_of(turning_history(2, seed=2), 1.0), ["a", "b"])
    with pytest.raises(ValueError, match=needle) as info:
        forecasts.plans_from_table(change(table), ["a", "b"])
    assert "\n" not in str(info.value)


def test_cli_forecast_with_plan_matches_the_api(tmp_path, capsys) -> None:
    from uam_pinn.serving import cli

    model = plan_forecaster()
    save_forecaster(tmp_path / "m", model)
    hist = turning_history(2, seed=6)
    plan = plan_of(hist, 3.0, seed=6)
    rows = []
    for k, h in zip(["a", "b"], hist):
        part = pd.DataFrame(h, columns=list(STATES))
        part.insert(0, "history", k)
        rows.append(part)
    pd.concat(rows).to_parquet(tmp_path / "h.parquet")
    _plan_table(plan, ["a", "b"]).to_parquet(tmp_path / "p.parquet")
    args = ["forecast", "--model", str(tmp_path / "m"), "--input", str(tmp_path / "h.parquet"),
            "--output", str(tmp_path / "o.parquet"), "--horizons", "1,2"]
    assert cli.main(args + ["--plan", str(tmp_path / "p.parquet")]) == 0
    out = pd.read_parquet(tmp_path / "o.parquet")
    want = load_forecaster(tmp_path / "m").forecast(hist, [1.0, 2.0], flight_plan=plan)
    np.testing.assert_allclose(out["x_mean"].to_numpy(), want.mean[..., 0].ravel(), atol=1e-9)
    # without --plan: one line, nothing written
    (tmp_path / "o.parquet").unlink()
    assert cli.main(args) == 2
    err = capsys.readouterr().err
    assert "needs --plan" in err and err.count("\n") == 1
    assert not (tmp_path / "o.parquet").exists()


def test_plan_following_reads_the_plan_at_each_horizon_and_holds_its_end() -> None:
    from uam_pinn.models.kinematic import plan_following

    plan = np.zeros((1, 301, 7))
    plan[0, :, 0] = np.arange(301) * 0.5          # x: 0.5 ft per 5 ms sample = 100 ft/s
    plan[0, :, 3] = 100.0
    fc = plan_following(plan, DT, (0.5, 1.0, 2.0))  # 2 s lies past the plan's 1.5 s
    np.testing.assert_allclose(fc.pos_mean[0, :, 0], [50.0, 100.0, 150.0])
    np.testing.assert_allclose(fc.vel_mean[0, :, 0], 100.0)
    assert fc.pos_var is None
    with pytest.raises(ValueError, match=r"\(N, P, 7\)"):
        plan_following(plan[0], DT, (1.0,))


def test_zero_residual_with_the_plan_prior_follows_the_plan_exactly() -> None:
    # Zero weights, zero increment mean: the plan model with the plan prior moves exactly as
    # its plan does, so an aircraft on its plan stays on it (here a climbing turn).
    model = zero_residual_model(FeatureConfig(plan_lookahead_s=(0.0, 0.1, 1.0), plan_prior=True))
    t = np.arange(-200, 1201) * DT                       # 1 s of history, 6 s of plan
    psi = 0.3 + 0.1 * t
    x, y = 2000 + 800 * np.sin(psi), -3000 - 800 * np.cos(psi)   # 80 ft/s on an 800 ft circle
    z = -400 - 5 * t
    ref = np.stack([x, y, z, 80 * np.cos(psi), 80 * np.sin(psi), 0 * t - 5, psi], -1)
    hist = np.zeros((201, 12))
    hist[:, 0:3], hist[:, 11], hist[:, 3] = ref[:201, 0:3], psi[:201], 80.0
    out = model.rollout(hist[None], [0.5, 3.0, 6.0], sample_aleatoric=False,
                        flight_plan=ref[None, 200:])
    for i, h in enumerate([0.5, 3.0, 6.0]):
        k = 200 + round(h / DT)
        np.testing.assert_allclose(out.mean[0, i, 0:3], ref[k, 0:3], atol=1e-6)
        np.testing.assert_allclose(out.mean[0, i, 11], psi[k], atol=1e-9)


def test_plan_prior_needs_zero_and_the_step_among_the_lookaheads() -> None:
    with pytest.raises(ValueError, match="plan_prior needs 0 and step_s"):
        FeatureConfig(plan_lookahead_s=(0.0, 0.5), plan_prior=True)


@pytest.mark.parametrize("kind", ["plain", "kinematic_prior", "plan", "plan_prior"])
def test_inference_rollout_follows_the_training_unroll(kind: str) -> None:
    # Two independent chains over the same frame algebra: the rollout (numpy, the forecaster's
    # inference path) and the training unroll (torch, the multi-step loss) must give the same
    # mean path, step for step, for 20 learned steps. Fails if either leaves out or reorders a
    # part of the step (normalisation, prior, composition, buffer shift, plan points).
    import copy

    from uam_pinn.training.forecaster import unroll_loss

    base = plan_forecaster(seed=3) if kind.startswith("plan") else random_forecaster(seed=3)
    feature = {"plain": FeatureConfig(), "kinematic_prior": FeatureConfig(kinematic_prior=True),
               "plan": FeatureConfig(plan_lookahead_s=LOOK),
               # three plan points, like LOOK (the same number of features), 0 and the step
               "plan_prior": FeatureConfig(plan_lookahead_s=(0.0, 0.1, 1.0), plan_prior=True),
               }[kind]
    model = Forecaster(feature, base.net, base.head, base.norm)
    hist = turning_history(4, seed=11)
    n_steps = 20
    plan = plan_of(hist, 4.0, seed=5) if feature.uses_plan else None
    got = model.rollout(hist, [feature.step_s * (k + 1) for k in range(n_steps)],
                        sample_aleatoric=False, flight_plan=plan).mean  # (N, 20, 12)
    head64 = copy.deepcopy(model.head).double()
    norm64 = model.norm.to(torch.float64)
    buf = torch.from_numpy(fc.subsample(hist, feature))
    pts = None if plan is None else torch.from_numpy(fc.plan_points(plan, feature, n_steps))
    with torch.no_grad():
        states = unroll_loss(head64, norm64, buf, torch.zeros(4, n_steps, 12, dtype=torch.float64),
                             plan=pts, feature=feature, return_states=True)["states"]
    want = states[:, :, 1:].mean(0).numpy()  # the members' mean, as the rollout's mean
    assert np.abs(want - hist[:, -1:, :]).max() > 1.0  # the path moves (not a trivial match)
    np.testing.assert_allclose(got, want, rtol=1e-9, atol=1e-9)
