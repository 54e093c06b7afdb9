"""A fresh clone, as a new user gets it: the README's commands in the order it gives them.

The smoke pipeline's results (dvc.lock and the committed report files) are committed in an
origin repository; a `git clone` of it has no data, no models and no mlflow.db. Its `dvc repro`
recomputes the data and models (byte-identical, so DVC skips evaluate, register and report),
and the `sync_tracking` stage must then leave a run for every stage of dvc.lock and the model
registered with its champion alias, so that `uam-pinn predict --model models:/...@champion`
and `mlflow models serve` work. A second `dvc repro` adds no run and no registry version.

The clone's `dvc repro` is also the suite's second clean run of every stage it recomputes: their
outputs must have the smoke run's md5 (up to named timing values, none under data/ or models/).
The stages it skips ran a second time, to completion, in the SIGKILL test's copy, which ends
compared with the same smoke snapshot (test_reliability.py).
"""

from __future__ import annotations

import os
import re
import signal
import socket
import sqlite3
import subprocess
import sys
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd
import pytest
import requests
import yaml
from compare import (
    STRICT_PREFIXES,
    TIMING_KEYS,
    compare_to_snapshot,
    json_diff,
    lock_problems,
)
from pipeline import GIT, _ok, _run, _runs, take_snapshot, wait_until_up

from uam_pinn.data.schema import STATES
from uam_pinn.serving import registry


def _versions(db: Path) -> list[tuple[str, int]]:
    con = sqlite3.connect(db)
    try:
        return sorted(con.execute("SELECT name, version FROM model_versions"))
    finally:
        con.close()


def _stage_runs(db: Path) -> dict[str, list[dict[str, Any]]]:
    out: dict[str, list[dict[str, Any]]] = {}
    for run in _runs(db):
        if "dvc_stage" in run["tags"]:
            out.setdefault(run["tags"]["dvc_stage"], []).append(run)
    return out


@pytest.fixture(scope="module")
def fresh_clone(smoke: dict[str, Any], tmp_path_factory, subprocess_env) -> dict[str, Any]:
    """Origin = the smoke copy's results committed (``smoke["frozen"]``, made right after the
    smoke repro); then `git clone` + `dvc repro`."""
    _ok(smoke["repro"])
    base = tmp_path_factory.mktemp("fresh-clone")
    clone = base / "clone"
    _ok(_run(GIT + ["clone", "-q", str(smoke["frozen"]), str(clone)], base, smoke["env"]))
    assert not (clone / "mlflow.db").exists() and not (clone / "models").exists()
    assert not (clone / "data" / "raw").exists()
    env = subprocess_env(PYTHONPATH=str(clone / "src"))
    repro = _run(["dvc", "repro"], clone, env, timeout=900)
    return {"root": clone, "env": env, "repro": repro}


def test_fresh_clone_repro_skips_the_evaluation_and_restores_its_runs(
        fresh_clone: dict[str, Any]) -> None:
    out = _ok(fresh_clone["repro"])
    root = fresh_clone["root"]
    # The situation of the issue: DVC found these stages up to date on the fresh clone.
    for stage in ("evaluate", "register"):
        assert f"Stage '{stage}' didn't change, skipping" in out, out[-3000:]
    lock = yaml.safe_load((root / "dvc.lock").read_text())["stages"]
    runs = _stage_runs(root / "mlflow.db")
    for name, entry in lock.items():
        if name == "sync_tracking":
            continue
        deps = {d["path"]: d["md5"] for d in entry.get("deps", []) if "md5" in d}
        mine = [r for r in runs.get(name, []) if r["status"] == "FINISHED"]
        matching = [r for r in mine
                    if {k[len("dep_md5."):]: v for k, v in r["tags"].items()
                        if k.startswith("dep_md5.")} == deps]
        assert matching, f"stage {name}: no finished run with the dvc.lock dep hashes"
    evaluate = runs["evaluate"]
    assert [r["tags"].get("restored") for r in evaluate] == ["true"]
    assert evaluate[0]["params"], "restored evaluate run has no params"
    assert [r["tags"].get("restored") for r in runs["register"]] == ["true"]


