"""The forecaster ablation table (``reports/tables/extra_forecast_ablation.md``), drawn from the
summary dict that ``benchmarks/forecast_ablation.py`` writes beside it (JSON).

Summary: ``{"horizons_s": [...], "rows": [{"name", "description", "seeds": [..],
"per_seed": [{"median_ft": {h: x}, "coverage_5s": [n, e, d], "diverged": k, "train_s": s,
optional "force_r2_test": {"X": r2, ..., "mean": r2}}], "source", optional "provenance"}],
"limited_data": [{"model", "vs", "ratio_5s": [estimate, lo, hi], "seeds", "verdict",
"reason"}], "provenance": {...}}``. Each cell shows the mean over seeds and, with more than
one seed, the [min, max] across them. A row trained at another commit than the table's says so.
"""

from __future__ import annotations

import math

TABLE_HORIZONS = ("1", "5", "10", "15")


def _num(x: float | None) -> str:
    if x is None or not math.isfinite(x):
        return "diverged"
    return f"{x:.3g}" if abs(x) < 1e5 else f"{x:.2e}"


def _cell(values: list[float | None]) -> str:
    vals = [v if v is not None else math.inf for v in values]
    if not vals:
        return "n/a"
    mean = sum(vals) / len(vals)
    if len(vals) == 1:
        return _num(mean)
    return f"{_num(mean)} [{_num(min(vals))}, {_num(max(vals))}]"


def markdown(summary: dict) -> str:
    """The Markdown table, one row per variant (see the module docstring)."""
    hs = [h for h in TABLE_HORIZONS if h in {f"{x:g}" for x in summary["horizons_s"]}]
    head = (["variant", "what changes"] + [f"median error {h} s (ft)" for h in hs]
            + ["95 % coverage N/E/D at 5 s", "diverged", "seeds"])
    lines = ["| " + " | ".join(head) + " |", "|" + "---|" * len(head)]
    for row in summary["rows"]:
        per = row.get("per_seed") or []
        if not per:
            cells = ["not built"] * len(hs) + ["n/a", "n/a", "-"]
        else:
            cells = [_cell([p["median_ft"].get(h) for p in per]) for h in hs]
            cov = [p.get("coverage_5s") for p in per if p.get("coverage_5s")]
            cells.append("/".join(f"{sum(c[i] for c in cov) / len(cov):.2f}" for i in range(3))
                         if cov else "n/a")
            cells.append(_cell([float(p["diverged"]) for p in per]).replace(".0", ""))
            cells.append(",".join(str(s) for s in row["seeds"]))
        lines.append("| " + " | ".join([row["name"], row["description"], *cells]) + " |")
    prov = summary.get("provenance", {})
    other = [f"{r['name']} ({r['provenance'].get('commit', '?')}, {r['provenance'].get('when', '?')})"
             for r in summary["rows"] if r.get("provenance") and
             r["provenance"].get("commit") != prov.get("commit")]
    r2 = [(r["name"], p["force_r2_test"]) for r in summary["rows"]
          for p in (r.get("per_seed") or [])[:1] if p.get("force_r2_test")]
    extra = []
    if other:
        extra += ["", "Rows trained at another commit (the same data): " + "; ".join(other) + "."]
    if r2:
        extra += ["", "Grey-box force R2 on the test split (member-mean forces from the measured "
                  "history vs the recorded forces averaged over the next step; seed 0): "
                  + "; ".join(f"{n}: " + ", ".join(f"{k} {v:.2f}" for k, v in d.items())
                              for n, d in r2) + "."]
    lim = summary.get("limited_data") or []
    if lim:
        extra += ["", "Does physics help under limited data? Ratio of median 5 s errors, "
                  "physics variant / forecaster, both on the same training segments, paired "
                  "bootstrap 95 % interval over test segments with the seeds pooled; the target "
                  "is a reduction of at least 20 % (ratio <= 0.8 over the whole interval).", "",
                  "| model | vs | ratio at 5 s [95 %] | seeds | verdict |", "|---|---|---|---|---|"]
        extra += [f"| {d['model']} | {d['vs']} | {_num(d['ratio_5s'][0])} [{_num(d['ratio_5s'][1])}, "
                  f"{_num(d['ratio_5s'][2])}] | {d['seeds']} | {d['verdict']}: {d['reason']} |"
                  for d in lim]
    notes = [
        "# Forecaster ablation (test split, against the truth)",
        "",
        "From the paper's PINN to our forecaster one ingredient at a time, each variant trained "
        "with the forecaster's defaults except the change named, scored by the forecast "
        "protocol on the test split (the same origins as `forecast.md`). Cells: mean over the "
        "training seeds, [min, max] across them. "
        f"Built by `python benchmarks/forecast_ablation.py` ({prov.get('when', '?')}, "
        f"commit {prov.get('commit', '?')}, test data md5 {prov.get('test_md5', '?')}).",
        "",
        *lines,
        *extra,
        "",
    ]
    return "\n".join(notes)
