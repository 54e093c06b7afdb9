# uam-pinn pipeline parameters. Validated by src/uam_pinn/params.py: an unknown key, a wrong
# type or an out-of-range value stops the stage with one line naming the key.
base:
  seed: 42          # every random draw derives from (seed, stream, run index)
  dt_s: 0.005       # integration / sample step (s), 200 Hz as GUAM

simulate:
  n_segments: 1000        # training-distribution segments (one 20 s window per run)
  n_ood_segments: 100     # out-of-distribution segments (wind/turbulence above training)
  run_duration_s: 80.0
  segment_duration_s: 20.0  # 4001 samples at 200 Hz
  regime_fractions: {hover: 0.34, transition: 0.33, cruise: 0.33}
  turbulence_fractions: {none: 0.25, light: 0.25, moderate: 0.25, severe: 0.25}
  reference_fractions: {ramp: 0.34, sinusoid: 0.33, bezier: 0.33}
  takeoff_landing_fraction: 0.3   # hover runs whose window lifts off from or lands on the ground (z = 0)
  wind:
    mean_speed_kt: [0.0, 15.0]      # mean wind speed range (direction uniform)
    gusts_max: 2                    # 0..gusts_max discrete 1-cosine gusts per run
    gust_amplitude_fps: [0.0, 10.0]
    gust_duration_s: [1.0, 5.0]
  ood:
    mean_speed_kt: [20.0, 30.0]     # must lie above wind.mean_speed_kt
    turbulence_scale: 1.5           # Dryden W20 = 1.5 x severe (labelled 'extreme')
    gust_amplitude_fps: [10.0, 20.0]
  sensor_noise:
    enabled: true                   # noise on the 12 recorded states; derivatives stay exact
    position_ft: 0.1
    velocity_fps: 0.05
    rate_rps: 0.002
    angle_rad: 0.001
  glitches:
    rate: 0.0005                    # outliers per sample, flagged in injected_glitch
    magnitude_sigma: 8.0            # size in units of the segment's std of that state
  chunk_size: 600                   # most runs integrated together per process (training + OOD runs share chunks)
  workers: 2                        # processes (this machine has 2 cores)
  executor: local          # local (worker processes) | ray (Ray tasks; pip install -e '.[ray]')
  ray_address: null        # null: a local Ray for the stage; auto | ray://HOST:10001
  ray_cpus_per_chunk: 1.0  # CPUs Ray reserves per chunk

preprocess:
  filter:
    window: 21              # centred moving-average window (samples, odd): 0.1 s
    k: 4.0                  # Tukey fence multiplier on the deviation IQR (chosen from the k sweep table)
    k_sweep: [1.5, 2.0, 3.0, 4.0, 6.0]   # scored in reports/tables/extra_filter_k_sweep.md
    sweep_segments: 50      # segments the sweep is scored on
    max_flagged_fraction: 0.05   # segments with more flagged samples are dropped and counted
    smoothing_window: 0     # optional moving-average smoothing after cleaning (0 = off)
  derivative:
    method: savgol          # savgol | central
    window: 11
    order: 3
  train_fraction: 0.8       # train + validation share per regime x turbulence stratum, whole segments;
                            # the rest is the test split
  validation_fraction: 0.125  # share of those held out for validation (0.1 of all): every post-hoc
                            # choice (filter k, Kalman noise, spreads, recalibration) is fitted on it
  chunk_segments: 100       # segments held in memory at once

model:                      # every network: PINN members, physics-free members, standard NN
  hidden: [128, 128]        # paper: two hidden layers of 128
  activation: relu
  target: delta             # delta: predict (s_{t+h} - s_t)/std (docs/design.md); absolute: the paper's literal reading
  horizon_steps: 1          # h = 1 x 5 ms, the paper's next-step prediction
  data_loss: nll            # nll (paper Eq. 13) | beta_nll | mse
  beta: 0.5                 # beta-NLL exponent (only for data_loss: beta_nll)

physics:
  lam: 1.0                  # lambda: L = L_data + lam (L_trans + L_rot); 0 = physics-free
  derivative: jvp           # jvp (default) | finite_difference (ablation)
  residual_scale: derivative  # residual / training std of s_dot (docs/design.md). 'increment' divides by the
                            # std of s_dot(t+h) - s_dot(t) instead; with lam = 1 that made one-step errors
                            # worse than lam = 0 (x MAE 0.65 vs 0.42 of persistence, 4 members, 15 epochs)

