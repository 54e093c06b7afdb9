"""A stage's MLflow run: ``stage_run`` (a context manager), the parent pipeline run, and the
null run used when tracking is unreachable and not required."""
from __future__ import annotations

import contextlib
import logging
import os
import posixpath
import re
import sys
import time
from collections.abc import Callable, Iterator, Mapping
from pathlib import Path
from typing import TYPE_CHECKING, Any

if TYPE_CHECKING:  # heavy imports only for type checkers (mlflow alone takes ~1.4 s)
    from matplotlib.figure import Figure
    from mlflow.tracking import MlflowClient


from uam_pinn.errors import UserError
from uam_pinn.pipeline.tracking.db import (
    TrackingDBError,
    _client,
    _retry,
    ensure_experiment,
)
from uam_pinn.pipeline.tracking.lineage import (
    _MAX_PARAM_VAL_LENGTH,
    _MAX_PER_BATCH,
    _MAX_TAG_VAL_LENGTH,
    _git_tags,
    _safe_key,
    compute_dep_md5s,
    flatten_params,
    group_key,
)
from uam_pinn.serving.tracking_uri import _sqlite_path, resolve_repo_root, tracking_uri

log = logging.getLogger(__name__)

UI_BASE_URL = "http://127.0.0.1:5000"

class StageRun:
    """Handle to one active MLflow run; stage code only uses these methods."""

    def __init__(self, client: MlflowClient, run_id: str, experiment_id: str, stage: str,
                 uri: str) -> None:
        self.client = client  # escape hatch (e.g. model logging); prefer the methods
        self.run_id = run_id
        self.experiment_id = experiment_id
        self.stage = stage
        self.tracking_uri = uri
        self.parent_run_id: str | None = None  # the pipeline's parent run, when there is one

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
        items = [Metric(_safe_key(group_key(k)), float(v), ts, step or 0)
                 for k, v in metrics.items()]
        for i in range(0, len(items), 1000):
            _retry(lambda b=items[i : i + 1000]: self.client.log_batch(self.run_id, metrics=b))

    def log_headline(self, metrics: Mapping[str, float]) -> None:
        """Logs the stage's headline metrics (``pipeline.headline``) to this run and to the
        pipeline's parent run, so the runs table shows them on both rows."""
        self.log_metrics(metrics)
        if self.parent_run_id:
            from mlflow.entities import Metric

            ts = int(time.time() * 1000)
            items = [Metric(_safe_key(group_key(k)), float(v), ts, 0) for k, v in metrics.items()]
            _retry(lambda: self.client.log_batch(self.parent_run_id, metrics=items))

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

    def log_dataset(self, path: str | os.PathLike[str], context: str) -> None:
        """Logs a Parquet file as a dataset input of this run (the run's Datasets column).

        Name: the file name; source: its path relative to the repo (``local``); digest: the
        file's md5, which is what ``dvc.lock`` records for it; schema (MLflow ColSpec) and
        profile (``num_rows``, ``num_elements``) from the Parquet footer, so the rows are never
        read. ``context`` is the input's ``mlflow.data.context`` tag (``training``,
        ``validation``, ``evaluation``, ...). A file that cannot be read as Parquet is skipped
        with a warning: metadata never fails the stage."""
        import json

        from mlflow.entities import Dataset, DatasetInput, InputTag
        from mlflow.utils.mlflow_tags import MLFLOW_DATASET_CONTEXT

        p = Path(path)
        try:
            import pyarrow.parquet as pq

            meta = pq.read_metadata(p)
            schema = _colspec_json(meta.schema.to_arrow_schema())
            digest = _md5_file(p)
        except Exception as exc:  # noqa: BLE001 - any unreadable file: skip, don't fail
            log.warning("tracking: dataset %s not logged: %s", p, exc)
            return
        profile = {"num_rows": meta.num_rows, "num_elements": meta.num_rows * meta.num_columns}
        dataset = Dataset(name=p.name, digest=digest, source_type="local",
                          source=json.dumps({"uri": _repo_relative(p)}), schema=schema,
                          profile=json.dumps(profile))
        item = DatasetInput(dataset, [InputTag(MLFLOW_DATASET_CONTEXT, context)])
        _retry(lambda: self.client.log_inputs(self.run_id, datasets=[item]))

    def log_shard_losses(self, shard: int, epoch: int, losses: Mapping[str, float]) -> None:
        """One shard's losses of one epoch as ``live/shard_KKK/<loss>`` at step = epoch: the
        ``on_epoch`` of ``training.ensemble.train_ensemble``, so curves grow while it trains
        (the UI groups keys on "/")."""
        self.log_metrics({f"live/shard_{shard:03d}/{k}": v for k, v in losses.items()},
                         step=epoch)


#: Arrow type ids -> MLflow column types (``mlflow.types.DataType``); others map to string.
_ARROW_TO_MLFLOW = {"bool": "boolean", "int8": "integer", "int16": "integer",
                    "int32": "integer", "uint8": "integer", "uint16": "integer",
                    "int64": "long", "uint32": "long", "uint64": "long", "halffloat": "float",
                    "float": "float", "double": "double", "string": "string",
                    "large_string": "string", "binary": "binary", "large_binary": "binary"}


