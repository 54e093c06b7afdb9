"""DVC stage `register`: the PINN ensemble and the forecaster as MLflow pyfunc models,
registered as `uam-pinn-ensemble` and `uam-pinn-forecaster`; each one's `champion` alias moves
only when the new test score beats its champion's (the ensemble: test NLL; the forecaster: test
CRPS of the position at 5 s).

    python stages/register.py --params params.yaml --data-dir data/processed --model-dir models/pinn
        --evaluation reports/metrics/evaluate.json --forecaster-dir models/forecaster
        --forecast reports/metrics/forecast.json --out reports/metrics/register.json

Serve a champion with
`mlflow models serve -m models:/uam-pinn-ensemble@champion --env-manager local -h 127.0.0.1`
(or `models:/uam-pinn-forecaster@champion`). A logged model carries the package's source and
pinned requirements, so `--env-manager virtualenv` also serves it, in a fresh environment built
from those pins (minutes the first time). Each newly logged model has its deciding test metric
linked to it (the model's page in MLflow; `mlflow.get_logged_model(model_id).metrics`).
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

from uam_pinn import io
from uam_pinn.data.schema import STATES
from uam_pinn.data.validate import open_segments
from uam_pinn.models.forecaster import load_forecaster
from uam_pinn.models.loading import load_predictor
from uam_pinn.pipeline import headline, tracking
from uam_pinn.pipeline.params import load_params
from uam_pinn.pipeline.stage import exit_process, run_cli
from uam_pinn.serving import forecasts
from uam_pinn.serving import registry as serving


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawTextHelpFormatter)
    ap.add_argument("--params", required=True, type=Path)
    ap.add_argument("--data-dir", required=True, type=Path)
    ap.add_argument("--model-dir", required=True, type=Path)
    ap.add_argument("--evaluation", required=True, type=Path)
    ap.add_argument("--forecaster-dir", type=Path, default=None,
                    help="the forecaster's folder (registered as uam-pinn-forecaster)")
    ap.add_argument("--forecast", type=Path, default=None,
                    help="reports/metrics/forecast.json (the forecaster's deciding score)")
    ap.add_argument("--out", required=True, type=Path)
    ap.add_argument("--restored", action="store_true",
                    help="tag the run as restored (the sync_tracking stage re-registering a "
                         "model whose register run is missing from the tracking DB)")
    args = ap.parse_args(argv)
    params = load_params(args.params)
    if (args.forecaster_dir is None) != (args.forecast is None):
        raise ValueError("--forecaster-dir and --forecast: give both or neither")
    load_predictor(args.model_dir)  # refuse a broken model before anything is logged
    score = tracking.flatten_metrics(json.loads(args.evaluation.read_text())).get(
        serving.DECIDING_METRIC, float("nan"))
    test_rows = open_segments(args.data_dir / "test.parquet", ("segment_id", *STATES)
                              ).read_row_group(0, columns=["segment_id", *STATES]).to_pandas()
    test_rows = test_rows[test_rows["segment_id"] == test_rows["segment_id"].iloc[0]]
    examples = test_rows[list(STATES)].to_numpy()[:2]
    digest = serving.model_digest(args.model_dir)
    forecaster = None
    if args.forecaster_dir is not None:
        n_samples = load_forecaster(args.forecaster_dir).feature.n_samples
        forecaster = {
            "dir": args.forecaster_dir, "digest": serving.model_digest(args.forecaster_dir),
            "score": tracking.flatten_metrics(json.loads(args.forecast.read_text())).get(
                serving.FORECASTER.metric, float("nan")),
            "example": test_rows[list(STATES)].iloc[:n_samples].reset_index(drop=True)}
    with tracking.stage_run("register", {"base": params.base}, tags={
            "model_sha256": digest, **({"restored": "true"} if args.restored else {})},
            required=params.tracking.required) as run:
        if run.run_id is None:  # tracking unreachable and not required: nothing to register
            decision = {"registered_version": None, "promoted": False,
                        "reason": "MLflow tracking unreachable; model not registered"}
        else:
            # The same files are registered once: a rerun reuses their version. Both models
            # are logged before any metric goes to this run (MLflow copies a run's metrics
            # onto each model logged in it later), then each gets its deciding test metric.
            uri = None
            if serving.find_version(run.tracking_uri, digest) is None:
                uri = serving.log_ensemble(run.run_id, run.tracking_uri, args.model_dir, examples)
            f_uri = None if forecaster is None else _log_forecaster(run, forecaster)
            serving.link_metrics(run.tracking_uri, run.run_id, uri,
                                 {serving.DECIDING_METRIC: score})
            if forecaster is not None:
                serving.link_metrics(run.tracking_uri, run.run_id, f_uri,
                                     {serving.FORECASTER.metric: forecaster["score"]})
            decision = serving.register_and_promote(uri, run.tracking_uri, score, run.run_id,
                                                    digest)
            if forecaster is not None:
                decision["forecaster"] = _register_forecaster(run, forecaster, f_uri)
    if forecaster is not None and "forecaster" not in decision:
        decision["forecaster"] = {"registered_version": None, "promoted": False,
                                  "reason": decision["reason"]}
    io.write_json(args.out, decision)
    # --out is reports/metrics/register.json: its headline goes to reports/headline
    headline.write_headline(args.out.parents[1], "register", decision, run)
    print(f"{serving.REGISTERED_NAME}: {decision['reason']}")
    if forecaster is not None:
        print(f"{serving.FORECASTER.name}: {decision['forecaster']['reason']}")
    return 0


def _log_forecaster(run, forecaster: dict) -> str | None:
    """Log the forecaster once per set of files: its models:/ URI, None when registered."""
    if serving.find_version(run.tracking_uri, forecaster["digest"],
                            serving.FORECASTER) is not None:
        return None
    return forecasts.log_forecaster(run.run_id, run.tracking_uri, forecaster["dir"],
                                    forecaster["example"])


def _register_forecaster(run, forecaster: dict, uri: str | None) -> dict:
    """Register the forecaster logged as ``uri`` (None: its files are registered already);
    its champion decision."""
    kind = serving.FORECASTER
    decision = serving.register_and_promote(uri, run.tracking_uri, forecaster["score"],
                                            run.run_id, forecaster["digest"], kind=kind)
    return decision


if __name__ == "__main__":
    exit_process(run_cli(main))
