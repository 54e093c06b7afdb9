"""Runs the real commands (a stage script, the ``uam-pinn`` CLI) in child processes that start
warm: each child is forked from one server process (the standard library's ``forkserver``) that
has already imported torch, pandas, MLflow and the project, so a command costs its own work,
not ~7 s of interpreter start-up and imports.

What the command does is unchanged: it runs as ``__main__`` from its file, with its argv, its
working directory and exactly the given environment, in its own process; its exit status is
Python's (``SystemExit`` code, 1 and a traceback on an uncaught exception), its stdout and
stderr are captured from the process's file descriptors 1 and 2. The server never runs a torch
operation, opens a database or starts a thread, so a fork inherits no thread pool or
connection. What differs from ``subprocess.run([sys.executable, script, ...])``: modules are
imported before the environment is set (settings read at import time, such as
``OMP_NUM_THREADS``, come from the server's start: ``SERVER_ENV``), and ``sys.path`` is the
test process's with the script's folder first (Python puts that folder first too).
``test_warm.py`` runs commands both ways and compares them.
"""

from __future__ import annotations

import atexit
import multiprocessing
import os
import runpy
import subprocess
import sys
import tempfile
import traceback
from collections.abc import Mapping, Sequence
from pathlib import Path
from unittest import mock

#: Imported once by the server before any fork (the stage scripts' heavy dependencies).
PRELOAD = (
    "numpy", "pandas", "pyarrow.parquet", "torch", "matplotlib.pyplot", "scipy.stats",
    "mlflow", "mlflow.tracking", "mlflow.store.tracking.sqlalchemy_store",
    "mlflow.store.model_registry.sqlalchemy_store", "dvc.repo", "uam_pinn.pipeline.params",
    "uam_pinn.pipeline.tracking", "uam_pinn.pipeline.train_config", "uam_pinn.training.ensemble",
    "uam_pinn.evaluation", "uam_pinn.serving", "warm",
)
#: Environment of the server while it imports (thread counts are fixed at import).
SERVER_ENV = {"OMP_NUM_THREADS": "1", "MKL_NUM_THREADS": "1"}

_context: multiprocessing.context.ForkServerContext | None = None

#: OS threads of the process when this module was imported: in the server that is after every
#: other ``PRELOAD`` module (this one comes last), so a library that starts a thread on import
#: shows here (a fork keeps only the forking thread, whose locks the others may hold).
THREADS_AT_IMPORT = len(os.listdir("/proc/self/task"))


def _ctx() -> multiprocessing.context.ForkServerContext:
    """The forkserver context, its server started with ``SERVER_ENV`` on first use."""
    global _context
    if _context is None:
        ctx = multiprocessing.get_context("forkserver")
        ctx.set_forkserver_preload(list(PRELOAD))
        from multiprocessing import forkserver

        with mock.patch.dict(os.environ, SERVER_ENV):  # the server inherits it, we keep ours
            forkserver.ensure_running()
        _context = ctx
    return _context


def _exit_code(code: object) -> int:
    """Python's exit status for ``SystemExit(code)`` (a message is printed, status 1)."""
    if code is None:
        return 0
    if isinstance(code, int):
        return code & 0xFF
    print(code, file=sys.stderr)
    return 1


def _child(argv: Sequence[str], cwd: str, env: Mapping[str, str], out: str, err: str) -> None:
    """In the forked child: become ``python argv[0] argv[1:]`` in ``cwd`` with ``env``."""
    for fd, path in ((1, out), (2, err)):
        f = os.open(path, os.O_WRONLY | os.O_CREAT | os.O_TRUNC, 0o644)
        os.dup2(f, fd)
        os.close(f)
    os.chdir(cwd)
    os.environ.clear()
    os.environ.update(env)
    script = os.path.abspath(argv[0])
    sys.argv = [script, *argv[1:]]
    sys.path[0:0] = [os.path.dirname(script)]
    code = 0
    try:
        runpy.run_path(script, run_name="__main__")
    except SystemExit as exc:
        code = _exit_code(exc.code)
    except BaseException:  # noqa: BLE001 - as the interpreter: traceback, status 1
        traceback.print_exc()
        code = 1
    try:
        atexit._run_exitfuncs()
    finally:
        for stream in (sys.stdout, sys.stderr):
            try:
                stream.flush()
            except Exception:  # noqa: BLE001 - a closed stream must not change the status
                pass
        os._exit(code)


def run(argv: Sequence[str | os.PathLike[str]], *, cwd: str | os.PathLike[str],
        env: Mapping[str, str], timeout: float = 300) -> subprocess.CompletedProcess[str]:
    """Runs ``python argv[0] argv[1:]`` warm; the result as :func:`subprocess.run` gives it
    (``args`` = ``[sys.executable, *argv]``, text stdout and stderr)."""
    argv = [os.fspath(a) for a in argv]
    with tempfile.TemporaryDirectory(prefix="warm-") as tmp:
        out, err = os.path.join(tmp, "stdout"), os.path.join(tmp, "stderr")
        proc = _ctx().Process(target=_child, args=(argv, os.fspath(cwd), dict(env), out, err))
        proc.start()
        proc.join(timeout)
        if proc.exitcode is None:
            proc.kill()
            proc.join()
            raise subprocess.TimeoutExpired([sys.executable, *argv], timeout)
        return subprocess.CompletedProcess(  # a signal: its negative number, as subprocess
            [sys.executable, *argv], proc.exitcode, Path(out).read_text(errors="replace"),
            Path(err).read_text(errors="replace"))

