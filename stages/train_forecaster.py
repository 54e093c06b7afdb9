"""DVC stage `train_forecaster`: the own-frame, multi-step forecaster ensemble.

    python stages/train_forecaster.py --params params.yaml --data-dir data/processed
        --out-dir models/forecaster [--reports-dir reports]

Reads `train.parquet` (fitting) and `val.parquet` (early stopping); writes the model folder
(`forecaster.safetensors` + `config.json`, format `forecaster-v1`),
`reports/metrics/train_forecaster.json` and `reports/plots/forecaster_loss.csv` (one row per
epoch).
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

import pandas as pd

from uam_pinn import io
from uam_pinn.data.schema import STATES, TRUE_STATES
from uam_pinn.models.forecaster import save_forecaster
from uam_pinn.pipeline import tracking
from uam_pinn.pipeline import train_config as configs
from uam_pinn.pipeline.params import load_params
from uam_pinn.pipeline.stage import run_cli
from uam_pinn.training.forecaster import train_forecaster

COLUMNS = ["segment_id", "t", *STATES, *TRUE_STATES]


def _read(path: Path) -> pd.DataFrame:
    if not path.is_file():
        raise ValueError(f"{path}: not found (run the preprocess stage first)")
    return pd.read_parquet(path, columns=COLUMNS)


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawTextHelpFormatter)
    ap.add_argument("--params", required=True, type=Path)
    ap.add_argument("--data-dir", required=True, type=Path)
    ap.add_argument("--out-dir", required=True, type=Path)
    ap.add_argument("--reports-dir", default=Path("reports"), type=Path)
    args = ap.parse_args(argv)
    params = load_params(args.params)
    config = configs.forecaster_config(params)
    stage_params = {k: getattr(params, k) for k in ("base", "forecaster")}
    with tracking.stage_run("train_forecaster", params=stage_params,
                            required=params.tracking.required) as run:
        train = _read(args.data_dir / "train.parquet")
        val = _read(args.data_dir / "val.parquet")
        forecaster, info = train_forecaster(
            train, val, config,
            on_epoch=lambda row: run.log_metrics({k: v for k, v in row.items() if k != "epoch"},
                                                 step=row["epoch"]))
        forecaster.info["params"] = params.forecaster.model_dump(mode="json")
        save_forecaster(args.out_dir, forecaster)
        rows = info["history"]
        io.write_text(args.reports_dir / "plots" / "forecaster_loss.csv",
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
        io.write_json(args.reports_dir / "metrics" / "train_forecaster.json", metrics)
        run.log_metrics(metrics)
        run.log_artifact(args.out_dir)
    return 0


if __name__ == "__main__":
    sys.exit(run_cli(main))
