"""Bring the tracking store level with ``dvc.lock``: a run for every stage and the current
model in the registry, after any ``dvc repro`` (fresh clone, partial rerun, pulled workspace).

DVC skips a stage whose dependencies hash as ``dvc.lock`` records, but MLflow's DB is state
outside git and the DVC cache: on a fresh clone the skipped stages (evaluate, register) have
no run and the registry is empty. ``missing_stages`` finds, for each stage of the lock, whether
a finished run with the lock's dependency hashes (its ``dep_md5.*`` tags) exists;
``restore_stage_run`` logs one from the stage's committed outputs (params from the lock,
metrics files, small report files), tagged ``restored=true``. The register stage's side effect
(a registry version and the champion alias) is redone by running the stage itself again, which
registers idempotently (the same files reuse their version).
"""

from __future__ import annotations

import json
import logging
import math
from collections.abc import Mapping
from pathlib import Path
from typing import Any

from uam_pinn.pipeline.headline import mlflow_keys
from uam_pinn.pipeline.tracking.db import _client, _retry, ensure_experiment
from uam_pinn.pipeline.tracking.lineage import _safe_key, flatten_metrics
from uam_pinn.pipeline.tracking.run import stage_run

log = logging.getLogger(__name__)

#: Report files up to this size are logged as artifacts of a restored run.
MAX_ARTIFACT_BYTES = 5_000_000


def _entries(items: list[Any]) -> list[tuple[str, dict]]:
    out = []
    for item in items or []:
        if isinstance(item, Mapping):
            path, opts = next(iter(item.items()))
            out.append((path, dict(opts or {})))
        else:
            out.append((item, {}))
    return out


def lock_dep_md5s(lock_stage: Mapping[str, Any]) -> dict[str, str]:
    """``{dep path: md5}`` of a ``dvc.lock`` stage entry (what ``dep_md5.*`` tags hold)."""
    return {d["path"]: d["md5"] for d in lock_stage.get("deps", []) if "md5" in d}


def has_run(runs: list[Any], md5s: Mapping[str, str]) -> bool:
    """True when one of ``runs`` (MLflow Run objects) carries all of ``md5s`` as tags."""
    want = {f"dep_md5.{_safe_key(p)}": h for p, h in md5s.items()}
    return any(all(r.data.tags.get(k) == h for k, h in want.items()) for r in runs)


def missing_stages(lock: Mapping[str, Any], uri: str, skip: tuple[str, ...] = ()) -> list[str]:
    """Stages of ``lock`` without a finished run for their current dependency hashes."""
    client = _client(uri)
    exp_id = ensure_experiment(uri=uri)
    missing = []
    for name, entry in (lock.get("stages") or {}).items():
        if name in skip:
            continue
        runs = _retry(lambda n=name: client.search_runs(
            [exp_id], filter_string=f"tags.dvc_stage = '{n}' and attributes.status = 'FINISHED'",
            max_results=1000))
        if not has_run(runs, lock_dep_md5s(entry)):
            missing.append(name)
    return missing


def restore_stage_run(name: str, lock_stage: Mapping[str, Any], yaml_stage: Mapping[str, Any],
                      root: Path) -> list[str]:
    """Log a ``restored`` run for stage ``name`` from its committed outputs; returns the files
    logged as artifacts. Outputs missing from the workspace are skipped with a warning."""
    params: dict[str, Any] = {}
    for values in (lock_stage.get("params") or {}).values():
        params.update(values)
    tags = {"dvc_stage": name, "restored": "true",
            **{f"dep_md5.{p}": h for p, h in lock_dep_md5s(lock_stage).items()}}
    logged = []
    with stage_run(name, params, root, tags=tags, hash_deps=False,
                   run_name=f"{name} (restored)") as run:
        for path, _ in _entries(yaml_stage.get("metrics")):
            f = root / path
            if f.is_file():
                flat = flatten_metrics(json.loads(f.read_text(encoding="utf-8")))
                run.log_headline(mlflow_keys(name, flat))
        for path, opts in _entries(yaml_stage.get("outs")) + _entries(yaml_stage.get("metrics")):
            f = root / path
            if opts.get("cache", True) and path not in dict(_entries(yaml_stage.get("metrics"))):
                continue  # data and models stay in the DVC cache
            if not f.is_file():
                log.warning("restore: %s of stage %s is missing; not logged", path, name)
                continue
            if f.stat().st_size <= MAX_ARTIFACT_BYTES:
                run.log_artifact(f, str(Path(path).parent))
                logged.append(path)
    return logged


