"""Write ``reports/REPORT.md`` from the metrics files alone.

Every number in the report comes from ``reports/metrics/*.json`` (and the optional Table 1 sweep
``reports/tables/table1.json``), so rerunning the pipeline with other parameters and then
``python -m uam_pinn.reporting.report --reports-dir reports`` rewrites it. The paper's own numbers are
limited to :data:`PAPER`; values we do not have are written as "not available", never guessed.
Each of the paper's claims (:data:`CLAIMS`) is checked against a stated threshold and gets one
of the verdicts "holds", "does not hold", "inconclusive" or "not measured". Comparisons of two
models follow the rules of ``evaluation.verdicts`` on paired bootstrap intervals over test
segments (``evaluation.segment_intervals``): a trained model "beats" another only with the
interval excluding zero, beating the best naive baseline too, and at least 3 training seeds.
"""

from __future__ import annotations

import argparse
import json
import math
import sys
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Callable, Sequence

from tabulate import tabulate

from uam_pinn import io
from uam_pinn.evaluation import segment_intervals as si
from uam_pinn.evaluation import verdicts
from uam_pinn.evaluation.bootstrap import Interval
from uam_pinn.reporting.paper import PAPER, TABLE3_SCALE  # noqa: F401 (re-exported)

NOT_AVAILABLE = "paper value not available to this project"
MODELS = ("pinn", "physics_free", "standard_nn", "gmr", "persistence", "constant_velocity")
LABELS = {"pinn": "PINN ensemble", "physics_free": "physics-free ensemble",
          "standard_nn": "standard NN", "gmr": "GMR", "persistence": "persistence",
          "constant_velocity": "constant velocity"}
SPLITS = {"test": "test split", "ood": "out-of-distribution split"}
HOLDS, FAILS, UNMEASURED = verdicts.HOLDS, verdicts.DOES_NOT_HOLD, "not measured"
INCONCLUSIVE = verdicts.INCONCLUSIVE
TABLE1_HINT = ("Table 1 sweep not run (`python -m uam_pinn.reporting.table1 run` writes "
               "reports/tables/table1.json and reports/tables/table1.md)")


def fmt(x: Any) -> str:
    """Format one value: floats with 4 significant digits, None/NaN as ``n/a``."""
    if x is None or (isinstance(x, float) and math.isnan(x)):
        return "n/a"
    if isinstance(x, (bool, str, int)):
        return str(x)
    if isinstance(x, float):
        return f"{x:.4g}"
    if isinstance(x, (list, tuple)):
        return ", ".join(fmt(v) for v in x)
    return str(x)


def _get(d: Any, *keys: str) -> Any:
    """Nested lookup; None when any level is missing or not a dict."""
    for k in keys:
        if not isinstance(d, dict) or k not in d:
            return None
        d = d[k]
    return d


def _num(x: Any) -> float | None:
    """``x`` as a float, or None for missing, NaN, booleans and non-numbers."""
    if isinstance(x, bool) or not isinstance(x, (int, float)) or math.isnan(x):
        return None
    return float(x)


def _ratio(a: float | None, b: float | None) -> float | None:
    if a is None or b is None:
        return None
    if b == 0:
        return math.inf if a > 0 else None
    return a / b


def _model(m: dict, model: str, *keys: str, split: str = "test") -> Any:
    return _get(m, "evaluate", split, "models", model, *keys)


def _table(rows: list[list[Any]], headers: Sequence[str]) -> str:
    cells = [[fmt(v) for v in row] for row in rows]
    return tabulate(cells, headers=list(headers), tablefmt="github", disable_numparse=True)


# ---------------------------------------------------------------------------------- claims


@dataclass(frozen=True)
class Claim:
    """One claim of the paper with the threshold we test it against.

    Attributes:
        key: short identifier.
        text: the claim as the paper makes it.
        threshold: the test applied, in words.
        check: ``metrics -> (measurement, verdict)``.
    """

    key: str
    text: str
    threshold: str
    check: Callable[[dict], tuple[str, str]]

    def evaluate(self, metrics: dict[str, dict]) -> tuple[str, str]:
        """Return ``(measurement, verdict)`` for these metrics."""
        return self.check(metrics)


#: Best naive one-step baselines a trained model must also beat ("beats" rule).
NAIVE = ("persistence", "constant_velocity")
SEEDS_FILE = "reports/tables/extra_physics_seeds.md"
SEEDS_HINT = (f"limited-data seeds not run (`python benchmarks/physics_seeds.py` writes "
              f"{SEEDS_FILE} and its .json)")


def _seeds(m: dict, model: str) -> list[dict] | None:
    """One model's per-segment test errors, one summary per training seed (the evaluate
    stage has one seed; a list is several)."""
    seg = _model(m, model, "per_segment")
    if isinstance(seg, dict):
        seg = [seg]
    if not isinstance(seg, list) or not seg or not all(
            isinstance(s, dict) and {"segment_id", "n", "se_n", "ae_n"} <= s.keys() for s in seg):
        return None
    return seg


