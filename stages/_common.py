"""Shared CLI plumbing for the stage scripts: one-line errors and exit codes."""

from __future__ import annotations

import sys
from typing import Callable

from uam_pinn.io import OutputError
from uam_pinn.params import ParamsError
from uam_pinn.tracking import TrackingUnavailable


def run_cli(main: Callable[[list[str] | None], int], argv: list[str] | None = None) -> int:
    """Run a stage's ``main``; known user errors print one line on stderr and exit 2."""
    try:
        return main(argv)
    except (ParamsError, OutputError, ValueError, FileNotFoundError, TrackingUnavailable) as err:
        print(f"error: {err}", file=sys.stderr)
        return 2
