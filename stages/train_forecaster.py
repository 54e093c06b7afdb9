"""DVC stages `train_forecaster` and `train_forecaster_plan`: the own-frame, multi-step
forecaster ensemble, without and with the flight plan as an input.

    python stages/train_forecaster.py --params params.yaml --data-dir data/processed
        --out-dir models/forecaster [--reports-dir reports] [--plan]

Reads `train.parquet` (fitting) and `val.parquet` (early stopping); writes the model folder
(`forecaster.safetensors` + `config.json`, format `forecaster-v1`),
`reports/metrics/<stage>.json` and `reports/plots/<model>_loss.csv` (one row per epoch), where
<stage> is `train_forecaster` or, with `--plan`, `train_forecaster_plan` (model
`forecaster_plan`, fed `ref_*` at `forecaster_plan.lookahead_s`).
"""

from __future__ import annotations

import argparse
from pathlib import Path

import pandas as pd

from uam_pinn import io
from uam_pinn.data.schema import PLAN, STATES, TRUE_STATES
from uam_pinn.models.forecaster import save_forecaster
from uam_pinn.pipeline import headline, tracking
from uam_pinn.pipeline.forecaster_config import forecaster_config
from uam_pinn.pipeline.params import load_params
from uam_pinn.pipeline.stage import exit_process, run_cli
from uam_pinn.training.forecaster import train_forecaster

COLUMNS = ["segment_id", "t", *STATES, *TRUE_STATES]


def _read(path: Path, plan: bool) -> pd.DataFrame:
    if not path.is_file():
        raise ValueError(f"{path}: not found (run the preprocess stage first)")
    return pd.read_parquet(path, columns=COLUMNS + (list(PLAN) if plan else []))


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawTextHelpFormatter)
    ap.add_argument("--params", required=True, type=Path)
    ap.add_argument("--data-dir", required=True, type=Path)
    ap.add_argument("--out-dir", required=True, type=Path)
    ap.add_argument("--reports-dir", default=Path("reports"), type=Path)
    ap.add_argument("--plan", action="store_true",
                    help="train the plan model (flight plan as an input)")
    args = ap.parse_args(argv)
    params = load_params(args.params)
    config = forecaster_config(params, plan=args.plan)
    stage = "train_forecaster_plan" if args.plan else "train_forecaster"
    model = "forecaster_plan" if args.plan else "forecaster"
    sections = ("base", "forecaster") + (("forecaster_plan",) if args.plan else ())
    stage_params = {k: getattr(params, k) for k in sections}
    with tracking.stage_run(stage, params=stage_params,
                            required=params.tracking.required) as run:
        train = _read(args.data_dir / "train.parquet", args.plan)
        val = _read(args.data_dir / "val.parquet", args.plan)
        run.log_dataset(args.data_dir / "train.parquet", "training")
        run.log_dataset(args.data_dir / "val.parquet", "validation")
        forecaster, info = train_forecaster(
            train, val, config,
            on_epoch=lambda row: run.log_metrics({k: v for k, v in row.items() if k != "epoch"},
                                                 step=row["epoch"]))
        forecaster.info["params"] = params.forecaster.model_dump(mode="json")
        if args.plan:
            forecaster.info["plan_params"] = params.forecaster_plan.model_dump(mode="json")
        save_forecaster(args.out_dir, forecaster)
        rows = info["history"]
        io.write_text(args.reports_dir / "plots" / f"{model}_loss.csv",
                      pd.DataFrame(rows).drop(columns=["epoch_s"], errors="ignore")
                      .to_csv(index=False))  # no wall clock: the same bytes every run
        last = rows[info["best_epoch"] - 1] if info["best_epoch"] else rows[-1]
        metrics = {"best_epoch": info["best_epoch"], "epochs_run": info["epochs_run"],
                   "best_val_nll": info["best_val_nll"], "val_mse": last["val_mse"],
                   "final_train_nll": rows[-1]["train_nll"],
                   "n_train_sequences": info["n_train_sequences"],
                   "n_val_sequences": info["n_val_sequences"],
                   "sequences_per_s": info["sequences_per_s"], "train_s": info["train_s"],
                   "threads": info["threads"]}
        io.write_json(args.reports_dir / "metrics" / f"{stage}.json", metrics)
        headline.write_headline(args.reports_dir, stage, metrics, run)
        run.log_artifact(args.out_dir)
    return 0


if __name__ == "__main__":
    exit_process(run_cli(main))
