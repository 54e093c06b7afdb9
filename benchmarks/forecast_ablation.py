"""The forecaster ablation and its training seeds (issue: a forecaster worth using, item 10).

    python benchmarks/forecast_ablation.py                # default params, 3 seeds of the two
                                                          # headline rows (22 trainings: 33 min on
                                                          # a 2-core VM at ~110 GFLOP/s)
    python benchmarks/forecast_ablation.py --seeds 1      # one seed each
    python benchmarks/forecast_ablation.py --tiny --out-dir /tmp/abl   # seconds (tests)
    python benchmarks/forecast_ablation.py --only "+ grey-box forces,+ lambda x EoM"
                                      # retrain those rows, keep the others from the JSON

The physics rows: "+ grey-box forces" (``models.greybox``: a network predicts the body forces
and moments, ``physics.eom`` integrates them; pretrained on the recorded forces, fine-tuned
end to end; its force R2 on the test split is recorded) and "+ lambda x EoM" (the forecaster
trained with lambda = 1 times the EoM residual along its predicted trajectory). The
*limited-data* block trains the forecaster and both physics variants on the first
``--limited-segments`` (50) training segments with ``--seeds`` seeds each and puts the
question "does physics give >= 20 % lower 5 s error" to them: paired bootstrap over test
segments of the ratio of median 5 s errors (the seeds' forecasts pooled), verdict by
``evaluation.verdicts.relative_reduction_at_least``.

Trains each variant of the forecaster on the processed train split (early stopping on
validation), scores it with the forecast protocol on the test split against the truth, and
writes ``extra_forecast_ablation.{md,json}`` to ``--out-dir`` (default ``reports/tables``).
The paper's PINN row is read from the forecast stage's ``reports/metrics/forecast.json`` (it
is the pipeline's own rollout of the committed PINN). Not part of ``dvc repro``: the 22
trainings do not fit its 30-minute budget; the table says which commit and data it used.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import sys
import time
from pathlib import Path

import numpy as np
import pandas as pd
from tqdm import tqdm

sys.path.insert(0, str(Path(__file__).resolve().parent))
from common import git_commit, md5  # noqa: E402

from uam_pinn import io
from uam_pinn.data.schema import FORCES_MOMENTS, PLAN, STATES, TRUE_STATES
from uam_pinn.evaluation import forecasts as fcs
from uam_pinn.evaluation import verdicts
from uam_pinn.evaluation.bootstrap import paired_ratio_interval
from uam_pinn.evaluation.forecast_metrics import score
from uam_pinn.evaluation.protocol import ProtocolConfig, horizon_steps
from uam_pinn.models import kinematic
from uam_pinn.pipeline.forecaster_config import forecaster_config
from uam_pinn.pipeline.params import load_params
from uam_pinn.reporting.ablation import markdown
from uam_pinn.sim.vehicle import LiftCruiseVehicle
from uam_pinn.training.forecaster import (
    ForecasterTrainConfig,
    build_sequences,
    train_forecaster,
)
from uam_pinn.training.greybox import (
    GreyBoxConfig,
    force_r2,
    train_greybox,
    train_physics_forecaster,
)

ROOT = Path(__file__).resolve().parents[1]
TRAIN_COLUMNS = ["segment_id", "t", *STATES, *TRUE_STATES, *PLAN, *FORCES_MOMENTS]
BODY = LiftCruiseVehicle().body
#: lambda of the "+ lambda x EoM" rows (the PINN's default).
LAM = 1.0
#: The limited-data question: at least this much lower 5 s error with physics.
TARGET_REDUCTION = 0.2
GREYBOX = "+ grey-box forces"
LAMBDA = "+ lambda x EoM"


def variants(base: ForecasterTrainConfig, plan: ForecasterTrainConfig, seeds: int
             ) -> list[tuple[str, str, ForecasterTrainConfig | None, int]]:
    """(name, what changes, config, number of seeds); the physics rows are trained by
    ``train_model`` according to their name."""
    f = base.feature
    return [
        ("forecaster", f"our defaults (own frame, {f.history_s:g} s history of "
         f"{'line-fitted' if f.history_fit_s > 0 else 'raw'} states, {f.step_s:g} s step, "
         f"{'' if f.kinematic_prior else 'no '}kinematic prior, {base.unroll}-step unroll, "
         f"{'' if base.noise_injection else 'no '}noise injection, {base.lr_schedule.value} "
         "learning rate; the point forecast is the mean of the members' mean paths)", base, seeds),
        ("- kinematic prior", "the network predicts the whole increment, not its residual "
         "over the current velocity's step",
         dataclasses.replace(base, feature=dataclasses.replace(f, kinematic_prior=False)), 1),
        (("- noise injection", "no sensor-scale noise on the training inputs")
         if base.noise_injection else
         ("+ noise injection", "sensor-scale noise (forecaster.noise's sigmas) on the training inputs"))
        + (dataclasses.replace(base, noise_injection=not base.noise_injection), 1),
        ("- multi-step", "single-step training (unroll 1) on the measured state",
         dataclasses.replace(base, unroll=1), 1),
        ("- history", f"history {f.history_step_s:g} s (the current state and one before) "
         f"instead of {f.history_s:g} s",
         dataclasses.replace(base, feature=dataclasses.replace(f, history_s=f.history_step_s)), 1),
        *([("- line fit", "each buffered state the raw measured sample, not the value of the "
            f"least-squares line through the {f.history_fit_s:g} s of samples before it",
            dataclasses.replace(base, feature=dataclasses.replace(f, history_fit_s=0.0)), 1)]
          if f.history_fit_s > 0 else []),
        ("+ flight plan", "the plan at " + ", ".join(f"{x:g}" for x in plan.feature.plan_lookahead_s)
         + " s after each step; prior: the plan's own motion over the step", plan, seeds),
        ("+ flight plan, kinematic prior", "the plan as an input, but the kinematic prior "
         "instead of the plan's motion",
         dataclasses.replace(plan, feature=dataclasses.replace(plan.feature, plan_prior=False,
                                                               kinematic_prior=True)), 1),
        (GREYBOX, "a network predicts the body forces and moments, physics.eom integrates them "
         f"({GreyBoxConfig().substeps} RK4 sub-steps per {f.step_s:g} s step); pretrained on the "
         "recorded forces, then fine-tuned "
         "end to end; no kinematic prior (the equations of motion are the whole mean step)",
         dataclasses.replace(base, feature=dataclasses.replace(f, kinematic_prior=False)), 1),
        (LAMBDA, f"the forecaster's loss plus lambda = {LAM:g} x the EoM residual along its "
         "predicted trajectory (recorded step-mean forces)", base, 1),
    ]


def train_model(name: str, train: pd.DataFrame, val: pd.DataFrame, cfg: ForecasterTrainConfig):
    """(model, info) of one row: the grey-box and lambda rows by their trainers, the rest as
    the forecaster."""
    if name.startswith(GREYBOX):
        return train_greybox(train, val, cfg, BODY, GreyBoxConfig())
    if name.startswith(LAMBDA):
        return train_physics_forecaster(train, val, cfg, BODY, LAM)
    return train_forecaster(train, val, cfg)


def limited_variants(base: ForecasterTrainConfig, seeds: int, n_segments: int
                     ) -> list[tuple[str, str, ForecasterTrainConfig, int]]:
    """The limited-data block: the forecaster and its two physics variants."""
    tag = f" ({n_segments} segments)"
    nokin = dataclasses.replace(base, feature=dataclasses.replace(base.feature,
                                                                  kinematic_prior=False))
    return [("forecaster" + tag, f"the forecaster on the first {n_segments} training segments",
             base, seeds),
            (GREYBOX + tag, "the grey-box model on the same segments", nokin, seeds),
            (LAMBDA + tag, f"lambda = {LAM:g} x EoM on the same segments", base, seeds)]


def _keep_segments(df: pd.DataFrame, n: int | None) -> pd.DataFrame:
    if n is None:
        return df
    keep = np.sort(df["segment_id"].unique())[:n]
    return df[df["segment_id"].isin(keep)]


def _score_row(name: str, model, origins, proto, truth, cv_err, envelope, hs, seed: int):
    rng = np.random.default_rng([seed, 0xAB])
    fc = fcs.forecaster_forecast(name, model, origins, proto, rng)
    sc = score(fc, truth[..., 0:3], origins.truth_vel_ned, truth[..., 9:12], cv_err,
               envelope, origins.segment_ids, origins.accel, horizons_s=proto.horizons_s)
    h5 = sc.horizons[hs.index("5")] if "5" in hs else None
    out = {"median_ft": {h: sc.horizons[i].pos_err_median_ft for i, h in enumerate(hs)},
           "coverage_5s": list(h5.coverage) if h5 is not None and h5.coverage else None,
           "diverged": int(sum(x.n_diverged for x in sc.horizons))}
    return out, sc.pos_error[:, _compare_index(hs)]


def _compare_index(hs: list[str]) -> int:
    """The horizon the limited-data block compares at: 5 s, or the longest one when the
    protocol has no 5 s horizon (tiny test params)."""
    return hs.index("5") if "5" in hs else len(hs) - 1


def _test_force_r2(model, test_frame: pd.DataFrame, origins_stride_s: float) -> dict:
    """Force R2 of a grey-box model on the test split: its member-mean forces at step 0 of
    each test sequence (measured history) against the recorded step-mean forces."""
    seq = build_sequences(test_frame, model.feature, 1, origins_stride_s, with_forces=True)
    fm = model.forces(seq.buffer.double()).mean(0).numpy()
    return force_r2(fm, seq.forces[:, 0].numpy())


def limited_data_verdicts(rows: list[dict], segment_ids: np.ndarray, n_seeds: int) -> list[dict]:
    """Each physics row of the limited-data block against the forecaster there: the ratio of
    median 5 s errors (physics / forecaster) with its paired bootstrap interval over test
    segments, seeds pooled (seed k paired with seed k), and the >= 20 % verdict."""
    by = {r["name"]: r for r in rows if r.get("errors_5s")}
    plain = next((r for n, r in by.items() if n.startswith("forecaster (")), None)
    out = []
    if plain is None:
        return out
    for name, row in by.items():
        if row is plain:
            continue
        k = min(len(row["errors_5s"]), len(plain["errors_5s"]))
        a = np.concatenate([np.asarray(e, float) for e in row["errors_5s"][:k]])
        b = np.concatenate([np.asarray(e, float) for e in plain["errors_5s"][:k]])
        groups = np.tile(segment_ids, k)
        iv = paired_ratio_interval(np.where(np.isnan(a), np.inf, a), np.where(np.isnan(b), np.inf, b),
                                   groups)
        v = verdicts.relative_reduction_at_least(iv, TARGET_REDUCTION, k, trained=True)
        out.append({"model": name, "vs": plain["name"], "ratio_5s": [iv.estimate, iv.lo, iv.hi],
                    "seeds": k, "verdict": v.label, "reason": v.reason})
    return out


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawTextHelpFormatter)
    ap.add_argument("--params", type=Path, default=ROOT / "params.yaml")
    ap.add_argument("--data-dir", type=Path, default=ROOT / "data" / "processed")
    ap.add_argument("--forecast-json", type=Path, default=ROOT / "reports" / "metrics" / "forecast.json")
    ap.add_argument("--out-dir", type=Path, default=ROOT / "reports" / "tables")
    ap.add_argument("--seeds", type=int, default=3, help="training seeds of the headline rows "
                    "and of the limited-data block")
    ap.add_argument("--limited-segments", type=int, default=50,
                    help="training segments of the limited-data block (0: no block)")
    ap.add_argument("--only", default=None, help="comma-separated row names to (re)train; the "
                    "other rows are kept from the existing JSON in --out-dir")
    ap.add_argument("--tiny", action="store_true", help="a few segments, 2 members, 1 epoch")
    args = ap.parse_args(argv)
    if args.seeds < 1:
        ap.error(f"--seeds {args.seeds}: must be at least 1")
    if args.limited_segments < 0:
        ap.error(f"--limited-segments {args.limited_segments}: must be >= 0")
    params = load_params(args.params)
    base, plan = forecaster_config(params), forecaster_config(params, plan=True)
    n_seg = None
    if args.tiny:
        small = {"members": 2, "hidden": (16,), "epochs": 1, "max_val_sequences": 200}
        base, plan = (dataclasses.replace(c, **small) for c in (base, plan))
        n_seg = 4
    f = params.forecast
    proto = ProtocolConfig(origin_step_s=f.origin_step_s, history_s=f.history_s,
                           horizons_s=tuple(f.horizons_s), dt_s=params.base.dt_s)
    paths = {s: args.data_dir / f"{s}.parquet" for s in ("train", "val", "test")}
    for p in paths.values():
        if not p.is_file():
            raise SystemExit(f"error: {p}: not found (run `dvc repro preprocess` first)")
    table = variants(base, plan, args.seeds)
    n_lim = args.limited_segments if not args.tiny else min(args.limited_segments, 2)
    if n_lim:
        table += limited_variants(base, args.seeds, n_lim)
    names = [t[0] for t in table]
    only = None if args.only is None else [x.strip() for x in args.only.split(",") if x.strip()]
    if only is not None and (not only or set(only) - set(names)):
        ap.error(f"--only {args.only!r}: unknown row(s); allowed: {', '.join(names)}")
    old_json = args.out_dir / "extra_forecast_ablation.json"
    kept = {}
    if only is not None and old_json.is_file():
        old = json.loads(old_json.read_text())
        kept = {r["name"]: {"provenance": old.get("provenance", {}), **r} for r in old["rows"]
                if r.get("per_seed")}  # a row of an earlier table keeps its own provenance
    train = _keep_segments(pd.read_parquet(paths["train"], columns=TRAIN_COLUMNS), n_seg)
    val = _keep_segments(pd.read_parquet(paths["val"], columns=TRAIN_COLUMNS), n_seg)
    test_frame = _keep_segments(pd.read_parquet(paths["test"], columns=TRAIN_COLUMNS), n_seg)
    test = _keep_segments(pd.read_parquet(paths["test"], columns=list(fcs.FORECAST_COLUMNS)),
                          n_seg)
    n_plan = int(horizon_steps(proto).max()) + int(plan.feature.plan_offsets.max()) + 1
    origins = fcs.origin_set(test, proto, n_plan)
    del test
    cv = kinematic.constant_velocity(origins.history, proto.dt_s, proto.horizons_s,
                                     f.fit_window_s)
    truth = origins.truth
    cv_err = np.linalg.norm(cv.pos_mean - truth[..., 0:3], axis=-1)
    envelope = fcs.envelope_from(train)
    hs = [f"{h:g}" for h in proto.horizons_s]
    provenance = {"commit": git_commit(), "when": time.strftime("%Y-%m-%d"),
                  "test_md5": md5(paths["test"])[:12], "n_test_origins": len(origins)}

    rows = []
    todo = [t for t in table if only is None or t[0] in only or t[0] not in kept]
    bar = tqdm(total=sum(t[3] for t in todo), desc="ablation", unit="model")
    for name, what, cfg, n in table:
        if only is not None and name not in only and name in kept:
            rows.append(kept[name])
            continue
        limited = name.endswith("segments)")
        tr = _keep_segments(train, n_lim) if limited else train
        per_seed, errors = [], []
        for seed in range(n):
            t0 = time.perf_counter()
            model, info = train_model(name, tr, val, dataclasses.replace(cfg, seed=seed))
            train_s = time.perf_counter() - t0
            res, err5 = _score_row(name, model, origins, proto, truth, cv_err, envelope, hs, seed)
            res["train_s"] = train_s
            if name.startswith(GREYBOX):
                res["force_r2_test"] = _test_force_r2(model, test_frame, cfg.origins_stride_s)
                res["force_r2_val_pretrained"] = info.get("force_r2_val_pretrained")
            per_seed.append(res)
            if limited:
                errors.append([None if not np.isfinite(e) else float(e) for e in err5])
            bar.update(1)
        row = {"name": name, "description": what, "seeds": list(range(n)),
               "per_seed": per_seed, "source": "trained here", "provenance": provenance}
        if limited:
            row["errors_5s"] = errors
            row["errors_at_s"] = float(hs[_compare_index(hs)])
        rows.append(row)
    bar.close()
    for i, (model, label, what) in enumerate(REFERENCE_ROWS):
        if any(r["name"] == label for r in rows):
            continue
        row = _stage_row(args.forecast_json, hs, model, label, what)
        if row is not None:
            rows.insert(i, row)
    errs = [dict(r, errors_5s=[[np.inf if e is None else e for e in x] for x in r["errors_5s"]])
            for r in rows if r.get("errors_5s")]
    summary = {"horizons_s": list(proto.horizons_s), "rows": rows, "tiny": args.tiny,
               "limited_data": limited_data_verdicts(errs, origins.segment_ids, args.seeds),
               "provenance": provenance}
    io.write_json(args.out_dir / "extra_forecast_ablation.json", summary)
    io.write_text(args.out_dir / "extra_forecast_ablation.md", markdown(summary))
    print(markdown(summary))
    return 0


#: Rows read from the forecast stage's results: (model key, row name, what it is).
REFERENCE_ROWS = (
    ("pinn", "paper PINN", "absolute state in, 5 ms step, single-step training (the forecast "
     "stage's rollout of models/pinn)"),
    ("plan_following", "follows the flight plan", "naive: the aircraft is where its plan says "
     "(the forecast stage's baseline for the plan model)"),
)


def _stage_row(path: Path, hs: list[str], model: str, label: str, what: str) -> dict | None:
    """One model's forecast-protocol scores from the forecast stage, if present."""
    if not path.is_file():
        return None
    summary = json.loads(path.read_text())
    try:
        per_h = summary["splits"]["test"]["models"][model]["horizons"]
    except KeyError:
        return None
    h5 = per_h.get("5", {})
    return {"name": label, "description": what, "seeds": [0],
            "source": str(path.relative_to(ROOT)) if path.is_relative_to(ROOT) else str(path),
            "per_seed": [{"median_ft": {h: per_h.get(h, {}).get("pos_err_median_ft") for h in hs},
                          "coverage_5s": h5.get("coverage"),
                          "diverged": int(sum((d.get("n_diverged") or 0) for d in per_h.values())),
                          "train_s": None}]}


if __name__ == "__main__":
    sys.exit(main())
