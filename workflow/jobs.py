"""The book's jobs, declared as data: read by ``workflow/Snakefile``, the job runner and the tests.

The run files are the one place that says which pages exist:

* ``notebooks/fig2_cases.yml`` — one page per Fig. 2 case (``06_fault_case`` run once per entry);
* ``notebooks/benchmark_runs.yml`` — one benchmark page per entry (``09_benchmark``);
* ``notebooks/systems.yml`` — the chain of notebooks again, once per further system.

Every entry carries its page title. :func:`job_table` turns them into jobs. A notebook job executes
one notebook with papermill; the other jobs are the heavy computations that the notebooks only read:
training an observer (one job per variant and per left-out sensor of the bank) and the benchmark
(calibration, chunks of records split by seed, and the gathering of the chunks). Each job declares
the files it reads (the source notebook or the job script, the package modules it imports, the
artefacts of earlier jobs) and the files it writes, so the workflow engine reruns exactly what a
change touches.

Errors in the run files (an unknown notebook or parameter, a duplicate page name, a missing title)
raise :class:`RunFileError` naming the file and the entry, before any job starts.

Nothing is restated here: a job's parameters are the keys of the library's dataclasses and of the book's
recipes (:func:`keys`), its files come from :mod:`kkl_fdi.layout` (given the chain's artefact folder relative
to the repository), and the package modules a script job imports are read from its function in
``workflow/scripts/run_job.py`` (:func:`script_imports`). This module imports no package at its top, so the
job runner can fix the thread count before numpy loads.
"""
from __future__ import annotations

import ast
import functools
import json
import math
from dataclasses import asdict, dataclass, field
from pathlib import Path

import yaml

ROOT = Path(__file__).resolve().parents[1]

#: One statement that keeps rfc3987-syntax from loading in a process. jsonschema (through nbformat, which
#: papermill and a page's first ``glue`` import) imports that package when it is installed, and it builds a
#: parser at import, 2.4 s per process on this machine, for a URI format check nbformat never uses. The
#: runner and the render run it (:func:`skip_rfc3987`), and so do each page's kernel (its IPython startup
#: file, ``run_job.kernel_startup``) and the render's jupyter-book process (``render.JB_MAIN``). It leaves
#: no name behind, so a page never finds a ``sys`` it did not import.
NO_RFC3987 = '__import__("sys").modules.setdefault("rfc3987_syntax", None)\n'


def skip_rfc3987() -> None:
    """Run :data:`NO_RFC3987` in this process (before anything imports nbformat)."""
    exec(NO_RFC3987)
NB_DIR = ROOT / "notebooks"
PKG = ROOT / "src" / "kkl_fdi"
BUILD = "_build"
ART = f"{BUILD}/artifacts"            # the main chain's artefacts (kkl_fdi.artifacts.artifacts_dir)
EXECUTED = f"{BUILD}/executed/notebooks"
TIMINGS = f"{BUILD}/logs/jobs"         # one JSON per job: start, end, wall and CPU seconds
RUNNER = "workflow/scripts/run_job.py"
#: The notebooks of one chain, in order. 06 and 09 are templates: the main chain runs them once per
#: entry of fig2_cases.yml and benchmark_runs.yml; a further system lists them with their parameters.
CHAIN = ("01_model", "02_data", "03_observer", "04_bounds", "05_isolation", "06_fault_case", "08_bank",
         "09_benchmark")
TEMPLATES = ("06_fault_case", "09_benchmark")
#: Benchmark records per chunk job (records are split by their seed index, see kkl_fdi.benchmark), for a run
#: of KKL and UKF methods only; a run with banks of filters counts each record at its cost (bench_record_seconds).
RECORDS_PER_JOB = 320
#: Seconds per benchmark record on one core at paper scale, for the KKL and UKF methods together, and for
#: each bank of filters (the ceiling, the hybrids: kkl_fdi.benchmark.ON_REQUEST) on top. From the job records
#: of a paper-scale build: the σ = 0.02 chunks (about 330 records, no bank) take 70–125 s, the ceiling's
#: chunks (three banks) about 0.9 s a record.
RECORD_S, BANK_RECORD_S = 0.13, 0.4


class RunFileError(ValueError):
    """A run file (or a profile) names something that does not exist, or misses a required key."""


