"""The evaluate stage's work: every model on the test and OOD splits, tables, figures, report.

Models are loaded from their folders (``models/pinn`` and ``models/baselines/<name>``) through
the one ``Predictor`` interface, so no model gets special treatment. Every model must have been
trained with the scaler of the data it is evaluated on (checked by hash).
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pandas as pd

from uam_pinn import evaluate, figures, io, rollout
from uam_pinn.data.scaler import MinMaxScaler
from uam_pinn.data.schema import FORCES_MOMENTS, STATE_DOTS, STATES
from uam_pinn.data.validate import check_finite, open_segments
from uam_pinn.models.predictor import Predictor, load_predictor
from uam_pinn.models.store import sha256_file
from uam_pinn.vehicle import LiftCruiseVehicle

#: Table order; the first three are the paper's models.
MODEL_ORDER = ("pinn", "physics_free", "standard_nn", "gmr", "persistence", "constant_velocity")
BASELINES = MODEL_ORDER[1:]
SPLITS = ("test", "ood")


@dataclass(frozen=True)
class EvalSettings:
    stride: int
    rollout_segments: int
    horizons_s: list[float]
    levels: list[float]
    dt_s: float


def load_models(models_dir: Path, scaler_path: Path) -> dict[str, Predictor]:
    """PINN from ``models_dir/pinn``, baselines from ``models_dir/baselines/<name>``."""
    scaler_sha = sha256_file(scaler_path)
    folders = {"pinn": models_dir / "pinn", **{b: models_dir / "baselines" / b for b in BASELINES}}
    models = {}
    for name, folder in folders.items():
        if not folder.is_dir():
            raise ValueError(f"{folder}: model folder not found (run train_pinn / train_baselines)")
        model = load_predictor(folder)
        trained_with = getattr(model, "config", {}).get("scaler_sha256")
        if trained_with is not None and trained_with != scaler_sha:
            raise ValueError(f"{folder}: trained with another scaler.json (sha256 "
                             f"{trained_with[:12]}..., data has {scaler_sha[:12]}...); retrain or "
                             "evaluate on the data it was trained on")
        if hasattr(model, "centre") and hasattr(model, "half_range"):  # GMR: no hash stored,
            _check_scaled_by(folder, model, scaler_path)  # its scaler arrays are compared
        models[name] = model
    horizons = {m.horizon_steps for m in models.values()}
    if len(horizons) > 1:
        each = ", ".join(f"{folders[n]} {m.horizon_steps}" for n, m in models.items())
        raise ValueError(f"models have different horizons (model.horizon_steps: {each}); "
                         "retrain them with one model.horizon_steps")
    for name in ("physics_free", "standard_nn"):
        _check_same_training(folders["pinn"], models["pinn"], folders[name], models[name])
    return models


def _check_scaled_by(folder: Path, model: Predictor, scaler_path: Path) -> None:
    """Refuse a model whose own min-max scaler is not the one in ``scaler_path``."""
    scaler = MinMaxScaler.load(scaler_path)
    try:
        cols = [scaler.columns.index(s) for s in STATES]
    except ValueError:
        raise ValueError(f"{scaler_path}: must hold the columns {', '.join(STATES)}") from None
    centre, half = scaler.centre[cols], scaler.half_range[cols]
    tol = 1e-5 * (half + np.abs(centre))  # the model keeps them as float32 (eps 6e-8)
    for ours, theirs in ((centre, model.centre), (half, model.half_range)):
        if np.shape(theirs) != ours.shape or np.any(np.abs(theirs - ours) > tol):
            raise ValueError(f"{folder}: trained with another scaler.json (its min-max "
                             f"statistics differ from {scaler_path}); retrain or evaluate on the "
                             "data it was trained on")


#: What the PINN and its network baselines must share for the comparison to be fair
#: (fit.pinn_spec / physics_free_spec / standard_nn_spec): params key -> path in config.json.
SHARED_TRAINING = {"model.hidden": ("model", "hidden"), "model.activation": ("model", "activation"),
                   "model.target": ("model", "target"), "train.epochs": ("train", "epochs"),
                   "train.lr": ("train", "lr"), "train.batch_size": ("train", "batch_size"),
                   "train.stride": ("stride",), "train.n_segments": ("n_segments",),
                   "base.seed": ("train", "seed"), "base.dt_s": ("train", "dt_s")}


def _config_value(config: dict, path: tuple[str, ...]) -> object:
    node: object = config
    for part in path:
        node = node.get(part) if isinstance(node, dict) else None
    return node


def _check_same_training(ref_dir: Path, ref: Predictor, folder: Path, model: Predictor) -> None:
    """Refuse a network baseline trained with other model/train params than the PINN."""
    ref_cfg, cfg = getattr(ref, "config", {}), getattr(model, "config", {})
    for key, path in SHARED_TRAINING.items():
        ours, theirs = _config_value(ref_cfg, path), _config_value(cfg, path)
        if ours != theirs:
            raise ValueError(f"{folder}: trained with {key} = {theirs!r}, {ref_dir} with "
                             f"{ours!r}; every network must be trained with the same params "
                             "(rerun train_pinn and train_baselines)")


def read_split(path: Path) -> pd.DataFrame:
    """A test/OOD split with the columns evaluation reads; every number in them finite."""
    pf = open_segments(path, evaluate.EVAL_COLUMNS)
    table = pf.read(columns=list(evaluate.EVAL_COLUMNS))
    # States, derivatives and forces all enter the metrics (the physics residual uses the
    # last two): a NaN in any of them would turn a model's scores into NaN without a word.
    check_finite(table, path, STATES + STATE_DOTS + FORCES_MOMENTS)
    return table.to_pandas()


def _save(fig, path: Path) -> None:
    import matplotlib.pyplot as plt

    io.save_figure(fig, path)
    plt.close(fig)


def _median_index(values: np.ndarray) -> int:
    order = np.argsort(values, kind="stable")
    return int(order[(len(order) - 1) // 2])


def run(models: dict[str, Predictor], data_dir: Path, out: Path, cfg: EvalSettings) -> dict:
    """Evaluate every model on each split; write tables, plot data and figures under ``out``."""
    # Every input is checked before the first model is evaluated (and long before any output).
    for name, model in models.items():
        trained_dt = _config_value(getattr(model, "config", {}), ("train", "dt_s"))
        trained_dt = getattr(model, "dt_s", trained_dt)  # constant velocity keeps its own
        if trained_dt is not None and not np.isclose(trained_dt, cfg.dt_s, rtol=1e-9, atol=0.0):
            raise ValueError(f"base.dt_s = {cfg.dt_s!r}: {name} was trained with base.dt_s = "
                             f"{trained_dt!r}; evaluate with the dt_s of its training data")
    frames = {split: read_split(data_dir / f"{split}.parquet") for split in SPLITS}
    scaler = MinMaxScaler.load(data_dir / "scaler.json")
    half = scaler.half_range[[scaler.columns.index(s) for s in STATES]]
    deriv_std = np.array([scaler.extra["derivative_std"][d] for d in STATE_DOTS])
    body = LiftCruiseVehicle().body
    horizon = next(iter(models.values())).horizon_steps
    results: dict = {"config": {"horizon_steps": horizon, "dt_s": cfg.dt_s, "stride": cfg.stride,
                                "members": models["pinn"].n_members,
                                "target": models["pinn"].config["model"]["target"],
                                "lambda": models["pinn"].config.get("lambda"),
                                "optimizer": "Adam",
                                "lr": models["pinn"].config["train"]["lr"],
                                "epochs": models["pinn"].config["train"]["epochs"],
                                "batch_size": models["pinn"].config["train"]["batch_size"],
                                "n_segments": models["pinn"].config.get("n_segments"),
                                "n_train_pairs": models["pinn"].config.get("n_pairs"),
                                "rollout_horizons_s": cfg.horizons_s}}
    keep = {}
    for split in SPLITS:
        df = frames[split]
        pairs = evaluate.eval_pairs(df, horizon, cfg.stride)
        s0, truth, ids, regimes = rollout.segment_starts_and_truth(df, cfg.rollout_segments)
        n_steps = (truth.shape[1] - 1) // horizon
        res = {"n_pairs": len(pairs), "n_segments": int(df["segment_id"].nunique()),
               "n_rollout_segments": len(ids),
               "truth_physics": evaluate.physics_residual(
                   pairs.s_t, pairs.s_next, pairs.sdot_t, pairs.fm_next, horizon * cfg.dt_s,
                   body, deriv_std), "models": {}}
        rolls = {}
        for name, model in models.items():
            metrics, pred = evaluate.evaluate_model(model, pairs, half, deriv_std, body,
                                                    cfg.dt_s, cfg.levels)
            rolls[name] = rollout.rollout(model, s0, n_steps, progress=True)
            metrics["rollout"] = rollout.horizon_metrics(rolls[name], truth, horizon, cfg.dt_s,
                                                         cfg.horizons_s)
            res["models"][name] = metrics
        results[split] = res
        keep[split] = (df, truth, ids, regimes, rolls)
    results["config"]["rollout_segments"] = results["test"]["n_rollout_segments"]
    write_tables(results, out / "tables")
    write_plot_data(results, cfg, out / "plots")
    write_figures(models, keep["test"], horizon, cfg, out / "figures")
    write_summary_figures(results, cfg, out / "figures")
    return results


def _table3_rows(split_res: dict) -> list[dict]:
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
        save(stem, _table3_rows(r), f"One-step prediction, {split} split ({r['n_pairs']} pairs "
             f"from {r['n_segments']} segments); normalised = error / training half-range.")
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
    """Calibration and error-vs-horizon curves (test split) for ``dvc plots``."""
    cal = []
    for name in MODEL_ORDER:
        c = results["test"]["models"].get(name, {}).get("uncertainty", {}).get("combined")
        if c is not None:
            cal += [{"model": name, "nominal": float(k), "observed": v}
                    for k, v in c["calibration"].items()]
    io.write_text(plots / "calibration.csv", pd.DataFrame(cal).to_csv(index=False))
    rows = []
    for name in MODEL_ORDER:
        m = results["test"]["models"].get(name)
        if m is not None:
            rows += [{"model": name, "horizon_s": float(h), "median_position_error_ft": e}
                     for h, e in m["rollout"]["position_error_ft_median"].items()]
    io.write_text(plots / "error_vs_horizon.csv", pd.DataFrame(rows).to_csv(index=False))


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
                              f"Fig. 3: recorded vs PINN rollout path ({rule})")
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


def finite_or_none(obj):
    """JSON-safe copy: NaN/inf (e.g. a diverged rollout) become null."""
    if isinstance(obj, dict):
        return {k: finite_or_none(v) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return [finite_or_none(v) for v in obj]
    if isinstance(obj, (float, np.floating)):
        return float(obj) if np.isfinite(obj) else None
    if isinstance(obj, np.integer):
        return int(obj)
    return obj


def save_metrics(results: dict, path: Path) -> None:
    io.write_json(path, finite_or_none(results))
