"""DVC stage `preprocess`: filter outliers, add numerical derivatives, split, normalise.

    python stages/preprocess.py --params params.yaml --raw-dir data/raw --out-dir data/processed
        [--reports-dir reports]
"""

from __future__ import annotations

import argparse
import time
from pathlib import Path

import pandas as pd

from uam_pinn import io
from uam_pinn.data import preprocess as pre
from uam_pinn.data.options import DerivativeMethod
from uam_pinn.data.schema import SEGMENT_COLUMNS
from uam_pinn.data.validate import open_segments
from uam_pinn.pipeline import headline, tracking
from uam_pinn.pipeline.params import load_params
from uam_pinn.pipeline.stage import exit_process, run_cli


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
    cfg = pre.FilterConfig(window=pp.filter.window, k=pp.filter.k,
                           max_flagged_fraction=pp.filter.max_flagged_fraction,
                           smoothing_window=pp.filter.smoothing_window,
                           derivative=DerivativeMethod(pp.derivative.method),
                           savgol_window=pp.derivative.window, savgol_order=pp.derivative.order,
                           k_sweep=tuple(pp.filter.k_sweep),
                           sweep_segments=pp.filter.sweep_segments)
    reports = args.reports_dir
    with tracking.stage_run("preprocess", params={"base": params.base, "preprocess": pp},
                            required=params.tracking.required) as run:
        t0 = time.perf_counter()
        res = pre.preprocess_files(raw, args.out_dir, cfg=cfg, chunk_segments=pp.chunk_segments,
                                   train_fraction=pp.train_fraction,
                                   validation_fraction=pp.validation_fraction, seed=seed, dt=dt)
        stats, split, labels, rows = res.stats, res.split, res.labels, res.rows
        for path in raw.values():
            run.log_dataset(path, "input")
        for name in ("train", "val", "test", "ood"):
            run.log_dataset(args.out_dir / f"{name}.parquet", "output")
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
                      f"first {stats['segments'].sweep_done} validation segments, window "
                      f"{cfg.window})\n\nThe stage uses k = {cfg.k:g}.\n\n"
                      + sweep.to_markdown(floatfmt=".4g") + "\n")
        io.write_text(reports / "tables" / "extra_filter_k_sweep.csv", sweep.to_csv())
        io.write_text(reports / "tables" / "split.md",
                      "# Segments per regime x turbulence x split\n\n"
                      + split_table.to_markdown(index=False) + "\n")
        metrics = {
            "n_train_segments": int((split == "train").sum()),
            "n_val_segments": int((split == "val").sum()),
            "n_test_segments": int((split == "test").sum()),
            "n_ood_segments": res.n_ood_segments,
            "rows_train": rows["train"], "rows_val": rows["val"], "rows_test": rows["test"], "rows_ood": rows["ood"],
            "segments_dropped": dropped["segments"], "segments_dropped_ood": dropped["ood"],
            "wall_time_s": time.perf_counter() - t0,
        }
        for sig, row in filt.iterrows():
            for col in ("precision", "recall", "derivative_rms_diff"):
                if pd.notna(row[col]):
                    metrics[f"{col}.{sig}"] = float(row[col])
        io.write_json(reports / "metrics" / "preprocess.json", metrics)
        headline.write_headline(reports, "preprocess", metrics, run)
        run.log_artifact(reports / "metrics" / "preprocess.json", "metrics")
        for name in ("preprocess_filter.md", "preprocess_filter.csv", "split.md",
                     "extra_filter_k_sweep.md"):
            run.log_artifact(reports / "tables" / name)
    return 0


if __name__ == "__main__":
    exit_process(run_cli(main))
