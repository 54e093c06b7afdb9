"""``StageRun.log_dataset``: Parquet files as MLflow dataset inputs, against a real SQLite DB.

Name, digest (the md5 DVC records), source (path relative to the repo), schema and row count
come back through ``MlflowClient.get_run(...).inputs``; the rows themselves are never read.
"""

from __future__ import annotations

import json
import logging
import shutil
from pathlib import Path

import numpy as np
import pandas as pd
import pyarrow as pa
import pyarrow.parquet as pq
import pytest
from dvc_data.hashfile.hash import file_md5

from uam_pinn.pipeline import tracking

_ENV_VARS = ("MLFLOW_TRACKING_URI", "DVC_ROOT", "DVC_STAGE", "DVC_EXP_NAME",
             "DVC_EXP_BASELINE_REV")
N_ROWS = 257  # over several row groups: the count is summed from the footer


@pytest.fixture(scope="module")
def migrated_db(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """An MLflow DB with its migrations applied once; each test gets a copy."""
    from mlflow.tracking import MlflowClient

    db = tmp_path_factory.mktemp("template") / "mlflow.db"
    MlflowClient(f"sqlite:///{db}").search_experiments()
    return db


@pytest.fixture
def repo(monkeypatch: pytest.MonkeyPatch, tmp_path: Path, migrated_db: Path) -> Path:
    for var in _ENV_VARS:
        monkeypatch.delenv(var, raising=False)
    root = tmp_path / "repo"
    (root / "data" / "processed").mkdir(parents=True)
    shutil.copy(migrated_db, root / "mlflow.db")
    monkeypatch.chdir(root)
    monkeypatch.setenv("MLFLOW_TRACKING_URI", f"sqlite:///{root / 'mlflow.db'}")
    return root


def _write_parquet(path: Path, seed: int) -> Path:
    rng = np.random.default_rng(seed)
    df = pd.DataFrame({"segment_id": np.repeat(np.arange(3), [100, 100, N_ROWS - 200]),
                       "t": rng.normal(size=N_ROWS),
                       "x": rng.normal(size=N_ROWS).astype(np.float32),
                       "regime": rng.choice(["hover", "cruise"], N_ROWS),
                       "flag": rng.random(N_ROWS) > 0.5,
                       "n": rng.integers(0, 9, N_ROWS).astype(np.int32)})
    pq.write_table(pa.Table.from_pandas(df, preserve_index=False), path, row_group_size=100)
    return path


def _client():
    from mlflow.tracking import MlflowClient

    return MlflowClient(tracking.tracking_uri())


def test_log_dataset_round_trips_name_digest_source_rows_schema(
        repo: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    train = _write_parquet(repo / "data" / "processed" / "train.parquet", 1)
    test = _write_parquet(repo / "data" / "processed" / "test.parquet", 2)

    def refuse(*args, **kwargs):
        raise AssertionError("log_dataset read the rows")

    # only the footer is read: reading the table (pandas or pyarrow) would fail here
    with tracking.stage_run("train_pinn", hash_deps=False) as run, monkeypatch.context() as m:
        m.setattr(pd, "read_parquet", refuse)
        m.setattr(pq, "read_table", refuse)
        m.setattr(pq.ParquetFile, "read", refuse)
        m.setattr(pq.ParquetFile, "iter_batches", refuse)
        run.log_dataset(train, "training")
        run.log_dataset(Path("data/processed/test.parquet"), "evaluation")  # relative
    inputs = _client().get_run(run.run_id).inputs.dataset_inputs
    got = {d.dataset.name: d for d in inputs}
    assert set(got) == {"train.parquet", "test.parquet"}
    for path, context in ((train, "training"), (test, "evaluation")):
        item = got[path.name]
        ds = item.dataset
        assert ds.digest == file_md5(str(path))  # DVC's own md5 of the file
        assert ds.source_type == "local"
        assert json.loads(ds.source) == {"uri": f"data/processed/{path.name}"}
        profile = json.loads(ds.profile)
        assert profile["num_rows"] == N_ROWS and profile["num_elements"] == N_ROWS * 6
        cols = {c["name"]: c["type"] for c in json.loads(ds.schema)["mlflow_colspec"]}
        assert cols == {"segment_id": "long", "t": "double", "x": "float",
                        "regime": "string", "flag": "boolean", "n": "integer"}
        assert {t.key: t.value for t in item.tags} == {"mlflow.data.context": context}
    assert got["train.parquet"].dataset.digest != got["test.parquet"].dataset.digest


def test_log_dataset_skips_an_unreadable_file_and_is_a_no_op_without_tracking(
        repo: Path, caplog: pytest.LogCaptureFixture) -> None:
    bad = repo / "data" / "processed" / "val.parquet"
    bad.write_bytes(b"not a parquet file")
    with (caplog.at_level(logging.WARNING, logger="uam_pinn.pipeline.tracking"),
          tracking.stage_run("train_forecaster", hash_deps=False) as run):
        run.log_dataset(bad, "validation")
        run.log_dataset(repo / "data" / "missing.parquet", "validation")
    assert _client().get_run(run.run_id).inputs.dataset_inputs == []
    assert caplog.text.count("not logged") == 2
    good = _write_parquet(repo / "data" / "processed" / "train.parquet", 3)
    assert tracking.NullRun("train_pinn").log_dataset(good, "training") is None