def _combine(labels: list[str]) -> str:
    """One claim label from its parts: holds if every part holds, does not hold if any part
    does not, otherwise inconclusive."""
    if any(x == FAILS for x in labels):
        return FAILS
    return HOLDS if all(x == HOLDS for x in labels) else INCONCLUSIVE


def _beats(model: list[dict], other: list[dict], naive: dict[str, list[dict]], metric: str,
           trained: bool = True) -> tuple[Interval, verdicts.Verdict]:
    """The paired-bootstrap "beats" rule on one one-step metric, seeds pooled."""
    pooled = si.pool_seeds(model)
    vs_other = si.interval(pooled, si.pool_seeds(other), metric)
    best = min(naive.values(), key=lambda s: si.score(si.pool_seeds(s), metric))
    vs_naive = si.interval(pooled, si.pool_seeds(best), metric)
    return vs_other, verdicts.beats(vs_other, vs_naive, len(model), trained)


def _naive(m: dict) -> dict[str, list[dict]] | None:
    out = {x: _seeds(m, x) for x in NAIVE}
    return None if any(v is None for v in out.values()) else out


def _iv(iv: Interval) -> str:
    return f"{fmt(iv.estimate)} [{fmt(iv.lo)}, {fmt(iv.hi)}]"


def _beats_all(m: dict) -> tuple[str, str]:
    segs = {x: _seeds(m, x) for x in ("pinn", "standard_nn", "gmr")}
    naive = _naive(m)
    if naive is None or any(v is None for v in segs.values()):
        return "per-segment test errors missing for PINN, NN, GMR or a naive baseline", UNMEASURED
    parts, labels = [], []
    for k in ("mse_n", "rmse_n", "mae_n"):
        for other, name in (("standard_nn", "NN"), ("gmr", "GMR")):
            iv, v = _beats(segs["pinn"], segs[other], naive, k)
            parts.append(f"{k} PINN - {name} {_iv(iv)}: {v.label}")
            labels.append(v.label)
    pos = [fmt(_num(_model(m, x, "point", "position_error_ft_mean")))
           for x in ("pinn", "standard_nn", "gmr")]
    parts.append(f"position error ft (mean, reported only): PINN {pos[0]}, NN {pos[1]}, GMR {pos[2]}")
    return f"{len(segs['pinn'])} seed(s); " + "; ".join(parts), _combine(labels)


def _mse_factor(other: str, name: str, factor: float) -> Callable[[dict], tuple[str, str]]:
    def check(m: dict) -> tuple[str, str]:
        p, o = _seeds(m, "pinn"), _seeds(m, other)
        if p is None or o is None:
            return f"per-segment test errors missing for PINN or {name}", UNMEASURED
        ratio = si.interval(si.pool_seeds(p), si.pool_seeds(o), "mse_n", ratio=True)
        v = verdicts.relative_reduction_at_least(ratio, 1.0 - 1.0 / factor, len(p), True)
        return (f"mse_n PINN / {name} {_iv(ratio)} (x{fmt(1.0 / ratio.estimate)} lower), "
                f"{len(p)} seed(s): {v.reason}", v.label)
    return check


def _bands_widen(m: dict) -> tuple[str, str]:
    sig = {r: _num(_model(m, "pinn", "sigma_by_regime", r)) for r in ("hover", "transition", "cruise")}
    acc = _num(_model(m, "pinn", "sigma_accel_ratio"))
    if None in sig.values() or acc is None:
        return "PINN sigma_by_regime or sigma_accel_ratio missing", UNMEASURED
    n_seeds = len(_seeds(m, "pinn") or [None])
    text = (f"mean sigma_n hover {fmt(sig['hover'])}, transition {fmt(sig['transition'])}, "
            f"cruise {fmt(sig['cruise'])}; high/low-acceleration sigma ratio {fmt(acc)}; "
            f"{n_seeds} seed(s)")
    ok = sig["transition"] > sig["hover"] and sig["transition"] > sig["cruise"] and acc > 1
    if ok and n_seeds < verdicts.MIN_SEEDS:
        return text + f" (needs >= {verdicts.MIN_SEEDS} to hold)", INCONCLUSIVE
    return text, HOLDS if ok else FAILS


def limited_data_verdicts(doc: dict) -> list[tuple[dict, Interval, verdicts.Verdict]]:
    """Per 50-segment row of the seeds file (``benchmarks/physics_seeds.py``): the row, the
    seeds-pooled interval of PINN minus physics-free test mse_n and the "beats" verdict.

    Raises:
        ValueError: a row lacks the per-segment errors of a model.
    """
    out = []
    for r in doc.get("rows") or []:
        if not isinstance(r, dict) or r.get("n_segments") != 50:
            continue
        per = r.get("per_segment") or {}
        segs = {x: per.get(x) for x in ("pinn", "physics_free", *NAIVE)}
        missing = [x for x, v in segs.items() if not isinstance(v, list) or not v]
        if missing:
            raise ValueError(f"{r.get('name', '?')}: per-segment errors missing for "
                             f"{', '.join(missing)} in the seeds file")
        iv, v = _beats(segs["pinn"], segs["physics_free"], {x: segs[x] for x in NAIVE}, "mse_n")
        out.append((r, iv, v))
    return out


