"""MLflow tracking for the pipeline stages (the only module that talks to MLflow).

Every ``stages/<name>.py`` wraps its work in :func:`stage_run`::

    from uam_pinn.tracking import stage_run

    with stage_run("train_pinn", params=params) as run:
        ...
        run.log_metrics({"val_rmse": rmse}, step=epoch)
        run.log_artifact("models/pinn")

Where runs go (``tracking_uri``): ``MLFLOW_TRACKING_URI`` if set, else
``sqlite:///<repo_root>/mlflow.db``. ``repo_root`` comes from ``DVC_ROOT``, which
``dvc repro`` sets for each stage command (``dvc/stage/run.py::prepare_kwargs``).
``dvc exp run --temp`` and queued experiments run the command in a copy under
``.dvc/tmp/exps/...``. That copy is a fresh git repository (made with
``DulwichRepo.init``, not a worktree), so ``git rev-parse --git-common-dir`` can't
find the original from there. DVC itself sets ``DVC_ROOT`` back to the *original* repo
(``queue/base.py``: "Override DVC_ROOT env var to point to the parent DVC repo"). I
checked this in dvc 3.67.1 with repro / exp run / --temp / --queue, so one DB gets
every run. Without ``DVC_ROOT`` we fall back to the git top level of the cwd, then the
cwd.

Dependency hashes (``dep_md5.<path>`` tags): while a stage runs, ``dvc.lock`` still
has the *previous* hashes. So we hash the deps ourselves with DVC's own code
(``Dependency.get_hash``: same ``dvc_data`` build, same ``.dvcignore``, same hash
name) on the repo that holds the cwd (the temp copy for temp experiments, since that
is what DVC hashes there). ``dvc repro`` has just hashed the deps to decide whether
to run the stage, so this mostly hits DVC's state cache and is quick.
"""

from __future__ import annotations

import contextlib
import dataclasses
import json
import logging
import os
import posixpath
import re
import subprocess
import sys
import time
from collections.abc import Callable, Iterator, Mapping
from pathlib import Path
from typing import TYPE_CHECKING, Any, TypeVar

if TYPE_CHECKING:  # heavy imports only for type checkers (mlflow alone takes ~1.4 s)
    from matplotlib.figure import Figure
    from mlflow.tracking import MlflowClient

__all__ = [
    "EXPERIMENT_NAME",
    "StageRun",
    "compute_dep_md5s",
    "ensure_experiment",
    "flatten_metrics",
    "flatten_params",
    "resolve_repo_root",
    "stage_run",
    "tracking_uri",
]

log = logging.getLogger(__name__)

EXPERIMENT_NAME = "uam-pinn"
DB_FILENAME = "mlflow.db"
ARTIFACTS_DIRNAME = "mlartifacts"
UI_BASE_URL = "http://127.0.0.1:5000"
# MLflow limits (mlflow/utils/validation.py); exceeding them makes log_batch raise.
_MAX_PARAM_VAL_LENGTH = 6000
_MAX_TAG_VAL_LENGTH = 8000
_MAX_PER_BATCH = 100
_INVALID_KEY_CHARS = re.compile(r"[^/\w.\- ]")

T = TypeVar("T")
_experiment_ids: dict[str, str] = {}  # tracking URI -> experiment id, per process


# --------------------------------------------------------------------------- paths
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


# ---------------------------------------------------------------- experiment / DB
def _is_transient(exc: BaseException) -> bool:
    """Tells whether an error comes from concurrent DB creation or writes, so a retry can fix it."""
    msg = f"{type(exc).__name__}: {exc}".lower()
    return any(
        s in msg
        for s in ("database is locked", "integrityerror", "unique constraint", "already exists")
    )


def _retry(fn: Callable[[], T], attempts: int = 8, delay: float = 0.1) -> T:
    """Calls ``fn``, retrying SQLite lock/race errors with exponential backoff."""
    for i in range(attempts):
        try:
            return fn()
        except Exception as exc:  # noqa: BLE001 - filtered by _is_transient
            if i == attempts - 1 or not _is_transient(exc):
                raise
            log.debug("MLflow DB busy (%s); retrying", exc)
            time.sleep(delay * 2**i)
    raise AssertionError("unreachable")


