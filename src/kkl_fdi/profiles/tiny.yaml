# Tiny profile for smoke tests: `python tools/build_book.py --profile src/kkl_fdi/profiles/tiny.yaml`
# or `papermill NB OUT -f tiny.yaml` (use the section of that notebook). Paper scale is the default.
01_model:
  t_end: 6.0
  n_samples: 800
  n_ic: 4
02_data:
  n_train: 3
  n_val: 2
  n_test: 3
  t_end: 6.0
  n_samples: 800
03_observer:
  epochs: 1
  batch_size: 512
  hidden: 32
  layers: 2
  pde_batch: 64
90_performance:
  n_traj: 4
  n_samples: 400
  n_ivp: 1
  pde_batch: 16
  n_online: 200
  ukf_batch: 4
04_bounds:
  n_lip: 50
  eval_seeds: [11]
  calib_seeds: [5]
05_isolation:
  calib_seeds: [21]
  eval_seeds: [31]
  noise_levels: [0.0, 0.02]
  subsample: [1, 2]
06_fault_case:
  t_end: 16.0
08_bank:
  epochs: 1
  max_samples: 4000
  hidden: 32
  layers: 2
  pde_batch: 16
09_benchmark:
  n_seeds: 1
  n_fault_free: 4
  n_calib: 4
  kinds: [bias, sigmoid]
  magnitudes: {bias: [1.0], sigmoid: [1.0]}
  multipliers: [1.0, 2.0]
  t_end: 8.0
  onset_range: [2.0, 3.0]
  window: 5.0
10_long_horizon:
  hours_calib: 0.04
  hours_eval: 0.04
  record_hours: 0.02
  calib_record_hours: 0.02
  block_s: 20.0
  tail_s: 10.0
  cost_seeds: 1
  cost_fault_free: 10
11_limit:
  slow_epochs: 1
  n_twins: 2
  n_noise: 4
  t_end: 8.0
  onset: 3.0
12_estimation:
  records: 2
  particles: 50
  every: 20
13_own_system:
  profile: quick
  fit_set:
    03_observer: {epochs: 3, hidden: 32, layers: 2, pde_batch: 64}
    02_data: {n_train: 3, n_test: 6, t_end: 8.0, n_samples: 1067}
    04_bounds: {n_lip: 50}
    10_long_horizon: {hours_calib: 0.04, hours_eval: 0.04, record_hours: 0.02, calib_record_hours: 0.02,
                      block_s: 20.0, tail_s: 10.0}
  records: 4
  seeds: 2
