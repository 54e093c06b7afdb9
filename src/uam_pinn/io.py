"""Atomic output writing: a killed stage never leaves a file that looks complete.

Every writer goes to a temporary file in the destination's directory and ``os.replace``-s it
over the destination only once it is complete (same file system, so the rename is atomic).
Errors name the path that failed.
"""

from __future__ import annotations

import contextlib
import json
import os
import tempfile
from pathlib import Path
from typing import Any, Iterator

from uam_pinn.errors import UserError


class OutputError(UserError, OSError):
    """An output path that cannot be written (permission, disk full, ...)."""


def _umask() -> int:
    mask = os.umask(0o022)
    os.umask(mask)
    return mask


#: Mode of a finished output: what ``open(path, "w")`` gives (``mkstemp`` alone makes 0600).
_FILE_MODE = 0o666 & ~_umask()


@contextlib.contextmanager
def atomic_path(dest: str | Path, suffix: str = "") -> Iterator[Path]:
    """Yield a temporary path next to ``dest``; move it onto ``dest`` if the block succeeds."""
    dest = Path(dest)
    try:
        dest.parent.mkdir(parents=True, exist_ok=True)
        fd, tmp = tempfile.mkstemp(prefix=f".{dest.name}.", suffix=suffix + ".tmp", dir=dest.parent)
        try:
            os.fchmod(fd, _FILE_MODE)
        finally:
            os.close(fd)
    except OSError as err:
        raise OutputError(f"cannot write {dest}: {err.strerror or err}") from None
    tmp_path = Path(tmp)
    try:
        yield tmp_path
        os.replace(tmp_path, dest)
    except OSError as err:
        tmp_path.unlink(missing_ok=True)
        raise OutputError(f"cannot write {dest}: {err.strerror or err}") from None
    except BaseException:
        tmp_path.unlink(missing_ok=True)
        raise


def write_text(dest: str | Path, text: str) -> None:
    """Write a text file atomically."""
    with atomic_path(dest) as tmp:
        tmp.write_text(text, encoding="utf-8")


def write_json(dest: str | Path, obj: Any) -> None:
    """Write JSON (sorted keys, 2-space indent) atomically."""
    write_text(dest, json.dumps(obj, indent=2, sort_keys=True) + "\n")


def save_figure(fig: Any, dest: str | Path, dpi: int = 120) -> None:
    """Save a matplotlib figure as PNG atomically (metadata stripped so bytes are reproducible)."""
    with atomic_path(dest, suffix=".png") as tmp:
        fig.savefig(tmp, dpi=dpi, format="png", metadata={"Software": None})
