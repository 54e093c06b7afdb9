"""``uam-pinn serve`` with a forecaster folder (``uam_pinn.serving.server``): the answer is the
forecaster's own forecast, row for row as the pyfunc model answers; every bad request gets
exactly HTTP 400 with the reason; a plan model takes its flight plans in the request. The real
server runs on 127.0.0.1 (in a thread, and once as the real CLI); the models are small
untrained direct and multi-step forecasters saved through the real writers. Expected numbers
come from ``forecast`` on the same model object."""

from __future__ import annotations

import json
import math
import socket
import subprocess
import sys
import threading
from pathlib import Path

import numpy as np
import pandas as pd
import pytest
import requests
from pipeline import wait_until_up
from test_direct_forecaster import random_direct
from test_forecaster import random_forecaster, turning_history
from test_forecaster_plan import plan_of

from uam_pinn.data.schema import PLAN, STATES
from uam_pinn.serving import forecasts
from uam_pinn.serving.api import load_served

HZ = [1.0, 5.0]


@pytest.fixture(scope="module")
def direct_dir(tmp_path_factory) -> Path:
    from uam_pinn.models.direct import save_direct

    return save_direct(tmp_path_factory.mktemp("direct") / "m", random_direct())


def _start(model_dir: Path, **kw):
    from uam_pinn.serving.server import ScoringServer

    kind, model = load_served(model_dir)
    assert kind == "forecaster"
    server = ScoringServer(model, "127.0.0.1", 0, quiet=True, **kw)
    threading.Thread(target=server.serve_forever, daemon=True).start()
    return server, f"http://127.0.0.1:{server.server_address[1]}", model


@pytest.fixture(scope="module")
def served(direct_dir):
    server, url, model = _start(direct_dir)
    yield url, model
    server.shutdown()
    server.server_close()


def split(frame: pd.DataFrame) -> dict:
    return {"dataframe_split": {"columns": list(frame.columns),
                                "data": frame.astype(object).values.tolist()}}


def post(url: str, body: dict | str, params: dict | None = None) -> requests.Response:
    if isinstance(body, dict) and params is not None:
        body = {**body, "params": params}
    data = body if isinstance(body, str) else json.dumps(body)
    return requests.post(f"{url}/invocations", data=data,
                         headers={"Content-Type": "application/json"}, timeout=30)


HIST = turning_history(2, seconds=2.0, seed=4)


def _check_rows(rows: list[dict], want, ids: list) -> None:
    assert [r["history"] for r in rows] == [k for k in ids for _ in HZ]
    assert [r["horizon_s"] for r in rows] == HZ * len(ids)
    for j, s in enumerate(STATES):
        got = np.array([r[f"{s}_mean"] for r in rows]).reshape(len(ids), len(HZ))
        np.testing.assert_allclose(got, want.mean[..., j], rtol=1e-12, atol=1e-9)
        sig = np.array([r[f"{s}_sigma_combined"] for r in rows]).reshape(len(ids), len(HZ))
        np.testing.assert_allclose(sig, np.sqrt(want.total_var[..., j]), rtol=1e-12)
        epi = np.array([r[f"{s}_sigma_epistemic"] for r in rows]).reshape(len(ids), len(HZ))
        np.testing.assert_allclose(epi, np.sqrt(want.epistemic_var[..., j]), rtol=1e-12)


def test_one_history_is_the_forecasters_forecast(served) -> None:
    url, model = served
    resp = post(url, split(pd.DataFrame(HIST[0], columns=list(STATES))),
                {"horizons_s": HZ, "seed": 3})
    assert resp.status_code == 200, resp.text
    rows = resp.json()["predictions"]
    assert list(rows[0]) == list(forecasts.ANSWER_COLUMNS)
    _check_rows(rows, model.forecast(HIST[:1], HZ, seed=3), [0])


def test_named_histories_in_records_form_answer_each_in_order(served) -> None:
    url, model = served
    frame = pd.concat([pd.DataFrame(h, columns=list(STATES)).assign(history=name)
                       for name, h in zip(["N2", "N1"], HIST)])
    records = {"dataframe_records": frame.to_dict(orient="records")}
    resp = post(url, records, {"horizons_s": HZ})
    assert resp.status_code == 200, resp.text
    _check_rows(resp.json()["predictions"], model.forecast(HIST, HZ), ["N2", "N1"])


