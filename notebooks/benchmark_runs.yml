# The benchmark chapter: notebooks/09_benchmark.ipynb runs once per entry (papermill parameters); each
# run becomes a page, titled by its entry. The first is the paper's noise level. The workflow splits
# each run's records into jobs by chunks of seeds (workflow/jobs.py) and gathers them. To hold the
# build's budget, the paper's noise level leaves out what earlier builds showed to fail there: the bank
# of observers (its residuals cost 845 s of the run's 2680 s of CPU for the fewest detections of any
# KKL method; it runs on the ceiling's fewer records below, as a documented negative result) and the
# paper observer's signature-matched and manifold CUSUMs (about 0 % detection). Half the noise keeps the
# paper's five kinds.
- name: 09_benchmark_sigma_0.02
  title: "FDI benchmark, σ = 0.02"
  parameters: {label: sigma_0.02, sigma: 0.02,
               methods: [paper, paper-cusum-r, geometry, geometry-cusum-r, geometry-cusum-dr, geometry-glr,
                         geometry-manifold, geometry-slow-cusum-r, ukf, ukf-cusum]}
- name: 09_benchmark_sigma_0.01
  title: "FDI benchmark, σ = 0.01"
  parameters: {label: sigma_0.01, sigma: 0.01, n_seeds: 6, n_fault_free: 200,
               kinds: [failure, bias, sigmoid, noise, sinusoid],
               methods: [paper, paper-cusum-r, geometry, geometry-cusum-r, geometry-cusum-dr, ukf, ukf-cusum]}
# The true-model ceiling (kkl_fdi.ukf.bias_bank; notebook 11 sets it beside the best KKL method) and the
# hybrid (kkl_fdi.hybrid: the same bank anchored on the geometry observer, and started from the prior): a
# bank of six filters per record costs about as much as the rest of a record's methods together, so they
# run on fewer records per cell (three per kind, magnitude and sensor), with the methods they are compared
# with, the bank of observers, and every fault kind. A bank's time goes mostly to its per-step overhead,
# so each chunk job evaluates its records in one batch (chunk: 300). The threshold sweep reaches down to
# 0.1 × each calibrated threshold: a bank's fault-free maxima are heavy-tailed (a calibration record whose
# filters converge late sets h), and the comparison at matched false-alarm rates needs each method's own
# false-alarm-free point, not the sweep's floor.
- name: 09_benchmark_ceiling
  title: "FDI benchmark, the ceiling and the hybrid (σ = 0.02)"
  parameters: {label: ceiling, sigma: 0.02, n_seeds: 3, n_fault_free: 60, n_calib: 60, chunk: 300,
               multipliers: [0.1, 0.2, 0.3, 0.4, 0.5, 0.7, 0.85, 0.9, 0.95, 1.0, 1.05, 1.1, 1.2, 1.35, 1.5, 1.75, 2.0,
                             2.5, 3.0, 5.0, 10.0],
               methods: [paper, paper-cusum-r, geometry, geometry-cusum-r, ukf-cusum, bank, bank-cusum,
                         ceiling, hybrid-glr, hybrid-prior]}
