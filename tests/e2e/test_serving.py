"""Tests for serving: the registered pyfunc model behind a real ``mlflow models serve``
scoring server, the champion alias logic, ``load_ensemble`` and the ``uam-pinn predict`` CLI.

One module fixture builds a tiny processed split, trains a 2-member PINN ensemble (1 epoch),
runs ``stages/register.py`` into a temporary SQLite tracking DB and starts the server on the
``models:/uam-pinn-ensemble@champion`` URI. Expected values come from ``load_predictor`` on
the model folder (the code path the served model wraps) and from the definitions
sigma = sqrt(variance), sigma_combined^2 = sigma_epistemic^2 + sigma_aleatoric^2.
"""

from __future__ import annotations

import contextlib
import importlib.util
import json
import math
import os
import signal
import socket
import subprocess
import sys
import time
from collections.abc import Iterator
from pathlib import Path

import numpy as np
import pandas as pd
import pytest
import requests
import torch
import yaml
from test_pinn import (  # tests/ is on sys.path (pytest rootdir)
    scaler_of,
    segments_frame,
)

from uam_pinn import load_ensemble
from uam_pinn.data.schema import STATES
from uam_pinn.models.loading import load_predictor
from uam_pinn.pipeline import train_config
from uam_pinn.pipeline.params import parse_params
from uam_pinn.serving import registry as serving
from uam_pinn.training import ensemble as fit

REPO_ROOT = Path(__file__).resolve().parents[2]
VENV_BIN = Path(sys.executable).parent
OUT = list(serving.OUTPUT_COLUMNS)


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


@contextlib.contextmanager
def scoring_server(model_uri: str, cwd: Path, env: dict[str, str]) -> Iterator[str]:
    """A real ``mlflow models serve`` of ``model_uri`` on 127.0.0.1 (its log in
    ``cwd/server.log``); yields its base URL once ``/ping`` answers; stopped on exit."""
    port = _free_port()
    log_path = cwd / "server.log"
    with log_path.open("wb") as log:
        proc = subprocess.Popen(
            [str(VENV_BIN / "mlflow"), "models", "serve", "-m", model_uri, "--env-manager",
             "local", "-h", "127.0.0.1", "-p", str(port)],
            cwd=cwd, stdout=log, stderr=subprocess.STDOUT, start_new_session=True, env=env)
        base = f"http://127.0.0.1:{port}"
        try:
            deadline = time.monotonic() + 90
            while True:
                try:
                    if requests.get(f"{base}/ping", timeout=2).status_code == 200:
                        break
                except requests.RequestException:
                    pass
                if proc.poll() is not None or time.monotonic() > deadline:
                    pytest.fail(f"scoring server not up (rc {proc.poll()}):\n"
                                + log_path.read_text(errors="replace")[-4000:])
                time.sleep(0.5)
            yield base
        finally:
            try:
                os.killpg(proc.pid, signal.SIGTERM)
                proc.wait(timeout=15)
            except subprocess.TimeoutExpired:
                os.killpg(proc.pid, signal.SIGKILL)
                proc.wait()
            except ProcessLookupError:
                pass


def _run_register_stage(tmp: Path, uri: str, model_dir: Path, out: Path) -> int:
    """stages/register.py's main in process, in ``tmp`` (no git / DVC repo there: the real
    repository is never hashed), logging to ``uri``."""
    spec = importlib.util.spec_from_file_location(f"stage_register_{out.stem}",
                                                  REPO_ROOT / "stages" / "register.py")
    stage = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(stage)
    with pytest.MonkeyPatch.context() as mp:
        for name in ("DVC_ROOT", "DVC_STAGE", "DVC_EXP_NAME", "DVC_EXP_BASELINE_REV"):
            mp.delenv(name, raising=False)
        mp.setenv("MLFLOW_TRACKING_URI", uri)
        mp.chdir(tmp)
        return stage.main(["--params", str(tmp / "params.yaml"), "--data-dir",
                           str(tmp / "processed"), "--model-dir", str(model_dir),
                           "--evaluation", str(tmp / "evaluate.json"), "--out", str(out)])


