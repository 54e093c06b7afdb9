"""MLflow tracking for the pipeline stages (the only module that talks to MLflow).

Every ``stages/<name>.py`` wraps its work in :func:`stage_run`::

    from uam_pinn.pipeline.tracking import stage_run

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

from uam_pinn.pipeline.tracking.db import TrackingDBError, ensure_experiment
from uam_pinn.pipeline.tracking.lineage import (
    compute_dep_md5s,
    flatten_metrics,
    flatten_params,
)
from uam_pinn.pipeline.tracking.run import (
    NullRun,
    StageRun,
    TrackingUnavailable,
    check_tracking,
    pipeline_id,
    stage_run,
)
from uam_pinn.serving.tracking_uri import (
    EXPERIMENT_NAME,
    resolve_repo_root,
    tracking_uri,
)

__all__ = [
    "EXPERIMENT_NAME",
    "NullRun",
    "StageRun",
    "TrackingDBError",
    "TrackingUnavailable",
    "check_tracking",
    "compute_dep_md5s",
    "ensure_experiment",
    "flatten_metrics",
    "flatten_params",
    "pipeline_id",
    "resolve_repo_root",
    "stage_run",
    "tracking_uri",
]
