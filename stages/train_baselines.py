"""DVC stages `train_gmr`, `train_standard_nn`, `train_physics_free` and `train_naive`: one
stage per baseline, so that changing one baseline's params retrains it alone.

    python stages/train_baselines.py --model {gmr,standard_nn,physics_free,naive}
        --params params.yaml --data-dir data/processed --out-dir models/baselines
        [--reports-dir reports]

Writes ``<out-dir>/<model>`` (naive: ``persistence`` and ``constant_velocity``, which fit
nothing and so log a run without metrics) and, for the fitted ones, ``reports/metrics/train_<model>.json`` and its
headline; the networks also ``reports/plots/<model>_loss.csv``.

Every model sees the PINN's training pairs (same split, segments, stride, horizon and
normalisation) and is saved in its own subfolder with a ``config.json``, so evaluation loads
them all with ``uam_pinn.models.predictor.load_predictor``. One MLflow run per model.
"""

from __future__ import annotations

import argparse
from pathlib import Path

import pandas as pd

from uam_pinn import io
from uam_pinn.models import naive
from uam_pinn.pipeline import headline, tracking
from uam_pinn.pipeline import train_config as configs
from uam_pinn.pipeline.params import Params, load_params
from uam_pinn.pipeline.stage import exit_process, run_cli
from uam_pinn.training import ensemble as fit
from uam_pinn.training.gmr import GmrConfig, train_gmr


def gmr_config(params: Params) -> GmrConfig:
    """The GMR on the PINN's pairs (``model.horizon_steps``, ``model.target``, ``train.stride``,
    ``train.n_segments``) with ``baselines.gmr``, seeded by ``base.seed``."""
    spec, g = configs.pinn_spec(params), params.baselines.gmr
    return GmrConfig(horizon_steps=spec.model.horizon_steps, target=spec.model.target,
                     stride=spec.stride, n_segments=spec.n_segments,
                     residual_scale=spec.residual_scale, n_components=g.n_components,
                     covariance_type=g.covariance_type, max_samples=g.max_samples,
                     max_iter=g.max_iter, reg_covar=g.reg_covar, seed=params.base.seed)


def train_network(spec: fit.EnsembleSpec, data_dir: Path, out: Path, ckpt: Path,
                  reports: Path, remote: fit.TaskMap | None, on_epoch=None) -> tuple[dict, list]:
    info = fit.train_ensemble(spec, data_dir, out, ckpt / spec.name, remote=remote,
                              on_epoch=on_epoch)
    rows = fit.loss_rows(info["history"])
    io.write_text(reports / "plots" / f"{spec.name}_loss.csv", pd.DataFrame(rows).to_csv(index=False))
    return fit.loss_metrics(info["history"], info), rows


#: The stage of each baseline (dvc.yaml), and the params sections it logs.
STAGES = {"gmr": "train_gmr", "standard_nn": "train_standard_nn",
          "physics_free": "train_physics_free", "naive": "train_naive"}
SECTIONS = {"gmr": ("base", "model", "physics", "train", "baselines"),
            "standard_nn": ("base", "model", "physics", "train"),
            "physics_free": ("base", "model", "physics", "ensemble", "train"),
            "naive": ("base", "model")}


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawTextHelpFormatter)
    ap.add_argument("--model", required=True, choices=sorted(STAGES),
                    help="which baseline this stage trains")
    ap.add_argument("--params", required=True, type=Path)
    ap.add_argument("--data-dir", required=True, type=Path)
    ap.add_argument("--out-dir", required=True, type=Path,
                    help="models/baselines: the model goes to <out-dir>/<model>")
    ap.add_argument("--reports-dir", default=Path("reports"), type=Path)
    ap.add_argument("--checkpoint-dir", default=Path("models/.checkpoints"), type=Path)
    args = ap.parse_args(argv)
    params = load_params(args.params)
    stage, out = STAGES[args.model], args.out_dir
    stage_params = {k: getattr(params, k) for k in SECTIONS[args.model]}
    if args.model == "naive":  # nothing to fit (no metrics): two model folders
        with tracking.stage_run(stage, stage_params, tags={"model": "naive"},
                                required=params.tracking.required) as run:
            horizon = params.model.horizon_steps
            for model in (naive.Persistence(horizon),
                          naive.ConstantVelocity(params.base.dt_s, horizon)):
                naive.save(out / model.name, model)
                run.log_artifact(out / model.name)
        return 0
    if args.model == "gmr":
        with tracking.stage_run(stage, stage_params, tags={"model": "gmr"},
                                required=params.tracking.required) as run:
            model = train_gmr(args.data_dir, config=gmr_config(params))
            model.save(out / "gmr")
            metrics = model.info
            run.log_dataset(args.data_dir / "train.parquet", "training")
            _write_metrics(args.reports_dir, stage, metrics, run)
            run.log_artifact(out / "gmr")
        return 0
    # The one-member standard NN always trains here; the physics-free shards go where the
    # PINN's went.
    spec, where = ((configs.standard_nn_spec(params), None) if args.model == "standard_nn" else
                   (configs.physics_free_spec(params), configs.ensemble_remote(params)))
    with tracking.stage_run(stage, {**stage_params, "spec": spec}, tags={"model": spec.name},
                            required=params.tracking.required) as run:
        metrics, rows = train_network(spec, args.data_dir, out / spec.name,
                                      args.checkpoint_dir, args.reports_dir, where,
                                      on_epoch=run.log_shard_losses)
        run.log_dataset(args.data_dir / "train.parquet", "training")
        for row in rows:
            run.log_metrics({k: v for k, v in row.items() if k != "epoch"}, step=row["epoch"])
        _write_metrics(args.reports_dir, stage, metrics, run)
        run.log_artifact(out / spec.name)
    return 0


def _write_metrics(reports: Path, stage: str, metrics: dict, run) -> None:
    io.write_json(reports / "metrics" / f"{stage}.json", metrics)
    headline.write_headline(reports, stage, metrics, run)


if __name__ == "__main__":
    exit_process(run_cli(main))
