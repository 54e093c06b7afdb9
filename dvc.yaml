plots:  # `dvc plots show` / `dvc plots diff`: one line per model (wide files), log axes where values span decades
  - pinn_loss:
      template: log_y
      x: epoch
      y:
        reports/plots/pinn_loss.csv: [data_mean, trans_mean, rot_mean, total_mean]
      title: PINN ensemble loss terms per epoch (member mean)
      x_label: epoch
      y_label: loss (normalised units)
  - data_loss_pinn_vs_physics_free:
      x: epoch
      y:
        reports/plots/pinn_loss.csv: data_mean
        reports/plots/physics_free_loss.csv: data_mean
        reports/plots/standard_nn_loss.csv: data_mean
      title: Data loss per epoch, PINN vs physics-free ensemble (Gaussian NLL) and standard NN (MSE)
      x_label: epoch
      y_label: data loss (member mean)
  - forecaster_loss:  # one file per plot: DVC cannot tell lines apart in 2 files x 2 columns
      x: epoch
      y:
        reports/plots/forecaster_loss.csv: [train_nll, val_nll]
      title: Forecaster (no plan) multi-step NLL per epoch
      x_label: epoch
      y_label: NLL per step
  - forecaster_plan_loss:
      x: epoch
      y:
        reports/plots/forecaster_plan_loss.csv: [train_nll, val_nll]
      title: Forecaster with the flight plan, multi-step NLL per epoch
      x_label: epoch
      y_label: NLL per step
  - direct_loss:
      x: epoch
      y:
        reports/plots/direct_loss.csv: [train_nll, val_nll]
      title: Direct forecaster (no plan) NLL per epoch, every horizon at once
      x_label: epoch
      y_label: NLL per horizon and state
  - direct_plan_loss:
      x: epoch
      y:
        reports/plots/direct_plan_loss.csv: [train_nll, val_nll]
      title: Direct forecaster with the flight plan, NLL per epoch, every horizon at once
      x_label: epoch
      y_label: NLL per horizon and state
  - calibration:
      template: models
      x: nominal
      y:
        reports/plots/calibration.csv: [pinn, physics_free, gmr]
      title: One-step calibration, test split, combined variance (0 = calibrated)
      x_label: nominal coverage of the central interval
      y_label: observed - nominal coverage
  - error_vs_horizon:
      template: models_log_xy
      x: horizon_s
      y:
        reports/plots/error_vs_horizon.csv: [pinn, physics_free, standard_nn, gmr, persistence, constant_velocity]
      title: Paper models' rollouts, test split - median position error (log axes)
      x_label: horizon (s)
      y_label: median position error (ft)
  - forecast_error_vs_horizon:
      template: models_log_xy
      x: horizon_s
      y:
        reports/plots/forecast_error_vs_horizon.csv: [constant_velocity, constant_acceleration, constant_turn, imm, plan_following, forecaster, forecaster_recal, forecaster_plan, forecaster_plan_recal, direct, direct_recal, direct_plan, direct_plan_recal, pinn, physics_free, standard_nn, gmr, persistence]
      title: Forecast protocol, test split - median 3-D position error vs the truth (log axes)
      x_label: horizon (s)
      y_label: median 3-D position error (ft)
  - forecast_error_vs_horizon_ood:
      template: models_log_xy
      x: horizon_s
      y:
        reports/plots/forecast_error_vs_horizon_ood.csv: [constant_velocity, constant_acceleration, constant_turn, imm, plan_following, forecaster, forecaster_recal, forecaster_plan, forecaster_plan_recal, direct, direct_recal, direct_plan, direct_plan_recal, pinn, physics_free, standard_nn, gmr, persistence]
      title: Forecast protocol, OOD split - median 3-D position error vs the truth (log axes)
      x_label: horizon (s)
      y_label: median 3-D position error (ft)
  # the paper's figures and ours, as images: `dvc plots diff` shows them side by side
  - reports/figures

