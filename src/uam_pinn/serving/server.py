"""``uam-pinn serve``: our own HTTP scoring server, with the request limits that
`MLflow's scoring server` cannot enforce, for the ensemble and for the forecaster.

    uam-pinn serve --model models:/uam-pinn-ensemble@champion --host 127.0.0.1 --port 5001 \
        [--max-request-bytes 1000000] [--allow-extra-columns]
    uam-pinn serve --model models:/uam-pinn-forecaster@champion --host 127.0.0.1 --port 5002

``POST /invocations`` takes the body `MLflow's scoring server` takes (``Content-Type:
application/json``; ``{"dataframe_split": {"columns": [...], "data": [[...], ...]}}`` or
``{"dataframe_records": [{...}, ...]}``) and answers ``{"predictions": [{...}, ...]}``:

- an ensemble (``uam-pinn-ensemble``, a model folder of ``models.loading``): one row per input
  row, the columns of ``registry.OUTPUT_COLUMNS``;
- a forecaster (``uam-pinn-forecaster``, a multi-step or a direct forecaster folder): the
  request table and the answer rows of ``uam_pinn.serving.forecasts`` (histories at 200 Hz, a
  row per history and horizon), the horizons (s) and the seed as ``"params": {"horizons_s":
  [1, 5, 10], "seed": 0}`` (both optional: 1, 5 and 10 s, seed 0), as in the pyfunc model.
  A plan model (which the pyfunc cannot serve) takes its flight plans as ``"plan":
  {"dataframe_split": ...}`` (the plan table of ``forecasts``: ref_x ... ref_psi at 200 Hz
  from each history's last sample on, optionally with the ``history`` column).

``GET /ping`` answers 200. The body is read with orjson (the standard library's parser reads
what it refuses: NaN literals, and names the error), a forecaster's answer written without a
table in between: the lean path a latency budget needs (``benchmarks/bench_forecast.py``).

Status codes (each error body is ``{"error_code": ..., "message": "<one line>"}``):

- 400: any bad request: not JSON, not UTF-8, another content type, neither payload form,
  rows of the wrong length, missing columns, a column the model does not take (unless
  ``--allow-extra-columns``: then it is dropped), non-numeric or NaN/inf values, no rows; for a
  forecaster also bad or unknown params and histories the forecaster cannot read (too short,
  of different lengths, a ``t`` column off the 200 Hz step).
- 411: no ``Content-Length`` (chunked bodies are not read).
- 413: a body longer than ``--max-request-bytes`` (checked on ``Content-Length``, before the
  body is read).
- 404 / 405: another path or method.

The server binds 127.0.0.1 by default and has no authentication: put it behind a proxy that
authenticates before exposing it.
"""

from __future__ import annotations

import json
import math
import sys
import threading
from http import HTTPStatus
from http.server import BaseHTTPRequestHandler, ThreadingHTTPServer
from typing import Any

import numpy as np
import orjson
import pandas as pd

from uam_pinn.data.schema import STATES
from uam_pinn.serving import forecasts
from uam_pinn.serving.registry import check_states, prediction_frame

#: Default cap on a request body (bytes): about 5,000 rows of 12 states as JSON.
DEFAULT_MAX_REQUEST_BYTES = 1_000_000


class RequestError(ValueError):
    """A request refused with ``status`` and a one-line message."""

    def __init__(self, status: int, message: str) -> None:
        super().__init__(message)
        self.status = status


def parse_payload(body: bytes, content_type: str | None) -> dict[str, Any]:
    """The request body as a JSON object holding exactly one of ``dataframe_split`` and
    ``dataframe_records``, or :class:`RequestError` (400)."""
    ctype = (content_type or "").split(";", 1)[0].strip().lower()
    if ctype != "application/json":
        raise RequestError(400, f"Content-Type {content_type!r}: must be application/json")
    try:
        text = body.decode("utf-8")
    except UnicodeDecodeError:
        raise RequestError(400, "request body is not UTF-8 text") from None
    try:
        obj = orjson.loads(text)
    except orjson.JSONDecodeError:  # NaN literals (refused later, by name) or not JSON at all
        try:
            obj = json.loads(text)
        except json.JSONDecodeError as err:
            raise RequestError(400, f"request body is not valid JSON ({err.msg} at line "
                                    f"{err.lineno} column {err.colno})") from None
    if not isinstance(obj, dict) or len(obj.keys() & {"dataframe_split", "dataframe_records"}) != 1:
        raise RequestError(400, "request must be a JSON object with exactly one of "
                                "dataframe_split or dataframe_records")
    return obj


