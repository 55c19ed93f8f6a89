# The benchmark chapter: notebooks/09_benchmark.ipynb runs once per entry (papermill parameters); each
# run becomes a page, titled by its entry. The first is the paper's noise level. The workflow splits
# each run's records into jobs by chunks of seeds (workflow/jobs.py) and gathers them.
- name: 09_benchmark_sigma_0.02
  title: "FDI benchmark, σ = 0.02"
  parameters: {label: sigma_0.02, sigma: 0.02}
- name: 09_benchmark_sigma_0.01
  title: "FDI benchmark, σ = 0.01"
  parameters: {label: sigma_0.01, sigma: 0.01, n_seeds: 6, n_fault_free: 200}
