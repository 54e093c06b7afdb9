"""Tests for the baselines: GMR, naive predictors, the network-baseline specs, the shared
``Predictor`` interface / model folders, and the ``train_baselines`` stage.

References are independent of the code under test: synthetic data with a known conditional
law, ordinary least squares, conditionals written out per sample with scipy, analytic
straight-line kinematics, and the mixture variance from its second moment or Monte Carlo.

Units: ft, ft/s, rad/s, rad. State order: x y z u v w p q r phi theta psi.
"""

from __future__ import annotations

import dataclasses
import importlib.util
import json
import math
import re
import shutil
import sqlite3
from pathlib import Path

import numpy as np
import pytest
import torch
import yaml
from scipy.stats import multivariate_normal
from test_pinn import (  # tests/ is on sys.path (pytest rootdir)
    scaler_of,
    segments_frame,
)

from uam_pinn.data.schema import STATES
from uam_pinn.models import gmr, naive
from uam_pinn.models.loading import load_predictor
from uam_pinn.models.predictor import EnsemblePredictor, ensemble_moments
from uam_pinn.pipeline import train_config
from uam_pinn.pipeline.params import parse_params
from uam_pinn.training import ensemble as fit

REPO_ROOT = Path(__file__).resolve().parents[2]
TRACKING_ENV = ("MLFLOW_TRACKING_URI", "DVC_ROOT", "DVC_STAGE", "DVC_EXP_NAME",
                "DVC_EXP_BASELINE_REV")


@pytest.fixture(autouse=True, scope="module")
def _single_thread():
    n = torch.get_num_threads()
    torch.set_num_threads(1)
    yield
    torch.set_num_threads(n)


def regime_data(n: int, seed: int, noiseless: bool = False):
    """Two regimes split by x[0] (around -0.6 and +0.6), each y = A_k x + b_k + sigma_k e with
    its own A_k, b_k and per-output noise std sigma_k (regime 1 five times noisier)."""
    rng = np.random.default_rng(seed)
    f = np.linspace(0.5, 1.5, 12)
    sig = np.stack([0.02 * f, 0.1 * f])
    A = rng.normal(0.0, 0.5, (2, 12, 12))
    b = rng.normal(0.0, 0.3, (2, 12))
    centres = rng.uniform(-0.5, 0.5, (2, 12))
    centres[:, 0] = (-0.6, 0.6)
    spread = np.full(12, 0.15)
    spread[0] = 0.08

    def draw(m: int):
        k = np.repeat([0, 1], m)
        x = centres[k] + spread * rng.standard_normal((2 * m, 12))
        mean = np.einsum("nij,nj->ni", A[k], x) + b[k]
        y = mean if noiseless else mean + sig[k] * rng.standard_normal((2 * m, 12))
        return x, y, mean, sig[k] ** 2, k

    return draw(n), draw(200)


def fitted(x, y, k, cov="full", reg=1e-8, seed=0) -> gmr.GmrPredictor:
    w, m, c, info = gmr.fit_gmr(x, y, n_components=k, covariance_type=cov, max_iter=500,
                                reg_covar=reg, seed=seed)
    return gmr.GmrPredictor(w, m, c, np.zeros(12), np.ones(12), np.ones(12), "delta", 1,
                            info)


# ------------------------------------------------------------------------------------- GMR

def test_gmr_recovers_two_regime_conditional_mean_and_variance() -> None:
    (x, y, _, _, _), (xt, _, mean_true, var_true, k) = regime_data(3000, seed=1)
    model = fitted(x, y, 2)
    mean, var = model.conditional(xt)
    # mean: RMS error per output below 5 % of that output's std
    rms = np.sqrt(((mean - mean_true) ** 2).mean(axis=0))
    assert np.all(rms < 0.05 * y.std(axis=0)), rms / y.std(axis=0)
    # variance: within a factor 1.25 of the true noise variance in each regime (25x apart)
    for regime in (0, 1):
        ratio = var[k == regime] / var_true[k == regime]
        assert 0.8 < ratio.min() and ratio.max() < 1.25, (regime, ratio.min(), ratio.max())


