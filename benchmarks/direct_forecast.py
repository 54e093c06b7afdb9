"""The direct forecaster (``models.direct``) against the multi-step forecasters, by the
forecast protocol (issue: a forecaster worth using, latency and divergence targets).

    python benchmarks/direct_forecast.py --split val             # choose settings (~6 min)
    python benchmarks/direct_forecast.py --split test --seeds 3  # the table (~15 min)
    python benchmarks/direct_forecast.py --tiny --out-dir /tmp/d # seconds (tests)

The multi-step forecaster chains 150 learned 0.1 s steps to reach 15 s: one forecast is 150
sequential calls of a 10-member network over 50 paths, and its p99 latency cannot reach 5 ms
on 2 cores (docs/design.md). The direct forecaster reads the same own-frame 1.8 s history (and,
``direct_plan``, the flight plan at ``--lookahead`` seconds after the origin) and predicts
every horizon in one call. Each direct model is trained as the pipeline's stage
``train_direct`` trains it (``pipeline.direct_config`` of params.yaml: the ``direct`` section,
the multi-step forecaster's history, optimiser and early stopping), with this script's
``--hidden``, ``--epochs``, ``--stride``, ``--lookahead``, ``--plan-prior`` and ``--plan-from``
(defaults: the settings chosen on validation, ``--stride 0.1 --epochs 20``, where the
pipeline's defaults are 0.3 s and 10 epochs for the 30-minute budget) and ``--members``, ``--lr`` where given, and scored
exactly as the forecast stage scores a forecaster: the same origins, the IMM and the
baselines' spreads fitted on validation, a variance recalibration fitted on validation.

``--split val`` scores on the validation split (nothing recalibrated: that is fitted there)
beside the pipeline's two forecasters, to choose settings without the test split. ``--split
test`` trains ``--seeds`` seeds of each direct model (seed k: ``base.seed + 1000 k``), scores
test and OOD, pools the seeds as ``forecast_seeds.py`` does and writes
``extra_direct_forecast.{md,json}`` to ``--out-dir`` (default ``reports/tables``): per-seed
medians, the seed-0 model against the pipeline's multi-step model on the same origins (paired
ratio of median errors over test segments), the issue's targets on the pooled seeds, and the
in-process latency of one forecast (one history, 6 horizons, all members) of each model,
measured in this run. Not part of ``dvc repro``.
"""

from __future__ import annotations

import argparse
import dataclasses
import sys
import tempfile
import time
from pathlib import Path

import pandas as pd
from tqdm import tqdm

sys.path.insert(0, str(Path(__file__).resolve().parent))
from bench_forecast import in_process, served, split_histories  # noqa: E402
from common import provenance  # noqa: E402
from forecast_seeds import (  # noqa: E402
    SEED_STEP,
    TRAIN_COLUMNS,
    claims_table,
    pooled_row,
    pooled_split,
    targets,
)

from uam_pinn import io
from uam_pinn.evaluation import forecasts as fcs
from uam_pinn.models.direct import save_direct
from uam_pinn.models.forecaster import load_forecaster
from uam_pinn.pipeline.direct_config import DIRECT_MODELS, direct_config
from uam_pinn.pipeline.forecast_config import forecast_settings
from uam_pinn.pipeline.params import load_params
from uam_pinn.reporting import forecast as fc_report
from uam_pinn.training.direct import train_direct

ROOT = Path(__file__).resolve().parents[1]
#: Direct model -> the pipeline's multi-step model it is compared with.
COUNTERPART = {"direct": "forecaster", "direct_plan": "forecaster_plan"}
#: Plan lookaheads (s after the origin) of ``direct_plan`` by default: every protocol horizon
#: and points between them.
LOOKAHEAD_S = (0.0, 0.5, 1.0, 2.0, 3.0, 5.0, 7.5, 10.0, 12.5, 15.0)
#: Defaults chosen on the validation split (docs/design.md, "The direct forecaster"): one call
#: per forecast is cheap, so wider layers, 3x the training origins and more epochs than the
#: multi-step forecaster's, in about its training time; direct_plan's position prior is the
#: least-squares blend of constant velocity and the plan below 5 s and the plan from 5 s on.
HIDDEN, EPOCHS, STRIDE_S, PLAN_FROM_S = "256,256", 20, 0.1, 5.0
#: Calls per latency measurement (after 20 warm-up calls); the multi-step model's are slow.
LATENCY_CALLS = {"direct": 300, "direct_plan": 300, "forecaster": 100, "forecaster_plan": 100}