def test_fresh_clone_recomputes_the_smoke_runs_bytes(fresh_clone: dict[str, Any],
                                                      smoke: dict[str, Any]) -> None:
    """Every output in the clone's dvc.lock has the md5 the smoke run recorded, except files
    holding timing values, which must be equal once those are removed; under data/ and models/
    no exception at all (simulated and processed data, the scaler, network weights in
    safetensors, GMR arrays, the forecaster). Metrics JSONs are equal except TIMING_KEYS, and
    dvc.lock has the same stages, commands, params and hashes apart from those files.

    No numeric tolerance: torch threads are pinned (train.threads = 1 in the smoke params),
    every seed derives from base.seed and no nondeterministic kernel is involved on CPU.
    (This comparison, between two clean pipelines before, found that
    ``models/baselines/gmr/config.json`` stored the GMR's fit time, and that safetensors wrote
    its metadata keys in a random order; both fixed.)"""
    out = _ok(fresh_clone["repro"])
    root, snap = fresh_clone["root"], smoke["snapshot"]
    recomputed = set(re.findall(r"Running stage '([^']+)'", out)) - {"sync_tracking"}
    # the clone has no data or models: every stage that writes them ran again
    assert {"simulate", "preprocess", "train_pinn", "train_gmr"} <= recomputed, sorted(recomputed)
    assert snap["md5"] and all(h is not None for h in snap["md5"].values()), "snapshot incomplete"
    problems, timing_only = compare_to_snapshot(snap, root, STRICT_PREFIXES)
    mine = take_snapshot(root, smoke["dvc_yaml"])["metrics"]
    assert set(mine) == set(snap["metrics"])
    differing_keys: set[str] = set()
    for rel, ref in snap["metrics"].items():
        diff = json_diff(ref, mine[rel])
        differing_keys |= {k.rsplit(".", 1)[-1] for k in diff}
        bad = [k for k in diff
               if not any(part.split("[")[0] in TIMING_KEYS for part in k.split("."))]
        if bad:
            problems.append(f"{rel}: non-timing metrics differ: {bad}")
    # The exclusion list names what really moves: the recomputed stages' wall times do.
    assert "wall_time_s" in differing_keys, differing_keys
    problems += lock_problems(snap["lock_text"], root, set(timing_only))
    print("recomputed:", sorted(recomputed), "equal up to timing values only:",
          sorted(timing_only), "metrics keys that differ:", sorted(differing_keys))
    assert not problems, "the fresh clone's recomputed outputs differ:\n" + "\n".join(problems)


def test_fresh_clone_champion_predicts_and_serves(fresh_clone: dict[str, Any],
                                                   tmp_path: Path) -> None:
    _ok(fresh_clone["repro"])
    root, env = fresh_clone["root"], fresh_clone["env"]
    db = root / "mlflow.db"
    states = pd.read_parquet(root / "data" / "processed" / "test.parquet",
                             columns=list(STATES)).iloc[:5]
    states.to_parquet(tmp_path / "states.parquet")
    cli = str(Path(sys.executable).parent / "uam-pinn")
    res = _run([cli, "predict", "--model", "models:/uam-pinn-ensemble@champion", "--input",
                str(tmp_path / "states.parquet"), "--output", str(tmp_path / "pred.parquet")],
               root, env)
    _ok(res)
    pred = pd.read_parquet(tmp_path / "pred.parquet")
    assert len(pred) == 5 and "x_mean" in pred.columns
    assert np.isfinite(pred.to_numpy(dtype=float)).all()

    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        port = s.getsockname()[1]
    mlflow_bin = str(Path(sys.executable).parent / "mlflow")
    server = subprocess.Popen(
        [mlflow_bin, "models", "serve", "-m", "models:/uam-pinn-ensemble@champion",
         "--env-manager", "local", "-h", "127.0.0.1", "-p", str(port)],
        cwd=root, env={**env, "MLFLOW_TRACKING_URI": f"sqlite:///{db}"},
        stdout=subprocess.DEVNULL, stderr=subprocess.STDOUT, start_new_session=True)
    base = f"http://127.0.0.1:{port}"
    try:
        wait_until_up(f"{base}/ping", server)
        resp = requests.post(f"{base}/invocations", timeout=60, json={"dataframe_split": {
            "columns": list(STATES), "data": states.to_numpy().tolist()}})
        assert resp.status_code == 200, resp.text
        served = pd.DataFrame(resp.json()["predictions"])
        assert np.allclose(served["x_mean"], pred["x_mean"], rtol=0, atol=1e-9)
    finally:
        os.killpg(server.pid, signal.SIGTERM)
        server.wait(timeout=30)


