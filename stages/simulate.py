"""DVC stage `simulate`: Lift+Cruise runs -> data/raw/{segments,ood}.parquet + Fig. 2 + tables.

    python stages/simulate.py --params params.yaml --out-dir data/raw [--reports-dir reports]
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

import pandas as pd

from uam_pinn import io
from uam_pinn.data.schema import OOD_TURBULENCE_LEVEL, TURBULENCE_LEVELS
from uam_pinn.pipeline import sim_config as configs
from uam_pinn.pipeline import tracking
from uam_pinn.pipeline.params import load_params
from uam_pinn.pipeline.stage import run_cli
from uam_pinn.reporting import plots
from uam_pinn.sim import summary
from uam_pinn.sim.dataset import OOD_STREAM, TRAIN_STREAM, run_specs, write_datasets


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawTextHelpFormatter)
    ap.add_argument("--params", required=True, type=Path)
    ap.add_argument("--out-dir", required=True, type=Path)
    ap.add_argument("--reports-dir", default=Path("reports"), type=Path)
    args = ap.parse_args(argv)
    params = load_params(args.params)  # validated before anything is written
    sim, seed, dt = params.simulate, params.base.seed, params.base.dt_s
    reports = args.reports_dir
    with tracking.stage_run("simulate", params={"base": params.base, "simulate": sim},
                            required=params.tracking.required) as run:
        t0 = time.perf_counter()
        metrics: dict[str, float] = {}
        data_cfg = configs.dataset_config(sim)
        (div, consistency), (div_ood, _) = write_datasets(
            [(run_specs(data_cfg, seed, TRAIN_STREAM), args.out_dir / "segments.parquet"),
             (run_specs(data_cfg, seed, OOD_STREAM), args.out_dir / "ood.parquet")],
            data_cfg, seed, dt, sim.workers, remote=configs.simulate_remote(sim))
        metrics.update(consistency)
        metrics["n_diverged"] = len(div)
        metrics["n_diverged_ood"] = len(div_ood)
        metrics["wall_time_s"] = time.perf_counter() - t0

        seg = summary.per_segment_file(args.out_dir / "segments.parquet")
        table = summary.dataset_table(seg)
        ood = summary.per_segment_file(args.out_dir / "ood.parquet")
        tables = [("dataset", table), ("dataset_ood", summary.dataset_table(
            ood, TURBULENCE_LEVELS + (OOD_TURBULENCE_LEVEL,)))]
        metrics["n_segments"] = len(seg)
        for regime, row in table.iterrows():
            metrics[f"airspeed_kt_max.{regime}"] = float(row["airspeed_kt_max"])
            metrics[f"airspeed_kt_min.{regime}"] = float(row["airspeed_kt_min"])
        for name, tab in tables:
            io.write_text(reports / "tables" / f"extra_{name}.md",
                          f"# Simulated {name.replace('_', ' ')}\n\nSegments per regime x "
                          "turbulence level; airspeed (kt) and altitude (ft) ranges per regime.\n\n"
                          + tab.to_markdown() + "\n")
            io.write_text(reports / "tables" / f"extra_{name}.csv", tab.to_csv())

        chosen = summary.representative_segments(seg)
        data = pd.read_parquet(args.out_dir / "segments.parquet", columns=plots.FIG02_COLUMNS,
                               filters=[("segment_id", "in", list(chosen.values()))])
        fig = plots.fig02_profiles({r: data[data.segment_id == i] for r, i in chosen.items()})
        fig_path = reports / "figures" / "fig02_profiles.png"
        io.save_figure(fig, fig_path)
        io.write_json(reports / "metrics" / "simulate.json", metrics)
        run.log_metrics(metrics)
        run.log_artifact(fig_path)
        for name, _ in tables:
            run.log_artifact(reports / "tables" / f"extra_{name}.md")
    return 0


if __name__ == "__main__":
    sys.exit(run_cli(main))
