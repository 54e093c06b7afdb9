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
    levels = list(next(iter(summary["models"].values())))
    fig, axes = plt.subplots(1, len(levels), figsize=(5 * len(levels), 4.5), squeeze=False)
    for ax, level in zip(axes[0], levels):
        ax.plot([0, 1], [0, 1], "k:", lw=1)
        for name, lv in summary["models"].items():
            bins = [b for b in lv[level]["reliability"] if b["count"] > 0]
            x = [b["mean_p"] for b in bins]
            y = [b["observed"] for b in bins]
            err = [[max(o - b["ci_lo"], 0.0) for o, b in zip(y, bins)],
                   [max(b["ci_hi"] - o, 0.0) for o, b in zip(y, bins)]]
            ax.errorbar(x, y, yerr=err, marker="o", capsize=3, label=name)
        ax.set(xlim=(0, 1), ylim=(0, 1), xlabel="predicted P(loss of separation)",
               ylabel="observed frequency (95 % Wilson)", title=f"minimum {level}")
        ax.legend(fontsize=8)
    fig.tight_layout()
    io.save_figure(fig, out_dir / "figures" / "extra_conflict_reliability.png")
    plt.close(fig)