def _limited_data(m: dict) -> tuple[str, str]:
    try:
        found = limited_data_verdicts(m.get("physics_seeds") or {})
    except ValueError as err:
        return str(err), UNMEASURED
    if not found:
        return SEEDS_HINT + " or has no row at 50 segments", UNMEASURED
    parts = []
    for r, iv, v in found:
        spread = [d for d in (_num(x) for x in r.get("seed_differences") or []) if d is not None]
        per_seed = f"[{fmt(min(spread))}, {fmt(max(spread))}]" if spread else "n/a"
        parts.append(f"{r.get('name', '?')} (lr {fmt(r.get('lr'))}, {len(r['per_segment']['pinn'])} "
                     f"seeds): mse_n PINN - physics-free {_iv(iv)}, per seed {per_seed}: "
                     f"{v.label} ({v.reason})")
    return "; ".join(parts), _combine([v.label for _, _, v in found])


def _physics_default(m: dict) -> tuple[str, str]:
    p, f, naive = _seeds(m, "pinn"), _seeds(m, "physics_free"), _naive(m)
    if p is None or f is None or naive is None:
        return "per-segment test errors missing for PINN, physics-free ensemble or a naive " \
               "baseline", UNMEASURED
    iv, v = _beats(p, f, naive, "mse_n")
    return f"mse_n PINN - physics-free {_iv(iv)}, {len(p)} seed(s): {v.reason}", v.label


def _compute_time(m: dict) -> tuple[str, str]:
    t = {x: _num(_model(m, x, "predict_us_per_sample")) for x in ("pinn", "standard_nn", "gmr")}
    if None in t.values():
        return "predict_us_per_sample missing for PINN, NN or GMR", UNMEASURED
    fastest = min(t["standard_nn"], t["gmr"])
    r = _ratio(t["pinn"], fastest)
    text = (f"us/sample PINN {fmt(t['pinn'])}, NN {fmt(t['standard_nn'])}, GMR {fmt(t['gmr'])}; "
            f"PINN / fastest = {fmt(r)}")
    return text, HOLDS if r is not None and r <= 10 else FAILS


#: The rule every comparison of two models follows (evaluation.verdicts.beats).
BEATS_RULE = ("paired bootstrap 95 % interval over test segments of the difference excludes zero "
              "in the PINN's favour, the PINN also beats the better of persistence and constant "
              f"velocity, and >= {verdicts.MIN_SEEDS} training seeds")

CLAIMS: tuple[Claim, ...] = (
    Claim("beats_all", "PINN beats NN and GMR on all metrics",
          f"test split, one step, against the truth: for each of mse_n, rmse_n, mae_n and each of "
          f"NN, GMR: {BEATS_RULE}", _beats_all),
    Claim("order_nn", "PINN MSE an order of magnitude below NN",
          "test mse_n(PINN) / mse_n(NN) <= 0.1 over its whole paired bootstrap 95 % interval "
          f"(segments), >= {verdicts.MIN_SEEDS} seeds", _mse_factor("standard_nn", "NN", 10.0)),
    Claim("two_orders_gmr", "PINN MSE nearly two orders of magnitude below GMR",
          "test mse_n(PINN) / mse_n(GMR) <= 0.02 over its whole interval ('nearly two orders' taken "
          f"as a factor of at least 50), >= {verdicts.MIN_SEEDS} seeds",
          _mse_factor("gmr", "GMR", 50.0)),
    Claim("bands_widen", "Uncertainty bands widen in manoeuvres and transitions",
          "test split, PINN mean combined sigma (normalised): transition > hover and transition > "
          f"cruise, and high/low-acceleration sigma ratio > 1; >= {verdicts.MIN_SEEDS} seeds to "
          "hold", _bands_widen),
    Claim("limited_data", "Physics helps under limited data",
          f"the paper's two 50-segment Table 1 rows, seeds pooled ({SEEDS_FILE}): test mse_n of "
          f"PINN vs the physics-free ensemble, {BEATS_RULE}; holds if it holds in both rows",
          _limited_data),
    Claim("physics_default", "Physics helps at the default data size (ablation the paper lacks)",
          f"test mse_n, PINN vs the physics-free ensemble: {BEATS_RULE}", _physics_default),
    Claim("compute_time", "Competitive computation time",
          "PINN predict time per sample <= 10x the faster of NN and GMR (test split)", _compute_time),
)


# ---------------------------------------------------------------------------------- sections