def test_the_answer_equals_the_pyfunc_models_answer(served, direct_dir) -> None:
    from types import SimpleNamespace

    from uam_pinn.serving.pyfunc_forecaster import ForecasterModel

    url, _ = served
    pyfunc = ForecasterModel()
    pyfunc.load_context(SimpleNamespace(artifacts={"model_dir": str(direct_dir)}))
    table = pd.DataFrame(HIST[1], columns=list(STATES))
    want = pyfunc.predict(None, table, {"horizons_s": HZ}).to_dict(orient="records")
    resp = post(url, split(table), {"horizons_s": HZ})
    assert resp.status_code == 200, resp.text
    assert resp.json()["predictions"] == json.loads(json.dumps(want))


def _with_t(step: float) -> pd.DataFrame:
    frame = pd.DataFrame(HIST[0], columns=list(STATES))
    return frame.assign(t=np.arange(len(frame)) * step)


SHORT = pd.DataFrame(HIST[0, -50:], columns=list(STATES))
UNEVEN = pd.concat([pd.DataFrame(HIST[0], columns=list(STATES)).assign(history="a"),
                    pd.DataFrame(HIST[1, 1:], columns=list(STATES)).assign(history="b")])
ONE = pd.DataFrame(HIST[0], columns=list(STATES))
NAN = ONE.copy()
NAN.iloc[5, 0] = math.nan

BAD = {
    "untrained_horizon": (split(ONE), {"horizons_s": [3.0]}, "predicts only 0.5, 1, 2, 5 s"),
    "default_horizons_reach_10_s": (split(ONE), None, "predicts only"),
    "negative_horizon": (split(ONE), {"horizons_s": [-1]}, "horizons"),
    "text_seed": (split(ONE), {"horizons_s": HZ, "seed": "x"}, "seed"),
    "unknown_param": (split(ONE), {"horizons_s": HZ, "members": 3}, "'members': unknown"),
    "params_not_object": (split(ONE), [1, 5], "params must be a json object"),
    "too_short": (split(SHORT), {"horizons_s": HZ}, "needs at least"),
    "uneven_histories": (split(UNEVEN), {"horizons_s": HZ}, "different lengths"),
    "t_off_the_step": (split(_with_t(0.01)), {"horizons_s": HZ}, "column t"),
    "nan_value": (split(NAN), {"horizons_s": HZ}, "nan"),
    "missing_column": (split(ONE.drop(columns="psi")), {"horizons_s": HZ}, "psi"),
    "extra_column": (split(ONE.assign(altitude=1.0)), {"horizons_s": HZ},
                     "allow-extra-columns"),
}


@pytest.mark.parametrize("name", list(BAD))
def test_bad_request_is_exactly_400_with_the_reason(served, name) -> None:
    body, params, needle = BAD[name]
    resp = post(served[0], {**body, "params": params} if params is not None else body)
    assert resp.status_code == 400, (resp.status_code, resp.text[:500])
    message = resp.json()["message"]
    assert len(message.splitlines()) == 1 and needle in message.lower(), message
    assert post(served[0], split(ONE), {"horizons_s": HZ}).status_code == 200  # and goes on


def test_t_on_the_step_is_accepted(served) -> None:
    resp = post(served[0], split(_with_t(0.005)), {"horizons_s": HZ})
    assert resp.status_code == 200, resp.text


def test_extra_column_allowed_by_the_flag_is_dropped(direct_dir) -> None:
    server, url, model = _start(direct_dir, allow_extra_columns=True)
    try:
        resp = post(url, split(ONE.assign(altitude=1.0)), {"horizons_s": HZ})
        assert resp.status_code == 200, resp.text
        _check_rows(resp.json()["predictions"], model.forecast(HIST[:1], HZ), [0])
    finally:
        server.shutdown()
        server.server_close()


