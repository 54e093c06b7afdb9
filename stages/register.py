"""DVC stage `register`: the PINN ensemble as an MLflow pyfunc model, registered as
`uam-pinn-ensemble`; the `champion` alias moves only when the new test NLL beats the champion's.

    python stages/register.py --params params.yaml --data-dir data/processed --model-dir models/pinn
        --evaluation reports/metrics/evaluate.json --out reports/metrics/register.json

Serve the champion with
`mlflow models serve -m models:/uam-pinn-ensemble@champion --env-manager local -h 127.0.0.1`.
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

from uam_pinn import io
from uam_pinn.data.schema import STATES
from uam_pinn.data.validate import open_segments
from uam_pinn.models.loading import load_predictor
from uam_pinn.pipeline import tracking
from uam_pinn.pipeline.params import load_params
from uam_pinn.pipeline.stage import run_cli
from uam_pinn.serving import registry as serving


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawTextHelpFormatter)
    ap.add_argument("--params", required=True, type=Path)
    ap.add_argument("--data-dir", required=True, type=Path)
    ap.add_argument("--model-dir", required=True, type=Path)
    ap.add_argument("--evaluation", required=True, type=Path)
    ap.add_argument("--out", required=True, type=Path)
    ap.add_argument("--restored", action="store_true",
                    help="tag the run as restored (the sync_tracking stage re-registering a "
                         "model whose register run is missing from the tracking DB)")
    args = ap.parse_args(argv)
    params = load_params(args.params)
    load_predictor(args.model_dir)  # refuse a broken model before anything is logged
    score = tracking.flatten_metrics(json.loads(args.evaluation.read_text())).get(
        serving.DECIDING_METRIC, float("nan"))
    examples = open_segments(args.data_dir / "test.parquet", STATES).read_row_group(
        0, columns=list(STATES)).to_pandas().to_numpy()[:2]
    digest = serving.model_digest(args.model_dir)
    with tracking.stage_run("register", {"base": params.base}, tags={
            "model_sha256": digest, **({"restored": "true"} if args.restored else {})},
            required=params.tracking.required) as run:
        if run.run_id is None:  # tracking unreachable and not required: nothing to register
            decision = {"registered_version": None, "promoted": False,
                        "reason": "MLflow tracking unreachable; model not registered"}
        else:
            # The same files are registered once: a rerun reuses their version.
            uri = None
            if serving.find_version(run.tracking_uri, digest) is None:
                uri = serving.log_ensemble(run.run_id, run.tracking_uri, args.model_dir, examples)
            decision = serving.register_and_promote(uri, run.tracking_uri, score, run.run_id,
                                                    digest)
            run.log_metrics({"registered_version": decision["registered_version"],
                             "promoted": float(decision["promoted"])})
    io.write_json(args.out, decision)
    print(f"{serving.REGISTERED_NAME}: {decision['reason']}")
    return 0


if __name__ == "__main__":
    sys.exit(run_cli(main))