def _forecast(m: dict) -> list[str]:
    """The forecast protocol's table (stage ``forecast``), test then OOD, with its claims."""
    from uam_pinn.reporting import forecast_tables as fc

    summary = m.get("forecast")
    if not isinstance(summary, dict) or not summary.get("splits"):
        return ["The forecast stage has not run (reports/metrics/forecast.json is missing)."]
    chosen = summary.get("chosen_on_validation") or {}
    imm = chosen.get("imm") or {}
    step = ((summary.get("settings") or {}).get("protocol") or {}).get("origin_step_s")
    every = f"every {step:g} s" if isinstance(step, (int, float)) else "at regular times"
    out = [f"Forecasts issued {every} of each test / OOD segment from its measured history, "
           "scored against the noise-free truth (docs/design.md, evaluation protocol). Cells: "
           "median 3-D position error (ft) and its 95 % paired-bootstrap interval over "
           "segments; a diverged forecast (error > 10x constant velocity's, outside the flight "
           "envelope, or non-finite) counts as an infinite error and as uncovered, so a median "
           "reads 'diverged' once half the forecasts have. One training seed: no claim about a "
           "trained model can read 'holds' in these tables (the rules need 3; the forecasters "
           "over 3 seeds: the last table of this section). Chosen on the validation "
           f"split only: the kinematic baselines' Gaussian spreads per horizon and axis, the "
           f"IMM's noise densities (q_cv {fmt(imm.get('q_cv'))}, q_ca {fmt(imm.get('q_ca'))}, "
           f"q_ct {fmt(imm.get('q_ct'))}, grid of {imm.get('grid_points', 'n/a')} on "
           f"{imm.get('tune_origins', 'n/a')} origins), and for the '<model>, bands "
           "recalibrated' rows a variance factor per horizon and axis (the same forecasts, "
           "95 % bands fitted to cover 95 % of the validation truths). The flight-plan model "
           "also sees the plan of the forecast window (the reference the controller tracks); "
           "every other model sees the measured history only. Training seeds and the "
           "ablation: tables/extra_forecast_ablation.md. Figure: "
           "figures/extra_forecast_error_vs_horizon.png.", ""]
    note = fc.members_note(summary)
    if note:
        out += [note.strip(), ""]
    for split in [x for x in fc.SPLIT_ORDER if x in summary["splits"]]:
        s = summary["splits"][split]
        out += [f"### {split} split ({s.get('n_origins')} origins in {s.get('n_segments')} "
                "segments)", "", fc.forecast_table(summary, split), ""]
    for split in [x for x in fc.SPLIT_ORDER if x in summary["splits"]]:
        table = fc.diverged_table(summary, split)
        if table:
            out += [f"### Diverged forecasts by rule ({split})", "",
                    "Each under the first rule it breaks: non-finite, outside the flight "
                    "envelope, error > 10x constant velocity's at the same origin and horizon.",
                    "", table, ""]
    if "test" in summary["splits"]:
        out += ["### Differences of median error (test) and verdicts", "",
                fc.claims_table(summary, "test"), ""]
    out += _forecast_seeds(m)
    out += _direct_forecast(m)
    return out


def _pooled_and_targets(doc: dict) -> tuple[list[str], str, str]:
    """A seeds benchmark's pooled medians table, its target counts line and targets table."""
    hs = [f"{h:g} s" for h in doc.get("horizons_s") or []]
    rows = []
    for model, cells in (doc.get("pooled_median_ft") or {}).items():
        rows.append([model, *[("diverged" if c[0] is None else f"{fmt(c[0])} [{fmt(c[1])}, "
                               f"{fmt(c[2])}]") for c in cells]])
    targets = [[t.get("model"), t.get("target"), t.get("verdict"), t.get("reason")]
               for t in doc["targets"]]
    counts = {v: sum(t.get("verdict") == v for t in doc["targets"])
              for v in (HOLDS, FAILS, INCONCLUSIVE)}
    return ([_table(rows, ["model (seeds pooled)", *hs]), ""],
            f"Targets: {counts[HOLDS]} hold, {counts[FAILS]} do not hold, "
            f"{counts[INCONCLUSIVE]} inconclusive.",
            _table(targets, ["model", "target", "verdict", "why"]))


def _forecast_seeds(m: dict) -> list[str]:
    """The forecasters over training seeds (``benchmarks/forecast_seeds.py``), if run: the
    pooled medians and the issue's targets; the pooled claims are in its own table."""
    doc = m.get("forecast_seeds")
    if not isinstance(doc, dict) or not doc.get("targets"):
        return []
    n, prov = doc.get("n_seeds"), doc.get("provenance") or {}
    data = str((m.get("register") or {}).get("test_data_md5") or "")
    same = bool(data) and data.startswith(str(prov.get("test_md5") or "-"))
    medians, counts, targets = _pooled_and_targets(doc)
    return [f"### The forecasters over {n} training seeds", "",
            f"`python benchmarks/forecast_seeds.py` ({prov.get('when')}, commit "
            f"{prov.get('commit')}, test data md5 {prov.get('test_md5')}"
            + ("" if same else ", NOT the test data of the rest of this report") + "): seed k "
            "trains with base.seed + 1000 k, seed 0 "
            + ("is the pipeline's model" if doc.get("seed0_from_pipeline") else
               "was trained there too")
            + "; each seed scored as the forecast stage scores its model, the seeds' forecasts "
            "pooled and bootstrapped by whole test segments. Median 3-D error (ft) [95 %]; the "
            "claims against constant velocity, the IMM and plan following over the pooled "
            "seeds: tables/extra_forecast_seeds.md.", "",
            *medians, counts, "", targets, ""]


