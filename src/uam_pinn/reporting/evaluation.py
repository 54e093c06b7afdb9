"""Tables, plot data and figures of an evaluation run (``uam_pinn.evaluation.suite.run``).

Evaluation returns results; this module draws them: Table 3 and the extra tables, the plot CSVs
for ``dvc plots``, Figs. 3-7 and 9 from the test rollouts, calibration and error vs horizon.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pandas as pd

from uam_pinn import io
from uam_pinn.evaluation import rollout
from uam_pinn.evaluation.suite import MODEL_ORDER, SPLITS, EvalResult, EvalSettings
from uam_pinn.models.predictor import Predictor
from uam_pinn.reporting import figures
from uam_pinn.reporting.paper import PAPER, TABLE3_SCALE


def write_outputs(result: EvalResult, models: dict[str, Predictor], cfg: EvalSettings,
                  out: Path) -> None:
    """Every table, plot file and figure of ``result`` under ``out`` (tables/, plots/,
    figures/)."""
    write_tables(result.metrics, out / "tables")
    write_plot_data(result.metrics, cfg, out / "plots")
    write_figures(models, result.test_rollouts, result.horizon_steps, cfg, out / "figures")
    write_summary_figures(result.metrics, cfg, out / "figures")


def _save(fig, path: Path) -> None:
    import matplotlib.pyplot as plt

    io.save_figure(fig, path)
    plt.close(fig)


def _median_index(values: np.ndarray) -> int:
    order = np.argsort(values, kind="stable")
    return int(order[(len(order) - 1) // 2])


def _table3_rows(split_res: dict, paper: bool = False) -> list[dict]:
    """Table 3 rows; with ``paper``, the paper's MSE / RMSE / MAE beside ours (test split)."""
    rows = []
    for name in MODEL_ORDER:
        m = split_res["models"].get(name)
        if m is None:
            continue
        p = m["point"]
        rows.append({"model": name, "MSE (norm.)": p["mse_n"], "RMSE (norm.)": p["rmse_n"],
                     "MAE (norm.)": p["mae_n"], "position error mean (ft)": p["position_error_ft_mean"],
                     "EoM residual RMS trans": m["physics"]["rms_trans"],
                     "EoM residual RMS rot": m["physics"]["rms_rot"],
                     "predict time (us/sample)": m["predict_us_per_sample"]})
        if paper:
            theirs = PAPER["table3"].get(name)
            rows[-1]["paper MSE / RMSE / MAE"] = (
                " / ".join(f"{theirs[k]:g}" for k in ("mse_n", "rmse_n", "mae_n"))
                if theirs else "not in the paper")
    return rows


def write_tables(results: dict, tables: Path) -> None:
    """table3 (test) and the extra tables as Markdown + CSV."""
    def save(stem: str, rows: list[dict], note: str) -> None:
        frame = pd.DataFrame(rows)
        io.write_text(tables / f"{stem}.csv", frame.to_csv(index=False))
        io.write_text(tables / f"{stem}.md", f"{note}\n\n{frame.to_markdown(index=False, floatfmt='.4g')}\n")

    for split in SPLITS:
        r = results[split]
        stem = "table3" if split == "test" else "extra_table3_ood"
        save(stem, _table3_rows(r, paper=split == "test"),
             f"One-step prediction, {split} split ({r['n_pairs']} pairs from {r['n_segments']} "
             "segments), scored against the truth; normalised = error / training half-range."
             + (f" {TABLE3_SCALE}" if split == "test" else ""))
        unc, per_state, roll = [], [], []
        for name in MODEL_ORDER:
            m = r["models"].get(name)
            if m is None:
                continue
            for kind, s in m.get("uncertainty", {}).items():
                unc.append({"model": name, "variance": kind, "NLL (norm.)": s["nll_n"],
                            "CRPS (norm.)": s["crps_n"], "95% coverage": s["coverage_95"],
                            "95% width (norm.)": s["width_95_n"],
                            "Spearman(sigma, |error|)": s["sigma_error_spearman"]})
            for state, v in m["point"]["per_state"].items():
                per_state.append({"model": name, "state": state, "unit": v["unit"],
                                  "RMSE": v["rmse"], "MAE": v["mae"], "RMSE (norm.)": v["rmse_n"]})
            ro = m["rollout"]
            row = {"model": name, "diverged": ro["diverged"]}
            for h, e in ro["position_error_ft_median"].items():
                row[f"median pos. error at {h} s (ft)"] = e
            for h, c in ro.get("band_coverage_95", {}).items():
                row[f"95% band coverage at {h} s"] = c
            roll.append(row)
        sfx = "" if split == "test" else "_ood"
        save(f"extra_uncertainty{sfx}", unc, f"Uncertainty of one-step predictions, {split} split.")
        save(f"extra_per_state{sfx}", per_state, f"Per-state one-step errors, {split} split "
             "(physical units).")
        save(f"extra_rollout{sfx}", roll, f"Rollouts over whole segments, {split} split "
             f"({r['n_rollout_segments']} segments); band = +/- 1.96 std over ensemble members.")