ensemble:
  members: 50               # paper: 50
  shards: 2                 # members are split into shards (one vectorised network each)
  workers: 1                # shard processes in parallel (1 = one shard after another using all cores)
  bootstrap: false          # each member on its own bootstrap resample of training segments
  executor: local           # local (processes, `workers`) | ray (Ray tasks; pip install -e '.[ray]')
  ray_address: null         # null: a local Ray for the stage; auto | ray://HOST:10001
  ray_cpus_per_shard: 1.0   # CPUs per shard task (also its torch threads unless train.threads)
  ray_gpus_per_shard: 0.0   # GPUs per shard task (with train.device auto/cuda)

train:                      # paper Table 2, but for epochs
  epochs: 50                # Table 2: 100 (Table 1's t1-optimal row trains 100); cut to 50 to keep the
                            # default repro within 30 minutes on a slow 2-core VM (README)
  lr: 0.005                 # Table 2's best value; the paper's text says 1e-5
  batch_size: 256
  stride: 200               # one pair every 200 samples (1 s): ~14,000 pairs/epoch from 699 training
                            # segments (stride 100 took 10.6 + 8.8 min for the PINN and its physics-free
                            # twin: over the 30-minute budget once the forecast stages were added)
  n_segments: 1000          # training segments used (Table 1 uses 50 and 1000)
  device: auto              # auto: CUDA when available, else CPU
  threads: 0                # torch threads per shard process (0 = cores / workers)

baselines:                  # the networks reuse model / train / ensemble (same data, split, horizon)
  gmr:
    n_components: 8         # mixture components of the joint (s_t, increment) density
    covariance_type: full   # full | diag
    max_samples: 20000      # training pairs the EM fit sees (random subset, seeded)
    max_iter: 300
    reg_covar: 1.0e-6       # added to each covariance diagonal (normalised units^2)

evaluate:
  stride: 10                # one-step metrics on every 10th pair of each test/OOD segment (0.05 s)
  rollout_segments: 60      # test/OOD segments rolled out over their whole 20 s (figures, extra_rollout);
                            # 0 = all. The forecast stage scores every segment at every horizon.
  rollout_horizons_s: [0.1, 1.0, 5.0, 10.0, 20.0]
  coverage_levels: [0.1, 0.2, 0.3, 0.4, 0.5, 0.6, 0.7, 0.8, 0.9, 0.95, 0.99]

forecaster:                 # our forecaster: own-frame 1.8 s history, learned 0.1 s step, multi-step NLL on the truth
  history_s: 1.8            # measured history it sees, subsampled every history_step_s (1.0 s until
                            # 2026-12-24; 1.8 s chosen on validation, docs/design.md; with the fit
                            # below it needs forecast.history_s and encounters.history_s >= 2.0)
  history_step_s: 0.1
  history_fit_s: 0.2        # each buffered state: the least-squares line through the last 0.2 s of
                            # samples before it (0 = the raw sample; docs/design.md "The forecaster")
  step_s: 0.1               # learned step (must equal history_step_s)
  members: 10
  hidden: [128, 128]
  activation: relu
  epochs: 8                 # early stopping on the validation split (patience)
  lr: 0.003                 # peak learning rate; with lr_schedule cosine annealed to 0 over the epochs
  lr_schedule: cosine       # constant | cosine (chosen on validation, docs/design.md "The forecaster")
  batch_size: 512
  unroll: 5                 # steps unrolled per training sequence (its own predictions fed back)
  step_decay: 1.0           # weight of unroll step k: step_decay^k
  beta: 0.0                 # beta-NLL exponent (0 = plain Gaussian NLL)
  origins_stride_s: 0.3     # training sequences every 0.3 s of each training segment (0.2 s: 285 s
                            # per model; cut to fit the two forecasters into the 30-minute repro)
  patience: 3
  max_val_sequences: 20000
  noise:                    # sensor-scale noise on the training inputs (sigmas shared with the plan model)
    enabled: false          # off for the forecaster since 2026-12-24 (validation: docs/design.md)
    position_ft: 0.1
    velocity_fps: 0.05
    rate_rps: 0.002
    angle_rad: 0.001
  kinematic_prior: true     # learn the residual over the step the current body velocity and rates give
  threads: 0                # torch threads (0 = torch default)

forecaster_plan:            # the plan model (stage train_forecaster_plan): the forecaster above, also
                            # fed the flight plan (ref_*: the reference the controller tracks)
  lookahead_s: [0.0, 0.1, 0.5, 1.0, 2.0]   # plan points each learned step sees, after its start
  plan_prior: true          # learn the residual over the plan's own motion in each step (needs 0
                            # and forecaster.step_s among lookahead_s)
  noise_injection: true     # forecaster.noise's sigmas on the plan model's training inputs (kept:
                            # without it the plan model loses at 15 s on validation, docs/design.md)

