"""One entry point for a forecaster's model folder, whatever kind it holds: the format named
in its ``config.json`` picks the loader (``forecaster-v1``: the multi-step
``models.forecaster.Forecaster``; ``direct-forecaster-v1``: ``models.direct.DirectForecaster``).
Both answer ``forecast(history, horizons_s, flight_plan=None, *, seed=0)`` alike."""

from __future__ import annotations

import json
from pathlib import Path

from uam_pinn.models import direct, forecaster
from uam_pinn.models.store import CONFIG

#: config.json ``format`` -> loader.
LOADERS = {forecaster.FORMAT: forecaster.load_forecaster, direct.FORMAT: direct.load_direct}


def load_forecaster_folder(path: str | Path):
    """The forecaster in ``path`` (a multi-step or a direct one).

    Raises:
        ValueError: no or unreadable config.json, or a format no loader reads (one line naming
            the file and the formats allowed); the loader's own errors otherwise.
    """
    cfg_path = Path(path) / CONFIG
    try:
        fmt = json.loads(cfg_path.read_text(encoding="utf-8")).get("format")
    except FileNotFoundError:
        raise ValueError(f"{cfg_path}: forecaster config not found") from None
    except (UnicodeDecodeError, json.JSONDecodeError, AttributeError):
        raise ValueError(f"{cfg_path}: not valid JSON (an object with a 'format')") from None
    if fmt not in LOADERS:
        raise ValueError(f"{cfg_path}: format {fmt!r}; a forecaster folder holds one of "
                         f"{', '.join(repr(k) for k in LOADERS)}")
    return LOADERS[fmt](path)
