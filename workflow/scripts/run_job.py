"""Run one job of the book's workflow (called by workflow/Snakefile, one process per job):

    python workflow/scripts/run_job.py NAME [--profile PROFILE.yaml]     # a job of the table, by name
    python workflow/scripts/run_job.py --job BASE64                       # what the Snakefile passes

The job comes from the job table (workflow/jobs.py). Its thread count is fixed before numpy or torch
load (OMP/MKL/OpenBLAS and torch read it at import; a notebook's kernel inherits it), so jobs that run
side by side do not oversubscribe the cores. KKL_FDI_BUILD=1 marks the run as the build's own: a
notebook then only reads what earlier jobs made (it never trains an observer or runs the benchmark
itself). Every file is written under a temporary name and moved into place, so a killed job leaves
nothing that a later job could take for complete. Prints one line when the job starts and one when it
ends; a failure prints the notebook, the cell and the error, and exits with status 1.
"""
from __future__ import annotations

import argparse
import json
import os
import resource
import sys
import time
import traceback
from pathlib import Path

HERE = Path(__file__).resolve().parent
sys.path.insert(0, str(HERE.parent))
import jobs as J  # noqa: E402  (workflow/jobs.py)

J.skip_rfc3987()     # here, and in each notebook's kernel through kernel_startup()

ROOT = J.ROOT


class JobError(RuntimeError):
    """A job failed; the message names the notebook or job and the error."""


def set_threads(n: int) -> None:
    for var in ("OMP_NUM_THREADS", "MKL_NUM_THREADS", "OPENBLAS_NUM_THREADS", "NUMEXPR_NUM_THREADS",
                "VECLIB_MAXIMUM_THREADS"):
        os.environ[var] = str(n)
    os.environ["KKL_FDI_THREADS"] = str(n)


# ------------------------------------------------------------------------------------ notebooks
#: How a page's kernel is stopped once its last cell has run: "immediate" kills it. Every output has
#: arrived by then (nbclient waits for each cell's reply and for the kernel to go idle), the kernel holds
#: no state worth saving (the package registers no exit handler; its IPython folder is the job's own
#: scratch), and a graceful stop of a kernel with torch and matplotlib loaded took 1.5 s against 0.1 s.
KERNEL_SHUTDOWN = "immediate"


def run_notebook(job: J.Job, log) -> None:
    import nbformat
    import papermill as pm

    from kkl_fdi.artifacts import atomic_write_bytes
    from kkl_fdi.book.pages import select_cells
    scratch = ROOT / J.BUILD / "tmp" / job.name
    scratch.mkdir(parents=True, exist_ok=True)
    src = select_cells(J.NB_DIR / f"{job.notebook}.ipynb", scratch / "source.ipynb", job.kind_cells)
    params = dict(job.params)
    if job.chain != "main":
        params["artifacts"] = str(ROOT / job.artifacts)
    out = scratch / "executed.ipynb"
    kernel_startup(scratch)
    err = os.dup(2)
    os.dup2(log.fileno(), 2)      # the kernel's own messages (it inherits fd 2) go to the job's log
    try:
        pm.execute_notebook(str(src), str(out), parameters=params, cwd=str(scratch), kernel_name="python3",
                            progress_bar=False, request_save_on_cell_execute=False, log_output=False,
                            shutdown_kernel=KERNEL_SHUTDOWN)
    except pm.PapermillExecutionError as e:
        failed = ROOT / J.BUILD / "logs" / f"{job.name}.failed.ipynb"
        if out.exists():
            failed.write_bytes(out.read_bytes())
        raise JobError(f"notebooks/{job.notebook}.ipynb (page {job.name}), cell {e.exec_count}: "
                       f"{e.ename}: {e.evalue}  [executed notebook kept at {failed.relative_to(ROOT)}]") from None
    finally:
        os.dup2(err, 2)
        os.close(err)
    nb = nbformat.read(str(out), as_version=4)
    title_page(nb, job)
    atomic_write_bytes(ROOT / job.executed, nbformat.writes(nb).encode())


