format: jb-book
root: book/intro
parts:
  - caption: The paper
    chapters:
      - file: book/problem
      - file: notebooks/01_model
      - file: notebooks/02_data
      - file: notebooks/03_observer
  - caption: Bounds and thresholds
    chapters:
      - file: book/theory
      - file: notebooks/04_bounds
      - file: notebooks/05_isolation
  - caption: Fault detection and isolation (Fig. 2)
    chapters:
      - file: notebooks/07_fig2
        sections:
          - file: notebooks/06_case_a
          - file: notebooks/06_case_b
          - file: notebooks/06_case_c
          - file: notebooks/06_case_d
          - file: notebooks/06_case_e
      - file: book/cli
  - caption: Beyond the paper
    chapters:
      - file: book/beyond
        sections:
          - file: notebooks/08_bank
          - file: notebooks/09_benchmark_sigma_0.02
          - file: notebooks/09_benchmark_sigma_0.01
          - file: notebooks/09_benchmark_ceiling
          - file: notebooks/10_long_horizon
          - file: notebooks/11_limit
          - file: notebooks/12_estimation
      - file: book/systems
        sections:
          - file: notebooks/13_own_system
          - file: notebooks/sys_kuramoto6_01_model
          - file: notebooks/sys_kuramoto6_02_data
          - file: notebooks/sys_kuramoto6_03_observer
          - file: notebooks/sys_kuramoto6_04_bounds
          - file: notebooks/sys_kuramoto6_05_isolation
          - file: notebooks/sys_kuramoto6_06_fault_case
          - file: notebooks/sys_kuramoto6_09_benchmark
          - file: notebooks/sys_rossler_01_model
          - file: notebooks/sys_rossler_02_data
          - file: notebooks/sys_rossler_03_observer
          - file: notebooks/sys_rossler_04_bounds
          - file: notebooks/sys_rossler_05_isolation
          - file: notebooks/sys_rossler_06_fault_case
          - file: notebooks/sys_rossler_08_bank
          - file: notebooks/sys_rossler_09_benchmark
  - caption: Reference
    chapters:
      - file: notebooks/90_performance
      - file: book/references
