"""``uam-pinn`` command line: predictions from a trained model.

    uam-pinn predict --model URI_OR_DIR --input states.parquet --output predictions.parquet
    uam-pinn predict --model URI_OR_DIR --input states.parquet --output traj.parquet --rollout 5
    uam-pinn forecast --model URI_OR_DIR --input history.parquet --output out.parquet
        --horizons 1,5,10 [--plan plan.parquet]
    uam-pinn conflict --model cv|imm|DIR --ownship a.parquet --intruder b.parquet --horizon 15

Input: a Parquet (or CSV) table with the 12 state columns (x y z u v w p q r phi theta psi;
ft, ft/s, rad/s, rad). One-step output: per state ``<s>_mean`` and ``<s>_sigma_{epistemic,
aleatoric,combined}``. ``--rollout SECONDS``: from each input row, the model's own recursive
trajectory (columns ``row``, ``t``, ``<s>_mean``, ``<s>_band_sigma`` = std over ensemble
members, the rollout band's half-width / 1.96).

``forecast``: the forecaster (``models/forecaster``, ``models:/uam-pinn-forecaster@champion``)
from measured histories at 200 Hz (``uam_pinn.serving.forecasts``: optional ``history`` and
``t`` columns); one output row per history and horizon with ``<s>_mean`` and
``<s>_sigma_{epistemic,aleatoric,combined}``. The plan model (``models/forecaster_plan``)
also needs ``--plan``: the flight plan (``ref_*`` columns) from each history's last sample on.
"""

from __future__ import annotations

import argparse
import math
import sys
from pathlib import Path

import numpy as np
import pandas as pd


#: Longest rollout accepted (s): far beyond the 20 s windows the models are scored on.
MAX_ROLLOUT_S = 3600.0
#: Most output rows a rollout may write (rows x steps); each holds 25 numbers.
MAX_ROLLOUT_ROWS = 20_000_000
#: Sample step bounds (s), as params ``base.dt_s`` allows.
MAX_DT_S = 0.05


def _positive(name: str, value: float | None, upper: float) -> None:
    """A finite number in (0, upper], or a one-line ValueError naming the option."""
    if value is None:
        return
    if not math.isfinite(value) or value <= 0 or value > upper:
        raise ValueError(f"{name} {value!r}: must be a finite number of seconds in (0, {upper:g}]")


def _read(path: Path) -> pd.DataFrame:
    if not path.exists():
        raise ValueError(f"{path}: input file not found")
    try:
        return pd.read_csv(path) if path.suffix == ".csv" else pd.read_parquet(path)
    except Exception as err:  # noqa: BLE001 - any reader failure is a bad input file
        raise ValueError(f"{path}: not a readable {'CSV' if path.suffix == '.csv' else 'Parquet'} "
                         f"file ({str(err).splitlines()[0][:120]})") from None


def _write(frame: pd.DataFrame, path: Path) -> None:
    from uam_pinn.io import atomic_path

    with atomic_path(path, suffix=path.suffix) as tmp:
        if path.suffix == ".csv":
            frame.to_csv(tmp, index=False)
        else:
            frame.to_parquet(tmp, index=False)


def _load(loader, model_ref: str, what: str):
    """``loader(model_ref)``, MLflow's own errors (unknown model, alias, run) as one line."""
    try:
        return loader(model_ref)
    except Exception as err:  # noqa: BLE001 - MLflow's exceptions share no narrower base
        if not type(err).__module__.startswith("mlflow"):
            raise
        first = (str(err).strip().splitlines() or [type(err).__name__])[0][:200]
        raise ValueError(f"{model_ref}: cannot load the {what} from MLflow ({first}); give a "
                         f"{what} folder or an existing models:/NAME@ALIAS or "
                         "models:/NAME/VERSION URI") from None


