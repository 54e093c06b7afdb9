"""The trained models as MLflow ``pyfunc`` models: logging, registry, champion alias.

Two registered models (``ModelKind``): ``uam-pinn-ensemble`` (the paper's PINN ensemble, one
step; described below) and ``uam-pinn-forecaster`` (the forecaster: measured histories in,
per-horizon states out; ``uam_pinn.serving.forecasts``, ``pyfunc_forecaster``). Each has its
own deciding metric and champion alias.

Input: a DataFrame with the 12 states in physical units (columns ``schema.STATES``: ft, ft/s,
rad/s, rad). Output per state ``<s>_mean``, ``<s>_sigma_epistemic``, ``<s>_sigma_aleatoric``
and ``<s>_sigma_combined`` of the state ``horizon_steps`` x 5 ms later (Eqs. 11 and 14).
The model folder (safetensors + config.json) travels as an artifact; normalisation is inside.
The model's code is ``uam_pinn.serving.pyfunc_model``, logged from code: loading runs that file, never
unpickles an object.
A logged model is self-contained (``model_environment``): it carries the package's source
(``code_paths``: ``code/uam_pinn``, put first on ``sys.path`` when MLflow loads it) and pins what
that code imports on its load and predict path to the versions in ``requirements.lock``, so
MLflow's scoring server can build its environment (``--env-manager virtualenv``) without
uam-pinn installed. ``link_metrics`` links a logged model's deciding test metric to it (MLflow 3
``LoggedModel``: shown on its page, ``mlflow.get_logged_model(model_id).metrics``).
Bad input (missing columns, wrong row length, non-numeric, NaN/inf, no rows) raises
``MlflowException`` with INVALID_PARAMETER_VALUE, which the scoring server answers with HTTP 400
and the message. Columns the signature does not name are dropped by MLflow's schema
enforcement before the model sees them (the server logs a warning); ``check_states`` refuses
them when the model is called directly (``uam-pinn predict``, ``load_ensemble``).
"""

from __future__ import annotations

import contextlib
import hashlib
import re
import tempfile
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd

from uam_pinn.data.schema import STATES
from uam_pinn.serving.tracking_uri import _sqlite_path

REGISTERED_NAME = "uam-pinn-ensemble"
CHAMPION = "champion"
#: Test metric that decides the champion (lower is better), from evaluate.json.
DECIDING_METRIC = "test.models.pinn.uncertainty.combined.nll_n"
#: The pyfunc model's code, logged "from code" so the artifact holds no pickle.
MODEL_CODE = Path(__file__).with_name("pyfunc_model.py")
#: Version tag holding ``model_digest`` of the registered folder: the same files are never
#: registered twice.
DIGEST_TAG = "model_sha256"
#: The package's source folder, shipped with every logged model (``code_paths``).
PACKAGE_DIR = Path(__file__).resolve().parents[1]
#: Exact versions of every dependency (the repository's lock file, beside ``src/``).
LOCK_FILE = PACKAGE_DIR.parents[1] / "requirements.lock"
#: The distributions the package's code imports while a logged model (either kind) loads and
#: predicts: found by recording the imports made from ``uam_pinn.*`` and the model's code file
#: during ``mlflow.pyfunc.load_model`` + ``predict`` in a fresh process (scipy: ``models.gmr``,
#: imported by ``models.loading``); tests/integration/test_model_environment.py repeats that
#: recording. Their own dependencies come with them.
SERVING_DISTRIBUTIONS = ("mlflow", "torch", "numpy", "pandas", "scipy", "safetensors")
#: Pinned to the installed version (the one that writes the MLmodel), not the lock's.
_INSTALLED = ("mlflow", "mlflow-skinny")
OUTPUT_KINDS = ("mean", "sigma_epistemic", "sigma_aleatoric", "sigma_combined")
OUTPUT_COLUMNS = tuple(f"{s}_{k}" for s in STATES for k in OUTPUT_KINDS)


@dataclass(frozen=True)
class ModelKind:
    """A registered model: its name, the metric (lower is better; a flattened key of its
    metrics JSON) that decides its champion, and its pyfunc code file."""

    name: str
    metric: str
    code: Path


ENSEMBLE = ModelKind(REGISTERED_NAME, DECIDING_METRIC, MODEL_CODE)
#: The forecaster's champion: the lowest test CRPS of the 3-D position at 5 s (ft), from
#: reports/metrics/forecast.json (a proper score: mean and band together).
FORECASTER = ModelKind("uam-pinn-forecaster",
                       "splits.test.models.forecaster.horizons.5.crps_ft",
                       Path(__file__).with_name("pyfunc_forecaster.py"))


