"""Shared by the benchmark scripts: measuring a command, machine description, the results file."""

from __future__ import annotations

import datetime as dt_
import hashlib
import os
import platform
import subprocess
import tempfile
import time
from pathlib import Path

import psutil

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
