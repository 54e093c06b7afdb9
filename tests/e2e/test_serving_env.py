"""A logged model served from an environment MLflow builds from the model alone (issue 19, item
6): ``mlflow models serve --env-manager virtualenv`` makes a venv with pyenv's Python of the
logging version and ``pip install -r requirements.txt`` of the model (its pins from
``requirements.lock``); ``uam_pinn`` is not installed there and comes from the model's code
path. Before, the model listed ``uam-pinn`` unpinned and served only with ``--env-manager
local``.

The module fixture logs a tiny untrained ensemble (the real ``log_ensemble``) into a SQLite DB in
a temporary folder and starts the real server on its ``models:/<model_id>`` URI with
``MLFLOW_ENV_ROOT`` in that folder: a fresh environment every run (56 s here on 2026-12-24 with
pip's bytecode compilation off, 104 s with it; most of it pip installing mlflow and torch from
the local mirrors; 1.8 GB, deleted in the background afterwards).
Expected values come from ``load_predictor`` on the model folder.
"""

from __future__ import annotations

import json
import math
import os
import platform
import shutil
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest
import requests
from packaging.version import Version
from test_model_digest import _save as save_tiny_ensemble
from test_serving import _free_port

from uam_pinn.data.schema import STATES
from uam_pinn.models.loading import load_predictor
from uam_pinn.serving import registry as serving

pytestmark = [pytest.mark.slow, pytest.mark.timeout(900)]

VENV_BIN = Path(sys.executable).parent
PYTHON = platform.python_version()
#: Seconds the environment build and server start may take.
START_S = 600


def _pyenv_has_python() -> bool:
    pyenv = shutil.which("pyenv")
    return pyenv is not None and subprocess.run(
        [pyenv, "prefix", PYTHON], capture_output=True, check=False).returncode == 0


@pytest.fixture(scope="module")
def fresh(tmp_path_factory, subprocess_env):
    if not _pyenv_has_python():
        pytest.skip(f"--env-manager virtualenv needs pyenv with Python {PYTHON} installed "
                    "(else MLflow downloads and builds it)")
    import mlflow
    from mlflow.tracking import MlflowClient

    tmp = tmp_path_factory.mktemp("serving-env")
    model_dir = save_tiny_ensemble(tmp / "pinn")
    uri = f"sqlite:///{tmp / 'mlflow.db'}"
    client = MlflowClient(uri)
    exp = client.create_experiment("env", artifact_location=(tmp / "art").as_uri())
    run = client.create_run(exp).info.run_id
    try:
        model_uri = serving.log_ensemble(run, uri, model_dir, np.zeros((2, len(STATES))))
    finally:
        mlflow.set_tracking_uri(None)
    env_root = tmp / "envs"
    # PIP_NO_COMPILE=0 is pip's --no-compile (pip reads the variable as the value of its
    # `compile` switch; checked: 0 leaves no .pyc, 1 writes them): the environment's modules
    # are compiled when first imported instead of all of them at install time.
    env = subprocess_env(MLFLOW_TRACKING_URI=uri, MLFLOW_ENV_ROOT=str(env_root),
                         OMP_NUM_THREADS="1", PIP_NO_COMPILE="0")
    env.pop("PYTHONPATH", None)  # nothing may bring the repo's src/ into the served env
    port, log_path = _free_port(), tmp / "server.log"
    started = time.monotonic()
    with log_path.open("wb") as log:
        proc = subprocess.Popen(
            [str(VENV_BIN / "mlflow"), "models", "serve", "-m", model_uri, "--env-manager",
             "virtualenv", "-h", "127.0.0.1", "-p", str(port)],
            cwd=tmp, stdout=log, stderr=subprocess.STDOUT, start_new_session=True, env=env)
    url = f"http://127.0.0.1:{port}"
    try:
        while not _pings(url):
            if proc.poll() is not None or time.monotonic() - started > START_S:
                pytest.fail(f"fresh-env server not up after {time.monotonic() - started:.0f} s "
                            f"(rc {proc.poll()}):\n" + log_path.read_text(errors="replace")[-4000:])
            time.sleep(2)
        print(f"fresh environment built and serving after {time.monotonic() - started:.0f} s")
        yield {"url": url, "model_dir": model_dir, "env_root": env_root, "model_uri": model_uri}
    finally:
        try:
            os.killpg(proc.pid, signal.SIGTERM)
            proc.wait(timeout=15)
        except subprocess.TimeoutExpired:
            os.killpg(proc.pid, signal.SIGKILL)
            proc.wait()
        except ProcessLookupError:
            pass
        # 1.8 GB in ~46,000 files take a minute to delete here: in the background
        subprocess.Popen(["rm", "-rf", str(env_root)], start_new_session=True,
                         stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)


def _pings(url: str) -> bool:
    try:
        return requests.get(f"{url}/ping", timeout=2).status_code == 200
    except requests.RequestException:
        return False


def _post(url: str, columns, rows) -> requests.Response:
    body = json.dumps({"dataframe_split": {"columns": list(columns), "data": rows}})
    return requests.post(f"{url}/invocations", data=body, timeout=60,
                         headers={"Content-Type": "application/json"})


def test_fresh_env_answers_like_the_model_folder(fresh) -> None:
    states = np.random.default_rng(5).normal(size=(3, len(STATES)))
    resp = _post(fresh["url"], STATES, states.tolist())
    assert resp.status_code == 200, resp.text[:2000]
    got = [[row[c] for c in serving.OUTPUT_COLUMNS] for row in resp.json()["predictions"]]
    want = serving.prediction_frame(load_predictor(fresh["model_dir"]).predict(states))
    np.testing.assert_allclose(np.array(got), want[list(serving.OUTPUT_COLUMNS)].to_numpy(),
                               rtol=1e-5, atol=1e-9)


def test_fresh_env_refuses_a_nan_state_with_the_packages_message(fresh) -> None:
    row = [math.nan] + [0.0] * (len(STATES) - 1)
    resp = _post(fresh["url"], STATES, [row])
    assert resp.status_code == 400, resp.text[:2000]
    assert "NaN/inf" in resp.json()["message"]  # uam_pinn's check_states, from the code path


def test_env_holds_the_pins_and_not_the_package(fresh) -> None:
    envs = [p for p in fresh["env_root"].glob("mlflow-*") if (p / "bin" / "python").exists()]
    assert len(envs) == 1, envs
    probe = ("import importlib.metadata as m, importlib.util as u, json, sys; "
             "print(json.dumps({'uam_pinn': u.find_spec('uam_pinn') is not None, "
             "'versions': {d: m.version(d) for d in sys.argv[1:]}}))")
    names = [r.split("==")[0] for r in serving.pip_requirements()]
    proc = subprocess.run([str(envs[0] / "bin" / "python"), "-c", probe, *names],
                          capture_output=True, text=True, check=False, timeout=120,
                          env={"PATH": os.environ["PATH"]})
    assert proc.returncode == 0, proc.stderr
    found = json.loads(proc.stdout)
    assert found["uam_pinn"] is False
    for req in serving.pip_requirements():
        name, _, pin = req.partition("==")
        assert Version(found["versions"][name]).public == Version(pin).public, (req, found)