def test_gmr_one_component_is_ordinary_least_squares() -> None:
    """K = 1: the conditional is the OLS regression of y on (x, 1) and its residual variance
    (divide by N, the ML estimate), here computed with lstsq; and close to the true law."""
    rng = np.random.default_rng(2)
    n = 2000
    x = rng.normal(0.3, 1.0, (n, 12)) @ rng.normal(0, 0.4, (12, 12)) + rng.normal(0, 1, 12)
    A, b = rng.normal(0, 0.7, (12, 12)), rng.normal(0, 1, 12)
    noise_f = rng.normal(0, 0.2, (12, 12))
    y = x @ A.T + b + rng.standard_normal((n, 12)) @ noise_f.T
    model = fitted(x, y, 1, reg=1e-12)
    design = np.hstack([x, np.ones((n, 1))])
    coef, *_ = np.linalg.lstsq(design, y, rcond=None)
    resid_var = ((y - design @ coef) ** 2).mean(axis=0)
    xt = rng.normal(0, 1.5, (100, 12))
    mean, var = model.conditional(xt)
    np.testing.assert_allclose(mean, np.hstack([xt, np.ones((100, 1))]) @ coef,
                               rtol=1e-7, atol=1e-8)
    np.testing.assert_allclose(var, np.broadcast_to(resid_var, var.shape), rtol=1e-6)
    np.testing.assert_allclose(resid_var, (noise_f ** 2).sum(axis=1), rtol=0.1)


@pytest.mark.parametrize("cov,noiseless", [("full", False), ("diag", False), ("full", True)])
def test_gmr_variance_nonnegative_and_finite_far_outside(cov, noiseless) -> None:
    (x, y, *_), (xt, *_) = regime_data(500, seed=3, noiseless=noiseless)
    model = fitted(x, y, 3, cov=cov, reg=1e-10 if noiseless else 1e-6)
    rng = np.random.default_rng(4)
    far = np.vstack([np.full((1, 12), 50.0), np.full((1, 12), -50.0),
                     50.0 * rng.choice([-1.0, 1.0], (20, 12)), xt])
    mean, var = model.conditional(far)
    assert np.all(np.isfinite(mean)) and np.all(np.isfinite(var))
    assert np.all(var >= 0.0), var.min()
    pred = model.predict(far)
    assert np.all(np.isfinite(pred.total_var)) and np.all(pred.total_var >= 0.0)


def reference_conditional(w, mu, cov, x):
    """Per sample: responsibilities from scipy's marginal densities, per-component Gaussian
    conditioning with explicit inverses, mixture variance as second moment minus mean^2."""
    means, variances = [], []
    for xi in x:
        logp = np.array([math.log(w[k]) + multivariate_normal(mu[k, :12], cov[k, :12, :12])
                         .logpdf(xi) for k in range(len(w))])
        r = np.exp(logp - logp.max())
        r /= r.sum()
        m, second = np.zeros(12), np.zeros(12)
        for k in range(len(w)):
            inv = np.linalg.inv(cov[k, :12, :12])
            mk = mu[k, 12:] + cov[k, 12:, :12] @ inv @ (xi - mu[k, :12])
            ck = cov[k, 12:, 12:] - cov[k, 12:, :12] @ inv @ cov[k, :12, 12:]
            m += r[k] * mk
            second += r[k] * (np.diag(ck) + mk ** 2)
        means.append(m)
        variances.append(second - m ** 2)
    return np.array(means), np.array(variances)


