"""A broken params.yaml given through ``dvc repro`` (issue 20), in a git+DVC copy of the repo
with the smoke params (``make_pipeline_copy``): a YAML syntax error and a duplicate key; and
two ``dvc repro`` at once in one workspace.

DVC reads params.yaml itself before it runs any stage, so the user sees DVC's message (its first
line: ``ERROR: unable to read: 'params.yaml', YAML file structure is corrupted: ...``, then
ruamel's context lines with the line number), exit status 255, and no stage runs: nothing is
written in the workspace (no data, no dvc.lock, no mlflow.db). Given to a stage script directly
the same file gives our one ``error:`` line naming params.yaml and the line.
"""

from __future__ import annotations

import subprocess
import sys
import time
from pathlib import Path

import pytest

BROKEN = {
    # a flow sequence never closed
    "yaml-syntax-error": lambda text: text.replace("base:\n", "base:\n  broken: [1, 2\n", 1),
    # the same key twice in one mapping
    "duplicate-key": lambda text: text.replace("base:\n", "base:\n  seed: 4\n", 1),
}


def _listing(root: Path) -> dict[str, tuple[int, int]]:
    """Every file of the workspace with size and mtime, outside DVC's own ``.dvc/tmp`` (its
    lock and state files) and git's metadata."""
    out = {}
    for p in root.rglob("*"):
        rel = p.relative_to(root).as_posix()
        if rel.startswith((".git/", ".dvc/tmp")) or not p.is_file():
            continue
        st = p.stat()
        out[rel] = (st.st_size, st.st_mtime_ns)
    return out


@pytest.fixture(scope="module")
def workspace(make_pipeline_copy):
    root, env = make_pipeline_copy("params-via-dvc")
    return root, env, (root / "params.yaml").read_text()


@pytest.mark.parametrize("kind", list(BROKEN))
def test_broken_params_through_dvc_repro_stops_before_any_stage(workspace, kind: str) -> None:
    root, env, good = workspace
    broken = BROKEN[kind](good)
    assert broken != good
    (root / "params.yaml").write_text(broken)
    try:
        before = _listing(root)
        res = subprocess.run(["dvc", "repro"], cwd=root, env=env, capture_output=True,
                             text=True, timeout=120)
        assert res.returncode != 0, res.stdout[-2000:]
        lines = res.stderr.strip().splitlines()
        assert lines and lines[0].startswith("ERROR: unable to read: 'params.yaml'"), res.stderr
        assert ("duplicate key" if kind == "duplicate-key" else "line") in res.stderr
        assert "Running stage" not in res.stdout, res.stdout  # no stage started
        assert _listing(root) == before
        for absent in ("dvc.lock", "mlflow.db", "data/raw"):
            assert not (root / absent).exists(), absent
    finally:
        (root / "params.yaml").write_text(good)


@pytest.mark.parametrize("kind", list(BROKEN))
def test_broken_params_given_to_the_stage_is_one_line(workspace, kind: str, tmp_path) -> None:
    root, env, good = workspace
    params = tmp_path / "params.yaml"
    params.write_text(BROKEN[kind](good))
    res = subprocess.run(
        [sys.executable, str(root / "stages" / "simulate.py"), "--params", str(params),
         "--out-dir", str(tmp_path / "D"), "--reports-dir", str(tmp_path / "R")],
        cwd=tmp_path, env={**env, "MLFLOW_TRACKING_URI": f"sqlite:///{tmp_path / 'm.db'}"},
        capture_output=True, text=True, timeout=120)
    assert res.returncode == 2, res.stderr[-2000:]
    lines = res.stderr.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith(f"error: {params}:"), res.stderr
    assert "line" in lines[0] and ("duplicate" in lines[0] if kind == "duplicate-key" else True)
    assert sorted(p.name for p in tmp_path.iterdir()) == ["params.yaml"]


def test_two_dvc_repro_at_once_second_is_refused_and_nothing_is_lost(workspace) -> None:
    """Two ``dvc repro`` in one workspace: the second stops at once with DVC's lock message
    naming the first one's PID, writes nothing, and the first completes with a clean status.
    (Runs after the broken-params tests above, which need a workspace that never ran.)"""
    root, env, _ = workspace
    first_sim = subprocess.run(["dvc", "repro", "simulate"], cwd=root, env=env,
                               capture_output=True, text=True, timeout=300)
    assert first_sim.returncode == 0, first_sim.stderr[-2000:]
    first = subprocess.Popen(["dvc", "repro", "preprocess"], cwd=root, env=env,
                             stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    try:
        lock = root / ".dvc" / "tmp" / "rwlock"
        deadline = time.monotonic() + 60
        while not (lock.is_file() and str(first.pid) in lock.read_text(errors="replace")):
            assert first.poll() is None, "the first repro ended before it took DVC's lock"
            assert time.monotonic() < deadline, "the first repro never took DVC's lock"
            time.sleep(0.05)
        before = _listing(root)
        second = subprocess.run(["dvc", "repro", "preprocess"], cwd=root, env=env,
                                capture_output=True, text=True, timeout=120)
        during = {k: v for k, v in _listing(root).items() if not k.startswith("data/processed")
                  and not k.startswith("reports/") and k not in ("dvc.lock", "mlflow.db")}
        out, err = first.communicate(timeout=300)
    finally:
        if first.poll() is None:
            first.kill()
    assert second.returncode != 0, second.stdout[-2000:]
    assert "is busy, it is being blocked by" in second.stderr, second.stderr[-2000:]
    assert f"(PID {first.pid})" in second.stderr, second.stderr[-2000:]
    assert "Running stage" not in second.stdout, second.stdout
    # what the second one could have touched (everything but the first one's outputs) is as it was
    assert during == {k: v for k, v in before.items() if k in during}
    assert first.returncode == 0, err[-2000:]
    status = subprocess.run(["dvc", "status", "simulate", "preprocess"], cwd=root, env=env,
                            capture_output=True, text=True, timeout=120)
    assert status.returncode == 0 and "changed" not in status.stdout, status.stdout
