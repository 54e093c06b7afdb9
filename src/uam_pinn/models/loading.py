"""Loading any saved model from its folder: dispatch on the ``format`` of its ``config.json``.

Kept apart from ``predictor`` (the interface) because it imports every model kind, and each
model kind imports the interface.
"""

from __future__ import annotations

from pathlib import Path

from uam_pinn.models import gmr, naive, store
from uam_pinn.models.predictor import EnsemblePredictor, Predictor, read_config


def load_predictor(directory: str | Path) -> Predictor:
    """Rebuild any saved model from its folder (no pickle anywhere).

    Raises:
        ValueError: missing or corrupt files, or a folder that holds no known model.
    """
    config = read_config(directory)
    fmt = config.get("format")
    if fmt == "uam-pinn ensemble v1":
        model, config = store.load_ensemble(directory)
        return EnsemblePredictor(model, config)
    try:
        if fmt == gmr.FORMAT:
            return gmr.GmrPredictor.load(directory)
        if fmt == naive.FORMAT:
            return naive.load(config)
    except KeyError as err:  # the ensemble loader names its own missing keys
        raise ValueError(f"{Path(directory) / store.CONFIG}: missing key {err}; not a complete "
                         f"{fmt!r} config (retrain or restore the folder)") from None
    except ValueError as err:
        if str(directory) in str(err):
            raise
        raise ValueError(f"{Path(directory) / store.CONFIG}: {err}") from None
    raise ValueError(f"{Path(directory) / store.CONFIG}: unknown model format {fmt!r}; expected "
                     f"one of 'uam-pinn ensemble v1', {gmr.FORMAT!r}, {naive.FORMAT!r}")
