"""Training seeds for the paper's "physics helps under limited data" claim.

    python benchmarks/physics_seeds.py                    # the paper's two 50-segment Table 1
                                                          # rows x 3 seeds (~5 min on 2 cores)
    python benchmarks/physics_seeds.py --seeds 5
    python benchmarks/physics_seeds.py --tiny --out-dir /tmp/seeds    # seconds (tests)

For each of the paper's Table 1 rows at 50 segments (``reporting.table1.PAPER_TABLE1``:
50 epochs, lr 1e-3 and 5e-3, two hidden layers of 64, 5 members), trains the PINN ensemble and
its physics-free twin (the same spec with lambda = 0) with ``--seeds`` training seeds
(``base.seed + 1000 k``: member initial weights and batch order; the data are the pipeline's),
scores both one step ahead on the test split against the truth, and writes
``extra_physics_seeds.{md,json}`` to ``--out-dir`` (default ``reports/tables``) with the
per-segment errors the report's paired bootstrap needs. The naive baselines (persistence,
constant velocity) are the pipeline's, scored on the same pairs. Not part of ``dvc repro``
(its budget); the report stage reads the committed JSON, and the file says which commit and
data it used.
"""

from __future__ import annotations

import argparse
import dataclasses
import sys
import tempfile
import time
from pathlib import Path

import numpy as np
from tqdm import tqdm

sys.path.insert(0, str(Path(__file__).resolve().parent))
from common import git_commit, md5  # noqa: E402

from uam_pinn import io
from uam_pinn.data.scaler import MinMaxScaler
from uam_pinn.data.schema import STATE_DOTS, STATES
from uam_pinn.evaluation import onestep
from uam_pinn.evaluation.suite import read_split
from uam_pinn.models.loading import load_predictor
from uam_pinn.pipeline import train_config as configs
from uam_pinn.pipeline.params import load_params, parse_params
from uam_pinn.reporting import report
from uam_pinn.reporting.table1 import CONFIGS, PAPER_TABLE1
from uam_pinn.sim.vehicle import LiftCruiseVehicle
from uam_pinn.training import ensemble as fit

ROOT = Path(__file__).resolve().parents[1]
#: Seed k trains with base.seed + SEED_STEP * k (member m of it with that + m).
SEED_STEP = 1000
NAIVE = ("persistence", "constant_velocity")


def rows() -> dict[str, dict]:
    """The paper's Table 1 rows at 50 segments, as params.yaml overrides."""
    return {name: CONFIGS[name] for name, row in PAPER_TABLE1.items() if row[0] == 50}


def _with(raw: dict, overrides: dict) -> dict:
    out = {k: dict(v) if isinstance(v, dict) else v for k, v in raw.items()}
    for dotted, value in overrides.items():
        section, key = dotted.split(".")
        out[section] = {**out[section], key: value}
    return out


def run(params_path: Path, data_dir: Path, models_dir: Path, out_dir: Path, n_seeds: int,
        tiny: bool, stride: int | None) -> dict:
    import yaml

    raw = yaml.safe_load(params_path.read_text())
    base = load_params(params_path)
    stride = stride or base.evaluate.stride
    test = read_split(data_dir / "test.parquet")
    pairs = onestep.eval_pairs(test, base.model.horizon_steps, stride)
    scaler = MinMaxScaler.load(data_dir / "scaler.json")
    half = scaler.half_range[[scaler.columns.index(s) for s in STATES]]
    deriv_std = np.array([scaler.extra["derivative_std"][d] for d in STATE_DOTS])
    body = LiftCruiseVehicle().body
    levels = list(base.evaluate.coverage_levels)

    def per_segment(model) -> tuple[dict, float]:
        metrics, _ = onestep.evaluate_model(model, pairs, half, deriv_std, body,
                                            base.base.dt_s, levels)
        return metrics["per_segment"], metrics["point"]["mse_n"]

    naive = {x: per_segment(load_predictor(models_dir / "baselines" / x)) for x in NAIVE}
    doc_rows = []
    jobs = [(name, k) for name in rows() for k in range(n_seeds)]
    bar = tqdm(total=2 * len(jobs), desc="physics seeds", unit="model")
    with tempfile.TemporaryDirectory(prefix="physics_seeds_") as tmp:
        for name, overrides in rows().items():
            over = dict(overrides)
            if tiny:
                over.update({"train.epochs": 2, "ensemble.members": 2})
            params = parse_params(_with(raw, over), "physics_seeds")
            row = {"name": name, "n_segments": params.train.n_segments,
                   "epochs": params.train.epochs, "lr": params.train.lr,
                   "nodes": list(params.model.hidden), "members": params.ensemble.members,
                   "seeds": [], "mse_n": {"pinn": [], "physics_free": []}, "train_s": [],
                   "per_segment": {"pinn": [], "physics_free": [],
                                   **{x: [naive[x][0]] for x in NAIVE}},
                   "naive_mse_n": {x: naive[x][1] for x in NAIVE}}
            for k in range(n_seeds):
                seed = params.base.seed + SEED_STEP * k
                row["seeds"].append(seed)
                for kind, make in (("pinn", configs.pinn_spec),
                                   ("physics_free", configs.physics_free_spec)):
                    spec = make(params)
                    spec = dataclasses.replace(spec, train=dataclasses.replace(spec.train, seed=seed))
                    folder = Path(tmp) / f"{name}_{kind}_{k}"
                    t0 = time.perf_counter()
                    fit.train_ensemble(spec, data_dir, folder, Path(tmp) / "ckpt")
                    row["train_s"].append(round(time.perf_counter() - t0, 1))
                    seg, mse = per_segment(load_predictor(folder))
                    row["per_segment"][kind].append(seg)
                    row["mse_n"][kind].append(mse)
                    bar.update()
            row["seed_differences"] = [p - f for p, f in zip(row["mse_n"]["pinn"],
                                                            row["mse_n"]["physics_free"])]
            doc_rows.append(row)
    bar.close()
    doc = {"commit": git_commit(dirty=True),
           "data_md5": {"train": md5(data_dir / "train.parquet"),
                        "test": md5(data_dir / "test.parquet")},
           "seed_step": SEED_STEP, "eval_stride": stride, "tiny": tiny, "rows": doc_rows}
    io.write_json(out_dir / "extra_physics_seeds.json", doc)
    io.write_text(out_dir / "extra_physics_seeds.md", markdown(doc))
    return doc


