"""The evaluate stage's work: every model on the test and OOD splits, returned as results.

Models are loaded from their folders (``models/pinn`` and ``models/baselines/<name>``) through
the one ``Predictor`` interface, so no model gets special treatment. Every model must have been
trained with the scaler of the data it is evaluated on (checked by hash).
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pandas as pd

from uam_pinn import io
from uam_pinn.data.scaler import MinMaxScaler
from uam_pinn.data.schema import FORCES_MOMENTS, STATE_DOTS, STATES
from uam_pinn.data.validate import check_finite, open_segments
from uam_pinn.evaluation import onestep as evaluate
from uam_pinn.evaluation import rollout
from uam_pinn.models.loading import load_predictor
from uam_pinn.models.predictor import Predictor
from uam_pinn.models.store import sha256_file
from uam_pinn.sim.vehicle import LiftCruiseVehicle

#: Table order; the first three are the paper's models.
MODEL_ORDER = ("pinn", "physics_free", "standard_nn", "gmr", "persistence", "constant_velocity")
BASELINES = MODEL_ORDER[1:]
SPLITS = ("test", "ood")


@dataclass(frozen=True, kw_only=True)
class EvalResult:
    """What ``run`` returns: the metrics (``evaluate.json``) and the test split's rollouts.

    ``test_rollouts`` is (test DataFrame, truth (S, T, 12), segment ids, regimes,
    {model: Rollout}) for the figures that show trajectories.
    """

    metrics: dict
    test_rollouts: tuple
    horizon_steps: int


@dataclass(frozen=True, kw_only=True)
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


#: config.json fields in which the PINN's network baselines differ from it by design (the
#: physics-free ensemble: lambda 0; the standard NN: one mean-only member trained with MSE).
#: Everything else a network's config.json records under ``model`` and ``train``, its
#: ``stride`` and ``n_segments``, must be the PINN's for the comparison to be fair.
DIFFERS_BY_DESIGN = frozenset({"model.variance_head", "train.lam", "train.data_loss",
                               "train.bootstrap"})


def _training_fields(config: dict) -> dict[str, object]:
    """A network's config.json as ``{"model.hidden": ..., "train.lr": ..., "stride": ...}``."""
    out: dict[str, object] = {}
    for section in ("model", "train"):
        for key, value in (config.get(section) or {}).items():
            out[f"{section}.{key}"] = value
    for key in ("stride", "n_segments"):
        out[key] = config.get(key)
    return {k: v for k, v in out.items() if k not in DIFFERS_BY_DESIGN}


def _config_value(config: dict, path: tuple[str, ...]) -> object:
    node: object = config
    for part in path:
        node = node.get(part) if isinstance(node, dict) else None
    return node


def _check_same_training(ref_dir: Path, ref: Predictor, folder: Path, model: Predictor) -> None:
    """Refuse a network baseline trained with other model/train settings than the PINN."""
    ours = _training_fields(getattr(ref, "config", {}))
    theirs = _training_fields(getattr(model, "config", {}))
    for key in sorted(ours.keys() | theirs.keys()):
        if ours.get(key) != theirs.get(key):
            raise ValueError(f"{folder}: trained with {key} = {theirs.get(key)!r} (config.json), "
                             f"{ref_dir} with {ours.get(key)!r}; every network must be trained "
                             "with the same params (rerun train_pinn and train_baselines)")


def read_split(path: Path) -> pd.DataFrame:
    """A test/OOD split with the columns evaluation reads; every number in them finite."""
    pf = open_segments(path, evaluate.EVAL_COLUMNS)
    table = pf.read(columns=list(evaluate.EVAL_COLUMNS))
    # States, derivatives and forces all enter the metrics (the physics residual uses the
    # last two): a NaN in any of them would turn a model's scores into NaN without a word.
    check_finite(table, path, STATES + STATE_DOTS + FORCES_MOMENTS)
    return table.to_pandas()


def run(models: dict[str, Predictor], data_dir: Path, cfg: EvalSettings) -> EvalResult:
    """Evaluate every model on each split; the tables and figures are drawn from the result by
    ``uam_pinn.reporting.evaluation``."""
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
    return EvalResult(metrics=results, test_rollouts=keep["test"], horizon_steps=horizon)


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
