"""Copies of the repository running the REAL dvc.yaml on tiny params, shared by the end-to-end
tests (test_smoke.py, test_reliability.py).

- ``smoke`` (session fixture): one copy after one ``dvc repro``, with ``snapshot`` taken right
  after that repro (dvc.lock text, md5 of every output file, parsed metrics JSONs), before any
  test mutates the copy, and ``frozen``: a copy of the workspace at that moment that no test
  changes (the results committed; data/ and models/ beside them), with ``frozen_env``.
- ``make_pipeline_copy(name)`` (session fixture, a factory): another independent clean copy with
  the same params (no dvc.lock, no mlflow.db), without running anything.

The fixtures are imported into conftest.py so every test module sees them.
"""

from __future__ import annotations

import copy
import hashlib
import json
import shutil
import sqlite3
import subprocess
from pathlib import Path
from typing import Any, Callable

import pytest
import yaml
from filelock import FileLock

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
    "forecast": {"origin_step_s": 0.5, "history_s": 1.0, "fit_window_s": 0.5,
                 "horizons_s": [0.5, 1.0, 2.0],
                 "imm_tune_origins": 10, "n_boot": 100, "n_paths": 2},
    "forecaster": {"history_s": 0.5, "members": 2, "hidden": [16, 16], "epochs": 1,
                   "batch_size": 64,
                   "unroll": 2, "origins_stride_s": 0.5, "max_val_sequences": 200,
                   "threads": 1},
    "direct": {"members": 2, "hidden": [16, 16], "epochs": 1, "origins_stride_s": 0.5},
    "encounters": {"n_pairs": 4, "n_val_pairs": 4, "horizon_s": 3.0, "history_s": 1.0,
                   "lead_in_s": 2.0, "cpa_time_s": [1.0, 2.0], "chunk_pairs": 4},
    "conflict": {"n_samples": 200, "n_bins": 4, "min_bin_count": 1, "n_paths": 2},
}


#: git with no signing and ``main`` as the first branch, for the copies.
GIT = ["git", "-c", "commit.gpgsign=false", "-c", "init.defaultBranch=main"]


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


def wait_until_up(url: str, proc: subprocess.Popen, seconds: float = 120.0) -> None:
    """Poll ``url`` until it answers 200; fail the test if ``proc`` exits or time runs out."""
    import time

    import requests

    deadline = time.monotonic() + seconds
    while time.monotonic() < deadline:
        try:
            if requests.get(url, timeout=2).status_code == 200:
                return
        except (requests.ConnectionError, requests.Timeout):  # up, not answering yet
            pass
        if proc.poll() is not None:
            pytest.fail(f"server for {url} exited with {proc.returncode}")
        time.sleep(0.5)
    pytest.fail(f"server for {url} did not start in {seconds:g} s")


def dvc_status(root: Path, env: dict[str, str]) -> dict[str, Any]:
    """``dvc status --json`` without the stages that are always changed by design
    (``sync_tracking`` checks the MLflow DB, which DVC cannot see)."""
    status = json.loads(_ok(_run(["dvc", "status", "--json"], root, env)))
    return {k: v for k, v in status.items() if v != ["always changed"]}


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


def md5_file(path: Path) -> str:
    h = hashlib.md5()
    with open(path, "rb") as fh:
        for block in iter(lambda: fh.read(1 << 20), b""):
            h.update(block)
    return h.hexdigest()


def lock_outs(root: Path) -> dict[str, list[str]]:
    """``{stage: [out paths]}`` from the copy's dvc.lock (outs, metrics and plots alike)."""
    lock = yaml.safe_load((root / "dvc.lock").read_text()) or {}
    return {name: [o["path"] for o in stage.get("outs", [])]
            for name, stage in (lock.get("stages") or {}).items()}


def output_md5s(root: Path) -> dict[str, str | None]:
    """md5 of every output listed in dvc.lock: ``{path: md5}`` for a file, and for a directory
    ``{dir/relfile: md5}`` for every file inside it (None for an output that is missing)."""
    out: dict[str, str | None] = {}
    for paths in lock_outs(root).values():
        for rel in paths:
            p = root / rel
            if p.is_dir():
                for f in sorted(q for q in p.rglob("*") if q.is_file()):
                    out[f.relative_to(root).as_posix()] = md5_file(f)
            else:
                out[rel] = md5_file(p) if p.is_file() else None
    return out


def metrics_jsons(root: Path, dvc_yaml: dict[str, Any]) -> dict[str, Any]:
    """Every metrics JSON of dvc.yaml, parsed (None where missing): the declared headline files
    (``metrics:``) and the detailed ``reports/metrics/*.json`` outputs."""
    out: dict[str, Any] = {}
    for stage in dvc_yaml["stages"].values():
        for rel in _entries(stage.get("metrics")) + _entries(stage.get("outs")):
            if rel.endswith(".json") and rel.startswith(("reports/metrics/", "reports/headline/")):
                p = root / rel
                out[rel] = json.loads(p.read_text()) if p.is_file() else None
    return out


