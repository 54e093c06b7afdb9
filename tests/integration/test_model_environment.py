"""The registered pyfunc models are self-contained and carry their deciding metric (issue 19,
item 6).

One module fixture runs ``stages/register.py`` (the real ``log_ensemble`` and
``log_forecaster``) on a tiny untrained ensemble and forecaster into a SQLite MLflow DB in a
temporary folder. Then:

- each registered version's ``LoggedModel`` holds exactly the deciding test metric register
  read (the ensemble's NLL, the forecaster's CRPS), linked to the model: not the other
  model's, nor the run's other metrics (MLflow copies a run's metrics onto a model logged
  after them);
- each model's ``requirements.txt`` pins every entry with ``==`` to ``requirements.lock`` (mlflow
  to the installed version) and names no ``uam-pinn``; its code path holds the package's source;
- each model loads and predicts in a Python that cannot import ``uam_pinn`` (``-I -S``: no
  ``PYTHONPATH``, no ``.pth`` files, so no editable install; only the venv's site-packages
  added by hand), with answers equal to the model folder's, and the package's code imports
  nothing on that path beyond ``registry.SERVING_DISTRIBUTIONS``.
"""

from __future__ import annotations

import json
import math
import re
import subprocess
import sys
import sysconfig
import textwrap
from importlib import metadata
from pathlib import Path

import numpy as np
import pandas as pd
import pytest
import yaml
from test_forecaster import random_forecaster, turning_history
from test_model_digest import _save as save_tiny_ensemble
from test_pinn import segments_frame
from test_serving_forecaster import _register

from uam_pinn.data.schema import STATES
from uam_pinn.models.forecaster import load_forecaster, save_forecaster
from uam_pinn.models.loading import load_predictor
from uam_pinn.serving import forecasts
from uam_pinn.serving import registry as serving

REPO_ROOT = Path(__file__).resolve().parents[2]
NLL, CRPS = -1.25, 5.5
KINDS = {"ensemble": serving.ENSEMBLE, "forecaster": serving.FORECASTER}
HORIZONS = [1.0, 5.0]

CHILD = textwrap.dedent("""
    import builtins, importlib.util, json, sys
    site_dirs, src, model_dir, inp, out, report, params = json.loads(sys.argv[1])
    sys.path.extend(site_dirs)
    assert importlib.util.find_spec("uam_pinn") is None, "uam_pinn importable before the load"
    assert src not in sys.path, sys.path
    seen = {}
    original = builtins.__import__

    def recording(name, globals=None, locals=None, fromlist=(), level=0):
        importer = (globals or {}).get("__name__") or ""
        if level == 0 and importer.startswith(("uam_pinn", "code_model_")):
            seen.setdefault(name.partition(".")[0], importer)
        return original(name, globals, locals, fromlist, level)

    import mlflow.pyfunc
    import pandas as pd
    frame = pd.read_parquet(inp)
    builtins.__import__ = recording
    model = mlflow.pyfunc.load_model(model_dir)
    model.predict(frame, params=params).to_parquet(out)
    builtins.__import__ = original
    json.dump({"uam_pinn": sys.modules["uam_pinn"].__file__, "imports": seen}, open(report, "w"))
""")


def _lock_pins() -> dict[str, str]:
    pins = {}
    for line in (REPO_ROOT / "requirements.lock").read_text().splitlines():
        name, _, version = line.strip().partition("==")
        pins[re.sub(r"[-_.]+", "-", name).lower()] = version
    return pins


@pytest.fixture(scope="module")
def logged(tmp_path_factory):
    """The register stage's two models, each as ``{"model_id", "dir"}`` (its artifacts
    downloaded), plus the folders and the DB."""
    import mlflow
    from mlflow.tracking import MlflowClient

    tmp = tmp_path_factory.mktemp("model-env")
    (tmp / "processed").mkdir()
    segments_frame(2, 301, seed=5).to_parquet(tmp / "processed" / "test.parquet")
    save_tiny_ensemble(tmp / "pinn")
    save_forecaster(tmp / "forecaster", random_forecaster(members=2, seed=2))
    (tmp / "evaluate.json").write_text(json.dumps(
        {"test": {"models": {"pinn": {"uncertainty": {"combined": {"nll_n": NLL}}}}}}))
    (tmp / "params.yaml").write_text(yaml.safe_dump({"base": {"seed": 3},
                                                     "tracking": {"required": True}}))
    uri = f"sqlite:///{tmp / 'mlflow.db'}"
    assert _register(tmp, uri, tmp / "register.json", crps=CRPS) == 0
    client = MlflowClient(uri)
    out = {"tmp": tmp, "uri": uri}
    try:
        mlflow.set_tracking_uri(uri)  # models:/ downloads resolve against the global URI
        for key, kind in KINDS.items():
            version = client.get_model_version(kind.name, "1")
            local = mlflow.artifacts.download_artifacts(
                f"models:/{kind.name}/1", dst_path=str(tmp / f"{key}-artifacts"))
            model_id = yaml.safe_load((Path(local) / "MLmodel").read_text())["model_id"]
            assert version.source == f"models:/{model_id}"  # the version is that logged model
            out[key] = {"model_id": model_id, "run_id": version.run_id, "dir": Path(local)}
        yield out
    finally:
        mlflow.set_tracking_uri(None)


@pytest.mark.parametrize("key,value", [("ensemble", NLL), ("forecaster", CRPS)])
def test_logged_model_holds_its_deciding_metric(logged, key, value) -> None:
    from mlflow.tracking import MlflowClient

    model = MlflowClient(logged["uri"]).get_logged_model(logged[key]["model_id"])
    linked = {m.key: m for m in model.metrics or []}
    assert set(linked) == {KINDS[key].metric}, linked
    metric = linked[KINDS[key].metric]
    assert metric.value == value
    assert metric.model_id == model.model_id and metric.run_id == logged[key]["run_id"]