def _direct_forecast(m: dict) -> list[str]:
    """The direct forecaster study (``benchmarks/direct_forecast.py``), if run: the pooled
    medians, one forecast's latency and the issue's targets."""
    doc = m.get("direct_forecast")
    if not isinstance(doc, dict) or not doc.get("targets"):
        return []
    prov = doc.get("provenance") or {}
    test_md5 = str((prov.get("data_md5") or {}).get("test") or "-")
    data = str((m.get("register") or {}).get("test_data_md5") or "")
    same = bool(data) and data.startswith(test_md5)
    medians, counts, targets = _pooled_and_targets(doc)
    lat = []
    for kind, where in (("latency_ms", "in process"),
                        ("served_latency_ms", "served (mlflow models serve)"),
                        ("served_ours_latency_ms", "served (uam-pinn serve)")):
        for name, st in (doc.get(kind) or {}).items():
            lat.append([name, where, st.get("n"), fmt(st.get("p50")), fmt(st.get("p99"))])
    return [f"### The direct forecaster at the study's settings, {doc.get('n_seeds')} "
            "training seeds", "",
            f"`python benchmarks/direct_forecast.py --split test --seeds {doc.get('n_seeds')}` "
            f"({prov.get('when')}, commit {prov.get('commit')}, test data md5 {test_md5}"
            + ("" if same else ", NOT the test data of the rest of this report") + "): every "
            "horizon in one network call on the same own-frame history, scored as the forecast "
            "stage scores a forecaster, the seeds pooled. Median 3-D error (ft) [95 %]; claims, "
            "per-seed rows and the comparison with the multi-step models on the same origins: "
            "tables/extra_direct_forecast.md.", "",
            *medians, "One forecast (one history, all horizons and members), ms:", "",
            _table(lat, ["model", "where", "calls", "p50", "p99"]), "", counts, "", targets, ""]


def _conflict(m: dict) -> list[str]:
    """P(loss of separation) scored against simulated outcomes (stage ``conflict``)."""
    from uam_pinn.reporting import conflict as cf

    summary = m.get("conflict")
    if not isinstance(summary, dict) or not summary.get("models"):
        return ["The conflict stage has not run (reports/metrics/conflict.json is missing)."]
    enc = m.get("encounters") or {}
    return [f"{summary.get('n_pairs')} encounter pairs (simulated by the `encounters` stage; "
            f"{(enc.get('val') or {}).get('n_pairs', 'n/a')} separate validation pairs fit the CV spread and "
            "tune the IMM). A loss of separation is both minima violated at once (h_ft, v_ft) "
            "by the true states within the look-ahead; the probability comes from sampling each "
            "aircraft's forecast (errors fully correlated in time, aircraft independent). "
            "brier_vs_cv: Brier score over constant velocity's (target <= 0.7); "
            "max_rel_gap_30: largest reliability gap over bins with >= 30 pairs (target "
            "<= 0.05). Figure: figures/extra_conflict_reliability.png.", "",
            cf.markdown(summary)]


def _dataset(m: dict) -> list[str]:
    sim, pre = m.get("simulate") or {}, m.get("preprocess") or {}
    known = [(sim, "n_segments", "training-distribution segments simulated"),
             (sim, "n_diverged", "diverged runs (training distribution)"),
             (sim, "n_diverged_ood", "diverged runs (OOD)"),
             (pre, "n_train_segments", "train segments"), (pre, "n_test_segments", "test segments"),
             (pre, "n_ood_segments", "OOD segments"), (pre, "rows_train", "train rows"),
             (pre, "rows_test", "test rows"), (pre, "rows_ood", "OOD rows"),
             (pre, "segments_dropped", "segments dropped by the filter"),
             (pre, "segments_dropped_ood", "OOD segments dropped by the filter")]
    rows = [[label, src[k]] for src, k, label in known if k in src]
    for regime in ("hover", "transition", "cruise"):
        lo, hi = sim.get(f"airspeed_kt_min.{regime}"), sim.get(f"airspeed_kt_max.{regime}")
        if lo is not None or hi is not None:
            rows.append([f"airspeed range, {regime} (kt)", f"{fmt(lo)} to {fmt(hi)}"])
    if not rows:
        return ["No simulate/preprocess metrics found."]
    return [_table(rows, ["quantity", "value"])]