direct:                     # the direct forecasters (stage train_direct: direct, direct_plan): the forecaster's
                            # own-frame history above, every forecast.horizons_s predicted in one network call
                            # (multi-step: 150 chained calls to 15 s); optimiser, batch, schedule, patience and
                            # noise sigmas are forecaster's (docs/design.md "The direct forecaster")
  members: 10
  hidden: [256, 256]
  epochs: 10                # early stopping on validation (forecaster.patience)
  origins_stride_s: 0.3     # a training sample every 0.3 s of each training segment. The study's choice
                            # on validation, 0.1 s and 20 epochs, trains ~2 x 120 s; these two cuts for the
                            # 30-minute repro cost little there (docs/design.md "The direct forecaster")
  noise_injection: false    # sensor-scale noise on direct's training inputs
  plan_lookahead_s: [0.0, 0.5, 1.0, 2.0, 3.0, 5.0, 7.5, 10.0, 12.5, 15.0]   # direct_plan: plan points
                            # it sees, seconds after the origin (every forecast horizon among them)
  plan_prior: blend         # cv | plan | blend: direct_plan's position is learned over cv + w_h (plan - cv)
  plan_from_s: 5.0          # blend: w_h = 1 (the plan itself) from this horizon on, least squares below it
  plan_noise_injection: true   # sensor-scale noise on direct_plan's training inputs

forecast:                   # the forecast protocol (docs/design.md), every model and baseline vs the truth
  origin_step_s: 2.0        # a forecast origin every 2 s of each test / OOD segment (0.5 s: the two
                            # 50-member 5 ms ensembles alone took ~21 min to roll out; see README) ...
  history_s: 2.0            # ... once 2 s of measured history exist
  horizons_s: [0.5, 1.0, 2.0, 5.0, 10.0, 15.0]   # a horizon is scored where the segment holds its truth
  fit_window_s: 1.0         # kinematic baselines: least-squares fit over the last 1 s of positions
  imm_rate_hz: 20.0         # IMM Kalman update rate (the 200 Hz history is subsampled)
  imm_tune_origins: 2000    # validation origins the IMM noise grid search sees
  n_paths: 2                # sample paths of a single probabilistic model (GMR: 21 ms per step at 8 paths);
                            # ensembles: one path per member
  max_members: 10           # the 5 ms one-step ensembles (PINN, physics-free) roll out their first 10
                            # members here, as in the conflict stage (all 50: 336 s of the stage's 492 s)
  n_boot: 1000              # paired bootstrap resamples (over segments) per interval

encounters:                 # pairs of aircraft flown towards each other (stage encounters)
  n_pairs: 500              # scored pairs
  n_val_pairs: 200          # validation pairs: the CV spread and the IMM noise are fitted on them
  horizon_s: 15.0           # the outcome window after the forecast time
  history_s: 2.0            # measured history before it
  lead_in_s: 8.0            # settling before the history
  future_step_s: 0.05       # stored truth after the forecast time (the outcome uses full rate)
  miss_h_ft: 3000.0         # planned horizontal miss = miss_h_ft * u^2, u ~ U[0, 1]
  miss_v_ft: 500.0          # planned vertical offset = miss_v_ft * u^2
  miss_exponent: 2.0
  cpa_time_s: [4.0, 12.0]   # planned time of closest approach after the forecast time
  wind_speed_kt: [0.0, 15.0]
  manoeuvre_fraction: 0.5   # aircraft that turn or change speed during the horizon
  regime_fractions: {hover: 0.34, transition: 0.33, cruise: 0.33}   # per aircraft
  turbulence_fractions: {none: 0.25, light: 0.25, moderate: 0.25, severe: 0.25}
  separation:               # loss of separation: both minima violated at once
    - {h_ft: 500.0, v_ft: 100.0}
    - {h_ft: 2000.0, v_ft: 250.0}
  chunk_pairs: 100          # pairs flown together (memory; execution only)
  workers: 2                # processes (execution only)

conflict:                   # P(loss of separation) scored against the simulated outcomes
  step_s: 0.5               # forecast interpolated to this time grid
  fit_window_s: 1.0
  n_samples: 1000           # Monte Carlo samples per pair
  band: 0.9                 # central band of time and distance of closest approach
  n_bins: 10                # reliability diagram bins
  detection: 0.9            # false-alert rate reported at this detection rate
  min_bin_count: 30         # bins with fewer encounters are not judged
  n_paths: 8
  max_members: 10           # one-step ensembles (the PINN) roll out their first 10 members here
                            # (50: 180 s of the stage, cut for the 30-minute budget)
  imm_tune: true
  models: [pinn, forecaster, forecaster_plan]   # learned models scored besides CV and the IMM
                            # (forecaster_plan also sees both aircraft's flight plans)

tracking:
  required: false           # false: tracking server unreachable -> one warning, outputs still written
