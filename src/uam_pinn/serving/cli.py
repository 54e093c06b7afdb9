"""``uam-pinn`` command line: predictions from a trained model.

    uam-pinn predict --model URI_OR_DIR --input states.parquet --output predictions.parquet
    uam-pinn predict --model URI_OR_DIR --input states.parquet --output traj.parquet --rollout 5

Input: a Parquet (or CSV) table with the 12 state columns (x y z u v w p q r phi theta psi;
ft, ft/s, rad/s, rad). One-step output: per state ``<s>_mean`` and ``<s>_sigma_{epistemic,
aleatoric,combined}``. ``--rollout SECONDS``: from each input row, the model's own recursive
trajectory (columns ``row``, ``t``, ``<s>_mean``, ``<s>_band_sigma`` = std over ensemble
members, the rollout band's half-width / 1.96).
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
    try:
        model = load_ensemble(model_ref)
    except Exception as err:  # noqa: BLE001 - MLflow's own errors (unknown model, alias, run)
        if not type(err).__module__.startswith("mlflow"):
            raise
        first = (str(err).strip().splitlines() or [type(err).__name__])[0][:200]
        raise ValueError(f"{model_ref}: cannot load the model from MLflow ({first}); give a "
                         "model folder or an existing models:/NAME@ALIAS or models:/NAME/VERSION "
                         "URI") from None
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
    s = sub.add_parser("serve", help="HTTP scoring server with request limits "
                       "(uam_pinn.serving.server)")
    s.add_argument("--model", required=True, help="model folder or MLflow URI")
    s.add_argument("--host", default="127.0.0.1")
    s.add_argument("--port", type=int, default=5001)
    s.add_argument("--max-request-bytes", type=int, default=None,
                   help="larger request bodies get HTTP 413 (default 1000000)")
    s.add_argument("--allow-extra-columns", action="store_true",
                   help="drop request columns other than the 12 states instead of HTTP 400")
    args = ap.parse_args(argv)
    try:
        if args.command == "serve":
            from uam_pinn.serving.server import DEFAULT_MAX_REQUEST_BYTES, serve

            limit = args.max_request_bytes or DEFAULT_MAX_REQUEST_BYTES
            if args.max_request_bytes is not None and args.max_request_bytes <= 0:
                raise ValueError(f"--max-request-bytes {args.max_request_bytes}: must be a "
                                 "positive whole number of bytes")
            return serve(args.model, args.host, args.port, limit, args.allow_extra_columns)
        rows = predict(args.model, args.input, args.output, args.rollout, args.dt_s)
    except (ValueError, OSError) as err:
        print(f"error: {err}", file=sys.stderr)
        return 2
    print(f"wrote {rows} rows to {args.output}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
