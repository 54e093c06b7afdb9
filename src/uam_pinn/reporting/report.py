"""Write ``reports/REPORT.md`` from the metrics files alone.

Every number in the report comes from ``reports/metrics/*.json`` (and the optional Table 1 sweep
``reports/tables/table1.json``), so rerunning the pipeline with other parameters and then
``python -m uam_pinn.reporting.report --reports-dir reports`` rewrites it. The paper's own numbers are
limited to :data:`PAPER`; values we do not have are written as "not available", never guessed.
Each of the paper's claims (:data:`CLAIMS`) is checked against a stated threshold and gets one
of the verdicts "holds", "does not hold" or "not measured".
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

#: The paper's values (its Tables 1-3, quoted from the paper's text) and nothing else.
PAPER: dict[str, Any] = {
    "table1": {"t1-initial": (188.73, 7.29), "t1-paper-2": (97.72, 1.98),
               "t1-paper-3": (189.38, 9.21), "t1-paper-4": (175.01, 4.02)},
    "table2": {"optimizer": "Adam", "lr": 0.005, "epochs": 100, "n_segments": 1000,
               "members": 50, "final_total_loss": 1.4851},
    "table3": {"gmr": {"mse_n": 0.1525, "rmse_n": 0.3905, "mae_n": 0.3282},
               "standard_nn": {"mse_n": 0.0330, "rmse_n": 0.1816, "mae_n": 0.1536},
               "pinn": {"mse_n": 0.0005, "rmse_n": 0.0216, "mae_n": 0.0153}},
}
#: Why our one-step errors sit orders of magnitude below the paper's (Table 3).
TABLE3_SCALE = ("The paper's values are on its own normalisation of GUAM data, with models "
                "predicting the absolute next state; ours are 5 ms increments of our simulator's "
                "data, min-max normalised over the training split, scored against the truth, so "
                "every model sits near the sensor-noise floor and the scales differ by orders of "
                "magnitude: compare the ranking, not the values.")
NOT_AVAILABLE = "paper value not available to this project"
MODELS = ("pinn", "physics_free", "standard_nn", "gmr", "persistence", "constant_velocity")
LABELS = {"pinn": "PINN ensemble", "physics_free": "physics-free ensemble",
          "standard_nn": "standard NN", "gmr": "GMR", "persistence": "persistence",
          "constant_velocity": "constant velocity"}
SPLITS = {"test": "test split", "ood": "out-of-distribution split"}
HOLDS, FAILS, UNMEASURED = "holds", "does not hold", "not measured"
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


def _beats_all(m: dict) -> tuple[str, str]:
    parts, ok = [], True
    for k in ("mse_n", "rmse_n", "mae_n"):
        p, n, g = (_num(_model(m, x, "point", k)) for x in ("pinn", "standard_nn", "gmr"))
        if None in (p, n, g):
            return f"{k} missing for PINN, NN or GMR", UNMEASURED
        parts.append(f"{k}: PINN {fmt(p)}, NN {fmt(n)}, GMR {fmt(g)}")
        ok = ok and p < n and p < g
    pos = [fmt(_num(_model(m, x, "point", "position_error_ft_mean")))
           for x in ("pinn", "standard_nn", "gmr")]
    parts.append(f"position error ft (mean, reported only): PINN {pos[0]}, NN {pos[1]}, GMR {pos[2]}")
    return "; ".join(parts), HOLDS if ok else FAILS


def _mse_factor(other: str, name: str, factor: float) -> Callable[[dict], tuple[str, str]]:
    def check(m: dict) -> tuple[str, str]:
        p, o = _num(_model(m, "pinn", "point", "mse_n")), _num(_model(m, other, "point", "mse_n"))
        r = _ratio(o, p)
        if r is None:
            return f"mse_n missing for PINN or {name}", UNMEASURED
        text = f"mse_n {name} {fmt(o)} / PINN {fmt(p)} = {fmt(r)}"
        return text, HOLDS if r >= factor else FAILS
    return check


def _bands_widen(m: dict) -> tuple[str, str]:
    sig = {r: _num(_model(m, "pinn", "sigma_by_regime", r)) for r in ("hover", "transition", "cruise")}
    acc = _num(_model(m, "pinn", "sigma_accel_ratio"))
    if None in sig.values() or acc is None:
        return "PINN sigma_by_regime or sigma_accel_ratio missing", UNMEASURED
    text = (f"mean sigma_n hover {fmt(sig['hover'])}, transition {fmt(sig['transition'])}, "
            f"cruise {fmt(sig['cruise'])}; high/low-acceleration sigma ratio {fmt(acc)}")
    ok = sig["transition"] > sig["hover"] and sig["transition"] > sig["cruise"] and acc > 1
    return text, HOLDS if ok else FAILS


def _limited_data(m: dict) -> tuple[str, str]:
    rows = [r for r in (_get(m, "table1", "rows") or [])
            if isinstance(r, dict) and r.get("n_segments") == 50
            and _num(r.get("test_mse_n")) is not None
            and _num(r.get("physics_free_test_mse_n")) is not None]
    if not rows:
        return TABLE1_HINT + " or has no physics-free result at 50 segments", UNMEASURED
    parts = [f"{r.get('name', '?')}: PINN {fmt(_num(r['test_mse_n']))} vs physics-free "
             f"{fmt(_num(r['physics_free_test_mse_n']))}" for r in rows]
    ok = all(r["test_mse_n"] < r["physics_free_test_mse_n"] for r in rows)
    return "; ".join(parts), HOLDS if ok else FAILS


def _physics_default(m: dict) -> tuple[str, str]:
    p, f = _num(_model(m, "pinn", "point", "mse_n")), _num(_model(m, "physics_free", "point", "mse_n"))
    if p is None or f is None:
        return "mse_n missing for PINN or physics-free ensemble", UNMEASURED
    return f"mse_n PINN {fmt(p)}, physics-free {fmt(f)}", HOLDS if p < f else FAILS


def _compute_time(m: dict) -> tuple[str, str]:
    t = {x: _num(_model(m, x, "predict_us_per_sample")) for x in ("pinn", "standard_nn", "gmr")}
    if None in t.values():
        return "predict_us_per_sample missing for PINN, NN or GMR", UNMEASURED
    fastest = min(t["standard_nn"], t["gmr"])
    r = _ratio(t["pinn"], fastest)
    text = (f"us/sample PINN {fmt(t['pinn'])}, NN {fmt(t['standard_nn'])}, GMR {fmt(t['gmr'])}; "
            f"PINN / fastest = {fmt(r)}")
    return text, HOLDS if r is not None and r <= 10 else FAILS


CLAIMS: tuple[Claim, ...] = (
    Claim("beats_all", "PINN beats NN and GMR on all metrics",
          "test split, one step: PINN mse_n, rmse_n and mae_n each below both NN's and GMR's",
          _beats_all),
    Claim("order_nn", "PINN MSE an order of magnitude below NN",
          "test mse_n(NN) / mse_n(PINN) >= 10", _mse_factor("standard_nn", "NN", 10.0)),
    Claim("two_orders_gmr", "PINN MSE nearly two orders of magnitude below GMR",
          "test mse_n(GMR) / mse_n(PINN) >= 50 ('nearly two orders' taken as a factor of at least 50)",
          _mse_factor("gmr", "GMR", 50.0)),
    Claim("bands_widen", "Uncertainty bands widen in manoeuvres and transitions",
          "test split, PINN mean combined sigma (normalised): transition > hover and transition > "
          "cruise, and high/low-acceleration sigma ratio > 1", _bands_widen),
    Claim("limited_data", "Physics helps under limited data",
          "Table 1 at 50 segments: PINN test mse_n < physics-free ensemble's (FTLs are not compared: "
          "the PINN total includes the physics terms)", _limited_data),
    Claim("physics_default", "Physics helps at the default data size (ablation the paper lacks)",
          "test mse_n: PINN < physics-free ensemble", _physics_default),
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
           "trained model can read 'holds' yet (the rules need 3). Chosen on the validation "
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
    for split in [x for x in fc.SPLIT_ORDER if x in summary["splits"]]:
        s = summary["splits"][split]
        out += [f"### {split} split ({s.get('n_origins')} origins in {s.get('n_segments')} "
                "segments)", "", fc.forecast_table(summary, split), ""]
    if "test" in summary["splits"]:
        out += ["### Differences of median error (test) and verdicts", "",
                fc.claims_table(summary, "test"), ""]
    return out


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


def render(metrics: dict[str, dict], figures: list[str] | None = None) -> str:
    """Render the report.

    Args:
        metrics: file stem -> parsed JSON (``evaluate``, ``train_pinn``, ``train_<baseline>``,
            ``register``,
            ``simulate``, ``preprocess``, optional ``table1``); any may be missing.
        figures: figure file names (in ``reports/figures``) to embed, in order.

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
    claims = [[c.text, meas, c.threshold, verdict]
              for c in CLAIMS for meas, verdict in [c.evaluate(metrics)]]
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
    """Every ``metrics/*.json`` by file stem, and ``tables/table1.json`` as "table1"."""
    reports_dir = Path(reports_dir)
    metrics = {p.stem: _read_json(p) for p in sorted((reports_dir / "metrics").glob("*.json"))}
    table1 = reports_dir / "tables" / "table1.json"
    if table1.is_file():
        metrics["table1"] = _read_json(table1)
    return metrics


