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
  - caption: Reference
    chapters:
      - file: notebooks/90_performance
      - file: book/references
