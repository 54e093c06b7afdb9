"""What a run records about where it came from: flattened params and metrics with MLflow's
limits applied, git tags and the md5 of every dependency as DVC hashes it."""
from __future__ import annotations

import contextlib
import dataclasses
import json
import logging
import os
import posixpath
import re
from collections.abc import Mapping
from typing import Any

from uam_pinn.serving.tracking_uri import _git

log = logging.getLogger(__name__)

# MLflow limits (mlflow/utils/validation.py); exceeding them makes log_batch raise.
_MAX_PARAM_VAL_LENGTH = 6000
_MAX_TAG_VAL_LENGTH = 8000
_MAX_PER_BATCH = 100
_INVALID_KEY_CHARS = re.compile(r"[^/\w.\- ]")

def _to_plain(obj: Any) -> Any:
    """Turns pydantic models and dataclasses into dicts (no other imports needed)."""
    if hasattr(obj, "model_dump"):
        return obj.model_dump(mode="json")
    if dataclasses.is_dataclass(obj) and not isinstance(obj, type):
        return dataclasses.asdict(obj)
    return obj


def _param_str(value: Any) -> str:
    value = _to_plain(value)
    if hasattr(value, "tolist"):  # numpy arrays / scalars
        value = value.tolist()
    if isinstance(value, (list, tuple, dict)):
        return json.dumps(value, default=str)  # round-trippable, unlike str()
    return str(value)


def flatten_params(params: Any, prefix: str = "") -> dict[str, str]:
    """Flattens nested params to ``{"section.key": "value"}`` (MLflow params are strings).

    Args:
        params: Mapping, pydantic model or dataclass, nested to any depth. Lists are
            not split up: each one becomes a JSON string.
        prefix: Key prefix (used when recursing).
    """
    out: dict[str, str] = {}
    for key, value in (_to_plain(params) or {}).items():
        name = f"{prefix}.{key}" if prefix else str(key)
        value = _to_plain(value)
        if isinstance(value, Mapping) and value:
            out.update(flatten_params(value, name))
        else:
            out[name] = _param_str(value)
    return out


def flatten_metrics(metrics: Mapping[str, Any], prefix: str = "") -> dict[str, float]:
    """Nested dict -> ``{"a.b.c": float}`` of its finite numbers (bools, strings, None and
    NaN/inf left out), for :meth:`StageRun.log_metrics`."""
    out: dict[str, float] = {}
    for k, v in metrics.items():
        key = f"{prefix}{k}"
        if isinstance(v, Mapping):
            out.update(flatten_metrics(v, key + "."))
        elif isinstance(v, (int, float)) and not isinstance(v, bool):
            if v == v and abs(v) != float("inf"):
                out[key] = float(v)
    return out


_DOT_NOT_IN_NUMBER = re.compile(r"(?<!\d)\.|\.(?!\d)")


def group_key(key: str) -> str:
    """``test.models.pinn.horizons.0.5.nll`` -> ``test/models/pinn/horizons/0.5/nll``: MLflow's
    UI groups metrics on ``/``; a dot between two digits (a horizon such as ``0.5``) stays."""
    return _DOT_NOT_IN_NUMBER.sub("/", key)


def _safe_key(key: str) -> str:
    """Turns a key into one MLflow accepts: only ``[/\\w.\\- ]`` chars, and no segment that
    normalizes away (``..``, ``.``, ``//``). Dep paths that climb up with ``..`` segments need this."""
    key = _INVALID_KEY_CHARS.sub("_", key)
    if posixpath.normpath(key) != key:
        key = "/".join(s if s not in ("", ".", "..") else s.replace(".", "_") or "_"
                       for s in key.split("/"))
    return key[:250]


# ---------------------------------------------------------------------- dvc / git
def _git_tags() -> dict[str, str]:
    tags: dict[str, str] = {}
    sha = _git(["rev-parse", "HEAD"])
    if sha is None:
        log.warning("tracking: not in a git repo (or no commit); git_commit tag skipped")
        return tags
    tags["git_commit"] = sha
    # dvc.lock is left out: `dvc repro` rewrites it after each stage, so otherwise every
    # stage after the first would be reported dirty. Untracked files are also ignored.
    status = _git(["status", "--porcelain", "--untracked-files=no", "--",
                   ":(top)", ":(top,exclude,glob)**/dvc.lock"])
    if status is not None:
        tags["git_dirty"] = str(bool(status)).lower()
    return tags


def compute_dep_md5s(
    stage: str, search_root: str | os.PathLike[str] | None = None
) -> dict[str, str]:
    """Hashes a stage's file/dir deps exactly as ``dvc.lock`` will record them.

    Args:
        stage: Stage name or DVC addressing (``train@0``, ``sub/dvc.yaml:train``), as
            in ``$DVC_STAGE``.
        search_root: Where to look for the DVC repo; default the cwd (under DVC that is
            the stage wdir, inside the repo copy DVC actually hashes), then ``$DVC_ROOT``.

    Returns:
        ``{dep path as written in dvc.yaml: md5}``; directory md5s end in ``.dir``.
        Params deps (recorded as values) and non-local/import deps are skipped.

    Raises:
        Exception: No DVC repo, stage not found or ambiguous, or a hashing error.
    """
    from dvc.dependency.param import ParamsDependency
    from dvc.exceptions import NotDvcRepoError
    from dvc.fs import LocalFileSystem
    from dvc.repo import Repo

    given = [search_root] if search_root is not None else [os.getcwd(), os.environ.get("DVC_ROOT")]
    starts = [os.fspath(p) for p in given if p]
    root: str | None = None
    for start in starts:
        with contextlib.suppress(NotDvcRepoError):
            root = Repo.find_root(start)
            break
    if root is None:
        raise NotDvcRepoError(f"no DVC repo at {starts}")

    path_hint, _, name = stage.rpartition(":")
    with Repo(root) as repo:
        # Matched by name instead of repo.stage.collect(addressing): DVC_STAGE is
        # relative to the cwd of the `dvc` process, and we don't know that cwd.
        cands = [s for s in repo.index.stages if getattr(s, "name", None) == name]
        if len(cands) > 1 and path_hint:
            hint = os.path.normpath(path_hint)
            cands = [s for s in cands if os.path.normpath(s.path).endswith(hint)] or cands
        if len(cands) > 1:
            cwd = os.path.realpath(os.getcwd())
            cands = [s for s in cands if os.path.realpath(s.wdir) == cwd] or cands
        if len(cands) != 1:
            raise LookupError(f"stage {stage!r}: {len(cands)} matches in {root}")
        out: dict[str, str] = {}
        for dep in cands[0].deps:
            if isinstance(dep, ParamsDependency) or not isinstance(dep.fs, LocalFileSystem):
                continue
            if hasattr(dep, "def_repo"):  # import deps (RepoDependency) record rev_lock
                continue
            # Same steps as Output.save(): a legacy md5-dos2unix entry whose content
            # changed is re-hashed as plain md5.
            dep.update_legacy_hash_name()
            out[dep.def_path] = dep.get_hash().value
        return out