def test_second_repro_adds_no_runs_and_no_versions(fresh_clone: dict[str, Any]) -> None:
    _ok(fresh_clone["repro"])
    root, env = fresh_clone["root"], fresh_clone["env"]
    db = root / "mlflow.db"
    runs_before, versions_before = len(_runs(db)), _versions(db)
    assert versions_before == [(registry.REGISTERED_NAME, 1), (registry.FORECASTER.name, 1)]
    again = _ok(_run(["dvc", "repro"], root, env))
    assert "Running stage 'sync_tracking'" in again  # it always runs ...
    assert again.count("Running stage") == 1, again  # ... and nothing else does
    assert len(_runs(db)) == runs_before
    assert _versions(db) == versions_before


def test_a_remote_tracking_server_gets_every_run_and_the_model(
        fresh_clone: dict[str, Any], tmp_path: Path) -> None:
    """MLFLOW_TRACKING_URI at a real, empty `mlflow server`: every stage of the clone is up to
    date, so only sync_tracking runs, and the server then holds a run per stage of dvc.lock and
    the champion; a second repro adds nothing there either."""
    _ok(fresh_clone["repro"])
    root, env = fresh_clone["root"], fresh_clone["env"]
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        port = s.getsockname()[1]
    mlflow_bin = str(Path(sys.executable).parent / "mlflow")
    server = subprocess.Popen(
        [mlflow_bin, "server", "--backend-store-uri", f"sqlite:///{tmp_path / 'remote.db'}",
         "--artifacts-destination", str(tmp_path / "artifacts"), "--host", "127.0.0.1",
         "--port", str(port), "--workers", "1"],
        cwd=tmp_path, env=env, stdout=subprocess.DEVNULL, stderr=subprocess.STDOUT,
        start_new_session=True)
    base = f"http://127.0.0.1:{port}"
    remote_env = {**env, "MLFLOW_TRACKING_URI": base}
    try:
        wait_until_up(f"{base}/health", server)
        out = _ok(_run(["dvc", "repro"], root, remote_env))
        assert out.count("Running stage") == 1 and "Running stage 'sync_tracking'" in out, out

        from mlflow.tracking import MlflowClient

        client = MlflowClient(base)
        exp = client.get_experiment_by_name("uam-pinn")
        lock = yaml.safe_load((root / "dvc.lock").read_text())["stages"]

        def stage_runs() -> dict[str, list]:
            found: dict[str, list] = {}
            for run in client.search_runs([exp.experiment_id], max_results=1000):
                if "dvc_stage" in run.data.tags:
                    found.setdefault(run.data.tags["dvc_stage"], []).append(run)
            return found

        runs = stage_runs()
        assert set(runs) == set(lock) - {"sync_tracking"}, sorted(runs)
        assert all(r.data.tags.get("restored") == "true" for rs in runs.values() for r in rs)
        assert runs["evaluate"][0].data.metrics, "restored evaluate run has no metrics"
        champ = client.get_model_version_by_alias(registry.REGISTERED_NAME, registry.CHAMPION)
        assert champ.tags[registry.DIGEST_TAG] == registry.model_digest(root / "models" / "pinn")
        # The forecaster is registered too; the smoke params score no 5 s horizon (5 s
        # segments), so it has no finite deciding score and no champion, and sync_tracking
        # does not ask again (a second repro adds no register run: checked below).
        (fc,) = client.search_model_versions(f"name = '{registry.FORECASTER.name}'")
        assert fc.tags[registry.DIGEST_TAG] == registry.model_digest(
            root / "models" / "forecaster")
        assert fc.tags[registry.FORECASTER.metric] == "nan"
        n_runs = sum(len(v) for v in runs.values())

        _ok(_run(["dvc", "repro"], root, remote_env))
        assert sum(len(v) for v in stage_runs().values()) == n_runs
        for name in (registry.REGISTERED_NAME, registry.FORECASTER.name):
            versions = client.search_model_versions(f"name = '{name}'")
            assert [v.version for v in versions] == ["1"], name
    finally:
        os.killpg(server.pid, signal.SIGTERM)
        server.wait(timeout=30)
