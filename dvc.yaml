plots:
  - pinn_loss:
      x: epoch
      y:
        reports/plots/pinn_loss.csv: [data_mean, trans_mean, rot_mean, total_mean]
      title: PINN ensemble loss terms (member mean) per epoch

stages:
  simulate:
    cmd: python stages/simulate.py --params params.yaml --out-dir data/raw --reports-dir reports
    deps:
      - stages/simulate.py
      - stages/_common.py
      - src/uam_pinn/sim
      - src/uam_pinn/physics
      - src/uam_pinn/vehicle.py
      - src/uam_pinn/data/schema.py
      - src/uam_pinn/params.py
      - src/uam_pinn/io.py
      - src/uam_pinn/plots.py
    params:
      - base
      - simulate
    outs:
      - data/raw/segments.parquet
      - data/raw/ood.parquet
      - reports/figures/fig02_profiles.png:
          cache: false
      - reports/tables/extra_dataset.md:
          cache: false
      - reports/tables/extra_dataset.csv:
          cache: false
      - reports/tables/extra_dataset_ood.md:
          cache: false
      - reports/tables/extra_dataset_ood.csv:
          cache: false
    metrics:
      - reports/metrics/simulate.json:
          cache: false
  preprocess:
    cmd: python stages/preprocess.py --params params.yaml --raw-dir data/raw --out-dir data/processed --reports-dir reports
    deps:
      - stages/preprocess.py
      - stages/_common.py
      - data/raw/segments.parquet
      - data/raw/ood.parquet
      - src/uam_pinn/data
      - src/uam_pinn/params.py
      - src/uam_pinn/io.py
    params:
      - base
      - preprocess
    outs:
      - data/processed/train.parquet
      - data/processed/test.parquet
      - data/processed/ood.parquet
      - data/processed/scaler.json
      - reports/tables/preprocess_filter.md:
          cache: false
      - reports/tables/preprocess_filter.csv:
          cache: false
      - reports/tables/split.md:
          cache: false
      - reports/tables/extra_filter_k_sweep.md:
          cache: false
      - reports/tables/extra_filter_k_sweep.csv:
          cache: false
    metrics:
      - reports/metrics/preprocess.json:
          cache: false
  train_pinn:
    cmd: python stages/train_pinn.py --params params.yaml --data-dir data/processed --out-dir models/pinn --reports-dir reports
    deps:
      - stages/train_pinn.py
      - stages/_common.py
      - data/processed/train.parquet
      - data/processed/scaler.json
      - src/uam_pinn/models/ensemble.py
      - src/uam_pinn/models/pinn.py
      - src/uam_pinn/models/training.py
      - src/uam_pinn/models/store.py
      - src/uam_pinn/models/fit.py
      - src/uam_pinn/physics
      - src/uam_pinn/vehicle.py
      - src/uam_pinn/data
      - src/uam_pinn/params.py
      - src/uam_pinn/io.py
      - src/uam_pinn/plots.py
    params:
      - base
      - model
      - physics
      - ensemble
      - train
    outs:
      - models/pinn
      - reports/figures/fig08_pinn_loss.png:
          cache: false
    metrics:
      - reports/metrics/train_pinn.json:
          cache: false
    plots:
      - reports/plots/pinn_loss.csv:
          cache: false
