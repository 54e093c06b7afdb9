"""uam-pinn: physics-informed, uncertainty-aware trajectory prediction for urban air mobility.

``uam_pinn.load_ensemble(path_or_uri)`` and ``uam_pinn.load_forecaster(path_or_uri)`` (see
``uam_pinn.serving.api``) are resolved lazily, so that importing any module of the package
(every pipeline stage does) runs no other package code.
"""

import importlib

__all__ = ["load_ensemble", "load_forecaster"]


def __getattr__(name: str):
    if name in __all__:
        return getattr(importlib.import_module("uam_pinn.serving.api"), name)
    raise AttributeError(f"module 'uam_pinn' has no attribute {name!r}")
