"""The forecast stage's outputs: ``summarise`` turns a ``ForecastResult`` into the JSON-safe
``reports/metrics/forecast.json`` (per split, model and horizon; the intervals and claim
verdicts); ``write_outputs`` draws the tables and the figure from that JSON
(``reporting.forecast_tables``)."""

from __future__ import annotations

import math
from dataclasses import asdict
from pathlib import Path

import numpy as np

from uam_pinn import io
from uam_pinn.evaluation import verdicts
from uam_pinn.evaluation.forecasts import (
    KINEMATIC,
    PLAN_FOLLOWING,
    RECAL,
    ForecastResult,
    best_naive,
    interval_vs,
)
from uam_pinn.reporting.forecast_tables import (
    TABLE_HORIZONS,
    claims_table,
    diverged_table,
    figure,
    forecast_table,
    members_note,
    wide_csv,
)

#: Models that see the flight plan (compared with plan following too).
PLAN_MODELS = ("forecaster_plan", "direct_plan")
#: Learned models whose claims need >= 3 training seeds; the default pipeline trains one.
TRAINED = ("pinn", "physics_free", "standard_nn", "gmr", "forecaster", "forecaster_plan", "direct",
           "direct_plan")


def _f(x) -> float | None:
    return None if x is None or not np.isfinite(x) else float(x)


def _iv(iv) -> dict:
    return {"estimate": _f(iv.estimate), "lo": _f(iv.lo), "hi": _f(iv.hi)}


def summarise(result: ForecastResult, settings, n_seeds: int = 1,
              plan_models: tuple[str, ...] = PLAN_MODELS,
              trained: tuple[str, ...] = TRAINED) -> dict:
    """JSON-safe summary: scores per split/model/horizon, intervals and claim verdicts
    (``plan_models``: the models also held to plan following; ``trained``: the models whose
    claims need the verdict rules' training seeds)."""
    out: dict = {"horizons_s": list(result.horizons_s), "chosen_on_validation": result.chosen,
                 "envelope_max_speed_fps": result.envelope.max_speed_fps, "n_seeds": n_seeds,
                 "splits": {}}
    hs = list(result.horizons_s)
    for split, res in result.splits.items():
        models = {}
        for name, sc in res.scores.items():
            per_h = {}
            for h, hsc in enumerate(sc.horizons):
                d = {k: v for k, v in asdict(hsc).items() if k not in ("horizon_index",)}
                d["median_ci"] = _iv(_median_interval(sc, h, settings))
                per_h[f"{hs[h]:g}"] = d
            models[name] = {"horizons": per_h, "seconds": res.seconds.get(name)}
        out["splits"][split] = {"n_origins": res.n_origins, "n_segments": res.n_segments,
                                "models": models, "seconds": res.seconds,
                                "claims": _claims(res, hs, settings, n_seeds, plan_models,
                                                  trained)}
    return _json_safe(out)


def _median_interval(sc, h: int, settings):
    """Bootstrap interval of one model's median error (the difference with a zero error)."""
    from uam_pinn.evaluation import bootstrap

    e = sc.pos_error[:, h]
    return bootstrap.paired_interval(e, np.where(np.isnan(e), np.nan, 0.0), sc.segment_ids,
                                     n_boot=settings.n_boot, seed=settings.seed + 100 + h)


def _claims(res, hs: list[float], settings, n_seeds: int,
            plan_models: tuple[str, ...] = PLAN_MODELS,
            trained: tuple[str, ...] = TRAINED) -> list[dict]:
    """Each learned model and the IMM against constant velocity and against the IMM, at the
    table's horizons, with the verdict rules of ``evaluation.verdicts``."""
    rows = []
    # recalibrated rows share their model's means, hence its errors and claims
    for model in [m for m in res.scores if m not in KINEMATIC and not m.endswith(RECAL)
                  and m != PLAN_FOLLOWING]:
        for h_s in TABLE_HORIZONS:
            if h_s not in hs:
                continue
            h = hs.index(h_s)
            naive = best_naive(res, h)
            others = ["constant_velocity", "imm"]
            if model in plan_models and PLAN_FOLLOWING in res.scores:
                # a model that sees the plan must also beat following the plan
                others.append(PLAN_FOLLOWING)
                med = res.scores[PLAN_FOLLOWING].horizons[h].pos_err_median_ft
                ref = res.scores[naive].horizons[h].pos_err_median_ft
                if med is not None and (ref is None or med < ref):
                    naive = PLAN_FOLLOWING
            vs_naive = interval_vs(res, model, naive, h, settings)
            for other in others:
                if other == model:
                    continue
                vs = interval_vs(res, model, other, h, settings)
                if vs.estimate == np.inf:  # the model's median is a diverged forecast
                    v = verdicts.Verdict(verdicts.DOES_NOT_HOLD, "median error infinite: at "
                                         "least half of its forecasts diverged")
                else:
                    v = verdicts.beats(vs, vs_naive, n_seeds=n_seeds, trained=model in trained)
                rows.append({"model": model, "other": other, "horizon_s": h_s,
                             "best_naive": naive, "diff_ft": _iv(vs),
                             "diff_vs_best_naive_ft": _iv(vs_naive), "verdict": v.label,
                             "reason": v.reason})
    return rows


def _json_safe(obj):
    if isinstance(obj, dict):
        return {str(k): _json_safe(v) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return [_json_safe(v) for v in obj]
    if isinstance(obj, (float, np.floating)):
        return float(obj) if math.isfinite(obj) else None
    if isinstance(obj, np.integer):
        return int(obj)
    if isinstance(obj, np.bool_):
        return bool(obj)
    return obj


def _diverged_section(summary: dict, split: str) -> str:
    table = diverged_table(summary, split)
    return ("\n\n## Diverged forecasts by rule\n\nEach diverged forecast under the first rule "
            "it breaks (non-finite, then the envelope: |phi| or |theta| > 90 deg or speed > 2x "
            "the training maximum, then the error ratio to constant velocity at the same origin "
            "and horizon).\n\n" + table) if table else ""


def write_outputs(summary: dict, reports: Path) -> list[Path]:
    """forecast tables (test, OOD, claims), the wide plot CSV and the figure."""
    written = []
    for split in summary["splits"]:
        suffix = "" if split == "test" else f"_{split}"
        md = reports / "tables" / f"forecast{suffix}.md"
        io.write_text(md, f"# Forecast protocol, {split} split (vs the truth)\n\n"
                      + members_note(summary)
                      + forecast_table(summary, split) + _diverged_section(summary, split)
                      + "\n\n## Differences and verdicts\n\n"
                      + claims_table(summary, split) + "\n")
        csv = reports / "plots" / f"forecast_error_vs_horizon{suffix}.csv"
        io.write_text(csv, wide_csv(summary, split))
        written += [md, csv]
    fig = reports / "figures" / "extra_forecast_error_vs_horizon.png"
    figure(summary, fig)
    return written + [fig]