def kernel_startup(scratch: Path) -> Path:
    """An IPython folder of the job's own (``$IPYTHONDIR``, which the kernel inherits) whose startup file
    keeps rfc3987-syntax out of the kernel (``jobs.NO_RFC3987``): the kernel's first ``glue`` imports
    nbformat, and the parser that package builds at import cost each page 2.4 s. A folder per job, so two
    jobs side by side never share IPython's history database; the user's own ~/.ipython is not read."""
    d = scratch / "ipython"
    startup = d / "profile_default" / "startup"
    startup.mkdir(parents=True, exist_ok=True)
    (startup / "00-kkl-fdi-build.py").write_text(J.NO_RFC3987)
    os.environ["IPYTHONDIR"] = str(d)
    return d


def title_page(nb, job: J.Job) -> None:
    """The page's title from its run-file entry, and for a further system its title as a prefix and
    figure labels prefixed by its name (so they do not collide with the main system's pages)."""
    import re
    cell = next(c for c in nb.cells if c.cell_type == "markdown")
    lines = cell.source.splitlines()
    heading = job.title if job.title else re.sub(r"^#\s*", "", lines[0])
    if job.chain_title:
        heading = f"{job.chain_title}: {heading}"
        for c in nb.cells:
            if c.cell_type == "markdown":
                c.source = re.sub(r"(:name: )([\w-]+)", rf"\1{job.chain}-\2", c.source)
        cell = next(c for c in nb.cells if c.cell_type == "markdown")
        lines = cell.source.splitlines()
    lines[0] = f"# {heading}"
    cell.source = "\n".join(lines)


# ------------------------------------------------------------------------------------ scripts
def run_setup(job: J.Job, log) -> None:
    from kkl_fdi.book import pipeline
    system, design = pipeline.setup_from_parameters(job.params)
    print(pipeline.save_setup(system, design, ROOT / job.artifacts), file=log)


def run_data(job: J.Job, log) -> None:
    from kkl_fdi.book import pipeline
    seconds = pipeline.make_datasets(ROOT / job.artifacts, **job.params)
    print(f"datasets made in {seconds:.1f} s", file=log)


def run_train(job: J.Job, log) -> None:
    from kkl_fdi.book import pipeline
    p = job.params
    v = p["variant"]
    settings = pipeline.observer_settings(v, p)
    obs = pipeline.train_observer(v, ROOT / job.artifacts, name=p.get("name"), lambda_range=p.get("lambda_range"),
                                  **settings)
    t = obs.meta["training"]
    print(f"trained {v}: {t['epochs']} epochs in {t['seconds']:.1f} s on {t['threads']} thread(s)", file=log)


def run_train_bank(job: J.Job, log) -> None:
    from kkl_fdi.book import pipeline
    p = job.params
    obs = pipeline.train_bank_observer(p["variant"], p["sensor"], ROOT / job.artifacts,
                                       **pipeline.bank_settings(p["variant"], p))
    print(f"bank observer without sensor {p['sensor']}: {obs.meta['info']['train_seconds']:.1f} s", file=log)


def _bench_setup(job: J.Job):
    from kkl_fdi import benchmark as bm
    from kkl_fdi.book import pipeline
    A = ROOT / job.artifacts
    models = pipeline.benchmark_models(A)
    system = next(iter(models.values())).system
    spec = bm.BenchmarkSpec.from_parameters(job.params, models).validate(system.n_y)
    dt = next(iter(models.values())).meta["dt"]
    return bm, system, models, spec, dt, A


def run_bench_calib(job: J.Job, log) -> None:
    from kkl_fdi import layout
    bm, system, models, spec, dt, A = _bench_setup(job)
    part = bm.calibrate_run(system, models, spec, dt)
    bm.save_calibration(part, layout.benchmark_calibration_path(job.params["label"], A), spec)
    if "hybrid-glr" in spec.methods:       # the front door's hybrid thresholds (kkl_fdi.thresholds.hybrid_calibration)
        bm.save_hybrid_thresholds(part, spec, layout.observer_dir("geometry", A))


