"""End-to-end smoke test of the REAL dvc.yaml: ``dvc repro`` and ``dvc exp run`` on tiny params
in a temporary git copy of the repository, with MLflow logging to the copy's own mlflow.db.

Every stage of dvc.yaml is covered as stages are added: outputs and lineage are read from
dvc.yaml and dvc.lock, not listed here.
"""

from __future__ import annotations

import json
import re
import subprocess
import sys
from pathlib import Path
from typing import Any

import numpy as np
import pytest
import yaml

# The copy-and-repro machinery and the session-scoped ``smoke`` fixture (with its snapshot) live
# in pipeline.py, shared with test_reliability.py; the fixture reaches this module via conftest.py.
from pipeline import GIT, _entries, _ok, _run, _runs, dvc_status, wait_until_up

pytestmark = [pytest.mark.slow, pytest.mark.timeout(580)]

#: The fitted baselines, each its own stage ``train_<model>`` with one MLflow run.
BASELINE_RUNS = ("gmr", "standard_nn", "physics_free")
#: Stages that log no MLflow run of their own (sync_tracking logs only what it restores).
NO_RUN_STAGES = ("sync_tracking",)
#: Stages whose run has no metrics (train_naive fits nothing).
NO_METRICS_STAGES = ("train_naive",)
#: The paper's figures the pipeline must produce (file name prefixes in reports/figures).
PAPER_FIGURES = ("fig02", "fig03", "fig04", "fig05", "fig06", "fig07", "fig08", "fig09", "fig10")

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
    # Only sync_tracking (always_changed: it checks the tracking DB, which DVC cannot see).
    assert re.findall(r"Running stage '([^']+)'", again) == ["sync_tracking"], again
    assert "tracking: runs restored from committed outputs: none" in again, again
    status = _ok(_run(["dvc", "status", "--json"], root, env))
    assert json.loads(status) == {"sync_tracking": ["always changed"]}, status


def test_switching_executors_or_workers_reruns_nothing(smoke: dict[str, Any]) -> None:
    """Execution settings (executor, workers, Ray, chunking) change no bytes, so dvc.yaml
    lists none of them: after switching them DVC sees every stage up to date; a real
    parameter (the seed) marks stages changed (the check can fail)."""
    _ok(smoke["repro"])
    root, env = smoke["root"], smoke["env"]
    path = root / "params.yaml"
    original = path.read_text()
    try:
        p = yaml.safe_load(original)
        p["ensemble"].update({"executor": "ray", "workers": 2, "ray_cpus_per_shard": 2.0})
        p["simulate"].update({"executor": "ray", "workers": 1, "chunk_size": 1})
        p["preprocess"]["chunk_segments"] = 1
        path.write_text(yaml.safe_dump(p, sort_keys=False))
        assert dvc_status(root, env) == {}
        p["base"]["seed"] = p["base"]["seed"] + 1
        path.write_text(yaml.safe_dump(p, sort_keys=False))
        assert "simulate" in dvc_status(root, env)
    finally:
        path.write_text(original)


@pytest.mark.parametrize("key, value, stage", [
    ("baselines.gmr.n_components", 3, "train_gmr"),
    ("physics.lam", 0.5, "train_pinn"),
])
def test_a_baselines_params_rerun_only_it_and_its_readers(smoke: dict[str, Any], key: str,
                                                          value: Any, stage: str) -> None:
    """Each baseline is its own stage: changing GMR's params marks train_gmr (and what reads
    models/baselines) changed, never the PINN or the network baselines; lambda changes the PINN,
    not the physics-free ensemble, which is the PINN without physics by definition."""
    _ok(smoke["repro"])
    root, env = smoke["root"], smoke["env"]
    path = root / "params.yaml"
    original = path.read_text()
    try:
        p = yaml.safe_load(original)
        section, *rest = key.split(".")
        node = p[section]
        for k in rest[:-1]:
            node = node.setdefault(k, {})
        node[rest[-1]] = value
        path.write_text(yaml.safe_dump(p, sort_keys=False))
        changed = set(dvc_status(root, env)) - {"sync_tracking"}
    finally:
        path.write_text(original)
    assert stage in changed, changed
    others = {"train_gmr", "train_standard_nn", "train_physics_free", "train_pinn",
              "train_naive", "simulate", "preprocess", "train_forecaster"} - {stage}
    assert not changed & others, changed