#: Output suffixes whose text the snapshot keeps (to compare outputs up to timing values).
TEXT_SUFFIXES = (".json", ".csv", ".md")


def stage_seconds(db: Path) -> dict[str, float]:
    """Seconds each stage's MLflow run(s) took (first start to last end), from the DB."""
    if not db.is_file():
        return {}
    con = sqlite3.connect(db)
    try:
        spans: dict[str, list[int]] = {}
        for start, end, stage in con.execute(
                "SELECT r.start_time, r.end_time, t.value FROM runs r JOIN tags t "
                "ON t.run_uuid = r.run_uuid AND t.key = 'dvc_stage' WHERE r.end_time IS NOT NULL"):
            lo, hi = spans.get(stage, [start, end])
            spans[stage] = [min(lo, start), max(hi, end)]
        return {k: (hi - lo) / 1000.0 for k, (lo, hi) in spans.items()}
    finally:
        con.close()


def take_snapshot(root: Path, dvc_yaml: dict[str, Any]) -> dict[str, Any]:
    """The copy's state: dvc.lock text, md5 of every output file listed in dvc.lock (files
    inside directory outputs one by one), the text of the JSON/CSV/Markdown ones, the parsed
    metrics JSONs and how long each stage's MLflow run took."""
    lock = root / "dvc.lock"
    md5 = output_md5s(root) if lock.is_file() else {}
    return {"lock_text": lock.read_text() if lock.is_file() else None,
            "md5": md5,
            "text": {rel: (root / rel).read_text() for rel, h in md5.items()
                     if h is not None and rel.endswith(TEXT_SUFFIXES)},
            "metrics": metrics_jsons(root, dvc_yaml),
            "stage_seconds": stage_seconds(root / "mlflow.db")}


def _copy_working_tree(repo_root: Path, dest: Path) -> None:
    """Copy the tracked and untracked-not-ignored files of ``repo_root`` to ``dest``."""
    listed = subprocess.run(["git", "ls-files", "-z", "--cached", "--others",
                             "--exclude-standard"], cwd=repo_root, capture_output=True,
                            check=True).stdout.decode().split("\0")
    for rel in filter(None, listed):
        src = repo_root / rel
        if src.is_file():  # deleted-but-tracked files are skipped
            dst = dest / rel
            dst.parent.mkdir(parents=True, exist_ok=True)
            shutil.copy2(src, dst)


def _make_copy(dest: Path, tree: Path, params: dict[str, Any],
               subprocess_env: Callable[..., dict[str, str]]) -> dict[str, Any]:
    """A git copy of ``tree`` (a frozen copy of the working tree) at ``dest`` with ``params``
    as params.yaml, no dvc.lock and no mlflow.db, committed."""
    root = dest
    shutil.copytree(tree, root, symlinks=True)
    assert (root / "dvc.yaml").is_file() and (root / ".dvc" / "config").is_file()
    (root / "mlflow.db").unlink(missing_ok=True)
    (root / "dvc.lock").unlink(missing_ok=True)  # a fresh pipeline: every stage must run
    (root / "params.yaml").write_text(yaml.safe_dump(params, sort_keys=False))

    # The copy's own src first, so the stages run the code that DVC hashes (the venv's
    # editable install points at the original checkout).
    env = subprocess_env(PYTHONPATH=str(root / "src"))
    _ok(_run(GIT + ["init", "-q"], root, env))
    _ok(_run(GIT + ["add", "-A"], root, env))
    _ok(_run(GIT + ["commit", "-q", "-m", "smoke copy"], root, env))
    head = _ok(_run(["git", "rev-parse", "HEAD"], root, env)).strip()
    return {"root": root, "env": env, "head": head,
            "dvc_yaml": yaml.safe_load((root / "dvc.yaml").read_text())}


@pytest.fixture(scope="session")
def _pipeline_source(tmp_path_factory, repo_root: Path, tiny_params
                     ) -> dict[str, Any]:
    """The smoke params and a frozen snapshot of the working tree, taken once per session, so
    every copy of the session runs the same code even while src/ changes under the tests."""
    base = tmp_path_factory.mktemp("pipeline-source")
    tree = base / "tree"
    _copy_working_tree(repo_root, tree)
    repo_params = yaml.safe_load((tree / "params.yaml").read_text()) or {}
    tiny = tiny_params()
    params = _override_existing(repo_params, SMOKE_OVERRIDES)
    params["base"] = {**params.get("base", {}), **tiny["base"]}
    params["simulate"] = {**params.get("simulate", {}), **tiny["simulate"]}
    return {"tree": tree, "params": params, "tmp": tmp_path_factory}


