"""uam-pinn: physics-informed, uncertainty-aware trajectory prediction for urban air mobility.

``uam_pinn.load_ensemble(path_or_uri)`` (see ``uam_pinn.serving.api``) is resolved lazily, so that
importing any module of the package (every pipeline stage does) runs no other package code.
"""

import importlib

__all__ = ["load_ensemble"]


def __getattr__(name: str):
    if name == "load_ensemble":
        return importlib.import_module("uam_pinn.serving.api").load_ensemble
    raise AttributeError(f"module 'uam_pinn' has no attribute {name!r}")
