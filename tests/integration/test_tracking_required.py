"""MLflow unreachable: with ``tracking.required: false`` (default) a stage warns once and
still writes every output; with ``true`` it fails before doing any work, in one line."""

from __future__ import annotations

import socket
import subprocess
from pathlib import Path

import pytest
import warm

from uam_pinn.pipeline import tracking


def _closed_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]  # nothing listens once the socket is closed


UNREACHABLE = [pytest.param(lambda: f"http://127.0.0.1:{_closed_port()}", id="server-down"),
               pytest.param(lambda: "nosuchscheme://tracking", id="bad-uri")]


def _simulate(tmp_path: Path, uri: str, required: bool, tiny_params, write_yaml,
              subprocess_env, repo_root: Path) -> subprocess.CompletedProcess[str]:
    write_yaml(tmp_path / "params.yaml", {**tiny_params(), "tracking": {"required": required}})
    return warm.run(  # the real script, started warm (tests/warm.py)
        [repo_root / "stages" / "simulate.py", "--params", "params.yaml",
         "--out-dir", tmp_path / "D", "--reports-dir", tmp_path / "R"],
        cwd=tmp_path, env=subprocess_env(MLFLOW_TRACKING_URI=uri), timeout=300)


@pytest.mark.parametrize("make_uri", UNREACHABLE)
def test_not_required_warns_once_and_writes_everything(make_uri, tmp_path: Path, tiny_params,
                                                       write_yaml, subprocess_env,
                                                       repo_root: Path) -> None:
    res = _simulate(tmp_path, make_uri(), False, tiny_params, write_yaml, subprocess_env,
                    repo_root)
    assert res.returncode == 0, res.stderr[-3000:]
    warnings = [ln for ln in res.stderr.splitlines() if ln.startswith("warning:")]
    assert len(warnings) == 1 and "unreachable" in warnings[0], res.stderr[-3000:]
    for rel in ("D/segments.parquet", "D/ood.parquet", "R/metrics/simulate.json",
                "R/figures/fig02_profiles.png"):
        assert (tmp_path / rel).stat().st_size > 0, rel


@pytest.mark.parametrize("make_uri", UNREACHABLE)
def test_required_fails_first_in_one_line_and_writes_nothing(make_uri, tmp_path: Path,
                                                             tiny_params, write_yaml,
                                                             subprocess_env,
                                                             repo_root: Path) -> None:
    uri = make_uri()
    res = _simulate(tmp_path, uri, True, tiny_params, write_yaml, subprocess_env, repo_root)
    assert res.returncode == 2
    lines = res.stderr.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("error:"), res.stderr[-3000:]
    assert uri in lines[0] and "tracking.required" in lines[0], lines[0]
    assert not (tmp_path / "D").exists() and not (tmp_path / "R").exists()


def test_null_run_accepts_every_logging_call_and_nothing_else() -> None:
    run = tracking.NullRun("simulate")
    run.log_metrics({"a": 1.0}, step=1)
    run.log_params({"b": 2})
    run.set_tags({"c": 3})
    run.log_artifact("does-not-matter")
    with pytest.raises(AttributeError):
        run.not_a_logging_method()
