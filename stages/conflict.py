"""DVC stage `conflict`: P(loss of separation) from every forecaster, scored on encounters.

    python stages/conflict.py --params params.yaml --encounters-dir data/encounters
        --models-dir models --out-dir reports

Fits constant velocity's Gaussian spread and tunes the IMM on the validation encounters, then
forecasts both aircraft of every scored pair (CV + spread, IMM, and the models named in
``conflict.models``: the paper's one-step models rolled out, the forecasters with their own
rollout, the plan model with both aircraft's flight plans; each forecaster also as
``<name>_recal``, its variance rescaled per horizon and axis on the validation encounters as
constant velocity's spread is), turns each pair's forecasts into P(LoS) per separation minimum
and scores them against the realised outcomes. Writes reports/metrics/conflict.json,
reports/tables/conflict.{md,csv} and reports/figures/extra_conflict_reliability.png.
"""

from __future__ import annotations

import argparse
import time
from pathlib import Path

import numpy as np
import pandas as pd

from uam_pinn import io
from uam_pinn.conflict import evaluate as cf
from uam_pinn.models.forecaster import load_forecaster
from uam_pinn.models.loading import load_predictor
from uam_pinn.pipeline import headline, tracking
from uam_pinn.pipeline.params import load_params
from uam_pinn.pipeline.stage import exit_process, run_cli
from uam_pinn.reporting import conflict as report
from uam_pinn.sim.encounters import EncounterSet


def _load(directory: Path, prefix: str) -> EncounterSet:
    es = EncounterSet.from_frames(pd.read_parquet(directory / f"{prefix}encounters.parquet"),
                                  pd.read_parquet(directory / f"{prefix}pairs.parquet"))
    keep = ~es.pairs["diverged"].to_numpy(bool)
    return es, keep


def model_dir(models_dir: Path, name: str) -> Path:
    """Where a model named in ``conflict.models`` lives (as the train stages write them)."""
    return (models_dir / name if name in ("pinn", *FORECASTERS)
            else models_dir / "baselines" / name)


#: Models of ``conflict.models`` that are multi-step forecasters (own rollout, own loader).
FORECASTERS = ("forecaster", "forecaster_plan")


def _flat(a: np.ndarray) -> np.ndarray:
    return a.reshape(-1, *a.shape[2:])  # (P, 2, ...) -> (2P, ...), pair-major


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawTextHelpFormatter)
    ap.add_argument("--params", required=True, type=Path)
    ap.add_argument("--encounters-dir", required=True, type=Path)
    ap.add_argument("--models-dir", required=True, type=Path)
    ap.add_argument("--out-dir", required=True, type=Path)
    args = ap.parse_args(argv)
    params = load_params(args.params)
    e, c = params.encounters, params.conflict
    settings = cf.ConflictSettings(
        horizon_s=e.horizon_s, step_s=c.step_s, dt_s=params.base.dt_s, history_s=e.history_s,
        fit_window_s=c.fit_window_s, separation=tuple((s.h_ft, s.v_ft) for s in e.separation),
        n_samples=c.n_samples, band=c.band, n_bins=c.n_bins, detection=c.detection,
        min_bin_count=c.min_bin_count, n_paths=c.n_paths, max_members=c.max_members,
        imm_tune=c.imm_tune,
        seed=params.base.seed)
    # Everything that can be refused is checked before any output is written.
    models = {name: load_predictor(model_dir(args.models_dir, name))
              for name in c.models if name not in FORECASTERS}
    forecasters = {name: load_forecaster(model_dir(args.models_dir, name))
                   for name in c.models if name in FORECASTERS}
    test, keep = _load(args.encounters_dir, "")
    val, val_keep = _load(args.encounters_dir, "val_")
    plans = (_flat(test.plan_from_origin()[keep])
             if any(f.uses_plan for f in forecasters.values()) else None)
    with tracking.stage_run("conflict", {"base": params.base, "encounters": e, "conflict": c},
                            required=params.tracking.required) as run:
        t0 = time.perf_counter()
        vh = _flat(val.history[val_keep])
        vt = _flat(cf.truth_at(val.t_future, val.future_true[val_keep], settings.horizons_s))
        spread, imm_cfg, chosen = cf.fit_baselines(vh, vt, settings)
        vplans = (_flat(val.plan_from_origin()[val_keep]) if plans is not None else None)
        plan_spread = cf.fit_plan_spread(vplans, vt, settings) if vplans is not None else None
        scales, chosen["recalibration_variance_factor_NED"] = cf.recalibrate(
            vh, vt, forecasters, settings, vplans)
        hist = _flat(test.history[keep])
        t_fc = {}
        t1 = time.perf_counter()
        forecasts = cf.forecast_baselines(hist, spread, imm_cfg, settings, plans, plan_spread)
        t_fc["baselines"] = time.perf_counter() - t1
        t1 = time.perf_counter()
        forecasts.update(cf.forecast_models(hist, models, settings))
        t_fc["models"] = time.perf_counter() - t1
        t1 = time.perf_counter()
        fc_models = cf.forecast_forecasters(hist, forecasters, settings, plans)
        forecasts.update(fc_models)
        forecasts.update({f"{name}_recal": scales[name].apply(fc)
                          for name, fc in fc_models.items()})
        t_fc["forecasters"] = time.perf_counter() - t1
        outcomes = {lv: test.outcome(*sep)[keep]
                    for lv, sep in zip(test.level_names, test.separation)}
        res = cf.score(forecasts, outcomes, settings, origins=hist[:, -1, 0:3])
        cv = res["models"]["constant_velocity"]
        for name, levels in res["models"].items():
            for lv, s in levels.items():
                s["brier_vs_cv"] = s["brier"] / cv[lv]["brier"] if cv[lv]["brier"] else None
        summary = {"n_pairs": int(keep.sum()), "n_diverged": int((~keep).sum()),
                   "models": res["models"], "chosen": chosen,
                   "seconds": {"forecast": t_fc, "probability": res["seconds"],
                               "total": time.perf_counter() - t0},
                   "settings": {"horizon_s": settings.horizon_s, "step_s": settings.step_s,
                                "n_samples": settings.n_samples,
                                "max_members": settings.max_members,
                                "separation": [list(s) for s in settings.separation]}}
        report.write_outputs(summary, args.out_dir)
        io.write_json(args.out_dir / "metrics" / "conflict.json", summary)
        headline.write_headline(args.out_dir, "conflict", summary, run)
        run.log_artifact(args.out_dir / "metrics" / "conflict.json", "metrics")
        for sub in ("tables/conflict.md", "figures/extra_conflict_reliability.png"):
            run.log_artifact(args.out_dir / sub)
    return 0


if __name__ == "__main__":
    exit_process(run_cli(main))