@pytest.mark.parametrize("target", ["delta", "absolute"])
def test_gmr_predict_physical_units_hand_built_mixture(target) -> None:
    rng = np.random.default_rng(5)
    w = np.array([0.3, 0.7])
    mu = rng.normal(0, 0.3, (2, 24))
    cov = np.stack([(lambda B: B @ B.T / 24 + 0.1 * np.eye(24))(rng.normal(0, 1, (24, 24)))
                    for _ in range(2)])
    centre = rng.normal(0, 100, 12)
    half = rng.uniform(0.5, 50, 12)
    out_scale = rng.uniform(0.01, 3, 12)
    model = gmr.GmrPredictor(w, mu, cov, centre, half, out_scale, target, 1)
    x_n = rng.uniform(-1, 1, (40, 12))
    states = centre + half * x_n
    ref_mean, ref_var = reference_conditional(w, mu, cov, (states - centre) / half)
    mean_n, var_n = model.conditional((states - centre) / half)
    np.testing.assert_allclose(mean_n, ref_mean, rtol=1e-9, atol=1e-12)
    np.testing.assert_allclose(var_n, ref_var, rtol=1e-8, atol=1e-12)
    small = model.conditional((states - centre) / half, chunk=7)  # chunked = whole
    np.testing.assert_allclose(small[0], mean_n, rtol=1e-13, atol=1e-15)
    pred = model.predict(states)
    base = states if target == "delta" else centre
    np.testing.assert_allclose(pred.mean, base + ref_mean * out_scale, rtol=1e-10, atol=1e-9)
    np.testing.assert_allclose(pred.aleatoric_var, ref_var * out_scale ** 2, rtol=1e-8)
    assert pred.epistemic_var is None and pred.mean.shape == (40, 12)


# ----------------------------------------------------------------------------------- naive

def test_persistence_returns_input_exactly_without_aliasing() -> None:
    rng = np.random.default_rng(6)
    states = rng.normal(0, 1e3, (9, 12))
    keep = states.copy()
    pred = naive.Persistence(horizon_steps=17).predict(states)
    assert pred.mean.dtype == np.float64 and np.array_equal(pred.mean, keep)
    assert not np.shares_memory(pred.mean, states)
    states[:] = 0.0
    assert np.array_equal(pred.mean, keep)
    pred.mean[:] = 1.0
    assert np.all(states == 0.0)
    assert not pred.probabilistic and pred.total_var is None
    assert np.array_equal(naive.Persistence().step(keep[None]), keep[None])


def level_and_climb_states(rng, n=20):
    """(states, analytic NED velocity): level flight (phi = theta = 0, any psi, sideslip v)
    and steady climbs at flight-path angle gamma with pitch theta = gamma + alpha."""
    psi = rng.uniform(-np.pi, np.pi, 2 * n)
    speed = rng.uniform(5, 150, 2 * n)
    s = np.zeros((2 * n, 12))
    s[:, 0:3] = rng.uniform(-500, 500, (2 * n, 3))
    s[:, 11] = psi
    # level: body (u, v, 0) -> NED (u cos psi - v sin psi, u sin psi + v cos psi, 0)
    u, v = speed[:n], rng.uniform(-10, 10, n)
    s[:n, 3], s[:n, 4] = u, v
    vel = np.zeros((2 * n, 3))
    vel[:n] = np.stack([u * np.cos(psi[:n]) - v * np.sin(psi[:n]),
                        u * np.sin(psi[:n]) + v * np.cos(psi[:n]), np.zeros(n)], 1)
    # climb/descent: velocity V along (cos g cos psi, cos g sin psi, -sin g), alpha = theta - g
    gamma, alpha = rng.uniform(-0.3, 0.3, n), rng.uniform(-0.1, 0.2, n)
    V, p = speed[n:], psi[n:]
    s[n:, 10] = gamma + alpha
    s[n:, 3], s[n:, 5] = V * np.cos(alpha), V * np.sin(alpha)
    vel[n:] = V[:, None] * np.stack([np.cos(gamma) * np.cos(p), np.cos(gamma) * np.sin(p),
                                     -np.sin(gamma)], 1)
    return s, vel


@pytest.mark.parametrize("horizon", [1, 40])
def test_constant_velocity_exact_for_straight_flight(horizon) -> None:
    dt = 0.005
    states, vel = level_and_climb_states(np.random.default_rng(7))
    keep = states.copy()
    pred = naive.ConstantVelocity(dt, horizon).predict(states)
    np.testing.assert_allclose(pred.mean[:, :3], keep[:, :3] + horizon * dt * vel,
                               rtol=0, atol=1e-9)
    assert np.array_equal(pred.mean[:, 3:], keep[:, 3:])
    assert np.array_equal(states, keep) and not pred.probabilistic
    step = naive.ConstantVelocity(dt, horizon).step(keep[None])
    assert step.shape == (1, 40, 12) and np.array_equal(step[0], pred.mean)