@pytest.fixture(scope="session")
def make_pipeline_copy(_pipeline_source, subprocess_env
                       ) -> Callable[[str], tuple[Path, dict[str, str]]]:
    """Factory ``make_pipeline_copy(name) -> (root, env)``: a new independent clean copy of the
    repo with the smoke params (the same code and params as ``smoke``), nothing run yet."""
    made: set[str] = set()

    def make(name: str) -> tuple[Path, dict[str, str]]:
        assert name not in made, f"pipeline copy {name!r} already made"
        made.add(name)
        dest = _pipeline_source["tmp"].mktemp(f"pipeline-{name}") / "repo"
        info = _make_copy(dest, _pipeline_source["tree"], _pipeline_source["params"],
                          subprocess_env)
        return info["root"], info["env"]

    return make


def _freeze(root: Path, dest: Path, env: dict[str, str]) -> Path:
    """A frozen copy of the smoke workspace right after its ``dvc repro``, for the tests that
    only read it and run on either worker: a ``git clone`` of the copy with its results
    committed (dvc.lock, params.yaml and the report files, as the repository keeps them) and
    the git-ignored ``data/`` and ``models/`` copied beside them (not tracked, so a clone of it
    has neither: the fresh-clone test's origin)."""
    _ok(_run(GIT + ["clone", "-q", str(root), str(dest)], dest.parent, env))
    for rel in ["dvc.lock", "params.yaml"] + [
            p.relative_to(root).as_posix() for p in (root / "reports").rglob("*") if p.is_file()]:
        (dest / rel).parent.mkdir(parents=True, exist_ok=True)
        shutil.copy2(root / rel, dest / rel)
    _ok(_run(GIT + ["add", "-A"], dest, env))
    _ok(_run(GIT + ["commit", "-q", "-m", "results of the smoke pipeline"], dest, env))
    for rel in ("data", "models"):
        if (root / rel).is_dir():
            shutil.copytree(root / rel, dest / rel, symlinks=True, dirs_exist_ok=True)
    return dest


def _build_smoke(dest: Path, source: dict[str, Any],
                 subprocess_env: Callable[..., dict[str, str]]) -> dict[str, Any]:
    info = _make_copy(dest, source["tree"], source["params"], subprocess_env)
    info["repro"] = _run(["dvc", "repro"], info["root"], info["env"])
    info["snapshot"] = take_snapshot(info["root"], info["dvc_yaml"])
    if info["repro"].returncode == 0:
        frozen = _freeze(info["root"], dest.parent / "frozen", info["env"])
        info["frozen"] = frozen
        info["frozen_env"] = subprocess_env(PYTHONPATH=str(frozen / "src"))
    return info


def _dump_smoke(info: dict[str, Any], path: Path) -> None:
    repro = info["repro"]
    record = {**info, "root": str(info["root"]), "frozen": str(info.get("frozen", "")),
              "repro": {"args": repro.args, "returncode": repro.returncode,
                        "stdout": repro.stdout, "stderr": repro.stderr}}
    tmp = path.with_name(path.name + ".tmp")
    tmp.write_text(json.dumps(record))
    tmp.replace(path)


def _load_smoke(path: Path) -> dict[str, Any]:
    info = json.loads(path.read_text())
    info["root"] = Path(info["root"])
    info["frozen"] = Path(info["frozen"]) if info["frozen"] else None
    info["repro"] = subprocess.CompletedProcess(**info["repro"])
    return info


@pytest.fixture(scope="session")
def smoke(_pipeline_source, subprocess_env, tmp_path_factory, worker_id) -> dict[str, Any]:
    """A git copy of the repo with tiny params after one ``dvc repro``; ``snapshot`` holds its
    state right after that repro (tests later mutate the copy).

    Built once per test session: under pytest-xdist the first worker that asks builds it
    (under a file lock in the session's shared temp folder) and records it; the other worker
    waits for the record and gets the same copy. Only the smoke work unit (conftest.py
    ``SMOKE_MODULES``, one worker) may change the copy; tests elsewhere read ``snapshot``,
    ``repro`` and ``dvc_yaml``, and run what they need in ``frozen`` (read-only to them)."""
    if worker_id == "master":  # no xdist
        dest = _pipeline_source["tmp"].mktemp("smoke") / "repo"
        return _build_smoke(dest, _pipeline_source, subprocess_env)
    shared = tmp_path_factory.getbasetemp().parent / "smoke-pipeline"
    record = shared / "smoke.json"
    with FileLock(str(shared) + ".lock"):
        if record.is_file():
            return _load_smoke(record)
        shared.mkdir(exist_ok=True)
        info = _build_smoke(shared / "repo", _pipeline_source, subprocess_env)
        _dump_smoke(info, record)
        return info
