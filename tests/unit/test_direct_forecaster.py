"""The direct forecaster (models.direct, training.direct): equivariance to shift and heading,
the priors on analytic flights, the variance's frame, the training samples' validity mask and
the loss's masking, a tiny fit, and one-line errors (synthetic data)."""

from __future__ import annotations

import math

import numpy as np
import pandas as pd
import pytest
import torch
from test_forecaster import transform, turning_history
from test_forecaster_plan import plan_of, transform_plan

from uam_pinn.data.schema import PLAN, STATES, TRUE_STATES
from uam_pinn.models import forecaster as fc
from uam_pinn.models.direct import (
    DirectConfig,
    DirectForecaster,
    DirectNorm,
    build_direct_head,
    direct_prior,
)
from uam_pinn.models.forecaster import FeatureConfig, ForecastInputError, NetworkConfig
from uam_pinn.training import direct as td
from uam_pinn.training.forecaster import ForecasterTrainConfig

DT = 0.005
HZ = (0.5, 1.0, 2.0, 5.0)
LOOK = (0.0, 0.5, 1.0, 2.0, 5.0)


def random_direct(plan: bool = False, prior: str = "cv", members: int = 3,
                  seed: int = 0) -> DirectForecaster:
    """Untrained weights; feature normalisation fitted on turning histories (and plans), unit
    output std: O(1) residuals of a few ft."""
    feature = FeatureConfig(plan_lookahead_s=LOOK if plan else ())
    config = DirectConfig(feature=feature, horizons_s=HZ, prior=prior)
    net = NetworkConfig(members=members, hidden=(32, 32), seed=seed)
    hist = turning_history(32, seed=seed + 1)
    buf = fc.subsample(hist, feature)
    pts = plan_of(hist, 6.0, seed)[:, feature.plan_offsets] if plan else None
    feats = fc.step_inputs(buf, pts)
    norm = DirectNorm(torch.from_numpy(feats.mean(0)), torch.from_numpy(feats.std(0) + 1e-6),
                      torch.zeros(len(HZ), 12, dtype=torch.float64),
                      torch.ones(len(HZ), 12, dtype=torch.float64))
    return DirectForecaster(config, net, build_direct_head(config, net), norm)


def zero_direct(prior: str = "cv", plan: bool = False) -> DirectForecaster:
    """Zero weights, zero residual mean: every horizon is the prior alone (no motion of the
    other states); variance ~1e-6 * std^2."""
    model = random_direct(plan=plan, prior=prior)
    with torch.no_grad():
        for p in model.head.body.parameters():
            p.zero_()
        model.head.body.biases[-1][..., len(HZ) * 12:] = -30.0
    return DirectForecaster(model.config, model.net, model.head, model.norm)


@pytest.mark.parametrize("angle", [0.0, 0.7, -2.9, 3 * math.pi + 0.1])
@pytest.mark.parametrize("shift", [(5000.0, -5000.0), (-5000.0, 5000.0)])
def test_forecast_equivariant_to_shift_and_heading(angle: float, shift) -> None:
    model = random_direct()
    hist = turning_history(4, seed=7)
    a = model.forecast(hist, HZ)
    b = model.forecast(transform(hist, angle, shift), HZ)
    exp = transform(a.mean, angle, shift)
    np.testing.assert_allclose(b.mean[..., 0:3], exp[..., 0:3], rtol=0, atol=1e-6)
    np.testing.assert_allclose(b.mean[..., 3:], exp[..., 3:], rtol=0, atol=1e-9)
    # the horizontal variance turns with the frame: its trace and the vertical one stay
    for var in ("epistemic_var", "aleatoric_var", "total_var"):
        va, vb = getattr(a, var), getattr(b, var)
        np.testing.assert_allclose(vb[..., 0] + vb[..., 1], va[..., 0] + va[..., 1], rtol=1e-9)
        np.testing.assert_allclose(vb[..., 2:], va[..., 2:], rtol=1e-9)
    assert np.ptp(a.mean[..., 0]) > 1.0  # not a constant: the test could fail


@pytest.mark.parametrize("angle", [0.4, -2.0])
def test_plan_model_equivariant_with_the_plan_moved_alike(angle: float) -> None:
    model = random_direct(plan=True, prior="plan")
    hist = turning_history(3, seed=9)
    plan = plan_of(hist, 6.0, seed=2)
    a = model.forecast(hist, HZ, flight_plan=plan)
    b = model.forecast(transform(hist, angle, (4000.0, 3000.0)), HZ,
                       flight_plan=transform_plan(plan, angle, (4000.0, 3000.0)))
    exp = transform(a.mean, angle, (4000.0, 3000.0))
    np.testing.assert_allclose(b.mean[..., 0:3], exp[..., 0:3], rtol=0, atol=1e-6)
    # and the plan really enters: another plan, another forecast
    c = model.forecast(hist, HZ, flight_plan=plan_of(hist, 6.0, seed=5))
    assert np.abs(c.mean[..., 0:3] - a.mean[..., 0:3]).max() > 1.0


