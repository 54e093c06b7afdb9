"""The forecaster's headline rows and targets over training seeds (issue: a forecaster worth
using, items 8 and "Targets").

    python benchmarks/forecast_seeds.py                   # 3 seeds of both forecasters
                                                          # (~15 min on 2 cores)
    python benchmarks/forecast_seeds.py --seeds 5
    python benchmarks/forecast_seeds.py --tiny --out-dir /tmp/seeds   # seconds (tests)

The default pipeline trains one seed of each forecaster (`train_forecaster`,
`train_forecaster_plan`), so no claim of the forecast stage about them can read "holds" (the
rules of ``evaluation.verdicts`` need 3 seeds). Here seed k trains with ``base.seed + 1000 k``
(member m of it with that + m); seed 0 is the pipeline's own model in ``models/`` when its
settings are the params' (else it is trained here too). Every seed is scored exactly as the
forecast stage scores its model: the same test and OOD origins, the IMM noise and the
baselines' spreads fitted on validation, a variance recalibration per seed fitted on its own
validation forecasts. The seeds' forecasts are then pooled: each origin appears once per
seed, and the paired bootstrap resamples whole segments (all seeds' forecasts of a segment
together), so the intervals carry the seed-to-seed spread as well as the origins'.

Writes ``extra_forecast_seeds.{md,json}`` to ``--out-dir`` (default ``reports/tables``):
per-seed median errors, the pooled claims against constant velocity, the IMM and (plan
model) plan following with the verdict rules, and the issue's targets, each with its
verdict. Not part of ``dvc repro`` (its budget); the file says which commit and data it used.
"""

from __future__ import annotations

import argparse
import dataclasses
import sys
import time
from pathlib import Path

import numpy as np
import pandas as pd
from tqdm import tqdm

sys.path.insert(0, str(Path(__file__).resolve().parent))
from common import git_commit, md5  # noqa: E402

from uam_pinn import io
from uam_pinn.data.schema import PLAN, STATES, TRUE_STATES
from uam_pinn.evaluation import bootstrap, verdicts
from uam_pinn.evaluation import forecasts as fcs
from uam_pinn.evaluation.forecast_metrics import score
from uam_pinn.models.forecaster import Forecaster, load_forecaster
from uam_pinn.models.kinematic import Forecast
from uam_pinn.pipeline.forecast_config import forecast_settings
from uam_pinn.pipeline.forecaster_config import forecaster_config
from uam_pinn.pipeline.params import load_params
from uam_pinn.reporting import forecast as fc_report
from uam_pinn.training.forecaster import train_forecaster

ROOT = Path(__file__).resolve().parents[1]
#: Seed k trains with base.seed + SEED_STEP * k.
SEED_STEP = 1000
MODELS = ("forecaster", "forecaster_plan")
TRAIN_COLUMNS = ["segment_id", "t", *STATES, *TRUE_STATES, *PLAN]
#: Coverage band the targets ask of every axis and horizon (nominal 95 %).
COVERAGE_BAND = (0.93, 0.97)


def pooled_forecast(parts: list[Forecast]) -> Forecast:
    """The forecasts of several seeds stacked along the origins (seed k's block k-th)."""
    fields = [f.name for f in dataclasses.fields(Forecast)]
    out = {}
    for name in fields:
        values = [getattr(p, name) for p in parts]
        out[name] = None if any(v is None for v in values) else np.concatenate(values)
    return Forecast(**out)


def pooled_split(origins: fcs.OriginSet, per_seed: list[dict[str, Forecast]],
                 envelope, settings: fcs.ForecastSettings) -> fcs.SplitForecasts:
    """Every model's forecasts of all seeds scored as one set of K x N forecasts: the origins
    repeated once per seed (baselines, which do not depend on the seed, repeated too)."""
    k = len(per_seed)
    tiled = origins.take(np.tile(np.arange(len(origins)), k))
    truth = tiled.truth
    forecasts = {name: pooled_forecast([fc[name] for fc in per_seed]) for name in per_seed[0]}
    cv_err = np.linalg.norm(forecasts["constant_velocity"].pos_mean - truth[..., 0:3], axis=-1)
    out = fcs.SplitForecasts(n_origins=len(origins),
                             n_segments=len(np.unique(origins.segment_ids)))
    for name, fc in forecasts.items():
        out.scores[name] = score(fc, truth[..., 0:3], tiled.truth_vel_ned, truth[..., 9:12],
                                 cv_err, envelope, tiled.segment_ids, tiled.accel,
                                 settings.level, horizons_s=settings.protocol.horizons_s)
    return out


