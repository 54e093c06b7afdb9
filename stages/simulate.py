"""DVC stage `simulate`: Lift+Cruise runs -> data/raw/{segments,ood}.parquet + Fig. 2 + tables
(data set, turbulence response) + the turbulence-response figure.

    python stages/simulate.py --params params.yaml --out-dir data/raw [--reports-dir reports]
"""

from __future__ import annotations

import argparse
import time
from pathlib import Path

import pandas as pd

from uam_pinn import io
from uam_pinn.data.schema import OOD_TURBULENCE_LEVEL, TURBULENCE_LEVELS
from uam_pinn.pipeline import headline, tracking
from uam_pinn.pipeline import sim_config as configs
from uam_pinn.pipeline.params import load_params
from uam_pinn.pipeline.stage import exit_process, run_cli
from uam_pinn.reporting import plots
from uam_pinn.sim import summary
from uam_pinn.sim.dataset import OOD_STREAM, TRAIN_STREAM, run_specs, write_datasets

RESPONSE_HEADER = (
    "# Turbulence response of the simulated segments\n\n"
    "Per regime x turbulence level: `std_X std_Y std_Z` (lbf) and `std_L std_M std_N` (ft*lbf) "
    "are the std of the aero-propulsive forces and moments (body axes) over a segment's 20 s, "
    "averaged over the group's segments; `pos_dev_std_ft` and `pos_dev_p95_ft` are the std and "
    "95th percentile of the 3-D distance between the true position and the plan "
    "(|x_true - ref_x, ...|, ft) over all the group's samples. The deviation includes the "
    "controller's tracking error of the manoeuvre itself, present in calm air too.\n\n")


def _response_figure(response: pd.DataFrame):
    """Grouped bars per regime (one bar per turbulence level): std Z, std Y, std L, p95 of
    the position deviation. Drawn here (no ``reporting`` code for it yet)."""
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    import numpy as np

    panels = [("std_Z", "std of Z (lbf)"), ("std_Y", "std of Y (lbf)"),
              ("std_L", "std of L (ft lbf)"), ("pos_dev_p95_ft", "95th pct |pos - plan| (ft)")]
    regimes = list(dict.fromkeys(response.index.get_level_values(0)))
    levels = list(dict.fromkeys(response.index.get_level_values(1)))
    fig, axes = plt.subplots(1, len(panels), figsize=(16, 4.2))
    width = 0.8 / max(len(levels), 1)
    x = np.arange(len(regimes))
    for ax, (col, label) in zip(axes, panels):
        for j, level in enumerate(levels):
            vals = [response[col].get((r, level), np.nan) for r in regimes]
            ax.bar(x + (j - (len(levels) - 1) / 2) * width, vals, width, label=level)
        ax.set_xticks(x, regimes)
        ax.set_ylabel(label)
        ax.set_yscale("log")
        ax.grid(axis="y", alpha=0.3, which="both")
    axes[0].legend(title="turbulence", fontsize=8)
    fig.suptitle("Turbulence response per regime: force/moment std over a 20 s segment "
                 "(mean over segments) and position deviation from the plan (true states)")
    fig.tight_layout()
    return fig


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

        response = summary.turbulence_response_file(args.out_dir / "segments.parquet")
        io.write_text(reports / "tables" / "extra_turbulence_response.md",
                      RESPONSE_HEADER + response.round(2).reset_index().to_markdown(index=False)
                      + "\n")
        io.write_text(reports / "tables" / "extra_turbulence_response.csv", response.reset_index().to_csv(index=False))
        resp_fig = reports / "figures" / "extra_turbulence_response.png"
        io.save_figure(_response_figure(response), resp_fig)
        for (regime, level), row in response.iterrows():
            metrics[f"pos_dev_std_ft.{regime}.{level}"] = float(row["pos_dev_std_ft"])
            metrics[f"std_Z_lbf.{regime}.{level}"] = float(row["std_Z"])

        chosen = summary.representative_segments(seg)
        data = pd.read_parquet(args.out_dir / "segments.parquet", columns=plots.FIG02_COLUMNS,
                               filters=[("segment_id", "in", list(chosen.values()))])
        fig = plots.fig02_profiles({r: data[data.segment_id == i] for r, i in chosen.items()})
        fig_path = reports / "figures" / "fig02_profiles.png"
        io.save_figure(fig, fig_path)
        io.write_json(reports / "metrics" / "simulate.json", metrics)
        headline.write_headline(reports, "simulate", metrics, run)
        run.log_artifact(reports / "metrics" / "simulate.json", "metrics")
        run.log_artifact(fig_path)
        run.log_artifact(resp_fig)
        run.log_artifact(reports / "tables" / "extra_turbulence_response.md")
        for name, _ in tables:
            run.log_artifact(reports / "tables" / f"extra_{name}.md")
    return 0


if __name__ == "__main__":
    exit_process(run_cli(main))