def write_plot_data(results: dict, cfg: EvalSettings, plots: Path) -> None:
    """Calibration and error-vs-horizon curves (test split) for ``dvc plots``: wide files, one
    column per model, so ``dvc plots show`` draws one line per model.

    ``calibration.csv``: ``nominal`` and, per model, observed minus nominal coverage of the
    central interval (0 = calibrated; combined variance). ``error_vs_horizon.csv``:
    ``horizon_s`` and, per model, the median rollout position error (ft; empty where a rollout
    diverged)."""
    cal: dict[str, dict[float, float]] = {}
    err: dict[str, dict[float, float]] = {}
    for name in MODEL_ORDER:
        m = results["test"]["models"].get(name)
        if m is None:
            continue
        c = m.get("uncertainty", {}).get("combined")
        if c is not None:
            cal[name] = {float(k): v - float(k) for k, v in c["calibration"].items()}
        err[name] = {float(h): e for h, e in m["rollout"]["position_error_ft_median"].items()}
    for file, index, columns in (("calibration.csv", "nominal", cal),
                                 ("error_vs_horizon.csv", "horizon_s", err)):
        table = pd.DataFrame(columns).sort_index()
        table.index.name = index
        io.write_text(plots / file, table.reset_index().to_csv(index=False))


def write_figures(models: dict[str, Predictor], test: tuple, horizon: int, cfg: EvalSettings,
                  fig_dir: Path) -> None:
    """Figs. 3-7, 9, 10 on the median-error test segment of each regime (by the PINN's
    final rollout position error), plus calibration and error-vs-horizon."""
    df, truth, ids, regimes, rolls = test
    final = rollout.final_position_error(rolls["pinn"], truth, horizon)
    chosen = {r: int(np.flatnonzero(regimes == r)[_median_index(final[regimes == r])])
              for r in dict.fromkeys(regimes)}
    k_idx = np.arange(rolls["pinn"].mean.shape[1]) * horizon
    t = k_idx * cfg.dt_s
    rule = "median PINN rollout error segment per regime"

    def path(name: str, i: int) -> np.ndarray:
        return rolls[name].mean[i, :, :3]

    fig = figures.fig03_paths({r: (truth[i, k_idx, :3], {"pinn": path("pinn", i)})
                               for r, i in chosen.items()},
                              f"Fig. 3: recorded vs PINN rollout path ({rule})", t=t)
    _save(fig, fig_dir / "fig03_paths.png")
    fig = figures.fig_xyz_time({r: (t, truth[i, k_idx, :3], {"pinn": path("pinn", i)})
                                for r, i in chosen.items()},
                               f"Fig. 4: X, Y, Z of the PINN rollout vs recorded ({rule})")
    _save(fig, fig_dir / "fig04_xyz.png")
    fig = figures.fig_xyz_time(
        {r: (t, truth[i, k_idx, :3], {n: path(n, i) for n in ("standard_nn", "gmr", "pinn")})
         for r, i in chosen.items()}, f"Fig. 10: NN, GMR and PINN rollouts vs recorded ({rule})")
    _save(fig, fig_dir / "fig10_models.png")
    fig = figures.fig09_error_gradient(
        {r: (truth[i, k_idx, :3], np.abs(path("pinn", i) - truth[i, k_idx, :3]))
         for r, i in chosen.items()}, f"Fig. 9: PINN rollout absolute error along the track ({rule})")
    _save(fig, fig_dir / "fig09_error_gradient.png")

    pinn = models["pinn"]
    bands = {}
    for r, i in chosen.items():
        seg = truth[i]
        pred = pinn.predict(seg[:-horizon])
        tt = np.arange(len(seg) - horizon) * cfg.dt_s + horizon * cfg.dt_s
        bands[r] = (tt, pred.mean[:, :3] - seg[horizon:, :3], pred)
    for num, kind in ((5, "epistemic"), (6, "aleatoric"), (7, "combined")):
        var = {"epistemic": lambda p: p.epistemic_var, "aleatoric": lambda p: p.aleatoric_var,
               "combined": lambda p: p.total_var}[kind]
        fig = figures.fig_bands({r: (tt, err, np.sqrt(var(p)[:, :3])) for r, (tt, err, p)
                                 in bands.items()}, kind,
                                f"Fig. {num}: PINN one-step error and 95% {kind} band ({rule})")
        _save(fig, fig_dir / f"fig0{num}_{kind}.png")


def write_summary_figures(results: dict, cfg: EvalSettings, fig_dir: Path) -> None:
    """Calibration curve and error vs horizon from the metrics alone."""
    test = results["test"]["models"]
    obs = {n: [test[n]["uncertainty"]["combined"]["calibration"][f"{lv:g}"] for lv in cfg.levels]
           for n in MODEL_ORDER if "uncertainty" in test.get(n, {})}
    _save(figures.calibration(cfg.levels, obs, "Calibration of one-step predictions "
                                       "(test split, combined variance)"),
                   fig_dir / "extra_calibration.png")
    errs = {}
    hs = None
    for n in MODEL_ORDER:
        if n in test:
            med = test[n]["rollout"]["position_error_ft_median"]
            hs = [float(h) for h in med]
            errs[n] = list(med.values())
    _save(figures.error_vs_horizon(hs or [], errs, "Rollout position error vs horizon "
                                            "(test split, median over segments)"),
                   fig_dir / "extra_error_vs_horizon.png")