def table_from_payload(obj: dict[str, Any]) -> pd.DataFrame:
    """The table of a :func:`parse_payload` object, or :class:`RequestError` (400)."""
    try:
        if "dataframe_split" in obj:
            split = obj["dataframe_split"]
            if not isinstance(split, dict) or not isinstance(split.get("columns"), list) \
                    or not isinstance(split.get("data"), list):
                raise RequestError(400, "dataframe_split must hold a columns list and a data "
                                        "list of rows")
            cols = split["columns"]
            for i, row in enumerate(split["data"]):
                if not isinstance(row, list) or len(row) != len(cols):
                    raise RequestError(400, f"dataframe_split.data row {i} must be a list of "
                                            f"{len(cols)} values (one per column)")
            return pd.DataFrame(split["data"], columns=cols)
        records = obj["dataframe_records"]
        if not isinstance(records, list) or not all(isinstance(r, dict) for r in records):
            raise RequestError(400, "dataframe_records must be a list of objects")
        return pd.DataFrame.from_records(records)
    except RequestError:
        raise
    except (TypeError, ValueError) as err:
        raise RequestError(400, f"cannot read the table ({str(err).splitlines()[0][:160]})"
                           ) from None


def parse_request(body: bytes, content_type: str | None, allow_extra_columns: bool = False
                  ) -> pd.DataFrame:
    """The request body as a DataFrame of the 12 states, or :class:`RequestError` (400)."""
    frame = table_from_payload(parse_payload(body, content_type))
    if allow_extra_columns:
        frame = frame[[c for c in frame.columns if c in STATES]]
    return frame


#: Params a forecast request may give.
FORECAST_PARAMS = ("horizons_s", "seed")
#: Columns a forecast request may hold (the rest are dropped with ``--allow-extra-columns``).
FORECAST_COLUMNS = (*STATES, forecasts.HISTORY, forecasts.TIME)


def forecast_request(body: bytes, content_type: str | None, allow_extra_columns: bool = False
                     ) -> tuple[pd.DataFrame, list[float], int, pd.DataFrame | None]:
    """A forecast request's history table, horizons (s), seed and flight-plan table (None
    without ``"plan"``), or :class:`RequestError` (400); the tables are checked by
    ``forecasts.histories_from_table`` and ``forecasts.plans_from_table`` after."""
    obj = parse_payload(body, content_type)
    params = obj.get("params", {})
    if not isinstance(params, dict):
        raise RequestError(400, "params must be a JSON object, e.g. "
                                '{"horizons_s": [1, 5, 10], "seed": 0}')
    unknown = sorted(set(params) - set(FORECAST_PARAMS))
    if unknown:
        raise RequestError(400, f"params {', '.join(map(repr, unknown))}: unknown; a forecast "
                                f"takes {', '.join(FORECAST_PARAMS)}")
    try:
        hz = forecasts.parse_horizons(params.get("horizons_s", forecasts.DEFAULT_HORIZONS_S))
        seed = forecasts.parse_seed(params.get("seed", 0))
    except ValueError as err:
        raise RequestError(400, str(err)) from None
    frame = table_from_payload(obj)
    if allow_extra_columns:
        frame = frame[[c for c in frame.columns if c in FORECAST_COLUMNS]]
    plan = None
    if "plan" in obj:
        form = obj["plan"]
        if not isinstance(form, dict) or len(form.keys() & {"dataframe_split",
                                                             "dataframe_records"}) != 1:
            raise RequestError(400, "plan must be a JSON object with exactly one of "
                                    "dataframe_split or dataframe_records (ref_x ... ref_psi "
                                    "at 200 Hz from each history's last sample on)")
        plan = table_from_payload(form)
    return frame, hz, seed, plan