def _register_needed(uri: str, model_dir: Path, forecaster: bool = False) -> bool:
    """True when the registry lacks the model files of ``model_dir`` or a champion (of the
    ensemble, or with ``forecaster`` of the forecaster)."""
    from mlflow.exceptions import MlflowException
    from mlflow.tracking import MlflowClient

    from uam_pinn.serving import registry

    kind = registry.FORECASTER if forecaster else registry.ENSEMBLE
    version = registry.find_version(uri, registry.model_digest(model_dir), kind)
    if version is None:
        return True
    client = MlflowClient(uri)
    try:
        client.get_model_version_by_alias(kind.name, registry.CHAMPION)
    except MlflowException:
        # No champion: rerunning register promotes these files only if they have a finite
        # score (a forecaster scored without a 5 s horizon never does; asking again each
        # sync would only add register runs).
        score = client.get_model_version(kind.name, str(version)).tags.get(kind.metric, "nan")
        try:
            return math.isfinite(float(score))
        except ValueError:
            return False
    return False


def _option(cmd: list[str], name: str) -> str | None:
    return cmd[cmd.index(name) + 1] if name in cmd and cmd.index(name) + 1 < len(cmd) else None


def sync(root: Path, uri: str, *, self_stage: str, register_stage: str = "register") -> dict:
    """Restore the runs ``dvc.lock`` (at ``root``) has and the DB lacks; re-run the register
    stage's command (into a scratch output, tagged restored) when its run is missing or the
    registry lacks the current model or a champion. Returns what was done."""
    import os
    import shlex
    import subprocess
    import sys
    import tempfile

    import yaml

    lock_path, yaml_path = root / "dvc.lock", root / "dvc.yaml"
    if not lock_path.is_file():
        raise ValueError(f"{lock_path}: not found; run `dvc repro` first")
    lock = yaml.safe_load(lock_path.read_text(encoding="utf-8")) or {}
    stages = (yaml.safe_load(yaml_path.read_text(encoding="utf-8")) or {}).get("stages", {})
    missing = missing_stages(lock, uri, skip=(self_stage,))
    restored = {}
    for name in missing:
        if name == register_stage or name not in stages:
            continue
        restored[name] = restore_stage_run(name, lock["stages"][name], stages[name], root)
    registered = False
    reg = stages.get(register_stage)
    if reg is not None and register_stage in (lock.get("stages") or {}):
        cmd = shlex.split(reg["cmd"])
        model_dir = _option(cmd, "--model-dir")
        fc_dir = _option(cmd, "--forecaster-dir")
        if (register_stage in missing
                or (model_dir is not None and _register_needed(uri, root / model_dir))
                or (fc_dir is not None and _register_needed(uri, root / fc_dir, True))):
            with tempfile.TemporaryDirectory() as tmp:
                out = _option(cmd, "--out")
                if out is not None:  # the stage's own output stays as DVC recorded it
                    cmd[cmd.index("--out") + 1] = str(Path(tmp) / Path(out).name)
                if cmd and cmd[0] in ("python", "python3"):
                    cmd[0] = sys.executable
                env = {**os.environ, "DVC_STAGE": register_stage, "MLFLOW_TRACKING_URI": uri}
                done = subprocess.run(cmd + ["--restored"], cwd=root, env=env, text=True,
                                      capture_output=True)
                if done.returncode != 0:
                    last = (done.stderr.strip().splitlines() or ["no output"])[-1]
                    raise RuntimeError(f"re-running stage {register_stage} failed: {last}")
                print(done.stdout.strip())
            registered = True
    return {"restored": restored, "registered": registered, "missing": missing}