def test_a_missing_score_links_nothing(logged) -> None:
    from mlflow.tracking import MlflowClient

    info = logged["ensemble"]
    assert serving.link_metrics(logged["uri"], info["run_id"], f"models:/{info['model_id']}",
                                {"test.nan_score": math.nan, "test.none": None}) == {}
    assert serving.link_metrics(logged["uri"], info["run_id"], None, {"test.x": 1.0}) == {}
    model = MlflowClient(logged["uri"]).get_logged_model(info["model_id"])
    assert [m.key for m in model.metrics] == [serving.DECIDING_METRIC]


@pytest.mark.parametrize("key", list(KINDS))
def test_requirements_are_pinned_to_the_lock(logged, key) -> None:
    local = logged[key]["dir"]
    lines = [ln.strip() for ln in (local / "requirements.txt").read_text().splitlines()
             if ln.strip()]
    pins = _lock_pins()
    names = []
    for line in lines:
        m = re.fullmatch(r"([A-Za-z0-9][A-Za-z0-9._-]*)==([0-9][^\s;]*)", line)
        assert m, f"requirements.txt entry {line!r} is not pinned with =="
        name, version = re.sub(r"[-_.]+", "-", m[1]).lower(), m[2]
        expected = metadata.version(name) if name == "mlflow" else pins[name]
        assert version == expected, (line, expected)
        names.append(name)
    assert sorted(names) == sorted(serving.SERVING_DISTRIBUTIONS)
    assert "uam-pinn" not in names
    env = yaml.safe_load((local / "python_env.yaml").read_text())
    assert env["dependencies"] == ["-r requirements.txt"]


@pytest.mark.parametrize("key", list(KINDS))
def test_code_path_holds_the_package_source(logged, key) -> None:
    local = logged[key]["dir"]
    conf = yaml.safe_load((local / "MLmodel").read_text())["flavors"]["python_function"]
    code = local / conf["code"] / "uam_pinn"
    src = REPO_ROOT / "src" / "uam_pinn"
    wanted = sorted(p.relative_to(src).as_posix() for p in src.rglob("*.py"))
    assert sorted(p.relative_to(code).as_posix() for p in code.rglob("*.py")) == wanted
    assert not list(code.rglob("__pycache__"))
    for rel in ("serving/registry.py", "models/loading.py"):
        assert (code / rel).read_text() == (src / rel).read_text()


def _expected(logged, key: str, frame: pd.DataFrame) -> pd.DataFrame:
    if key == "ensemble":
        return serving.prediction_frame(
            load_predictor(logged["tmp"] / "pinn").predict(frame[list(STATES)].to_numpy()))
    model = load_forecaster(logged["tmp"] / "forecaster")
    hist = frame[list(STATES)].to_numpy()[None]
    return forecasts.answer_frame(model.forecast(hist, HORIZONS, seed=0), [0])


def test_models_load_and_predict_without_the_package_installed(logged, subprocess_env,
                                                               tmp_path) -> None:
    site_dirs = sorted({sysconfig.get_path("purelib"), sysconfig.get_path("platlib")})
    inputs = {"ensemble": pd.DataFrame(np.random.default_rng(4).normal(size=(3, 12)),
                                       columns=list(STATES)),
              "forecaster": pd.DataFrame(turning_history(1, seconds=1.2, seed=9)[0],
                                         columns=list(STATES))}
    dists = metadata.packages_distributions()
    used: set[str] = set()
    for key, frame in inputs.items():
        inp, out, report = (tmp_path / f"{key}.in.parquet", tmp_path / f"{key}.out.parquet",
                            tmp_path / f"{key}.json")
        frame.to_parquet(inp)
        params = {"horizons_s": HORIZONS} if key == "forecaster" else None
        args = [site_dirs, str(REPO_ROOT / "src"), str(logged[key]["dir"]), str(inp), str(out),
                str(report), params]
        proc = subprocess.run([sys.executable, "-I", "-S", "-c", CHILD, json.dumps(args)],
                              check=False, cwd=tmp_path, capture_output=True, text=True,
                              timeout=300,
                              env=subprocess_env(OMP_NUM_THREADS="1"))
        assert proc.returncode == 0, proc.stderr[-4000:]
        found = json.loads(report.read_text())
        # the package came from the model's code path, not from src/ or site-packages
        assert Path(found["uam_pinn"]).is_relative_to(logged[key]["dir"] / "code"), found
        got, want = pd.read_parquet(out), _expected(logged, key, frame)
        assert list(got.columns) == list(want.columns)
        numeric = [c for c in want.columns if c != forecasts.HISTORY]
        np.testing.assert_allclose(got[numeric].to_numpy(), want[numeric].to_numpy(),
                                   rtol=1e-6, atol=1e-9)
        third_party = {top for top in found["imports"]
                       if top not in sys.stdlib_module_names and top != "__future__"}
        for top in third_party - {"uam_pinn"}:
            names = {re.sub(r"[-_.]+", "-", d).lower() for d in dists.get(top, [top])}
            assert names & set(serving.SERVING_DISTRIBUTIONS), (
                f"uam_pinn ({found['imports'][top]}) imports {top} on the model's load/predict "
                f"path; add its distribution to registry.SERVING_DISTRIBUTIONS")
            used |= names & set(serving.SERVING_DISTRIBUTIONS)
    # and nothing is pinned that the load/predict path does not import
    assert used == set(serving.SERVING_DISTRIBUTIONS)
