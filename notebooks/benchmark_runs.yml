# The benchmark chapter: notebooks/09_benchmark.ipynb runs once per entry (papermill parameters); each
# run becomes a page, titled by its entry. The first is the paper's noise level. The workflow splits
# each run's records into jobs by chunks of seeds (workflow/jobs.py) and gathers them. Half the noise
# keeps the paper's five kinds and leaves out the bank (it detects few faults at σ = 0.02, and its
# residuals cost about a minute of that run), to hold the build's budget.
- name: 09_benchmark_sigma_0.02
  title: "FDI benchmark, σ = 0.02"
  parameters: {label: sigma_0.02, sigma: 0.02}
- name: 09_benchmark_sigma_0.01
  title: "FDI benchmark, σ = 0.01"
  parameters: {label: sigma_0.01, sigma: 0.01, n_seeds: 6, n_fault_free: 200,
               kinds: [failure, bias, sigmoid, noise, sinusoid],
               methods: [paper, paper-cusum-r, geometry, geometry-cusum-r, geometry-cusum-dr, ukf, ukf-cusum]}
# The true-model ceiling (kkl_fdi.ukf.bias_bank; notebook 11 sets it beside the best KKL method): a bank of
# six filters per record costs about as much as the rest of a record's methods together, so it runs on
# fewer records per cell, with the methods it is compared with and every fault kind.
- name: 09_benchmark_ceiling
  title: "FDI benchmark, the ceiling (σ = 0.02)"
  parameters: {label: ceiling, sigma: 0.02, n_seeds: 1, n_fault_free: 60, n_calib: 60,
               methods: [paper, paper-cusum-r, geometry, geometry-cusum-r, ukf-cusum, ceiling]}