@dataclass
class Job:
    name: str                       # unique; a notebook job's name is its page name
    kind: str                       # notebook | setup | data | train | train_bank | bench_calib | bench_chunk
    #                                 | bench_gather | long_part | long_gather | limit | estimation | fit
    chain: str                      # "main" or the name of a further system
    artifacts: str                  # the chain's artefact folder, relative to the repository
    params: dict                    # papermill parameters (notebook) or the job's own arguments
    reads: list = field(default_factory=list)     # artefacts of earlier jobs
    writes: list = field(default_factory=list)    # artefacts this job writes
    notebook: str | None = None     # source notebook (stem) of a notebook job
    title: str | None = None        # page title of a notebook job ("# ..." replaces the first heading)
    chain_title: str | None = None  # prefix of every page of a further system
    kind_cells: str = "phase"       # which tagged cells a notebook keeps (kkl_fdi.book.pages.select_cells)
    threads: int = 1
    records: int = 0                # benchmark records the job simulates (for its cost estimate only)

    @property
    def executed(self) -> str | None:
        return f"{EXECUTED}/{self.name}.ipynb" if self.kind == "notebook" else None

    @property
    def timing(self) -> str:
        return f"{TIMINGS}/{self.name}.json"

    @property
    def code(self) -> list:
        """The code the job runs: its notebook or script, the runner, and the package modules."""
        src = [f"notebooks/{self.notebook}.ipynb"] if self.notebook else []
        return src + [RUNNER, "workflow/jobs.py"] + package_files(self)

    @property
    def inputs(self) -> list:
        return sorted(set(self.code) | set(self.reads))

    @property
    def outputs(self) -> list:
        out = list(self.writes) + [self.timing]
        return out + ([self.executed] if self.executed else [])

    def spec(self) -> str:
        """Everything that decides this job's results besides its input files (the rerun key)."""
        return json.dumps({"kind": self.kind, "params": self.params, "title": self.title,  # not `records`
                           "chain_title": self.chain_title, "kind_cells": self.kind_cells,
                           "threads": self.threads}, sort_keys=True, default=str)

    def encode(self) -> str:
        """The job as base64 JSON, for the runner's command line (no shell quoting issues)."""
        import base64
        return base64.b64encode(json.dumps(asdict(self), sort_keys=True).encode()).decode()

    @classmethod
    def decode(cls, text: str) -> Job:
        import base64
        return cls(**json.loads(base64.b64decode(text)))


# ------------------------------------------------------------------------------------ parameters
def notebook_parameters(stem: str) -> dict:
    """The defaults of a notebook's cell tagged ``parameters`` (plain assignments, evaluated)."""
    path = NB_DIR / f"{stem}.ipynb"
    if not path.exists():
        raise RunFileError(f"notebook: {path.relative_to(ROOT)} does not exist")
    nb = json.loads(path.read_text())
    cells = [c for c in nb["cells"] if "parameters" in c.get("metadata", {}).get("tags", [])]
    if len(cells) != 1:
        raise RunFileError(f"notebook: {path.name} needs exactly one cell tagged 'parameters', has {len(cells)}")
    ns: dict = {}
    exec(compile("".join(cells[0]["source"]), str(path), "exec"), {}, ns)
    return ns


def _check_params(where: str, stem: str, params) -> dict:
    if params is None:
        return {}
    if not isinstance(params, dict):
        raise RunFileError(f"{where}: parameters must be a mapping, got {type(params).__name__}")
    known = notebook_parameters(stem)
    unknown = sorted(set(params) - set(known))
    if unknown:
        raise RunFileError(f"{where}: unknown parameter(s) {unknown} of notebooks/{stem}.ipynb; "
                           f"known: {sorted(known)}")
    if "artifacts" in params:
        raise RunFileError(f"{where}: 'artifacts' is set by the build, not by a run file")
    return dict(params)


def load_profile(path) -> dict:
    """A profile (``{all: {...}, <notebook>: {...}}``) of parameters that override every run file."""
    if not path:
        return {}
    p = Path(path)
    if not p.is_absolute():
        p = ROOT / p
    if not p.exists():
        raise RunFileError(f"profile: {path} does not exist")
    prof = yaml.safe_load(p.read_text()) or {}
    for stem, params in prof.items():
        if stem == "all":
            continue
        _check_params(f"profile {p.name} [{stem}]", stem, params)
    return prof


def _read_runs(fname: str) -> list:
    p = NB_DIR / fname
    runs = yaml.safe_load(p.read_text()) or []
    if not isinstance(runs, list):
        raise RunFileError(f"{fname}: must be a list of entries")
    for k, r in enumerate(runs):
        if not isinstance(r, dict):
            raise RunFileError(f"{fname}: entry {k + 1} must be a mapping")
        for key in ("name", "title"):
            if not r.get(key):
                raise RunFileError(f"{fname}: entry {k + 1} ({r.get('name', 'unnamed')}) has no {key!r}")
    return runs


