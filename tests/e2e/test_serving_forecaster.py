"""The forecaster as a registered MLflow model (issue 18, item 9): ``stages/register.py``
registers it as ``uam-pinn-forecaster`` with its champion alias, a real ``mlflow models serve``
answers a history table with per-horizon means and sigmas (and a bad request with HTTP 400 and
the reason), ``uam_pinn.load_forecaster`` loads it from the ``models:/`` URI, and
``uam-pinn forecast`` writes the same answer from the folder or the URI.

One module fixture saves a small forecaster (untrained weights, normalisation fitted on
synthetic turning histories: the interfaces, not the skill, are under test) and a tiny ensemble
(the register stage registers both), runs the register stage into a temporary SQLite DB and
starts the server. Expected values come from ``Forecaster.forecast`` on the folder (the code
path the served model wraps; seeded, so equal to round-off).
"""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pandas as pd
import pytest
import requests
import yaml
from test_forecaster import random_forecaster, turning_history
from test_model_digest import _save as save_tiny_ensemble
from test_pinn import segments_frame
from test_serving import scoring_server

from uam_pinn import load_forecaster
from uam_pinn.data.schema import STATES
from uam_pinn.models.forecaster import save_forecaster
from uam_pinn.serving import forecasts
from uam_pinn.serving import registry as serving

REPO_ROOT = Path(__file__).resolve().parents[2]
VENV_BIN = Path(sys.executable).parent
NAME = serving.FORECASTER.name
URI = f"models:/{NAME}@{serving.CHAMPION}"


def _register(tmp: Path, uri: str, out: Path, crps: float) -> int:
    import importlib.util

    spec = importlib.util.spec_from_file_location(f"stage_register_{out.stem}",
                                                  REPO_ROOT / "stages" / "register.py")
    stage = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(stage)
    (tmp / "forecast.json").write_text(json.dumps(
        {"splits": {"test": {"models": {"forecaster": {"horizons": {"5": {"crps_ft": crps}}}}}}}))
    with pytest.MonkeyPatch.context() as mp:
        for name in ("DVC_ROOT", "DVC_STAGE", "DVC_EXP_NAME", "DVC_EXP_BASELINE_REV"):
            mp.delenv(name, raising=False)
        mp.setenv("MLFLOW_TRACKING_URI", uri)
        mp.chdir(tmp)
        return stage.main(["--params", str(tmp / "params.yaml"), "--data-dir",
                           str(tmp / "processed"), "--model-dir", str(tmp / "pinn"),
                           "--evaluation", str(tmp / "evaluate.json"),
                           "--forecaster-dir", str(tmp / "forecaster"),
                           "--forecast", str(tmp / "forecast.json"), "--out", str(out)])


@pytest.fixture(scope="module")
def served(tmp_path_factory, subprocess_env):
    tmp = tmp_path_factory.mktemp("serving-forecaster")
    (tmp / "processed").mkdir()
    segments_frame(2, 301, seed=5).to_parquet(tmp / "processed" / "test.parquet")
    save_tiny_ensemble(tmp / "pinn")
    save_forecaster(tmp / "forecaster", random_forecaster(members=3, seed=2))
    (tmp / "evaluate.json").write_text(json.dumps(
        {"test": {"models": {"pinn": {"uncertainty": {"combined": {"nll_n": -1.0}}}}}}))
    (tmp / "params.yaml").write_text(yaml.safe_dump({"base": {"seed": 3},
                                                     "tracking": {"required": True}}))
    uri = f"sqlite:///{tmp / 'mlflow.db'}"
    assert _register(tmp, uri, tmp / "register.json", crps=5.0) == 0
    try:
        with scoring_server(URI, tmp, subprocess_env(MLFLOW_TRACKING_URI=uri,
                                                     OMP_NUM_THREADS="1")) as base:
            yield {"tmp": tmp, "uri": uri, "url": base, "model_dir": tmp / "forecaster",
                   "register": json.loads((tmp / "register.json").read_text())}
    finally:
        import mlflow

        mlflow.set_tracking_uri(None)


HIST = turning_history(2, seconds=1.2, seed=9)  # (2, 241, 12): more than the 201 needed


def _table(hist: np.ndarray, ids=("a", "b")) -> pd.DataFrame:
    parts = []
    for k, h in zip(ids, hist):
        part = pd.DataFrame(h, columns=list(STATES))
        part.insert(0, "history", k)
        parts.append(part)
    return pd.concat(parts, ignore_index=True)


def _request(frame: pd.DataFrame, **params) -> dict:
    body = {"dataframe_split": json.loads(frame.to_json(orient="split", index=False))}
    if params:
        body["params"] = params
    return body


def _post(url: str, payload) -> requests.Response:
    return requests.post(f"{url}/invocations", json=payload, timeout=60)