def check_states(frame: Any) -> np.ndarray:
    """(N, 12) float64 states from a DataFrame with exactly the 12 state columns, or a
    ValueError naming what is wrong."""
    if not isinstance(frame, pd.DataFrame):
        raise ValueError(f"input must be a table with columns {', '.join(STATES)}; got "
                         f"{type(frame).__name__}")
    missing = [c for c in STATES if c not in frame.columns]
    extra = [c for c in frame.columns if c not in STATES]
    if missing or extra:
        raise ValueError(f"input columns must be exactly {', '.join(STATES)}"
                         + (f"; missing {', '.join(map(str, missing))}" if missing else "")
                         + (f"; unexpected {', '.join(map(str, extra))}" if extra else ""))
    if len(frame) == 0:
        raise ValueError("input has no rows")
    for col in STATES:  # text ("1.5") or booleans in a state column: refused, not converted
        dtype = frame[col].dtype
        if not pd.api.types.is_numeric_dtype(dtype) or pd.api.types.is_bool_dtype(dtype):
            raise ValueError(f"column {col} holds {dtype} values; states must be numbers "
                             "(float or int)")
    try:
        values = frame[list(STATES)].to_numpy(dtype=np.float64)
    except (TypeError, ValueError):
        raise ValueError("input states must be numbers") from None
    bad = ~np.isfinite(values)
    if bad.any():
        row, col = np.argwhere(bad)[0]
        raise ValueError(f"input has {int(bad.sum())} NaN/inf value(s) (first: row {row}, "
                         f"column {STATES[col]}); states must be finite")
    return values


def prediction_frame(pred) -> pd.DataFrame:
    """A ``Prediction`` as the served output table (sigmas 0 where a part is absent)."""
    zero = np.zeros_like(pred.mean)
    parts = {"mean": pred.mean,
             "sigma_epistemic": np.sqrt(pred.epistemic_var) if pred.epistemic_var is not None else zero,
             "sigma_aleatoric": np.sqrt(pred.aleatoric_var) if pred.aleatoric_var is not None else zero,
             "sigma_combined": np.sqrt(pred.total_var) if pred.total_var is not None else zero}
    return pd.DataFrame({f"{s}_{k}": parts[k][:, j] for j, s in enumerate(STATES)
                         for k in OUTPUT_KINDS})


def model_digest(model_dir: Path) -> str:
    """sha256 over the relative names and bytes of every file in ``model_dir`` (sorted)."""
    h = hashlib.sha256()
    for f in sorted(p for p in Path(model_dir).rglob("*") if p.is_file()):
        h.update(f.relative_to(model_dir).as_posix().encode() + b"\0")
        h.update(hashlib.sha256(f.read_bytes()).digest())
    return h.hexdigest()


def find_version(tracking_uri: str, digest: str, kind: ModelKind = ENSEMBLE) -> int | None:
    """The registered version of ``kind`` whose files have ``digest``, if any."""
    from mlflow.tracking import MlflowClient

    client = MlflowClient(tracking_uri)
    found = client.search_model_versions(f"name = '{kind.name}' and "
                                         f"tags.{DIGEST_TAG} = '{digest}'")
    return min((int(v.version) for v in found), default=None)


def _canonical(name: str) -> str:
    return re.sub(r"[-_.]+", "-", name).lower()


def pip_requirements(lock: Path = LOCK_FILE) -> list[str]:
    """``name==version`` of each of ``SERVING_DISTRIBUTIONS``: the version in ``lock``
    (``requirements.lock``; without one, as in an installed wheel, the installed version);
    MLflow at the installed version, which writes the model's MLmodel."""
    from importlib.metadata import version

    pins: dict[str, str] = {}
    if lock.is_file():
        for line in lock.read_text(encoding="utf-8").splitlines():
            name, sep, ver = line.split("#", 1)[0].strip().partition("==")
            if sep:
                pins[_canonical(name)] = ver.strip()
    out = []
    for dist in SERVING_DISTRIBUTIONS:
        ver = version(dist) if dist in _INSTALLED else pins.get(_canonical(dist)) or version(dist)
        out.append(f"{dist}=={ver}")
    return out


def model_environment() -> dict[str, Any]:
    """The ``log_model`` arguments that make a logged model self-contained: the package's
    source as its code path and the pinned requirements of its load and predict path."""
    return {"code_paths": [str(PACKAGE_DIR)], "pip_requirements": pip_requirements()}


