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
  - caption: Reference
    chapters:
      - file: notebooks/90_performance
      - file: book/references