# ------------------------------------------------------------------------------------ the table
def job_table(profile=None) -> dict:
    """{name: Job} for the whole book, validated. ``profile``: a path or a parsed profile."""
    prof = load_profile(profile) if not isinstance(profile, dict) else profile
    jobs: dict = {}

    def add(job: Job, where: str):
        if job.name in jobs:
            raise RunFileError(f"{where}: duplicate page or job name {job.name!r}")
        jobs[job.name] = job

    cases = _read_runs("fig2_cases.yml")
    benches = _read_runs("benchmark_runs.yml")
    main = {"01_model": {}, "02_data": {}, "03_observer": {}, "04_bounds": {}, "05_isolation": {},
            "06_fault_case": [(r["name"], r.get("parameters"), r["title"], "fig2_cases.yml") for r in cases],
            "08_bank": {},
            "09_benchmark": [(r["name"], r.get("parameters"), r["title"], "benchmark_runs.yml") for r in benches]}
    slow = slow_job(ART, prof)
    if slow is not None:
        add(slow, "main chain: 11_limit (slow_lambda_range)")
    for job, where in chain_jobs("main", ART, None, None, main, prof, extra_pages=("07_fig2",),
                                 extra_models=slow.writes if slow else []):
        add(job, where)
    for job, where in longrun_jobs(ART, prof, benches[0]):
        add(job, where)
    ceiling = [b for b in benches if "ceiling" in ((b.get("parameters") or {}).get("methods") or [])]
    for job, where in limit_jobs(ART, prof, benches[0], ceiling[0] if ceiling else None,
                                 slow.writes if slow else []):
        add(job, where)
    hybrid = [b for b in benches if "hybrid-glr" in ((b.get("parameters") or {}).get("methods") or [])]
    if hybrid:
        for job, where in estimation_jobs(ART, prof, slow.writes if slow else []):
            add(job, where)
    for job, where in own_jobs(ART, prof):
        add(job, where)
    for k, ch in enumerate(_read_runs("systems.yml")):
        where = f"systems.yml entry {k + 1} ({ch['name']})"
        nbs = ch.get("notebooks")
        if not isinstance(nbs, dict):
            raise RunFileError(f"{where}: 'notebooks' must map notebook names to parameters")
        for stem in nbs:
            if stem not in CHAIN:
                raise RunFileError(f"{where}: unknown notebook {stem!r}; a chain runs {list(CHAIN)}")
        spec = {}
        for stem, entry in nbs.items():
            entry = entry or {}
            if stem in TEMPLATES:
                if not entry.get("title"):
                    raise RunFileError(f"{where}: notebook {stem} is a template and needs a 'title'")
                spec[stem] = [(f"sys_{ch['name']}_{stem}", entry.get("parameters"), entry["title"], where)]
            else:
                extra = set(entry) - {"parameters", "title"}
                if extra:
                    raise RunFileError(f"{where}: notebook {stem}: unknown key(s) {sorted(extra)}; "
                                       "use 'parameters' and 'title'")
                spec[stem] = entry
        for job, w in chain_jobs(ch["name"], f"{ART}/systems/{ch['name']}", ch["title"], ch, spec, prof):
            add(job, w)
    perf = Job(name="90_performance", kind="notebook", chain="main", artifacts=ART, notebook="90_performance",
               params=_merge(prof, "90_performance", {}), title=None, threads=2)  # runs last, alone: 2 cores
    from kkl_fdi import layout as L
    perf.reads = (observer_files(ART, "geometry") + observer_files(ART, "paper") + [str(L.default_path(Path(ART)))]
                  + bench_results(ART, benches[0]["parameters"]["label"])[1:]
                  + sorted(j.timing for j in jobs.values()))
    add(perf, "90_performance")
    return jobs


def _merge(prof: dict, stem: str, params: dict) -> dict:
    """Run-file parameters, then the profile's (a profile shrinks sizes everywhere)."""
    return {**prof.get("all", {}), **params, **prof.get(stem, {})}


def _system_of(params01: dict):
    from kkl_fdi.systems import from_parameters  # light: no torch, so planning the build stays quick
    p = {**notebook_parameters("01_model"), **params01}
    return from_parameters(p["system_config"], p["form"], p["n_nodes"], p["measured"], p["random_seed"])


