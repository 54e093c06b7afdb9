"""Pipeline plumbing for the DVC stages: params validation, MLflow tracking (DB, lineage,
stage runs), executors (local processes, Ray) and the stage CLI wrapper.

The top of the library: may import every other package; only ``stages/`` (and this package)
import it.
"""