@pytest.fixture(scope="module")
def served(tmp_path_factory, subprocess_env):
    """Trained tiny ensemble, registered as champion in ``<tmp>/mlflow.db``, served over HTTP."""
    tmp = tmp_path_factory.mktemp("serving")
    data = tmp / "processed"
    data.mkdir()
    df = segments_frame(6, 41, seed=31)
    df.to_parquet(data / "train.parquet")
    segments_frame(3, 21, seed=34).to_parquet(data / "test.parquet")
    (data / "scaler.json").write_text(json.dumps(scaler_of(df)))
    model_dir = tmp / "models" / "pinn"
    params = parse_params({"model": {"hidden": [8, 8]}, "ensemble": {"members": 2, "shards": 1},
                           "train": {"epochs": 1, "batch_size": 32, "stride": 4,
                                     "n_segments": 6, "device": "cpu", "threads": 1}})
    threads = torch.get_num_threads()
    torch.set_num_threads(1)
    fit.train_ensemble(train_config.pinn_spec(params), data, model_dir, tmp / "ckpt")
    evaluation = tmp / "evaluate.json"
    evaluation.write_text(json.dumps(
        {"test": {"models": {"pinn": {"uncertainty": {"combined": {"nll_n": -1.0}}}}}}))
    (tmp / "params.yaml").write_text(yaml.safe_dump({"base": {"seed": 3},
                                                     "tracking": {"required": True}}))
    uri = f"sqlite:///{tmp / 'mlflow.db'}"
    with pytest.MonkeyPatch.context() as mp:
        for name in ("DVC_ROOT", "DVC_STAGE", "DVC_EXP_NAME", "DVC_EXP_BASELINE_REV"):
            mp.delenv(name, raising=False)
        mp.setenv("MLFLOW_TRACKING_URI", uri)
        assert _run_register_stage(tmp, uri, model_dir, tmp / "register.json") == 0
        try:
            with scoring_server(f"models:/{serving.REGISTERED_NAME}@{serving.CHAMPION}", tmp,
                                subprocess_env(MLFLOW_TRACKING_URI=uri,
                                               OMP_NUM_THREADS="1")) as base:
                yield {"tmp": tmp, "uri": uri, "url": base, "model_dir": model_dir,
                       "register": json.loads((tmp / "register.json").read_text())}
        finally:
            import mlflow

            mlflow.set_tracking_uri(None)  # log_ensemble set the global URI; undo it
            torch.set_num_threads(threads)


def states_of(n: int, seed: int) -> np.ndarray:
    return segments_frame(n, 1, seed=seed)[list(STATES)].to_numpy()


def score(url: str, payload, **kw) -> requests.Response:
    if "data" not in kw:
        kw["json"] = payload
    return requests.post(f"{url}/invocations", timeout=30, **kw)


def split(states: np.ndarray, columns=STATES) -> dict:
    return {"dataframe_split": {"columns": list(columns), "data": states.tolist()}}


def expected(model_dir: Path, states: np.ndarray) -> pd.DataFrame:
    pred = load_predictor(model_dir).predict(states)
    parts = {"mean": pred.mean, "sigma_epistemic": np.sqrt(pred.epistemic_var),
             "sigma_aleatoric": np.sqrt(pred.aleatoric_var),
             "sigma_combined": np.sqrt(pred.epistemic_var + pred.aleatoric_var)}
    return pd.DataFrame({f"{s}_{k}": parts[k][:, j] for j, s in enumerate(STATES)
                         for k in ("mean", "sigma_epistemic", "sigma_aleatoric",
                                   "sigma_combined")})


def served_frame(resp: requests.Response) -> list[dict]:
    assert resp.status_code == 200, resp.text
    return resp.json()["predictions"]