def test_the_cli_serves_a_multi_step_forecaster_folder(tmp_path) -> None:
    """The real ``uam-pinn serve`` on a multi-step forecaster folder: it says what it serves
    and answers like the forecaster."""
    from uam_pinn.models.forecaster import save_forecaster

    model = random_forecaster()
    folder = tmp_path / "forecaster"
    save_forecaster(folder, model)
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        port = s.getsockname()[1]
    proc = subprocess.Popen([sys.executable, "-m", "uam_pinn.serving.cli", "serve", "--model",
                             str(folder), "--port", str(port)],
                            stderr=subprocess.PIPE, text=True)
    try:
        url = f"http://127.0.0.1:{port}"
        wait_until_up(f"{url}/ping", proc, 60)
        hist = turning_history(1, seconds=2.0, seed=9)
        resp = post(url, split(pd.DataFrame(hist[0], columns=list(STATES))), {"horizons_s": HZ})
        assert resp.status_code == 200, resp.text
        _check_rows(resp.json()["predictions"], model.forecast(hist, HZ), [0])
    finally:
        proc.terminate()
        _, err = proc.communicate(timeout=30)
    assert f"serving {folder} (forecaster)" in err, err


def test_load_served_tells_the_kinds_apart(tmp_path, direct_dir) -> None:
    from uam_pinn.models.forecaster import Forecaster, save_forecaster

    save_forecaster(tmp_path / "f", random_forecaster())
    kind, model = load_served(tmp_path / "f")
    assert kind == "forecaster" and isinstance(model, Forecaster)
    assert load_served(direct_dir)[0] == "forecaster"
    with pytest.raises(ValueError, match="config"):
        load_served(tmp_path)  # a folder with no model in it: the ensemble loader's error


@pytest.fixture(scope="module")
def served_plan(tmp_path_factory):
    """``uam-pinn serve``'s server on an untrained direct plan model."""
    from uam_pinn.models.direct import save_direct

    folder = save_direct(tmp_path_factory.mktemp("direct_plan") / "m", random_direct(plan=True))
    server, url, model = _start(folder)
    yield url, model
    server.shutdown()
    server.server_close()


def _plan_split(plans: np.ndarray, names: list | None = None) -> dict:
    frames = [pd.DataFrame(p, columns=list(PLAN)) for p in plans]
    if names is not None:
        frames = [f.assign(history=n) for f, n in zip(frames, names)]
    return split(pd.concat(frames))


PLANS = plan_of(HIST, 8.0, seed=2)


def test_a_plan_model_answers_with_the_plans_of_named_histories(served_plan) -> None:
    url, model = served_plan
    frame = pd.concat([pd.DataFrame(h, columns=list(STATES)).assign(history=name)
                       for name, h in zip(["b", "a"], HIST)])
    body = {**split(frame), "plan": _plan_split(PLANS, ["b", "a"])}
    resp = post(url, body, {"horizons_s": HZ})
    assert resp.status_code == 200, resp.text
    _check_rows(resp.json()["predictions"], model.forecast(HIST, HZ, flight_plan=PLANS),
                ["b", "a"])
    # the plans are matched to the histories by name, not by order
    swapped = {**split(frame), "plan": _plan_split(PLANS[::-1], ["a", "b"])}
    assert post(url, swapped, {"horizons_s": HZ}).json() == resp.json()


PLAN_BAD = {
    "no_plan": (None, "trained with the flight plan"),
    "plan_not_a_table": ([1, 2], "plan must be a json object"),
    "plan_missing_column": (split(pd.DataFrame(PLANS[0], columns=list(PLAN)).drop(
        columns="ref_psi")), "missing ref_psi"),
    "plan_of_another_history": (_plan_split(PLANS[:1], ["zz"]), "no rows for history 0"),
}


@pytest.mark.parametrize("name", list(PLAN_BAD))
def test_bad_plan_is_exactly_400_with_the_reason(served_plan, name) -> None:
    plan, needle = PLAN_BAD[name]
    body = split(ONE) if plan is None else {**split(ONE), "plan": plan}
    resp = post(served_plan[0], body, {"horizons_s": HZ})
    assert resp.status_code == 400, (resp.status_code, resp.text[:500])
    message = resp.json()["message"]
    assert len(message.splitlines()) == 1 and needle in message.lower(), message


def test_a_plan_to_a_model_without_plan_input_is_400(served) -> None:
    resp = post(served[0], {**split(ONE), "plan": _plan_split(PLANS[:1])}, {"horizons_s": HZ})
    assert resp.status_code == 400 and "without the flight plan" in resp.json()["message"]