# ----------------------------------------------------------------------------------- specs

def leaves(d: dict, prefix: str = "") -> dict:
    out = {}
    for k, v in d.items():
        out.update(leaves(v, f"{prefix}{k}.") if isinstance(v, dict) else {f"{prefix}{k}": v})
    return out


SPEC_PARAMS = {"base": {"seed": 11}, "physics": {"lam": 2.5},
               "model": {"hidden": [8, 4], "activation": "tanh", "data_loss": "nll"},
               "ensemble": {"members": 4, "shards": 2, "workers": 2},
               "train": {"epochs": 3, "lr": 0.01, "batch_size": 17, "stride": 5,
                         "n_segments": 7}}


def test_physics_free_spec_differs_from_pinn_only_by_lambda() -> None:
    p = parse_params(SPEC_PARAMS)
    pinn = leaves(dataclasses.asdict(train_config.pinn_spec(p)))
    free = leaves(dataclasses.asdict(train_config.physics_free_spec(p)))
    assert pinn.keys() == free.keys()
    assert {k for k in pinn if pinn[k] != free[k]} == {"name", "train.lam"}
    assert pinn["train.lam"] == 2.5 and free["train.lam"] == 0.0
    assert free["name"] == "physics_free" and free["members"] == 4


def test_standard_nn_spec_one_mean_only_mse_member_same_settings() -> None:
    p = parse_params(SPEC_PARAMS)
    pinn = leaves(dataclasses.asdict(train_config.pinn_spec(p)))
    nn = leaves(dataclasses.asdict(train_config.standard_nn_spec(p)))
    assert nn["members"] == 1 and nn["shards"] == 1
    assert nn["model.variance_head"] is False and pinn["model.variance_head"] is True
    assert nn["train.data_loss"] == "mse" and nn["train.lam"] == 0.0
    expected = {"model.hidden": (8, 4), "model.activation": "tanh", "train.lr": 0.01,
                "train.epochs": 3, "train.batch_size": 17, "stride": 5, "n_segments": 7,
                "train.seed": 11}
    for key, value in expected.items():
        assert nn[key] == value == pinn[key], key
    allowed = {"name", "members", "shards", "workers", "model.variance_head", "train.lam",
               "train.data_loss", "train.bootstrap"}
    assert {k for k in pinn if pinn[k] != nn[k]} <= allowed


# ------------------------------------------------------------------------------ reloading

def assert_same(a, b) -> None:
    for field in ("mean", "aleatoric_var", "epistemic_var"):
        x, y = getattr(a, field), getattr(b, field)
        assert (x is None) == (y is None), field
        assert x is None or np.array_equal(x, y), field


def test_gmr_and_naive_reload_bit_for_bit(tmp_path: Path) -> None:
    (x, y, *_), (xt, *_) = regime_data(300, seed=8)
    w, m, c, info = gmr.fit_gmr(x, y, n_components=2, covariance_type="full", max_iter=100,
                                reg_covar=1e-6, seed=0)
    rng = np.random.default_rng(9)
    model = gmr.GmrPredictor(w, m, c, rng.normal(0, 5, 12), rng.uniform(1, 9, 12),
                             rng.uniform(0.1, 2, 12), "delta", 3, info)
    states = rng.normal(0, 5, (50, 12))
    model.save(tmp_path / "gmr")
    loaded = load_predictor(tmp_path / "gmr")
    assert isinstance(loaded, gmr.GmrPredictor) and loaded.horizon_steps == 3
    # the fit's wall time is not part of the model file (identical fits give identical files)
    assert "fit_time_s" not in loaded.info
    assert {k: v for k, v in loaded.info.items() if k in info} == {
        k: v for k, v in info.items() if k not in gmr.TIMING_KEYS}
    assert_same(loaded.predict(states), model.predict(states))
    for obj in (naive.Persistence(4), naive.ConstantVelocity(0.01, 4)):
        naive.save(tmp_path / obj.name, obj)
        back = load_predictor(tmp_path / obj.name)
        assert type(back) is type(obj) and back.horizon_steps == 4
        assert_same(back.predict(states), obj.predict(states))