@contextlib.contextmanager
def _db_lock(db: Path | None) -> Iterator[None]:
    """Makes processes take turns creating the DB: concurrent Alembic migrations on one
    SQLite file fail ("table already exists", "database is locked"). Retries alone make
    the slow migration run more than once."""
    if db is None:
        yield
        return
    try:
        import fcntl
    except ImportError:  # non-POSIX: rely on _retry only
        yield
        return
    db.parent.mkdir(parents=True, exist_ok=True)
    with open(db.with_name(db.name + ".lock"), "w") as fh:
        fcntl.flock(fh, fcntl.LOCK_EX)
        try:
            yield
        finally:
            fcntl.flock(fh, fcntl.LOCK_UN)


def _create_db(db: Path) -> None:
    """Creates the SQLite DB with MLflow's schema under a temporary name, then renames it into
    place (call with the DB lock held). A process killed during the migrations (seconds, on
    the first stage of a fresh clone) so leaves no half-migrated DB, which MLflow could never
    open again ("table _alembic_tmp_experiments already exists"), only a temporary file that
    the next creation removes."""
    from mlflow.store.tracking.sqlalchemy_store import SqlAlchemyStore  # lazy, as _client

    for stale in db.parent.glob(f"{db.name}.creating-*"):  # left by a killed creator
        stale.unlink(missing_ok=True)
    tmp = db.with_name(f"{db.name}.creating-{os.getpid()}")
    store = SqlAlchemyStore(f"sqlite:///{tmp}", (db.parent / ARTIFACTS_DIRNAME).as_uri())
    store.engine.dispose()
    os.replace(tmp, db)


def _client(uri: str) -> MlflowClient:
    from mlflow.tracking import MlflowClient  # lazy: ~1.4 s import

    return MlflowClient(tracking_uri=uri)


def ensure_experiment(
    repo_root: str | os.PathLike[str] | None = None, uri: str | None = None
) -> str:
    """Creates the tracking DB (migrations take a few s) and the ``uam-pinn`` experiment.

    Call it once before starting parallel processes. Two processes may call it at the
    same time: a file lock next to the DB plus retries handle the race.

    Args:
        repo_root: See :func:`resolve_repo_root`.
        uri: Tracking URI; default :func:`tracking_uri` ``(repo_root)``.

    Returns:
        The experiment id.
    """
    uri = uri or tracking_uri(repo_root)
    if uri in _experiment_ids:
        return _experiment_ids[uri]
    db = _sqlite_path(uri)
    with _db_lock(db):
        if db is not None and db.name != ":memory:" and not db.exists():
            _create_db(db)
        client = _client(uri)

        def get_or_create() -> str:
            exp = client.get_experiment_by_name(EXPERIMENT_NAME)
            if exp is None:
                # Absolute artifact root next to the DB. MLflow's default ("./mlruns")
                # would resolve against whatever cwd created the experiment.
                art = (db.parent / ARTIFACTS_DIRNAME).as_uri() if db else None
                try:
                    return client.create_experiment(EXPERIMENT_NAME, artifact_location=art)
                except Exception:
                    exp = client.get_experiment_by_name(EXPERIMENT_NAME)  # lost a race?
                    if exp is None:
                        raise
            if exp.lifecycle_stage == "deleted":
                log.warning("Restoring deleted MLflow experiment %r", EXPERIMENT_NAME)
                client.restore_experiment(exp.experiment_id)
            return exp.experiment_id

        exp_id = _retry(get_or_create)
    _experiment_ids[uri] = exp_id
    return exp_id


# ------------------------------------------------------------------------- params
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


def _safe_key(key: str) -> str:
    """Turns a key into one MLflow accepts: only ``[/\\w.\\- ]`` chars, and no segment that
    normalizes away (``..``, ``.``, ``//``). Dep paths like ``../data`` need this."""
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


