"""Every benchmark in one command; rewrites reports/benchmarks.md.

    python benchmarks/run_all.py                 # simulator, ensemble, serving, forecast
                                                 # latency, smoke pipeline
    python benchmarks/run_all.py --default-pipeline --scale 10000   # + every default stage
                                                 # (in place, ~40 min) + paper-scale data (~50 min)
    python benchmarks/run_all.py --tiny          # seconds-long versions (CI), nothing recorded
                                                 # unless --out is given

Each script measures its figure and the reference it is compared with in the same run and
writes its own section (machine, date, figures, ratios). Sections not rerun this time stay, with
the date they were measured. The GPU section times the paper's Table 2 configuration at full
temporal resolution (stride 1) when a CUDA device is present, and says so when none is.
"""

from __future__ import annotations

import argparse
import os
import subprocess
import sys
import tempfile
from pathlib import Path

import yaml

sys.path.insert(0, str(Path(__file__).resolve().parent))
from common import machine, measure, update_section  # noqa: E402

ROOT = Path(__file__).resolve().parents[1]
HERE = Path(__file__).resolve().parent
HEADER = ("# Benchmarks\n\nWritten by `python benchmarks/run_all.py` (each section by its script "
          "in `benchmarks/`; ratios are measured in the same run as their reference).\n")


def _run(script: str, *args: str) -> None:
    print(f"== {script} {' '.join(args)}", flush=True)
    subprocess.run([sys.executable, str(HERE / script), *args], check=True)


def bench_gpu(out: Path, tiny: bool) -> None:
    """train_pinn with Table 2's configuration and stride 1 on CUDA, if there is a device."""
    import torch

    if not torch.cuda.is_available():
        update_section(out, "gpu", "## GPU\n\n" + machine() + "\n\nNo CUDA device on this "
                       "machine: the GPU time of the Table 2 configuration (stride 1) was not "
                       "measured. Run `python benchmarks/run_all.py` where one is present.")
        return
    params = yaml.safe_load((ROOT / "params.yaml").read_text())
    params["train"].update(stride=1, device="cuda", epochs=1 if tiny else params["train"]["epochs"])
    with tempfile.TemporaryDirectory() as tmp:
        (Path(tmp) / "params.yaml").write_text(yaml.safe_dump(params, sort_keys=False))
        env = dict(os.environ, MLFLOW_TRACKING_URI=f"sqlite:///{tmp}/mlflow.db")
        wall, peak = measure([sys.executable, str(ROOT / "stages/train_pinn.py"), "--params",
                              f"{tmp}/params.yaml", "--data-dir", str(ROOT / "data/processed"),
                              "--out-dir", f"{tmp}/pinn", "--reports-dir", f"{tmp}/rep",
                              "--checkpoint-dir", f"{tmp}/ckpt"], Path(tmp), env)
    update_section(out, "gpu", f"## GPU\n\n{machine()}, {torch.cuda.get_device_name(0)}\n\n"
                   f"| measurement | value |\n|---|---|\n| train_pinn, Table 2 configuration "
                   f"({params['ensemble']['members']} members, {params['train']['epochs']} "
                   f"epochs), stride 1 | {wall:.1f} s wall, {peak:.2f} GiB host RSS |")


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawTextHelpFormatter)
    ap.add_argument("--tiny", action="store_true")
    ap.add_argument("--default-pipeline", action="store_true",
                    help="also time every stage of the default pipeline (in place)")
    ap.add_argument("--scale", type=int, help="also the paper-scale simulate + preprocess run")
    ap.add_argument("--out", type=Path, help="default reports/benchmarks.md (--tiny: a temp file)")
    args = ap.parse_args(argv)
    out = args.out or (Path(tempfile.mkdtemp()) / "benchmarks.md" if args.tiny
                       else ROOT / "reports/benchmarks.md")
    text = out.read_text() if out.exists() else ""
    body = text[text.index("<!--"):] if "<!--" in text else ""
    out.write_text(HEADER + f"\nLast full run: {machine()}\n\n" + body)
    tiny = ["--tiny"] if args.tiny else []
    common = tiny + ["--out", str(out)]
    _run("bench_simulator.py", *common)
    _run("bench_ensemble.py", *common)
    _run("bench_serving.py", *common)
    _run("bench_forecast.py", *common)
    _run("bench_stages.py", *common, *([] if args.tiny else ["--pipeline", "smoke"]))
    if args.default_pipeline:
        _run("bench_stages.py", "--pipeline", "default", "--out", str(out))
    if args.scale:
        _run("bench_stages.py", "--scale", str(args.scale), "--out", str(out))
    bench_gpu(out, args.tiny)
    print(f"wrote {out}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