def _floats(text: str) -> tuple[float, ...]:
    return tuple(float(v) for v in text.split(",") if v.strip())


def direct_configs(params, args) -> dict:
    """The training of each direct model: the pipeline's (``pipeline.direct_config``, stage
    ``train_direct``) with the overrides of the command line; ``direct_plan`` fed the plan at
    ``args.lookahead`` with the ``args.plan_prior`` prior."""
    out = {}
    for name, plan in DIRECT_MODELS.items():
        spec = direct_config(params, plan=plan)
        feature = dataclasses.replace(spec.config.feature,
                                      plan_lookahead_s=args.lookahead if plan else ())
        over = {"feature": feature}
        for key in ("members", "epochs", "lr", "batch_size"):
            if getattr(args, key) is not None:
                over[key] = getattr(args, key)
        if args.hidden is not None:
            over["hidden"] = tuple(int(h) for h in args.hidden.split(","))
        if args.stride is not None:
            over["origins_stride_s"] = args.stride
        if args.tiny:
            over.update(members=2, hidden=(16,), epochs=1, max_val_sequences=200)
        out[name] = dataclasses.replace(spec, config=dataclasses.replace(spec.config, **over),
                                        prior=args.plan_prior if plan else "cv",
                                        plan_from_s=args.plan_from)
    return out


def median_row(res: fcs.SplitForecasts, name: str) -> list[float | None]:
    return [fc_report._f(h.pos_err_median_ft) for h in res.scores[name].horizons]


def paired_ratios(res: fcs.SplitForecasts, a: str, b: str, hs: list[float], settings
                  ) -> list[list[float | None]]:
    """Paired bootstrap ratio of median errors a / b per horizon [estimate, lo, hi]."""
    out = []
    for h in range(len(hs)):
        iv = fcs.interval_vs(res, a, b, h, settings, ratio=True)
        out.append([fc_report._f(iv.estimate), fc_report._f(iv.lo), fc_report._f(iv.hi)])
    return out


def by_rule(res: fcs.SplitForecasts, name: str) -> dict[str, int]:
    """Diverged forecasts of a model summed over horizons, by the first rule each breaks."""
    out: dict[str, int] = {}
    for h in res.scores[name].horizons:
        for rule, n in (h.n_diverged_by_rule or {}).items():
            out[rule] = out.get(rule, 0) + int(n)
    return {k: v for k, v in out.items() if v}


def _cell(v) -> str:
    return "diverged" if v is None else f"{v:.3g}"


def _cov_range(res: fcs.SplitForecasts, name: str) -> str:
    cov = [c for h in res.scores[name].horizons for c in (h.coverage or ()) if c is not None]
    return f"{min(cov):.3f}-{max(cov):.3f}" if cov else "-"


def validation_table(res: fcs.SplitForecasts, names: list[str], hs: list[float],
                     train_s: dict) -> str:
    """Median error per horizon, diverged count and raw coverage range on validation."""
    lines = ["| model | " + " | ".join(f"{h:g} s" for h in hs) + " | diverged | coverage | "
             "train s |", "|---|" + "---|" * (len(hs) + 3)]
    for name in names:
        div = sum(h.n_diverged for h in res.scores[name].horizons)
        t = train_s.get(name)
        lines.append(f"| {name} | " + " | ".join(_cell(v) for v in median_row(res, name))
                     + f" | {div} | {_cov_range(res, name)} | {'-' if t is None else f'{t:.0f}'} |")
    return "\n".join(lines)