# --------------------------------------------------------------------------- run
class StageRun:
    """Handle to one active MLflow run; stage code only uses these methods."""

    def __init__(self, client: MlflowClient, run_id: str, experiment_id: str, stage: str,
                 uri: str) -> None:
        self.client = client  # escape hatch (e.g. model logging); prefer the methods
        self.run_id = run_id
        self.experiment_id = experiment_id
        self.stage = stage
        self.tracking_uri = uri

    @property
    def ui_url(self) -> str:
        """Experiment page in the classic (non-GenAI) view of the MLflow 3 UI."""
        base = self.tracking_uri if self.tracking_uri.startswith("http") else UI_BASE_URL
        return (f"{base.rstrip('/')}/#/experiments/{self.experiment_id}/runs"
                "?workflowType=machine_learning")

    def log_metrics(self, metrics: Mapping[str, float], step: int | None = None) -> None:
        """Logs all metrics at one timestamp (in batches, one DB transaction each)."""
        from mlflow.entities import Metric

        ts = int(time.time() * 1000)
        items = [Metric(_safe_key(k), float(v), ts, step or 0) for k, v in metrics.items()]
        for i in range(0, len(items), 1000):
            _retry(lambda b=items[i : i + 1000]: self.client.log_batch(self.run_id, metrics=b))

    def log_params(self, params: Any) -> None:
        """Logs (nested) params; see :func:`flatten_params`. Overly long values are cut
        short, and then the full params go to ``params.json``."""
        from mlflow.entities import Param

        flat, truncated = flatten_params(params), False
        items = []
        for k, v in flat.items():
            if len(v) > _MAX_PARAM_VAL_LENGTH:
                v, truncated = v[: _MAX_PARAM_VAL_LENGTH - 15] + "...[truncated]", True
            items.append(Param(_safe_key(k), v))
        for i in range(0, len(items), _MAX_PER_BATCH):
            b = items[i : i + _MAX_PER_BATCH]
            _retry(lambda b=b: self.client.log_batch(self.run_id, params=b))
        if truncated:
            log.warning("tracking: long param values truncated; full copy in params.json")
            self.log_dict(flat, "params.json")

    def set_tags(self, tags: Mapping[str, Any]) -> None:
        from mlflow.entities import RunTag

        items = [RunTag(_safe_key(k), str(v)[:_MAX_TAG_VAL_LENGTH]) for k, v in tags.items()]
        for i in range(0, len(items), _MAX_PER_BATCH):
            b = items[i : i + _MAX_PER_BATCH]
            _retry(lambda b=b: self.client.log_batch(self.run_id, tags=b))

    def log_artifact(self, path: str | os.PathLike[str], artifact_path: str | None = None) -> None:
        """Logs a file, or a directory (stored under its own name) into ``artifact_path``."""
        p = Path(path)
        if p.is_dir():
            dest = posixpath.join(artifact_path, p.name) if artifact_path else p.name
            self.client.log_artifacts(self.run_id, str(p), dest)
        else:
            self.client.log_artifact(self.run_id, str(p), artifact_path)

    def log_figure(self, fig: Figure, artifact_file: str) -> None:
        """Saves a matplotlib figure as ``artifact_file`` (extension picks the format)."""
        self.client.log_figure(self.run_id, fig, artifact_file)

    def log_dict(self, obj: Mapping[str, Any], artifact_file: str) -> None:
        """Logs a dict as ``.json`` or ``.yaml`` (extension decides)."""
        self.client.log_dict(self.run_id, dict(obj), artifact_file)

    def log_text(self, text: str, artifact_file: str) -> None:
        self.client.log_text(self.run_id, text, artifact_file)


def _default_tags() -> dict[str, str]:
    """The tags ``mlflow.start_run`` would add (user, source name/type, git). The client
    API doesn't add them, and the fluent API would mean global active-run state."""
    try:
        from mlflow.tracking.context.registry import resolve_tags

        return resolve_tags({})
    except Exception as exc:  # noqa: BLE001 - semi-private API; tags are optional
        log.debug("tracking: default MLflow tags unavailable: %s", exc)
        return {}


class TrackingUnavailable(RuntimeError):
    """MLflow tracking cannot be reached and ``tracking.required`` is true (one-line message)."""


