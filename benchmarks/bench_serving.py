"""Serving benchmark: the registered ensemble behind a real `mlflow models serve`, loopback.

    python benchmarks/bench_serving.py [--model models/pinn] [--tiny]

Logs the model folder as the pyfunc model into a throw-away SQLite MLflow DB, registers it as
`uam-pinn-ensemble@champion`, starts `mlflow models serve --env-manager local` on 127.0.0.1 and
measures, after a warm-up: single-state request latency end to end (p50 / p99 over many
sequential requests on one keep-alive connection), and batch throughput (states per second
for requests of 1000 states). The in-process `predict` of one state is measured in the same
run as the reference. `--tiny` uses a small untrained ensemble and few requests (CI).
Results replace the ``serving`` section of reports/benchmarks.md.
"""

from __future__ import annotations

import argparse
import datetime as dt_
import json
import os
import platform
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))
from common import scoring_server, update_section  # noqa: E402

from uam_pinn.data.schema import STATES  # noqa: E402
from uam_pinn.models import store  # noqa: E402
from uam_pinn.models.config import ModelConfig, build_predictor  # noqa: E402
from uam_pinn.models.loading import load_predictor  # noqa: E402
from uam_pinn.models.pinn import Normalisation  # noqa: E402
from uam_pinn.serving import registry as serving  # noqa: E402

ROOT = Path(__file__).resolve().parents[1]


def tiny_model(directory: Path, members: int = 4) -> Path:
    """An untrained 4-member ensemble (same file format); enough to time the plumbing."""
    import torch

    norm = Normalisation(torch.zeros(12), torch.ones(12), torch.ones(12), torch.ones(12))
    model = ModelConfig(hidden=(16, 16))
    predictor = build_predictor(list(range(members)), model, norm, seed=0)
    directory.mkdir(parents=True, exist_ok=True)
    store.save_shard(directory, 0, predictor)
    store.save_config(directory, model, norm, members, [list(range(members))], 0, "none",
                      {"kind": "pinn"})
    return directory


def states(n: int, seed: int = 0) -> np.ndarray:
    rng = np.random.default_rng(seed)
    s = rng.normal(size=(n, 12))
    s[:, 3] += 100.0  # forward speed ~100 ft/s
    return s


def body(batch: np.ndarray) -> str:
    return json.dumps({"dataframe_split": {"columns": list(STATES), "data": batch.tolist()}})


def bench(model_dir: Path, n_single: int, n_batch: int, batch: int) -> dict:
    with tempfile.TemporaryDirectory() as tmp:
        uri = f"sqlite:///{tmp}/mlflow.db"
        os.environ["MLFLOW_TRACKING_URI"] = uri
        from mlflow.tracking import MlflowClient

        from uam_pinn.pipeline import tracking

        exp = tracking.ensure_experiment(uri=uri)
        run = MlflowClient(uri).create_run(exp, run_name="bench_serving").info.run_id
        model_uri = serving.log_ensemble(run, uri, model_dir, states(2))
        serving.register_and_promote(model_uri, uri, 0.0, run)
        with scoring_server(f"models:/{serving.REGISTERED_NAME}@{serving.CHAMPION}", uri,
                            Path(tmp) / "serve.log") as (url, session):
            headers = {"Content-Type": "application/json"}
            one = [body(states(1, seed=i)) for i in range(n_single)]
            for b in one[:20]:  # warm-up
                session.post(f"{url}/invocations", data=b, headers=headers).raise_for_status()
            lat = []
            for b in one:
                t0 = time.perf_counter()
                session.post(f"{url}/invocations", data=b, headers=headers).raise_for_status()
                lat.append(time.perf_counter() - t0)
            big = body(states(batch, seed=99))
            t0 = time.perf_counter()
            for _ in range(n_batch):
                session.post(f"{url}/invocations", data=big, headers=headers).raise_for_status()
            throughput = batch * n_batch / (time.perf_counter() - t0)
    local = load_predictor(model_dir)
    s1 = states(1)
    for _ in range(20):
        local.predict(s1)
    t_local = []
    for _ in range(n_single):
        t0 = time.perf_counter()
        local.predict(s1)
        t_local.append(time.perf_counter() - t0)
    lat_ms, local_ms = 1e3 * np.array(lat), 1e3 * np.array(t_local)
    return {"p50": np.percentile(lat_ms, 50), "p99": np.percentile(lat_ms, 99),
            "local_p50": np.percentile(local_ms, 50), "local_p99": np.percentile(local_ms, 99),
            "throughput": throughput, "members": local.n_members}


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawTextHelpFormatter)
    ap.add_argument("--model", type=Path, default=ROOT / "models/pinn")
    ap.add_argument("--tiny", action="store_true")
    ap.add_argument("--out", type=Path, default=ROOT / "reports/benchmarks.md")
    args = ap.parse_args(argv)
    with tempfile.TemporaryDirectory() as tmp:
        model_dir = tiny_model(Path(tmp) / "tiny") if args.tiny else args.model
        if not (model_dir / "config.json").is_file():
            print(f"error: {model_dir}: no trained ensemble (run dvc repro first)", file=sys.stderr)
            return 2
        n_single, n_batch = (40, 3) if args.tiny else (500, 20)
        r = bench(model_dir, n_single, n_batch, 1000)
    lines = [
        "## Serving (`benchmarks/bench_serving.py`)", "",
        f"{dt_.datetime.now().isoformat(timespec='seconds')}, {platform.machine()}, "
        f"{os.cpu_count()} CPUs, `mlflow models serve --env-manager local`, loopback HTTP, "
        f"{r['members']}-member ensemble" + (" (tiny untrained model)" if args.tiny else
                                             f" from {args.model.resolve().relative_to(ROOT) if args.model.resolve().is_relative_to(ROOT) else 'a model folder outside the repository'}"),
        "", "| measurement | value |", "|---|---|",
        f"| single-state request, p50 / p99 over {n_single} (target p99 < 20 ms) | "
        f"{r['p50']:.2f} / {r['p99']:.2f} ms |",
        f"| in-process `predict` of one state, p50 / p99 (reference) | "
        f"{r['local_p50']:.2f} / {r['local_p99']:.2f} ms |",
        f"| ratio of server p50 to in-process p50 | {r['p50'] / r['local_p50']:.1f}x |",
        f"| batch requests of 1000 states ({n_batch} requests) | {r['throughput']:.0f} states / s |",
    ]
    update_section(args.out, "serving", "\n".join(lines))
    print("\n".join(lines))
    return 0


if __name__ == "__main__":
    sys.exit(main())
