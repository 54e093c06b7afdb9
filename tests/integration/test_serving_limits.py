"""``uam-pinn serve`` (``uam_pinn.serving.server``), issue 20: every bad request gets exactly
HTTP 400 with the reason, a body over the size limit gets 413, a column the model does not take
is refused unless ``allow_extra_columns``. Runs the real server on 127.0.0.1 in a thread and
talks to it over HTTP; the model is a small untrained ensemble saved through the real writers.
Expected predictions come from ``load_predictor`` on the same folder."""

from __future__ import annotations

import json
import math
import threading
from pathlib import Path

import numpy as np
import pytest
import requests
import torch

from uam_pinn.data.schema import STATES
from uam_pinn.models import store
from uam_pinn.models.config import ModelConfig, build_predictor
from uam_pinn.models.loading import load_predictor
from uam_pinn.models.pinn import Normalisation

LIMIT = 4000


@pytest.fixture(scope="module")
def model_dir(tmp_path_factory) -> Path:
    directory = tmp_path_factory.mktemp("model") / "pinn"
    directory.mkdir()
    ones = torch.ones(len(STATES))
    norm = Normalisation(torch.zeros(len(STATES)), ones, ones, ones)
    model = ModelConfig(hidden=(8, 8))
    store.save_shard(directory, 0, build_predictor([0, 1], model, norm, seed=9))
    store.save_config(directory, model, norm, 2, [[0, 1]], 9, "0" * 64, {})
    return directory


def _start(model_dir: Path, **kw):
    from uam_pinn.serving.server import ScoringServer

    server = ScoringServer(load_predictor(model_dir), "127.0.0.1", 0, quiet=True, **kw)
    threading.Thread(target=server.serve_forever, daemon=True).start()
    return server, f"http://127.0.0.1:{server.server_address[1]}"


@pytest.fixture(scope="module")
def served(model_dir):
    server, url = _start(model_dir, max_request_bytes=LIMIT)
    yield url
    server.shutdown()
    server.server_close()


GOOD = np.random.default_rng(3).normal(size=(2, len(STATES)))


def split(rows, columns=STATES) -> dict:
    return {"dataframe_split": {"columns": list(columns), "data": [list(r) for r in rows]}}


def post(url: str, body: str | bytes, ctype: str = "application/json") -> requests.Response:
    return requests.post(f"{url}/invocations", data=body, headers={"Content-Type": ctype},
                         timeout=30)


def test_good_request_matches_the_local_predictor(served, model_dir) -> None:
    resp = post(served, json.dumps(split(GOOD.tolist())))
    assert resp.status_code == 200, resp.text
    rows = resp.json()["predictions"]
    pred = load_predictor(model_dir).predict(GOOD)
    got = np.array([[r[f"{s}_mean"] for s in STATES] for r in rows])
    np.testing.assert_allclose(got, pred.mean, rtol=1e-6)
    records = {"dataframe_records": [dict(zip(STATES, r)) for r in GOOD.tolist()]}
    resp = post(served, json.dumps(records))
    assert resp.status_code == 200 and len(resp.json()["predictions"]) == 2


BAD = {
    "missing_column": (json.dumps(split(GOOD[:, :-1].tolist(), STATES[:-1])), "psi"),
    "nan_value": (json.dumps(split([[math.nan] + GOOD[0, 1:].tolist()])), "nan"),
    "short_row": (json.dumps(split([GOOD[0, :6].tolist()])), "row 0"),
    "string_value": (json.dumps(split([["fast"] + GOOD[0, 1:].tolist()])), "column x"),
    "empty_data": (json.dumps(split([])), "no rows"),
    "malformed_json": ('{"dataframe_split": {"columns": ["x", ', "not valid json"),
    "not_utf8": (b"\xff\xfe{}", "utf-8"),
    "neither_form": (json.dumps({"inputs": GOOD.tolist()}), "dataframe_split"),
    "extra_column": (json.dumps(split(np.hstack([GOOD, GOOD[:, :1]]).tolist(),
                                      STATES + ("altitude",))), "altitude"),
}


@pytest.mark.parametrize("name", list(BAD))
def test_bad_request_is_exactly_400_with_the_reason(served, name) -> None:
    body, needle = BAD[name]
    resp = post(served, body)
    assert resp.status_code == 400, (resp.status_code, resp.text[:500])
    message = resp.json()["message"]
    assert len(message.splitlines()) == 1 and needle in message.lower(), message


def test_wrong_content_type_is_400(served) -> None:
    resp = post(served, json.dumps(split(GOOD.tolist())), ctype="text/plain")
    assert resp.status_code == 400, resp.text
    assert "application/json" in resp.json()["message"]


def test_body_over_the_limit_is_413_and_the_server_goes_on(served) -> None:
    big = json.dumps(split(np.tile(GOOD, (40, 1)).tolist()))
    assert len(big) > LIMIT
    resp = post(served, big)
    assert resp.status_code == 413, (resp.status_code, resp.text[:300])
    assert str(LIMIT) in resp.json()["message"]
    ok = post(served, json.dumps(split(GOOD.tolist())))
    assert ok.status_code == 200


def test_chunked_body_without_content_length_is_411_and_the_server_goes_on(served) -> None:
    """requests sends a generator body chunked (Transfer-Encoding, no Content-Length): the
    server cannot bound it before reading, so it refuses it with 411 and the reason."""
    body = json.dumps(split(GOOD.tolist())).encode()
    resp = requests.post(f"{served}/invocations", data=iter([body[:10], body[10:]]),
                         headers={"Content-Type": "application/json"}, timeout=30)
    assert resp.request.headers.get("Transfer-Encoding") == "chunked"
    assert "Content-Length" not in resp.request.headers
    assert resp.status_code == 411, (resp.status_code, resp.text[:300])
    assert "Content-Length required" in resp.json()["message"]
    assert post(served, body).status_code == 200


def test_extra_column_allowed_by_the_flag_is_dropped(model_dir) -> None:
    server, url = _start(model_dir, allow_extra_columns=True)
    try:
        resp = post(url, BAD["extra_column"][0])
        assert resp.status_code == 200, resp.text
        pred = load_predictor(model_dir).predict(GOOD)
        got = np.array([[r[f"{s}_mean"] for s in STATES] for r in resp.json()["predictions"]])
        np.testing.assert_allclose(got, pred.mean, rtol=1e-6)
    finally:
        server.shutdown()
        server.server_close()


def test_bad_limit_is_refused() -> None:
    from uam_pinn.serving.server import ScoringServer

    with pytest.raises(ValueError, match="max-request-bytes"):
        ScoringServer(None, "127.0.0.1", 0, max_request_bytes=0)