def _iv(iv: bootstrap.Interval) -> list[float | None]:
    return [fc_report._f(iv.estimate), fc_report._f(iv.lo), fc_report._f(iv.hi)]


def _ratio(res: fcs.SplitForecasts, a: str, b: str, h: int, settings) -> bootstrap.Interval:
    return fcs.interval_vs(res, a, b, h, settings, ratio=True)


def not_worse(diff: bootstrap.Interval) -> verdicts.Verdict:
    """The model is no worse than the other: the interval of model minus other lies at or
    below zero; worse when it lies above zero; inconclusive when it straddles zero."""
    fmt = f"{diff.estimate:.4g} [{diff.lo:.4g}, {diff.hi:.4g}] ft"
    if not all(np.isfinite([diff.estimate, diff.lo, diff.hi])):
        return verdicts.Verdict(verdicts.INCONCLUSIVE, f"interval not finite: {fmt}")
    if diff.lo > 0:
        return verdicts.Verdict(verdicts.DOES_NOT_HOLD, f"worse: {fmt}")
    if diff.hi > 0:
        return verdicts.Verdict(verdicts.INCONCLUSIVE, f"interval straddles zero: {fmt}")
    return verdicts.Verdict(verdicts.HOLDS, f"no worse: {fmt}")


def _in_band(values: list[float], lo: float, hi: float, what: str) -> verdicts.Verdict:
    finite = [v for v in values if v is not None and np.isfinite(v)]
    if not finite:
        return verdicts.Verdict(verdicts.INCONCLUSIVE, f"no {what}")
    low, high = min(finite), max(finite)
    text = f"{what} from {low:.3f} to {high:.3f}"
    ok = low >= lo and high <= hi
    return verdicts.Verdict(verdicts.HOLDS if ok else verdicts.DOES_NOT_HOLD,
                            f"{text}; {'inside' if ok else 'outside'} [{lo:g}, {hi:g}]")


def _at_least(value: float | None, bound: float, what: str) -> verdicts.Verdict:
    if value is None or not np.isfinite(value):
        return verdicts.Verdict(verdicts.INCONCLUSIVE, f"{what}: not finite")
    ok = value >= bound
    return verdicts.Verdict(verdicts.HOLDS if ok else verdicts.DOES_NOT_HOLD,
                            f"{what} {value:.3g} {'>=' if ok else '<'} {bound:g}")


