"""User API: load a trained model from a folder or an MLflow URI."""

from __future__ import annotations

from pathlib import Path
from typing import TYPE_CHECKING

if TYPE_CHECKING:
    from uam_pinn.models.predictor import Predictor


def load_ensemble(path_or_uri: str | Path) -> "Predictor":
    """A trained model from a folder (``models/pinn``) or an MLflow URI
    (``models:/uam-pinn-ensemble@champion``, ``runs:/<id>/model``).

    Returns a ``Predictor``: ``.predict(states)`` on (N, 12) physical states gives the mean and
    the epistemic / aleatoric / combined variances of the state one horizon later.
    """
    from uam_pinn.models.predictor import load_predictor

    if Path(path_or_uri).is_dir():
        return load_predictor(path_or_uri)
    uri = str(path_or_uri)
    if ":/" not in uri:
        raise ValueError(f"{uri}: neither a model folder nor an MLflow URI (models:/..., runs:/...)")
    import mlflow.pyfunc

    from uam_pinn.tracking import tracking_uri

    mlflow.set_tracking_uri(tracking_uri())  # $MLFLOW_TRACKING_URI, else the repo's mlflow.db
    return mlflow.pyfunc.load_model(uri).unwrap_python_model().model
