"""Wall time and peak memory of pipeline stages, and the paper-scale simulate + preprocess run.

    python benchmarks/bench_stages.py --pipeline default   # every stage of dvc.yaml, in place:
                                                           # `dvc repro --single-item` per stage
                                                           # (a stage that is up to date is
                                                           # reported as "up to date", not timed)
    python benchmarks/bench_stages.py --pipeline smoke     # the CI smoke pipeline in a temp copy
    python benchmarks/bench_stages.py --scale 10000        # simulate + preprocess at 10000
                                                           # segments in a temp dir (about 32 GB)
    python benchmarks/bench_stages.py --tiny               # seconds-long version (CI)

Peak memory is the largest sum of the resident set sizes of a command and all its child
processes, sampled every 0.2 s with psutil (short peaks between samples can be missed).
"""

from __future__ import annotations

import argparse
import copy
import os
import shutil
import subprocess
import sys
import tempfile
from pathlib import Path
from typing import Any

import yaml

sys.path.insert(0, str(Path(__file__).resolve().parent))
from common import machine, measure, update_section  # noqa: E402

ROOT = Path(__file__).resolve().parents[1]

# The smoke pipeline's params are the test suite's (tests/pipeline.py + tests/conftest.py), so
# the benchmark times the pipeline CI runs.
sys.path.insert(0, str(ROOT / "tests"))
from conftest import TINY_BASE, TINY_SIMULATE  # noqa: E402
from pipeline import SMOKE_OVERRIDES  # noqa: E402

SMOKE: dict[str, dict[str, Any]] = {**SMOKE_OVERRIDES, "base": TINY_BASE,
                                    "simulate": TINY_SIMULATE}


def _deep_update(base: dict, over: dict) -> dict:
    out = copy.deepcopy(base)
    for k, v in over.items():
        out[k] = _deep_update(out[k], v) if isinstance(v, dict) and isinstance(out.get(k), dict) else v
    return out


def _stages() -> list[str]:
    return list(yaml.safe_load((ROOT / "dvc.yaml").read_text())["stages"])


def _copy_repo(dest: Path, params: dict) -> None:
    """A git copy of the tracked + untracked-not-ignored files with ``params`` as params.yaml."""
    listed = subprocess.run(["git", "ls-files", "-z", "--cached", "--others", "--exclude-standard"],
                            cwd=ROOT, capture_output=True, check=True).stdout.decode().split("\0")
    for rel in filter(None, listed):
        if (ROOT / rel).is_file():
            (dest / rel).parent.mkdir(parents=True, exist_ok=True)
            shutil.copy2(ROOT / rel, dest / rel)
    (dest / "dvc.lock").unlink(missing_ok=True)
    (dest / "params.yaml").write_text(yaml.safe_dump(params, sort_keys=False))
    git = ["git", "-c", "commit.gpgsign=false", "-c", "user.name=bench", "-c",
           "user.email=bench@localhost"]
    for args in (["init", "-q"], ["add", "-A"], ["commit", "-q", "-m", "bench copy"]):
        subprocess.run(git + args, cwd=dest, check=True, capture_output=True)


def bench_pipeline(which: str, stages: list[str] | None = None) -> list[tuple[str, str, str]]:
    """Rows (stage, wall, peak) of `dvc repro --single-item` per stage."""
    stages = stages or _stages()
    rows = []
    with tempfile.TemporaryDirectory(prefix="bench-stages-") as tmp:
        if which == "default":
            root, env = ROOT, dict(os.environ)
        else:
            root = Path(tmp) / "repo"
            params = _deep_update(yaml.safe_load((ROOT / "params.yaml").read_text()), SMOKE)
            _copy_repo(root, params)
            env = dict(os.environ, PYTHONPATH=str(root / "src"),
                       MLFLOW_TRACKING_URI=f"sqlite:///{root}/mlflow.db")
        total_wall, total_peak = 0.0, 0.0
        for stage in stages:
            status = subprocess.run(["dvc", "status", stage, "--json"], cwd=root, env=env,
                                    capture_output=True, text=True).stdout.strip()
            if which == "default" and status in ("{}", ""):
                rows.append((stage, "up to date", "-"))
                continue
            wall, peak = measure(["dvc", "repro", "--single-item", stage], root, env)
            total_wall += wall
            total_peak = max(total_peak, peak)
            rows.append((stage, f"{wall:.1f} s", f"{peak:.2f} GiB"))
        rows.append(("**all timed stages**", f"{total_wall:.1f} s", f"{total_peak:.2f} GiB (max)"))
    return rows