def link_metrics(tracking_uri: str, run_id: str, model_uri: str | None,
                 metrics: dict[str, float]) -> dict[str, float]:
    """Log ``metrics`` in run ``run_id`` linked to the logged model ``model_uri``
    (``models:/<model_id>``, as ``log_ensemble`` returns it; None: nothing logged) (MLflow 3:
    ``LoggedModel.metrics``, the model's page). Non-finite values (a score that was missing)
    are left out. Returns what was logged.

    Log every model of a run before linking metrics: MLflow copies the run's metrics (of the
    same step) onto each model logged in it afterwards, so a second model would show the
    first one's score."""
    from mlflow.tracking import MlflowClient

    if model_uri is None:
        return {}
    model_id = model_uri.removeprefix("models:/")
    finite = {k: float(v) for k, v in metrics.items() if v is not None and np.isfinite(v)}
    client = MlflowClient(tracking_uri)
    for key, value in finite.items():
        client.log_metric(run_id, key, value, model_id=model_id)
    return finite


def signature_and_example(example_states: np.ndarray):
    from mlflow.models import infer_signature

    example = pd.DataFrame(example_states[:2], columns=list(STATES))
    out = pd.DataFrame(np.zeros((len(example), len(OUTPUT_COLUMNS))), columns=list(OUTPUT_COLUMNS))
    return infer_signature(example, out), example


def log_ensemble(run_id: str, tracking_uri: str, model_dir: Path,
                 example_states: np.ndarray) -> str:
    """Log ``model_dir`` as a self-contained pyfunc model (``model_environment``) in run
    ``run_id``; returns its ``models:/<model_id>`` URI (``link_metrics`` links its scores)."""
    import mlflow

    mlflow.set_tracking_uri(tracking_uri)
    signature, example = signature_and_example(example_states)
    with mlflow.start_run(run_id=run_id):
        info = mlflow.pyfunc.log_model(
            name="model", python_model=str(MODEL_CODE),
            artifacts={"model_dir": str(model_dir)}, signature=signature,
            input_example=example, **model_environment())
    return info.model_uri




#: Version tag: the md5 of the test split the version was scored on (the register run's
#: ``dep_md5.<...>test.parquet`` tag, what dvc.lock records). Scores are compared only between
#: versions with the same value.
DATA_TAG = "test_data_md5"
#: Seconds a promotion waits for another one holding the registry lock.
LOCK_TIMEOUT_S = 300.0


@contextlib.contextmanager
def registry_lock(tracking_uri: str) -> Iterator[Path]:
    """Hold the registry's promotion lock (a ``filelock`` next to a SQLite DB, ``<db>.registry
    .lock``; for a tracking server, a file in the temp folder keyed by its URI, which
    serialises the promotions of this host only). Yields the lock file's path."""
    from filelock import FileLock, Timeout

    db = _sqlite_path(tracking_uri) if tracking_uri.startswith("sqlite:///") else None
    if db is not None:
        lock_path = db.with_name(db.name + ".registry.lock")
    else:
        key = hashlib.sha256(tracking_uri.encode()).hexdigest()[:16]
        lock_path = Path(tempfile.gettempdir()) / f"uam-pinn-registry-{key}.lock"
    lock = FileLock(str(lock_path), timeout=LOCK_TIMEOUT_S)
    try:
        lock.acquire()
    except Timeout:
        raise RuntimeError(f"{lock_path}: another promotion held the registry lock for "
                           f"{LOCK_TIMEOUT_S:g} s; retry when it has finished") from None
    try:
        yield lock_path
    finally:
        lock.release()


def run_data_digest(client, run_id: str) -> str | None:
    """The md5 of the test split recorded on run ``run_id`` (its ``dep_md5.*test.parquet``
    tag, written by ``stage_run``), or None when the run has none."""
    try:
        tags = client.get_run(run_id).data.tags
    except Exception:  # noqa: BLE001 - no run, no digest
        return None
    found = sorted(v for k, v in tags.items()
                   if k.startswith("dep_md5.") and k.endswith("test.parquet"))
    return found[0] if len(found) == 1 else None


def _score_of(version, metric: str = DECIDING_METRIC) -> float:
    try:
        return float(version.tags.get(metric, "inf"))
    except (TypeError, ValueError):
        return float("inf")


