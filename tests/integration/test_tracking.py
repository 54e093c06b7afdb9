"""Tests for uam_pinn.pipeline.tracking against a real MLflow SQLite DB and real git/DVC."""

from __future__ import annotations

import json
import logging
import os
import shlex
import shutil
import subprocess
import sys
import textwrap
import time
from pathlib import Path

import pytest
import yaml

from uam_pinn.pipeline import tracking
from uam_pinn.pipeline.tracking import (
    EXPERIMENT_NAME,
    ensure_experiment,
    flatten_params,
    stage_run,
)
from uam_pinn.serving.tracking_uri import tracking_uri

_ENV_VARS = ("MLFLOW_TRACKING_URI", "DVC_ROOT", "DVC_STAGE", "DVC_EXP_NAME",
             "DVC_EXP_BASELINE_REV")
_GIT_ENV = {"GIT_AUTHOR_NAME": "t", "GIT_AUTHOR_EMAIL": "t@example.com",
            "GIT_COMMITTER_NAME": "t", "GIT_COMMITTER_EMAIL": "t@example.com",
            "DVC_NO_ANALYTICS": "1"}


@pytest.fixture(autouse=True)
def _clean_env(monkeypatch: pytest.MonkeyPatch) -> None:
    for var in _ENV_VARS:
        monkeypatch.delenv(var, raising=False)
    for k, v in _GIT_ENV.items():
        monkeypatch.setenv(k, v)


