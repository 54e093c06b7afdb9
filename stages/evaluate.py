"""DVC stage `evaluate`: every model on the test and OOD splits; tables, figures, REPORT.md.

    python stages/evaluate.py --params params.yaml --data-dir data/processed --models-dir models
        --out-dir reports

Writes reports/metrics/evaluate.json, reports/tables/table3.md and the extra tables,
reports/plots/{calibration,error_vs_horizon}.csv, Figs. 3-7, 9, 10 and the extra figures in
reports/figures/. The `report` stage then writes reports/REPORT.md from the metrics files.
"""

from __future__ import annotations

import argparse
from pathlib import Path

from uam_pinn.evaluation import suite as evaluation
from uam_pinn.pipeline import headline, tracking
from uam_pinn.pipeline.params import load_params
from uam_pinn.pipeline.stage import exit_process, run_cli
from uam_pinn.reporting import evaluation as eval_outputs


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawTextHelpFormatter)
    ap.add_argument("--params", required=True, type=Path)
    ap.add_argument("--data-dir", required=True, type=Path)
    ap.add_argument("--models-dir", required=True, type=Path)
    ap.add_argument("--out-dir", required=True, type=Path)
    args = ap.parse_args(argv)
    params = load_params(args.params)
    e = params.evaluate
    cfg = evaluation.EvalSettings(stride=e.stride, rollout_segments=e.rollout_segments,
                                  horizons_s=list(e.rollout_horizons_s),
                                  levels=list(e.coverage_levels), dt_s=params.base.dt_s)
    # Everything that can be refused is checked before any output is written.
    models = evaluation.load_models(args.models_dir, args.data_dir / "scaler.json")
    with tracking.stage_run("evaluate", {"base": params.base, "evaluate": e},
                            required=params.tracking.required) as run:
        result = evaluation.run(models, args.data_dir, cfg)
        for split in evaluation.SPLITS:
            run.log_dataset(args.data_dir / f"{split}.parquet", "evaluation")
        eval_outputs.write_outputs(result, models, cfg, args.out_dir)
        results = result.metrics
        evaluation.save_metrics(results, args.out_dir / "metrics" / "evaluate.json")
        headline.write_headline(args.out_dir, "evaluate", results, run)
        run.log_artifact(args.out_dir / "metrics" / "evaluate.json", "metrics")
        for sub in ("figures", "tables"):
            run.log_artifact(args.out_dir / sub)
    return 0


if __name__ == "__main__":
    exit_process(run_cli(main))