class _Handler(BaseHTTPRequestHandler):
    server: "ScoringServer"
    protocol_version = "HTTP/1.1"
    # TCP_NODELAY: an answer goes out at once, not after the client's delayed ACK (~40 ms on
    # Linux when headers and body leave in two writes)
    disable_nagle_algorithm = True

    def log_message(self, fmt: str, *args: Any) -> None:  # one line per request on stderr
        if not self.server.quiet:
            super().log_message(fmt, *args)

    def _send(self, status: int, obj: dict) -> None:
        # callers check that numbers are finite (JSON has no NaN; orjson would write null)
        data = orjson.dumps(obj, option=orjson.OPT_SERIALIZE_NUMPY)
        self.send_response(status)
        self.send_header("Content-Type", "application/json")
        self.send_header("Content-Length", str(len(data)))
        self.end_headers()
        self.wfile.write(data)

    def _error(self, status: int, message: str, close: bool = False) -> None:
        if close:
            self.close_connection = True
        self._send(status, {"error_code": HTTPStatus(status).phrase.upper().replace(" ", "_"),
                            "message": message})

    def do_GET(self) -> None:  # noqa: N802 - http.server's naming
        if self.path in ("/ping", "/health"):
            self._send(200, {"status": "ok"})
        else:
            self._error(404, f"{self.path}: not found; POST /invocations or GET /ping")

    def do_POST(self) -> None:  # noqa: N802
        if self.path != "/invocations":
            self._error(404, f"{self.path}: not found; POST /invocations")
            return
        limit = self.server.max_request_bytes
        length = self.headers.get("Content-Length")
        if length is None:
            self._error(411, "Content-Length required (chunked request bodies are not read)",
                        close=True)
            return
        try:
            n = int(length)
            if n < 0:
                raise ValueError
        except ValueError:
            self._error(400, f"Content-Length {length!r}: must be a whole number of bytes",
                        close=True)
            return
        if n > limit:
            self._error(413, f"request body of {n} bytes exceeds the limit of {limit} bytes "
                             "(--max-request-bytes); split the request", close=True)
            return
        body = self.rfile.read(n)
        if self.server.forecaster:
            self._forecast(body)
            return
        try:
            frame = parse_request(body, self.headers.get("Content-Type"),
                                  self.server.allow_extra_columns)
            try:
                states = check_states(frame)
            except ValueError as err:
                raise RequestError(400, f"{err}{_extra_hint(err)}") from None
            with self.server.model_lock:
                pred = self.server.model.predict(states)
            out = prediction_frame(pred)
        except RequestError as err:
            self._error(err.status, str(err))
            return
        rows = out.to_dict(orient="records")
        for r in rows:  # JSON has no NaN: report it rather than send invalid JSON
            if not all(math.isfinite(v) for v in r.values()):
                self._error(500, "the model produced a NaN/inf prediction")
                return
        self._send(200, {"predictions": rows})

    def _forecast(self, body: bytes) -> None:
        model = self.server.model
        try:
            frame, hz, seed, plan_frame = forecast_request(
                body, self.headers.get("Content-Type"), self.server.allow_extra_columns)
            if model.uses_plan and plan_frame is None:
                raise RequestError(400, "this forecaster was trained with the flight plan: give "
                                        '"plan": {"dataframe_split": ...} (ref_x ... ref_psi at '
                                        "200 Hz from each history's last sample on)")
            if plan_frame is not None and not model.uses_plan:
                raise RequestError(400, "this forecaster was trained without the flight plan; "
                                        'leave "plan" out')
            try:
                hist, ids = forecasts.histories_from_table(frame, model.feature.n_samples,
                                                           model.feature.dt_s)
                plan = (None if plan_frame is None else
                        forecasts.plans_from_table(plan_frame, ids))
                with self.server.model_lock:
                    result = model.forecast(hist, hz, flight_plan=plan, seed=seed)
            except ValueError as err:
                raise RequestError(400, f"{err}{_extra_hint(err)}") from None
        except RequestError as err:
            self._error(err.status, str(err))
            return
        if not all(np.isfinite(a).all() for a in (result.mean, result.total_var)):
            self._error(500, "the model produced a NaN/inf forecast")
            return
        self._send(200, {"predictions": forecasts.answer_records(result, ids)})


def _extra_hint(err: ValueError) -> str:
    return ("; start the server with --allow-extra-columns to drop them"
            if "unexpected" in str(err) else "")


class ScoringServer(ThreadingHTTPServer):
    daemon_threads = True

    def __init__(self, model: Any, host: str = "127.0.0.1", port: int = 5001, *,
                 max_request_bytes: int = DEFAULT_MAX_REQUEST_BYTES,
                 allow_extra_columns: bool = False, quiet: bool = False) -> None:
        if not (isinstance(max_request_bytes, int) and max_request_bytes > 0):
            raise ValueError(f"--max-request-bytes {max_request_bytes!r}: must be a positive "
                             "whole number of bytes")
        self.model = model
        #: A forecaster (``forecast(history, horizons_s, ..., seed=)``) or an ensemble
        #: (``predict(states)``): the two request kinds of the module docstring.
        self.forecaster = callable(getattr(model, "forecast", None))
        self.model_lock = threading.Lock()
        self.max_request_bytes = max_request_bytes
        self.allow_extra_columns = allow_extra_columns
        self.quiet = quiet
        super().__init__((host, port), _Handler)


def serve(model_ref: str, host: str, port: int, max_request_bytes: int,
          allow_extra_columns: bool) -> int:
    from uam_pinn.serving.api import load_served

    kind, model = load_served(model_ref)
    server = ScoringServer(model, host, port, max_request_bytes=max_request_bytes,
                           allow_extra_columns=allow_extra_columns)
    print(f"serving {model_ref} ({kind}) on http://{host}:{server.server_address[1]}/invocations "
          f"(max request {max_request_bytes} bytes)", file=sys.stderr, flush=True)
    try:
        server.serve_forever()
    except KeyboardInterrupt:
        pass
    finally:
        server.server_close()
    return 0
