"""The MLflow tracking DB: created once (atomically, under a lock), retried on SQLite's
transient errors, and the experiment every stage logs to."""
from __future__ import annotations

import contextlib
import logging
import os
import time
from collections.abc import Callable, Iterator
from pathlib import Path
from typing import TYPE_CHECKING, TypeVar

if TYPE_CHECKING:  # heavy imports only for type checkers (mlflow alone takes ~1.4 s)
    from mlflow.tracking import MlflowClient


from uam_pinn.errors import UserError
from uam_pinn.serving.tracking_uri import (
    ARTIFACTS_DIRNAME,
    EXPERIMENT_NAME,
    _sqlite_path,
    tracking_uri,
)

log = logging.getLogger(__name__)


T = TypeVar("T")
_experiment_ids: dict[str, str] = {}  # tracking URI -> experiment id, per process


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


class TrackingDBError(UserError, RuntimeError):
    """The tracking DB file exists but is no MLflow DB (corrupt, or a SQLite file of another
    schema). Unlike an unreachable server this stops the stage, whatever ``tracking.required``
    says: logging on would either fail on every call or write into someone else's DB."""


#: Tables every MLflow tracking DB has (``alembic_version`` marks a migrated MLflow schema).
MLFLOW_TABLES = ("alembic_version", "experiments", "runs", "metrics", "params", "tags")
_SQLITE_MAGIC = b"SQLite format 3\x00"


def check_db_file(db: Path) -> None:
    """Raise :class:`TrackingDBError` (one line naming the file and the fix) when ``db`` exists
    but is not an MLflow tracking DB. Read-only: the file is never modified. A missing or
    empty file passes (it is created on first use)."""
    import sqlite3

    try:
        if not db.is_file() or db.stat().st_size == 0:
            return
        with open(db, "rb") as fh:
            head = fh.read(len(_SQLITE_MAGIC))
    except OSError:
        return  # unreadable: reported by MLflow as unreachable
    fix = (f"move it away (mv {db} {db}.bad) so the next stage creates a fresh one, or point "
           "MLFLOW_TRACKING_URI at the right DB")
    if head != _SQLITE_MAGIC:
        raise TrackingDBError(f"{db}: not an MLflow tracking DB (not a SQLite file: corrupt or "
                              f"overwritten); {fix}")
    try:
        con = sqlite3.connect(f"{db.resolve().as_uri()}?mode=ro", uri=True)
        try:
            tables = {r[0] for r in con.execute(
                "SELECT name FROM sqlite_master WHERE type = 'table'")}
        finally:
            con.close()
    except sqlite3.DatabaseError as err:
        raise TrackingDBError(f"{db}: not an MLflow tracking DB (SQLite cannot read it: "
                              f"{err}); {fix}") from None
    missing = [t for t in MLFLOW_TABLES if t not in tables]
    if missing:
        shown = ", ".join(sorted(tables)[:6]) or "none"
        raise TrackingDBError(f"{db}: not an MLflow tracking DB (a SQLite file of another "
                              f"schema: no table {', '.join(missing)}; its tables: {shown}); {fix}")


def _create_db(db: Path) -> None:
    """Creates the SQLite DB with MLflow's schema under a temporary name, then renames it into
    place (call with the DB lock held). A process killed during the migrations (seconds, on
    the first stage of a fresh clone) so leaves no half-migrated DB, which MLflow could never
    open again ("table _alembic_tmp_experiments already exists"), only a temporary file that
    the next creation removes."""
    from mlflow.store.tracking.sqlalchemy_store import (
        SqlAlchemyStore,  # lazy, as _client
    )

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
    if db is not None:
        check_db_file(db)  # before the lock: refusing must write nothing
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