def straight_flight(psi: float, theta: float, u: float, seconds: float = 2.5) -> np.ndarray:
    """(T, 12) noise-free steady straight flight at heading psi and pitch theta (no wind,
    alpha 0): the velocity is u along the body x axis."""
    t = np.arange(round(seconds / DT) + 1) * DT
    vel = u * np.array([math.cos(theta) * math.cos(psi), math.cos(theta) * math.sin(psi),
                        -math.sin(theta)])
    s = np.zeros((len(t), 12))
    s[:, 0:3] = np.array([300.0, -200.0, -500.0]) + t[:, None] * vel
    s[:, 3] = u
    s[:, 10], s[:, 11] = theta, psi
    return s


def test_cv_prior_alone_flies_a_straight_line_exactly() -> None:
    hist = straight_flight(psi=2.2, theta=0.06, u=110.0)
    out = zero_direct().forecast(hist, HZ)
    vel = 110.0 * np.array([math.cos(0.06) * math.cos(2.2), math.cos(0.06) * math.sin(2.2),
                            -math.sin(0.06)])
    exp = hist[-1, 0:3] + np.asarray(HZ)[:, None] * vel
    np.testing.assert_allclose(out.mean[:, 0:3], exp, rtol=0, atol=1e-6)
    np.testing.assert_allclose(out.mean[:, 3:], np.broadcast_to(hist[-1, 3:], (len(HZ), 9)),
                               atol=1e-9)
    assert out.epistemic_var.max() < 1e-20  # members agree exactly


def test_plan_prior_alone_goes_where_the_plan_says() -> None:
    hist = turning_history(2, seed=4)
    plan = plan_of(hist, 6.0, seed=1)
    out = zero_direct(prior="plan", plan=True).forecast(hist, HZ, flight_plan=plan)
    at = [round(h / DT) for h in HZ]
    np.testing.assert_allclose(out.mean[..., 0:3], plan[:, at, 0:3], rtol=0, atol=1e-6)


def test_aleatoric_variance_is_rotated_from_the_local_frame_to_ned() -> None:
    # heading 90 deg: local x (along the heading) is east, local y is south
    model = zero_direct()
    with torch.no_grad():
        raw = model.head.body.biases[-1]
        raw[..., len(HZ) * 12:] = 0.0
        raw[..., len(HZ) * 12 + 0] = 5.0   # horizon 0, local x: large variance
    hist = straight_flight(psi=math.pi / 2, theta=0.0, u=80.0)
    var = model.forecast(hist, HZ).aleatoric_var
    big = math.log1p(math.exp(5.0))
    assert var[0, 1] == pytest.approx(big, rel=1e-5)        # east gets local x
    assert var[0, 0] == pytest.approx(math.log1p(1.0), rel=1e-5)  # north gets local y


def segment_frame(n_segments: int = 3, seconds: float = 8.0, seed: int = 0) -> pd.DataFrame:
    """Straight flights at random heading and speed: measured = truth + sensor-scale noise;
    the plan: the truth itself (ref_* columns)."""
    rng = np.random.default_rng(seed)
    rows = []
    for sid in range(n_segments):
        s = straight_flight(psi=rng.uniform(-3, 3), theta=0.0, u=rng.uniform(40, 120), seconds=seconds)
        t = np.arange(len(s)) * DT
        meas = s + rng.standard_normal(s.shape) * np.repeat([0.1, 0.05, 0.002, 0.001], 3)
        vel = np.stack([s[:, 3] * np.cos(s[:, 11]), s[:, 3] * np.sin(s[:, 11]),
                        np.zeros(len(s))], 1)
        ref = np.concatenate([s[:, 0:3], vel, s[:, 11:12]], 1)
        df = pd.DataFrame(meas, columns=list(STATES))
        df[list(TRUE_STATES)] = s
        df[list(PLAN)] = ref
        df["segment_id"], df["t"] = sid, t
        rows.append(df)
    return pd.concat(rows, ignore_index=True)


