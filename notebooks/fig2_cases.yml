# The five cases of Fig. 2: the book build runs notebooks/06_fault_case.ipynb once per entry with
# papermill; each run becomes a page. Change a case's parameters here (any parameter of the template).
- name: 06_case_a
  parameters: {case: a}
- name: 06_case_b
  parameters: {case: b}
- name: 06_case_c
  parameters: {case: c}
- name: 06_case_d
  parameters: {case: d}
- name: 06_case_e
  parameters: {case: e}
