"""DVC stage `train_pinn`: the PINN ensemble, trained as vectorised shards (optionally parallel).

    python stages/train_pinn.py --params params.yaml --data-dir data/processed --out-dir models/pinn
        [--shard K] [--reports-dir reports] [--checkpoint-dir models/.checkpoints/pinn]

`--shard K` trains only shard K (to spread shards over machines) and writes only its file.
Checkpoints live outside the DVC output (DVC deletes outputs before a rerun) under a key that
hashes the params and the training data, so a killed run resumes and a changed one does not.
"""

from __future__ import annotations

import argparse
from pathlib import Path

import pandas as pd

from uam_pinn import io
from uam_pinn.models import store
from uam_pinn.pipeline import headline, tracking
from uam_pinn.pipeline import train_config as configs
from uam_pinn.pipeline.params import load_params
from uam_pinn.pipeline.stage import exit_process, run_cli
from uam_pinn.reporting import figures
from uam_pinn.training import ensemble as fit


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawTextHelpFormatter)
    ap.add_argument("--params", required=True, type=Path)
    ap.add_argument("--data-dir", required=True, type=Path)
    ap.add_argument("--out-dir", required=True, type=Path)
    ap.add_argument("--shard", type=int, default=None)
    ap.add_argument("--reports-dir", default=Path("reports"), type=Path)
    ap.add_argument("--checkpoint-dir", default=Path("models/.checkpoints/pinn"), type=Path)
    args = ap.parse_args(argv)
    params = load_params(args.params)
    stage_params = {k: getattr(params, k) for k in ("base", "model", "physics", "ensemble", "train")}
    with tracking.stage_run("train_pinn", params=stage_params,
                            required=params.tracking.required) as run:
        info = fit.train_ensemble(configs.pinn_spec(params), args.data_dir, args.out_dir,
                                  args.checkpoint_dir, args.shard,
                                  {"params": params.model_dump(mode="json")},
                                  remote=configs.ensemble_remote(params),
                                  on_epoch=run.log_shard_losses)
        run.log_dataset(args.data_dir / "train.parquet", "training")
        if args.shard is not None:
            print(f"shard {args.shard} written to {store.shard_file(args.out_dir, args.shard)}")
            return 0
        rows = fit.loss_rows(info["history"])
        metrics = fit.loss_metrics(info["history"], info)
        io.write_text(args.reports_dir / "plots" / "pinn_loss.csv",
                      pd.DataFrame(rows).to_csv(index=False))
        fig = figures.fig08_loss(pd.DataFrame(rows),
                                 f"Fig. 8: PINN ensemble losses ({params.ensemble.members} "
                                 f"members, lambda = {params.physics.lam:g}, {info['n_pairs']} pairs/epoch)")
        io.save_figure(fig, args.reports_dir / "figures" / "fig08_pinn_loss.png")
        io.write_json(args.reports_dir / "metrics" / "train_pinn.json", metrics)
        for row in rows:
            run.log_metrics({k: v for k, v in row.items() if k != "epoch"}, step=row["epoch"])
        headline.write_headline(args.reports_dir, "train_pinn", metrics, run)
        run.log_artifact(args.reports_dir / "figures" / "fig08_pinn_loss.png")
        run.log_artifact(args.out_dir)
    return 0


if __name__ == "__main__":
    exit_process(run_cli(main))