@pytest.fixture(scope="session")
def migrated_db(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """An MLflow DB with migrations applied but no uam-pinn experiment. Each test copies
    it, so the slow Alembic migration runs only once."""
    from mlflow.tracking import MlflowClient

    db = tmp_path_factory.mktemp("template") / "mlflow.db"
    MlflowClient(f"sqlite:///{db}").search_experiments()
    return db


def _git(repo: Path, *args: str) -> str:
    return subprocess.run(["git", "-c", "commit.gpgsign=false", *args], cwd=repo,
                          check=True, capture_output=True, text=True).stdout.strip()


def _make_git_repo(path: Path, db_template: Path | None = None) -> Path:
    path.mkdir(parents=True, exist_ok=True)
    _git(path, "init", "-q")
    (path / ".gitignore").write_text("mlflow.db*\nmlartifacts/\n")
    (path / "code.py").write_text("x = 1\n")
    _git(path, "add", "-A")
    _git(path, "commit", "-qm", "init")
    if db_template is not None:
        shutil.copy(db_template, path / "mlflow.db")
    return path


def _client(repo: Path):
    from mlflow.tracking import MlflowClient

    return MlflowClient(f"sqlite:///{(repo / 'mlflow.db').resolve()}")


# ------------------------------------------------------------------ URI resolution
def test_tracking_uri_env_wins(monkeypatch: pytest.MonkeyPatch, tmp_path: Path) -> None:
    monkeypatch.setenv("DVC_ROOT", str(tmp_path))
    monkeypatch.setenv("MLFLOW_TRACKING_URI", "http://example:5000")
    assert tracking_uri() == "http://example:5000"
    assert tracking_uri(tmp_path) == "http://example:5000"


def test_tracking_uri_dvc_root(monkeypatch: pytest.MonkeyPatch, tmp_path: Path) -> None:
    repo = _make_git_repo(tmp_path / "repo")
    root = tmp_path / "original"
    monkeypatch.chdir(repo)  # git top level would be `repo`; DVC_ROOT must beat it
    monkeypatch.setenv("DVC_ROOT", str(root))
    assert tracking_uri() == f"sqlite:///{root.resolve()}/mlflow.db"


def test_tracking_uri_git_toplevel_then_cwd(monkeypatch: pytest.MonkeyPatch,
                                            tmp_path: Path) -> None:
    repo = _make_git_repo(tmp_path / "repo")
    (repo / "sub" / "deeper").mkdir(parents=True)
    monkeypatch.chdir(repo / "sub" / "deeper")
    assert tracking_uri() == f"sqlite:///{repo.resolve()}/mlflow.db"
    plain = tmp_path / "plain"
    plain.mkdir()
    monkeypatch.chdir(plain)
    monkeypatch.setenv("GIT_CEILING_DIRECTORIES", str(tmp_path))  # in case /tmp is in git
    assert tracking_uri() == f"sqlite:///{plain.resolve()}/mlflow.db"


def test_flatten_params() -> None:
    flat = flatten_params({"sim": {"dt": 0.01, "wind": {"on": True}}, "seeds": [1, 2],
                           "empty": {}, "name": "x"})
    assert flat == {"sim.dt": "0.01", "sim.wind.on": "True", "seeds": "[1, 2]",
                    "empty": "{}", "name": "x"}


# ------------------------------------------------------------------------ stage_run
def test_stage_run_logs_everything(monkeypatch: pytest.MonkeyPatch, tmp_path: Path,
                                   migrated_db: Path, capsys: pytest.CaptureFixture[str],
                                   caplog: pytest.LogCaptureFixture) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    repo = _make_git_repo(tmp_path / "repo", migrated_db)
    monkeypatch.chdir(repo)
    monkeypatch.setenv("DVC_EXP_NAME", "brave-exp")
    (repo / "out").mkdir()
    (repo / "out" / "a.txt").write_text("a")
    (repo / "out" / "nested").mkdir()
    (repo / "out" / "nested" / "b.txt").write_text("b")
    (repo / "report.txt").write_text("hello")
    params = {"sim": {"dt": 0.01, "n": 3}, "horizon": list(range(50))}

    with caplog.at_level(logging.WARNING, logger="uam_pinn.pipeline.tracking"):
        with stage_run("simulate", params=params) as run:
            run.log_metrics({"rmse": 0.5, "mae": 0.25}, step=1)
            run.log_metrics({"rmse": 0.4}, step=2)
            run.log_artifact(repo / "report.txt")
            run.log_artifact(repo / "out")
            fig, ax = plt.subplots()
            ax.plot([0, 1], [0, 1])
            run.log_figure(fig, "plots/line.png")
            plt.close(fig)
            run.log_dict({"k": 1}, "meta.json")
    assert "dep_md5 tags skipped" in caplog.text  # no DVC repo here: warn, don't crash

    client = _client(repo)
    r = client.get_run(run.run_id)
    assert r.info.status == "FINISHED"
    assert r.info.run_name == "simulate"
    assert client.get_experiment(r.info.experiment_id).name == EXPERIMENT_NAME
    assert r.data.params == {"sim.dt": "0.01", "sim.n": "3",
                             "horizon": str(list(range(50)))}
    assert r.data.metrics == {"rmse": 0.4, "mae": 0.25}
    assert [(m.step, m.value) for m in client.get_metric_history(run.run_id, "rmse")] == [
        (1, 0.5), (2, 0.4)]
    tags = r.data.tags
    assert tags["git_commit"] == _git(repo, "rev-parse", "HEAD")
    assert tags["git_dirty"] == "false"
    assert tags["dvc_stage"] == "simulate"
    assert tags["dvc_exp_name"] == "brave-exp"
    assert not any(k.startswith("dep_md5.") for k in tags)

    def ls(path: str | None = None) -> set[str]:
        return {f.path for f in client.list_artifacts(run.run_id, path)}

    assert {"report.txt", "out", "plots", "meta.json"} <= ls()
    assert ls("out") == {"out/a.txt", "out/nested"}
    assert ls("plots") == {"plots/line.png"}
    local = Path(client.download_artifacts(run.run_id, "out/nested/b.txt", str(tmp_path)))
    assert local.read_text() == "b"
    # The artifact root sits next to the DB, not under whatever cwd made the experiment.
    assert r.info.artifact_uri.startswith((repo / "mlartifacts").resolve().as_uri())

    out = capsys.readouterr().out
    assert f"MLflow run {run.run_id} (simulate): {run.ui_url}" in out
    assert run.ui_url == (f"http://127.0.0.1:5000/#/experiments/{r.info.experiment_id}"
                          "/runs?workflowType=machine_learning")


def test_stage_run_exception_marks_failed(monkeypatch: pytest.MonkeyPatch, tmp_path: Path,
                                          migrated_db: Path) -> None:
    repo = _make_git_repo(tmp_path / "repo", migrated_db)
    (repo / "code.py").write_text("x = 2\n")  # a tracked change -> dirty
    monkeypatch.setenv("DVC_STAGE", "train_pinn")
    monkeypatch.chdir(repo)
    with pytest.raises(ValueError, match="boom"):
        with stage_run("train", params={"lr": 1e-3}, repo_root=repo) as run:
            run.log_metrics({"loss": 1.0})
            raise ValueError("boom")
    r = _client(repo).get_run(run.run_id)
    assert r.info.status == "FAILED"
    assert r.data.metrics == {"loss": 1.0}
    assert r.data.tags["dvc_stage"] == "train_pinn"  # DVC_STAGE beats the argument
    assert r.data.tags["git_dirty"] == "true"
    assert "dvc_exp_name" not in r.data.tags


def test_ensure_experiment_concurrent(tmp_path: Path) -> None:
    """Two processes making a fresh DB at once both get the same experiment."""
    code = "import sys; from uam_pinn.pipeline.tracking import ensure_experiment as e; print(e(sys.argv[1]))"
    env = {k: v for k, v in os.environ.items() if k not in _ENV_VARS}
    procs = [subprocess.Popen([sys.executable, "-c", code, str(tmp_path)], env=env,
                              stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
             for _ in range(2)]
    outs = [p.communicate(timeout=60) for p in procs]
    assert all(p.returncode == 0 for p in procs), [o[1][-2000:] for o in outs]
    ids = {o[0].strip().splitlines()[-1] for o in outs}
    assert len(ids) == 1
    assert ensure_experiment(tmp_path) == ids.pop()
    exps = _client(tmp_path).search_experiments(filter_string=f"name = '{EXPERIMENT_NAME}'")
    assert len(exps) == 1


@pytest.mark.parametrize("delay_s", [0.0, 0.4])
def test_a_kill_while_the_db_is_created_leaves_a_usable_db(tmp_path: Path, delay_s: float) -> None:
    """SIGKILL of the first process to touch a fresh DB while MLflow migrates it (~2 s): the
    next process must still get a working DB (a half-migrated SQLite file fails every later
    open with "table _alembic_tmp_experiments already exists"). The kill comes ``delay_s``
    after the first file named like the DB appears in its folder."""
    code = "import sys; from uam_pinn.pipeline.tracking import ensure_experiment as e; print(e(sys.argv[1]))"
    env = {k: v for k, v in os.environ.items() if k not in _ENV_VARS}
    proc = subprocess.Popen([sys.executable, "-c", code, str(tmp_path)], env=env,
                            stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    deadline = time.monotonic() + 60
    while not any(p.name.startswith("mlflow.db") and not p.name.endswith(".lock")
                  for p in tmp_path.iterdir()):
        assert proc.poll() is None, "the process ended before it created any DB file"
        assert time.monotonic() < deadline, "no DB file within 60 s"
        time.sleep(0.01)
    time.sleep(delay_s)
    proc.kill()
    proc.wait(timeout=30)
    done = subprocess.run([sys.executable, "-c", code, str(tmp_path)], env=env,
                          capture_output=True, text=True, timeout=120)
    assert done.returncode == 0, done.stderr[-2000:]
    client = _client(tmp_path)
    exp_id = done.stdout.strip().splitlines()[-1]
    run = client.create_run(exp_id)
    client.log_metric(run.info.run_id, "x", 1.0)
    assert client.get_run(run.info.run_id).data.metrics == {"x": 1.0}
    assert sorted(p.name for p in tmp_path.iterdir() if p.name.startswith("mlflow.db")) in (
        ["mlflow.db", "mlflow.db.lock"], ["mlflow.db", "mlflow.db-journal", "mlflow.db.lock"])


# ------------------------------------------------------------ dep hashes vs dvc.lock
_STAGE_SCRIPT = textwrap.dedent("""
    from pathlib import Path
    from uam_pinn.pipeline.tracking import stage_run

    with stage_run("prep", params={"prep": {"scale": 2}}) as run:
        n = sum(1 for p in Path("data/raw").rglob("*") if p.is_file())
        Path("out.txt").write_text(Path("data/in.csv").read_text() + str(n))
        run.log_metrics({"n_files": n})
""")


def _lock_md5s(repo: Path, stage: str) -> dict[str, str]:
    lock = yaml.safe_load((repo / "dvc.lock").read_text())
    return {d["path"]: d["md5"] for d in lock["stages"][stage]["deps"]}


def _dep_tags(run) -> dict[str, str]:
    return {k[len("dep_md5."):]: v for k, v in run.data.tags.items()
            if k.startswith("dep_md5.")}


def _stage_runs(client, exp_id: str) -> list:
    """Stage runs only (each pipeline execution also has a parent run grouping them)."""
    return [r for r in client.search_runs([exp_id])
            if r.data.tags.get("pipeline_parent") != "true"]


def test_dep_md5_tags_match_dvc_lock(monkeypatch: pytest.MonkeyPatch, tmp_path: Path,
                                     migrated_db: Path) -> None:
    repo = _make_git_repo(tmp_path / "repo")
    env = {k: v for k, v in os.environ.items() if k not in _ENV_VARS}
    env.update(_GIT_ENV)

    def dvc(*args: str) -> None:
        res = subprocess.run([sys.executable, "-m", "dvc", *args], cwd=repo, env=env,
                             capture_output=True, text=True, timeout=120)
        assert res.returncode == 0, res.stdout + res.stderr

    dvc("init", "-q")
    (repo / "data" / "raw" / "sub").mkdir(parents=True)
    (repo / "data" / "in.csv").write_text("a,b\n1,2\n")
    (repo / "data" / "raw" / "x.bin").write_bytes(b"\x00\x01\x02")
    (repo / "data" / "raw" / "sub" / "y.txt").write_text("y\n")
    (repo / "prep.py").write_text(_STAGE_SCRIPT)
    (repo / "params.yaml").write_text("prep:\n  scale: 2\n")
    (repo / "dvc.yaml").write_text(yaml.safe_dump({"stages": {"prep": {
        "cmd": f"{shlex.quote(sys.executable)} prep.py",
        "deps": ["prep.py", "data/in.csv", "data/raw"],
        "params": ["prep.scale"],
        "outs": ["out.txt"],
    }}}))
    _git(repo, "add", "-A")
    _git(repo, "commit", "-qm", "pipeline")
    shutil.copy(migrated_db, repo / "mlflow.db")  # DB location must come from DVC_ROOT

    dvc("repro")  # no dvc.lock yet: the tags can only come from hashing
    client = _client(repo)
    exp_id = ensure_experiment(repo)
    (first,) = _stage_runs(client, exp_id)
    lock1 = _lock_md5s(repo, "prep")
    assert set(lock1) == {"prep.py", "data/in.csv", "data/raw"}
    assert lock1["data/raw"].endswith(".dir")
    assert _dep_tags(first) == lock1
    assert first.data.tags["dvc_stage"] == "prep"
    assert first.data.tags["git_commit"] == _git(repo, "rev-parse", "HEAD")
    assert first.data.params == {"prep.scale": "2"}
    assert first.data.metrics == {"n_files": 2.0}

    # Change the dir dep: dvc.lock still holds the old hashes while the stage runs.
    _git(repo, "add", "-A")
    _git(repo, "commit", "-qm", "lock")
    (repo / "data" / "raw" / "sub" / "z.txt").write_text("z\n")  # untracked by git
    dvc("repro")
    second = next(r for r in _stage_runs(client, exp_id) if r.info.run_id != first.info.run_id)
    lock2 = _lock_md5s(repo, "prep")
    assert lock2["data/raw"] != lock1["data/raw"]
    assert _dep_tags(second) == lock2
    assert second.data.metrics == {"n_files": 3.0}
    assert second.data.tags["git_dirty"] == "false"  # untracked z.txt doesn't count
    # In a multi-stage repro, later stages run after dvc.lock was rewritten; that
    # alone must not count as dirty.
    assert _git(repo, "status", "--porcelain", "--untracked-files=no") == "M dvc.lock"
    monkeypatch.chdir(repo / "data")
    assert tracking.lineage._git_tags()["git_dirty"] == "false"


def test_compute_dep_md5s_unknown_stage(tmp_path: Path) -> None:
    repo = _make_git_repo(tmp_path / "repo")
    subprocess.run([sys.executable, "-m", "dvc", "init", "-q"], cwd=repo, check=True)
    (repo / "dvc.yaml").write_text("stages:\n  a:\n    cmd: echo\n")
    with pytest.raises(LookupError):
        tracking.compute_dep_md5s("nope", repo)
    assert tracking.compute_dep_md5s("a", repo) == {}


_HOLD_RUN = textwrap.dedent("""
    import os, signal, sys, time
    from uam_pinn.pipeline.tracking import stage_run
    with stage_run(sys.argv[1], hash_deps=False) as run:
        print(run.run_id, flush=True)
        if sys.argv[2] == "kill":
            os.kill(os.getpid(), signal.SIGKILL)
        time.sleep(120)
""")


def test_a_stage_start_marks_runs_of_killed_processes_killed(monkeypatch: pytest.MonkeyPatch,
                                                             tmp_path: Path,
                                                             migrated_db: Path) -> None:
    """A SIGKILLed stage leaves its run RUNNING; the next stage of the workspace marks it
    KILLED. The run of a process that is still alive stays RUNNING."""
    repo = _make_git_repo(tmp_path / "repo", migrated_db)
    monkeypatch.chdir(repo)
    killed = subprocess.run([sys.executable, "-c", _HOLD_RUN, "victim", "kill"], cwd=repo,
                            capture_output=True, text=True, timeout=120)
    assert killed.returncode == -9, killed.stderr[-2000:]
    victim = killed.stdout.split()[0]
    client = _client(repo)
    assert client.get_run(victim).info.status == "RUNNING"  # what a SIGKILL leaves
    live = subprocess.Popen([sys.executable, "-c", _HOLD_RUN, "alive", "hold"], cwd=repo,
                            stdout=subprocess.PIPE, text=True)
    try:
        alive = live.stdout.readline().strip()  # its stage start already checked the DB
        with tracking.stage_run("next", hash_deps=False):
            pass
        assert client.get_run(victim).info.status == "KILLED"
        assert client.get_run(alive).info.status == "RUNNING"
        assert "process ended" in client.get_run(victim).data.tags["killed_reason"]
    finally:
        live.kill()
        live.wait(timeout=30)


def test_headline_goes_to_the_stage_run_and_its_parent_grouped_with_slashes(
        monkeypatch: pytest.MonkeyPatch, tmp_path: Path, migrated_db: Path) -> None:
    """The runs table shows a stage's headline on its own row and on the pipeline's parent
    row, with ``/``-grouped keys (the UI groups on ``/``); nothing dotted reaches MLflow."""
    from uam_pinn.pipeline import headline

    repo = _make_git_repo(tmp_path / "repo", migrated_db)
    monkeypatch.chdir(repo)
    detail = {"wall_time_s": 3.0, "splits": {"test": {"models": {"imm": {"horizons": {
        "5": {"pos_err_median_ft": 9.0, "n_diverged": 0}}}}}}}
    with stage_run("forecast") as run:
        headline.write_headline(repo / "reports", "forecast", detail, run)
        run.log_metrics({"splits.test.models.imm.horizons.0.5.nll": 1.5})
    client = _client(repo)
    own = client.get_run(run.run_id).data
    parent_id = own.tags["mlflow.parentRunId"]
    parent = client.get_run(parent_id).data
    expected = {"forecast/test/imm/median_ft_5s": 9.0, "forecast/wall_time_s": 3.0}
    assert parent.metrics == expected
    assert own.metrics == {**expected, "splits/test/models/imm/horizons/0.5/nll": 1.5}
    assert json.loads((repo / "reports" / "headline" / "forecast.json").read_text()) == {
        "test": {"imm": {"median_ft_5s": 9.0}}, "wall_time_s": 3.0}