@pytest.fixture(scope="module")
def processed(tmp_path_factory) -> Path:
    data = tmp_path_factory.mktemp("processed")
    df = segments_frame(6, 41, seed=31)
    df.to_parquet(data / "train.parquet")
    (data / "scaler.json").write_text(json.dumps(scaler_of(df)))
    return data


def test_trained_ensemble_reload_bit_for_bit(processed: Path, tmp_path: Path) -> None:
    params = parse_params({"model": {"hidden": [8, 8]}, "ensemble": {"members": 2, "shards": 1},
                           "train": {"epochs": 2, "batch_size": 32, "stride": 4,
                                     "n_segments": 6, "device": "cpu", "threads": 1}})
    out = tmp_path / "pf"
    fit.train_ensemble(train_config.physics_free_spec(params), processed, out, tmp_path / "ckpt")
    states = segments_frame(2, 5, seed=32)[list(STATES)].to_numpy()
    first, second = load_predictor(out), load_predictor(out)
    assert isinstance(first, EnsemblePredictor) and first.n_members == 2
    assert first.config["kind"] == "physics_free" and first.config["lambda"] == 0.0
    a, b = first.predict(states), second.predict(states)
    assert a.epistemic_var is not None and a.aleatoric_var is not None
    assert_same(a, b)
    copy = shutil.copytree(out, tmp_path / "copy")  # the files alone suffice
    assert_same(load_predictor(copy).predict(states), a)
    assert np.array_equal(first.step(np.stack([states, states])),
                          second.step(np.stack([states, states])))


# ------------------------------------------------------------------------ ensemble moments

def test_ensemble_moments_is_the_equal_weight_mixture() -> None:
    rng = np.random.default_rng(10)
    M, N = 5, 4
    means = rng.normal(0, 2, (M, N, 12))
    variances = np.exp(rng.normal(-1, 1, (M, N, 12)))
    pred = ensemble_moments(means, variances)
    mix_mean = sum(means[m] for m in range(M)) / M
    second = sum(variances[m] + means[m] ** 2 for m in range(M)) / M
    np.testing.assert_allclose(pred.mean, mix_mean, rtol=1e-12, atol=1e-12)
    np.testing.assert_allclose(pred.total_var, second - mix_mean ** 2, rtol=1e-10)
    np.testing.assert_allclose(pred.aleatoric_var, variances.mean(0), rtol=1e-12)
    np.testing.assert_allclose(pred.epistemic_var, second - mix_mean ** 2 - variances.mean(0),
                               rtol=1e-9, atol=1e-12)
    # Monte Carlo: pick a member uniformly, then draw from its Gaussian
    S = 40000
    pick = rng.integers(0, M, (S, N, 12))
    draws = np.take_along_axis(means, pick, 0) + np.sqrt(
        np.take_along_axis(variances, pick, 0)) * rng.standard_normal((S, N, 12))
    np.testing.assert_allclose(draws.var(0), pred.total_var, rtol=0.06)
    # one member: no epistemic part; no variances: mean-only (or epistemic only)
    one = ensemble_moments(means[:1], variances[:1])
    assert one.epistemic_var is None and np.array_equal(one.aleatoric_var, variances[0])
    assert np.array_equal(one.total_var, variances[0]) and np.array_equal(one.mean, means[0])
    assert not ensemble_moments(means[:1], None).probabilistic
    only_epi = ensemble_moments(means, None)
    assert only_epi.aleatoric_var is None
    np.testing.assert_allclose(only_epi.total_var, ((means - mix_mean) ** 2).mean(0), rtol=1e-10)


# ---------------------------------------------------------------------------------- stage

def stage_module():
    path = REPO_ROOT / "stages" / "train_baselines.py"
    spec = importlib.util.spec_from_file_location("stage_train_baselines_under_test", path)
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


