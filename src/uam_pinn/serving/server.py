"""``uam-pinn serve``: our own HTTP scoring server, with the request limits that
`MLflow's scoring server` cannot enforce.

    uam-pinn serve --model models:/uam-pinn-ensemble@champion --host 127.0.0.1 --port 5001 \
        [--max-request-bytes 1000000] [--allow-extra-columns]

``POST /invocations`` takes the body `MLflow's scoring server` takes (``Content-Type:
application/json``; ``{"dataframe_split": {"columns": [...], "data": [[...], ...]}}`` or
``{"dataframe_records": [{...}, ...]}``) and answers ``{"predictions": [{...}, ...]}`` with
the columns of ``registry.OUTPUT_COLUMNS``. ``GET /ping`` answers 200.

Status codes (each error body is ``{"error_code": ..., "message": "<one line>"}``):

- 400: any bad request: not JSON, not UTF-8, another content type, neither payload form,
  rows of the wrong length, missing columns, a column the model does not take (unless
  ``--allow-extra-columns``: then it is dropped), non-numeric or NaN/inf values, no rows.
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

import pandas as pd

from uam_pinn.data.schema import STATES
from uam_pinn.serving.registry import check_states, prediction_frame

#: Default cap on a request body (bytes): about 5,000 rows of 12 states as JSON.
DEFAULT_MAX_REQUEST_BYTES = 1_000_000


class RequestError(ValueError):
    """A request refused with ``status`` and a one-line message."""

    def __init__(self, status: int, message: str) -> None:
        super().__init__(message)
        self.status = status


def parse_request(body: bytes, content_type: str | None, allow_extra_columns: bool = False
                  ) -> pd.DataFrame:
    """The request body as a DataFrame of the 12 states, or :class:`RequestError` (400)."""
    ctype = (content_type or "").split(";", 1)[0].strip().lower()
    if ctype != "application/json":
        raise RequestError(400, f"Content-Type {content_type!r}: must be application/json")
    try:
        obj = json.loads(body.decode("utf-8"))
    except UnicodeDecodeError:
        raise RequestError(400, "request body is not UTF-8 text") from None
    except json.JSONDecodeError as err:
        raise RequestError(400, f"request body is not valid JSON ({err.msg} at line "
                                f"{err.lineno} column {err.colno})") from None
    if not isinstance(obj, dict) or len(obj.keys() & {"dataframe_split", "dataframe_records"}) != 1:
        raise RequestError(400, "request must be a JSON object with exactly one of "
                                "dataframe_split or dataframe_records")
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
            frame = pd.DataFrame(split["data"], columns=cols)
        else:
            records = obj["dataframe_records"]
            if not isinstance(records, list) or not all(isinstance(r, dict) for r in records):
                raise RequestError(400, "dataframe_records must be a list of objects")
            frame = pd.DataFrame.from_records(records)
    except RequestError:
        raise
    except (TypeError, ValueError) as err:
        raise RequestError(400, f"cannot read the table ({str(err).splitlines()[0][:160]})"
                           ) from None
    if allow_extra_columns:
        frame = frame[[c for c in frame.columns if c in STATES]]
    return frame


class _Handler(BaseHTTPRequestHandler):
    server: "ScoringServer"
    protocol_version = "HTTP/1.1"

    def log_message(self, fmt: str, *args: Any) -> None:  # one line per request on stderr
        if not self.server.quiet:
            super().log_message(fmt, *args)

    def _send(self, status: int, obj: dict) -> None:
        data = json.dumps(obj, allow_nan=False).encode()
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
        try:
            frame = parse_request(body, self.headers.get("Content-Type"),
                                  self.server.allow_extra_columns)
            try:
                states = check_states(frame)
            except ValueError as err:
                hint = ("; start the server with --allow-extra-columns to drop them"
                        if "unexpected" in str(err) else "")
                raise RequestError(400, f"{err}{hint}") from None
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


class ScoringServer(ThreadingHTTPServer):
    daemon_threads = True

    def __init__(self, model: Any, host: str = "127.0.0.1", port: int = 5001, *,
                 max_request_bytes: int = DEFAULT_MAX_REQUEST_BYTES,
                 allow_extra_columns: bool = False, quiet: bool = False) -> None:
        if not (isinstance(max_request_bytes, int) and max_request_bytes > 0):
            raise ValueError(f"--max-request-bytes {max_request_bytes!r}: must be a positive "
                             "whole number of bytes")
        self.model = model
        self.model_lock = threading.Lock()
        self.max_request_bytes = max_request_bytes
        self.allow_extra_columns = allow_extra_columns
        self.quiet = quiet
        super().__init__((host, port), _Handler)


def serve(model_ref: str, host: str, port: int, max_request_bytes: int,
          allow_extra_columns: bool) -> int:
    from uam_pinn.serving.api import load_ensemble

    model = load_ensemble(model_ref)
    server = ScoringServer(model, host, port, max_request_bytes=max_request_bytes,
                           allow_extra_columns=allow_extra_columns)
    print(f"serving {model_ref} on http://{host}:{server.server_address[1]}/invocations "
          f"(max request {max_request_bytes} bytes)", file=sys.stderr, flush=True)
    try:
        server.serve_forever()
    except KeyboardInterrupt:
        pass
    finally:
        server.server_close()
    return 0
