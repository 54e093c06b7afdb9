"""Forecast requests and answers as tables (``uam-pinn forecast``, the forecaster's pyfunc).

Request: a table of measured states at the forecaster's sample step (200 Hz), oldest row
first, with the 12 state columns (``schema.STATES``: ft, ft/s, rad/s, rad); optionally a
``history`` column naming which history (aircraft) a row belongs to (rows of one history
contiguous or not, in time order; every history the same length) and a ``t`` column (s),
checked to step by the model's ``dt_s``. Without ``history`` the whole table is one history.

Plan (the plan model only, ``uam-pinn forecast --plan``): a table of the 7 ``schema.PLAN``
columns (ref_x ref_y ref_z ft, ref_vn ref_ve ref_vd ft/s, ref_psi rad) at the same 200 Hz, row 0
at each history's last sample, optionally with the same ``history`` column; every plan the same
length. Past a plan's end the forecaster holds its last sample.

Answer: one row per history and horizon: ``history``, ``horizon_s`` and, per state,
``<s>_mean``, ``<s>_sigma_epistemic``, ``<s>_sigma_aleatoric``, ``<s>_sigma_combined`` (the
square roots of ``Forecaster.forecast``'s variances), the state at that horizon in physical
units.
"""

from __future__ import annotations

import math
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd

from uam_pinn.data.schema import PLAN, STATES
from uam_pinn.serving.registry import (
    FORECASTER,
    OUTPUT_KINDS,
    check_states,
    model_environment,
)

HISTORY = "history"
TIME = "t"
#: Longest horizon a request may ask for (s); the forecaster is scored up to 15 s.
MAX_HORIZON_S = 120.0
#: Most horizons one request may ask for.
MAX_HORIZONS = 64
#: Horizons (s) of a served request that names none.
DEFAULT_HORIZONS_S = (1.0, 5.0, 10.0)
#: Most histories one request may hold.
MAX_HISTORIES = 10_000
ANSWER_COLUMNS = (HISTORY, "horizon_s") + tuple(f"{s}_{k}" for s in STATES for k in OUTPUT_KINDS)


def parse_horizons(value: Any) -> list[float]:
    """Horizons (s) from ``"1,5,10"`` or a list of numbers: each finite in (0, 120], at most
    64, or a one-line ValueError naming ``horizons``."""
    try:
        items = ([v for v in value.split(",") if v.strip()] if isinstance(value, str)
                 else list(value))
        hz = [float(v) for v in items]
    except (TypeError, ValueError):
        raise ValueError(f"horizons {value!r}: give seconds separated by commas, e.g. "
                         "1,5,10") from None
    if not hz or len(hz) > MAX_HORIZONS:
        raise ValueError(f"horizons {value!r}: give 1 to {MAX_HORIZONS} horizons")
    bad = [h for h in hz if not (math.isfinite(h) and 0 < h <= MAX_HORIZON_S)]
    if bad:
        raise ValueError(f"horizons {value!r}: each must be a finite number of seconds in "
                         f"(0, {MAX_HORIZON_S:g}]; got {bad[0]!r}")
    return hz


def histories_from_table(frame: Any, n_samples: int, dt_s: float) -> tuple[np.ndarray, list]:
    """(N, T, 12) float64 histories and their N ids from a request table (see the module
    docstring); a one-line ValueError naming what is wrong."""
    if not isinstance(frame, pd.DataFrame):
        raise ValueError(f"input must be a table with columns {', '.join(STATES)}; got "
                         f"{type(frame).__name__}")
    extra = [c for c in frame.columns if c not in (*STATES, HISTORY, TIME)]
    if extra:
        raise ValueError(f"input columns must be the 12 states ({', '.join(STATES)}), "
                         f"optionally {HISTORY} and {TIME}; unexpected "
                         f"{', '.join(map(str, extra))}")
    states = check_states(frame[[c for c in frame.columns if c in STATES]])
    ids = frame[HISTORY].to_numpy() if HISTORY in frame.columns else np.zeros(len(frame), int)
    if HISTORY in frame.columns and pd.isna(frame[HISTORY]).any():
        raise ValueError(f"column {HISTORY} holds missing values; name every row's history")
    keys = list(dict.fromkeys(ids.tolist()))  # first-appearance order
    if len(keys) > MAX_HISTORIES:
        raise ValueError(f"input holds {len(keys)} histories; at most {MAX_HISTORIES} per "
                         "request")
    rows = [np.flatnonzero(ids == k) for k in keys]
    lengths = {len(r) for r in rows}
    if len(lengths) > 1:
        raise ValueError(f"histories have different lengths ({min(lengths)}-{max(lengths)} "
                         "rows); give every history the same number of samples")
    n_t = lengths.pop()
    if n_t < n_samples:
        raise ValueError(f"each history holds {n_t} samples; the forecaster needs at least "
                         f"{n_samples} ({(n_samples - 1) * dt_s:g} s at {dt_s:g} s)")
    if TIME in frame.columns:
        t = pd.to_numeric(frame[TIME], errors="coerce").to_numpy(np.float64)
        for k, r in zip(keys, rows):
            steps = np.diff(t[r])
            if not np.all(np.isfinite(steps)) or np.any(np.abs(steps - dt_s) > 1e-6 * dt_s + 1e-9):
                raise ValueError(f"history {k!r}: column {TIME} must increase in steps of "
                                 f"{dt_s:g} s (the model's sample step), oldest row first")
    return np.stack([states[r] for r in rows]), keys