def test_mlflow_run_per_stage_with_dep_md5_from_dvc_lock(smoke: dict[str, Any]) -> None:
    _ok(smoke["repro"])
    root = smoke["root"]
    db = root / "mlflow.db"
    assert db.is_file(), "the stages did not log to the copy's own mlflow.db (DVC_ROOT)"
    runs = [r for r in _runs(db) if "dvc_exp_name" not in r["tags"]]  # `dvc repro` runs
    lock = yaml.safe_load((root / "dvc.lock").read_text())["stages"]
    for name in smoke["dvc_yaml"]["stages"]:
        if name in NO_RUN_STAGES:  # sync_tracking logs only what it restores (nothing here)
            assert not [r for r in runs if r["tags"].get("dvc_stage") == name]
            continue
        mine = [r for r in runs if r["tags"].get("dvc_stage") == name]
        assert [r["name"] for r in mine] == [name], f"stage {name}: {mine}"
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
    # A key near the end of the pipeline: the experiment reruns evaluate and what follows it.
    out = _ok(_run(["dvc", "exp", "run", "-S", "evaluate.stride=10"], root, env))
    names = _ok(_run(["dvc", "exp", "list", "--name-only"], root, env)).split()
    assert len(names) == 1, names
    exp = names[0]
    ran = set(re.findall(r"Running stage '([^']+)'", out))
    assert {"evaluate", "register", "sync_tracking"} <= ran and "simulate" not in ran, out
    ran.discard("sync_tracking")  # every stage reran: nothing to restore, so no run of its own
    new = [r for r in _runs(root / "mlflow.db") if r["id"] not in before]
    assert not [r for r in new if r["tags"].get("dvc_stage") == "sync_tracking"]
    for stage in ran:
        mine = [r for r in new if r["tags"].get("dvc_stage") == stage]
        assert len(mine) == 1, f"{stage}: {len(mine)} new runs"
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
    ev = next(r for r in new if r["tags"].get("dvc_stage") == "evaluate")
    assert ev["params"]["evaluate.stride"] == "10"
    before_pairs = smoke["snapshot"]["metrics"]["reports/metrics/evaluate.json"]["test"]["n_pairs"]
    metrics = json.loads((root / "reports" / "metrics" / "evaluate.json").read_text())
    assert metrics["test"]["n_pairs"] > before_pairs  # stride 10 < 20: more pairs scored


