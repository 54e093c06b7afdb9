"""The forecaster's MLflow pyfunc model, logged "from code" (no pickle in the artifact).

``forecasts.log_forecaster`` logs this file as the model's code; loading it
(``mlflow.pyfunc.load_model``, or the scoring server of the README's serve command) runs it and
reads the model folder artifact (safetensors + JSON). Request and answer tables as in ``uam_pinn.serving.forecasts``;
the horizons (s) and the seed come as MLflow params (``{"params": {"horizons_s": [1, 5, 10]}}``
in a scoring request; default 1, 5 and 10 s, seed 0). A bad request raises ``MlflowException``
with INVALID_PARAMETER_VALUE: the scoring server answers HTTP 400 with the message.
"""

from __future__ import annotations

import mlflow
from mlflow.exceptions import MlflowException
from mlflow.protos.databricks_pb2 import INVALID_PARAMETER_VALUE

from uam_pinn.serving import forecasts


class ForecasterModel(mlflow.pyfunc.PythonModel):
    """pyfunc wrapper of ``load_forecaster_folder(artifacts['model_dir'])`` (a multi-step or a
    direct forecaster)."""

    def load_context(self, context) -> None:
        from uam_pinn.models.forecaster_loading import load_forecaster_folder

        self.model = load_forecaster_folder(context.artifacts["model_dir"])

    def predict(self, context, model_input, params=None):
        params = params or {}
        try:
            hz = forecasts.parse_horizons(params.get("horizons_s", forecasts.DEFAULT_HORIZONS_S))
            seed = forecasts.parse_seed(params.get("seed", 0))
            hist, ids = forecasts.histories_from_table(model_input, self.model.feature.n_samples,
                                                       self.model.feature.dt_s)
            result = self.model.forecast(hist, hz, seed=seed)
        except ValueError as err:
            raise MlflowException(str(err), error_code=INVALID_PARAMETER_VALUE) from None
        return forecasts.answer_frame(result, ids)


mlflow.models.set_model(ForecasterModel())
