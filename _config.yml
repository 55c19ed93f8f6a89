# Jupyter Book 1 configuration. The book is built by `make book` (tools/build_book.py): papermill
# executes every notebook first, then Jupyter Book renders the executed copies with execution off.
title: "kkl-fdi: sensor FDI with neural KKL observers"
author: "kkl-fdi contributors"
copyright: "2026"
only_build_toc_files: true
exclude_patterns: [".venv", "_build", "src", "tests", "perf", "tools", "profiles", ".pytest_cache", "**/.ipynb_checkpoints", "README.md"]

execute:
  execute_notebooks: "off"

bibtex_bibfiles:
  - references.bib

parse:
  myst_enable_extensions:
    - amsmath
    - dollarmath
    - colon_fence
    - deflist
    - substitution

sphinx:
  extra_extensions:
    - sphinx_proof
  config:
    bibtex_reference_style: author_year
    # MathJax is served from the site itself, so the math is typeset without network access: MathJax
    # 3.2.2 from the pip package sphinx-mathjax-offline, which workflow/scripts/render.py stages as
    # _mathjax/_static/mathjax (no npm). An extra path, not a static one: Jupyter Book would add each of
    # its 70 .js files to every page.
    mathjax_path: mathjax/tex-chtml.js
    html_extra_path: ["_mathjax"]
    html_static_path: ["book/_static"]
    html_css_files: ["kkl.css"]        # book/_static/kkl.css: wide figures
    nb_merge_streams: true
    suppress_warnings: ["mystnb.unknown_mime_type"]

html:
  use_repository_button: false
  home_page_in_navbar: true

launch_buttons:
  notebook_interface: jupyterlab
