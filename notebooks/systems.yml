# Further systems, run through the same notebooks with papermill parameters (no copied notebooks).
# Each entry runs its notebooks in order, with its own artefact folder (<artifacts>/systems/<name>).
# A notebook's entry gives its `parameters` (they override the notebook's defaults) and may give a
# `title`; the templates 06_fault_case and 09_benchmark must. Every page is titled
# "<system title>: <page title>", the page title defaulting to the notebook's own heading.
# The further systems' benchmarks keep the paper's five fault kinds (the field's kinds cost records, and
# the main network's benchmark has them); the 6-node network runs no bank (it failed on the main network
# and on the Rössler system, and its 3 trainings cost about 100 s of the build).
- name: kuramoto6
  title: "Random Kuramoto network (6 nodes)"
  notebooks:
    01_model:
      parameters: {form: random, n_nodes: 6, measured: [1, 2, 3], random_seed: 7}
    02_data:
      parameters: {n_train: 30, n_val: 6, n_test: 50}
    03_observer:
      parameters: {epochs: 15}
    04_bounds:
      parameters: {eval_seeds: [11, 12], calib_seeds: [5, 6, 7, 8]}
    05_isolation:
      parameters: {eval_seeds: [31, 32], calib_seeds: [21, 22, 23, 24], noise_levels: [0.0, 0.01, 0.02, 0.04]}
    06_fault_case:
      title: "Fault case: bias on sensor 2 of 1 at 10 s"
      parameters:
        case: custom
        faults: [{kind: bias, sensor: 2, onset: 10.0, magnitude: 1.0}]
    09_benchmark:
      title: "FDI benchmark"
      parameters: {label: kuramoto6, n_seeds: 6, n_fault_free: 200,
                   kinds: [failure, bias, sigmoid, noise, sinusoid]}
- name: rossler
  title: "Rössler system (x1, x2 measured)"
  notebooks:
    01_model:
      parameters: {system_config: {system: rossler, measured: [1, 2]}}
    02_data: {}
    03_observer: {}
    04_bounds: {}
    05_isolation: {}
    06_fault_case:
      title: "Fault case: bias on sensor 2 of 0.5 at 10 s"
      parameters:
        case: custom
        faults: [{kind: bias, sensor: 2, onset: 10.0, magnitude: 0.5}]
    08_bank: {}
    09_benchmark:
      title: "FDI benchmark"
      # paper-hybrid-glr: the hybrid anchored on the paper's observer (issue 24's Rössler row, about 40 s of
      # the build); paper-glr and paper-manifold are left out to pay for it: on this system the first made
      # paper-cusum-r's decision on 99.8 % of records and multipliers (86.0 against 85.8 % of the faults
      # detected at ×1), and the second detected less (the stop-38 build)
      parameters: {label: rossler, kinds: [failure, bias, sigmoid, noise, sinusoid],
                   methods: [paper, paper-cusum-r, ukf, ukf-cusum, bank, bank-cusum, paper-hybrid-glr]}
