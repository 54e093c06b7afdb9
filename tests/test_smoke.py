"""End-to-end smoke test of the REAL dvc.yaml: ``dvc repro`` and ``dvc exp run`` on tiny params
in a temporary git copy of the repository, with MLflow logging to the copy's own mlflow.db.

Every stage of dvc.yaml is covered as stages are added: outputs and lineage are read from
dvc.yaml and dvc.lock, not listed here.
"""

from __future__ import annotations

import copy
import json
import re
import shutil
import sqlite3
import subprocess
from pathlib import Path
from typing import Any

import numpy as np
import pytest
import yaml

pytestmark = [pytest.mark.slow, pytest.mark.timeout(580)]

#: Runs the train_baselines stage logs, one per trained model.
BASELINE_RUNS = ("gmr", "standard_nn", "physics_free")
#: The paper's figures the pipeline must produce (file name prefixes in reports/figures).
PAPER_FIGURES = ("fig02", "fig03", "fig04", "fig05", "fig06", "fig07", "fig08", "fig09", "fig10")

#: Tiny values for the smoke run. Only keys that exist in the repo's params.yaml are
#: overridden, so a renamed key cannot make the copy's params invalid by itself.
SMOKE_OVERRIDES: dict[str, dict[str, Any]] = {
    "ensemble": {"members": 2, "shards": 2, "workers": 1},
    "train": {"epochs": 2, "batch_size": 64, "stride": 50, "n_segments": 4, "threads": 1},
    "model": {"hidden": [16, 16]},
    "preprocess": {"chunk_segments": 4},
    "baselines": {"gmr": {"n_components": 2, "covariance_type": "full", "max_samples": 200,
                          "max_iter": 100, "reg_covar": 1e-6}},
    "evaluate": {"stride": 20, "rollout_horizons_s": [0.05, 0.5, 2.0]},
}


def _override_existing(params: dict[str, Any], overrides: dict[str, Any]) -> dict[str, Any]:
    out = copy.deepcopy(params)
    for section, values in overrides.items():
        if isinstance(out.get(section), dict):
            for k, v in values.items():
                if k in out[section]:
                    out[section][k] = v
    return out


def _run(cmd: list[str], cwd: Path, env: dict[str, str], timeout: int = 400
         ) -> subprocess.CompletedProcess[str]:
    res = subprocess.run(cmd, cwd=cwd, env=env, capture_output=True, text=True, timeout=timeout)
    return res


def _ok(res: subprocess.CompletedProcess[str]) -> str:
    assert res.returncode == 0, (
        f"{' '.join(res.args)} -> {res.returncode}\n--- stdout\n{res.stdout[-6000:]}\n"
        f"--- stderr\n{res.stderr[-6000:]}")
    return res.stdout


def _entries(items: list[Any]) -> list[str]:
    return [next(iter(e)) if isinstance(e, dict) else e for e in items or []]


def _runs(db: Path) -> list[dict[str, Any]]:
    """Every MLflow run in the DB with its status, tags and params (read with sqlite3, so
    the check doesn't depend on the MLflow client)."""
    con = sqlite3.connect(db)
    try:
        runs = []
        for run_uuid, name, status in con.execute("SELECT run_uuid, name, status FROM runs"):
            tags = dict(con.execute("SELECT key, value FROM tags WHERE run_uuid=?", (run_uuid,)))
            params = dict(con.execute("SELECT key, value FROM params WHERE run_uuid=?",
                                      (run_uuid,)))
            runs.append({"id": run_uuid, "name": name, "status": status, "tags": tags,
                         "params": params})
        return runs
    finally:
        con.close()


@pytest.fixture(scope="module")
def smoke(tmp_path_factory, repo_root: Path, tiny_params, subprocess_env) -> dict[str, Any]:
    """A git copy of the repo (tracked + untracked-not-ignored files) with tiny params, after
    one ``dvc repro``."""
    root = tmp_path_factory.mktemp("smoke") / "repo"
    root.mkdir()
    listed = subprocess.run(["git", "ls-files", "-z", "--cached", "--others",
                             "--exclude-standard"], cwd=repo_root, capture_output=True,
                            check=True).stdout.decode().split("\0")
    for rel in filter(None, listed):
        src = repo_root / rel
        if src.is_file():  # deleted-but-tracked files are skipped
            dst = root / rel
            dst.parent.mkdir(parents=True, exist_ok=True)
            shutil.copy2(src, dst)
    assert (root / "dvc.yaml").is_file() and (root / ".dvc" / "config").is_file()
    (root / "mlflow.db").unlink(missing_ok=True)
    (root / "dvc.lock").unlink(missing_ok=True)  # a fresh pipeline: every stage must run

    repo_params = yaml.safe_load((repo_root / "params.yaml").read_text()) or {}
    tiny = tiny_params()
    params = _override_existing(repo_params, SMOKE_OVERRIDES)
    params["base"] = {**params.get("base", {}), **tiny["base"]}
    params["simulate"] = {**params.get("simulate", {}), **tiny["simulate"]}
    (root / "params.yaml").write_text(yaml.safe_dump(params, sort_keys=False))

    # The copy's own src first, so the stages run the code that DVC hashes (the venv's
    # editable install points at the original checkout).
    env = subprocess_env(PYTHONPATH=str(root / "src"))
    git = ["git", "-c", "commit.gpgsign=false", "-c", "init.defaultBranch=main"]
    _ok(_run(git + ["init", "-q"], root, env))
    _ok(_run(git + ["add", "-A"], root, env))
    _ok(_run(git + ["commit", "-q", "-m", "smoke copy"], root, env))
    head = _ok(_run(["git", "rev-parse", "HEAD"], root, env)).strip()
    repro = _run(["dvc", "repro"], root, env)
    return {"root": root, "env": env, "repro": repro, "head": head,
            "dvc_yaml": yaml.safe_load((root / "dvc.yaml").read_text())}