def test_samples_mark_the_horizons_past_the_segment_end_invalid() -> None:
    feature = FeatureConfig(history_s=1.0, history_fit_s=0.1)
    config = DirectConfig(feature=feature, horizons_s=(0.5, 2.0, 5.0))
    frame = segment_frame(n_segments=2, seconds=8.0)
    seq = td.build_direct_samples(frame, config, origins_stride_s=0.5)
    n = round(8.0 / DT) + 1
    first = feature.n_samples - 1                     # the first origin with a full window
    origins = np.arange(first, n - round(0.5 / DT), round(0.5 / DT))
    assert len(seq) == 2 * len(origins)
    valid = np.isfinite(seq.truth[..., 0].numpy())
    for j, h in enumerate(config.horizons_s):
        expect = origins + round(h / DT) < n
        assert (valid[:len(origins), j] == expect).all()
    assert valid[:, 0].all() and not valid[:, 2].all() and valid[:, 2].any()
    # the buffer is in the origin's own frame: its latest position is 0
    assert torch.abs(seq.buffer[:, -1, 0:3]).max() < 1e-4


def test_loss_ignores_invalid_horizons_and_has_finite_gradients() -> None:
    feature = FeatureConfig(history_s=1.0, history_fit_s=0.1)
    config = DirectConfig(feature=feature, horizons_s=(0.5, 2.0, 5.0))
    seq = td.build_direct_samples(segment_frame(2, 8.0), config, 0.5)
    norm = td.fit_direct_norm(seq, config).to(torch.float32)
    head = build_direct_head(config, NetworkConfig(members=2, hidden=(8,)))
    loss = td.direct_loss(norm, config)
    out = loss(head, seq)
    out["nll"].backward()
    assert torch.isfinite(out["nll"])
    assert all(torch.isfinite(p.grad).all() for p in head.parameters())
    # a sample whose every horizon lies past its segment's end adds nothing to the loss
    dead = seq.take(torch.tensor([0]))
    dead = td.Sequences(dead.buffer + 3.0, torch.full_like(dead.truth, float("nan")))
    both = td.Sequences(torch.cat([seq.buffer, dead.buffer]), torch.cat([seq.truth, dead.truth]))
    with torch.no_grad():
        assert float(loss(head, both)["nll"]) == pytest.approx(float(loss(head, seq)["nll"]),
                                                               rel=1e-6)
        # while a valid sample does change it
        live = td.Sequences(torch.cat([seq.buffer, seq.buffer[:1] + 3.0]),
                            torch.cat([seq.truth, seq.truth[:1]]))
        assert float(loss(head, live)["nll"]) != pytest.approx(float(loss(head, seq)["nll"]),
                                                               rel=1e-6)


def test_tiny_fit_learns_straight_flight_better_than_untrained() -> None:
    frame = segment_frame(n_segments=6, seconds=8.0, seed=3)
    val = segment_frame(n_segments=2, seconds=8.0, seed=4)
    feature = FeatureConfig(history_s=1.0, history_fit_s=0.1)
    cfg = ForecasterTrainConfig(feature=feature, members=2, hidden=(16,), epochs=6, lr=3e-3,
                                batch_size=64, origins_stride_s=0.1, noise_injection=False,
                                patience=6, seed=1)
    model, info = td.train_direct(frame, val, cfg, horizons_s=(0.5, 2.0))
    hist = val[val.segment_id == 0][list(STATES)].to_numpy()[:feature.n_samples + 50]
    truth = val[val.segment_id == 0][list(TRUE_STATES)].to_numpy()
    last = feature.n_samples + 49
    out = model.forecast(hist, (0.5, 2.0))
    err = np.linalg.norm(out.mean[:, 0:3] - truth[[last + 100, last + 400], 0:3], axis=1)
    assert err[1] < 5.0  # 2 s of straight flight at 40-120 ft/s: within a few feet
    hist_nll = [r["val_nll"] for r in info["history"]]
    assert min(hist_nll) < hist_nll[0]


def test_one_line_errors() -> None:
    model = random_direct()
    hist = turning_history(1, seed=1)[0]
    with pytest.raises(ForecastInputError, match=r"horizons_s 3 s: .*predicts only 0.5, 1, 2, 5 s"):
        model.forecast(hist, [1.0, 3.0])
    with pytest.raises(ForecastInputError, match="trained without the flight plan"):
        model.forecast(hist, [1.0], flight_plan=np.zeros((10, 7)))
    with pytest.raises(ForecastInputError, match="trained with the flight plan"):
        random_direct(plan=True).forecast(hist, [1.0])
    with pytest.raises(ForecastInputError, match="history holds"):
        model.forecast(hist[:10], [1.0])
    with pytest.raises(ValueError, match="ascending"):
        DirectConfig(horizons_s=(2.0, 1.0))
    with pytest.raises(ValueError, match="prior = .plan. needs every horizon"):
        DirectConfig(feature=FeatureConfig(plan_lookahead_s=(0.0, 1.0)), horizons_s=(1.0, 2.0),
                     prior="plan")
    with pytest.raises(ValueError, match="prior = 'x': allowed cv, plan"):
        DirectConfig(prior="x")


