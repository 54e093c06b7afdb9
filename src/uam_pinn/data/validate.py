"""Checks of a segment Parquet file and its scaler before any work: clear one-line errors
naming the file and column."""

from __future__ import annotations

import json
import math
from pathlib import Path
from typing import Any

import numpy as np
import pyarrow as pa
import pyarrow.compute as pc
import pyarrow.parquet as pq

from uam_pinn.data.schema import STATE_DOTS, STATES, TRUE_STATES
from uam_pinn.errors import UserError


class DataError(UserError, ValueError):
    """Input data that cannot be used; the message names the file and column."""


#: Columns that hold text labels; ``injected_glitch`` holds booleans. Every other column a
#: reader asks for (ids, states, derivatives, forces, air data, wind, ``t``, and columns added
#: later such as ``<state>_true`` or ``ref_*``) must hold numbers (integers or floats).
TEXT_COLUMNS = ("regime", "turbulence", "reference")
BOOL_COLUMNS = ("injected_glitch",)


def _kind(t: pa.DataType) -> str:
    if pa.types.is_dictionary(t):
        t = t.value_type
    if pa.types.is_boolean(t):
        return "booleans"
    if pa.types.is_integer(t):
        return "integers"
    if pa.types.is_floating(t):
        return "floating-point numbers"
    if pa.types.is_string(t) or pa.types.is_large_string(t):
        return "text"
    return str(t)


def check_dtypes(schema: pa.Schema, path: str | Path, columns: tuple[str, ...]) -> None:
    """Raise a one-line :class:`DataError` naming the file and the first of ``columns`` whose
    Arrow type is not what the column holds (text labels, booleans, else numbers).

    A state column written as strings (``"1.5"``) or booleans is refused here, before numpy
    would fail on it without naming the file.
    """
    for col in columns:
        if col not in schema.names:
            continue  # missing columns are reported by the caller's own check
        t = schema.field(col).type
        got = _kind(t)
        if col in TEXT_COLUMNS:
            ok, want = got == "text", "text"
        elif col in BOOL_COLUMNS:
            ok, want = got in ("booleans", "integers"), "booleans"
        else:
            ok, want = got in ("integers", "floating-point numbers"), "numbers (float or int)"
        if not ok:
            raise DataError(f"{path}: column {col} holds {got} ({t}); it must hold {want}")


def open_segments(path: str | Path, required: tuple[str, ...]) -> pq.ParquetFile:
    """Open a segment file and check it has the required columns and at least one row."""
    path = Path(path)
    if not path.exists():
        raise DataError(f"{path}: file not found")
    try:
        pf = pq.ParquetFile(path)
    except (pa.ArrowInvalid, OSError) as err:
        raise DataError(f"{path}: not a readable Parquet file ({str(err).splitlines()[0]})") from None
    missing = [c for c in required if c not in pf.schema_arrow.names]
    no_truth = [c for c in missing if c in TRUE_STATES]
    if no_truth:
        raise DataError(f"{path}: the data predate the truth columns (no {no_truth[0]}); "
                        "rerun the simulate stage (dvc repro simulate)")
    if missing:
        raise DataError(f"{path}: missing column(s) {', '.join(missing)}")
    check_dtypes(pf.schema_arrow, path, required)
    if pf.metadata.num_rows == 0:
        raise DataError(f"{path}: file has no rows")
    return pf


def check_finite(table: Any, path: str | Path, columns: tuple[str, ...] = STATES) -> None:
    """Raise if any of ``columns`` holds NaN, inf or null (naming the column and a segment).

    Args:
        table: a ``pyarrow.Table`` or a ``pandas.DataFrame`` with those columns and
            ``segment_id``.
    """
    for col in columns:
        values = np.asarray(table[col], dtype=np.float64)  # nulls become NaN
        bad = ~np.isfinite(values)
        if bad.any():
            seg = np.asarray(table["segment_id"])[np.flatnonzero(bad)[0]]
            raise DataError(f"{path}: column {col} has {int(bad.sum())} NaN/inf value(s) "
                            f"(first in segment {seg}); every value must be finite")
    _ = pc  # pyarrow.compute kept for callers that filter tables


def load_scaler_json(path: str | Path, data: Any = None, data_path: str | Path | None = None
                     ) -> dict:
    """Read a ``scaler.json`` and check it can normalise ``data`` (its training split).

    The file must give a finite ``min <= max`` for every state under ``columns`` and a finite,
    non-negative ``derivative_std`` for every state derivative. Given ``data`` (a table with
    the state columns), every value must lie inside the scaler's [min, max]: the scaler is
    fitted on exactly the training split, so a value outside means the two files come from
    different preprocess runs.

    Raises:
        DataError: one line naming the file, the key or column and what is allowed.
    """
    path = Path(path)
    try:
        obj = json.loads(path.read_text(encoding="utf-8"))
    except FileNotFoundError:
        raise DataError(f"{path}: file not found (written by the preprocess stage)") from None
    except (UnicodeDecodeError, json.JSONDecodeError) as err:
        raise DataError(f"{path}: not a valid scaler file ({str(err).splitlines()[0]})") from None
    for s in STATES:
        entry = obj.get("columns", {}).get(s) if isinstance(obj, dict) else None
        lo, hi = (entry.get("min"), entry.get("max")) if isinstance(entry, dict) else (None, None)
        if not all(isinstance(v, (int, float)) and math.isfinite(v) for v in (lo, hi)) or lo > hi:
            raise DataError(f"{path}: columns.{s} = {entry!r}: must be {{min, max}} finite numbers "
                            f"with min <= max for each of {', '.join(STATES)}")
    stds = obj.get("derivative_std")
    for d in STATE_DOTS:
        v = stds.get(d) if isinstance(stds, dict) else None
        if not (isinstance(v, (int, float)) and math.isfinite(v) and v >= 0):
            raise DataError(f"{path}: derivative_std.{d} = {v!r}: must be a finite number >= 0 "
                            f"for each of {', '.join(STATE_DOTS)}")
    if data is not None:
        for s in STATES:
            lo, hi = obj["columns"][s]["min"], obj["columns"][s]["max"]
            values = np.asarray(data[s], dtype=np.float64)
            tol = 1e-9 * max(abs(lo), abs(hi), hi - lo, 1.0)
            if values.min() < lo - tol or values.max() > hi + tol:
                raise DataError(f"{path}: does not match {data_path}: column {s} spans "
                                f"[{values.min():.6g}, {values.max():.6g}], outside the scaler's "
                                f"[{lo:.6g}, {hi:.6g}]; use the scaler.json written with that "
                                "training split (rerun preprocess)")
    return obj