def check_against_local(rows: list[dict], model_dir: Path, states: np.ndarray) -> None:
    ref = expected(model_dir, states)
    assert len(rows) == len(states)
    got = pd.DataFrame(rows)
    np.testing.assert_allclose(got[OUT].to_numpy(), ref[OUT].to_numpy(), rtol=1e-5, atol=1e-9)


# ------------------------------------------------------------------------------ server

def test_register_stage_made_first_version_champion(served) -> None:
    decision = served["register"]
    assert decision["registered_version"] == 1 and decision["promoted"] is True
    assert decision["reason"] == "no champion yet"


def test_single_state_matches_local_predictor(served) -> None:
    states = states_of(1, seed=40)
    rows = served_frame(score(served["url"], split(states)))
    assert len(rows) == 1 and list(rows[0]) == OUT
    check_against_local(rows, served["model_dir"], states)
    r = rows[0]
    for s in STATES:
        assert r[f"{s}_sigma_epistemic"] > 0 and r[f"{s}_sigma_aleatoric"] > 0
        assert r[f"{s}_sigma_combined"] ** 2 == pytest.approx(
            r[f"{s}_sigma_epistemic"] ** 2 + r[f"{s}_sigma_aleatoric"] ** 2, rel=1e-6)


def test_batch_of_100_states(served) -> None:
    states = states_of(100, seed=41)
    rows = served_frame(score(served["url"], split(states)))
    assert len(rows) == 100 and all(list(r) == OUT for r in rows)
    check_against_local(rows, served["model_dir"], states)


GOOD = states_of(2, seed=42)
BAD_REQUESTS = {
    "missing_column": (split(GOOD[:, :-1], STATES[:-1]), "psi"),
    "nan_value": ({"dataframe_split": {"columns": list(STATES),
                                       "data": [[math.nan] + GOOD[0, 1:].tolist()]}}, "nan"),
    "short_row": ({"dataframe_split": {"columns": list(STATES),
                                       "data": [GOOD[0, :6].tolist()]}}, None),
    "string_value": ({"dataframe_split": {"columns": list(STATES),
                                          "data": [["fast"] + GOOD[0, 1:].tolist()]}}, None),
    "empty_data": ({"dataframe_split": {"columns": list(STATES), "data": []}}, None),
}


@pytest.mark.parametrize("name", list(BAD_REQUESTS))
def test_bad_json_request_is_a_4xx_with_message(served, name) -> None:
    payload, needle = BAD_REQUESTS[name]
    resp = score(served["url"], None, data=json.dumps(payload),
                 headers={"Content-Type": "application/json"})
    assert 400 <= resp.status_code < 500, (resp.status_code, resp.text[:500])
    message = resp.json().get("message", "")
    assert message.strip()
    if needle is not None:
        assert needle in message.lower(), message


def test_extra_column_is_ignored_as_mlflow_schema_enforcement_documents(served) -> None:
    """MLflow's signature check drops inputs the signature does not name (with a server-side
    warning) before the model sees them; the 12 states still give the right prediction."""
    rows = served_frame(score(served["url"], split(np.hstack([GOOD, GOOD[:, :1] + 7.0]),
                                                   STATES + ("altitude",))))
    check_against_local(rows, served["model_dir"], GOOD)


@pytest.mark.parametrize("body,content_type", [
    ('{"dataframe_split": {"columns": ["x", ', "application/json"),
    (json.dumps(split(GOOD)), "text/plain"),
], ids=["malformed_json", "wrong_content_type"])
def test_malformed_body_or_content_type_is_a_4xx(served, body, content_type) -> None:
    resp = score(served["url"], None, data=body, headers={"Content-Type": content_type})
    assert 400 <= resp.status_code < 500, (resp.status_code, resp.text[:500])
    assert resp.text.strip()


def test_server_keeps_answering_after_bad_requests(served) -> None:
    bad = score(served["url"], None, data="{not json", headers={"Content-Type": "application/json"})
    assert 400 <= bad.status_code < 500
    for _ in range(2):
        nan = score(served["url"], None, data=json.dumps(BAD_REQUESTS["nan_value"][0]),
                    headers={"Content-Type": "application/json"})
        assert 400 <= nan.status_code < 500
        rows = served_frame(score(served["url"], split(GOOD)))
        check_against_local(rows, served["model_dir"], GOOD)
    assert requests.get(f"{served['url']}/ping", timeout=5).status_code == 200