def _training(m: dict) -> list[str]:
    rows = []
    for name in ("pinn", "gmr", "standard_nn", "physics_free"):
        info = m.get(f"train_{name}")
        if not isinstance(info, dict) or info.get("trained") is False:
            continue
        wall = info.get("wall_time_s", info.get("fit_time_s"))
        rows.append([LABELS.get(name, name), info.get("ITL"), info.get("FTL"),
                     info.get("n_pairs", info.get("n_samples")), wall])
    if not rows:
        return ["No training metrics found."]
    return [_table(rows, ["model", "ITL", "FTL", "training pairs", "wall time (s)"]),
            "", "ITL/FTL: member-mean total loss at the first and last epoch (GMR: EM fit, no loss "
            "curve)."]


def _registry(m: dict) -> list[str]:
    """Which registered version the pipeline's models are, and whether ``@champion`` serves
    it (``metrics/register.json``)."""
    reg = m.get("register")
    if not isinstance(reg, dict):
        return ["No register metrics found (run the register stage)."]
    rows = []
    for name, d in (("uam-pinn-ensemble (PINN)", reg), ("uam-pinn-forecaster", reg.get("forecaster"))):
        if not isinstance(d, dict):
            continue
        version, champ = d.get("registered_version"), d.get("champion_version")
        if version is None:
            serves = "not registered"
        elif d.get("is_champion"):
            serves = f"yes: models:/{name.split()[0]}@champion is v{version}"
        else:
            serves = ("no champion" if champ is None else
                      f"no: @champion is v{champ}")
        rows.append([name, "-" if version is None else f"v{version}", serves,
                     d.get("metric"), d.get("score"), d.get("reason")])
    return ["The models this report describes, as the `register` stage registered them "
            "(versions are those of the tracking DB the pipeline ran with).", "",
            _table(rows, ["registered model", "version", "is the champion", "deciding metric",
                          "score", "decision"])]


def _table1(m: dict) -> list[str]:
    rows = _get(m, "table1", "rows")
    if not rows:
        return [TABLE1_HINT + "."]
    def paper(name: Any) -> str:
        itl_ftl = PAPER["table1"].get(name)
        if itl_ftl:
            return f"{itl_ftl[0]} / {itl_ftl[1]}"
        return "FTL 1.4851 (Table 2)" if name == "t1-optimal" else "extra row"

    out = [[r.get("name"), r.get("n_segments"), r.get("epochs"), r.get("lr"), r.get("nodes"),
            r.get("members"), r.get("lambda"), r.get("ITL"), r.get("FTL"), r.get("test_mse_n"),
            r.get("physics_free_test_mse_n"), paper(r.get("name"))]
           for r in rows if isinstance(r, dict)]
    heads = ["config", "segments", "epochs", "lr", "nodes", "members", "lambda", "ITL", "FTL",
             "PINN test mse_n", "physics-free test mse_n", "paper ITL / FTL"]
    stale = [r.get("name") for r in rows if isinstance(r, dict)
             and r.get("name") not in PAPER["table1"] and r.get("name") != "t1-optimal"
             and r.get("row") is None]
    note = ("The scales differ (our loss: Gaussian NLL of normalised increments plus the scaled "
            "EoM residual; the paper's: an MSE-based total on its normalisation): compare how far "
            "each configuration falls from ITL to FTL.")
    if stale:
        note += (f" Rows {', '.join(map(str, stale))} come from an earlier set of configurations "
                 "(not the paper's published rows); rerun `python -m uam_pinn.reporting.table1 "
                 "run` for the published rows.")
    return [_table(out, heads), "", note]


def _table2(m: dict) -> list[str]:
    cfg = _get(m, "evaluate", "config") or {}
    tp, sim = m.get("train_pinn") or {}, m.get("simulate") or {}

    def ours(*keys: str) -> Any:
        for src in (tp, cfg, sim):
            for k in keys:
                if k in src:
                    return src[k]
        return None

    p = {k: str(v) for k, v in PAPER["table2"].items()}  # the paper's digits, unrounded
    rows = [["optimizer", p["optimizer"], ours("optimizer")],
            ["learning rate", p["lr"], ours("lr", "learning_rate")],
            ["epochs", p["epochs"], ours("epochs")],
            ["dataset size (segments)", p["n_segments"], ours("n_segments")],
            ["ensemble members", p["members"], ours("members")],
            ["final total loss (FTL)", p["final_total_loss"], tp.get("FTL")]]
    note = (f"The two losses are not comparable: ours is computed on our own simulated data, with "
            f"our normalisation, for a '{fmt(cfg.get('target', 'delta'))}' output parameterisation "
            "(normalised state increment as target), and its data term is a Gaussian NLL, which "
            "can be negative; only the configuration is the paper's.")
    return [_table(rows, ["setting", "paper (Table 2)", "ours"]), "", note]


