"""The trained ensemble as an MLflow ``pyfunc`` model: logging, registry, champion alias.

Input: a DataFrame with the 12 states in physical units (columns ``schema.STATES``: ft, ft/s,
rad/s, rad). Output per state ``<s>_mean``, ``<s>_sigma_epistemic``, ``<s>_sigma_aleatoric``
and ``<s>_sigma_combined`` of the state ``horizon_steps`` x 5 ms later (Eqs. 11 and 14).
The model folder (safetensors + config.json) travels as an artifact; normalisation is inside.
The model's code is ``uam_pinn.serving.pyfunc_model``, logged from code: loading runs that file, never
unpickles an object.
Bad input (missing columns, wrong row length, non-numeric, NaN/inf, no rows) raises
``MlflowException`` with INVALID_PARAMETER_VALUE, which the scoring server answers with HTTP 400
and the message. Columns the signature does not name are dropped by MLflow's schema
enforcement before the model sees them (the server logs a warning); ``check_states`` refuses
them when the model is called directly (``uam-pinn predict``, ``load_ensemble``).
"""

from __future__ import annotations

import hashlib
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd

from uam_pinn.data.schema import STATES

REGISTERED_NAME = "uam-pinn-ensemble"
CHAMPION = "champion"
#: Test metric that decides the champion (lower is better), from evaluate.json.
DECIDING_METRIC = "test.models.pinn.uncertainty.combined.nll_n"
#: The pyfunc model's code, logged "from code" so the artifact holds no pickle.
MODEL_CODE = Path(__file__).with_name("pyfunc_model.py")
#: Version tag holding ``model_digest`` of the registered folder: the same files are never
#: registered twice.
DIGEST_TAG = "model_sha256"
OUTPUT_KINDS = ("mean", "sigma_epistemic", "sigma_aleatoric", "sigma_combined")
OUTPUT_COLUMNS = tuple(f"{s}_{k}" for s in STATES for k in OUTPUT_KINDS)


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


def find_version(tracking_uri: str, digest: str) -> int | None:
    """The registered version of ``REGISTERED_NAME`` whose files have ``digest``, if any."""
    from mlflow.tracking import MlflowClient

    client = MlflowClient(tracking_uri)
    found = client.search_model_versions(f"name = '{REGISTERED_NAME}' and "
                                         f"tags.{DIGEST_TAG} = '{digest}'")
    return min((int(v.version) for v in found), default=None)


def signature_and_example(example_states: np.ndarray):
    from mlflow.models import infer_signature

    example = pd.DataFrame(example_states[:2], columns=list(STATES))
    out = pd.DataFrame(np.zeros((len(example), len(OUTPUT_COLUMNS))), columns=list(OUTPUT_COLUMNS))
    return infer_signature(example, out), example


def log_ensemble(run_id: str, tracking_uri: str, model_dir: Path,
                 example_states: np.ndarray) -> str:
    """Log ``model_dir`` as a pyfunc model in run ``run_id``; returns its ``models:/`` URI."""
    import mlflow

    mlflow.set_tracking_uri(tracking_uri)
    signature, example = signature_and_example(example_states)
    with mlflow.start_run(run_id=run_id):
        info = mlflow.pyfunc.log_model(
            name="model", python_model=str(MODEL_CODE),
            artifacts={"model_dir": str(model_dir)}, signature=signature,
            input_example=example, pip_requirements=["uam-pinn", "torch", "safetensors",
                                                     "pandas", "numpy", "mlflow"])
    return info.model_uri


def register_and_promote(model_uri: str | None, tracking_uri: str, score: float, run_id: str,
                         digest: str | None = None) -> dict:
    """Register ``model_uri`` as a new version, or reuse the version already registered with
    the same files (``digest``; then ``model_uri`` may be None); move the champion alias to it
    only if ``score`` (lower is better, ``DECIDING_METRIC``) beats the current champion's.
    Returns the decision."""
    import mlflow
    from mlflow.exceptions import MlflowException
    from mlflow.tracking import MlflowClient

    mlflow.set_tracking_uri(tracking_uri)
    client = MlflowClient(tracking_uri)
    existing = find_version(tracking_uri, digest) if digest is not None else None
    if existing is not None:
        version = str(existing)
    else:
        if model_uri is None:
            raise ValueError("no model to register: nothing registered with these files yet")
        version = mlflow.register_model(model_uri, REGISTERED_NAME).version
        client.set_model_version_tag(REGISTERED_NAME, version, DECIDING_METRIC, f"{score!r}")
        if digest is not None:
            client.set_model_version_tag(REGISTERED_NAME, version, DIGEST_TAG, digest)
    try:
        champ = client.get_model_version_by_alias(REGISTERED_NAME, CHAMPION)
        champ_score = float(champ.tags.get(DECIDING_METRIC, "inf"))
        champ_version = champ.version
    except MlflowException:
        champ_score, champ_version = float("inf"), None
    if champ_version == version:
        promote, reason = False, f"v{version} is the champion already"
    else:
        promote = bool(np.isfinite(score) and score < champ_score)
        reason = ("no champion yet" if champ_version is None else
                  f"{'beats' if promote else 'does not beat'} champion v{champ_version} "
                  f"({score:.6g} vs {champ_score:.6g}, lower is better)")
    if promote:
        client.set_registered_model_alias(REGISTERED_NAME, CHAMPION, version)
    if existing is not None:
        reason = f"same model files as v{version}, not registered again; {reason}"
    decision = {"registered_version": int(version), "promoted": promote,
                "previous_champion": None if champ_version is None else int(champ_version),
                "score": score, "champion_score": None if champ_version is None else champ_score,
                "metric": DECIDING_METRIC, "reason": reason}
    if existing is None:
        client.set_model_version_tag(REGISTERED_NAME, version, "champion_decision", reason)
    client.set_tag(run_id, "champion_decision", reason)
    return decision
