"""DVC stage `forecast`: the forecast protocol, every model and baseline against the truth.

    python stages/forecast.py --params params.yaml --data-dir data/processed --models-dir models
        --out-dir reports

Fits the kinematic baselines' spreads and tunes the IMM on the validation split, then scores
every forecaster on the test and OOD splits (the multi-step `forecaster` and `forecaster_plan`,
the direct `direct` and `direct_plan`; the plan models also see each origin's flight plan;
every forecaster also as `<name>_recal`, its variance rescaled per horizon and axis on
validation) (docs/design.md, "Evaluation protocol"). Writes
reports/metrics/forecast.json, reports/tables/forecast.md and forecast_ood.md,
reports/plots/forecast_error_vs_horizon{,_ood}.csv and
reports/figures/extra_forecast_error_vs_horizon.png.
"""

from __future__ import annotations

import argparse
import dataclasses
import time
from pathlib import Path

import pyarrow.parquet as pq

from uam_pinn import io
from uam_pinn.data.validate import check_finite, open_segments
from uam_pinn.evaluation import forecasts as fcs
from uam_pinn.evaluation import suite
from uam_pinn.models.forecaster_loading import load_forecaster_folder
from uam_pinn.pipeline import headline, tracking
from uam_pinn.pipeline.forecast_config import forecast_settings
from uam_pinn.pipeline.params import load_params
from uam_pinn.pipeline.stage import exit_process, run_cli
from uam_pinn.reporting import forecast as fc_report

#: The one-step models rolled out (the 5 ms constant-velocity model is replaced by the
#: kinematic constant-velocity baseline fitted over the history).
ROLLED = ("pinn", "physics_free", "standard_nn", "gmr", "persistence")
#: The forecasters scored with their own forecast: the multi-step ones (150 learned 0.1 s steps
#: to 15 s) and the direct ones (every horizon in one call); each ``*_plan`` one reads the plan.
FORECASTERS = ("forecaster", "forecaster_plan", "direct", "direct_plan")


def _read(path: Path):
    pf = open_segments(path, fcs.FORECAST_COLUMNS)
    table = pf.read(columns=list(fcs.FORECAST_COLUMNS))
    check_finite(table, path, fcs.FORECAST_COLUMNS[3:])
    return table.to_pandas()


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawTextHelpFormatter)
    ap.add_argument("--params", required=True, type=Path)
    ap.add_argument("--data-dir", required=True, type=Path)
    ap.add_argument("--models-dir", required=True, type=Path)
    ap.add_argument("--out-dir", required=True, type=Path)
    args = ap.parse_args(argv)
    params = load_params(args.params)
    f = params.forecast
    settings = forecast_settings(params)
    # Everything that can be refused is checked before any output is written.
    loaded = suite.load_models(args.models_dir, args.data_dir / "scaler.json")
    models = {name: loaded[name] for name in ROLLED}
    forecasters = {name: load_forecaster_folder(args.models_dir / name) for name in FORECASTERS}
    n_plan = fcs.plan_samples_needed(forecasters, settings.protocol)
    frames = {split: _read(args.data_dir / f"{split}.parquet") for split in ("val", "test", "ood")}
    train_path = args.data_dir / "train.parquet"
    open_segments(train_path, ("u_true", "v_true", "w_true"))
    envelope = fcs.envelope_from(pq.read_table(train_path, columns=["u_true", "v_true", "w_true"])
                                 .to_pandas())
    with tracking.stage_run("forecast", {"base": params.base, "forecast": f},
                            required=params.tracking.required) as run:
        for split, context in (("train", "training"), ("val", "validation"),
                               ("test", "evaluation"), ("ood", "evaluation")):
            run.log_dataset(args.data_dir / f"{split}.parquet", context)
        t0 = time.perf_counter()
        origins = {split: fcs.origin_set(df, settings.protocol, n_plan)
                   for split, df in frames.items()}
        del frames
        spreads, imm_cfg, chosen = fcs.fit_on_validation(origins["val"], settings)
        scales, chosen["recalibration"] = fcs.fit_recalibration(origins["val"], forecasters,
                                                                settings)
        splits = {}
        for split in ("test", "ood"):
            splits[split], _ = fcs.forecast_split(origins[split], models, spreads, imm_cfg,
                                                  envelope, settings, split, forecasters,
                                                  scales)
        result = fcs.ForecastResult(splits=splits, chosen=chosen,
                                    horizons_s=settings.protocol.horizons_s, envelope=envelope)
        summary = fc_report.summarise(result, settings)
        summary["wall_time_s"] = time.perf_counter() - t0
        summary["settings"] = fc_report._json_safe(dataclasses.asdict(settings))
        fc_report.write_outputs(summary, args.out_dir)
        io.write_json(args.out_dir / "metrics" / "forecast.json", summary)
        headline.write_headline(args.out_dir, "forecast", summary, run)
        run.log_artifact(args.out_dir / "metrics" / "forecast.json", "metrics")
        for sub in ("tables/forecast.md", "tables/forecast_ood.md",
                    "figures/extra_forecast_error_vs_horizon.png"):
            run.log_artifact(args.out_dir / sub)
    return 0


if __name__ == "__main__":
    exit_process(run_cli(main))