def _present(split: dict) -> list[str]:
    return [x for x in MODELS if x in (split.get("models") or {})]


def _table3(split: dict) -> list[str]:
    rows = []
    for x in _present(split):
        d = split["models"][x]
        pt, ph = d.get("point") or {}, d.get("physics") or {}
        pm = d.get("point_measured") or {}
        paper = PAPER["table3"].get(x)
        rows.append([LABELS[x], pt.get("mse_n"), pt.get("rmse_n"), pt.get("mae_n"),
                     pm.get("mse_n"), pt.get("position_error_ft_mean"), ph.get("rms_trans"),
                     ph.get("rms_rot"), d.get("predict_us_per_sample"),
                     "/".join(str(paper[k]) for k in ("mse_n", "rmse_n", "mae_n"))
                     if paper else "not in the paper"])
    heads = ["model", "MSE (n) vs truth", "RMSE (n)", "MAE (n)", "MSE (n) vs measured",
             "position error ft (mean)", "physics residual RMS trans", "physics residual RMS rot",
             "predict us/sample", "paper MSE/RMSE/MAE"]
    truth = split.get("truth_physics") or {}
    return [_table(rows, heads), "",
            f"Pairs: {fmt(split.get('n_pairs'))}, segments: {fmt(split.get('n_segments'))}. "
            f"Physics residual RMS of the recorded data itself: trans {fmt(truth.get('rms_trans'))}, "
            f"rot {fmt(truth.get('rms_rot'))}. {TABLE3_SCALE}"]


def _uncertainty(split: dict) -> list[str]:
    rows, sig = [], []
    for x in _present(split):
        d = split["models"][x]
        for kind, u in (d.get("uncertainty") or {}).items():
            rows.append([LABELS[x], kind, u.get("nll_n"), u.get("crps_n"), u.get("coverage_95"),
                         u.get("width_95_n"), u.get("sigma_error_spearman")])
        if "sigma_by_regime" in d or "sigma_accel_ratio" in d:
            r = d.get("sigma_by_regime") or {}
            sig.append([LABELS[x], r.get("hover"), r.get("transition"), r.get("cruise"),
                        d.get("sigma_accel_ratio")])
    if not rows:
        return ["No probabilistic model evaluated."]
    out = [_table(rows, ["model", "sigma", "NLL (n)", "CRPS (n)", "95% coverage", "95% width (n)",
                         "sigma-error Spearman"])]
    if sig:
        out += ["", "Mean combined sigma (normalised) by regime:", "",
                _table(sig, ["model", "hover", "transition", "cruise", "high/low-accel ratio"])]
    return out


def _rollout(split: dict) -> list[str]:
    present = [x for x in _present(split) if "rollout" in split["models"][x]]
    if not present:
        return ["No rollout evaluated."]
    ro = {x: split["models"][x]["rollout"] for x in present}
    hs = sorted({h for r in ro.values() for h in (r.get("position_error_ft_median") or {})}, key=float)
    err = [[LABELS[x]] + [_get(ro[x], "position_error_ft_median", h) for h in hs]
           + [ro[x].get("diverged")] for x in present]
    out = ["Median position error (ft) at each horizon:", "",
           _table(err, ["model"] + [f"{h} s" for h in hs] + ["diverged"])]
    cov = [[LABELS[x]] + [_get(ro[x], "band_coverage_95", h) for h in hs]
           for x in present if "band_coverage_95" in ro[x]]
    if cov:
        out += ["", "95% band coverage of the true position at each horizon:", "",
                _table(cov, ["model"] + [f"{h} s" for h in hs])]
    return out


def evaluate_claims(metrics: dict[str, dict]) -> list[tuple[str, str]]:
    """``(measurement, verdict)`` of each of ``CLAIMS``, in order (the bootstrap intervals
    behind them are the slow part of the report: compute them once)."""
    return [c.evaluate(metrics) for c in CLAIMS]