def plans_from_table(frame: Any, ids: list) -> np.ndarray:
    """(N, P, 7) float64 plans of the histories ``ids`` (in that order) from a plan table (see
    the module docstring); a one-line ValueError naming what is wrong."""
    if not isinstance(frame, pd.DataFrame):
        raise ValueError(f"plan must be a table with columns {', '.join(PLAN)}")
    missing = [c for c in PLAN if c not in frame.columns]
    extra = [c for c in frame.columns if c not in (*PLAN, HISTORY)]
    if missing or extra:
        raise ValueError(f"plan columns must be {', '.join(PLAN)}, optionally {HISTORY}; "
                         + (f"missing {', '.join(missing)}" if missing else
                            f"unexpected {', '.join(map(str, extra))}"))
    values = frame[list(PLAN)].apply(pd.to_numeric, errors="coerce").to_numpy(np.float64)
    if not np.isfinite(values).all():
        raise ValueError(f"plan holds {int((~np.isfinite(values)).sum())} missing, non-numeric "
                         "or non-finite value(s)")
    plan_ids = (frame[HISTORY].to_numpy() if HISTORY in frame.columns
                else np.zeros(len(frame), int))
    rows = []
    for k in ids:
        r = np.flatnonzero(plan_ids == k)
        if not len(r):
            raise ValueError(f"plan has no rows for history {k!r}")
        rows.append(r)
    if len({len(r) for r in rows}) > 1:
        raise ValueError("plans have different lengths; give every history's plan the same "
                         "number of samples")
    return np.stack([values[r] for r in rows])


def parse_seed(value: Any) -> int:
    """The seed of the sampled paths: a whole number >= 0, or a one-line ValueError."""
    if not isinstance(value, int) or isinstance(value, bool) or value < 0:
        raise ValueError(f"seed {value!r}: must be a whole number >= 0")
    return value


def answer_columns(result, ids: list) -> dict[str, np.ndarray]:
    """``ForecastResult`` of (N, H, 12) as the answer's columns (``ANSWER_COLUMNS``, N x H rows
    each, history-major)."""
    n, h = result.mean.shape[:2]
    parts = {"mean": result.mean, "sigma_epistemic": np.sqrt(result.epistemic_var),
             "sigma_aleatoric": np.sqrt(result.aleatoric_var),
             "sigma_combined": np.sqrt(result.total_var)}
    out: dict[str, np.ndarray] = {HISTORY: np.repeat(np.asarray(ids, dtype=object), h),
                                  "horizon_s": np.tile(np.asarray(result.horizons_s, float), n)}
    for j, s in enumerate(STATES):
        for kind in OUTPUT_KINDS:
            out[f"{s}_{kind}"] = parts[kind][:, :, j].reshape(-1)
    return out


def answer_frame(result, ids: list) -> pd.DataFrame:
    """``ForecastResult`` of (N, H, 12) as the answer table (N x H rows)."""
    frame = pd.DataFrame(answer_columns(result, ids), columns=list(ANSWER_COLUMNS))
    if all(isinstance(k, (int, np.integer)) for k in ids):
        frame[HISTORY] = frame[HISTORY].astype(np.int64)
    else:
        frame[HISTORY] = frame[HISTORY].astype(str)
    return frame


def answer_records(result, ids: list) -> list[dict[str, Any]]:
    """The rows of ``answer_frame(result, ids)`` as JSON-ready dicts (Python numbers; the
    ``history`` ids as ints when all are whole numbers, else as text), without building the
    table: the ``uam-pinn serve`` answer, as MLflow's scoring server writes the pyfunc's."""
    cols = answer_columns(result, ids)
    whole = all(isinstance(k, (int, np.integer)) for k in ids)
    cols[HISTORY] = np.asarray([int(k) if whole else str(k) for k in cols[HISTORY]],
                               dtype=object)
    names = list(ANSWER_COLUMNS)
    return [dict(zip(names, row)) for row in zip(*(cols[c].tolist() for c in names))]


def log_forecaster(run_id: str, tracking_uri: str, model_dir: Path, example: pd.DataFrame
                   ) -> str:
    """Log the forecaster folder ``model_dir`` as a self-contained pyfunc model
    (``forecaster``; ``registry.model_environment``) in run ``run_id``, with an example history
    table and the ``horizons_s``/``seed`` params in its signature; returns its
    ``models:/<model_id>`` URI (``registry.link_metrics`` links its scores)."""
    import mlflow
    from mlflow.models import ModelSignature
    from mlflow.types.schema import ColSpec, ParamSchema, ParamSpec, Schema

    inputs = Schema([ColSpec("double", s) for s in STATES]
                    + [ColSpec("string", HISTORY, required=False),
                       ColSpec("double", TIME, required=False)])
    outputs = Schema([ColSpec("string", HISTORY), ColSpec("double", "horizon_s")]
                     + [ColSpec("double", c) for c in ANSWER_COLUMNS[2:]])
    params = ParamSchema([ParamSpec("horizons_s", "double", list(DEFAULT_HORIZONS_S), (-1,)),
                          ParamSpec("seed", "long", 0)])
    mlflow.set_tracking_uri(tracking_uri)
    with mlflow.start_run(run_id=run_id):
        info = mlflow.pyfunc.log_model(
            name="forecaster", python_model=str(FORECASTER.code),
            artifacts={"model_dir": str(model_dir)},
            signature=ModelSignature(inputs=inputs, outputs=outputs, params=params),
            input_example=example, **model_environment())
    return info.model_uri
