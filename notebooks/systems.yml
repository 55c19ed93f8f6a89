# Further systems, run through the same notebooks with papermill parameters (no copied notebooks).
# Each entry runs its notebooks in order, with its own artefact folder (<artifacts>/systems/<name>);
# the parameters given here override the notebooks' defaults. Every page gets the system's title.
- name: kuramoto6
  title: "Random Kuramoto network (6 nodes)"
  notebooks:
    01_model: {form: random, n_nodes: 6, measured: [1, 2, 3], random_seed: 7}
    02_data: {n_train: 30, n_val: 6, n_test: 50}
    03_observer: {epochs: 15}
    04_bounds: {eval_seeds: [11, 12], calib_seeds: [5, 6, 7, 8]}
    05_isolation: {eval_seeds: [31, 32], calib_seeds: [21, 22, 23, 24], noise_levels: [0.0, 0.01, 0.02, 0.04]}
    06_fault_case:
      case: custom
      faults: [{kind: bias, sensor: 2, onset: 10.0, magnitude: 1.0}]
    08_bank: {epochs: 10}
    09_benchmark: {label: kuramoto6, n_seeds: 6, n_fault_free: 200}
- name: rossler
  title: "Rössler system (x1, x2 measured)"
  notebooks:
    01_model: {system_config: {system: rossler, measured: [1, 2]}}
    02_data: {}
    03_observer: {}
    04_bounds: {}
    05_isolation: {}
    06_fault_case:
      case: custom
      faults: [{kind: bias, sensor: 2, onset: 10.0, magnitude: 0.5}]
    08_bank: {}
    09_benchmark: {label: rossler}