stages:
  simulate:
    cmd: python stages/simulate.py --params params.yaml --out-dir data/raw --reports-dir reports
    deps:
      - stages/simulate.py
      - src/uam_pinn/data/options.py
      - src/uam_pinn/models/options.py
      - src/uam_pinn/training/options.py
      - src/uam_pinn/sim
      - src/uam_pinn/physics
      - src/uam_pinn/data/schema.py
      - src/uam_pinn/pipeline/sim_config.py
      - src/uam_pinn/pipeline/executors.py
      - src/uam_pinn/reporting/plots.py
      - src/uam_pinn/errors.py
      - src/uam_pinn/io.py
      - src/uam_pinn/pipeline/params.py
      - src/uam_pinn/pipeline/stage.py
      - src/uam_pinn/pipeline/lockfile.py
      - src/uam_pinn/pipeline/headline.py
    params:  # what changes the bytes: never workers, executor, Ray or chunking settings
      - base
      - simulate.n_segments
      - simulate.n_ood_segments
      - simulate.run_duration_s
      - simulate.segment_duration_s
      - simulate.regime_fractions
      - simulate.turbulence_fractions
      - simulate.reference_fractions
      - simulate.takeoff_landing_fraction
      - simulate.wind
      - simulate.ood
      - simulate.sensor_noise
      - simulate.glitches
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
      - reports/tables/extra_turbulence_response.md:
          cache: false
      - reports/tables/extra_turbulence_response.csv:
          cache: false
      - reports/figures/extra_turbulence_response.png:
          cache: false
      - reports/metrics/simulate.json:
          cache: false
    metrics:
      - reports/headline/simulate.json:
          cache: false
  preprocess:
    cmd: python stages/preprocess.py --params params.yaml --raw-dir data/raw --out-dir data/processed --reports-dir reports
    deps:
      - stages/preprocess.py
      - src/uam_pinn/models/options.py
      - src/uam_pinn/pipeline/executors.py
      - src/uam_pinn/training/options.py
      - src/uam_pinn/data
      - src/uam_pinn/errors.py
      - src/uam_pinn/io.py
      - src/uam_pinn/pipeline/params.py
      - src/uam_pinn/pipeline/stage.py
      - src/uam_pinn/pipeline/lockfile.py
      - src/uam_pinn/pipeline/headline.py
      - data/raw/segments.parquet
      - data/raw/ood.parquet
    params:
      - base
      - preprocess.filter
      - preprocess.derivative
      - preprocess.train_fraction
      - preprocess.validation_fraction
    outs:
      - data/processed/train.parquet
      - data/processed/val.parquet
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
      - reports/metrics/preprocess.json:
          cache: false
    metrics:
      - reports/headline/preprocess.json:
          cache: false
  train_pinn:
    cmd: python stages/train_pinn.py --params params.yaml --data-dir data/processed --out-dir models/pinn --reports-dir reports
    deps:
      - stages/train_pinn.py
      - src/uam_pinn/data/options.py
      - src/uam_pinn/training/ensemble.py
      - src/uam_pinn/training/loop.py
      - src/uam_pinn/training/options.py
      - src/uam_pinn/training/pairs.py
      - src/uam_pinn/models/config.py
      - src/uam_pinn/models/ensemble.py
      - src/uam_pinn/models/options.py
      - src/uam_pinn/models/pinn.py
      - src/uam_pinn/models/store.py
      - src/uam_pinn/models/target.py
      - src/uam_pinn/physics
      - src/uam_pinn/sim/vehicle.py
      - src/uam_pinn/sim/rotor.py
      - src/uam_pinn/data/pairs.py
      - src/uam_pinn/data/schema.py
      - src/uam_pinn/data/validate.py
      - src/uam_pinn/pipeline/train_config.py
      - src/uam_pinn/pipeline/executors.py
      - src/uam_pinn/reporting/figures.py
      - src/uam_pinn/errors.py
      - src/uam_pinn/io.py
      - src/uam_pinn/pipeline/params.py
      - src/uam_pinn/pipeline/stage.py
      - src/uam_pinn/pipeline/lockfile.py
      - src/uam_pinn/pipeline/headline.py
      - data/processed/train.parquet
      - data/processed/scaler.json
    params:
      - base
      - model
      - physics
      - ensemble.members
      - ensemble.shards
      - ensemble.bootstrap
      - train
    outs:
      - models/pinn
      - reports/figures/fig08_pinn_loss.png:
          cache: false
      - reports/metrics/train_pinn.json:
          cache: false
      - reports/plots/pinn_loss.csv:
          cache: false
    metrics:
      - reports/headline/train_pinn.json:
          cache: false
  train_gmr:
    cmd: python stages/train_baselines.py --model gmr --params params.yaml --data-dir data/processed --out-dir models/baselines --reports-dir reports
    deps:
      - stages/train_baselines.py
      - src/uam_pinn/data/options.py
      - src/uam_pinn/training/ensemble.py
      - src/uam_pinn/training/loop.py
      - src/uam_pinn/training/options.py
      - src/uam_pinn/training/pairs.py
      - src/uam_pinn/training/gmr.py
      - src/uam_pinn/models/config.py
      - src/uam_pinn/models/ensemble.py
      - src/uam_pinn/models/gmr.py
      - src/uam_pinn/models/naive.py
      - src/uam_pinn/models/options.py
      - src/uam_pinn/models/pinn.py
      - src/uam_pinn/models/predictor.py
      - src/uam_pinn/models/store.py
      - src/uam_pinn/models/target.py
      - src/uam_pinn/physics
      - src/uam_pinn/sim/vehicle.py
      - src/uam_pinn/sim/rotor.py
      - src/uam_pinn/data/pairs.py
      - src/uam_pinn/data/schema.py
      - src/uam_pinn/data/validate.py
      - src/uam_pinn/pipeline/train_config.py
      - src/uam_pinn/pipeline/executors.py
      - src/uam_pinn/errors.py
      - src/uam_pinn/io.py
      - src/uam_pinn/pipeline/params.py
      - src/uam_pinn/pipeline/stage.py
      - src/uam_pinn/pipeline/lockfile.py
      - src/uam_pinn/pipeline/headline.py
      - data/processed/train.parquet
      - data/processed/scaler.json
    params:
      - base
      - model.horizon_steps
      - model.target
      - physics.residual_scale
      - train.stride
      - train.n_segments
      - baselines.gmr
    outs:
      - models/baselines/gmr
      - reports/metrics/train_gmr.json:
          cache: false
    metrics:
      - reports/headline/train_gmr.json:
          cache: false
  train_standard_nn:
    cmd: python stages/train_baselines.py --model standard_nn --params params.yaml --data-dir data/processed --out-dir models/baselines --reports-dir reports
    deps:
      - stages/train_baselines.py
      - src/uam_pinn/data/options.py
      - src/uam_pinn/training/ensemble.py
      - src/uam_pinn/training/loop.py
      - src/uam_pinn/training/options.py
      - src/uam_pinn/training/pairs.py
      - src/uam_pinn/training/gmr.py
      - src/uam_pinn/models/config.py
      - src/uam_pinn/models/ensemble.py
      - src/uam_pinn/models/gmr.py
      - src/uam_pinn/models/naive.py
      - src/uam_pinn/models/options.py
      - src/uam_pinn/models/pinn.py
      - src/uam_pinn/models/predictor.py
      - src/uam_pinn/models/store.py
      - src/uam_pinn/models/target.py
      - src/uam_pinn/physics
      - src/uam_pinn/sim/vehicle.py
      - src/uam_pinn/sim/rotor.py
      - src/uam_pinn/data/pairs.py
      - src/uam_pinn/data/schema.py
      - src/uam_pinn/data/validate.py
      - src/uam_pinn/pipeline/train_config.py
      - src/uam_pinn/pipeline/executors.py
      - src/uam_pinn/errors.py
      - src/uam_pinn/io.py
      - src/uam_pinn/pipeline/params.py
      - src/uam_pinn/pipeline/stage.py
      - src/uam_pinn/pipeline/lockfile.py
      - src/uam_pinn/pipeline/headline.py
      - data/processed/train.parquet
      - data/processed/scaler.json
    params:
      - base
      - model
      - physics.residual_scale
      - physics.derivative
      - train
    outs:
      - models/baselines/standard_nn
      - reports/metrics/train_standard_nn.json:
          cache: false
      - reports/plots/standard_nn_loss.csv:
          cache: false
    metrics:
      - reports/headline/train_standard_nn.json:
          cache: false
  train_physics_free:
    cmd: python stages/train_baselines.py --model physics_free --params params.yaml --data-dir data/processed --out-dir models/baselines --reports-dir reports
    deps:
      - stages/train_baselines.py
      - src/uam_pinn/data/options.py
      - src/uam_pinn/training/ensemble.py
      - src/uam_pinn/training/loop.py
      - src/uam_pinn/training/options.py
      - src/uam_pinn/training/pairs.py
      - src/uam_pinn/training/gmr.py
      - src/uam_pinn/models/config.py
      - src/uam_pinn/models/ensemble.py
      - src/uam_pinn/models/gmr.py
      - src/uam_pinn/models/naive.py
      - src/uam_pinn/models/options.py
      - src/uam_pinn/models/pinn.py
      - src/uam_pinn/models/predictor.py
      - src/uam_pinn/models/store.py
      - src/uam_pinn/models/target.py
      - src/uam_pinn/physics
      - src/uam_pinn/sim/vehicle.py
      - src/uam_pinn/sim/rotor.py
      - src/uam_pinn/data/pairs.py
      - src/uam_pinn/data/schema.py
      - src/uam_pinn/data/validate.py
      - src/uam_pinn/pipeline/train_config.py
      - src/uam_pinn/pipeline/executors.py
      - src/uam_pinn/errors.py
      - src/uam_pinn/io.py
      - src/uam_pinn/pipeline/params.py
      - src/uam_pinn/pipeline/stage.py
      - src/uam_pinn/pipeline/lockfile.py
      - src/uam_pinn/pipeline/headline.py
      - data/processed/train.parquet
      - data/processed/scaler.json
    params:
      - base
      - model
      - physics.residual_scale
      - physics.derivative
      - ensemble.members
      - ensemble.shards
      - ensemble.bootstrap
      - train
    outs:
      - models/baselines/physics_free
      - reports/metrics/train_physics_free.json:
          cache: false
      - reports/plots/physics_free_loss.csv:
          cache: false
    metrics:
      - reports/headline/train_physics_free.json:
          cache: false
  train_naive:
    cmd: python stages/train_baselines.py --model naive --params params.yaml --data-dir data/processed --out-dir models/baselines --reports-dir reports
    deps:
      - stages/train_baselines.py
      - src/uam_pinn/data/options.py
      - src/uam_pinn/training/ensemble.py
      - src/uam_pinn/training/loop.py
      - src/uam_pinn/training/options.py
      - src/uam_pinn/training/pairs.py
      - src/uam_pinn/training/gmr.py
      - src/uam_pinn/models/config.py
      - src/uam_pinn/models/ensemble.py
      - src/uam_pinn/models/naive.py
      - src/uam_pinn/models/gmr.py
      - src/uam_pinn/models/options.py
      - src/uam_pinn/models/pinn.py
      - src/uam_pinn/models/predictor.py
      - src/uam_pinn/models/store.py
      - src/uam_pinn/models/target.py
      - src/uam_pinn/physics
      - src/uam_pinn/sim/vehicle.py
      - src/uam_pinn/sim/rotor.py
      - src/uam_pinn/data/pairs.py
      - src/uam_pinn/data/schema.py
      - src/uam_pinn/data/validate.py
      - src/uam_pinn/pipeline/train_config.py
      - src/uam_pinn/pipeline/executors.py
      - src/uam_pinn/errors.py
      - src/uam_pinn/io.py
      - src/uam_pinn/pipeline/params.py
      - src/uam_pinn/pipeline/stage.py
      - src/uam_pinn/pipeline/lockfile.py
      - src/uam_pinn/pipeline/headline.py
      - data/processed/train.parquet
      - data/processed/scaler.json
    params:
      - base.dt_s
      - model.horizon_steps
    outs:
      - models/baselines/persistence
      - models/baselines/constant_velocity
  train_forecaster:
    cmd: python stages/train_forecaster.py --params params.yaml --data-dir data/processed --out-dir models/forecaster --reports-dir reports
    deps:
      - stages/train_forecaster.py
      - src/uam_pinn/training/forecaster.py
      - src/uam_pinn/training/options.py
      - src/uam_pinn/models/config.py
      - src/uam_pinn/models/ensemble.py
      - src/uam_pinn/models/forecaster.py
      - src/uam_pinn/models/kinematic.py
      - src/uam_pinn/models/options.py
      - src/uam_pinn/models/pinn.py
      - src/uam_pinn/models/store.py
      - src/uam_pinn/models/target.py
      - src/uam_pinn/physics
      - src/uam_pinn/data/options.py
      - src/uam_pinn/data/pairs.py
      - src/uam_pinn/data/schema.py
      - src/uam_pinn/data/validate.py
      - src/uam_pinn/sim/vehicle.py
      - src/uam_pinn/sim/rotor.py
      - src/uam_pinn/pipeline/forecaster_config.py
      - src/uam_pinn/pipeline/executors.py
      - src/uam_pinn/pipeline/params.py
      - src/uam_pinn/pipeline/stage.py
      - src/uam_pinn/pipeline/lockfile.py
      - src/uam_pinn/pipeline/headline.py
      - src/uam_pinn/errors.py
      - src/uam_pinn/io.py
      - data/processed/train.parquet
      - data/processed/val.parquet
    params:
      - base
      - forecaster
    outs:
      - models/forecaster
      - reports/metrics/train_forecaster.json:
          cache: false
      - reports/plots/forecaster_loss.csv:
          cache: false
    metrics:
      - reports/headline/train_forecaster.json:
          cache: false
  train_forecaster_plan:
    cmd: python stages/train_forecaster.py --params params.yaml --data-dir data/processed --out-dir models/forecaster_plan --reports-dir reports --plan
    deps:
      - stages/train_forecaster.py
      - src/uam_pinn/training/forecaster.py
      - src/uam_pinn/training/options.py
      - src/uam_pinn/models/config.py
      - src/uam_pinn/models/ensemble.py
      - src/uam_pinn/models/forecaster.py
      - src/uam_pinn/models/kinematic.py
      - src/uam_pinn/models/options.py
      - src/uam_pinn/models/pinn.py
      - src/uam_pinn/models/store.py
      - src/uam_pinn/models/target.py
      - src/uam_pinn/physics
      - src/uam_pinn/data/options.py
      - src/uam_pinn/data/pairs.py
      - src/uam_pinn/data/schema.py
      - src/uam_pinn/data/validate.py
      - src/uam_pinn/sim/vehicle.py
      - src/uam_pinn/sim/rotor.py
      - src/uam_pinn/pipeline/forecaster_config.py
      - src/uam_pinn/pipeline/executors.py
      - src/uam_pinn/pipeline/params.py
      - src/uam_pinn/pipeline/stage.py
      - src/uam_pinn/pipeline/lockfile.py
      - src/uam_pinn/pipeline/headline.py
      - src/uam_pinn/errors.py
      - src/uam_pinn/io.py
      - data/processed/train.parquet
      - data/processed/val.parquet
    params:
      - base
      - forecaster
      - forecaster_plan
    outs:
      - models/forecaster_plan
      - reports/metrics/train_forecaster_plan.json:
          cache: false
      - reports/plots/forecaster_plan_loss.csv:
          cache: false
    metrics:
      - reports/headline/train_forecaster_plan.json:
          cache: false
  train_direct:
    cmd: python stages/train_direct.py --params params.yaml --data-dir data/processed --models-dir models --reports-dir reports
    deps:
      - stages/train_direct.py
      - src/uam_pinn/training/direct.py
      - src/uam_pinn/training/forecaster.py
      - src/uam_pinn/training/options.py
      - src/uam_pinn/models/config.py
      - src/uam_pinn/models/direct.py
      - src/uam_pinn/models/ensemble.py
      - src/uam_pinn/models/forecaster.py
      - src/uam_pinn/models/kinematic.py
      - src/uam_pinn/models/options.py
      - src/uam_pinn/models/pinn.py
      - src/uam_pinn/models/store.py
      - src/uam_pinn/models/target.py
      - src/uam_pinn/physics
      - src/uam_pinn/data/options.py
      - src/uam_pinn/data/pairs.py
      - src/uam_pinn/data/schema.py
      - src/uam_pinn/data/validate.py
      - src/uam_pinn/sim/vehicle.py
      - src/uam_pinn/sim/rotor.py
      - src/uam_pinn/pipeline/direct_config.py
      - src/uam_pinn/pipeline/forecaster_config.py
      - src/uam_pinn/pipeline/executors.py
      - src/uam_pinn/pipeline/params.py
      - src/uam_pinn/pipeline/stage.py
      - src/uam_pinn/pipeline/lockfile.py
      - src/uam_pinn/pipeline/headline.py
      - src/uam_pinn/errors.py
      - src/uam_pinn/io.py
      - data/processed/train.parquet
      - data/processed/val.parquet
    params:
      - base
      - forecaster
      - direct
      - forecast.horizons_s
    outs:
      - models/direct
      - models/direct_plan
      - reports/metrics/train_direct.json:
          cache: false
      - reports/plots/direct_loss.csv:
          cache: false
      - reports/plots/direct_plan_loss.csv:
          cache: false
    metrics:
      - reports/headline/train_direct.json:
          cache: false
  evaluate:
    cmd: python stages/evaluate.py --params params.yaml --data-dir data/processed --models-dir models --out-dir reports
    deps:
      - stages/evaluate.py
      - src/uam_pinn/data/options.py
      - src/uam_pinn/pipeline/executors.py
      - src/uam_pinn/training/options.py
      - src/uam_pinn/evaluation/onestep.py
      - src/uam_pinn/evaluation/rollout.py
      - src/uam_pinn/evaluation/suite.py
      - src/uam_pinn/evaluation/uncertainty.py
      - src/uam_pinn/models/config.py
      - src/uam_pinn/models/ensemble.py
      - src/uam_pinn/models/gmr.py
      - src/uam_pinn/models/loading.py
      - src/uam_pinn/models/naive.py
      - src/uam_pinn/models/options.py
      - src/uam_pinn/models/pinn.py
      - src/uam_pinn/models/predictor.py
      - src/uam_pinn/models/store.py
      - src/uam_pinn/models/target.py
      - src/uam_pinn/physics
      - src/uam_pinn/sim/vehicle.py
      - src/uam_pinn/sim/rotor.py
      - src/uam_pinn/data/pairs.py
      - src/uam_pinn/data/scaler.py
      - src/uam_pinn/data/schema.py
      - src/uam_pinn/data/validate.py
      - src/uam_pinn/reporting/evaluation.py
      - src/uam_pinn/reporting/paper.py
      - src/uam_pinn/reporting/figures.py
      - src/uam_pinn/errors.py
      - src/uam_pinn/io.py
      - src/uam_pinn/pipeline/params.py
      - src/uam_pinn/pipeline/stage.py
      - src/uam_pinn/pipeline/lockfile.py
      - src/uam_pinn/pipeline/headline.py
      - data/processed/test.parquet
      - data/processed/ood.parquet
      - data/processed/scaler.json
      - models/pinn
      - models/baselines/gmr
      - models/baselines/standard_nn
      - models/baselines/physics_free
      - models/baselines/persistence
      - models/baselines/constant_velocity
    params:
      - base
      - evaluate
    outs:
      - reports/tables/table3.md:
          cache: false
      - reports/tables/table3.csv:
          cache: false
      - reports/tables/extra_table3_ood.md:
          cache: false
      - reports/tables/extra_table3_ood.csv:
          cache: false
      - reports/tables/extra_uncertainty.md:
          cache: false
      - reports/tables/extra_uncertainty.csv:
          cache: false
      - reports/tables/extra_uncertainty_ood.md:
          cache: false
      - reports/tables/extra_uncertainty_ood.csv:
          cache: false
      - reports/tables/extra_per_state.md:
          cache: false
      - reports/tables/extra_per_state.csv:
          cache: false
      - reports/tables/extra_per_state_ood.md:
          cache: false
      - reports/tables/extra_per_state_ood.csv:
          cache: false
      - reports/tables/extra_rollout.md:
          cache: false
      - reports/tables/extra_rollout.csv:
          cache: false
      - reports/tables/extra_rollout_ood.md:
          cache: false
      - reports/tables/extra_rollout_ood.csv:
          cache: false
      - reports/figures/fig03_paths.png:
          cache: false
      - reports/figures/fig04_xyz.png:
          cache: false
      - reports/figures/fig05_epistemic.png:
          cache: false
      - reports/figures/fig06_aleatoric.png:
          cache: false
      - reports/figures/fig07_combined.png:
          cache: false
      - reports/figures/fig09_error_gradient.png:
          cache: false
      - reports/figures/fig10_models.png:
          cache: false
      - reports/figures/extra_calibration.png:
          cache: false
      - reports/figures/extra_error_vs_horizon.png:
          cache: false
      - reports/metrics/evaluate.json:
          cache: false
      - reports/plots/calibration.csv:
          cache: false
      - reports/plots/error_vs_horizon.csv:
          cache: false
    metrics:
      - reports/headline/evaluate.json:
          cache: false
  forecast:
    cmd: python stages/forecast.py --params params.yaml --data-dir data/processed --models-dir models --out-dir reports
    deps:
      - stages/forecast.py
      - src/uam_pinn/data/options.py
      - src/uam_pinn/pipeline/executors.py
      - src/uam_pinn/training/options.py
      - src/uam_pinn/evaluation
      - src/uam_pinn/models
      - src/uam_pinn/physics
      - src/uam_pinn/sim/vehicle.py
      - src/uam_pinn/sim/rotor.py
      - src/uam_pinn/data/pairs.py
      - src/uam_pinn/data/scaler.py
      - src/uam_pinn/data/schema.py
      - src/uam_pinn/data/validate.py
      - src/uam_pinn/reporting/forecast.py
      - src/uam_pinn/reporting/forecast_tables.py
      - src/uam_pinn/errors.py
      - src/uam_pinn/io.py
      - src/uam_pinn/pipeline/params.py
      - src/uam_pinn/pipeline/stage.py
      - src/uam_pinn/pipeline/lockfile.py
      - src/uam_pinn/pipeline/headline.py
      - src/uam_pinn/pipeline/forecast_config.py
      - data/processed/train.parquet
      - data/processed/val.parquet
      - data/processed/test.parquet
      - data/processed/ood.parquet
      - data/processed/scaler.json
      - models/pinn
      - models/baselines/gmr
      - models/baselines/standard_nn
      - models/baselines/physics_free
      - models/baselines/persistence
      - models/baselines/constant_velocity
      - models/forecaster
      - models/forecaster_plan
      - models/direct
      - models/direct_plan
    params:
      - base
      - forecast
    outs:
      - reports/tables/forecast.md:
          cache: false
      - reports/tables/forecast_ood.md:
          cache: false
      - reports/figures/extra_forecast_error_vs_horizon.png:
          cache: false
      - reports/metrics/forecast.json:
          cache: false
      - reports/plots/forecast_error_vs_horizon.csv:
          cache: false
      - reports/plots/forecast_error_vs_horizon_ood.csv:
          cache: false
    metrics:
      - reports/headline/forecast.json:
          cache: false
  encounters:
    cmd: python stages/encounters.py --params params.yaml --out-dir data/encounters --metrics reports/metrics/encounters.json
    deps:
      - stages/encounters.py
      - src/uam_pinn/sim
      - src/uam_pinn/physics
      - src/uam_pinn/data/schema.py
      - src/uam_pinn/data/options.py
      - src/uam_pinn/models/options.py
      - src/uam_pinn/training/options.py
      - src/uam_pinn/pipeline/executors.py
      - src/uam_pinn/pipeline/params.py
      - src/uam_pinn/pipeline/stage.py
      - src/uam_pinn/pipeline/lockfile.py
      - src/uam_pinn/pipeline/headline.py
      - src/uam_pinn/io.py
      - src/uam_pinn/errors.py
    params:
      - base
      - encounters.n_pairs
      - encounters.n_val_pairs
      - encounters.horizon_s
      - encounters.history_s
      - encounters.lead_in_s
      - encounters.future_step_s
      - encounters.miss_h_ft
      - encounters.miss_v_ft
      - encounters.miss_exponent
      - encounters.cpa_time_s
      - encounters.wind_speed_kt
      - encounters.manoeuvre_fraction
      - encounters.regime_fractions
      - encounters.turbulence_fractions
      - encounters.separation
    outs:
      - data/encounters
      - reports/metrics/encounters.json:
          cache: false
    metrics:
      - reports/headline/encounters.json:
          cache: false
  conflict:
    cmd: python stages/conflict.py --params params.yaml --encounters-dir data/encounters --models-dir models --out-dir reports
    deps:
      - stages/conflict.py
      - data/encounters
      - models/pinn
      - models/forecaster
      - models/forecaster_plan
      - src/uam_pinn/conflict
      - src/uam_pinn/evaluation
      - src/uam_pinn/models
      - src/uam_pinn/sim
      - src/uam_pinn/physics
      - src/uam_pinn/data
      - src/uam_pinn/reporting/conflict.py
      - src/uam_pinn/training/options.py
      - src/uam_pinn/pipeline/executors.py
      - src/uam_pinn/pipeline/params.py
      - src/uam_pinn/pipeline/stage.py
      - src/uam_pinn/pipeline/lockfile.py
      - src/uam_pinn/pipeline/headline.py
      - src/uam_pinn/io.py
      - src/uam_pinn/errors.py
    params:
      - base
      - encounters.horizon_s
      - encounters.history_s
      - encounters.separation
      - conflict
    outs:
      - reports/tables/conflict.md:
          cache: false
      - reports/tables/conflict.csv:
          cache: false
      - reports/figures/extra_conflict_reliability.png:
          cache: false
      - reports/metrics/conflict.json:
          cache: false
    metrics:
      - reports/headline/conflict.json:
          cache: false
  register:
    cmd: python stages/register.py --params params.yaml --data-dir data/processed --model-dir models/pinn --evaluation reports/metrics/evaluate.json --forecaster-dir models/forecaster --forecast reports/metrics/forecast.json --out reports/metrics/register.json
    deps:
      - stages/register.py
      - src/uam_pinn/serving/pyfunc_forecaster.py
      - src/uam_pinn/serving/forecasts.py
      - src/uam_pinn/data/options.py
      - src/uam_pinn/pipeline/executors.py
      - src/uam_pinn/training/options.py
      - src/uam_pinn/serving/registry.py
      - src/uam_pinn/serving/pyfunc_model.py
      - src/uam_pinn/models
      - src/uam_pinn/physics
      - src/uam_pinn/data/schema.py
      - src/uam_pinn/data/validate.py
      - src/uam_pinn/errors.py
      - src/uam_pinn/io.py
      - src/uam_pinn/pipeline/params.py
      - src/uam_pinn/pipeline/stage.py
      - src/uam_pinn/pipeline/lockfile.py
      - src/uam_pinn/pipeline/headline.py
      - models/pinn
      - models/forecaster
      - reports/metrics/evaluate.json
      - reports/metrics/forecast.json
      - data/processed/test.parquet
    params:
      - base
    outs:
      - reports/metrics/register.json:
          cache: false
    metrics:
      - reports/headline/register.json:
          cache: false
  report:
    cmd: python stages/report.py --reports-dir reports
    deps:
      - stages/report.py
      - src/uam_pinn/reporting/report.py
      - src/uam_pinn/reporting/paper.py
      - src/uam_pinn/reporting/forecast_tables.py
      - src/uam_pinn/reporting/conflict.py
      - src/uam_pinn/evaluation/bootstrap.py
      - src/uam_pinn/evaluation/segment_intervals.py
      - src/uam_pinn/evaluation/verdicts.py
      - src/uam_pinn/reporting/forecast_tables.py
      - src/uam_pinn/errors.py
      - src/uam_pinn/io.py
      - src/uam_pinn/pipeline/stage.py
      - src/uam_pinn/pipeline/lockfile.py
      - src/uam_pinn/pipeline/headline.py
      - reports/metrics/simulate.json
      - reports/metrics/preprocess.json
      - reports/metrics/train_pinn.json
      - reports/metrics/train_gmr.json
      - reports/metrics/train_standard_nn.json
      - reports/metrics/train_physics_free.json
      - reports/metrics/evaluate.json
      - reports/metrics/forecast.json
      - reports/metrics/conflict.json
      - reports/metrics/encounters.json
      - reports/metrics/register.json
      - reports/tables/table1.json
      - reports/tables/extra_physics_seeds.json
      - reports/tables/extra_forecast_seeds.json
      - reports/tables/extra_direct_forecast.json
    outs:
      - reports/REPORT.md:
          cache: false
      - reports/tables/table2.md:
          cache: false
    metrics:
      - reports/headline/report.json:
          cache: false
  sync_tracking:
    # Always runs, last: logs a run (tagged restored) for each stage of dvc.lock that the
    # tracking DB lacks and re-registers the models when the registry lacks them (see the stage).
    cmd: python stages/sync_tracking.py --params params.yaml
    always_changed: true
    deps:
      - stages/sync_tracking.py
      - src/uam_pinn/data/options.py
      - src/uam_pinn/data/schema.py
      - src/uam_pinn/errors.py
      - src/uam_pinn/io.py
      - src/uam_pinn/models
      - src/uam_pinn/physics
      - src/uam_pinn/pipeline/executors.py
      - src/uam_pinn/pipeline/params.py
      - src/uam_pinn/pipeline/stage.py
      - src/uam_pinn/pipeline/lockfile.py
      - src/uam_pinn/pipeline/headline.py
      - src/uam_pinn/pipeline/tracking/restore.py
      - src/uam_pinn/serving/registry.py
      - src/uam_pinn/serving/forecasts.py
      - src/uam_pinn/serving/pyfunc_forecaster.py
      - src/uam_pinn/training/options.py
      - reports/REPORT.md