def targets(pooled: dict[str, fcs.SplitForecasts], hs: list[float], settings,
            n_seeds: int, models: tuple[str, ...] = MODELS,
            plan_models: tuple[str, ...] = ("forecaster_plan",)) -> list[dict]:
    """The issue's targets for each forecaster of ``models``, on the seeds pooled (one row
    per target); ``plan_models`` also get the flight-plan target."""
    rows: list[dict] = []
    test, ood = pooled["test"], pooled.get("ood")

    def add(model: str, target: str, v: verdicts.Verdict, value=None) -> None:
        # a target a trained model meets needs the seeds a claim needs
        if v.label == verdicts.HOLDS and n_seeds < verdicts.MIN_SEEDS:
            v = verdicts.Verdict(verdicts.INCONCLUSIVE, f"{v.reason}; {n_seeds} seed"
                                 f"{'' if n_seeds == 1 else 's'}, needs >= {verdicts.MIN_SEEDS}")
        rows.append({"model": model, "target": target, "value": value, "verdict": v.label,
                     "reason": v.reason})

    def idx(h: float) -> int | None:
        return hs.index(h) if h in hs else None

    for model in models:
        if model not in test.scores:
            continue
        for split, res in (("test", test), ("ood", ood)):
            if res is None:
                continue
            n_div = sum(x.n_diverged for x in res.scores[model].horizons)
            add(model, f"no diverged forecast up to {hs[-1]:g} s ({split})",
                verdicts.Verdict(verdicts.HOLDS if n_div == 0 else verdicts.DOES_NOT_HOLD,
                                 f"{n_div} of {sum(x.n for x in res.scores[model].horizons)} "
                                 "forecasts diverged"), n_div)
        for h_s in (5.0, 10.0, 15.0):
            h = idx(h_s)
            if h is None:
                continue
            iv = _ratio(test, model, "constant_velocity", h, settings)
            add(model, f"median error <= 0.7 x constant velocity's at {h_s:g} s",
                verdicts.relative_reduction_at_least(iv, 0.3, n_seeds, trained=True), _iv(iv))
            iv = _ratio(test, model, "imm", h, settings)
            add(model, f"median error >= 10 % below the IMM's at {h_s:g} s",
                verdicts.relative_reduction_at_least(iv, 0.1, n_seeds, trained=True), _iv(iv))
        for h_s in (0.5, 1.0):
            h = idx(h_s)
            if h is not None:
                iv = fcs.interval_vs(test, model, "constant_velocity", h, settings)
                add(model, f"not worse than constant velocity at {h_s:g} s", not_worse(iv),
                    _iv(iv))
        if model in plan_models and idx(10.0) is not None:
            iv = _ratio(test, model, "constant_velocity", idx(10.0), settings)
            add(model, "with the flight plan: median error <= 0.3 x constant velocity's at 10 s",
                verdicts.relative_reduction_at_least(iv, 0.7, n_seeds, trained=True), _iv(iv))
        for name in (model, model + fcs.RECAL):
            if name not in test.scores:
                continue
            cov = [c for x in test.scores[name].horizons for c in (x.coverage or ())]
            width = [w for x in test.scores[name].horizons for w in (x.band_width_ft or ())]
            label = "recalibrated " if name.endswith(fcs.RECAL) else ""
            add(model, f"{label}95 % coverage per axis within [0.93, 0.97] at every horizon",
                _in_band(cov, *COVERAGE_BAND, "coverage"),
                {"coverage_min": min(cov, default=None), "coverage_max": max(cov, default=None),
                 "band_width_ft_min": min(width, default=None),
                 "band_width_ft_max": max(width, default=None)})
        h5 = idx(5.0)
        if h5 is not None:
            hsc = test.scores[model].horizons[h5]
            add(model, "sigma ratio manoeuvre / steady >= 1.5 at 5 s",
                _at_least(hsc.sigma_ratio, 1.5, "sigma ratio"), hsc.sigma_ratio)
            add(model, "Spearman(sigma, |error|) >= 0.3 at 5 s",
                _at_least(hsc.spearman, 0.3, "Spearman"), hsc.spearman)
            if ood is not None:
                e_test = test.scores[model].horizons[h5].pos_err_median_ft
                e_ood = ood.scores[model].horizons[h5].pos_err_median_ft
                ratio = (e_ood / e_test if e_test and e_ood is not None else None)
                v = (verdicts.Verdict(verdicts.INCONCLUSIVE, "median not finite")
                     if ratio is None else verdicts.Verdict(
                         verdicts.HOLDS if ratio <= 1.5 else verdicts.DOES_NOT_HOLD,
                         f"OOD / test median 5 s error {e_ood:.3g} / {e_test:.3g} = "
                         f"{ratio:.3g} ({'<=' if ratio <= 1.5 else '>'} 1.5)"))
                add(model, "OOD 5 s error <= 1.5 x the test split's", v, ratio)
                cov = [c for x in ood.scores[model].horizons for c in (x.coverage or ())]
                add(model, "OOD 95 % coverage >= 0.90 per axis at every horizon",
                    _in_band(cov, 0.90, 1.0, "OOD coverage"), min(cov, default=None))
    return rows


def pooled_row(model: str, pooled: list) -> str:
    """The seeds table's pooled row: median [95 % interval] per horizon."""
    cells = ["diverged" if iv[0] is None else
             f"{iv[0]:.3g} [{iv[1]:.3g}, {iv[2]:.3g}]" if iv[1] is not None else f"{iv[0]:.3g}"
             for iv in pooled]
    return f"| {model} | pooled [95 %] | " + " | ".join(cells) + " | | |"


def claims_table(claims: list[dict], n_seeds: int) -> list[str]:
    """The pooled claims section (markdown lines, a blank line first)."""
    lines = ["", f"## Claims, seeds pooled (the forecast stage's rules, {n_seeds} seeds)", "",
             "| model | vs | horizon (s) | median difference (ft) [95 %] | best naive | verdict "
             "| why |", "|---|---|---|---|---|---|---|"]
    for c in claims:
        d = c["diff_ft"]
        diff = ("n/a" if d["estimate"] is None else
                f"{d['estimate']:.3g} [{d['lo']:.3g}, {d['hi']:.3g}]")
        lines.append(f"| {c['model']} | {c['other']} | {c['horizon_s']:g} | {diff} | "
                     f"{c['best_naive']} | {c['verdict']} | {c['reason']} |")
    return lines