def test_repro_succeeds_and_writes_every_declared_output(smoke: dict[str, Any]) -> None:
    _ok(smoke["repro"])
    root = smoke["root"]
    stages = smoke["dvc_yaml"]["stages"]
    assert stages
    for name, stage in stages.items():
        for rel in _entries(stage.get("outs")) + _entries(stage.get("metrics")) + _entries(
                stage.get("plots")):
            p = root / rel
            assert p.exists(), f"stage {name}: {rel} missing"
            if p.is_dir():
                files = [f for f in p.rglob("*") if f.is_file()]
                assert files and all(f.stat().st_size > 0 for f in files), f"{name}: {rel}"
            else:
                assert p.stat().st_size > 0, f"stage {name}: {rel} empty"
        for rel in _entries(stage.get("metrics")):
            if rel.endswith(".json"):
                json.loads((root / rel).read_text())
    assert (root / "dvc.lock").is_file()
    lock = yaml.safe_load((root / "dvc.lock").read_text())
    assert set(lock["stages"]) == set(stages)


def test_report_lists_every_paper_figure_and_table_and_they_exist(smoke: dict[str, Any]) -> None:
    """REPORT.md embeds every figure of reports/figures (the paper's Figs. 2-10 among them) and
    every image or table it links to exists."""
    _ok(smoke["repro"])
    reports = smoke["root"] / "reports"
    text = (reports / "REPORT.md").read_text()
    for fig in PAPER_FIGURES:
        matches = list((reports / "figures").glob(f"{fig}*.png"))
        assert matches, f"{fig} missing from reports/figures"
        assert any(f"figures/{m.name}" in text for m in matches), f"{fig} not in REPORT.md"
    for link in re.findall(r"\]\(([^)]+)\)", text):
        if not link.startswith("http"):
            assert (reports / link).exists(), f"REPORT.md links to missing {link}"
    for title in ("Table 1", "Table 2", "Table 3", "claim"):
        assert title.lower() in text.lower(), title
    evaluate = json.loads((reports / "metrics" / "evaluate.json").read_text())
    assert set(evaluate["test"]["models"]) == set(BASELINE_RUNS) | {
        "pinn", "persistence", "constant_velocity"}
    for name, m in evaluate["test"]["models"].items():
        assert np.isfinite(m["point"]["mse_n"]), name


def test_second_repro_is_a_no_op_and_status_clean(smoke: dict[str, Any]) -> None:
    _ok(smoke["repro"])
    root, env = smoke["root"], smoke["env"]
    again = _ok(_run(["dvc", "repro"], root, env))
    assert "Running stage" not in again, again
    assert "up to date" in again.lower(), again
    status = _ok(_run(["dvc", "status", "--json"], root, env))
    assert json.loads(status) == {}, status