# ---------------------------------------------------------------------- champion alias

def test_champion_alias_moves_only_on_a_better_score(served) -> None:
    from mlflow.tracking import MlflowClient

    uri = served["uri"]
    client = MlflowClient(uri)
    name, alias = serving.REGISTERED_NAME, serving.CHAMPION
    assert int(client.get_model_version_by_alias(name, alias).version) == 1
    exp_id = client.get_experiment_by_name("uam-pinn").experiment_id

    def new_version(score_value: float) -> dict:
        run_id = client.create_run(exp_id).info.run_id
        model_uri = serving.log_ensemble(run_id, uri, served["model_dir"], GOOD)
        return serving.register_and_promote(model_uri, uri, score_value, run_id)

    worse = new_version(-0.5)
    assert worse["registered_version"] == 2 and worse["promoted"] is False
    assert worse["previous_champion"] == 1
    assert "does not beat champion v1" in worse["reason"]
    assert int(client.get_model_version_by_alias(name, alias).version) == 1
    v2 = client.get_model_version(name, "2")
    assert float(v2.tags[serving.DECIDING_METRIC]) == -0.5

    better = new_version(-2.0)
    assert better["registered_version"] == 3 and better["promoted"] is True
    assert better["previous_champion"] == 1 and better["champion_score"] == -1.0
    assert "beats champion v1" in better["reason"] and "does not" not in better["reason"]
    champ = client.get_model_version_by_alias(name, alias)
    assert int(champ.version) == 3
    assert float(champ.tags[serving.DECIDING_METRIC]) == -2.0
    assert client.get_model_version(name, "1").tags[serving.DECIDING_METRIC] == repr(-1.0)

    nan = new_version(float("nan"))  # a missing metric never takes the alias
    assert nan["promoted"] is False and int(
        client.get_model_version_by_alias(name, alias).version) == 3


def test_load_ensemble_from_registry_matches_folder(served, monkeypatch) -> None:
    monkeypatch.setenv("MLFLOW_TRACKING_URI", served["uri"])
    states = states_of(5, seed=43)
    remote = load_ensemble(f"models:/{serving.REGISTERED_NAME}@{serving.CHAMPION}")
    local = load_predictor(served["model_dir"]).predict(states)
    got = remote.predict(states)
    assert remote.n_members == 2
    for a, b in ((got.mean, local.mean), (got.aleatoric_var, local.aleatoric_var),
                 (got.epistemic_var, local.epistemic_var)):
        np.testing.assert_array_equal(a, b)
    with pytest.raises(ValueError, match="no/such/path"):
        load_ensemble("no/such/path")


def test_registered_model_artifact_holds_code_not_a_pickle(served, tmp_path) -> None:
    """Logged from code: the artifact carries uam_pinn/pyfunc_model.py, no pickled object."""
    import mlflow.artifacts

    local = Path(mlflow.artifacts.download_artifacts(
        f"models:/{serving.REGISTERED_NAME}@{serving.CHAMPION}", dst_path=str(tmp_path),
        tracking_uri=served["uri"]))
    files = [p.relative_to(local).as_posix() for p in local.rglob("*") if p.is_file()]
    assert any(f.endswith("pyfunc_model.py") for f in files), files
    assert not [f for f in files if f.endswith((".pkl", ".pickle", ".cloudpickle"))], files
    assert "python_model.pkl" not in (local / "MLmodel").read_text()


# ---------------------------------------------------------------------------------- CLI

def run_cli(served, subprocess_env, *args: str) -> subprocess.CompletedProcess:
    return subprocess.run([str(VENV_BIN / "uam-pinn"), "predict", "--model",
                           str(served["model_dir"]), *args], cwd=served["tmp"],
                          capture_output=True, text=True, timeout=120,
                          env=subprocess_env(OMP_NUM_THREADS="1"))


