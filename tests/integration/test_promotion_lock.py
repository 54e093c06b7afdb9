"""Champion promotion (issue 20): the read-compare-move of the ``champion`` alias runs under one
lock across processes, and scores are compared only between versions scored on the same test
data.

The race test runs two real promotions in two processes against one SQLite MLflow DB. Each
process sleeps right after reading the current champion (a hook on the MLflow client), the
worse one longer: without a lock both read "no champion", both move the alias and the worse
one, writing last, wins.
"""

from __future__ import annotations

import json
import subprocess
import sys
import textwrap
import time
from pathlib import Path

import pytest

from uam_pinn.serving import registry

CHILD = textwrap.dedent("""
    import json, pathlib, sys, time
    from mlflow.tracking import MlflowClient
    from uam_pinn.serving import registry

    uri, run_id, digest, score, delay, go = sys.argv[1:7]
    original = MlflowClient.get_model_version_by_alias

    def slow_read(self, *args, **kwargs):
        try:
            return original(self, *args, **kwargs)
        finally:
            time.sleep(float(delay))  # widen the window between read and move

    MlflowClient.get_model_version_by_alias = slow_read
    while not pathlib.Path(go).exists():
        time.sleep(0.005)
    decision = registry.register_and_promote(None, uri, float(score), run_id, digest)
    print(json.dumps(decision))
""")


def _setup(tmp_path: Path, scores: list[float], data: list[str | None] | None = None
           ) -> tuple[str, list[str], list[str]]:
    """A SQLite MLflow DB with ``n`` runs and ``n`` registered versions (no artifacts needed:
    each version is found by its model-files digest, as a rerun of ``register`` finds it).
    Each version carries its score tag, as ``register`` writes it. Returns the URI, the run ids
    and the digests."""
    from mlflow.tracking import MlflowClient

    uri = f"sqlite:///{tmp_path / 'mlflow.db'}"
    client = MlflowClient(uri)
    exp = client.create_experiment("uam-pinn", artifact_location=(tmp_path / "art").as_uri())
    client.create_registered_model(registry.REGISTERED_NAME)
    runs, digests = [], []
    for i, score in enumerate(scores):
        tags = {}
        if data is not None and data[i] is not None:
            tags["dep_md5.data/processed/test.parquet"] = data[i]
        run = client.create_run(exp, tags=tags).info.run_id
        (tmp_path / f"m{i}").mkdir()
        v = client.create_model_version(registry.REGISTERED_NAME,
                                        (tmp_path / f"m{i}").as_uri(), run_id=run)
        digest = f"{i:064d}"
        client.set_model_version_tag(registry.REGISTERED_NAME, v.version, registry.DIGEST_TAG,
                                     digest)
        client.set_model_version_tag(registry.REGISTERED_NAME, v.version,
                                     registry.DECIDING_METRIC, repr(score))
        runs.append(run)
        digests.append(digest)
    return uri, runs, digests


def _champion(uri: str) -> int:
    from mlflow.tracking import MlflowClient

    return int(MlflowClient(uri).get_model_version_by_alias(
        registry.REGISTERED_NAME, registry.CHAMPION).version)


def test_two_concurrent_promotions_end_with_the_better_one_as_champion(
        tmp_path: Path, subprocess_env) -> None:
    uri, runs, digests = _setup(tmp_path, [-2.0, -1.0])
    go = tmp_path / "go"
    # version 1: better score, short pause; version 2: worse score, long pause
    args = [(runs[0], digests[0], "-2.0", "1.5"), (runs[1], digests[1], "-1.0", "4.0")]
    procs = [subprocess.Popen([sys.executable, "-c", CHILD, uri, *a, str(go)],
                              stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
                              env=subprocess_env(MLFLOW_TRACKING_URI=uri))
             for a in args]
    time.sleep(6.0)  # both have imported MLflow and wait for the start signal
    go.write_text("go")
    outs = [p.communicate(timeout=120) for p in procs]
    for p, (out, err) in zip(procs, outs):
        assert p.returncode == 0, err[-3000:]
    decisions = [json.loads(out.strip().splitlines()[-1]) for out, _ in outs]
    assert _champion(uri) == 1, decisions
    # the worse one either saw the better champion, or moved first and was then beaten
    assert decisions[0]["promoted"] is True, decisions


def test_scores_on_other_test_data_are_not_compared(tmp_path: Path) -> None:
    """Champion v1 scored -5 on test data A; v2 scores -1 on test data B. Before, v2 was
    refused for not beating -5 (a number from other data)."""
    uri, runs, digests = _setup(tmp_path, [-5.0, -1.0, -0.5], data=["a" * 32, "b" * 32, "b" * 32])
    first = registry.register_and_promote(None, uri, -5.0, runs[0], digests[0])
    assert first["promoted"] is True and _champion(uri) == 1
    second = registry.register_and_promote(None, uri, -1.0, runs[1], digests[1])
    assert second["promoted"] is True, second
    assert _champion(uri) == 2
    assert "other test data" in second["reason"], second["reason"]
    # on the same test data the scores are compared again: -0.5 does not beat v2's -1
    third = registry.register_and_promote(None, uri, -0.5, runs[2], digests[2])
    assert third["promoted"] is False and _champion(uri) == 2, third
    assert "does not beat champion v2" in third["reason"], third["reason"]


def test_champion_on_other_data_is_beaten_only_by_the_best_on_this_data(tmp_path: Path) -> None:
    """v1 (data A) and v2 (data B, -3) were registered; the alias was put back on v1 by hand.
    v3 on data B at -2 is not promoted: v2 did better on the same data."""
    from mlflow.tracking import MlflowClient

    uri, runs, digests = _setup(tmp_path, [-1.0, -3.0, -2.0], data=["a" * 32, "b" * 32, "b" * 32])
    registry.register_and_promote(None, uri, -1.0, runs[0], digests[0])
    registry.register_and_promote(None, uri, -3.0, runs[1], digests[1])
    assert _champion(uri) == 2
    MlflowClient(uri).set_registered_model_alias(registry.REGISTERED_NAME, registry.CHAMPION, "1")
    third = registry.register_and_promote(None, uri, -2.0, runs[2], digests[2])
    assert third["promoted"] is False and _champion(uri) == 1, third
    assert "does not beat v2" in third["reason"], third["reason"]


def test_rerun_on_the_champion_files_reports_it_as_the_champion(tmp_path: Path) -> None:
    """A second register run on v1's files (the same digest) finds v1, which is the champion:
    the decision says so. MLflow returns versions as int and the lookup by digest gave a
    str; compared, they never matched and a rerun reported v1 as not the champion."""
    uri, runs, digests = _setup(tmp_path, [-5.0])
    first = registry.register_and_promote(None, uri, -5.0, runs[0], digests[0])
    assert first["promoted"] is True and first["is_champion"] is True
    again = registry.register_and_promote(None, uri, -5.0, runs[0], digests[0])
    assert again["registered_version"] == 1 and again["champion_version"] == 1, again
    assert again["is_champion"] is True and again["promoted"] is False, again
    assert again["reason"] == ("same model files as v1, not registered again; "
                               "v1 is the champion already"), again["reason"]
    assert _champion(uri) == 1


def test_lock_file_sits_next_to_the_db(tmp_path: Path) -> None:
    uri = f"sqlite:///{tmp_path / 'mlflow.db'}"
    with registry.registry_lock(uri) as path:
        assert path == tmp_path / "mlflow.db.registry.lock"
        from filelock import FileLock, Timeout

        with pytest.raises(Timeout):  # held: another process (or handle) must wait
            FileLock(str(path), timeout=0.2).acquire()