def test_table1_queue_runs_in_parallel_and_collects(smoke: dict[str, Any]) -> None:
    """The documented Table 1 command queues its configurations as DVC experiments (each up to
    the evaluate stage), runs them with 2 queue workers into the one SQLite MLflow DB (each run
    tagged with its experiment name), and writes table1.{md,csv,json} and Fig. 8a/8b from the
    experiments' results. The smoke results are committed first, as the repository keeps them
    (dvc.lock, params.yaml and the report files in git, data and models in the DVC cache): the
    experiments then reuse the data stages' outputs instead of simulating again."""
    _ok(smoke["repro"])
    root, env = smoke["root"], smoke["env"]
    _ok(_run(GIT + ["add", "-A"], root, env))
    _ok(_run(GIT + ["commit", "-q", "-m", "results of the smoke pipeline"], root, env))
    before = {r["id"] for r in _runs(root / "mlflow.db")}
    scale = json.dumps({"train.epochs": 2, "ensemble.members": 2, "train.n_segments": 4,
                        "model.hidden": [16, 16]})
    # Two of the four configurations (the two that Figs. 8a/8b draw) keep the test short; both
    # queue workers still run at once. The full set is the same code path (--configs default).
    chosen = ["t1-initial", "t1-optimal"]
    res = _run(["python", "-m", "uam_pinn.reporting.table1", "run", "--jobs", "2", "--scale",
                scale, "--configs", ",".join(chosen)], root, env, timeout=560)
    _ok(res)
    table = json.loads((root / "reports" / "tables" / "table1.json").read_text())
    from uam_pinn.reporting.table1 import CONFIGS

    rows = {r["name"]: r for r in table["rows"]}
    assert set(rows) == set(chosen)
    for name, row in rows.items():
        assert row["lr"] == pytest.approx(CONFIGS[name]["train.lr"])
        assert np.isfinite(row["ITL"]) and np.isfinite(row["FTL"]), row
        assert row["test_mse_n"] is not None and row["physics_free_test_mse_n"] is not None
    # the paper's row carries the paper's ITL/FTL beside ours; the extra row Table 2's loss
    assert rows["t1-initial"]["row"] == "paper" and rows["t1-optimal"]["row"] == "extra"
    assert (rows["t1-initial"]["paper_ITL"], rows["t1-initial"]["paper_FTL"]) == (188.73, 7.29)
    assert rows["t1-optimal"]["paper_FTL"] == 1.4851
    for fig in ("fig08a_initial.png", "fig08b_optimised.png"):
        assert (root / "reports" / "figures" / fig).stat().st_size > 0
    assert "t1-optimal" in (root / "reports" / "tables" / "table1.md").read_text()
    new = [r for r in _runs(root / "mlflow.db") if r["id"] not in before]
    tagged = {r["tags"].get("dvc_exp_name") for r in new}
    assert set(chosen) <= tagged, tagged
    # each experiment runs up to evaluate only (what Table 1 reads), not forecast and after
    ran = {r["tags"].get("dvc_stage") for r in new} - {None}
    assert {"train_pinn", "train_physics_free", "evaluate"} <= ran, ran
    assert not ran & {"forecast", "conflict", "register", "report", "sync_tracking"}, ran
    assert not ran & {"simulate", "preprocess"}, ran  # their outputs came from the DVC cache
    bad = _run(["python", "-m", "uam_pinn.reporting.table1", "run", "--configs", "t1-nope"],
               root, env)
    assert bad.returncode == 2 and "allowed: t1-initial" in bad.stderr, bad.stderr
    assert all(r["status"] == "FINISHED" for r in new), [(r["name"], r["status"]) for r in new]
    assert "database is locked" not in res.stdout + res.stderr


def test_mlflow_server_over_the_smoke_db_shows_runs_and_serves_the_model(
        smoke: dict[str, Any]) -> None:
    """A real `mlflow server` on 127.0.0.1 over the smoke DB: via its REST API every stage run
    exists with metrics, tags and (for the figure-writing stages) figure artifacts; the
    version the workspace registered loads in a fresh process through the server and predicts
    what the model folder predicts."""
    import os
    import signal
    import socket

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
        wait_until_up(f"{base}/health", server, 60.0)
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
        assert set(by_stage) == set(smoke["dvc_yaml"]["stages"]) - set(NO_RUN_STAGES), \
            sorted(by_stage)
        for stage, entries in by_stage.items():
            for run, tags in entries:
                assert run["info"]["status"] == "FINISHED"
                assert run["data"].get("metrics") or stage in NO_METRICS_STAGES, \
                    f"{stage}: no metrics via REST"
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
        # The version the workspace's own register stage registered (queued experiments of
        # other tests register versions too, so "latest" depends on their order).
        probe = ("import json, sys, numpy as np, pandas as pd\n"
                 "from uam_pinn import load_ensemble\n"
                 "from uam_pinn.data.schema import STATES\n"
                 "s = pd.read_parquet('data/processed/test.parquet', columns=list(STATES))"
                 ".to_numpy()[:50]\n"
                 "v = json.load(open('reports/metrics/register.json'))['registered_version']\n"
                 "a = load_ensemble(f'models:/uam-pinn-ensemble/{v}').predict(s)\n"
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
