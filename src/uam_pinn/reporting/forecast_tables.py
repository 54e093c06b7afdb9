"""Markdown tables, wide plot CSV and the figure of the forecast protocol, drawn from the
summary dict of ``reports/metrics/forecast.json`` alone (the report stage redraws them; no
evaluation code is imported here)."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from uam_pinn import io

LABELS = {"constant_velocity": "constant velocity", "constant_acceleration":
          "constant acceleration", "constant_turn": "constant turn rate", "imm": "IMM Kalman",
          "plan_following": "follows the flight plan (naive, knows the plan)",
          "forecaster": "forecaster (ours: own frame, 0.1 s step, kinematic prior, multi-step)",
          "forecaster_recal": "forecaster, bands recalibrated on validation",
          "forecaster_plan": "forecaster + flight plan (ours)",
          "forecaster_plan_recal": "forecaster + flight plan, bands recalibrated",
          "direct": "direct forecaster (ours: own frame, every horizon in one call)",
          "direct_recal": "direct forecaster, bands recalibrated on validation",
          "direct_plan": "direct forecaster + flight plan (ours)",
          "direct_plan_recal": "direct forecaster + flight plan, bands recalibrated",
          "pinn": "PINN ensemble (paper)", "physics_free": "physics-free ensemble",
          "standard_nn": "standard NN", "gmr": "GMR", "persistence": "persistence"}
#: Baselines that are not learned (drawn dashed).
NAIVE = ("constant_velocity", "constant_acceleration", "constant_turn", "imm", "plan_following",
         "persistence")
TABLE_HORIZONS = (1.0, 5.0, 10.0, 15.0)
#: Row order of the tables (the JSON file's keys are sorted).
ORDER = tuple(LABELS)
SPLIT_ORDER = ("test", "ood")


def _ordered(models: dict) -> list[str]:
    return [m for m in ORDER if m in models] + sorted(m for m in models if m not in ORDER)


def _fmt(x, digits: int = 3) -> str:
    if x is None:
        return "diverged"
    if abs(x) >= 1e5:
        return f"{x:.2e}"
    return f"{x:.{digits}g}"


def _ci(d: dict) -> str:
    ci = d.get("median_ci") or {}
    med = d.get("pos_err_median_ft")
    if med is None:
        return "diverged" if d.get("n") else "n/a"
    lo, hi = ci.get("lo"), ci.get("hi")
    band = f" [{_fmt(lo)}, {_fmt(hi)}]" if lo is not None and hi is not None else ""
    return f"{_fmt(med)}{band}"


def _cov(d: dict) -> str:
    cov = d.get("coverage")
    return "n/a" if not cov else "/".join(f"{c:.2f}" for c in cov)


def members_note(summary: dict) -> str:
    """The sentence saying how many members the 5 ms one-step ensembles rolled out."""
    k = summary.get("settings", {}).get("max_members")
    return (f"The paper's 5 ms ensembles (PINN, physics-free) roll out their first {k} members "
            "(`forecast.max_members`); their one-step scores (`evaluate`) use all of them.\n\n"
            if k else "")


def forecast_table(summary: dict, split: str) -> str:
    """Markdown: one row per model; median 3-D position error (ft) with its 95 % bootstrap
    interval at 1, 5, 10, 15 s; 95 % coverage per axis (N/E/D) at 5 and 15 s; diverged count."""
    s = summary["splits"][split]
    hs = [h for h in TABLE_HORIZONS if f"{h:g}" in next(iter(s["models"].values()))["horizons"]]
    head = (["model"] + [f"median error {h:g} s (ft)" for h in hs]
            + ["95 % coverage N/E/D at 5 s", "at 15 s", "diverged (of forecasts, all horizons)"])
    rows = []
    for name in _ordered(s["models"]):
        per = s["models"][name]["horizons"]
        div = sum(v.get("n_diverged") or 0 for v in per.values())
        n = sum(v.get("n") or 0 for v in per.values())
        rows.append([LABELS.get(name, name)] + [_ci(per[f"{h:g}"]) for h in hs]
                    + [_cov(per.get("5", {})), _cov(per.get("15", {})), f"{div} of {n}"])
    lines = ["| " + " | ".join(head) + " |", "|" + "---|" * len(head)]
    lines += ["| " + " | ".join(r) + " |" for r in rows]
    return "\n".join(lines)


#: Columns of the diverged-by-rule table: rule key -> heading (``forecast_metrics.RULES``).
RULE_HEADS = {"non_finite": "non-finite", "envelope": "outside the flight envelope",
              "cv_ratio": "error > 10x constant velocity's (only)"}


def diverged_table(summary: dict, split: str) -> str:
    """Markdown: each model's diverged forecasts (all horizons) by the rule that flagged them,
    and how many of those were at horizons of 5 s or less; models with none are left out.
    Empty when the summary has no per-rule counts (older runs)."""
    s = summary["splits"][split]
    head = ["model", "diverged", *RULE_HEADS.values(), "of which at <= 5 s"]
    rows = []
    for name in _ordered(s["models"]):
        per = s["models"][name]["horizons"]
        by = [v.get("n_diverged_by_rule") for v in per.values()]
        if any(b is None for b in by):
            return ""
        total = sum(v.get("n_diverged") or 0 for v in per.values())
        if not total:
            continue
        sums = [sum(b[k] for b in by) for k in RULE_HEADS]
        short = sum(v.get("n_diverged") or 0 for v in per.values()
                    if (v.get("horizon_s") or 0.0) <= 5.0)
        rows.append([LABELS.get(name, name), str(total), *map(str, sums), str(short)])
    if not rows:
        return "No forecast diverged."
    lines = ["| " + " | ".join(head) + " |", "|" + "---|" * len(head)]
    lines += ["| " + " | ".join(r) + " |" for r in rows]
    return "\n".join(lines)


def claims_table(summary: dict, split: str) -> str:
    """Markdown: differences of median error with paired bootstrap intervals and verdicts."""
    rows = summary["splits"][split]["claims"]
    head = ["model", "vs", "horizon (s)", "median difference (ft) [95 % interval]",
            "best naive", "verdict", "why"]
    lines = ["| " + " | ".join(head) + " |", "|" + "---|" * len(head)]
    for r in rows:
        d = r["diff_ft"]
        diff = (f"{_fmt(d['estimate'])} [{_fmt(d['lo'])}, {_fmt(d['hi'])}]"
                if d["estimate"] is not None else "n/a (diverged)")
        lines.append("| " + " | ".join([LABELS.get(r["model"], r["model"]),
                                        LABELS.get(r["other"], r["other"]), f"{r['horizon_s']:g}",
                                        diff, LABELS.get(r["best_naive"], r["best_naive"]),
                                        r["verdict"], r["reason"]]) + " |")
    return "\n".join(lines)


def wide_csv(summary: dict, split: str) -> str:
    """Median 3-D error (ft) per horizon, one column per model (``dvc plots``)."""
    s = summary["splits"][split]
    names = _ordered(s["models"])
    lines = ["horizon_s," + ",".join(names)]
    for h in summary["horizons_s"]:
        vals = []
        for n in names:
            v = s["models"][n]["horizons"][f"{h:g}"].get("pos_err_median_ft")
            vals.append("" if v is None else f"{v:.6g}")
        lines.append(f"{h:g}," + ",".join(vals))
    return "\n".join(lines) + "\n"


def figure(summary: dict, path: Path) -> None:
    """Median 3-D position error against horizon, log axes, test and OOD side by side; a
    model's diverged medians are drawn at the top edge as crosses."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    splits = [x for x in SPLIT_ORDER if x in summary["splits"]]
    fig, axes = plt.subplots(1, len(splits), figsize=(6.2 * len(splits), 4.6), sharey=True)
    axes = np.atleast_1d(axes)
    hs = np.array(summary["horizons_s"])
    top = 1e5
    for ax, split in zip(axes, splits):
        for name in _ordered(summary["splits"][split]["models"]):
            m = summary["splits"][split]["models"][name]
            med = [m["horizons"][f"{h:g}"].get("pos_err_median_ft") for h in hs]
            y = np.array([np.nan if v is None else min(v, top) for v in med])
            style = "--" if name in NAIVE else "-"
            line, = ax.plot(hs, y, style, marker="o", ms=3, label=LABELS.get(name, name))
            gone = [h for h, v in zip(hs, med) if v is None or v >= top]
            if gone:
                ax.plot(gone, [top] * len(gone), "x", color=line.get_color(), ms=8)
        ax.set_xscale("log")
        ax.set_yscale("log")
        ax.set_ylim(top=top * 1.5)
        ax.set_xlabel("forecast horizon (s)")
        ax.set_title(f"{split} split: median 3-D position error vs truth")
        ax.grid(True, which="both", alpha=0.3)
    axes[0].set_ylabel("median position error (ft)")
    axes[-1].legend(fontsize=8, loc="upper left")
    fig.tight_layout()
    io.save_figure(fig, path, dpi=110)
    plt.close(fig)
