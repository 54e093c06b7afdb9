"""The forecaster ablation and its training seeds (issue: a forecaster worth using, item 10).

    python benchmarks/forecast_ablation.py                # default params, 3 seeds of the two
                                                          # headline rows (~20 min on 2 cores)
    python benchmarks/forecast_ablation.py --seeds 1      # one seed each
    python benchmarks/forecast_ablation.py --tiny --out-dir /tmp/abl   # seconds (tests)

Trains each variant of the forecaster on the processed train split (early stopping on
validation), scores it with the forecast protocol on the test split against the truth, and
writes ``extra_forecast_ablation.{md,json}`` to ``--out-dir`` (default ``reports/tables``).
The paper's PINN row is read from the forecast stage's ``reports/metrics/forecast.json`` (it
is the pipeline's own rollout of the committed PINN). Not part of ``dvc repro``: the ~10
trainings do not fit its 30-minute budget; the table says which commit and data it used.
"""

from __future__ import annotations

import argparse
import dataclasses
import hashlib
import json
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pandas as pd
from tqdm import tqdm

from uam_pinn import io
from uam_pinn.data.schema import PLAN, STATES, TRUE_STATES
from uam_pinn.evaluation import forecasts as fcs
from uam_pinn.evaluation.forecast_metrics import score
from uam_pinn.evaluation.protocol import ProtocolConfig, horizon_steps
from uam_pinn.models import kinematic
from uam_pinn.pipeline.forecaster_config import forecaster_config
from uam_pinn.pipeline.params import load_params
from uam_pinn.reporting.ablation import markdown
from uam_pinn.training.forecaster import ForecasterTrainConfig, train_forecaster

ROOT = Path(__file__).resolve().parents[1]
TRAIN_COLUMNS = ["segment_id", "t", *STATES, *TRUE_STATES, *PLAN]


def variants(base: ForecasterTrainConfig, plan: ForecasterTrainConfig, seeds: int
             ) -> list[tuple[str, str, ForecasterTrainConfig | None, int]]:
    """(name, what changes, config or None = not built, number of seeds)."""
    f = base.feature
    return [
        ("forecaster", "our defaults (own frame, 1 s history, 0.1 s step, kinematic prior, "
         "5-step unroll, noise injection)", base, seeds),
        ("- kinematic prior", "the network predicts the whole increment, not its residual "
         "over the current velocity's step",
         dataclasses.replace(base, feature=dataclasses.replace(f, kinematic_prior=False)), 1),
        ("- noise injection", "no sensor-scale noise on the training inputs",
         dataclasses.replace(base, noise_injection=False), 1),
        ("- multi-step", "single-step training (unroll 1) on the measured state",
         dataclasses.replace(base, unroll=1), 1),
        ("- history", f"history {f.history_step_s:g} s (the current state and one before) "
         f"instead of {f.history_s:g} s",
         dataclasses.replace(base, feature=dataclasses.replace(f, history_s=f.history_step_s)), 1),
        ("+ flight plan", "the plan at " + ", ".join(f"{x:g}" for x in plan.feature.plan_lookahead_s)
         + " s after each step; prior: the plan's own motion over the step", plan, seeds),
        ("+ flight plan, kinematic prior", "the plan as an input, but the kinematic prior "
         "instead of the plan's motion",
         dataclasses.replace(plan, feature=dataclasses.replace(plan.feature, plan_prior=False,
                                                               kinematic_prior=True)), 1),
        ("+ grey-box forces", "network -> body forces, physics.eom integrates", None, 0),
        ("+ lambda x EoM", "the PINN loss on the forecaster", None, 0),
    ]


def _md5(path: Path) -> str:
    return hashlib.md5(path.read_bytes()).hexdigest()


def _commit() -> str:
    try:
        return subprocess.run(["git", "rev-parse", "--short", "HEAD"], cwd=ROOT, text=True,
                              capture_output=True, check=True).stdout.strip()
    except (OSError, subprocess.CalledProcessError):
        return "unknown"


def _keep_segments(df: pd.DataFrame, n: int | None) -> pd.DataFrame:
    if n is None:
        return df
    keep = np.sort(df["segment_id"].unique())[:n]
    return df[df["segment_id"].isin(keep)]


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawTextHelpFormatter)
    ap.add_argument("--params", type=Path, default=ROOT / "params.yaml")
    ap.add_argument("--data-dir", type=Path, default=ROOT / "data" / "processed")
    ap.add_argument("--forecast-json", type=Path, default=ROOT / "reports" / "metrics" / "forecast.json")
    ap.add_argument("--out-dir", type=Path, default=ROOT / "reports" / "tables")
    ap.add_argument("--seeds", type=int, default=3, help="training seeds of the headline rows")
    ap.add_argument("--tiny", action="store_true", help="a few segments, 2 members, 1 epoch")
    args = ap.parse_args(argv)
    if args.seeds < 1:
        ap.error(f"--seeds {args.seeds}: must be at least 1")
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
    train = _keep_segments(pd.read_parquet(paths["train"], columns=TRAIN_COLUMNS), n_seg)
    val = _keep_segments(pd.read_parquet(paths["val"], columns=TRAIN_COLUMNS), n_seg)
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

    rows = []
    table = variants(base, plan, args.seeds)
    jobs = sum(n for *_, n in table)
    bar = tqdm(total=jobs, desc="ablation", unit="model")
    for name, what, cfg, n in table:
        per_seed = []
        for seed in range(n):
            t0 = time.perf_counter()
            model, _ = train_forecaster(train, val, dataclasses.replace(cfg, seed=seed))
            train_s = time.perf_counter() - t0
            rng = np.random.default_rng([seed, 0xAB])
            fc = fcs.forecaster_forecast(name, model, origins, proto, rng)
            sc = score(fc, truth[..., 0:3], origins.truth_vel_ned, truth[..., 9:12], cv_err,
                       envelope, origins.segment_ids, origins.accel, horizons_s=proto.horizons_s)
            h5 = sc.horizons[hs.index("5")] if "5" in hs else None
            per_seed.append({
                "median_ft": {h: sc.horizons[i].pos_err_median_ft for i, h in enumerate(hs)},
                "coverage_5s": list(h5.coverage) if h5 is not None and h5.coverage else None,
                "diverged": int(sum(x.n_diverged for x in sc.horizons)),
                "train_s": train_s})
            bar.update(1)
        rows.append({"name": name, "description": what, "seeds": list(range(n)),
                     "per_seed": per_seed, "source": "trained here" if n else "not built"})
    bar.close()
    for i, (model, label, what) in enumerate(REFERENCE_ROWS):
        row = _stage_row(args.forecast_json, hs, model, label, what)
        if row is not None:
            rows.insert(i, row)
    summary = {"horizons_s": list(proto.horizons_s), "rows": rows, "tiny": args.tiny,
               "provenance": {"commit": _commit(), "when": time.strftime("%Y-%m-%d"),
                              "test_md5": _md5(paths["test"])[:12],
                              "n_test_origins": len(origins)}}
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