def test_single_history_gives_h_by_12_and_matches_the_batch() -> None:
    model = random_direct()
    hist = turning_history(2, seed=3)
    batch = model.forecast(hist, HZ)
    one = model.forecast(hist[1], HZ)
    assert one.mean.shape == (len(HZ), 12)
    np.testing.assert_allclose(one.mean, batch.mean[1], atol=1e-9)
    np.testing.assert_allclose(one.total_var, batch.total_var[1], rtol=1e-9)
    assert direct_prior(torch.zeros(1, 12, dtype=torch.float64), model.config).shape == (1, 4, 12)


def test_blend_weight_is_the_least_squares_share_of_the_plan() -> None:
    # truth = constant velocity + 0.7 x (plan - constant velocity) at every horizon: w = 0.7
    look = (0.0, 0.5, 2.0)
    feature = FeatureConfig(history_s=1.0, plan_lookahead_s=look)
    config = DirectConfig(feature=feature, horizons_s=(0.5, 2.0), prior="blend")
    rng = np.random.default_rng(0)
    bufs, truths, plans = [], [], []
    for _ in range(20):
        hist = straight_flight(psi=rng.uniform(-3, 3), theta=0.0, u=rng.uniform(40, 100))
        buf = fc.subsample(hist[None], feature)[0]
        base = buf[-1]
        vel = base[3] * np.array([math.cos(base[11]), math.sin(base[11]), 0.0])
        pts = np.zeros((len(look), 7))
        truth = np.tile(base, (2, 1))
        for j, h in enumerate(look):
            off = rng.normal(0.0, 20.0, 3)
            pts[j, 0:3] = base[0:3] + vel * h + off
            if h in config.horizons_s:
                truth[config.horizons_s.index(h), 0:3] = base[0:3] + vel * h + 0.7 * off
        bufs.append(buf), truths.append(truth), plans.append(pts[None])
    seq = td.Sequences(*(torch.from_numpy(np.stack(a)) for a in (bufs, truths, plans)))
    np.testing.assert_allclose(td.blend_weights(seq, config), [0.7, 0.7], atol=1e-9)
    norm = td.fit_direct_norm(seq, config)
    np.testing.assert_allclose(norm.plan_weight.numpy(), [0.7, 0.7], atol=1e-9)
    # with the weights the prior is exact: the residual's position part is zero
    res = td._residual(seq.buffer, seq.truth, config, seq.plan[:, 0], norm.plan_weight)
    assert float(res[..., 0:3].abs().max()) < 1e-9
    # from plan_from_s on the prior is the plan itself
    late = DirectConfig(feature=feature, horizons_s=(0.5, 2.0), prior="blend", plan_from_s=2.0)
    np.testing.assert_allclose(td.blend_weights(seq, late), [0.7, 1.0], atol=1e-9)


def test_save_and_load_give_the_same_forecasts(tmp_path) -> None:
    from uam_pinn.models.direct import load_direct, save_direct
    from uam_pinn.models.forecaster_loading import load_forecaster_folder

    for plan, prior in ((False, "cv"), (True, "plan")):
        model = random_direct(plan=plan, prior=prior)
        folder = save_direct(tmp_path / f"m{plan}", model)
        hist = turning_history(2, seed=5)
        fp = plan_of(hist, 6.0, seed=3) if plan else None
        want = model.forecast(hist, HZ, flight_plan=fp)
        for loader in (load_direct, load_forecaster_folder):
            got = loader(folder).forecast(hist, HZ, flight_plan=fp)
            np.testing.assert_array_equal(got.mean, want.mean)
            np.testing.assert_array_equal(got.total_var, want.total_var)


