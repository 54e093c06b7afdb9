"""The stage scripts' CLI wrapper: one-line errors and exit codes, and (under DVC) a copy of
dvc.lock as DVC left it before the stage (``pipeline.lockfile``)."""

from __future__ import annotations

import atexit
import os
import sys
import threading
from typing import Callable, NoReturn

from uam_pinn.errors import UserError
from uam_pinn.io import OutputError
from uam_pinn.pipeline.lockfile import keep_last_good


def _one_line(err: BaseException) -> str:
    """The error as one line; an ``OSError`` from the system names its path first."""
    if isinstance(err, OSError) and not isinstance(err, OutputError) and err.filename is not None:
        where = f"{err.filename} -> {err.filename2}" if err.filename2 is not None else err.filename
        text = f"{where}: {err.strerror or err}"
    else:
        text = str(err) or type(err).__name__
    return " ".join(line.strip() for line in text.splitlines() if line.strip())


def _close_progress_bars() -> None:
    """Close the progress bars a failed stage left open, so its error starts a line of its own."""
    tqdm = getattr(sys.modules.get("tqdm"), "tqdm", None)
    for bar in list(getattr(tqdm, "_instances", None) or ()):
        bar.close()


def run_cli(main: Callable[[list[str] | None], int], argv: list[str] | None = None) -> int:
    """Run a stage's ``main``; user errors (``UserError``, and the ``ValueError`` of bad
    values) print one line on stderr and exit 2.

    Any ``OSError`` (permission denied, disk full, a file where a folder should be, on an input
    or an output path) is one of them: the line names the path and the system's reason.
    Run by DVC, it first saves dvc.lock's last complete copy (``lockfile.keep_last_good``).
    """
    keep_last_good()
    try:
        return main(argv)
    except (UserError, OSError, ValueError) as err:
        _close_progress_bars()
        print(f"error: {_one_line(err)}", file=sys.stderr)
        return 2


def exit_process(code: int) -> NoReturn:
    """End a stage process with exit status ``code``, skipping the interpreter's teardown.

    When a stage's ``main`` returns, its outputs are written and closed (``uam_pinn.io`` writes
    atomically; the MLflow calls are synchronous). What a normal exit still does then is tear
    down the modules of torch, MLflow, pandas and scikit-learn one object at a time: about
    0.5 s per stage process on a quiet 2-core VM (a smoke ``dvc repro`` of 17 stages took 166 s
    with it, 158 s without), several seconds on a busy one. This runs
    the parts of an exit that matter, in the interpreter's order (the other threads are joined,
    with the executors' shutdown hooks; the ``atexit`` handlers run: logging's flush, MLflow's,
    multiprocessing's, ``weakref.finalize``), flushes stdout and stderr, then ``os._exit``.
    Under a profiler or a tracer (``python -m cProfile``, a debugger), which report at the
    teardown, it is a plain ``sys.exit``.
    """
    if sys.getprofile() is not None or sys.gettrace() is not None:
        sys.exit(code)
    shutdown = getattr(threading, "_shutdown", None)  # what Py_Finalize calls first
    if shutdown is not None:
        shutdown()
    atexit._run_exitfuncs()
    for stream in (sys.stdout, sys.stderr):
        try:
            stream.flush()
        except (OSError, ValueError):  # a closed pipe: nothing left to say
            pass
    os._exit(code)