def test_mlflow_run_per_stage_with_dep_md5_from_dvc_lock(smoke: dict[str, Any]) -> None:
    _ok(smoke["repro"])
    root = smoke["root"]
    db = root / "mlflow.db"
    assert db.is_file(), "the stages did not log to the copy's own mlflow.db (DVC_ROOT)"
    runs = [r for r in _runs(db) if "dvc_exp_name" not in r["tags"]]  # `dvc repro` runs
    lock = yaml.safe_load((root / "dvc.lock").read_text())["stages"]
    for name in smoke["dvc_yaml"]["stages"]:
        mine = [r for r in runs if r["tags"].get("dvc_stage") == name]
        # One run per stage; train_baselines logs one per trained model (train_baselines/<model>).
        expected = {f"train_baselines/{m}" for m in BASELINE_RUNS} if name == "train_baselines" \
            else {name}
        assert sorted(r["name"] for r in mine) == sorted(expected), f"stage {name}: {mine}"
        deps = {d["path"]: d["md5"] for d in lock[name].get("deps", [])}
        assert deps, name
        for run in mine:
            assert run["status"] == "FINISHED"
            assert run["tags"].get("git_commit") == smoke["head"]
            tags = {k[len("dep_md5."):]: v for k, v in run["tags"].items()
                    if k.startswith("dep_md5.")}
            assert tags == deps, f"stage {name}: dep_md5 tags != dvc.lock"
            assert run["params"], f"stage {name} logged no params"
    # One pipeline execution: every stage run shares a pipeline_id and sits under one parent.
    stage_runs = [r for r in runs if "dvc_stage" in r["tags"]]
    assert len({r["tags"]["pipeline_id"] for r in stage_runs}) == 1
    parents = {r["tags"]["mlflow.parentRunId"] for r in stage_runs}
    assert len(parents) == 1
    parent = next(r for r in _runs(db) if r["id"] in parents)
    assert parent["tags"]["pipeline_parent"] == "true" and parent["name"].startswith("pipeline")
    assert parent["tags"]["pipeline_id"] == stage_runs[0]["tags"]["pipeline_id"]


def test_exp_run_is_tagged_with_the_experiment_name(smoke: dict[str, Any]) -> None:
    _ok(smoke["repro"])
    root, env = smoke["root"], smoke["env"]
    before = {r["id"] for r in _runs(root / "mlflow.db")}
    out = _ok(_run(["dvc", "exp", "run", "-S", "simulate.n_segments=4"], root, env))
    names = _ok(_run(["dvc", "exp", "list", "--name-only"], root, env)).split()
    assert len(names) == 1, names
    exp = names[0]
    ran = set(re.findall(r"Running stage '([^']+)'", out))
    assert "simulate" in ran, out
    new = [r for r in _runs(root / "mlflow.db") if r["id"] not in before]
    for stage in ran:
        mine = [r for r in new if r["tags"].get("dvc_stage") == stage]
        assert len(mine) == (len(BASELINE_RUNS) if stage == "train_baselines" else 1), \
            f"{stage}: {len(mine)} new runs"
        for run in mine:
            assert run["status"] == "FINISHED"
            assert run["tags"].get("dvc_exp_name") == exp, run["tags"]
    # The experiment is its own pipeline: a new pipeline_id and a parent named after it.
    old_ids = {r["tags"].get("pipeline_id") for r in _runs(root / "mlflow.db") if r["id"] in before}
    exp_runs = [r for r in new if "dvc_stage" in r["tags"]]
    assert len({r["tags"]["pipeline_id"] for r in exp_runs}) == 1
    assert exp_runs[0]["tags"]["pipeline_id"] not in old_ids
    parent = next(r for r in new if r["id"] == exp_runs[0]["tags"]["mlflow.parentRunId"])
    assert exp in parent["name"]
    sim = next(r for r in new if r["tags"].get("dvc_stage") == "simulate")
    assert sim["params"]["simulate.n_segments"] == "4"
    metrics = json.loads((root / "reports" / "metrics" / "simulate.json").read_text())
    assert metrics["n_segments"] == 4


def test_table1_queue_runs_in_parallel_and_collects(smoke: dict[str, Any]) -> None:
    """The documented Table 1 command queues its configurations as DVC experiments, runs them
    with 2 queue workers into the one SQLite MLflow DB (each run tagged with its experiment
    name), and writes table1.{md,csv,json} and Fig. 8a/8b from the experiments' results."""
    _ok(smoke["repro"])
    root, env = smoke["root"], smoke["env"]
    before = {r["id"] for r in _runs(root / "mlflow.db")}
    scale = json.dumps({"train.epochs": 2, "ensemble.members": 2, "train.n_segments": 4,
                        "model.hidden": [16, 16]})
    res = _run(["python", "-m", "uam_pinn.table1", "run", "--jobs", "2", "--scale", scale],
               root, env, timeout=560)
    _ok(res)
    table = json.loads((root / "reports" / "tables" / "table1.json").read_text())
    from uam_pinn.table1 import CONFIGS

    rows = {r["name"]: r for r in table["rows"]}
    assert set(rows) == set(CONFIGS)
    for name, row in rows.items():
        assert row["lr"] == pytest.approx(CONFIGS[name]["train.lr"])
        assert np.isfinite(row["ITL"]) and np.isfinite(row["FTL"]), row
        assert row["test_mse_n"] is not None and row["physics_free_test_mse_n"] is not None
    # lr 1e-5 barely moves the loss in 2 epochs; lr 0.005 moves it further
    assert abs(rows["t1-initial"]["ITL"] - rows["t1-initial"]["FTL"]) < abs(
        rows["t1-small-data"]["ITL"] - rows["t1-small-data"]["FTL"])
    for fig in ("fig08a_initial.png", "fig08b_optimised.png"):
        assert (root / "reports" / "figures" / fig).stat().st_size > 0
    assert "t1-optimal" in (root / "reports" / "tables" / "table1.md").read_text()
    new = [r for r in _runs(root / "mlflow.db") if r["id"] not in before]
    tagged = {r["tags"].get("dvc_exp_name") for r in new}
    assert set(CONFIGS) <= tagged, tagged
    assert all(r["status"] == "FINISHED" for r in new), [(r["name"], r["status"]) for r in new]
    assert "database is locked" not in res.stdout + res.stderr