def predict(model_ref: str, input_path: Path, output_path: Path, rollout_s: float | None,
            dt_s: float | None) -> int:
    from uam_pinn.data.schema import STATES
    from uam_pinn.evaluation.rollout import rollout
    from uam_pinn.serving.api import load_ensemble
    from uam_pinn.serving.registry import check_states, prediction_frame

    _positive("--rollout", rollout_s, MAX_ROLLOUT_S)  # before any file is read
    _positive("--dt-s", dt_s, MAX_DT_S)
    try:
        states = check_states(_read(input_path))
    except ValueError as err:  # name the file the user gave, whatever the check found
        raise ValueError(err if str(input_path) in str(err) else f"{input_path}: {err}") from None
    model = _load(load_ensemble, model_ref, "model")
    if rollout_s is None:
        _write(prediction_frame(model.predict(states)), output_path)
        return len(states)
    dt = dt_s or getattr(model, "config", {}).get("train", {}).get("dt_s", 0.005)
    step_s = model.horizon_steps * dt
    n_steps = int(round(rollout_s / step_s))
    if n_steps < 1:
        raise ValueError(f"--rollout {rollout_s}: must be at least one model step ({step_s:g} s)")
    if len(states) * (n_steps + 1) > MAX_ROLLOUT_ROWS:
        raise ValueError(f"--rollout {rollout_s}: {len(states)} input rows x {n_steps + 1} steps "
                         f"exceed {MAX_ROLLOUT_ROWS:,} output rows; shorten the rollout or split "
                         "the input")
    roll = rollout(model, states, n_steps, progress=True)
    n, k = roll.mean.shape[:2]
    out = {"row": np.repeat(np.arange(n), k), "t": np.tile(np.arange(k) * step_s, n)}
    for j, s in enumerate(STATES):
        out[f"{s}_mean"] = roll.mean[:, :, j].ravel()
        out[f"{s}_band_sigma"] = (roll.std[:, :, j].ravel() if roll.std is not None
                                  else np.zeros(n * k))
    _write(pd.DataFrame(out), output_path)
    return n * k


def forecast(model_ref: str, input_path: Path, output_path: Path, horizons: str,
             seed: int = 0, plan_path: Path | None = None) -> int:
    """Per-horizon forecasts of each history in ``input_path`` (with the flight plans in
    ``plan_path`` for the plan model); returns the rows written."""
    from uam_pinn.serving import forecasts
    from uam_pinn.serving.api import load_forecaster

    hz = forecasts.parse_horizons(horizons)  # before any file is read
    frame = _read(input_path)
    model = _load(load_forecaster, model_ref, "forecaster")
    try:
        hist, ids = forecasts.histories_from_table(frame, model.feature.n_samples,
                                                   model.feature.dt_s)
    except ValueError as err:
        raise ValueError(f"{input_path}: {err}") from None
    if model.uses_plan and plan_path is None:
        raise ValueError(f"--model {model_ref}: the plan model needs --plan (a table of "
                         "ref_x ... ref_psi from each history's last sample on)")
    if plan_path is not None and not model.uses_plan:
        raise ValueError(f"--plan {plan_path}: --model {model_ref} was trained without the "
                         "flight plan; leave --plan out")
    plan = None
    if plan_path is not None:
        try:
            plan = forecasts.plans_from_table(_read(plan_path), ids)
        except ValueError as err:
            raise ValueError(f"{plan_path}: {err}") from None
    out = forecasts.answer_frame(model.forecast(hist, hz, flight_plan=plan, seed=seed), ids)
    _write(out, output_path)
    return len(out)


#: Shortest history the conflict command accepts (s): the CV fit window and two IMM updates.
MIN_CONFLICT_HISTORY_S = 1.0


def _history(path: Path) -> tuple[np.ndarray, float]:
    """(T, 12) measured states of one aircraft and its sample step from a table with ``t``."""
    from uam_pinn.data.schema import STATES

    frame = _read(path)
    missing = [c for c in ("t", *STATES) if c not in frame.columns]
    if missing:
        raise ValueError(f"{path}: missing columns {', '.join(missing)} (needs t and the 12 "
                         "states)")
    values = frame[["t", *STATES]].to_numpy(np.float64)
    if not np.all(np.isfinite(values)):
        row = int(np.flatnonzero(~np.all(np.isfinite(values), axis=1))[0])
        raise ValueError(f"{path}: row {row} holds NaN or inf; give finite states")
    t = values[:, 0]
    steps = np.diff(t)
    if len(t) < 3 or np.any(steps <= 0) or np.ptp(steps) > 1e-6 * max(steps.mean(), 1e-9):
        raise ValueError(f"{path}: t must increase in equal steps (a uniformly sampled history)")
    dt = float(steps.mean())
    if dt > MAX_DT_S:
        raise ValueError(f"{path}: sample step {dt:g} s; at most {MAX_DT_S:g} s")
    if t[-1] - t[0] < MIN_CONFLICT_HISTORY_S - 1e-9:
        raise ValueError(f"{path}: history of {t[-1] - t[0]:g} s; need at least "
                         f"{MIN_CONFLICT_HISTORY_S:g} s")
    return values[:, 1:], dt


