"""User API: load a trained model from a folder or an MLflow URI."""

from __future__ import annotations

from pathlib import Path
from typing import TYPE_CHECKING

if TYPE_CHECKING:
    from uam_pinn.models.predictor import Predictor


def load_ensemble(path_or_uri: str | Path) -> "Predictor":
    """A trained model from a folder (``models/pinn``) or an MLflow model URI
    (``models:/uam-pinn-ensemble@champion``, ``models:/uam-pinn-ensemble/3``).

    An MLflow URI resolves against ``$MLFLOW_TRACKING_URI``, else the repository's
    ``mlflow.db``. Returns a ``Predictor``: ``.predict(states)`` on (N, 12) physical states
    gives the mean and the epistemic / aleatoric / combined variances of the state one horizon
    later.
    """
    from uam_pinn.models.loading import load_predictor

    if Path(path_or_uri).is_dir():
        return load_predictor(path_or_uri)
    uri = str(path_or_uri)
    if ":/" not in uri:
        raise ValueError(f"{uri}: neither a model folder nor an MLflow model URI "
                         "(models:/NAME@ALIAS or models:/NAME/VERSION)")
    import tempfile

    import mlflow.artifacts
    import yaml

    from uam_pinn.serving.tracking_uri import tracking_uri

    with tempfile.TemporaryDirectory(prefix="uam-pinn-model-") as tmp:
        # The model folder artifact (safetensors + JSON) is read directly: nothing from the
        # registry is unpickled or executed.
        local = Path(mlflow.artifacts.download_artifacts(uri, dst_path=tmp,
                                                         tracking_uri=tracking_uri()))
        try:
            flavor = yaml.safe_load((local / "MLmodel").read_text())["flavors"]["python_function"]
            folder = local / flavor["artifacts"]["model_dir"]["path"]
        except (OSError, KeyError, TypeError, yaml.YAMLError):
            raise ValueError(f"{uri}: not a uam-pinn ensemble model (no model_dir artifact in "
                             "its MLmodel)") from None
        return load_predictor(folder)