def run_bench_chunk(job: J.Job, log) -> None:
    from kkl_fdi import layout
    bm, system, models, spec, dt, A = _bench_setup(job)
    label = job.params["label"]
    cal = bm.load_calibration(layout.benchmark_calibration_path(label, A), spec)["calibration"]
    rows_all = bm.scenarios(spec, system.n_y)
    k, n = job.params["job"], job.params["n_jobs"]
    part = bm.evaluate_rows(system, models, spec, dt, cal, bm.chunk_rows(rows_all, k, n), len(rows_all))
    bm.save_part(part, layout.benchmark_chunk_stem(label, k, n, A), spec)


def run_bench_gather(job: J.Job, log) -> None:
    from kkl_fdi import benchmark as bm
    from kkl_fdi import layout
    from kkl_fdi.systems import make_system
    A = ROOT / job.artifacts
    label = job.params["label"]
    cal = bm.load_calibration(layout.benchmark_calibration_path(label, A))
    spec = cal["spec"]
    n_y = make_system(json.loads(layout.setup_path(A).read_text())["system"]).n_y
    n = job.params["n_jobs"]
    parts = [bm.load_part(layout.benchmark_chunk_stem(label, k, n, A), spec) for k in range(n)]
    bm.save_results(bm.gather(spec, n_y, cal, parts, cal["dt"]), layout.benchmark_dir(A), label)


def run_long_part(job: J.Job, log) -> None:
    from kkl_fdi import longrun as L
    from kkl_fdi.book import pipeline
    A = ROOT / job.artifacts
    obs = pipeline.load_observer(job.params["variant"], A)
    spec = L.LongRunSpec.from_parameters(job.params)
    cus = L.cusum_from_benchmark(A, job.params["bench"])
    for name, part in L.run_parts(obs, spec, tuple(L.PARTS), obs.meta["dt"], cusum=cus).items():
        L.save_part(part, L.part_stem(A, name), spec, obs.config())
        t = part["timing"]
        print(f"{name}: {t['records']} records of {t['record_s'] / 3600:.2f} h, {t['samples']} samples; "
              f"simulation {t['simulate']:.1f} s, detection {t['detect']:.1f} s (shares of one batch)", file=log)


def run_long_gather(job: J.Job, log) -> None:
    from kkl_fdi import longrun as L
    from kkl_fdi.book import pipeline
    A = ROOT / job.artifacts
    obs = pipeline.load_observer(job.params["variant"], A)
    spec = L.LongRunSpec.from_parameters(job.params)
    L.gather(A, obs, pipeline.observer_dir(job.params["variant"], A), spec, job.params["cost_seeds"],
             job.params["cost_fault_free"], job.params["bench"])


def run_limit(job: J.Job, log) -> None:
    from kkl_fdi import limit
    from kkl_fdi.book import pipeline
    A = ROOT / job.artifacts
    models = pipeline.limit_models(A, **{k: job.params[k] for k in pipeline.SLOW_KEYS if k in job.params})
    obs = next(iter(models.values()))
    kw = limit.settings(**job.params)
    res = limit.study(models, obs.system, obs.meta["dt"], **kw)
    limit.save(res, A, kw, limit.observer_hashes(models))
    print(f"limit study: {res['seconds']:.1f} s", file=log)


def run_estimation(job: J.Job, log) -> None:
    from kkl_fdi import estimation as E
    from kkl_fdi.book import pipeline
    A = ROOT / job.artifacts
    E.run_and_save(A, E.EstimationSpec.from_parameters(job.params), lambda s: print(s, file=log, flush=True),
                   **pipeline.estimation_inputs(A))


