"""DVC stage `preprocess`: filter outliers, add numerical derivatives, split, normalise.

    python stages/preprocess.py --params params.yaml --raw-dir data/raw --out-dir data/processed
        [--reports-dir reports]
"""

from __future__ import annotations

import argparse
import os
import shutil
import sys
import tempfile
import time
from pathlib import Path

import pandas as pd
from tqdm import tqdm

from uam_pinn import io
from uam_pinn.data import preprocess as pre
from uam_pinn.data.filtering import DerivativeMethod
from uam_pinn.data.schema import SEGMENT_COLUMNS
from uam_pinn.data.split import stratified_split
from uam_pinn.data.validate import open_segments
from uam_pinn.pipeline import tracking
from uam_pinn.pipeline.params import load_params
from uam_pinn.pipeline.stage import run_cli


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawTextHelpFormatter)
    ap.add_argument("--params", required=True, type=Path)
    ap.add_argument("--raw-dir", required=True, type=Path)
    ap.add_argument("--out-dir", required=True, type=Path)
    ap.add_argument("--reports-dir", default=Path("reports"), type=Path)
    args = ap.parse_args(argv)
    params = load_params(args.params)
    pp, seed, dt = params.preprocess, params.base.seed, params.base.dt_s
    raw = {name: args.raw_dir / f"{name}.parquet" for name in ("segments", "ood")}
    for path in raw.values():  # fail on bad input before any work or output
        open_segments(path, SEGMENT_COLUMNS)
    cfg = pre.FilterConfig(pp.filter.window, pp.filter.k, pp.filter.max_flagged_fraction,
                           pp.filter.smoothing_window, DerivativeMethod(pp.derivative.method),
                           pp.derivative.window, pp.derivative.order,
                           tuple(pp.filter.k_sweep), pp.filter.sweep_segments)
    out, reports = args.out_dir, args.reports_dir
    with tracking.stage_run("preprocess", params={"base": params.base, "preprocess": pp},
                            required=params.tracking.required) as run:
        t0 = time.perf_counter()
        # Work in a temporary folder beside the output, so a failure leaves no output folder.
        out.parent.mkdir(parents=True, exist_ok=True)
        tmp = Path(tempfile.mkdtemp(prefix=f".{out.name}.tmp.", dir=out.parent))
        try:
            stats = {}
            for name, path in raw.items():
                n_seg = pre.count_segments(path)
                with tqdm(total=n_seg, desc=f"preprocess {name}", unit="seg") as bar:
                    stats[name] = pre.pass_one(path, tmp / f"{name}.parquet", dt, cfg,
                                               pp.chunk_segments, bar.update)
            labels = pd.DataFrame(stats["segments"].labels).set_index("segment_id")
            split = stratified_split(labels, pp.train_fraction, seed)
            scaler = pre.fit_scaler(stats["segments"].labels, set(split.index[split == "train"]))
            finals = {"train": out / "train.parquet", "test": out / "test.parquet",
                      "ood": out / "ood.parquet"}
            staged = {k: tmp / f"final_{k}.parquet" for k in finals}
            rows = pre.pass_two(tmp / "segments.parquet", {k: staged[k] for k in ("train", "test")},
                                split.to_dict(), scaler)
            ood_ids = {lab["segment_id"]: "ood" for lab in stats["ood"].labels}
            rows.update(pre.pass_two(tmp / "ood.parquet", {"ood": staged["ood"]}, ood_ids, scaler))
            io.write_json(tmp / "scaler.json", scaler.to_json())
            out.mkdir(parents=True, exist_ok=True)
            for k in finals:  # all outputs complete: move them into place
                os.replace(staged[k], finals[k])
            os.replace(tmp / "scaler.json", out / "scaler.json")
        finally:
            shutil.rmtree(tmp, ignore_errors=True)

        filt = pre.filter_table(stats["segments"])
        split_table = pd.crosstab([labels["regime"], labels["turbulence"]], split).reset_index()
        dropped = {name: len(s.dropped) for name, s in stats.items()}
        note = (f"\n\nSegments dropped (more than {cfg.max_flagged_fraction:.0%} of samples "
                f"flagged): training file {dropped['segments']}, OOD file {dropped['ood']}. "
                f"Filter: window {cfg.window}, k {cfg.k:g}. derivative_rms_diff: RMS of "
                f"{cfg.derivative.value} derivative minus the simulator's exact derivative "
                "(units of the state per s).\n")
        io.write_text(reports / "tables" / "preprocess_filter.md",
                      "# Outlier filter against injected glitches (training file)\n\n"
                      + filt.to_markdown(floatfmt=".4g") + note)
        io.write_text(reports / "tables" / "preprocess_filter.csv", filt.to_csv())
        sweep = pre.sweep_table(stats["segments"])
        io.write_text(reports / "tables" / "extra_filter_k_sweep.md",
                      f"# Filter fence multiplier k: precision and recall (all 12 signals pooled, "
                      f"first {stats['segments'].sweep_done} training-file segments, window "
                      f"{cfg.window})\n\nThe stage uses k = {cfg.k:g}.\n\n"
                      + sweep.to_markdown(floatfmt=".4g") + "\n")
        io.write_text(reports / "tables" / "extra_filter_k_sweep.csv", sweep.to_csv())
        io.write_text(reports / "tables" / "split.md",
                      "# Segments per regime x turbulence x split\n\n"
                      + split_table.to_markdown(index=False) + "\n")
        metrics = {
            "n_train_segments": int((split == "train").sum()),
            "n_test_segments": int((split == "test").sum()),
            "n_ood_segments": len(ood_ids),
            "rows_train": rows["train"], "rows_test": rows["test"], "rows_ood": rows["ood"],
            "segments_dropped": dropped["segments"], "segments_dropped_ood": dropped["ood"],
            "wall_time_s": time.perf_counter() - t0,
        }
        for sig, row in filt.iterrows():
            for col in ("precision", "recall", "derivative_rms_diff"):
                if pd.notna(row[col]):
                    metrics[f"{col}.{sig}"] = float(row[col])
        io.write_json(reports / "metrics" / "preprocess.json", metrics)
        run.log_metrics(metrics)
        for name in ("preprocess_filter.md", "preprocess_filter.csv", "split.md",
                     "extra_filter_k_sweep.md"):
            run.log_artifact(reports / "tables" / name)
    return 0


if __name__ == "__main__":
    sys.exit(run_cli(main))
