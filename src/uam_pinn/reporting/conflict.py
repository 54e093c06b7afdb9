"""Table (Markdown + CSV twin) and reliability figure of the ``conflict`` stage's scores,
drawn from the summary dict of ``reports/metrics/conflict.json`` alone."""

from __future__ import annotations

from pathlib import Path

import pandas as pd

from uam_pinn import io


def table(summary: dict) -> pd.DataFrame:
    rows = []
    for name, levels in summary["models"].items():
        for level, s in levels.items():
            a = s["alerts"]
            rows.append({"model": name, "minimum": level, "pairs": s["n"],
                         "conflicts": s["n_conflicts"], "brier": s["brier"],
                         "brier_vs_cv": s.get("brier_vs_cv"), "log_score": s["log_score"],
                         "roc_auc": s["roc_auc"], "far_at_90pct": a["false_positive_rate"],
                         "false_share_at_90pct": a["false_discovery"],
                         "max_rel_gap_30": s["max_reliability_gap"]})
    return pd.DataFrame(rows)


def markdown(summary: dict) -> str:
    """The scores table as Markdown (the report's conflict section)."""
    return _md(table(summary))


def _md(df: pd.DataFrame) -> str:
    cols = list(df.columns)
    lines = ["| " + " | ".join(cols) + " |", "|" + "---|" * len(cols)]
    for _, r in df.iterrows():
        lines.append("| " + " | ".join("—" if v is None or v != v else
                                        (f"{v:.3f}" if isinstance(v, float) else str(v))
                                        for v in r) + " |")
    return "\n".join(lines)


def write_outputs(summary: dict, out_dir: Path) -> None:
    """reports/tables/conflict.{md,csv} and reports/figures/extra_conflict_reliability.png."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    df = table(summary)
    io.write_text(out_dir / "tables" / "conflict.csv", df.to_csv(index=False))
    text = ("# Conflict probability on simulated encounters\n\n"
            f"{summary['n_pairs']} scored pairs ({summary['n_diverged']} diverged left out), "
            f"look-ahead {summary['settings']['horizon_s']:g} s. Brier and log score: lower is "
            "better; far_at_90pct: false-positive rate at 90 % detection; max_rel_gap_30: "
            "largest |observed - predicted| over reliability bins of >= 30 pairs."
            + (f" One-step ensembles (the paper's PINN) roll out their first "
               f"{summary['settings']['max_members']} members here."
               if summary["settings"].get("max_members") else "")
            + " forecaster_plan also sees both aircraft's flight plans (the reference each "
            "controller tracks); the other models see the measured histories only.\n\n"
            + _md(df) + "\n")
    io.write_text(out_dir / "tables" / "conflict.md", text)
    # One small panel per model and separation minimum (9 overlapping reliability curves with
    # error bars cannot be read): bins with fewer than 30 pairs drawn faded, the Brier score and
    # the largest gap over bins of >= 30 pairs in each panel.
    levels = list(next(iter(summary["models"].values())))
    names = list(summary["models"])
    fig, axes = plt.subplots(len(levels), len(names), figsize=(2.3 * len(names), 2.5 * len(levels)),
                             squeeze=False, sharex=True, sharey=True)
    for row, level in enumerate(levels):
        for col, name in enumerate(names):
            ax, lv = axes[row][col], summary["models"][name][level]
            ax.plot([0, 1], [0, 1], "k:", lw=1)
            for big in (False, True):
                bins = [b for b in lv["reliability"] if b["count"] > 0 and (b["count"] >= 30) == big]
                if not bins:
                    continue
                y = [b["observed"] for b in bins]
                err = [[max(o - b["ci_lo"], 0.0) for o, b in zip(y, bins)],
                       [max(b["ci_hi"] - o, 0.0) for o, b in zip(y, bins)]]
                ax.errorbar([b["mean_p"] for b in bins], y, yerr=err, fmt="o", ms=4, capsize=2,
                            color="C0", alpha=1.0 if big else 0.3, lw=1)
            gap = lv.get("max_reliability_gap")
            ax.text(0.03, 0.97, f"Brier {lv.get('brier', float('nan')):.3f}"
                    + ("" if gap is None else f"\ngap {gap:.3f}"),
                    transform=ax.transAxes, va="top", fontsize=7)
            ax.set(xlim=(0, 1), ylim=(0, 1))
            ax.grid(alpha=0.3)
            if row == 0:
                ax.set_title(name, fontsize=8)
            if row == len(levels) - 1:
                ax.set_xlabel("predicted P(LoS)", fontsize=8)
            if col == 0:
                ax.set_ylabel(f"{level}\nobserved frequency", fontsize=8)
    fig.suptitle("Conflict reliability per model (95 % Wilson intervals; faded: bins of < 30 "
                 "pairs)", fontsize=10)
    fig.tight_layout()
    io.save_figure(fig, out_dir / "figures" / "extra_conflict_reliability.png")
    plt.close(fig)