class NullRun:
    """Stand-in for :class:`StageRun` when tracking is unreachable and not required: every
    logging call is a no-op, so the stage still writes all its DVC outputs."""

    run_id = None
    ui_url = ""

    def __init__(self, stage: str) -> None:
        self.stage = stage

    def __getattr__(self, name: str) -> Callable[..., None]:
        if name.startswith(("log_", "set_")):
            return lambda *args, **kwargs: None
        raise AttributeError(name)


@contextlib.contextmanager
def _probe_settings() -> Iterator[None]:
    """Fail fast while checking that tracking is reachable (MLflow's HTTP client would
    otherwise retry with backoff for minutes)."""
    saved = {k: os.environ.get(k) for k in ("MLFLOW_HTTP_REQUEST_MAX_RETRIES",
                                            "MLFLOW_HTTP_REQUEST_TIMEOUT")}
    os.environ["MLFLOW_HTTP_REQUEST_MAX_RETRIES"] = "0"
    os.environ["MLFLOW_HTTP_REQUEST_TIMEOUT"] = "5"
    try:
        yield
    finally:
        for k, v in saved.items():
            if v is None:
                os.environ.pop(k, None)
            else:
                os.environ[k] = v


_warned: set[str] = set()

#: Set to group stage runs under one pipeline by hand (e.g. in CI); otherwise derived from the
#: ``dvc repro`` / ``dvc exp run`` process that launched the stage.
PIPELINE_ENV = "UAM_PIPELINE_ID"


def pipeline_id() -> str:
    """Identifier shared by the stage runs of one pipeline execution.

    ``$UAM_PIPELINE_ID`` if set; else a hash of the pid and start time of the nearest ancestor
    ``dvc`` process (one ``dvc repro``, one ``dvc exp run``, or one queued experiment's
    executor); else (a stage run by hand) of this process.
    """
    if os.environ.get(PIPELINE_ENV):
        return os.environ[PIPELINE_ENV]
    import hashlib

    import psutil

    proc = psutil.Process()
    chosen = proc
    try:
        for parent in proc.parents():
            cmd = " ".join(parent.cmdline())
            if re.search(r"(^|[/\s])dvc(\.exe)?\s", cmd + " ") and " " in cmd:
                chosen = parent
                break
    except psutil.Error:
        pass
    key = f"{os.uname().nodename}:{chosen.pid}:{chosen.create_time():.3f}"
    return hashlib.sha256(key.encode()).hexdigest()[:12]


def _parent_run(client: MlflowClient, exp_id: str, pid: str, tags: Mapping[str, Any]) -> str:
    """The pipeline's parent run (created by its first stage), so the UI groups the stages."""
    found = _retry(lambda: client.search_runs(
        [exp_id], filter_string=f"tags.pipeline_id = '{pid}' and tags.pipeline_parent = 'true'",
        max_results=1))
    if found:
        return found[0].info.run_id
    name = f"pipeline {tags.get('dvc_exp_name') or pid}"
    keep = {k: str(v) for k, v in tags.items() if k in ("git_commit", "git_dirty",
                                                         "dvc_exp_name", "dvc_exp_baseline_rev")}
    run = _retry(lambda: client.create_run(exp_id, run_name=name, tags={
        **keep, "pipeline_id": pid, "pipeline_parent": "true"}))
    return run.info.run_id


def check_tracking(uri: str | None = None) -> str:
    """Experiment id at ``uri``, or :class:`TrackingUnavailable` with a one-line reason."""
    uri = uri or tracking_uri()
    try:
        with _probe_settings():
            return ensure_experiment(uri=uri)
    except Exception as exc:  # noqa: BLE001 - any failure means "unreachable" here
        first = (str(exc).strip().splitlines() or [type(exc).__name__])[0][:200]
        raise TrackingUnavailable(f"MLflow tracking at {uri} is unreachable ({first})") from None