STAGE_PARAMS = {"base": {"seed": 5}, "model": {"hidden": [8, 8]},
                "ensemble": {"members": 2, "shards": 1},
                "train": {"epochs": 2, "batch_size": 32, "stride": 1, "n_segments": 6,
                          "device": "cpu", "threads": 1},
                "baselines": {"gmr": {"n_components": 2, "max_samples": 200, "max_iter": 50}}}
NAMES = ("gmr", "standard_nn", "physics_free", "persistence", "constant_velocity")


def stage_args(tmp: Path, data: Path) -> list[str]:
    params = tmp / "params.yaml"
    params.write_text(yaml.safe_dump(STAGE_PARAMS))
    return ["--params", str(params), "--data-dir", str(data), "--out-dir", str(tmp / "models"),
            "--reports-dir", str(tmp / "reports"), "--checkpoint-dir", str(tmp / "ckpt")]


@pytest.fixture
def isolated(tmp_path: Path, monkeypatch) -> Path:
    for name in TRACKING_ENV:
        monkeypatch.delenv(name, raising=False)
    monkeypatch.chdir(tmp_path)  # no git / DVC repo here: the real repo is never hashed
    monkeypatch.setenv("MLFLOW_TRACKING_URI", f"sqlite:///{tmp_path / 'mlflow.db'}")
    return tmp_path


def test_stage_end_to_end(processed: Path, isolated: Path) -> None:
    """The four baseline stages (one script, ``--model``), each writing its own model folder,
    metrics, headline and MLflow run."""
    tmp = isolated
    for model in ("gmr", "standard_nn", "physics_free", "naive"):
        assert stage_module().main(["--model", model, *stage_args(tmp, processed)]) == 0
    states = segments_frame(3, 4, seed=33)[list(STATES)].to_numpy()
    preds = {}
    for name in NAMES:
        preds[name] = load_predictor(tmp / "models" / name).predict(states)
        assert preds[name].mean.shape == (12, 12) and np.all(np.isfinite(preds[name].mean))
        for v in (preds[name].aleatoric_var, preds[name].epistemic_var):
            assert v is None or (v.shape == (12, 12) and np.all(np.isfinite(v)) and np.all(v >= 0))
    assert not preds["standard_nn"].probabilistic
    assert preds["physics_free"].aleatoric_var is not None
    assert preds["physics_free"].epistemic_var is not None
    assert preds["gmr"].aleatoric_var is not None
    assert np.array_equal(preds["persistence"].mean, states)
    reports = tmp / "reports"
    gmr = json.loads((reports / "metrics" / "train_gmr.json").read_text())
    assert gmr["fit_time_s"] > 0 and gmr["n_samples"] == 200
    assert json.loads((reports / "headline" / "train_gmr.json").read_text())["n_samples"] == 200
    for name in ("standard_nn", "physics_free"):
        metrics = json.loads((reports / "metrics" / f"train_{name}.json").read_text())
        head = json.loads((reports / "headline" / f"train_{name}.json").read_text())
        assert head["FTL"] == metrics["FTL"] and 0 < len(head) <= 20
        rows = (reports / "plots" / f"{name}_loss.csv").read_text().strip().splitlines()
        assert len(rows) == 1 + 3  # header + epoch 0 (before training) + 2 epochs
    assert not (reports / "metrics" / "train_naive.json").exists()  # naive fits nothing
    with sqlite3.connect(tmp / "mlflow.db") as db:
        runs = db.execute("SELECT name, status FROM runs WHERE run_uuid NOT IN (SELECT run_uuid "
                          "FROM tags WHERE key = 'pipeline_parent')").fetchall()
        tags = dict(db.execute("SELECT t.value, r.name FROM tags t JOIN runs r "
                               "ON t.run_uuid = r.run_uuid WHERE t.key = 'model'").fetchall())
    assert sorted(runs) == sorted((f"train_{n}", "FINISHED")
                                  for n in ("gmr", "standard_nn", "physics_free", "naive"))
    assert tags == {n: f"train_{n}" for n in ("gmr", "standard_nn", "physics_free", "naive")}


