# The two commands of the README:  `make book` (whole book at paper scale)  and  `make test`.
# Both create the virtual environment .venv from the exact pins on first use.
PYTHON ?= python3
VENV   := .venv
PY     := $(VENV)/bin/python
STAMP  := $(VENV)/.installed

.PHONY: book book-dry test test-fast lint env clean site-check

env: $(STAMP)

$(STAMP): environment-requirements.txt pyproject.toml
	test -x $(PY) || $(PYTHON) -m venv $(VENV)
	$(PY) -m pip install --upgrade-strategy only-if-needed -r environment-requirements.txt
	$(PY) -m pip install --no-deps --no-build-isolation -e .
	$(PY) -m ipykernel install --sys-prefix --name python3 --display-name "Python 3 (kkl-fdi)"
	touch $(STAMP)

# The whole book, through the Snakemake workflow (workflow/Snakefile): only what changed is rerun,
# independent jobs run side by side on every core. `make book PROFILE=src/kkl_fdi/profiles/tiny.yaml`
# builds the tiny profile; `make book-dry` lists what would run and why.
book: $(STAMP)
	$(PY) tools/build_book.py $(if $(PROFILE),--profile $(PROFILE))

book-dry: $(STAMP)
	$(PY) tools/build_book.py --dry-run $(if $(PROFILE),--profile $(PROFILE))

# The tests without the workflow's builds (marker `workflow`) run on every core (pytest-xdist, one torch
# thread per worker: two workers of two threads each on two cores were slower than one), then the tiny
# build of the workflow and the tests that read it (and the cluster test, which skips without a SLURM).
XDIST := -n auto --maxprocesses 4
test: $(STAMP)
	OMP_NUM_THREADS=1 $(PY) -m pytest -m "not workflow" $(XDIST)
	$(PY) -m pytest -m workflow

# the tests without the tiny build of the workflow (marker `workflow`): a quick check of a change
test-fast: $(STAMP)
	OMP_NUM_THREADS=1 $(PY) -m pytest -m "not workflow" -q $(XDIST)

# ruff over the code and the notebooks, and nbstripout --verify (committed notebooks carry no outputs)
lint: $(STAMP)
	$(PY) tools/lint.py

# The built site in headless Chromium (Debian's package; installed here when missing and root).
site-check: $(STAMP)
	command -v chromium >/dev/null || { apt-get update -q && apt-get install -y -q chromium; }
	$(PY) tools/check_site.py _build/html

clean:
	rm -rf _build .snakemake
