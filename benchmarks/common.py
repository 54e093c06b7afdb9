"""Shared by the benchmark scripts: measuring a command, machine description, the results file."""

from __future__ import annotations

import contextlib
import datetime as dt_
import hashlib
import os
import platform
import signal
import socket
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import psutil
import requests

ROOT = Path(__file__).resolve().parents[1]


def machine() -> str:
    """Date, CPU, core count, memory and Python of this machine, one line."""
    mem = psutil.virtual_memory().total / 2**30
    return (f"{dt_.datetime.now().isoformat(timespec='seconds')}, "
            f"{platform.processor() or platform.machine()}, {os.cpu_count()} CPUs, "
            f"{mem:.0f} GiB, python {platform.python_version()}")


def md5(path: Path) -> str:
    """Hex md5 of the file's bytes (read whole)."""
    return hashlib.md5(path.read_bytes()).hexdigest()


def git_commit(dirty: bool = False) -> str:
    """The repository's commit: ``git rev-parse --short HEAD``, or with ``dirty``
    ``git describe --always --dirty`` (``-dirty`` appended for uncommitted changes);
    "unknown" without git or outside a work tree."""
    cmd = (["git", "describe", "--always", "--dirty"] if dirty
           else ["git", "rev-parse", "--short", "HEAD"])
    try:
        return subprocess.run(cmd, cwd=ROOT, text=True, capture_output=True,
                              check=True).stdout.strip()
    except (OSError, subprocess.CalledProcessError):
        return "unknown"


def provenance(data_dir: Path, splits, t0: float) -> dict:
    """Where an analysis table's numbers come from: the commit (``-dirty`` for uncommitted
    changes), this machine, the date, the first 12 hex digits of each split's parquet md5 and
    the seconds since ``t0`` (``time.perf_counter``)."""
    return {"commit": git_commit(dirty=True), "machine": machine(),
            "when": time.strftime("%Y-%m-%d"),
            "data_md5": {s: md5(Path(data_dir) / f"{s}.parquet")[:12] for s in splits},
            "seconds": time.perf_counter() - t0}


def measure(cmd: list[str], cwd: Path, env: dict[str, str] | None = None) -> tuple[float, float]:
    """Run ``cmd``; return (wall s, peak summed RSS of it and its children in GiB).

    Raises RuntimeError (with the tail of stderr) if it fails."""
    err = tempfile.TemporaryFile()
    t0 = time.perf_counter()
    proc = subprocess.Popen(cmd, cwd=cwd, env=env, stdout=subprocess.DEVNULL, stderr=err)
    peak, root = 0.0, psutil.Process(proc.pid)
    while proc.poll() is None:
        try:
            procs = [root] + root.children(recursive=True)
            peak = max(peak, sum(p.memory_info().rss for p in procs if p.is_running()))
        except psutil.Error:
            pass
        time.sleep(0.2)
    wall = time.perf_counter() - t0
    if proc.returncode != 0:
        err.seek(0)
        tail = err.read().decode(errors="replace")[-2000:]
        raise RuntimeError(f"{' '.join(cmd)} failed ({proc.returncode}):\n{tail}")
    return wall, peak / 2**30


def update_section(path: Path, name: str, body: str) -> None:
    """Replace the ``name`` section (between HTML comment markers) of the benchmark file."""
    start, end = f"<!-- {name}:start -->", f"<!-- {name}:end -->"
    text = path.read_text() if path.exists() else "# Benchmarks\n\nRecorded by `benchmarks/`.\n"
    block = f"{start}\n{body.rstrip()}\n{end}"
    if start in text:
        text = text[:text.index(start)] + block + text[text.index(end) + len(end):]
    else:
        text = text.rstrip() + "\n\n" + block + "\n"
    path.write_text(text)


@contextlib.contextmanager
def scoring_server(model_uri: str, tracking_uri: str, log_path: Path):
    """``mlflow models serve --env-manager local`` of ``model_uri`` on a free 127.0.0.1 port
    (its output in ``log_path``); yields ``(url, session)`` once ``/ping`` answers (up to
    120 s), a keep-alive ``requests.Session``; the server's process group is stopped on exit."""
    with _server_process(lambda port: [
            str(Path(sys.executable).parent / "mlflow"), "models", "serve", "-m", model_uri,
            "--env-manager", "local", "-h", "127.0.0.1", "-p", str(port)],
            {**os.environ, "MLFLOW_TRACKING_URI": tracking_uri}, log_path) as served:
        yield served


@contextlib.contextmanager
def uam_pinn_server(model_ref: str | Path, log_path: Path):
    """``uam-pinn serve --model model_ref`` (our own server, ``uam_pinn.serving.server``) on a
    free 127.0.0.1 port, as :func:`scoring_server`."""
    with _server_process(lambda port: [
            sys.executable, "-m", "uam_pinn.serving.cli", "serve", "--model", str(model_ref),
            "--host", "127.0.0.1", "--port", str(port)], dict(os.environ), log_path) as served:
        yield served


@contextlib.contextmanager
def _server_process(command, env: dict, log_path: Path):
    """The server ``command(port)`` on a free port: ``(url, session)`` once ``/ping`` answers."""
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        port = s.getsockname()[1]
    with open(log_path, "w") as log:
        proc = subprocess.Popen(command(port), stdout=log, stderr=subprocess.STDOUT,
                                start_new_session=True, env=env)
    url = f"http://127.0.0.1:{port}"
    try:
        session = requests.Session()
        for _ in range(240):
            try:
                if session.get(f"{url}/ping", timeout=1).status_code == 200:
                    break
            except requests.ConnectionError:
                pass
            time.sleep(0.5)
        else:
            raise RuntimeError(f"server did not start: {log_path.read_text()[-2000:]}")
        yield url, session
    finally:
        os.killpg(proc.pid, signal.SIGTERM)
        proc.wait(timeout=30)