def test_stage_missing_train_split_raises_and_writes_nothing(processed: Path,
                                                             isolated: Path) -> None:
    tmp = isolated
    data = tmp / "no_train"
    data.mkdir()
    shutil.copy(processed / "scaler.json", data / "scaler.json")
    for model in ("gmr", "standard_nn", "physics_free"):
        with pytest.raises((FileNotFoundError, ValueError), match="train.parquet"):
            stage_module().main(["--model", model, *stage_args(tmp, data)])
        assert not (tmp / "reports" / "metrics" / f"train_{model}.json").exists()
        assert not (tmp / "reports" / "headline" / f"train_{model}.json").exists()
    models = tmp / "models"
    assert not models.exists() or not any(models.rglob("*"))


# ---------------------------------------------------------------------------- bad folders

def test_unknown_format_raises_naming_the_file(tmp_path: Path) -> None:
    (tmp_path / "config.json").write_text(json.dumps({"format": "someone else's v9"}))
    with pytest.raises(ValueError, match=re.escape(str(tmp_path / "config.json"))):
        load_predictor(tmp_path)


@pytest.mark.parametrize("keep", [0, 10, 0.5, -1])
def test_truncated_gmr_arrays_raise_naming_the_file(tmp_path: Path, keep) -> None:
    (x, y, *_), _ = regime_data(100, seed=12)
    fitted(x, y, 1).save(tmp_path)
    path = tmp_path / "gmr.npz"
    data = path.read_bytes()
    n = int(len(data) * keep) if isinstance(keep, float) else keep % len(data)
    path.write_bytes(data[:n])
    with pytest.raises(ValueError, match=re.escape(str(path))):
        load_predictor(tmp_path)


def _rewrite_npz(path: Path, change) -> None:
    with np.load(path) as z:
        arrays = {k: z[k].copy() for k in z.files}
    change(arrays)
    with open(path, "wb") as fh:
        np.savez(fh, **arrays)


def test_gmr_arrays_changed_after_the_fit_are_refused_naming_the_file(tmp_path: Path) -> None:
    """gmr.npz rewritten with other values of the same shapes (another fit's arrays, an edit)
    passes every shape check; the digest in config.json catches it (before: loaded, and the
    GMR predicted with the changed mixture)."""
    (x, y, *_), _ = regime_data(100, seed=12)
    fitted(x, y, 1).save(tmp_path)
    assert load_predictor(tmp_path).name == "gmr"
    _rewrite_npz(tmp_path / "gmr.npz", lambda a: a["means"].__setitem__((0, 0), 0.123))
    with pytest.raises(ValueError, match=re.escape(f"{tmp_path / 'gmr.npz'}: arrays do not "
                                                   "match the digest")):
        load_predictor(tmp_path)


def test_gmr_flipped_byte_is_refused_naming_the_file(tmp_path: Path) -> None:
    (x, y, *_), _ = regime_data(100, seed=12)
    fitted(x, y, 1).save(tmp_path)
    path = tmp_path / "gmr.npz"
    raw = bytearray(path.read_bytes())
    with np.load(path) as z:
        offset = bytes(raw).find(z["means"].tobytes())
    assert offset > 0
    raw[offset + 3] ^= 0x01
    path.write_bytes(bytes(raw))
    with pytest.raises(ValueError, match=re.escape(str(path))):
        load_predictor(tmp_path)


def test_gmr_non_finite_value_is_refused_even_with_a_matching_digest(tmp_path: Path) -> None:
    (x, y, *_), _ = regime_data(100, seed=12)
    fitted(x, y, 1).save(tmp_path)
    _rewrite_npz(tmp_path / "gmr.npz", lambda a: a["weights"].__setitem__(0, np.nan))
    config = json.loads((tmp_path / "config.json").read_text())
    with np.load(tmp_path / "gmr.npz") as z:
        config[gmr.DIGEST_KEY] = gmr.array_digest({k: z[k] for k in z.files})
    (tmp_path / "config.json").write_text(json.dumps(config))
    with pytest.raises(ValueError, match=r"gmr\.npz: array weights holds 1 NaN/inf value"):
        load_predictor(tmp_path)