def test_register_stage_made_the_forecaster_champion(served) -> None:
    dec = served["register"]["forecaster"]
    assert dec["registered_version"] == 1 and dec["promoted"] is True
    assert dec["metric"] == "splits.test.models.forecaster.horizons.5.crps_ft"
    assert dec["score"] == 5.0
    assert served["register"]["registered_version"] == 1  # the ensemble beside it


def test_served_answer_matches_the_local_forecast(served) -> None:
    resp = _post(served["url"], _request(_table(HIST), horizons_s=[0.5, 2.0, 3.3]))
    assert resp.status_code == 200, resp.text
    got = pd.DataFrame(resp.json()["predictions"])
    assert list(got.columns) == list(forecasts.ANSWER_COLUMNS)
    assert got["history"].tolist() == ["a"] * 3 + ["b"] * 3
    assert got["horizon_s"].tolist() == [0.5, 2.0, 3.3] * 2
    ref = load_forecaster(served["model_dir"]).forecast(HIST, [0.5, 2.0, 3.3], seed=0)
    # The server runs with one torch thread, this process with its own count: matmul sums
    # differ in the last bits (seen: 2e-9 relative), so 1e-6, not bit equality.
    for j, s in enumerate(STATES):
        np.testing.assert_allclose(got[f"{s}_mean"], ref.mean[..., j].ravel(), rtol=1e-6,
                                   atol=1e-9)
        np.testing.assert_allclose(got[f"{s}_sigma_combined"] ** 2,
                                   got[f"{s}_sigma_epistemic"] ** 2
                                   + got[f"{s}_sigma_aleatoric"] ** 2, rtol=1e-9, atol=1e-12)
        np.testing.assert_allclose(got[f"{s}_sigma_combined"],
                                   np.sqrt(ref.total_var[..., j]).ravel(), rtol=1e-6, atol=1e-9)
    # the bands grow with horizon (aleatoric draws at every step)
    assert (got.groupby("history")["x_sigma_combined"].apply(lambda v: v.is_monotonic_increasing)
            ).all()


def test_uam_pinn_serve_of_the_uri_answers_as_mlflows_server(served, subprocess_env) -> None:
    """``uam-pinn serve --model models:/uam-pinn-forecaster@champion``: the same rows for the
    same request as MLflow's scoring server, and the same 400 reason for a bad history."""
    import os
    import signal
    import socket

    from pipeline import wait_until_up

    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        port = s.getsockname()[1]
    log = served["tmp"] / "uam-pinn-serve.log"
    with log.open("wb") as fh:
        proc = subprocess.Popen(
            [str(VENV_BIN / "uam-pinn"), "serve", "--model", URI, "--host", "127.0.0.1",
             "--port", str(port)], cwd=served["tmp"], stdout=fh, stderr=subprocess.STDOUT,
            start_new_session=True,
            env=subprocess_env(MLFLOW_TRACKING_URI=served["uri"], OMP_NUM_THREADS="1"))
    ours = f"http://127.0.0.1:{port}"
    try:
        wait_until_up(f"{ours}/ping", proc, 90)
        request = _request(_table(HIST), horizons_s=[0.5, 2.0, 3.3], seed=4)
        a, b = _post(served["url"], request), _post(ours, request)
        assert a.status_code == b.status_code == 200, (a.text[:300], b.text[:300])
        got, want = pd.DataFrame(b.json()["predictions"]), pd.DataFrame(a.json()["predictions"])
        assert list(got.columns) == list(want.columns)
        assert got[["history", "horizon_s"]].equals(want[["history", "horizon_s"]])
        np.testing.assert_allclose(got.iloc[:, 2:].to_numpy(float),
                                   want.iloc[:, 2:].to_numpy(float), rtol=1e-12, atol=0)
        short = _request(_table(HIST).groupby("history").head(50))
        a, b = _post(served["url"], short), _post(ours, short)
        assert a.status_code == b.status_code == 400
        assert b.json()["message"] in a.json()["message"]  # MLflow prefixes the data
    finally:
        os.killpg(proc.pid, signal.SIGTERM)
        proc.wait(timeout=30)
    assert f"serving {URI} (forecaster)" in log.read_text()


def test_default_horizons_are_1_5_10_s(served) -> None:
    resp = _post(served["url"], _request(_table(HIST[:1], ids=("only",))))
    assert resp.status_code == 200, resp.text
    assert [r["horizon_s"] for r in resp.json()["predictions"]] == [1.0, 5.0, 10.0]


@pytest.mark.parametrize("name, change, needle", [
    ("short-history", lambda f: f.groupby("history").head(50), "needs at least 201"),
    ("nan", lambda f: f.assign(u=f["u"].where(f.index != 7)), "NaN"),
    ("unequal-lengths", lambda f: f.drop(index=[0, 1]), "different lengths"),
])
def test_bad_history_is_400_with_the_reason(served, name, change, needle) -> None:
    resp = _post(served["url"], _request(change(_table(HIST))))
    assert resp.status_code == 400, (resp.status_code, resp.text[:500])
    assert needle in resp.json()["message"], resp.text[:500]