def chain_jobs(chain: str, A: str, chain_title, raw: dict | None, spec: dict, prof: dict, extra_pages=(),
               extra_models=()):
    """The jobs of one chain of notebooks with artefact folder ``A``; yields (job, where). ``extra_models``:
    files of further observers (the slower filter's) that a benchmark run with the default methods reads."""
    from kkl_fdi import layout as L
    from kkl_fdi.book.pipeline import DATASETS
    from kkl_fdi.design import variants_for
    K = keys()
    R = Path(A)
    where0 = "main chain" if chain == "main" else f"systems.yml ({chain})"
    page = (lambda stem: stem) if chain == "main" else (lambda stem: f"sys_{chain}_{stem}")
    tag = "main" if chain == "main" else chain

    def entry(stem):
        e = spec.get(stem, {}) or {}
        return _check_params(f"{where0}: {stem}", stem, e.get("parameters") if chain != "main" else e), e.get("title")

    p01, _ = entry("01_model")
    system = _system_of(_merge(prof, "01_model", p01))
    kind = "phase" if system.phase_symmetric else "general"
    variants = variants_for(system)
    n_y = system.n_y

    def nb(stem, name, params, title, reads, writes):
        return Job(name=name, kind="notebook", chain=chain, artifacts=A, notebook=stem,
                   params=_merge(prof, stem, params), title=title, chain_title=chain_title,
                   kind_cells=kind, reads=reads, writes=writes)

    data = datasets(A, DATASETS) + [str(L.generation_path(R))]
    train_val = datasets(A, ("train", "val"))
    tests = datasets(A, ("test", "test_noisy"))
    setup = [str(L.setup_path(R))]
    obs = [f for v in variants for f in observer_files(A, v)]
    det = [thresholds_file(A, v, "detection") for v in variants]
    iso = [thresholds_file(A, v, "isolation") for v in variants]
    default = [str(L.default_path(R))]

    m01 = {**notebook_parameters("01_model"), **_merge(prof, "01_model", p01)}
    yield Job(name=f"setup_{tag}", kind="setup", chain=chain, artifacts=A,
              params={k: m01[k] for k in K["setup"]}, writes=setup), where0
    p, t = entry("01_model")
    yield nb("01_model", page("01_model"), p, t, setup, []), where0
    p02, t02 = entry("02_data")
    m02 = {**notebook_parameters("02_data"), **_merge(prof, "02_data", p02)}
    yield Job(name=f"data_{tag}", kind="data", chain=chain, artifacts=A, params={k: m02[k] for k in K["data"]},
              reads=setup, writes=data), where0
    yield nb("02_data", page("02_data"), p02, t02, setup + data, []), where0
    p03, t03 = entry("03_observer")
    m03 = {**notebook_parameters("03_observer"), **_merge(prof, "03_observer", p03)}
    for v in (m03["variants"] or variants):
        yield Job(name=f"train_{tag}_{v}", kind="train", chain=chain, artifacts=A,
                  params={"variant": v, **{k: m03[k] for k in K["train"]}},
                  reads=setup + train_val, writes=observer_files(A, v)), where0
    yield nb("03_observer", page("03_observer"), p03, t03, setup + data + obs, default), where0
    p, t = entry("04_bounds")
    yield nb("04_bounds", page("04_bounds"), p, t, setup + tests + obs, det), where0
    p, t = entry("05_isolation")
    yield nb("05_isolation", page("05_isolation"), p, t, setup + tests + obs + default, iso), where0
    case_files = []
    for name, params, title, where in spec.get("06_fault_case", []):
        params = _check_params(f"{where}: {name}", "06_fault_case", params)
        merged = {**notebook_parameters("06_fault_case"), **_merge(prof, "06_fault_case", params)}
        vs = merged["variants"] or variants
        writes = [str(L.case_path(merged["case"], R))] + [str(L.case_record_path(merged["case"], v, R)) for v in vs]
        case_files += writes
        yield nb("06_fault_case", name, params, title, obs + default + det + iso, writes), where
    if "07_fig2" in extra_pages:
        yield nb("07_fig2", "07_fig2", {}, None, case_files + obs + det + iso + tests, []), where0
    bank = []
    if "08_bank" in spec:
        p08, t08 = entry("08_bank")
        m08 = {**notebook_parameters("08_bank"), **_merge(prof, "08_bank", p08)}
        bvar = m08["variant"] or variants[-1]
        for s in range(1, n_y + 1):
            files = [str(f) for f in L.observer_files(L.bank_observer_dir(s, R))]
            bank += files
            yield Job(name=f"train_{tag}_bank_{s}", kind="train_bank", chain=chain, artifacts=A,
                      params={"variant": bvar, "sensor": s, **{k: m08[k] for k in K["bank"]}},
                      reads=setup + train_val, writes=files), where0
        yield nb("08_bank", page("08_bank"), p08, t08, setup + tests + obs + default + bank, []), where0
    for name, params, title, where in spec.get("09_benchmark", []):
        params = _check_params(f"{where}: {name}", "09_benchmark", params)
        merged = {**notebook_parameters("09_benchmark"), **_merge(prof, "09_benchmark", params)}
        label = merged["label"]
        calib = [str(L.benchmark_calibration_path(label, R))]
        bp = {k: merged[k] for k in K["bench"]}
        # a run that names its methods waits only for the observers they need (the ceiling's run needs no bank)
        uses_bank = not merged["methods"] or any(m.startswith("bank") for m in merged["methods"])
        from kkl_fdi.benchmark import SLOW
        uses_slow = not merged["methods"] or any(m.startswith(SLOW) for m in merged["methods"])
        models = obs + (bank if uses_bank else []) + (list(extra_models) if uses_slow else [])
        hybrid = [thresholds_file(A, "geometry", "hybrid")] if "hybrid-glr" in (merged["methods"] or []) else []
        yield Job(name=f"bench_{tag}_{label}_calib", kind="bench_calib", chain=chain, artifacts=A,
                  params=bp, reads=setup + models, writes=calib + hybrid,
                  records=int(merged["n_calib"])), where
        n_jobs = bench_chunks(merged, n_y, system.n_x)
        from kkl_fdi.benchmark import BenchmarkSpec
        n_rec = BenchmarkSpec.from_parameters(merged).n_records(n_y)
        chunks = []
        for k in range(n_jobs):
            files = [str(f) for f in L.part_files(L.benchmark_chunk_stem(label, k, n_jobs, R))]
            chunks += files
            yield Job(name=f"bench_{tag}_{label}_chunk_{k}", kind="bench_chunk", chain=chain, artifacts=A,
                      params={**bp, "job": k, "n_jobs": n_jobs}, reads=setup + models + calib,
                      writes=files, records=n_rec // n_jobs), where
        gathered = bench_results(A, label)
        yield Job(name=f"bench_{tag}_{label}_gather", kind="bench_gather", chain=chain, artifacts=A,
                  params={**bp, "n_jobs": n_jobs}, reads=calib + chunks,
                  writes=gathered), where
        yield nb("09_benchmark", name, params, title, setup + models + gathered, []), where


def longrun_jobs(A: str, prof: dict, bench: dict):
    """The long-run study of the main chain (notebook 10): one job simulates and decides the calibration
    and the validation records (in one batch, which costs no more steps than one part), one gathers them
    (thresholds_daily.json, the false-alarm counts, the cost on the benchmark's records), then the page.
    It runs for the geometry observer of a phase network (the last variant that applies), the one a
    fresh build makes the default. The records also carry the CUSUM on r_i, standardised by the first
    benchmark run's calibration, and the gathering reads that run's results to choose the method that
    ``kkl-fdi detect`` uses by default."""
    from kkl_fdi import layout as L
    from kkl_fdi.design import variants_for
    from kkl_fdi.longrun import PARTS, LongRunSpec
    K = keys()
    R = Path(A)
    where = "main chain: 10_long_horizon"
    system = _system_of(_merge(prof, "01_model", {}))
    variant = variants_for(system)[-1]
    p10 = {**notebook_parameters("10_long_horizon"), **_merge(prof, "10_long_horizon", {})}
    lp = {k: p10[k] for k in K["long"]}
    setup, obs = [str(L.setup_path(R))], observer_files(A, variant)
    short = [thresholds_file(A, variant, s) for s in ("detection", "isolation")]
    spec = LongRunSpec.from_parameters(lp)
    parts = [str(f) for part in PARTS for f in L.longrun_part_files(part, R)]
    samples = int(round((spec.hours_calib + spec.hours_eval) * 3600 * 133))
    label = bench["parameters"]["label"]
    bcal = [str(L.benchmark_calibration_path(label, R))]
    bres = bench_results(A, label)
    yield Job(name="long_main_records", kind="long_part", chain="main", artifacts=A,
              params={**lp, "variant": variant, "bench": label}, reads=setup + obs + bcal, writes=parts,
              records=samples), where
    gathered = [thresholds_file(A, variant, "daily"), str(L.longrun_summary_path(R)), str(L.longrun_cost_path(R))]
    yield Job(name="long_main_gather", kind="long_gather", chain="main", artifacts=A,
              params={**lp, "variant": variant, "bench": label, **{k: p10[k] for k in K["cost"]}},
              reads=setup + obs + short + parts + bcal + bres, writes=gathered), where
    yield Job(name="10_long_horizon", kind="notebook", chain="main", artifacts=A, notebook="10_long_horizon",
              params=_merge(prof, "10_long_horizon", {"variant": variant, "bench_label": label}), title=None,
              reads=setup + obs + short + parts + gathered, writes=[]), where


def slow_job(A: str, prof: dict):
    """The training of the geometry-aware observer with a slower z-filter (notebook 11's
    ``slow_lambda_range``; None there, or a system that is no phase network: no job). It uses notebook 03's
    training settings, but ``slow_epochs`` epochs, and writes ``observers/geometry-slow``."""
    from kkl_fdi import layout as L
    from kkl_fdi.design import variants_for
    p11 = {**notebook_parameters("11_limit"), **_merge(prof, "11_limit", {})}
    system = _system_of(_merge(prof, "01_model", {}))
    if not p11["slow_lambda_range"] or "geometry" not in variants_for(system):
        return None
    from kkl_fdi.design import ObserverDesign, slow_design
    try:
        lam = list(slow_design(system.n_x, system.n_y, ObserverDesign(system.n_x, system.n_y).n_z,
                               p11["slow_lambda_range"], p11["slow_epochs"]).lambda_range)
    except ValueError as e:
        raise RunFileError(f"main chain: 11_limit: {e}") from None
    m03 = {**notebook_parameters("03_observer"), **_merge(prof, "03_observer", {})}
    from kkl_fdi.benchmark import SLOW
    return Job(name="train_main_geometry_slow", kind="train", chain="main", artifacts=A,
               params={"variant": "geometry", "name": SLOW, "lambda_range": lam,
                       **{k: m03[k] for k in keys()["train"]}, "epochs": int(p11["slow_epochs"])},
               reads=[str(L.setup_path(Path(A)))] + datasets(A, ("train", "val")), writes=observer_files(A, SLOW))


def limit_jobs(A: str, prof: dict, bench: dict, ceiling: dict | None = None, slow=()):
    """The limit study of the main chain (notebook 11): one job for the signatures, gains, effective noise
    and ideal delays of every residual generator, and the page, which sets them beside the delays the
    first benchmark run measured, and sets the best KKL method beside the true-model ceiling of the run
    ``ceiling`` (the benchmark entry whose methods have it; None: the page leaves the ceiling out). ``slow``: the
    files of the slower-filter observer (:func:`slow_job`), a generator of the study too."""
    from kkl_fdi import layout as L
    from kkl_fdi.design import variants_for
    K = keys()
    where = "main chain: 11_limit"
    system = _system_of(_merge(prof, "01_model", {}))
    p11 = {**notebook_parameters("11_limit"), **_merge(prof, "11_limit", {})}
    obs = [f for v in variants_for(system) for f in observer_files(A, v)] + list(slow)
    setup = [str(L.setup_path(Path(A)))]
    files = [str(f) for f in L.limit_paths(Path(A))]
    yield Job(name="limit_main", kind="limit", chain="main", artifacts=A,
              params={k: p11[k] for k in K["limit"] + (K["slow"] if slow else ())},
              reads=setup + obs, writes=files), where
    label = bench["parameters"]["label"]
    c_label = ceiling["parameters"]["label"] if ceiling else None
    gathered = [f for b in (label, c_label) if b for f in bench_results(A, b)]
    yield Job(name="11_limit", kind="notebook", chain="main", artifacts=A, notebook="11_limit",
              params=_merge(prof, "11_limit", {"bench_label": label, "ceiling_label": c_label}), title=None,
              reads=setup + obs + files + gathered, writes=[]), where


def estimation_jobs(A: str, prof: dict, slow=()):
    """The estimation study of the main chain (notebook 12): one job runs every estimator on the first noisy
    test records (the particle filters are most of its cost), then the page. It needs the hybrid's
    calibration, which the benchmark run with ``hybrid-glr`` writes. ``slow``: the files of the slower-filter
    observer (:func:`slow_job`), an estimator of the study too."""
    from kkl_fdi import layout as L
    from kkl_fdi.estimation import SETTINGS
    where = "main chain: 12_estimation"
    system = _system_of(_merge(prof, "01_model", {}))
    from kkl_fdi.design import variants_for
    if "geometry" not in variants_for(system):
        return
    p12 = {**notebook_parameters("12_estimation"), **_merge(prof, "12_estimation", {})}
    R = Path(A)
    reads = ([str(L.setup_path(R))] + datasets(A, ("test_noisy",)) + observer_files(A, "paper")
             + observer_files(A, "geometry") + [thresholds_file(A, "geometry", "hybrid")] + list(slow))
    files = [str(f) for f in L.estimation_paths(R)]
    yield Job(name="estimation_main", kind="estimation", chain="main", artifacts=A,
              params={k: p12[k] for k in SETTINGS}, reads=reads, writes=files,
              records=int(p12["records"]) * int(p12["particles"])), where
    yield Job(name="12_estimation", kind="notebook", chain="main", artifacts=A, notebook="12_estimation",
              params=_merge(prof, "12_estimation", {}), title=None, reads=reads + files, writes=[]), where


def own_jobs(A: str, prof: dict):
    """The page "Your own system" (notebook 13): one job runs ``kkl-fdi fit`` (:func:`kkl_fdi.fit.fit`) on the
    page's system, a system declared in a file the way a user declares theirs, with the page's profile and its
    ``fit_set`` overrides; then the page reads the observer folder it made. The declaring file is an input of
    the job (the fit names it by a reference, not by an import)."""
    from kkl_fdi import layout as L
    from kkl_fdi.systems import _split_ref
    where = "13_own_system"
    p13 = {**notebook_parameters("13_own_system"), **_merge(prof, "13_own_system", {})}
    mod, _ = _split_ref(p13["system"])
    src = Path(mod) if mod.endswith(".py") else Path("src") / (mod.replace(".", "/") + ".py")
    if not (ROOT / src).is_file():
        raise RunFileError(f"{where}: system {p13['system']!r}: {src} is not a file of the repository")
    d = L.own_dir(p13["name"], Path(A))
    files = [str(d / f) for f in L.OBSERVER_FILES + L.FIT_FILES]
    yield Job(name=f"fit_{p13['name']}", kind="fit", chain="main", artifacts=A,
              params={"system": p13["system"], "name": p13["name"], "profile": p13["profile"],
                      "overrides": p13["fit_set"] or {}},
              reads=[str(src)], writes=files), where
    yield Job(name="13_own_system", kind="notebook", chain="main", artifacts=A, notebook="13_own_system",
              params=_merge(prof, "13_own_system", {}), title=None, reads=[str(src)] + files, writes=[]), where


@functools.cache
def keys() -> dict:
    """The parameters that decide each kind of job, by name, from the library and the book's recipes:
    ``setup``, ``data``, ``train`` and ``bank`` (notebooks 01, 02, 03, 08: :mod:`kkl_fdi.book.pipeline`),
    ``bench`` (notebook 09: :class:`kkl_fdi.benchmark.BenchmarkSpec`'s parameters), ``long`` (notebook 10:
    :class:`kkl_fdi.longrun.LongRunSpec`'s fields), ``cost`` (notebook 10's cost table), ``limit`` and
    ``slow`` (notebook 11: the limit study's settings, the slower filter's observer)."""
    from dataclasses import fields

    from kkl_fdi import limit
    from kkl_fdi.benchmark import PARAMETERS
    from kkl_fdi.book import pipeline as P
    from kkl_fdi.longrun import LongRunSpec
    return {"setup": P.SETUP_KEYS, "data": P.DATA_KEYS, "train": P.OBSERVER_PARAMETERS, "bank": P.BANK_KEYS,
            # `label` is no field of the spec: it names the run's files (and so it decides them too)
            "bench": ("label",) + PARAMETERS,
            "long": tuple(f.name for f in fields(LongRunSpec)),
            "cost": COST_KEYS, "limit": limit.SETTINGS, "slow": P.SLOW_KEYS}


#: Parameters of notebook 10 that decide its cost table (the arguments of kkl_fdi.longrun.gather of these names).
COST_KEYS = ("cost_seeds", "cost_fault_free")


def bench_record_seconds(methods, n_x: int = 10, n_y: int = 5) -> float:
    """The estimated seconds of one benchmark record for a run of ``methods`` (None: the default methods,
    which run no bank of filters): RECORD_S, plus BANK_RECORD_S for each bank of filters it runs, scaled by
    the bank's model evaluations per sample against the main network's (n_y + 1 filters of 2(n_x + 1) + 1
    sigma points each: 6 × 23). Measured on a paper-scale build: 0.28 s a record for the hybrid on the main
    network, 0.035 s on the Rössler system (n_x = 3, n_y = 2), whose factor is 0.2."""
    from kkl_fdi.benchmark import ON_REQUEST
    size = (n_y + 1) * (2 * (n_x + 1) + 1) / (6 * 23)
    return RECORD_S + BANK_RECORD_S * size * sum(m in ON_REQUEST for m in (methods or []))


def bench_chunks(params: dict, n_y: int, n_x: int = 10) -> int:
    """How many chunk jobs a benchmark run is split into: jobs that cost about as much as RECORDS_PER_JOB
    records of a run without banks (a run with banks of filters, whose records cost several times more,
    gets more jobs), and never more jobs than seeds (records are split by their seed index)."""
    from kkl_fdi.benchmark import BenchmarkSpec
    spec = BenchmarkSpec.from_parameters(params)
    n = spec.n_records(n_y)
    per_job = RECORDS_PER_JOB * RECORD_S / bench_record_seconds(spec.methods, n_x, n_y)
    return max(1, min(math.ceil(n / per_job), spec.n_seeds, spec.n_fault_free))


def observer_files(A: str, variant: str) -> list:
    """The files of the saved observer ``variant`` of the chain with artefact folder ``A``."""
    from kkl_fdi import layout as L
    return [str(f) for f in L.observer_files(L.observer_dir(variant, Path(A)))]


def thresholds_file(A: str, variant: str, section: str) -> str:
    from kkl_fdi import layout as L
    from kkl_fdi.thresholds import thresholds_path
    return str(thresholds_path(L.observer_dir(variant, Path(A)), section))


def datasets(A: str, names) -> list:
    """The files (``.npz``, ``.json``) of the datasets ``names``."""
    from kkl_fdi import layout as L
    return [str(f) for n in names for f in L.dataset_files(n, Path(A))]


def bench_results(A: str, label: str) -> list:
    """The gathered files of benchmark run ``label``: its decisions, then its summary."""
    from kkl_fdi import layout as L
    summary, decisions = L.benchmark_results(label, Path(A))
    return [str(decisions), str(summary)]


# ------------------------------------------------------------------------------------ foreign edits
def fingerprint(path: Path) -> dict:
    """Size, modification time and SHA-256 of a file (what a job's record keeps of each output)."""
    import hashlib
    st = path.stat()
    h = hashlib.sha256()
    with open(path, "rb") as fh:
        for block in iter(lambda: fh.read(1 << 20), b""):
            h.update(block)
    return {"size": st.st_size, "mtime_ns": st.st_mtime_ns, "sha256": h.hexdigest()}


def foreign_edits(jobs: dict, root: Path = ROOT) -> list:
    """[(job, file)] for every output whose content is no longer what its job wrote (edited, replaced or
    copied in by hand since): the workflow then reruns that job and every job that reads the file. A
    file only touched (same content) is not an edit; a missing file Snakemake sees by itself."""
    out = []
    for job in jobs.values():
        rec_path = root / job.timing
        if not rec_path.exists():
            continue
        try:
            rec = json.loads(rec_path.read_text())
        except ValueError:
            out.append((job.name, job.timing))
            continue
        for f, fp in (rec.get("outputs") or {}).items():
            p = root / f
            if not p.exists():
                continue
            st = p.stat()
            if st.st_size == fp["size"] and st.st_mtime_ns == fp["mtime_ns"]:
                continue
            if st.st_size != fp["size"] or fingerprint(p)["sha256"] != fp["sha256"]:
                out.append((job.name, f))
    return out


# ------------------------------------------------------------------------------------ scheduling
#: Rough costs in seconds on one core at paper scale, to order ready jobs (Snakemake's `priority`):
#: a job that many expensive jobs wait for starts first. Only the order depends on them, never a result.
NOTEBOOK_SECONDS = {"04_bounds": 60, "05_isolation": 60, "03_observer": 40, "08_bank": 40, "09_benchmark": 30}


def estimate_seconds(job: Job) -> float:
    p = job.params
    if job.kind == "notebook":
        return NOTEBOOK_SECONDS.get(job.notebook, 15)
    if job.kind == "setup":
        return 2
    if job.kind == "data":
        return 2 + 0.05 * (p["n_train"] + p["n_val"] + 2 * p["n_test"]) * p["n_samples"] / 4000
    if job.kind == "train":
        return 5 + 0.08 * p["epochs"] * 50 * p["hidden"] / 250
    if job.kind == "train_bank":
        return 5 + 0.015 * p["epochs"] * p["max_samples"] / 1000 * p["hidden"] / 250
    if job.kind in ("bench_calib", "bench_chunk"):
        return 3 + bench_record_seconds(p.get("methods")) * job.records
    if job.kind == "long_part":            # records = samples: simulation and detection, ~10 µs each
        return 3 + 1e-5 * job.records
    if job.kind == "limit":
        return 10 + 3 * p["n_twins"]
    if job.kind == "fit":                  # the Van der Pol oscillator at paper scale: 37 s
        return 40
    if job.kind == "estimation":           # records = records × particles: the particle filters (N and 2N)
        return 5 + 0.027 * job.records
    if job.kind == "long_gather":
        return 5 + 0.02 * p["cost_seeds"] * 65 + 0.02 * p["cost_fault_free"]
    return 3


def priorities(jobs: dict) -> dict:
    """{name: int}: the estimated seconds from a job's start to the end of the longest chain of jobs that
    waits for it (its bottom level), so the scheduler starts the critical path first."""
    maker = {f: j.name for j in jobs.values() for f in j.outputs}
    after: dict = {n: set() for n in jobs}
    for j in jobs.values():
        for f in j.reads:
            if f in maker:
                after[maker[f]].add(j.name)
    level: dict = {}

    def bottom(n):
        if n not in level:
            level[n] = estimate_seconds(jobs[n]) + max((bottom(m) for m in after[n]), default=0.0)
        return level[n]
    return {n: int(round(bottom(n))) for n in jobs}


# ------------------------------------------------------------------------------------ code inputs
@functools.cache
def script_imports(kind: str) -> frozenset:
    """The kkl_fdi modules that the job runner (:data:`RUNNER`) imports to run a job of ``kind``: those of
    its function (the runner's table ``RUN``), of the runner's functions that it calls, and of ``main``."""
    tree = ast.parse((ROOT / RUNNER).read_text())
    funcs = {n.name: n for n in tree.body if isinstance(n, ast.FunctionDef)}
    run = next(n.value for n in tree.body if isinstance(n, ast.Assign)
               and any(isinstance(t, ast.Name) and t.id == "RUN" for t in n.targets))
    table = {k.value: v.id for k, v in zip(run.keys, run.values)}
    if kind not in table:
        raise KeyError(f"kind: {RUNNER} runs no job of kind {kind!r}; it runs {sorted(table)}")
    out, seen, todo = set(), set(), [table[kind], "main"]
    while todo:
        name = todo.pop()
        if name in seen:
            continue
        seen.add(name)
        out |= _imports_of(funcs[name])
        todo += [c.func.id for c in ast.walk(funcs[name])
                 if isinstance(c, ast.Call) and isinstance(c.func, ast.Name) and c.func.id in funcs]
    return frozenset(out)


def package_files(job: Job) -> list:
    """The package's source files a job depends on: the modules its notebook (or script) imports and,
    transitively, the modules they import, plus the package data."""
    if job.kind == "notebook":
        roots = notebook_imports(job.notebook)
    else:
        roots = set(script_imports(job.kind))
    mods = closure(roots | {"__init__"})
    files = sorted(str(_module_path(m).relative_to(ROOT)) for m in mods)
    data = sorted(str(p.relative_to(ROOT)) for p in (PKG / "data").glob("*.json"))
    return files + data


_IMPORTS: dict = {}


def _module_path(mod: str) -> Path:
    """The source file of package module ``mod`` ("__init__" is the package itself)."""
    p = PKG / (mod.replace(".", "/") + ".py")
    return p if p.exists() else PKG / mod.replace(".", "/") / "__init__.py"


def module_imports(mod: str) -> set:
    """kkl_fdi modules imported anywhere in module ``mod`` (function-level imports included)."""
    if mod not in _IMPORTS:
        _IMPORTS[mod] = _imports_of(ast.parse(_module_path(mod).read_text()), mod)
    return _IMPORTS[mod]


def _imports_of(tree, mod: str = "") -> set:
    """kkl_fdi modules named by the imports of ``tree``, the source of module ``mod`` ("" for a
    notebook or script outside the package); relative imports are resolved against ``mod``."""
    if mod and _module_path(mod).name == "__init__.py":
        pkg = [] if mod == "__init__" else mod.split(".")
    else:
        pkg = mod.split(".")[:-1] if mod else []
    out = set()
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            for a in node.names:
                if a.name == "kkl_fdi":
                    out.add("__init__")
                elif a.name.startswith("kkl_fdi."):
                    out.add(a.name[len("kkl_fdi."):])
        elif isinstance(node, ast.ImportFrom):
            if node.level:
                base = pkg[: len(pkg) - (node.level - 1)]
                parts = base + (node.module.split(".") if node.module else [])
            elif node.module == "kkl_fdi" or (node.module or "").startswith("kkl_fdi."):
                parts = node.module.split(".")[1:]
            else:
                continue
            out.add(".".join(parts) if parts else "__init__")
            for a in node.names:  # `from kkl_fdi import pipeline` imports a module
                cand = ".".join(parts + [a.name])
                if _module_path(cand).exists():
                    out.add(cand)
    return {m for m in out if _module_path(m).exists()}


def closure(mods: set) -> set:
    seen, todo = set(), list(mods)
    while todo:
        m = todo.pop()
        if m in seen or not _module_path(m).exists():
            continue
        seen.add(m)
        todo += list(module_imports(m))
        parts = m.split(".")
        for k in range(1, len(parts)):  # importing a.b runs a/__init__.py
            todo.append(".".join(parts[:k]))
    return seen


def notebook_imports(stem: str) -> set:
    """kkl_fdi modules imported by the code cells of a notebook (IPython magics skipped)."""
    nb = json.loads((NB_DIR / f"{stem}.ipynb").read_text())
    out = set()
    for c in nb["cells"]:
        if c["cell_type"] != "code":
            continue
        src = "\n".join(line for line in "".join(c["source"]).splitlines() if not line.lstrip().startswith(("%", "!")))
        out |= _imports_of(ast.parse(src))
    return out


# ------------------------------------------------------------------------------------ render
BOOK_FILES = ("_config.yml", "_toc.yml", "references.bib")


def render_inputs(jobs: dict) -> list:
    book = sorted(str(p.relative_to(ROOT)) for p in (ROOT / "book").glob("*.md"))
    book += sorted(str(p.relative_to(ROOT)) for p in (ROOT / "book" / "_static").glob("*") if p.is_file())
    pages = sorted(j.executed for j in jobs.values() if j.kind == "notebook")
    return list(BOOK_FILES) + book + pages + ["workflow/scripts/render.py"]


def pages(jobs: dict) -> set:
    """The notebook pages the build executes, as _toc.yml names them."""
    return {f"notebooks/{j.name}" for j in jobs.values() if j.kind == "notebook"}
