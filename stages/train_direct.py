"""DVC stage `train_direct`: the direct forecasters `direct` (no plan) and `direct_plan` (fed
the flight plan), each predicting every forecast horizon in one network call.

    python stages/train_direct.py --params params.yaml --data-dir data/processed
        --models-dir models [--reports-dir reports]

Reads `train.parquet` (fitting) and `val.parquet` (early stopping); writes `models/direct` and
`models/direct_plan` (`direct.safetensors` + `config.json`, format `direct-forecaster-v1`;
`uam_pinn.load_forecaster` and `uam-pinn forecast --model` read them),
`reports/metrics/train_direct.json` (one entry per model) and
`reports/plots/<model>_loss.csv` (one row per epoch). One stage for both models: they share the
data read and the interpreter start-up.
"""

from __future__ import annotations

import argparse
from pathlib import Path

import pandas as pd
from tqdm import tqdm

from uam_pinn import io
from uam_pinn.data.schema import PLAN, STATES, TRUE_STATES
from uam_pinn.models.direct import save_direct
from uam_pinn.pipeline import headline, tracking
from uam_pinn.pipeline.direct_config import DIRECT_MODELS, direct_config
from uam_pinn.pipeline.params import load_params
from uam_pinn.pipeline.stage import exit_process, run_cli
from uam_pinn.training.direct import train_direct

COLUMNS = ["segment_id", "t", *STATES, *TRUE_STATES, *PLAN]


def _read(path: Path) -> pd.DataFrame:
    if not path.is_file():
        raise ValueError(f"{path}: not found (run the preprocess stage first)")
    return pd.read_parquet(path, columns=COLUMNS)


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawTextHelpFormatter)
    ap.add_argument("--params", required=True, type=Path)
    ap.add_argument("--data-dir", required=True, type=Path)
    ap.add_argument("--models-dir", required=True, type=Path)
    ap.add_argument("--reports-dir", default=Path("reports"), type=Path)
    args = ap.parse_args(argv)
    params = load_params(args.params)
    configs = {name: direct_config(params, plan=plan) for name, plan in DIRECT_MODELS.items()}
    stage_params = {"base": params.base, "forecaster": params.forecaster,
                    "direct": params.direct, "forecast.horizons_s": params.forecast.horizons_s}
    with tracking.stage_run("train_direct", params=stage_params,
                            required=params.tracking.required) as run:
        train = _read(args.data_dir / "train.parquet")
        val = _read(args.data_dir / "val.parquet")
        run.log_dataset(args.data_dir / "train.parquet", "training")
        run.log_dataset(args.data_dir / "val.parquet", "validation")
        metrics = {}
        for name, spec in configs.items():
            with tqdm(total=spec.config.epochs, desc=f"train {name}", unit="epoch") as bar:
                def on_epoch(row: dict, name: str = name, bar: tqdm = bar) -> None:
                    run.log_metrics({f"{name}.{k}": v for k, v in row.items() if k != "epoch"},
                                    step=row["epoch"])
                    bar.set_postfix(val_nll=f"{row['val_nll']:.3g}")
                    bar.update(1)

                model, info = train_direct(train, val, spec.config, horizons_s=spec.horizons_s,
                                           prior=spec.prior, plan_from_s=spec.plan_from_s,
                                           on_epoch=on_epoch)
            model.info["params"] = params.direct.model_dump(mode="json")
            save_direct(args.models_dir / name, model)
            rows = info["history"]
            io.write_text(args.reports_dir / "plots" / f"{name}_loss.csv",
                          pd.DataFrame(rows).drop(columns=["epoch_s"], errors="ignore")
                          .to_csv(index=False))  # no wall clock: the same bytes every run
            last = rows[info["best_epoch"] - 1] if info["best_epoch"] else rows[-1]
            metrics[name] = {"best_epoch": info["best_epoch"], "epochs_run": info["epochs_run"],
                             "best_val_nll": info["best_val_nll"], "val_mse": last["val_mse"],
                             "final_train_nll": rows[-1]["train_nll"],
                             "n_train_samples": info["n_train_sequences"],
                             "n_val_samples": info["n_val_sequences"],
                             "samples_per_s": info["sequences_per_s"],
                             "train_s": info["train_s"], "threads": info["threads"]}
        io.write_json(args.reports_dir / "metrics" / "train_direct.json", metrics)
        headline.write_headline(args.reports_dir, "train_direct", metrics, run)
        for name in configs:
            run.log_artifact(args.models_dir / name)
    return 0


if __name__ == "__main__":
    exit_process(run_cli(main))
