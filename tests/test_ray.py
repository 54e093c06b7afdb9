"""The Ray executor on a real local Ray instance: the simulate stage and the train_pinn stage
give the same bytes as the local executor, and without Ray the stage says how to get it.

One Ray instance is started per stage run (``ray_address: null``), as a user without a
cluster gets it.
"""

from __future__ import annotations

import hashlib
import json
import subprocess
import sys
from pathlib import Path
from typing import Any

import pytest

pytest.importorskip("ray", reason="Ray is an optional extra: pip install -e '.[ray]'")

pytestmark = [pytest.mark.slow, pytest.mark.timeout(400)]

ENSEMBLE = {"members": 4, "shards": 2, "workers": 1}
TRAIN = {"epochs": 2, "batch_size": 64, "stride": 20, "n_segments": 6, "threads": 1}
MODEL = {"hidden": [16, 16]}


def _md5(path: Path) -> str:
    return hashlib.md5(path.read_bytes()).hexdigest()


def _stage(repo_root: Path, env: dict[str, str], script: str, *args: str
           ) -> subprocess.CompletedProcess[str]:
    return subprocess.run([sys.executable, str(repo_root / "stages" / script), *args],
                          env=env, capture_output=True, text=True, timeout=300)


def _ok(res: subprocess.CompletedProcess[str]) -> None:
    assert res.returncode == 0, f"{res.args}\n{res.stdout[-3000:]}\n{res.stderr[-3000:]}"


@pytest.fixture(scope="module")
def runs(tmp_path_factory, repo_root: Path, tiny_params, write_yaml, subprocess_env
         ) -> dict[str, Any]:
    """simulate (local and ray), preprocess (of the local data), train_pinn (local and ray)."""
    tmp = tmp_path_factory.mktemp("ray")
    env = subprocess_env(MLFLOW_TRACKING_URI=f"sqlite:///{tmp}/mlflow.db")
    out: dict[str, Any] = {"tmp": tmp, "env": env}
    for executor in ("local", "ray"):
        params = tiny_params(simulate={"executor": executor})
        params.update(ensemble={**ENSEMBLE, "executor": executor}, train=TRAIN, model=MODEL)
        p = write_yaml(tmp / executor / "params.yaml", params)
        out[executor] = {"params": p, "raw": tmp / executor / "raw",
                         "models": tmp / executor / "models"}
        res = _stage(repo_root, env, "simulate.py", "--params", str(p), "--out-dir",
                     str(tmp / executor / "raw"), "--reports-dir", str(tmp / executor / "rep"))
        _ok(res)
        out[executor]["simulate_log"] = res.stderr
    _ok(_stage(repo_root, env, "preprocess.py", "--params", str(out["local"]["params"]),
               "--raw-dir", str(out["local"]["raw"]), "--out-dir", str(tmp / "processed"),
               "--reports-dir", str(tmp / "rep")))
    for executor in ("local", "ray"):
        res = _stage(repo_root, env, "train_pinn.py", "--params", str(out[executor]["params"]),
                     "--data-dir", str(tmp / "processed"), "--out-dir",
                     str(out[executor]["models"]), "--reports-dir", str(tmp / executor / "rep"),
                     "--checkpoint-dir", str(tmp / executor / "ckpt"))
        _ok(res)
        out[executor]["train_log"] = res.stdout + res.stderr
    return out


def test_simulate_on_ray_writes_the_same_bytes_as_local(runs: dict[str, Any]) -> None:
    for name in ("segments.parquet", "ood.parquet"):
        assert _md5(runs["local"]["raw"] / name) == _md5(runs["ray"]["raw"] / name), name
    # it really ran on Ray (the tiny params give 2 training chunks -> 2 tasks)
    assert "Started a local Ray instance" in runs["ray"]["simulate_log"]
    assert "Ray" not in runs["local"]["simulate_log"]


def test_train_pinn_on_ray_gives_the_same_weights_as_local(runs: dict[str, Any]) -> None:
    local, ray = runs["local"]["models"], runs["ray"]["models"]
    shards = sorted(p.name for p in local.glob("shard_*.safetensors"))
    assert len(shards) == ENSEMBLE["shards"]
    assert shards == sorted(p.name for p in ray.glob("shard_*.safetensors"))
    for name in shards:
        assert _md5(local / name) == _md5(ray / name), name
    # config.json records the params, which name the executor; everything else is equal
    cfg = {k: json.loads((d / "config.json").read_text()) for k, d in (("l", local), ("r", ray))}
    ens = {k: c["params"]["ensemble"] for k, c in cfg.items()}
    assert ens["l"]["executor"] == "local" and ens["r"]["executor"] == "ray"
    for c in cfg.values():
        _drop_executor(c)
    assert cfg["l"] == cfg["r"]
    assert "Started a local Ray instance" in runs["ray"]["train_log"]


def _drop_executor(obj: Any) -> None:
    if isinstance(obj, dict):
        for key in ("executor", "ray_address", "ray_cpus_per_shard", "ray_gpus_per_shard",
                    "ray_cpus_per_chunk"):
            obj.pop(key, None)
        for v in obj.values():
            _drop_executor(v)


def test_without_ray_the_stage_says_how_to_install_it_and_writes_nothing(
        runs: dict[str, Any], repo_root: Path, tmp_path: Path) -> None:
    """Ray hidden from the import system (as in an environment without the extra)."""
    out = tmp_path / "raw"
    code = ("import runpy, sys; sys.modules['ray'] = None; "
            f"sys.argv = ['simulate.py', '--params', {str(runs['ray']['params'])!r}, "
            f"'--out-dir', {str(out)!r}, '--reports-dir', {str(tmp_path / 'rep')!r}]; "
            f"runpy.run_path({str(repo_root / 'stages' / 'simulate.py')!r}, run_name='__main__')")
    res = subprocess.run([sys.executable, "-c", code], env=runs["env"], capture_output=True,
                         text=True, timeout=120)
    assert res.returncode != 0
    lines = [line for line in res.stderr.strip().splitlines() if line.strip()]
    assert "pip install -e '.[ray]'" in lines[-1] and "simulate.executor" in lines[-1], lines
    assert "Traceback" not in res.stderr
    assert not out.exists() or not list(out.rglob("*.parquet"))