def run_fit(job: J.Job, log) -> None:
    """``kkl-fdi fit`` for the page "Your own system" (:func:`kkl_fdi.fit.fit`), into ``own/<name>``: the job owns
    that folder, so an older one (a rerun) is removed first; the fit computes its whole chain itself."""
    import shutil

    from kkl_fdi import fit as F
    from kkl_fdi import layout
    from kkl_fdi.artifacts import job_computes
    out = layout.own_dir(job.params["name"], ROOT / job.artifacts)
    out.parent.mkdir(parents=True, exist_ok=True)
    for d in (out, F.partial_dir(out)):
        shutil.rmtree(d, ignore_errors=True)
    with job_computes():
        F.fit(job.params["system"], out, profile=job.params["profile"], overrides=job.params["overrides"],
              log=lambda s: print(s, file=log, flush=True))


RUN = {"notebook": run_notebook, "setup": run_setup, "data": run_data, "train": run_train, "train_bank": run_train_bank,
       "bench_calib": run_bench_calib, "bench_chunk": run_bench_chunk, "bench_gather": run_bench_gather,
       "long_part": run_long_part, "long_gather": run_long_gather, "limit": run_limit,
       "estimation": run_estimation, "fit": run_fit}


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("name", nargs="?", help="a job of the table (workflow/jobs.py)")
    ap.add_argument("--profile", default=None)
    ap.add_argument("--job", help="the job itself, as workflow/jobs.py's Job.encode() writes it")
    a = ap.parse_args(argv)
    if a.job:
        job = J.Job.decode(a.job)
    else:
        table = J.job_table(a.profile or None)
        if a.name not in table:
            print(f"[book] unknown job {a.name!r}; known: {', '.join(table)}", file=sys.stderr)
            return 2
        job = table[a.name]
    set_threads(job.threads)
    os.environ["KKL_FDI_BUILD"] = "1"
    os.environ["KKL_FDI_ARTIFACTS"] = str(ROOT / J.ART)   # the main chain's folder, whatever the caller set
    log_path = ROOT / J.BUILD / "logs" / f"{job.name}.log"
    log_path.parent.mkdir(parents=True, exist_ok=True)
    start, wall0, cpu0 = time.time(), time.perf_counter(), resource.getrusage(resource.RUSAGE_CHILDREN)
    self0 = resource.getrusage(resource.RUSAGE_SELF)
    print(f"[book] start {job.name}", flush=True)
    with open(log_path, "w") as log:
        try:
            if job.kind != "notebook":   # a notebook's kernel reads the thread count from the environment
                import torch
                torch.set_num_threads(job.threads)
            RUN[job.kind](job, log)
        except JobError as e:
            print(f"[book] FAILED {job.name}: {e}", file=sys.stderr, flush=True)
            return 1
        except Exception as e:  # a script job: name it and show the traceback
            traceback.print_exc(file=log)
            print(f"[book] FAILED {job.name} ({job.kind}): {type(e).__name__}: {e}  [log: "
                  f"{log_path.relative_to(ROOT)}]", file=sys.stderr, flush=True)
            return 1
    wall = time.perf_counter() - wall0
    ch, me = resource.getrusage(resource.RUSAGE_CHILDREN), resource.getrusage(resource.RUSAGE_SELF)
    cpu = (ch.ru_utime - cpu0.ru_utime + ch.ru_stime - cpu0.ru_stime
           + me.ru_utime - self0.ru_utime + me.ru_stime - self0.ru_stime)
    rec = {"job": job.name, "kind": job.kind, "chain": job.chain, "notebook": job.notebook, "start": start,
           "end": time.time(), "wall_s": wall, "cpu_s": cpu, "threads": job.threads,
           "max_rss_mb": max(ch.ru_maxrss, me.ru_maxrss) / 1024.0,
           "outputs": {f: J.fingerprint(ROOT / f) for f in job.outputs if f != job.timing}}
    from kkl_fdi.artifacts import atomic_write_json
    atomic_write_json(ROOT / job.timing, rec)
    print(f"[book] done  {job.name} in {wall:.0f} s", flush=True)
    return 0


if __name__ == "__main__":
    rc = main()
    # Leave without the interpreter's teardown: every output is written and closed by now (atomic
    # writes, the log's `with`), and unloading torch, pandas and matplotlib took 0.9-1.2 s of each job.
    sys.stdout.flush()
    sys.stderr.flush()
    os._exit(rc)
