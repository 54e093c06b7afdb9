"""User API: load a trained model from a folder or an MLflow URI."""

from __future__ import annotations

import contextlib
from collections.abc import Iterator
from pathlib import Path
from typing import TYPE_CHECKING

if TYPE_CHECKING:
    from uam_pinn.models.forecaster import Forecaster
    from uam_pinn.models.predictor import Predictor


@contextlib.contextmanager
def _model_folder(path_or_uri: str | Path, what: str) -> Iterator[Path]:
    """The model folder itself, or the ``model_dir`` artifact of an MLflow model URI
    downloaded to a temporary folder (removed on exit). Nothing from the registry is unpickled
    or executed: the folder holds safetensors and JSON only."""
    if Path(path_or_uri).is_dir():
        yield Path(path_or_uri)
        return
    uri = str(path_or_uri)
    if ":/" not in uri:
        raise ValueError(f"{uri}: neither a model folder nor an MLflow model URI "
                         "(models:/NAME@ALIAS or models:/NAME/VERSION)")
    import tempfile

    import mlflow.artifacts
    import yaml

    from uam_pinn.serving.tracking_uri import tracking_uri

    with tempfile.TemporaryDirectory(prefix="uam-pinn-model-") as tmp:
        local = Path(mlflow.artifacts.download_artifacts(uri, dst_path=tmp,
                                                         tracking_uri=tracking_uri()))
        try:
            flavor = yaml.safe_load((local / "MLmodel").read_text())["flavors"]["python_function"]
            folder = local / flavor["artifacts"]["model_dir"]["path"]
        except (OSError, KeyError, TypeError, yaml.YAMLError):
            raise ValueError(f"{uri}: not a uam-pinn {what} model (no model_dir artifact in "
                             "its MLmodel)") from None
        yield folder


def load_ensemble(path_or_uri: str | Path) -> Predictor:
    """A trained model from a folder (``models/pinn``) or an MLflow model URI
    (``models:/uam-pinn-ensemble@champion``, ``models:/uam-pinn-ensemble/3``).

    An MLflow URI resolves against ``$MLFLOW_TRACKING_URI``, else the repository's
    ``mlflow.db``. Returns a ``Predictor``: ``.predict(states)`` on (N, 12) physical states
    gives the mean and the epistemic / aleatoric / combined variances of the state one horizon
    later.
    """
    from uam_pinn.models.loading import load_predictor

    with _model_folder(path_or_uri, "ensemble") as folder:
        return load_predictor(folder)


def load_forecaster(path_or_uri: str | Path) -> Forecaster:
    """The trained forecaster from its folder (``models/forecaster``) or an MLflow model URI
    (``models:/uam-pinn-forecaster@champion``, ``models:/uam-pinn-forecaster/2``).

    ``.forecast(history, horizons_s)`` takes measured states at 200 Hz, oldest first, in
    physical units, (N, T, 12) or (T, 12), and returns ``mean``, ``epistemic_var``,
    ``aleatoric_var`` and ``total_var``, each (N, H, 12) (or (H, 12)): the state at each
    horizon (s). The flight plan is not an input of this forecaster (``flight_plan`` must be
    None). A folder may also hold a direct forecaster (``models.direct``, written by
    ``benchmarks/direct_forecast.py --save-dir``): the same call, at its trained horizons.
    """
    from uam_pinn.models.forecaster_loading import load_forecaster_folder as load_folder

    with _model_folder(path_or_uri, "forecaster") as folder:
        return load_folder(folder)


def load_served(path_or_uri: str | Path) -> tuple[str, Forecaster | Predictor]:
    """``("forecaster", forecaster)`` or ``("ensemble", predictor)``: what a folder or an MLflow
    model URI holds, picked by its config.json ``format`` (``uam-pinn serve`` serves either)."""
    import json

    from uam_pinn.models.forecaster_loading import LOADERS, load_forecaster_folder
    from uam_pinn.models.loading import load_predictor
    from uam_pinn.models.store import CONFIG

    with _model_folder(path_or_uri, "ensemble or forecaster") as folder:
        try:
            fmt = json.loads((folder / CONFIG).read_text(encoding="utf-8")).get("format")
        except (OSError, UnicodeDecodeError, json.JSONDecodeError, AttributeError):
            fmt = None  # load_predictor names what is wrong with the folder
        if fmt in LOADERS:
            return "forecaster", load_forecaster_folder(folder)
        return "ensemble", load_predictor(folder)
