"""The ensemble's MLflow pyfunc model, logged "from code" (no pickle in the artifact).

``serving.log_ensemble`` logs this file as the model's code: MLflow stores it beside the model
folder and runs it when the model is loaded (``mlflow.pyfunc.load_model``, ``mlflow models
serve``), so loading a registered model imports this package's code instead of unpickling an
object. Input and output as described in ``uam_pinn.serving.registry``.
"""

from __future__ import annotations

import mlflow
from mlflow.exceptions import MlflowException
from mlflow.protos.databricks_pb2 import INVALID_PARAMETER_VALUE

from uam_pinn.serving.registry import check_states, prediction_frame


class EnsembleModel(mlflow.pyfunc.PythonModel):
    """pyfunc wrapper of ``load_predictor(artifacts['model_dir'])``."""

    def load_context(self, context) -> None:
        from uam_pinn.models.loading import load_predictor

        self.model = load_predictor(context.artifacts["model_dir"])

    def predict(self, context, model_input, params=None):
        try:
            states = check_states(model_input)
        except ValueError as err:
            raise MlflowException(str(err), error_code=INVALID_PARAMETER_VALUE) from None
        return prediction_frame(self.model.predict(states))


mlflow.models.set_model(EnsembleModel())