def markdown(summary: dict) -> str:
    """The seeds table, the pooled claims and the targets."""
    hs = [f"{h:g}" for h in summary["horizons_s"]]
    p = summary["provenance"]
    lines = ["# The forecasters over training seeds (test split, against the truth)", "",
             f"Seed k trains with base.seed + {SEED_STEP} k ({summary['n_seeds']} seeds: "
             f"{', '.join(map(str, summary['train_seeds']))}); seed 0 "
             f"{'is the pipeline' + chr(39) + 's model' if summary['seed0_from_pipeline'] else 'was trained here'}. "
             "Each seed is scored as the forecast stage scores its model; pooled rows stack the "
             "seeds' forecasts and bootstrap over whole test segments. Built by "
             f"`python benchmarks/forecast_seeds.py` ({p['when']}, commit {p['commit']}, "
             f"test data md5 {p['test_md5']}, {p['n_test_origins']} test origins).", "",
             "## Median 3-D position error (ft) per seed", "",
             "| model | seed | " + " | ".join(f"{h} s" for h in hs) + " | diverged | train (s) |",
             "|---|---|" + "---|" * (len(hs) + 2)]
    for model, rows in summary["per_seed"].items():
        for r in rows:
            cells = [("diverged" if v is None else f"{v:.3g}") for v in r["median_ft"]]
            t = "-" if r["train_s"] is None else f"{r['train_s']:.0f}"
            lines.append(f"| {model} | {r['seed']} | " + " | ".join(cells)
                         + f" | {r['diverged']} | {t} |")
        lines.append(pooled_row(model, summary["pooled_median_ft"][model]))
    lines += claims_table(summary["claims"], summary["n_seeds"])
    lines += ["", "## Targets, seeds pooled", "",
              "Ratios and differences with their paired bootstrap 95 % interval over test "
              "segments; coverage, sigma ratio, Spearman and the OOD ratio are point values of "
              "the pooled forecasts. A target a trained model meets needs "
              f"{verdicts.MIN_SEEDS} seeds, as a claim does.", "",
              "| model | target | verdict | why |",
              "|---|---|---|---|"]
    for t in summary["targets"]:
        lines.append(f"| {t['model']} | {t['target']} | {t['verdict']} | {t['reason']} |")
    return "\n".join(lines) + "\n"


