"""Where the forecasters fail: what their diverged forecasts are, and how their errors depend on
how far the aircraft is from its flight plan at the forecast origin.

    python benchmarks/forecast_failures.py          # test and OOD splits, ~3 min on 2 cores

The pipeline's two forecasters (``models/forecaster``, ``models/forecaster_plan``: the forecast
stage's seed-0 models) forecast every protocol origin of the split from the measured history
(and the plan), as in the forecast stage (the mean of the members' mean paths). Constant
velocity and plan following forecast the same origins.

1. *Diverged forecasts* (``evaluation.forecast_metrics.divergence_rules``: non-finite, out of
   the envelope, or position error above 10x constant velocity's): each one with its error,
   constant velocity's error, its horizon and regime, and the plan offset at its origin.
2. *Error by plan offset*: origins binned by the 3-D distance (ft) between the measured
   position at the origin and the plan's position at the same time (``ref_x, ref_y, ref_z``);
   per bin the share of origins and segments and each forecast's median 3-D error (ft).

Writes ``extra_forecast_failures.{md,json}`` to ``--out-dir`` (default ``reports/tables``). Not
part of ``dvc repro``; the file says which commit and data it used.
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

import numpy as np
import pandas as pd
import pyarrow.parquet as pq

sys.path.insert(0, str(Path(__file__).resolve().parent))
from common import provenance  # noqa: E402

from uam_pinn import io
from uam_pinn.evaluation import forecasts as fcs
from uam_pinn.evaluation.forecast_metrics import RULES, divergence_rules
from uam_pinn.models import kinematic
from uam_pinn.models.forecaster import load_forecaster
from uam_pinn.pipeline.forecast_config import forecast_settings
from uam_pinn.pipeline.params import load_params

ROOT = Path(__file__).resolve().parents[1]
MODELS = {"forecaster": "forecaster (no plan)", "forecaster_plan": "forecaster + flight plan"}
BASELINES = {"constant_velocity": "constant velocity", "plan_following": "plan following"}
#: Plan-offset bin edges (ft).
OFFSET_BINS_FT = (0.0, 5.0, 20.0, 50.0, np.inf)


def plan_offset_ft(origins: fcs.OriginSet) -> np.ndarray:
    """(N,) 3-D distance (ft) from the measured position at each origin to the plan's position
    at the same time (the first plan sample)."""
    return np.linalg.norm(origins.plan[:, 0, 0:3] - origins.history[:, -1, 0:3], axis=-1)


def offset_table(offset_ft: np.ndarray, segment_ids: np.ndarray, errors: dict[str, np.ndarray],
                 bins: tuple[float, ...] = OFFSET_BINS_FT) -> list[dict]:
    """One row per offset bin [lo, hi): origin count and share, segment count, and per forecast
    the median over the bin's origins of its (N, H) errors at each horizon (NaN entries, the
    horizons not valid for an origin, left out; None where none is left). A diverged forecast's
    error is its real error here (the protocol's medians would count it as +inf)."""
    rows = []
    for lo, hi in zip(bins[:-1], bins[1:]):
        sel = (offset_ft >= lo) & (offset_ft < hi)
        med = {}
        for name, err in errors.items():
            cols = []
            for col in err[sel].T:
                col = col[np.isfinite(col)]
                cols.append(float(np.median(col)) if col.size else None)
            med[name] = cols
        rows.append({"lo_ft": lo, "hi_ft": None if np.isinf(hi) else hi, "n": int(sel.sum()),
                     "share": float(sel.mean()) if len(sel) else 0.0,
                     "n_segments": int(len(np.unique(segment_ids[sel]))), "median_ft": med})
    return rows


def diverged_cases(err: np.ndarray, cv_err: np.ndarray, rules: dict[str, np.ndarray],
                   valid: np.ndarray, horizons_s: tuple[float, ...], origins: fcs.OriginSet,
                   offset_ft: np.ndarray) -> list[dict]:
    """Every diverged forecast (a valid horizon of an origin that breaks a rule), non-finite
    errors (None) first, then the largest error first: rule, horizon (s), its error and constant velocity's (ft), regime, segment, origin
    index and the plan offset at the origin (ft)."""
    cases = []
    for rule in RULES:
        for n, h in zip(*np.nonzero(rules[rule] & valid)):
            cases.append({"rule": rule, "horizon_s": float(horizons_s[h]),
                          "error_ft": _finite(err[n, h]), "cv_error_ft": _finite(cv_err[n, h]),
                          "regime": str(origins.regime[n]),
                          "segment_id": int(origins.segment_ids[n]),
                          "origin_index": int(origins.origin_index[n]),
                          "plan_offset_ft": float(offset_ft[n])})
    return sorted(cases, key=lambda c: -np.inf if c["error_ft"] is None else -c["error_ft"])


def _finite(v: float) -> float | None:
    """JSON-safe: None for a non-finite value."""
    return float(v) if np.isfinite(v) else None


def _f(v: float | None) -> str:
    return "n/a" if v is None or not np.isfinite(v) else f"{v:.3g}"


def split_result(split: str, data_dir: Path, models: dict, settings, envelope) -> dict:
    p = settings.protocol
    df = pd.read_parquet(data_dir / f"{split}.parquet", columns=list(fcs.FORECAST_COLUMNS))
    origins = fcs.origin_set(df, p, fcs.plan_samples_needed(models, p))
    del df
    truth = origins.truth[..., 0:3]
    valid = np.isfinite(truth[..., 0])
    cv = kinematic.constant_velocity(origins.history, p.dt_s, p.horizons_s,
                                     settings.fit_window_s)
    pf = kinematic.plan_following(origins.plan, p.dt_s, p.horizons_s)
    errors = {"constant_velocity": np.linalg.norm(cv.pos_mean - truth, axis=-1),
              "plan_following": np.linalg.norm(pf.pos_mean - truth, axis=-1)}
    offset = plan_offset_ft(origins)
    out = {"n_origins": len(origins), "n_segments": int(len(np.unique(origins.segment_ids))),
           "diverged": {}}
    for i, (name, model) in enumerate(models.items()):
        rng = np.random.default_rng([settings.seed, 0xFA, i])
        fc = fcs.forecaster_forecast(name, model, origins, p, rng)
        errors[name] = np.linalg.norm(fc.pos_mean - truth, axis=-1)
        rules = divergence_rules(fc, errors["constant_velocity"], truth, envelope)
        out["diverged"][name] = diverged_cases(errors[name], errors["constant_velocity"], rules,
                                               valid, p.horizons_s, origins, offset)
    out["offset_bins"] = offset_table(offset, origins.segment_ids, errors)
    out["plan_offset_ft"] = {"median": float(np.median(offset)),
                             "p90": float(np.percentile(offset, 90)),
                             "p99": float(np.percentile(offset, 99))}
    return out


def markdown(result: dict) -> str:
    hz = result["horizons_s"]
    prov = result["provenance"]
    lines = ["# Where the forecasters fail (against the truth)", "",
             "The pipeline's seed-0 forecasters on every protocol origin, their point forecasts "
             "(the mean of the members' mean paths) as the forecast stage scores them. Built by "
             f"`python benchmarks/forecast_failures.py` ({prov['when']}, {prov['machine']}; "
             f"commit {prov['commit']}; data md5 "
             + ", ".join(f"{k} {v}" for k, v in prov["data_md5"].items())
             + f"; {prov['seconds']:.0f} s).", ""]
    for split, res in result["splits"].items():
        off = res["plan_offset_ft"]
        lines += [f"## {split} split: {res['n_origins']} origins, {res['n_segments']} segments",
                  "", "### Diverged forecasts", "",
                  "Diverged = non-finite, out of the envelope, or position error above 10x "
                  "constant velocity's at the same origin and horizon (the protocol's rule). "
                  "Plan offset: distance from the aircraft to its plan at the origin.", "",
                  "| model | diverged | by rule | error < 20 ft | horizons (s) | error median "
                  "/ max (ft) | CV error median / max (ft) | plan offset median (ft) |",
                  "|---|---|---|---|---|---|---|---|"]
        for name, cases in res["diverged"].items():
            if not cases:
                lines.append(f"| {MODELS[name]} | 0 | | | | | | |")
                continue
            e = np.array([np.inf if x["error_ft"] is None else x["error_ft"] for x in cases])
            c = np.array([np.nan if x["cv_error_ft"] is None else x["cv_error_ft"]
                          for x in cases])
            by = {r: sum(x["rule"] == r for x in cases) for r in RULES}
            hs = sorted({x["horizon_s"] for x in cases})
            lines.append(
                f"| {MODELS[name]} | {len(cases)} | "
                + ", ".join(f"{r} {k}" for r, k in by.items() if k)
                + f" | {int(np.sum(e < 20))} | {', '.join(f'{h:g}' for h in hs)} | "
                f"{_f(float(np.median(e)))} / {_f(float(np.max(e)))} | "
                f"{_f(float(np.nanmedian(c)))} / {_f(float(np.nanmax(c)))} | "
                f"{_f(float(np.median([x['plan_offset_ft'] for x in cases])))} |")
        lines += ["", f"### Median 3-D error (ft) by plan offset at the origin "
                  f"(all origins: median {off['median']:.3g} ft, 90th percentile "
                  f"{off['p90']:.3g} ft, 99th {off['p99']:.3g} ft)", "",
                  "Cells: median at " + " / ".join(f"{h:g}" for h in hz) + " s. A diverged "
                  "forecast counts with its real error here.", "",
                  "| plan offset (ft) | origins | segments | "
                  + " | ".join({**MODELS, **BASELINES}.values()) + " |",
                  "|---|---|---|" + "---|" * (len(MODELS) + len(BASELINES))]
        for row in res["offset_bins"]:
            hi = "inf" if row["hi_ft"] is None else f"{row['hi_ft']:g}"
            cells = [" / ".join(_f(v) for v in row["median_ft"][k])
                     for k in (*MODELS, *BASELINES)]
            lines.append(f"| [{row['lo_ft']:g}, {hi}) | {row['n']} ({row['share']:.1%}) | "
                         f"{row['n_segments']} | " + " | ".join(cells) + " |")
        lines.append("")
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__,
                                 formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--params", type=Path, default=ROOT / "params.yaml")
    ap.add_argument("--data-dir", type=Path, default=ROOT / "data" / "processed")
    ap.add_argument("--models-dir", type=Path, default=ROOT / "models")
    ap.add_argument("--splits", default="test,ood", help="comma-separated: test, ood, val")
    ap.add_argument("--out-dir", type=Path, default=ROOT / "reports" / "tables")
    args = ap.parse_args(argv)
    splits = [s.strip() for s in args.splits.split(",") if s.strip()]
    bad = [s for s in splits if s not in ("test", "ood", "val")]
    if bad or not splits:
        ap.error(f"--splits {args.splits!r}: allowed test, ood, val (comma-separated)")
    for s in splits:
        if not (args.data_dir / f"{s}.parquet").is_file():
            ap.error(f"{args.data_dir / f'{s}.parquet'} does not exist: run `dvc repro` first")
    t0 = time.perf_counter()
    settings = forecast_settings(load_params(args.params))
    models = {name: load_forecaster(args.models_dir / name) for name in MODELS}
    envelope = fcs.envelope_from(pq.read_table(args.data_dir / "train.parquet",
                                               columns=["u_true", "v_true", "w_true"]
                                               ).to_pandas())
    result = {"horizons_s": list(settings.protocol.horizons_s),
              "splits": {s: split_result(s, args.data_dir, models, settings, envelope)
                         for s in splits}}
    result["provenance"] = provenance(args.data_dir, splits, t0)
    io.write_json(args.out_dir / "extra_forecast_failures.json", result)
    io.write_text(args.out_dir / "extra_forecast_failures.md", markdown(result))
    print(f"wrote {args.out_dir / 'extra_forecast_failures.md'} "
          f"({result['provenance']['seconds']:.0f} s)")
    return 0


if __name__ == "__main__":
    sys.exit(main())