def register_and_promote(model_uri: str | None, tracking_uri: str, score: float, run_id: str,
                         digest: str | None = None, data_digest: str | None = None,
                         kind: ModelKind = ENSEMBLE) -> dict:
    """Register ``model_uri`` as a new version, or reuse the version already registered with
    the same files (``digest``; then ``model_uri`` may be None); move the champion alias to it
    only if ``score`` (lower is better, ``kind.metric``) beats the current champion's.

    The whole read-compare-move (and the registration) runs under :func:`registry_lock`, so two
    ``register`` processes cannot both read the old champion and the worse one move the alias
    last. Scores are compared only on the same test data: ``data_digest`` (default: the run's
    ``dep_md5.*test.parquet`` tag) is stored as the version's ``test_data_md5`` tag; when the
    champion was scored on other test data, the bar is the best version scored on this
    version's test data (none: it is promoted). Versions without the tag compare as before.
    Returns the decision."""
    import mlflow
    from mlflow.tracking import MlflowClient

    mlflow.set_tracking_uri(tracking_uri)
    client = MlflowClient(tracking_uri)
    if data_digest is None:
        data_digest = run_data_digest(client, run_id)
    with registry_lock(tracking_uri):
        return _register_and_promote(client, model_uri, tracking_uri, score, run_id, digest,
                                     data_digest, kind)


def _register_and_promote(client, model_uri, tracking_uri, score, run_id, digest, data_digest,
                          kind: ModelKind) -> dict:
    import mlflow
    from mlflow.exceptions import MlflowException

    name, metric = kind.name, kind.metric
    existing = find_version(tracking_uri, digest, kind) if digest is not None else None
    if existing is not None:
        version = int(existing)
        recorded = client.get_model_version(name, str(version)).tags.get(DATA_TAG)
        if recorded is None and data_digest is not None:  # registered before the tag existed
            client.set_model_version_tag(name, version, DATA_TAG, data_digest)
        data_digest = recorded or data_digest
    else:
        if model_uri is None:
            raise ValueError("no model to register: nothing registered with these files yet")
        version = int(mlflow.register_model(model_uri, name).version)
        client.set_model_version_tag(name, version, metric, f"{score!r}")
        if digest is not None:
            client.set_model_version_tag(name, version, DIGEST_TAG, digest)
        if data_digest is not None:
            client.set_model_version_tag(name, version, DATA_TAG, data_digest)
    try:
        champ = client.get_model_version_by_alias(name, CHAMPION)
        champ_score = _score_of(champ, metric)
        champ_version = int(champ.version)
        champ_data = champ.tags.get(DATA_TAG)
    except MlflowException:
        champ_score, champ_version, champ_data = float("inf"), None, None
    other_data = (data_digest is not None and champ_data is not None
                  and champ_data != data_digest)
    if champ_version == version:
        promote, reason = False, f"v{version} is the champion already"
    elif other_data:
        same = [v for v in client.search_model_versions(
                    f"name = '{name}' and tags.{DATA_TAG} = '{data_digest}'")
                if int(v.version) != version]
        best = min(same, key=lambda v: _score_of(v, metric), default=None)
        bar = _score_of(best, metric) if best is not None else float("inf")
        promote = bool(np.isfinite(score) and score < bar)
        reason = (f"champion v{champ_version} was scored on other test data "
                  f"({DATA_TAG} {champ_data[:12]}, this version {data_digest[:12]}); "
                  + ("no version scored on this test data yet" if best is None else
                     f"{'beats' if promote else 'does not beat'} v{best.version}, the best on "
                     f"this test data ({score:.6g} vs {bar:.6g}, lower is better)"))
        if not np.isfinite(score):
            reason += "; no finite score, not promoted"
    else:
        promote = bool(np.isfinite(score) and score < champ_score)
        reason = ("no champion yet" if champ_version is None else
                  f"{'beats' if promote else 'does not beat'} champion v{champ_version} "
                  f"({score:.6g} vs {champ_score:.6g}, lower is better)")
    if promote:
        client.set_registered_model_alias(name, CHAMPION, version)
    if existing is not None:
        reason = f"same model files as v{version}, not registered again; {reason}"
    decision = {"registered_version": int(version), "promoted": promote,
                "previous_champion": None if champ_version is None else int(champ_version),
                "score": score if np.isfinite(score) else None,
                "champion_score": None if champ_version is None else champ_score,
                "metric": metric, "reason": reason, "test_data_md5": data_digest}
    # What models:/<name>@champion serves after this decision, and whether that is this version.
    now = version if promote or champ_version == version else champ_version
    decision["champion_version"] = None if now is None else int(now)
    decision["is_champion"] = now == version
    if existing is None:
        client.set_model_version_tag(name, version, "champion_decision", reason)
    client.set_tag(run_id, "champion_decision" if kind == ENSEMBLE
                   else f"champion_decision.{name}", reason)
    return decision