def test_mlflow_server_over_the_smoke_db_shows_runs_and_serves_the_model(
        smoke: dict[str, Any]) -> None:
    """A real `mlflow server` on 127.0.0.1 over the smoke DB: via its REST API every stage run
    exists with metrics, tags and (for the figure-writing stages) figure artifacts; the
    registered model's latest version loads in a fresh process through the server and predicts
    what the model folder predicts."""
    import os
    import signal
    import socket
    import sys
    import time

    import requests

    _ok(smoke["repro"])
    root, env = smoke["root"], smoke["env"]
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        port = s.getsockname()[1]
    mlflow_bin = str(Path(sys.executable).parent / "mlflow")
    server = subprocess.Popen(
        [mlflow_bin, "server", "--backend-store-uri", f"sqlite:///{root / 'mlflow.db'}",
         "--host", "127.0.0.1", "--port", str(port), "--workers", "1"],
        cwd=root, env=env, stdout=subprocess.DEVNULL, stderr=subprocess.STDOUT,
        start_new_session=True)
    base = f"http://127.0.0.1:{port}"
    try:
        for _ in range(120):
            try:
                if requests.get(f"{base}/health", timeout=2).status_code == 200:
                    break
            except requests.ConnectionError:
                pass
            time.sleep(0.5)
        else:
            pytest.fail("mlflow server did not start")
        api = f"{base}/api/2.0/mlflow"
        exp = requests.get(f"{api}/experiments/get-by-name",
                           params={"experiment_name": "uam-pinn"}).json()["experiment"]
        runs = requests.post(f"{api}/runs/search", json={
            "experiment_ids": [exp["experiment_id"]], "max_results": 1000}).json()["runs"]
        by_stage: dict[str, list] = {}
        for run in runs:
            tags = {t["key"]: t["value"] for t in run["data"].get("tags", [])}
            if "dvc_stage" in tags and "dvc_exp_name" not in tags:
                by_stage.setdefault(tags["dvc_stage"], []).append((run, tags))
        assert set(by_stage) == set(smoke["dvc_yaml"]["stages"]), sorted(by_stage)
        for stage, entries in by_stage.items():
            for run, tags in entries:
                assert run["info"]["status"] == "FINISHED"
                assert run["data"].get("metrics"), f"{stage}: no metrics via REST"
                assert "git_commit" in tags and "pipeline_id" in tags
        for stage in ("simulate", "train_pinn", "evaluate"):
            run_id = by_stage[stage][0][0]["info"]["run_id"]
            listed = requests.get(f"{api}/artifacts/list", params={"run_id": run_id}).json()
            paths = [f["path"] for f in listed.get("files", [])]
            if stage == "evaluate":
                figs = requests.get(f"{api}/artifacts/list", params={
                    "run_id": run_id, "path": "figures"}).json().get("files", [])
                paths += [f["path"] for f in figs]
            assert any(p.endswith(".png") for p in paths), f"{stage}: artifacts {paths}"
        # The registered model, loaded in a fresh process through the server.
        probe = ("import sys, numpy as np, pandas as pd\n"
                 "from uam_pinn import load_ensemble\n"
                 "from uam_pinn.data.schema import STATES\n"
                 "s = pd.read_parquet('data/processed/test.parquet', columns=list(STATES))"
                 ".to_numpy()[:50]\n"
                 "a = load_ensemble('models:/uam-pinn-ensemble/latest').predict(s)\n"
                 "b = load_ensemble('models/pinn').predict(s)\n"
                 "assert np.allclose(a.mean, b.mean, rtol=0, atol=1e-9), 'means differ'\n"
                 "assert np.allclose(a.total_var, b.total_var, rtol=1e-9, atol=0), 'vars differ'\n"
                 "print('ok', float(np.abs(a.mean).max()))\n")
        res = _run([sys.executable, "-c", probe], root,
                   {**env, "MLFLOW_TRACKING_URI": base}, timeout=300)
        assert _ok(res).startswith("ok"), res.stdout
    finally:
        os.killpg(server.pid, signal.SIGTERM)
        server.wait(timeout=30)
