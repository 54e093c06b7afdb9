"""The Ray executor on a real local Ray instance: the simulate stage and the train_pinn stage
give the same bytes as the local executor, and without Ray the stage says how to get it.

The local-executor reference is the smoke pipeline (tests/pipeline.py: the real ``dvc repro``
of dvc.yaml on tiny params, ``ensemble.workers: 1``, ``train.threads: 1``); here the same
stage commands run with ``executor: ray`` on the same params and inputs, writing to a temp
folder, and their outputs are compared with the smoke run's md5s. One Ray instance is started
per stage run (``ray_address: null``), as a user without a cluster gets it.
"""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path
from typing import Any

import pytest
import yaml
from pipeline import _ok, md5_file

pytest.importorskip("ray", reason="Ray is an optional extra: pip install -e '.[ray]'")

pytestmark = [pytest.mark.slow, pytest.mark.timeout(1200)]


@pytest.fixture(scope="module")
def runs(smoke: dict[str, Any], tmp_path_factory) -> dict[str, Any]:
    """The simulate and train_pinn stages of the smoke copy's params with executor: ray (in
    its frozen copy: the smoke workspace as its repro left it)."""
    _ok(smoke["repro"])
    root, env = smoke["frozen"], dict(smoke["frozen_env"])
    tmp = tmp_path_factory.mktemp("ray")
    env["MLFLOW_TRACKING_URI"] = f"sqlite:///{tmp}/mlflow.db"
    params = yaml.safe_load((root / "params.yaml").read_text())
    params["simulate"]["executor"] = params["ensemble"]["executor"] = "ray"
    params_path = tmp / "params.yaml"
    params_path.write_text(yaml.safe_dump(params, sort_keys=False))
    py = [sys.executable]
    sim = subprocess.run(py + [str(root / "stages/simulate.py"), "--params", str(params_path),
                               "--out-dir", str(tmp / "raw"), "--reports-dir", str(tmp / "rep")],
                         cwd=root, env=env, capture_output=True, text=True, timeout=600)
    _ok(sim)
    train = subprocess.run(py + [str(root / "stages/train_pinn.py"), "--params", str(params_path),
                                 "--data-dir", str(root / "data/processed"), "--out-dir",
                                 str(tmp / "pinn"), "--reports-dir", str(tmp / "rep"),
                                 "--checkpoint-dir", str(tmp / "ckpt")],
                           cwd=root, env=env, capture_output=True, text=True, timeout=600)
    _ok(train)
    return {"tmp": tmp, "env": env, "params": params_path, "smoke": smoke, "root": root,
            "simulate_log": sim.stdout + sim.stderr, "train_log": train.stdout + train.stderr}


def test_simulate_on_ray_writes_the_same_bytes_as_local(runs: dict[str, Any]) -> None:
    snap = runs["smoke"]["snapshot"]["md5"]
    for name in ("segments.parquet", "ood.parquet"):
        assert md5_file(runs["tmp"] / "raw" / name) == snap[f"data/raw/{name}"], name
    # it really ran on Ray (the smoke params give 2 training chunks -> 2 tasks)
    assert "Started a local Ray instance" in runs["simulate_log"]


def test_train_pinn_on_ray_gives_the_same_weights_as_local(runs: dict[str, Any]) -> None:
    snap = runs["smoke"]["snapshot"]["md5"]
    local = sorted(k for k in snap if k.startswith("models/pinn/shard_"))
    assert len(local) == 2, local  # smoke params: 2 shards
    assert sorted(f"models/pinn/{p.name}" for p in (runs["tmp"] / "pinn").glob("shard_*")) == local
    for rel in local:
        assert md5_file(runs["tmp"] / "pinn" / Path(rel).name) == snap[rel], rel
    assert "Started a local Ray instance" in runs["train_log"]


def test_without_ray_the_stage_says_how_to_install_it_and_writes_nothing(
        runs: dict[str, Any], tmp_path: Path) -> None:
    """Ray hidden from the import system (as in an environment without the extra)."""
    out = tmp_path / "raw"
    code = ("import runpy, sys; sys.modules['ray'] = None; "
            f"sys.argv = ['simulate.py', '--params', {str(runs['params'])!r}, "
            f"'--out-dir', {str(out)!r}, '--reports-dir', {str(tmp_path / 'rep')!r}]; "
            f"runpy.run_path({str(runs['root'] / 'stages' / 'simulate.py')!r}, run_name='__main__')")
    res = subprocess.run([sys.executable, "-c", code], env=runs["env"], capture_output=True,
                         text=True, timeout=120)
    assert res.returncode != 0
    lines = [line for line in res.stderr.strip().splitlines() if line.strip()]
    assert "pip install -e '.[ray]'" in lines[-1] and "simulate.executor" in lines[-1], lines
    assert "Traceback" not in res.stderr
    assert not out.exists() or not list(out.rglob("*.parquet"))