def bench_scale(n_segments: int, keep: Path | None = None) -> list[tuple[str, str, str]]:
    """simulate + preprocess with ``simulate.n_segments = n_segments`` in a temp dir."""
    params = yaml.safe_load((ROOT / "params.yaml").read_text())
    params["simulate"]["n_segments"] = n_segments
    rows = []
    with tempfile.TemporaryDirectory(prefix="bench-scale-", dir=keep) as tmp:
        work = Path(tmp)
        (work / "params.yaml").write_text(yaml.safe_dump(params, sort_keys=False))
        env = dict(os.environ, MLFLOW_TRACKING_URI=f"sqlite:///{work}/mlflow.db")
        py = sys.executable
        for stage, cmd in (
                ("simulate", [py, str(ROOT / "stages/simulate.py"), "--params", "params.yaml",
                              "--out-dir", "raw", "--reports-dir", "rep"]),
                ("preprocess", [py, str(ROOT / "stages/preprocess.py"), "--params", "params.yaml",
                                "--raw-dir", "raw", "--out-dir", "processed",
                                "--reports-dir", "rep"])):
            wall, peak = measure(cmd, work, env)
            size = sum(f.stat().st_size for f in (work / ("raw" if stage == "simulate"
                                                          else "processed")).glob("*.parquet"))
            rows.append((f"{stage} ({size / 2**30:.1f} GiB written)", f"{wall:.1f} s",
                         f"{peak:.2f} GiB"))
    return rows


def _table(rows: list[tuple[str, str, str]], head: str) -> str:
    lines = [f"| {head} | wall | peak RSS (all processes) |", "|---|---|---|"]
    return "\n".join(lines + [f"| {a} | {b} | {c} |" for a, b, c in rows])


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawTextHelpFormatter)
    ap.add_argument("--pipeline", choices=("default", "smoke"))
    ap.add_argument("--scale", type=int, help="simulate.n_segments for the paper-scale run")
    ap.add_argument("--tiny", action="store_true", help="smoke params, simulate + preprocess only")
    ap.add_argument("--out", type=Path, default=ROOT / "reports/benchmarks.md")
    args = ap.parse_args(argv)
    if args.tiny:
        rows = bench_pipeline("smoke", ["simulate", "preprocess"])
        update_section(args.out, "stages-tiny", f"## Stages, tiny (CI)\n\n{machine()}\n\n"
                       + _table(rows, "stage (smoke params)"))
    if args.pipeline:
        rows = bench_pipeline(args.pipeline)
        what = ("default `params.yaml`, in place" if args.pipeline == "default"
                else "smoke params (the sizes of the test suite's smoke pipeline), temp copy")
        update_section(args.out, f"stages-{args.pipeline}",
                       f"## Stages, {args.pipeline} pipeline (`benchmarks/bench_stages.py "
                       f"--pipeline {args.pipeline}`)\n\n{machine()}; {what}; "
                       "`dvc repro --single-item` per stage\n\n" + _table(rows, "stage"))
    if args.scale:
        rows = bench_scale(args.scale)
        update_section(args.out, "scale",
                       f"## Paper scale (`benchmarks/bench_stages.py --scale {args.scale}`)\n\n"
                       f"{machine()}; `simulate.n_segments: {args.scale}`, other params default "
                       "(both stages stream by chunks to disk)\n\n" + _table(rows, "stage")
                       + "\n\nTarget: under 8 GB peak memory.")
    if not (args.tiny or args.pipeline or args.scale):
        ap.error("give --pipeline, --scale or --tiny")
    return 0


if __name__ == "__main__":
    sys.exit(main())