def _colspec_json(schema: Any) -> str:
    """An Arrow schema as MLflow's dataset schema JSON (``{"mlflow_colspec": [...]}``)."""
    import json

    import pyarrow as pa
    from mlflow.types import DataType
    from mlflow.types.schema import ColSpec, Schema

    cols = []
    for field in schema:
        t = field.type.value_type if pa.types.is_dictionary(field.type) else field.type
        if pa.types.is_timestamp(t) or pa.types.is_date(t):
            name = "datetime"
        else:
            name = _ARROW_TO_MLFLOW.get(str(t), "string")
        cols.append(ColSpec(DataType[name], field.name))
    return json.dumps({"mlflow_colspec": Schema(cols).to_dict()})


def _md5_file(path: Path) -> str:
    import hashlib

    h = hashlib.md5()
    with open(path, "rb") as f:
        while block := f.read(1 << 20):
            h.update(block)
    return h.hexdigest()


def _repo_relative(path: Path) -> str:
    """``path`` relative to the cwd (a stage's wdir: the repo or DVC's experiment copy of it)
    or else to the repo root; absolute when it is under neither."""
    p = path.resolve()
    for base in (Path.cwd().resolve(), resolve_repo_root()):
        if p.is_relative_to(base):
            return p.relative_to(base).as_posix()
    return p.as_posix()


def _default_tags() -> dict[str, str]:
    """The tags ``mlflow.start_run`` would add (user, source name/type, git). The client
    API doesn't add them, and the fluent API would mean global active-run state."""
    try:
        from mlflow.tracking.context.registry import resolve_tags

        return resolve_tags({})
    except Exception as exc:  # noqa: BLE001 - semi-private API; tags are optional
        log.debug("tracking: default MLflow tags unavailable: %s", exc)
        return {}


class TrackingUnavailable(UserError, RuntimeError):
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
    """Experiment id at ``uri``, or :class:`TrackingUnavailable` with a one-line reason.

    A local DB file that is corrupt or of another schema raises
    :class:`~uam_pinn.pipeline.tracking.db.TrackingDBError` instead: that is bad input to fix,
    not a server that may come back, so it is never downgraded to a warning."""
    uri = uri or tracking_uri()
    try:
        with _probe_settings():
            return ensure_experiment(uri=uri)
    except TrackingDBError:
        raise
    except Exception as exc:  # noqa: BLE001 - any other failure means "unreachable" here
        first = (str(exc).strip().splitlines() or [type(exc).__name__])[0][:200]
        db = _sqlite_path(uri)
        if db is not None and any(s in str(exc).lower() for s in
                                  ("file is not a database", "disk image is malformed")):
            raise TrackingDBError(f"{db}: not an MLflow tracking DB (SQLite: {first}); move it "
                                  f"away (mv {db} {db}.bad) so the next stage creates a fresh "
                                  "one, or point MLFLOW_TRACKING_URI at the right DB") from None
        raise TrackingUnavailable(f"MLflow tracking at {uri} is unreachable ({first})") from None


def _process_tags() -> dict[str, str]:
    """Who runs this stage: host, pid and the process's start time (a pid can be reused)."""
    import psutil

    me = psutil.Process()
    return {"host": os.uname().nodename, "pid": str(me.pid),
            "pid_start": f"{me.create_time():.3f}"}


def _alive(pid: str, started: str) -> bool:
    import psutil

    try:
        return f"{psutil.Process(int(pid)).create_time():.3f}" == started
    except (psutil.Error, ValueError):
        return False


def mark_dead_runs_killed(client: MlflowClient, exp_id: str, workspace: str) -> list[str]:
    """Runs of ``workspace`` on this host left RUNNING by a process that no longer exists (a
    SIGKILLed stage) are marked KILLED; returns their ids. Runs of live processes, of other
    hosts or of other workspaces are left alone."""
    host = os.uname().nodename
    found = _retry(lambda: client.search_runs(
        [exp_id], filter_string=f"attributes.status = 'RUNNING' and tags.host = '{host}' and "
                                f"tags.workspace = '{workspace}'", max_results=1000))
    killed = []
    for r in found:
        tags = r.data.tags
        if "pid" in tags and not _alive(tags["pid"], tags.get("pid_start", "")):
            _retry(lambda r=r: client.set_terminated(r.info.run_id, status="KILLED"))
            _retry(lambda r=r: client.set_tag(r.info.run_id, "killed_reason",
                                              "its process ended without closing the run"))
            killed.append(r.info.run_id)
    return killed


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
    workspace = str(resolve_repo_root(repo_root))
    try:
        gone = mark_dead_runs_killed(client, exp_id, workspace)
        if gone:
            log.warning("tracking: %d run(s) of a killed process marked KILLED", len(gone))
    except Exception as exc:  # noqa: BLE001 - housekeeping must never fail the stage
        log.warning("tracking: could not check for runs of killed processes: %s", exc)
    dvc_stage = os.environ.get("DVC_STAGE") or stage
    all_tags: dict[str, Any] = {**_git_tags(), "dvc_stage": dvc_stage, "workspace": workspace,
                                **_process_tags()}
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
    run.parent_run_id = all_tags.get("mlflow.parentRunId")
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

