"""DVC stage `sync_tracking` (always runs, last): the MLflow store level with `dvc.lock`.

    python stages/sync_tracking.py --params params.yaml

DVC skips stages whose dependencies are unchanged, so on a fresh clone, a partial rerun or a
`dvc pull`ed workspace the tracking DB can lack their runs and the registry the model. This
stage logs a run, tagged `restored=true`, for each stage of `dvc.lock` whose run for the
current dependency hashes is missing (params from the lock, metrics and report files from the
committed outputs), and re-runs `register` when the registry lacks the current model or a
champion (registration is idempotent: the same files reuse their version). When nothing is
missing it logs nothing, so a second `dvc repro` adds no runs and no versions.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

from uam_pinn.pipeline import tracking
from uam_pinn.pipeline.params import load_params
from uam_pinn.pipeline.stage import exit_process, run_cli
from uam_pinn.pipeline.tracking import restore

STAGE = "sync_tracking"


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawTextHelpFormatter)
    ap.add_argument("--params", required=True, type=Path)
    args = ap.parse_args(argv)
    params = load_params(args.params)
    uri = tracking.tracking_uri()
    try:
        tracking.check_tracking(uri)
    except tracking.TrackingUnavailable as exc:
        if params.tracking.required:
            raise tracking.TrackingUnavailable(f"{exc}; tracking.required is true") from None
        print(f"warning: {exc}; tracking store not synchronised", file=sys.stderr)
        return 0
    done = restore.sync(Path.cwd(), uri, self_stage=STAGE)
    restored = ", ".join(done["restored"]) or "none"
    print(f"tracking: runs restored from committed outputs: {restored}; model "
          f"{'re-registered' if done['registered'] else 'already registered'}")
    return 0


if __name__ == "__main__":
    exit_process(run_cli(main))
