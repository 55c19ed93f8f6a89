# The benchmark chapter: notebooks/09_benchmark.ipynb runs once per entry (papermill parameters); each
# run becomes a page, titled by its entry. The first is the paper's noise level. The workflow splits
# each run's records into jobs by chunks of seeds (workflow/jobs.py) and gathers them. Half the noise
# keeps the paper's five kinds and leaves out the bank (7 % detection at σ = 0.02; its residuals cost
# 66 s of this run), to hold the build's budget.
- name: 09_benchmark_sigma_0.02
  title: "FDI benchmark, σ = 0.02"
  parameters: {label: sigma_0.02, sigma: 0.02}
- name: 09_benchmark_sigma_0.01
  title: "FDI benchmark, σ = 0.01"
  parameters: {label: sigma_0.01, sigma: 0.01, n_seeds: 6, n_fault_free: 200,
               kinds: [failure, bias, sigmoid, noise, sinusoid],
               methods: [paper, paper-cusum-r, geometry, geometry-cusum-r, geometry-cusum-dr, ukf, ukf-cusum]}