def markdown(summary: dict) -> str:
    hs = summary["horizons_s"]
    p = summary["provenance"]
    lines = ["# The direct forecaster against the multi-step forecasters (test split, against "
             "the truth)", "",
             "One network call per forecast, every horizon at once (`models.direct`), against "
             "the pipeline's multi-step forecasters, which chain 150 learned 0.1 s steps. Each "
             "direct model is trained like its multi-step counterpart and scored as the forecast "
             "stage scores it. Built by `python benchmarks/direct_forecast.py --split test "
             f"--seeds {summary['n_seeds']}` ({p['when']}, commit {p['commit']}; {p['machine']}; "
             f"data md5 {', '.join(f'{k} {v}' for k, v in p['data_md5'].items())}; "
             f"{p['seconds']:.0f} s).", "",
             "Settings: " + "; ".join(f"`{k}`: {v}" for k, v in summary["settings"].items()), "",
             "## Median 3-D position error (ft) per seed", "",
             "| model | seed | " + " | ".join(f"{h:g} s" for h in hs) + " | diverged (by rule) | "
             "train s |", "|---|---|" + "---|" * (len(hs) + 2)]
    for name, rows in summary["per_seed"].items():
        for r in rows:
            t = "-" if r["train_s"] is None else f"{r['train_s']:.0f}"
            rules = ", ".join(f"{k} {v}" for k, v in r.get("diverged_by_rule", {}).items())
            div = f"{r['diverged']} ({rules})" if rules else f"{r['diverged']}"
            lines.append(f"| {name} | {r['seed']} | " + " | ".join(_cell(v) for v in r["median_ft"])
                         + f" | {div} | {t} |")
    for name, rows in summary["pooled_median_ft"].items():
        lines.append(pooled_row(name, rows))
    lines += ["", "Rows `pipeline`: the pipeline's multi-step model (`models/forecaster`, "
              "`models/forecaster_plan`) on the same origins."]
    lines += claims_table(summary["claims"], summary["n_seeds"])
    lines += ["", "## Seed 0 against the multi-step model, same origins", "",
              "Ratio of median 3-D errors, direct / multi-step (the pipeline's seed-0 model), "
              "paired bootstrap 95 % interval over test segments; below 1: the direct model is "
              "closer to the truth.", "",
              "| direct | multi-step | " + " | ".join(f"{h:g} s" for h in hs) + " |",
              "|---|---|" + "---|" * len(hs)]
    for name, rows in summary["vs_multistep"].items():
        cells = [f"{r[0]:.3g} [{r[1]:.3g}, {r[2]:.3g}]" if r[0] is not None else "n/a"
                 for r in rows]
        lines.append(f"| {name} | {COUNTERPART[name]} | " + " | ".join(cells) + " |")
    lines += ["", "## Latency of one forecast, in process", "",
              "One measured history (the first test segments' origins, cycled), the 6 horizons, "
              "all members; sequential calls after 20 warm-up calls, measured in this run "
              "(target p99 <= 5 ms).", "",
              "| model | calls | p50 (ms) | p99 (ms) | max (ms) |", "|---|---|---|---|---|"]
    for name, st in summary["latency_ms"].items():
        lines.append(f"| {name} | {st['n']} | {st['p50']:.3g} | {st['p99']:.3g} | "
                     f"{st['max']:.3g} |")
    lines += ["", "Served (target p99 <= 20 ms), as `benchmarks/bench_forecast.py` serves it "
              "(loopback HTTP, one keep-alive connection, one history per request, the same "
              "bodies): behind `mlflow models serve --env-manager local` (the registered "
              "pyfunc: the models without the plan) and behind `uam-pinn serve` (every model; "
              "a plan model's plan in the request).", "",
              "| model | server | calls | p50 (ms) | p99 (ms) | max (ms) |",
              "|---|---|---|---|---|---|"]
    for key, server in (("served_latency_ms", "mlflow models serve"),
                        ("served_ours_latency_ms", "uam-pinn serve")):
        for name, st in (summary.get(key) or {}).items():
            lines.append(f"| {name} | `{server}` | {st['n']} | {st['p50']:.3g} | "
                         f"{st['p99']:.3g} | {st['max']:.3g} |")
    lines += ["", "## Targets, seeds pooled", "",
              "The rules of `forecast_seeds.py` (a target a trained model meets needs 3 seeds).",
              "", "| model | target | verdict | why |", "|---|---|---|---|"]
    for t in summary["targets"]:
        lines.append(f"| {t['model']} | {t['target']} | {t['verdict']} | {t['reason']} |")
    return "\n".join(lines) + "\n"


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawTextHelpFormatter)
    ap.add_argument("--params", type=Path, default=ROOT / "params.yaml")
    ap.add_argument("--data-dir", type=Path, default=ROOT / "data" / "processed")
    ap.add_argument("--models-dir", type=Path, default=ROOT / "models")
    ap.add_argument("--out-dir", type=Path, default=ROOT / "reports" / "tables")
    ap.add_argument("--split", choices=("val", "test"), default="val")
    ap.add_argument("--seeds", type=int, default=1)
    ap.add_argument("--models", default="direct,direct_plan")
    ap.add_argument("--members", type=int)
    ap.add_argument("--hidden", default=HIDDEN, help="comma-separated widths")
    ap.add_argument("--epochs", type=int, default=EPOCHS)
    ap.add_argument("--lr", type=float)
    ap.add_argument("--batch-size", dest="batch_size", type=int)
    ap.add_argument("--stride", type=float, default=STRIDE_S,
                    help="training origins every this many seconds")
    ap.add_argument("--lookahead", type=_floats, default=LOOKAHEAD_S,
                    help="plan lookaheads of direct_plan (s after the origin)")
    ap.add_argument("--plan-prior", choices=("cv", "plan", "blend"), default="blend",
                    help="position prior of direct_plan")
    ap.add_argument("--plan-from", dest="plan_from", type=float, default=PLAN_FROM_S,
                    help="blend prior: the horizon (s) from which the prior is the plan itself")
    ap.add_argument("--save-dir", type=Path,
                    help="keep the seed-0 direct models here (<dir>/direct, <dir>/direct_plan: "
                         "uam_pinn.load_forecaster and `uam-pinn forecast --model` read them)")
    ap.add_argument("--tiny", action="store_true", help="a few segments, 2 members, 1 epoch")
    args = ap.parse_args(argv)
    if args.seeds < 1:
        ap.error(f"--seeds {args.seeds}: must be at least 1")
    names = [n.strip() for n in args.models.split(",") if n.strip()]
    bad = [n for n in names if n not in COUNTERPART]
    if bad:
        ap.error(f"--models {','.join(bad)}: allowed {', '.join(COUNTERPART)}")
    t0 = time.perf_counter()
    params = load_params(args.params)
    settings = forecast_settings(params)
    hs = list(settings.protocol.horizons_s)
    configs = direct_configs(params, args)
    paths = {s: args.data_dir / f"{s}.parquet" for s in ("train", "val", "test", "ood")}
    for p in paths.values():
        if not p.is_file():
            raise SystemExit(f"error: {p}: not found (run `dvc repro preprocess` first)")
    filters = [("segment_id", "<", 60)] if args.tiny else None
    train = pd.read_parquet(paths["train"], columns=TRAIN_COLUMNS, filters=filters)
    val_frame = pd.read_parquet(paths["val"], columns=TRAIN_COLUMNS)
    envelope = fcs.envelope_from(train)
    seeds = [params.base.seed + SEED_STEP * k for k in range(args.seeds)]
    models: list[dict] = [{} for _ in seeds]
    train_s: list[dict] = [{} for _ in seeds]
    todo = [(k, n) for k in range(len(seeds)) for n in names]
    for k, name in tqdm(todo, desc="train direct", unit="model"):
        t1 = time.perf_counter()
        spec = configs[name]
        models[k][name], _ = train_direct(train, val_frame,
                                          dataclasses.replace(spec.config, seed=seeds[k]),
                                          horizons_s=hs, prior=spec.prior,
                                          plan_from_s=spec.plan_from_s)
        train_s[k][name] = time.perf_counter() - t1
    del train
    pipeline = {}
    for name in names:
        folder = args.models_dir / COUNTERPART[name]
        if folder.is_dir():
            pipeline[COUNTERPART[name]] = load_forecaster(folder)

    n_plan = fcs.plan_samples_needed({**models[0], **pipeline}, settings.protocol)
    splits = ("val",) if args.split == "val" else ("val", "test", "ood")
    origins = {s: fcs.origin_set(pd.read_parquet(paths[s], columns=list(fcs.FORECAST_COLUMNS)),
                                 settings.protocol, n_plan) for s in splits}
    spreads, imm_cfg, chosen = fcs.fit_on_validation(origins["val"], settings)
    first = configs[names[0]].config
    settings_text = {"members": first.members, "hidden": list(first.hidden),
                     "epochs": first.epochs, "lr": first.lr,
                     "origins_stride_s": first.origins_stride_s,
                     "noise_injection": {n: configs[n].config.noise_injection for n in names},
                     "lookahead_s": list(args.lookahead), "plan_prior": args.plan_prior,
                     "plan_from_s": args.plan_from}
    if args.split == "val":
        res, _ = fcs.forecast_split(origins["val"], {}, spreads, imm_cfg, envelope, settings,
                                    "val", {**models[0], **pipeline})
        shown = ["constant_velocity", "imm", *(["plan_following"] if "direct_plan" in names
                                               else []), *pipeline, *names]
        print(f"validation split, {len(origins['val'])} origins; settings {settings_text}")
        print(validation_table(res, shown, hs, train_s[0]))
        return 0

    per_seed: dict[str, list[dict]] = {"test": [], "ood": []}
    results: dict[str, list[fcs.SplitForecasts]] = {"test": [], "ood": []}
    vs_multi: dict[str, list] = {}
    for k in tqdm(range(len(seeds)), desc="score seeds", unit="seed"):
        scored = {**models[k], **(pipeline if k == 0 else {})}
        scales, _ = fcs.fit_recalibration(origins["val"], scored, settings)
        for split in ("test", "ood"):
            res, fc = fcs.forecast_split(origins[split], {}, spreads, imm_cfg, envelope,
                                         settings, split, scored, scales)
            if k == 0 and split == "test":
                vs_multi = {n: paired_ratios(res, n, COUNTERPART[n], hs, settings)
                            for n in names if COUNTERPART[n] in res.scores}
            for extra in pipeline:
                fc.pop(extra, None)
                fc.pop(extra + fcs.RECAL, None)
            per_seed[split].append(fc)
            results[split].append(res)
    pooled = {split: pooled_split(origins[split], per_seed[split], envelope, settings)
              for split in ("test", "ood")}
    full = fc_report.summarise(fcs.ForecastResult(splits=pooled, chosen=chosen,
                                                  horizons_s=tuple(hs), envelope=envelope),
                               settings, n_seeds=len(seeds), plan_models=("direct_plan",),
                               trained=tuple(names))
    claims = [c for c in full["splits"]["test"]["claims"] if c["model"] in names]
    pool = split_histories(paths["test"], next(iter(models[0].values())), hs)
    latency, latency_served, latency_ours = {}, {}, {}
    pools = {}
    for name, model in [*models[0].items(), *pipeline.items()]:
        own = pools[name] = split_histories(paths["test"], model, hs) if model.uses_plan else pool
        n = 40 if args.tiny else LATENCY_CALLS[name]
        latency[name] = {"n": n, **in_process(model, own, hs, n, warmup=20)}
    with tempfile.TemporaryDirectory() as tmp:
        keep = args.save_dir or Path(tmp)
        folders = {name: save_direct(keep / name, model) for name, model in models[0].items()}
        if "forecaster" in pipeline:
            folders["forecaster"] = args.models_dir / "forecaster"
        for name, folder in folders.items():
            n = 20 if args.tiny else LATENCY_CALLS[name]
            # MLflow's scoring server serves the registered pyfunc, which takes no plan
            if name != "direct_plan":
                latency_served[name] = {"n": n, **served(folder, pool, hs, n, warmup=20)}
            latency_ours[name] = {"n": n, **served(folder, pools[name], hs, n, warmup=20,
                                                   server="uam-pinn")}
    summary = {
        "horizons_s": hs, "n_seeds": len(seeds), "train_seeds": seeds, "tiny": args.tiny,
        "settings": settings_text,
        "per_seed": {name: [{"seed": seeds[k], "train_s": train_s[k][name],
                             "median_ft": median_row(results["test"][k], name),
                             "diverged": int(sum(h.n_diverged for h in
                                                 results["test"][k].scores[name].horizons)),
                             "diverged_by_rule": by_rule(results["test"][k], name)}
                            for k in range(len(seeds))]
                     + ([{"seed": "pipeline", "train_s": None,
                          "median_ft": median_row(results["test"][0], COUNTERPART[name]),
                          "diverged": int(sum(h.n_diverged for h in results["test"][0].scores[
                              COUNTERPART[name]].horizons)),
                          "diverged_by_rule": by_rule(results["test"][0], COUNTERPART[name])}]
                        if COUNTERPART[name] in results["test"][0].scores else [])
                     for name in names},
        "vs_multistep": vs_multi,
        "claims": claims,
        "pooled_median_ft": {name: [[(d := full["splits"]["test"]["models"][name]["horizons"]
                                      [f"{h:g}"])["pos_err_median_ft"], d["median_ci"]["lo"],
                                     d["median_ci"]["hi"]] for h in hs] for name in names},
        "latency_ms": latency,
        "served_latency_ms": latency_served,
        "served_ours_latency_ms": latency_ours,
        "targets": targets(pooled, hs, settings, len(seeds), models=tuple(names),
                           plan_models=("direct_plan",)),
        "provenance": provenance(args.data_dir, ("train", "val", "test", "ood"), t0),
    }
    io.write_json(args.out_dir / "extra_direct_forecast.json", summary)
    io.write_text(args.out_dir / "extra_direct_forecast.md", markdown(summary))
    print(markdown(summary))
    return 0


if __name__ == "__main__":
    sys.exit(main())