def test_gmr_without_a_digest_is_refused_saying_retrain(tmp_path: Path) -> None:
    (x, y, *_), _ = regime_data(100, seed=12)
    fitted(x, y, 1).save(tmp_path)
    config = json.loads((tmp_path / "config.json").read_text())
    del config[gmr.DIGEST_KEY]
    (tmp_path / "config.json").write_text(json.dumps(config))
    with pytest.raises(ValueError, match=r"config\.json: no arrays_sha256 .*retrain"):
        load_predictor(tmp_path)


def test_two_saves_of_one_gmr_are_byte_identical(tmp_path: Path) -> None:
    (x, y, *_), _ = regime_data(100, seed=12)
    model = fitted(x, y, 2)
    model.save(tmp_path / "a")
    model.save(tmp_path / "b")
    for name in ("gmr.npz", "config.json"):
        assert (tmp_path / "a" / name).read_bytes() == (tmp_path / "b" / name).read_bytes()


def _three_members(processed: Path, tmp_path: Path) -> EnsemblePredictor:
    """A 3-member physics-free ensemble trained one epoch on the tiny processed data."""
    params = parse_params({"model": {"hidden": [8, 8]}, "ensemble": {"members": 3, "shards": 1},
                           "train": {"epochs": 1, "batch_size": 32, "stride": 4,
                                     "n_segments": 6, "device": "cpu", "threads": 1}})
    out = tmp_path / "pf"
    fit.train_ensemble(train_config.physics_free_spec(params), processed, out, tmp_path / "ckpt")
    return load_predictor(out)


def test_first_members_is_the_same_members_weights_unchanged(processed: Path, tmp_path: Path) -> None:
    full = _three_members(processed, tmp_path)
    states = segments_frame(2, 5, seed=33)[list(STATES)].to_numpy()
    two = full.first_members(2)
    assert two.n_members == 2 and two.config["members"] == 2 and full.n_members == 3
    mean3, var3 = full.member_outputs(states)
    mean2, var2 = two.member_outputs(states)
    np.testing.assert_array_equal(mean2, mean3[:2])
    np.testing.assert_array_equal(var2, var3[:2])
    assert not np.array_equal(mean3[2], mean3[0])  # the members differ: the slice matters
    assert full.first_members(3) is full and full.first_members(10) is full
    with pytest.raises(ValueError, match="at least one member"):
        full.first_members(0)


def test_the_forecast_protocol_rolls_out_only_the_first_max_members(processed: Path,
                                                                     tmp_path: Path) -> None:
    """``forecast.max_members``: the protocol's rollout of a 3-member ensemble capped at 2 is
    the rollout of that ensemble cut to its first 2 members by hand, and differs from all 3."""
    from test_forecasts import CFG, _frame

    from uam_pinn.evaluation import forecasts as fcs

    full = _three_members(processed, tmp_path)
    df = _frame(n_seg=2)
    origins = fcs.origin_set(df, CFG)
    capped = fcs.ForecastSettings(protocol=CFG, fit_window_s=0.5, imm_tune_origins=10,
                                  n_boot=100, max_members=2)
    spreads, imm_cfg, _ = fcs.fit_on_validation(origins, capped)
    env = fcs.envelope_from(df)

    def rollout(model, settings):
        _, fc = fcs.forecast_split(origins, {"pf": model}, spreads, imm_cfg, env, settings,
                                   "test")
        return fc["pf"]

    got = rollout(full, capped)
    by_hand = rollout(full.first_members(2), dataclasses.replace(capped, max_members=50))
    every = rollout(full, dataclasses.replace(capped, max_members=3))
    assert np.isfinite(got.pos_mean[:, 0]).all()
    for field in ("pos_mean", "pos_var"):
        np.testing.assert_array_equal(getattr(got, field), getattr(by_hand, field))
    assert not np.allclose(every.pos_mean[:, 0], got.pos_mean[:, 0])
