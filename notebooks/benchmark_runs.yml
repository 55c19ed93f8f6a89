# The benchmark chapter: notebooks/09_benchmark.ipynb runs once per entry (papermill parameters); each
# run becomes a page. The first is the paper's noise level.
- name: 09_benchmark_sigma_0.02
  parameters: {label: sigma_0.02, sigma: 0.02}
- name: 09_benchmark_sigma_0.01
  parameters: {label: sigma_0.01, sigma: 0.01, n_seeds: 6, n_fault_free: 200}
