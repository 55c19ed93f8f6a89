# The five cases of Fig. 2: the book build runs notebooks/06_fault_case.ipynb once per entry with
# papermill; each run becomes a page, titled by its entry. Change a case's parameters here (any
# parameter of the template); the workflow then reruns that case and the pages that read it.
- name: 06_case_a
  title: "Fig. 2 (a): Complete failure of sensor 4"
  parameters: {case: a}
- name: 06_case_b
  title: "Fig. 2 (b): Abrupt degradation of sensors 1 and 5"
  parameters: {case: b}
- name: 06_case_c
  title: "Fig. 2 (c): Smooth sigmoidal fault in sensor 2"
  parameters: {case: c}
- name: 06_case_d
  title: "Fig. 2 (d): Gradually increasing white noise in sensor 3"
  parameters: {case: d}
- name: 06_case_e
  title: "Fig. 2 (e): Gradually increasing sinusoid in sensor 3"
  parameters: {case: e}