@pytest.mark.parametrize("horizons, needle", [([0.0], "(0, 120]"), ([500.0], "(0, 120]"),
                                              ([], "1 to 64")])
def test_bad_horizons_are_400_with_the_reason(served, horizons, needle) -> None:
    resp = _post(served["url"], _request(_table(HIST), horizons_s=horizons))
    assert resp.status_code == 400, (resp.status_code, resp.text[:500])
    assert needle in resp.json()["message"], resp.text[:500]
    assert _post(served["url"], _request(_table(HIST))).status_code == 200  # still serving


def test_load_forecaster_from_the_registry_matches_the_folder(served, monkeypatch) -> None:
    monkeypatch.setenv("MLFLOW_TRACKING_URI", served["uri"])
    a = load_forecaster(URI).forecast(HIST, [1.0, 4.0], seed=3)
    b = load_forecaster(served["model_dir"]).forecast(HIST, [1.0, 4.0], seed=3)
    for part in ("mean", "epistemic_var", "aleatoric_var", "total_var"):
        np.testing.assert_array_equal(getattr(a, part), getattr(b, part))
    single = load_forecaster(URI).forecast(HIST[0], [1.0, 4.0])
    assert single.mean.shape == (2, 12) and single.total_var.shape == (2, 12)


def test_cli_forecast_from_folder_and_uri(served, subprocess_env, tmp_path) -> None:
    src = tmp_path / "history.parquet"
    table = _table(HIST)
    table.insert(1, "t", np.tile(np.arange(HIST.shape[1]) * 0.005, 2))
    table.to_parquet(src)
    outs = {}
    for ref in (str(served["model_dir"]), URI):
        out = tmp_path / f"out{len(outs)}.parquet"
        res = subprocess.run([str(VENV_BIN / "uam-pinn"), "forecast", "--model", ref,
                              "--input", str(src), "--output", str(out), "--horizons", "1,5,10"],
                             cwd=tmp_path, capture_output=True, text=True, timeout=120,
                             env=subprocess_env(MLFLOW_TRACKING_URI=served["uri"],
                                                OMP_NUM_THREADS="1"))
        assert res.returncode == 0, res.stderr
        outs[ref] = pd.read_parquet(out)
    a, b = outs.values()
    pd.testing.assert_frame_equal(a, b)
    assert len(a) == 6 and list(a.columns) == list(forecasts.ANSWER_COLUMNS)
    ref = load_forecaster(served["model_dir"]).forecast(HIST, [1, 5, 10], seed=0)
    np.testing.assert_allclose(a["z_mean"], ref.mean[..., 2].ravel(), rtol=1e-6)
    # a t column off the 5 ms grid, and bad horizons: exit 2, one error line, nothing written
    table.loc[5, "t"] += 0.001
    table.to_parquet(src)
    for args, needle in (([], "steps of 0.005 s"), (["--horizons", "1,inf"], "(0, 120]")):
        out = tmp_path / "refused.parquet"
        res = subprocess.run([str(VENV_BIN / "uam-pinn"), "forecast", "--model",
                              str(served["model_dir"]), "--input", str(src), "--output",
                              str(out), *args], cwd=tmp_path, capture_output=True, text=True,
                             timeout=120, env=subprocess_env(OMP_NUM_THREADS="1"))
        lines = res.stderr.strip().splitlines()
        assert res.returncode == 2 and len(lines) == 1 and lines[0].startswith("error:"), \
            res.stderr
        assert needle in lines[0] and not out.exists()


def test_rerun_reuses_the_version_and_a_worse_score_does_not_move_the_champion(served) -> None:
    from mlflow.tracking import MlflowClient

    tmp, uri = served["tmp"], served["uri"]
    assert _register(tmp, uri, tmp / "again.json", crps=5.0) == 0
    again = json.loads((tmp / "again.json").read_text())["forecaster"]
    assert again["registered_version"] == 1 and "same model files as v1" in again["reason"]
    # other files with a worse score: a new version, champion stays v1
    save_forecaster(tmp / "forecaster", random_forecaster(members=3, seed=7))
    assert _register(tmp, uri, tmp / "worse.json", crps=9.0) == 0
    worse = json.loads((tmp / "worse.json").read_text())["forecaster"]
    assert worse["registered_version"] == 2 and worse["promoted"] is False
    client = MlflowClient(uri)
    assert str(client.get_model_version_by_alias(NAME, serving.CHAMPION).version) == "1"
    assert str(client.get_model_version_by_alias(serving.REGISTERED_NAME,
                                                 serving.CHAMPION).version) == "1"