def _format_of(folder: Path) -> str | None:
    """The ``format`` of a model folder's config.json (None when it has none)."""
    import json

    try:
        return json.loads((folder / "config.json").read_text(encoding="utf-8")).get("format")
    except (OSError, ValueError, AttributeError):
        return None


def conflict(model_ref: str, own_path: Path, intruder_path: Path, horizon_s: float,
             h_min_ft: float, v_min_ft: float, step_s: float = 0.5) -> str:
    """P(loss of separation) of two aircraft from their measured histories; one text line per
    result."""
    from uam_pinn.conflict import evaluate as cf
    from uam_pinn.conflict.probability import loss_of_separation
    from uam_pinn.models import kalman
    from uam_pinn.models.kinematic import GaussianSpread, constant_velocity

    _positive("--horizon", horizon_s, 120.0)
    _positive("--step", step_s, horizon_s)
    for name, v in (("--h-min-ft", h_min_ft), ("--v-min-ft", v_min_ft)):
        if not math.isfinite(v) or v <= 0:
            raise ValueError(f"{name} {v!r}: must be a positive number of feet")
    own, dt_o = _history(own_path)
    intr, dt_i = _history(intruder_path)
    if abs(dt_o - dt_i) > 1e-9:
        raise ValueError(f"{own_path} is sampled every {dt_o:g} s, {intruder_path} every "
                         f"{dt_i:g} s; give both at one rate")
    n = min(len(own), len(intr))
    hist = np.stack([own[-n:], intr[-n:]])
    settings = cf.ConflictSettings(horizon_s=horizon_s, step_s=step_s, dt_s=dt_o,
                                   history_s=(n - 1) * dt_o,
                                   separation=((h_min_ft, v_min_ft),))
    h = settings.horizons_s
    if not h:
        raise ValueError(f"--horizon {horizon_s}: must be at least --step ({step_s:g} s)")
    if model_ref == "cv":
        fc = constant_velocity(hist, dt_o, h, settings.fit_window_s)
        # No validation set at hand: a spread growing with horizon (1 sigma): horizontal
        # 1 ft/s velocity error + 0.05 g unforeseen acceleration, vertical 0.5 ft/s + 0.01 g.
        ht = np.asarray(h)[:, None]
        sig = np.array([1.0, 1.0, 0.5]) * ht + 0.5 * np.array([1.6, 1.6, 0.32]) * ht**2
        fc = GaussianSpread(var=sig**2).apply(fc)
        note = "cv: spread 1 ft/s + 0.05 g horizontal, 0.5 ft/s + 0.01 g vertical (not fitted)"
    elif model_ref == "imm":
        fc = kalman.imm_forecast(hist, dt_o, h)
        note = "imm: default ImmConfig"
    else:
        from uam_pinn.models import forecaster as fcm
        from uam_pinn.models.loading import load_predictor

        path = Path(model_ref)
        if not path.is_dir():
            raise ValueError(f"--model {model_ref}: give cv, imm or a model folder")
        if _format_of(path) == fcm.FORMAT:
            fc = cf.forecast_forecasters(hist, {"model": fcm.load_forecaster(path)},
                                         settings)["model"]
            note = f"{model_ref}: the forecaster's sampled paths"
        else:
            fc = cf.forecast_models(hist, {"model": load_predictor(path)}, settings)["model"]
            note = f"{model_ref}: rolled out"
    if not np.all(np.isfinite(fc.pos_mean)):
        raise ValueError(f"--model {model_ref}: the forecast diverged (non-finite positions)")
    est = loss_of_separation(cf._take(fc, 0), cf._take(fc, 1), times_s=h, h_min_ft=h_min_ft,
                             v_min_ft=v_min_ft, step_s=step_s,
                             own_origin=hist[0:1, -1, 0:3], intruder_origin=hist[1:2, -1, 0:3])
    lo, hi = est.miss_band[0]
    tlo, thi = est.t_cpa_band[0]
    return (f"P(loss of separation {h_min_ft:g} ft / {v_min_ft:g} ft within {horizon_s:g} s) = "
            f"{est.p_los[0]:.3f}\n"
            f"time of closest approach = {est.t_cpa_s[0]:.1f} s (90 % band {tlo:.1f}-{thi:.1f} s)\n"
            f"horizontal miss distance = {est.miss_ft[0]:.0f} ft (90 % band {lo:.0f}-{hi:.0f} ft)"
            f"\nmodel: {note}; {est.n_samples} samples")


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="uam-pinn", description=__doc__,
                                 formatter_class=argparse.RawTextHelpFormatter)
    sub = ap.add_subparsers(dest="command", required=True)
    p = sub.add_parser("predict", help="predict the next state (or a rollout) for each input row")
    p.add_argument("--model", required=True, help="model folder or MLflow URI "
                   "(models:/uam-pinn-ensemble@champion)")
    p.add_argument("--input", required=True, type=Path)
    p.add_argument("--output", required=True, type=Path)
    p.add_argument("--rollout", type=float, default=None, metavar="SECONDS")
    p.add_argument("--dt-s", type=float, default=None, help="sample step (default: the model's)")
    f = sub.add_parser("forecast", help="forecast each measured history at given horizons")
    f.add_argument("--model", required=True, help="forecaster folder or MLflow URI "
                   "(models:/uam-pinn-forecaster@champion)")
    f.add_argument("--input", required=True, type=Path,
                   help="history table: 12 state columns at 200 Hz, oldest first; optional "
                   "history and t columns")
    f.add_argument("--output", required=True, type=Path)
    f.add_argument("--horizons", default="1,5,10", help="seconds, comma-separated")
    f.add_argument("--seed", type=int, default=0, help="seed of the sampled paths")
    f.add_argument("--plan", type=Path, default=None,
                   help="plan model only: ref_* table at 200 Hz from each history's last sample")
    s = sub.add_parser("serve", help="HTTP scoring server with request limits "
                       "(uam_pinn.serving.server)")
    s.add_argument("--model", required=True, help="an ensemble or a forecaster (multi-step or "
                   "direct): model folder or MLflow URI")
    s.add_argument("--host", default="127.0.0.1")
    s.add_argument("--port", type=int, default=5001)
    s.add_argument("--max-request-bytes", type=int, default=None,
                   help="larger request bodies get HTTP 413 (default 1000000)")
    s.add_argument("--allow-extra-columns", action="store_true",
                   help="drop request columns other than the 12 states instead of HTTP 400")
    c = sub.add_parser("conflict", help="probability that two aircraft lose separation")
    c.add_argument("--model", required=True, help="cv, imm or a model folder (the PINN, a "
                   "baseline or the forecaster)")
    c.add_argument("--ownship", required=True, type=Path, help="measured history (t + states)")
    c.add_argument("--intruder", required=True, type=Path)
    c.add_argument("--horizon", type=float, default=15.0, metavar="SECONDS")
    c.add_argument("--h-min-ft", type=float, default=500.0)
    c.add_argument("--v-min-ft", type=float, default=100.0)
    args = ap.parse_args(argv)
    try:
        if args.command == "conflict":
            print(conflict(args.model, args.ownship, args.intruder, args.horizon,
                           args.h_min_ft, args.v_min_ft))
            return 0
        if args.command == "serve":
            from uam_pinn.serving.server import DEFAULT_MAX_REQUEST_BYTES, serve

            limit = args.max_request_bytes or DEFAULT_MAX_REQUEST_BYTES
            if args.max_request_bytes is not None and args.max_request_bytes <= 0:
                raise ValueError(f"--max-request-bytes {args.max_request_bytes}: must be a "
                                 "positive whole number of bytes")
            return serve(args.model, args.host, args.port, limit, args.allow_extra_columns)
        if args.command == "forecast":
            rows = forecast(args.model, args.input, args.output, args.horizons, args.seed,
                            args.plan)
        else:
            rows = predict(args.model, args.input, args.output, args.rollout, args.dt_s)
    except (ValueError, OSError) as err:
        print(f"error: {err}", file=sys.stderr)
        return 2
    print(f"wrote {rows} rows to {args.output}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