def test_cli_predict_and_rollout(served, subprocess_env, tmp_path) -> None:
    states = states_of(4, seed=44)
    src = tmp_path / "states.parquet"
    pd.DataFrame(states, columns=list(STATES)).to_parquet(src)
    out = tmp_path / "out.parquet"
    res = run_cli(served, subprocess_env, "--input", str(src), "--output", str(out))
    assert res.returncode == 0, res.stderr
    got = pd.read_parquet(out)
    assert list(got.columns) == OUT and len(got) == 4
    np.testing.assert_allclose(got.to_numpy(), expected(served["model_dir"], states)[OUT],
                               rtol=1e-6, atol=1e-12)

    traj = tmp_path / "traj.parquet"
    res = run_cli(served, subprocess_env, "--input", str(src), "--output", str(traj),
                  "--rollout", "0.05")
    assert res.returncode == 0, res.stderr
    roll = pd.read_parquet(traj)
    steps = 10  # 0.05 s / (1 step x 5 ms)
    assert len(roll) == 4 * (steps + 1)
    assert list(roll.columns) == ["row", "t"] + [f"{s}_{k}" for s in STATES
                                                 for k in ("mean", "band_sigma")]
    for row, g in roll.groupby("row"):
        np.testing.assert_allclose(g["t"].to_numpy(), np.arange(steps + 1) * 0.005, atol=1e-12)
        first = g.iloc[0]
        np.testing.assert_allclose([first[f"{s}_mean"] for s in STATES], states[row])
        assert all(first[f"{s}_band_sigma"] == 0 for s in STATES)
    assert sorted(roll["row"].unique()) == [0, 1, 2, 3]


def test_cli_bad_input_exits_2_with_one_error_line(served, subprocess_env, tmp_path) -> None:
    missing_col = tmp_path / "no_psi.parquet"
    pd.DataFrame(states_of(3, seed=45), columns=list(STATES)).drop(
        columns="psi").to_parquet(missing_col)
    for src, needle in ((tmp_path / "nope.parquet", "not found"), (missing_col, "psi")):
        out = tmp_path / f"out_{src.stem}.parquet"
        res = run_cli(served, subprocess_env, "--input", str(src), "--output", str(out))
        assert res.returncode == 2, (res.returncode, res.stderr)
        lines = res.stderr.strip().splitlines()
        assert len(lines) == 1 and lines[0].startswith("error:"), res.stderr
        assert needle in lines[0]
        assert not out.exists()


def test_register_stage_rerun_on_the_same_files_reuses_their_version(served) -> None:
    """A rerun of the register stage for the same model files (a `dvc repro` after a kill,
    or sync_tracking) adds no registry version: it reuses the one those files have."""
    from mlflow.tracking import MlflowClient

    tmp, uri = served["tmp"], served["uri"]
    client = MlflowClient(uri)
    before = sorted(int(v.version) for v in client.search_model_versions(
        f"name = '{serving.REGISTERED_NAME}'"))
    assert _run_register_stage(tmp, uri, served["model_dir"], tmp / "register_again.json") == 0
    again = json.loads((tmp / "register_again.json").read_text())
    assert again["registered_version"] == served["register"]["registered_version"] == 1
    assert "same model files as v1" in again["reason"]
    # the decision names the champion the alias points to (other tests of this module may
    # have promoted a later version) and says whether that is v1
    champ = int(client.get_model_version_by_alias(serving.REGISTERED_NAME, "champion").version)
    assert again["champion_version"] == champ and again["is_champion"] is (champ == 1), again
    after = sorted(int(v.version) for v in client.search_model_versions(
        f"name = '{serving.REGISTERED_NAME}'"))
    assert after == before
    v1 = client.get_model_version(serving.REGISTERED_NAME, "1")
    assert v1.tags[serving.DIGEST_TAG] == serving.model_digest(served["model_dir"])