def markdown(doc: dict) -> str:
    """The seeds table: per-seed test mse_n of both ensembles and the pooled verdict."""
    lines = ["# Physics under limited data: training seeds (benchmarks/physics_seeds.py)", "",
             "The paper's Table 1 rows at 50 segments, each trained with several seeds (member "
             "weights and batch order; the pipeline's data). One-step test mse_n against the "
             "truth; the interval is the paired bootstrap over test segments of PINN minus "
             "physics-free, the seeds pooled (segment by segment); the verdict follows the "
             "report's rule (evaluation.verdicts.beats: interval excluding zero, beating the "
             "better naive baseline, >= 3 seeds). "
             f"Commit {doc['commit']}, train data md5 {doc['data_md5']['train']}.", "",
             "| row | lr | seeds | PINN mse_n per seed | physics-free mse_n per seed | "
             "PINN - physics-free [95 %] | verdict |", "|---|---|---|---|---|---|---|"]
    for row, iv, verdict in report.limited_data_verdicts(doc):
        pf = ", ".join(f"{v:.4g}" for v in row["mse_n"]["physics_free"])
        pn = ", ".join(f"{v:.4g}" for v in row["mse_n"]["pinn"])
        lines.append(f"| {row['name']} | {row['lr']:g} | {len(row['seeds'])} | {pn} | {pf} | "
                     f"{iv.estimate:.3g} [{iv.lo:.3g}, {iv.hi:.3g}] | {verdict.label}: "
                     f"{verdict.reason} |")
    naive = doc["rows"][0]["naive_mse_n"] if doc["rows"] else {}
    lines += ["", "Naive baselines on the same pairs (mse_n): "
              + ", ".join(f"{k} {v:.4g}" for k, v in naive.items()) + "."]
    return "\n".join(lines) + "\n"


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawTextHelpFormatter)
    ap.add_argument("--params", type=Path, default=ROOT / "params.yaml")
    ap.add_argument("--data-dir", type=Path, default=ROOT / "data" / "processed")
    ap.add_argument("--models-dir", type=Path, default=ROOT / "models")
    ap.add_argument("--out-dir", type=Path, default=ROOT / "reports" / "tables")
    ap.add_argument("--seeds", type=int, default=3)
    ap.add_argument("--stride", type=int, default=None,
                    help="evaluation pair stride (default: evaluate.stride)")
    ap.add_argument("--tiny", action="store_true", help="2 epochs, 2 members (tests)")
    args = ap.parse_args(argv)
    if args.seeds < 1:
        print(f"error: --seeds {args.seeds}: must be at least 1", file=sys.stderr)
        return 2
    for need in (args.data_dir / "test.parquet", args.data_dir / "train.parquet",
                 *(args.models_dir / "baselines" / x for x in NAIVE)):
        if not need.exists():
            print(f"error: {need} not found (run `dvc repro` or `dvc pull` first)",
                  file=sys.stderr)
            return 2
    doc = run(args.params, args.data_dir, args.models_dir, args.out_dir, args.seeds, args.tiny,
              args.stride)
    print(f"wrote {args.out_dir / 'extra_physics_seeds.md'} ({len(doc['rows'])} rows)")
    return 0


if __name__ == "__main__":
    sys.exit(main())