def _same_settings(model: Forecaster, params, plan: bool, seed: int) -> bool:
    """Whether the pipeline's model folder was trained with these params and seed."""
    info = model.info
    if info.get("params") != params.forecaster.model_dump(mode="json"):
        return False
    if plan and info.get("plan_params") != params.forecaster_plan.model_dump(mode="json"):
        return False
    return int(model.net.seed) == seed


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawTextHelpFormatter)
    ap.add_argument("--params", type=Path, default=ROOT / "params.yaml")
    ap.add_argument("--data-dir", type=Path, default=ROOT / "data" / "processed")
    ap.add_argument("--models-dir", type=Path, default=ROOT / "models")
    ap.add_argument("--out-dir", type=Path, default=ROOT / "reports" / "tables")
    ap.add_argument("--seeds", type=int, default=3, help="training seeds per forecaster")
    ap.add_argument("--tiny", action="store_true", help="a few segments, 2 members, 1 epoch")
    args = ap.parse_args(argv)
    if args.seeds < 1:
        ap.error(f"--seeds {args.seeds}: must be at least 1")
    params = load_params(args.params)
    settings = forecast_settings(params)
    configs = {"forecaster": forecaster_config(params),
               "forecaster_plan": forecaster_config(params, plan=True)}
    if args.tiny:
        small = {"members": 2, "hidden": (16,), "epochs": 1, "max_val_sequences": 200}
        configs = {k: dataclasses.replace(c, **small) for k, c in configs.items()}
    paths = {s: args.data_dir / f"{s}.parquet" for s in ("train", "val", "test", "ood")}
    for p in paths.values():
        if not p.is_file():
            raise SystemExit(f"error: {p}: not found (run `dvc repro preprocess` first)")
    train = pd.read_parquet(paths["train"], columns=TRAIN_COLUMNS)
    val_frame = pd.read_parquet(paths["val"], columns=TRAIN_COLUMNS)
    envelope = fcs.envelope_from(train)
    seeds = [params.base.seed + SEED_STEP * k for k in range(args.seeds)]

    # seed 0: the pipeline's models when they were trained with these settings
    models: list[dict[str, Forecaster]] = [{} for _ in seeds]
    train_s: list[dict[str, float | None]] = [{} for _ in seeds]
    from_pipeline = not args.tiny
    for name in MODELS:
        folder = args.models_dir / name
        model = load_forecaster(folder) if folder.is_dir() and not args.tiny else None
        if model is not None and _same_settings(model, params, name.endswith("plan"), seeds[0]):
            models[0][name], train_s[0][name] = model, None
        else:
            from_pipeline = False
    todo = [(k, name) for k in range(len(seeds)) for name in MODELS if name not in models[k]]
    for k, name in tqdm(todo, desc="train seeds", unit="model"):
        t0 = time.perf_counter()
        models[k][name], _ = train_forecaster(train, val_frame,
                                              dataclasses.replace(configs[name], seed=seeds[k]))
        train_s[k][name] = time.perf_counter() - t0
    del train

    n_plan = fcs.plan_samples_needed(models[0], settings.protocol)
    origins = {s: fcs.origin_set(pd.read_parquet(paths[s], columns=list(fcs.FORECAST_COLUMNS)),
                                 settings.protocol, n_plan) for s in ("val", "test", "ood")}
    spreads, imm_cfg, chosen = fcs.fit_on_validation(origins["val"], settings)
    per_seed: dict[str, list[dict[str, Forecast]]] = {"test": [], "ood": []}
    results: dict[str, list[fcs.SplitForecasts]] = {"test": [], "ood": []}
    for k in tqdm(range(len(seeds)), desc="score seeds", unit="seed"):
        scales, _ = fcs.fit_recalibration(origins["val"], models[k], settings)
        for split in ("test", "ood"):
            res, fc = fcs.forecast_split(origins[split], {}, spreads, imm_cfg, envelope,
                                         settings, split, models[k], scales)
            per_seed[split].append(fc)
            results[split].append(res)
    pooled = {split: pooled_split(origins[split], per_seed[split], envelope, settings)
              for split in ("test", "ood")}
    hs = list(settings.protocol.horizons_s)
    result = fcs.ForecastResult(splits=pooled, chosen=chosen, horizons_s=tuple(hs),
                                envelope=envelope)
    full = fc_report.summarise(result, settings, n_seeds=len(seeds))
    claims = [c for c in full["splits"]["test"]["claims"] if c["model"] in MODELS]
    summary = {
        "horizons_s": hs, "n_seeds": len(seeds), "train_seeds": seeds, "tiny": args.tiny,
        "seed0_from_pipeline": from_pipeline,
        "per_seed": {name: [{"seed": seeds[k], "train_s": train_s[k][name],
                             "net_seed": int(models[k][name].net.seed),
                             "median_ft": [fc_report._f(x.pos_err_median_ft) for x in
                                           results["test"][k].scores[name].horizons],
                             "diverged": int(sum(x.n_diverged for x in
                                                 results["test"][k].scores[name].horizons))}
                            for k in range(len(seeds))] for name in MODELS},
        "pooled_median_ft": {name: [[(d := full["splits"]["test"]["models"][name]["horizons"]
                                      [f"{h:g}"])["pos_err_median_ft"], d["median_ci"]["lo"],
                                     d["median_ci"]["hi"]] for h in hs] for name in MODELS},
        "claims": claims,
        "targets": targets(pooled, hs, settings, len(seeds)),
        "pooled": full["splits"],
        "provenance": {"commit": git_commit(dirty=True), "when": time.strftime("%Y-%m-%d"),
                       "test_md5": md5(paths["test"])[:12],
                       "n_test_origins": len(origins["test"])},
    }
    io.write_json(args.out_dir / "extra_forecast_seeds.json", summary)
    io.write_text(args.out_dir / "extra_forecast_seeds.md", markdown(summary))
    print(markdown(summary))
    return 0


if __name__ == "__main__":
    sys.exit(main())