def test_blend_model_round_trips_its_weights(tmp_path) -> None:
    from uam_pinn.models.direct import load_direct, save_direct

    model = random_direct(plan=True, prior="plan")
    config = DirectConfig(feature=model.feature, horizons_s=HZ, prior="blend", plan_from_s=2.0)
    norm = DirectNorm(model.norm.feat_mean, model.norm.feat_std, model.norm.out_mean,
                      model.norm.out_std, torch.tensor([0.2, 0.5, 1.0, 1.0], dtype=torch.float64))
    blend = DirectForecaster(config, model.net, model.head, norm)
    back = load_direct(save_direct(tmp_path / "b", blend))
    assert back.config == config and torch.equal(back.norm.plan_weight, norm.plan_weight)
    hist = turning_history(1, seed=2)
    fp = plan_of(hist, 6.0, seed=1)
    np.testing.assert_array_equal(back.forecast(hist, HZ, flight_plan=fp).mean,
                                  blend.forecast(hist, HZ, flight_plan=fp).mean)


def test_corrupt_or_foreign_folders_are_one_line_errors(tmp_path) -> None:
    import json

    from uam_pinn.models.direct import WEIGHTS, load_direct, save_direct
    from uam_pinn.models.forecaster_loading import load_forecaster_folder

    folder = save_direct(tmp_path / "m", random_direct())
    raw = bytearray((folder / WEIGHTS).read_bytes())
    raw[-3] ^= 0xFF  # one weight's bytes
    (folder / WEIGHTS).write_bytes(bytes(raw))
    with pytest.raises(ValueError, match="do not match the digest"):
        load_direct(folder)
    (tmp_path / "x").mkdir()
    (tmp_path / "x" / "config.json").write_text(json.dumps({"format": "gmr-v1"}))
    with pytest.raises(ValueError, match=r"format 'gmr-v1'; a forecaster folder holds one of "
                                         r"'forecaster-v1', 'direct-forecaster-v1'"):
        load_forecaster_folder(tmp_path / "x")
    with pytest.raises(ValueError, match="format 'gmr-v1', expected 'direct-forecaster-v1'"):
        load_direct(tmp_path / "x")
    with pytest.raises(ValueError, match="forecaster config not found"):
        load_forecaster_folder(tmp_path / "nothing")


def test_the_served_pyfunc_model_answers_from_a_direct_folder(tmp_path) -> None:
    from types import SimpleNamespace

    from mlflow.exceptions import MlflowException

    from uam_pinn.models.direct import save_direct
    from uam_pinn.serving import forecasts
    from uam_pinn.serving.pyfunc_forecaster import ForecasterModel

    model = random_direct()
    folder = save_direct(tmp_path / "m", model)
    served = ForecasterModel()
    served.load_context(SimpleNamespace(artifacts={"model_dir": str(folder)}))
    hist = turning_history(1, seed=8)[0]
    table = pd.DataFrame(hist, columns=list(STATES))
    answer = served.predict(None, table, {"horizons_s": [1.0, 5.0]})
    assert list(answer.columns) == list(forecasts.ANSWER_COLUMNS) and len(answer) == 2
    want = model.forecast(hist, [1.0, 5.0])
    np.testing.assert_allclose(answer["x_mean"].to_numpy(), want.mean[:, 0], rtol=1e-12)
    with pytest.raises(MlflowException, match="predicts only 0.5, 1, 2, 5 s"):
        served.predict(None, table, {"horizons_s": [3.0]})


def test_the_public_loader_and_the_cli_read_a_direct_folder(tmp_path) -> None:
    import subprocess
    import sys

    import uam_pinn
    from uam_pinn.models.direct import save_direct

    model = random_direct()
    folder = save_direct(tmp_path / "m", model)
    hist = turning_history(1, seed=6)[0]
    got = uam_pinn.load_forecaster(folder).forecast(hist, [0.5, 2.0])
    np.testing.assert_array_equal(got.mean, model.forecast(hist, [0.5, 2.0]).mean)
    pd.DataFrame(hist, columns=list(STATES)).to_parquet(tmp_path / "h.parquet")
    cmd = [sys.executable, "-m", "uam_pinn.serving.cli", "forecast", "--model", str(folder),
           "--input", str(tmp_path / "h.parquet"), "--output", str(tmp_path / "o.parquet")]
    ok = subprocess.run(cmd + ["--horizons", "0.5,2"], capture_output=True, text=True)
    assert ok.returncode == 0, ok.stderr[-2000:]
    out = pd.read_parquet(tmp_path / "o.parquet")
    np.testing.assert_allclose(out["x_mean"].to_numpy(), got.mean[:, 0], rtol=1e-12)
    bad = subprocess.run(cmd + ["--horizons", "3"], capture_output=True, text=True)
    assert bad.returncode == 2 and bad.stderr.count("\n") == 1
    assert "predicts only 0.5, 1, 2, 5 s" in bad.stderr