def render(metrics: dict[str, dict], figures: list[str] | None = None,
           claim_results: list[tuple[str, str]] | None = None) -> str:
    """Render the report.

    Args:
        metrics: file stem -> parsed JSON (``evaluate``, ``train_pinn``, ``train_<baseline>``,
            ``register``,
            ``simulate``, ``preprocess``, optional ``table1``); any may be missing.
        figures: figure file names (in ``reports/figures``) to embed, in order.
        claim_results: ``evaluate_claims(metrics)``, if already computed.

    Returns:
        The Markdown text.
    """
    lines = ["# uam-pinn: reproduction report", "",
             "Physics-Informed Neural Models for Uncertain Trajectory Prediction in Urban Air "
             "Mobility, reproduced on simulated eVTOL data. Generated from reports/metrics/*.json "
             "by `python -m uam_pinn.reporting.report --reports-dir reports`; (n) marks normalised units.", ""]

    def section(title: str, body: list[str]) -> None:
        lines.extend([f"## {title}", "", *body, ""])

    section("Forecasts against the truth (test and OOD)", _forecast(metrics))
    section("Conflict probability (simulated encounters)", _conflict(metrics))
    section("Data set", _dataset(metrics))
    cfg = _get(metrics, "evaluate", "config")
    section("Configuration", [_table([[k, v] for k, v in cfg.items()], ["setting", "value"])]
            if isinstance(cfg, dict) and cfg else ["No evaluate configuration found."])
    section("Training", _training(metrics))
    section("Registered models", _registry(metrics))
    section("Table 1: configurations", _table1(metrics))
    section("Table 2: optimal configuration", _table2(metrics))
    ev = metrics.get("evaluate") or {}
    for key, name in SPLITS.items():
        split = ev.get(key)
        if not isinstance(split, dict):
            section(f"Table 3 ({name})", [f"The {name} has not been evaluated."])
            continue
        section(f"Table 3 ({name}): one-step prediction", _table3(split))
        section(f"Uncertainty ({name})", _uncertainty(split))
        section(f"Rollout ({name})", _rollout(split))
    if claim_results is None:
        claim_results = evaluate_claims(metrics)
    claims = [[c.text, meas, c.threshold, verdict]
              for c, (meas, verdict) in zip(CLAIMS, claim_results, strict=True)]
    section("Claims", [_table(claims, ["claim", "our measurement", "threshold", "verdict"])])
    figs = [f"![{Path(f).stem}](figures/{Path(f).name})" for f in figures or []]
    section("Figures", ["\n\n".join(figs) or "No figures."])
    return "\n".join(lines).rstrip() + "\n"


def _read_json(path: Path) -> dict:
    try:
        return json.loads(path.read_text())
    except (OSError, ValueError) as err:
        raise ValueError(f"cannot read metrics file {path}: {err}") from None


def load_metrics(reports_dir: Path) -> dict[str, dict]:
    """Every ``metrics/*.json`` by file stem, ``tables/table1.json`` as "table1",
    ``tables/extra_physics_seeds.json`` (``benchmarks/physics_seeds.py``) as "physics_seeds"
    ``tables/extra_forecast_seeds.json`` (``benchmarks/forecast_seeds.py``) as
    "forecast_seeds" and ``tables/extra_direct_forecast.json``
    (``benchmarks/direct_forecast.py``) as "direct_forecast"."""
    reports_dir = Path(reports_dir)
    metrics = {p.stem: _read_json(p) for p in sorted((reports_dir / "metrics").glob("*.json"))}
    for stem, key in (("table1", "table1"), ("extra_physics_seeds", "physics_seeds"),
                      ("extra_forecast_seeds", "forecast_seeds"),
                      ("extra_direct_forecast", "direct_forecast")):
        path = reports_dir / "tables" / f"{stem}.json"
        if path.is_file():
            metrics[key] = _read_json(path)
    return metrics


def verdict_counts(metrics: dict[str, dict],
                   claim_results: list[tuple[str, str]] | None = None) -> dict[str, int]:
    """How many of the paper's claims hold, do not hold, are inconclusive or not measured
    (``claim_results``: ``evaluate_claims(metrics)``, if already computed)."""
    if claim_results is None:
        claim_results = evaluate_claims(metrics)
    labels = [verdict for _, verdict in claim_results]
    return {f"claims_{v.replace(' ', '_')}": labels.count(v)
            for v in (HOLDS, FAILS, INCONCLUSIVE, UNMEASURED)}


def write_report(reports_dir: Path) -> Path:
    """Render ``reports_dir/REPORT.md`` from its metrics, Table 1 results and figures.

    Args:
        reports_dir: folder holding ``metrics/*.json``, optional ``tables/table1.json`` and
            ``figures/*.png``.

    Returns:
        The path written (``tables/table2.md`` is written beside it).
    """
    return write_report_and_count(reports_dir)[0]


def write_report_and_count(reports_dir: Path) -> tuple[Path, dict[str, int]]:
    """``write_report``, and the ``verdict_counts`` of the same claims (evaluated once)."""
    reports_dir = Path(reports_dir)
    metrics = load_metrics(reports_dir)
    results = evaluate_claims(metrics)
    figures = sorted(p.name for p in (reports_dir / "figures").glob("*.png"))
    io.write_text(reports_dir / "tables" / "table2.md",
                  "# Table 2: optimal configuration, ours beside the paper's\n\n"
                  + "\n".join(_table2(metrics)) + "\n")
    dest = reports_dir / "REPORT.md"
    io.write_text(dest, render(metrics, figures, results))
    return dest, verdict_counts(metrics, results)


def main(argv: list[str] | None = None) -> int:
    """Command line: ``python -m uam_pinn.reporting.report --reports-dir reports``."""
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--reports-dir", default=Path("reports"), type=Path)
    args = ap.parse_args(argv)
    print(write_report(args.reports_dir))
    return 0


if __name__ == "__main__":
    sys.exit(main())
