"""Where MLflow runs and models live: the tracking URI of this repository.

``MLFLOW_TRACKING_URI`` if set, else ``sqlite:///<repo_root>/mlflow.db``, where ``repo_root``
comes from ``DVC_ROOT`` (set by ``dvc repro`` and, pointing back at the original repository, by
``dvc exp run --temp`` / queued experiments), then the git top level of the cwd, then the cwd.
Shared by the pipeline's tracking and the model loaders (which resolve ``models:/`` URIs
against the same DB).
"""
from __future__ import annotations

import os
import subprocess
from pathlib import Path
from typing import TYPE_CHECKING

if TYPE_CHECKING:  # heavy imports only for type checkers (mlflow alone takes ~1.4 s)
    pass


EXPERIMENT_NAME = "uam-pinn"
DB_FILENAME = "mlflow.db"
ARTIFACTS_DIRNAME = "mlartifacts"


def _git(args: list[str], cwd: Path | str | None = None) -> str | None:
    """Runs ``git <args>`` and returns stripped stdout, or None if git is missing or fails."""
    try:
        res = subprocess.run(
            ["git", *args], cwd=cwd, capture_output=True, text=True, timeout=10, check=False
        )
    except (OSError, subprocess.SubprocessError):
        return None
    return res.stdout.strip() if res.returncode == 0 else None


def resolve_repo_root(repo_root: str | os.PathLike[str] | None = None) -> Path:
    """Returns the directory that holds the shared ``mlflow.db``.

    Args:
        repo_root: Explicit root; wins over everything. Stage scripts should leave it None.
            A path derived from ``__file__`` would point into a temp experiment copy,
            and that copy gets deleted.

    Returns:
        Absolute path: ``repo_root`` > ``$DVC_ROOT`` > git top level of cwd > cwd.
    """
    if repo_root is not None:
        return Path(repo_root).resolve()
    if os.environ.get("DVC_ROOT"):
        return Path(os.environ["DVC_ROOT"]).resolve()
    top = _git(["rev-parse", "--show-toplevel"])
    return Path(top).resolve() if top else Path.cwd().resolve()


def tracking_uri(repo_root: str | os.PathLike[str] | None = None) -> str:
    """Returns ``$MLFLOW_TRACKING_URI`` or ``sqlite:///<abs repo root>/mlflow.db``."""
    env = os.environ.get("MLFLOW_TRACKING_URI")
    if env:
        return env
    # Always an absolute path: each stage runs in its own wdir, so a relative sqlite
    # path would give each stage its own DB.
    return f"sqlite:///{(resolve_repo_root(repo_root) / DB_FILENAME).as_posix()}"


def _sqlite_path(uri: str) -> Path | None:
    """Returns the absolute DB file of a ``sqlite:///`` URI, or None if it isn't one."""
    if not uri.startswith("sqlite:///"):
        return None
    return Path(uri[len("sqlite:///") :].split("?", 1)[0]).resolve()


