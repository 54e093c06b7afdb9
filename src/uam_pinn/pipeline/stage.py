"""The stage scripts' CLI wrapper: one-line errors and exit codes, and (under DVC) a copy of
dvc.lock as DVC left it before the stage (``pipeline.lockfile``)."""

from __future__ import annotations

import sys
from typing import Callable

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