def verdict_counts(metrics: dict[str, dict]) -> dict[str, int]:
    """How many of the paper's claims hold, do not hold, or are not measured."""
    verdicts = [c.evaluate(metrics)[1] for c in CLAIMS]
    return {f"claims_{v.replace(' ', '_')}": verdicts.count(v) for v in (HOLDS, FAILS, UNMEASURED)}


def write_report(reports_dir: Path) -> Path:
    """Render ``reports_dir/REPORT.md`` from its metrics, Table 1 results and figures.

    Args:
        reports_dir: folder holding ``metrics/*.json``, optional ``tables/table1.json`` and
            ``figures/*.png``.

    Returns:
        The path written (``tables/table2.md`` is written beside it).
    """
    reports_dir = Path(reports_dir)
    metrics = load_metrics(reports_dir)
    figures = sorted(p.name for p in (reports_dir / "figures").glob("*.png"))
    io.write_text(reports_dir / "tables" / "table2.md",
                  "# Table 2: optimal configuration, ours beside the paper's\n\n"
                  + "\n".join(_table2(metrics)) + "\n")
    dest = reports_dir / "REPORT.md"
    io.write_text(dest, render(metrics, figures))
    return dest


def main(argv: list[str] | None = None) -> int:
    """Command line: ``python -m uam_pinn.reporting.report --reports-dir reports``."""
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--reports-dir", default=Path("reports"), type=Path)
    args = ap.parse_args(argv)
    print(write_report(args.reports_dir))
    return 0


if __name__ == "__main__":
    sys.exit(main())