@contextlib.contextmanager
def stage_run(
    stage: str,
    params: Any = None,
    repo_root: str | os.PathLike[str] | None = None,
    *,
    tags: Mapping[str, Any] | None = None,
    hash_deps: bool = True,
    run_name: str | None = None,
    required: bool = False,
) -> Iterator[StageRun | NullRun]:
    """Runs one MLflow run, named ``stage``, around a pipeline stage.

    Logs flattened ``params`` and these tags: ``git_commit``, ``git_dirty``,
    ``dvc_stage`` (``$DVC_STAGE`` or ``stage``), ``dvc_exp_name`` /
    ``dvc_exp_baseline_rev`` (under ``dvc exp run``) and ``dep_md5.<path>`` for each
    file/dir dep of the stage. If the git or DVC metadata can't be found, that only
    logs a warning. On exit it prints ``MLflow run <id> (<stage>): <ui_url>``. An
    exception marks the run FAILED (KeyboardInterrupt: KILLED) and propagates.

    Args:
        stage: Stage name as in dvc.yaml.
        params: The stage's params (nested mapping / pydantic model / dataclass).
        repo_root: Overrides where the DB lives (see :func:`resolve_repo_root`) and
            where the DVC repo is looked up. Leave None in stage scripts.
        tags: Extra tags.
        hash_deps: Set False to skip the ``dep_md5.*`` tags.
        run_name: Run name when a stage logs several runs (e.g. one per baseline model);
            defaults to ``stage``.
        required: params ``tracking.required``. If tracking is unreachable (bad URI, server
            down): True raises :class:`TrackingUnavailable` before the stage does any work;
            False warns once and yields a :class:`NullRun`, so outputs are still written.

    Yields:
        A :class:`StageRun` for logging metrics and artifacts.
    """
    uri = tracking_uri(repo_root)
    try:
        exp_id = check_tracking(uri)
    except TrackingUnavailable as exc:
        if required:
            raise TrackingUnavailable(f"{exc}; tracking.required is true") from None
        if uri not in _warned:
            log.warning("tracking: %s; continuing without MLflow logging "
                        "(set tracking.required: true to fail instead)", exc)
            print(f"warning: {exc}; the stage runs without MLflow logging", file=sys.stderr)
            _warned.add(uri)
        yield NullRun(stage)
        return
    client = _client(uri)
    dvc_stage = os.environ.get("DVC_STAGE") or stage
    all_tags: dict[str, Any] = {**_git_tags(), "dvc_stage": dvc_stage}
    for env, tag in (("DVC_EXP_NAME", "dvc_exp_name"),
                     ("DVC_EXP_BASELINE_REV", "dvc_exp_baseline_rev")):
        if os.environ.get(env):
            all_tags[tag] = os.environ[env]
    if hash_deps:
        t0 = time.perf_counter()
        try:
            md5s = compute_dep_md5s(dvc_stage, repo_root)
            all_tags.update({f"dep_md5.{p}": h for p, h in md5s.items()})
            log.debug("tracking: hashed %d deps in %.2f s", len(md5s), time.perf_counter() - t0)
        except Exception as exc:  # noqa: BLE001 - metadata must never fail the stage
            log.warning("tracking: dep_md5 tags skipped for %r: %s", dvc_stage, exc)
    all_tags.update(tags or {})
    pid = pipeline_id()
    all_tags["pipeline_id"] = pid
    try:
        all_tags["mlflow.parentRunId"] = _parent_run(client, exp_id, pid, all_tags)
    except Exception as exc:  # noqa: BLE001 - grouping is metadata; never fail the stage
        log.warning("tracking: no pipeline parent run: %s", exc)

    created = _retry(lambda: client.create_run(exp_id, tags=_default_tags(),
                                                  run_name=run_name or stage))
    run = StageRun(client, created.info.run_id, exp_id, stage, uri)
    status = "FAILED"
    try:
        run.set_tags(all_tags)
        if params is not None:
            run.log_params(params)
        yield run
        status = "FINISHED"
    except KeyboardInterrupt:
        status = "KILLED"
        raise
    finally:
        try:
            _retry(lambda: client.set_terminated(run.run_id, status=status))
            parent = all_tags.get("mlflow.parentRunId")
            if parent:  # the parent spans its stages: its end time moves with the last one
                _retry(lambda: client.set_terminated(parent, status=status))
        except Exception as exc:  # noqa: BLE001 - don't mask the stage's own outcome
            log.warning("tracking: could not end run %s as %s: %s", run.run_id, status, exc)
        print(f"MLflow run {run.run_id} ({run_name or stage}): {run.ui_url}", file=sys.stdout,
              flush=True)
