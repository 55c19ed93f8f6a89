"""The book's workflow through the SLURM executor, on a SLURM that runs here (``tools/slurm_local.sh start``;
CI starts one, see .ci/run): a few jobs of the tiny profile become batch jobs, one is killed on the cluster
(``scancel``) and the next run resumes without redoing the finished one; the outputs match the local build
(conftest's ``tiny_book``). Without a SLURM up, the test skips, naming what is missing.

Kept cheap (about two minutes): only the main chain's setup and data, one observer and one page, not the book.
"""
import json
import os
import re
import shutil
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest
from test_workflow import PROFILE, J, copy_repo, env_for  # J: workflow/jobs.py

pytestmark = [pytest.mark.cluster, pytest.mark.workflow]

#: What runs through SLURM: the targets, and the jobs they make (setup_main and data_main first).
TARGETS = ("02_data", "train_main_paper")
JOBS = ("setup_main", "data_main", "02_data", "train_main_paper")
KILLED = "data_main"            # cancelled on the cluster while it runs
#: The SLURM executor as this repository runs it (README, "On a cluster"). No accounting here: the plugin would
#: wait on sacct forever, so squeue gives the states (the local SLURM keeps finished jobs for an hour).
SLURM = ("--executor", "slurm", "--jobs", "2", "--slurm-status-command", "squeue",
         "--slurm-init-seconds-before-status-checks", "2", "--slurm-keep-successful-logs")
RUN_TIMEOUT = 600               # seconds for one run of the workflow (a hang fails the test, not CI's clock)


def slurm_or_skip():
    """Skip unless a SLURM controller answers with a usable node."""
    hint = "start a one-node SLURM with `tools/slurm_local.sh start` (root, Debian)"
    missing = [c for c in ("sbatch", "squeue", "scancel", "sinfo") if not shutil.which(c)]
    if missing:
        pytest.skip(f"no SLURM here ({', '.join(missing)} not found): {hint}")
    conf = os.environ.get("SLURM_CONF")
    if conf and Path(conf).resolve() != Path("/etc/slurm/slurm.conf"):
        pytest.skip(f"SLURM_CONF={conf}: the executor's jobstep drops SLURM_CONF inside jobs, so only a SLURM "
                    "configured in /etc/slurm/slurm.conf runs the workflow")
    try:
        p = subprocess.run(["sinfo", "-h", "-N", "-o", "%t"], capture_output=True, text=True, timeout=30)
    except subprocess.TimeoutExpired:
        pytest.skip(f"no SLURM controller answers (sinfo timed out): {hint}")
    states = p.stdout.split()
    if p.returncode or not any(s.rstrip("*~#!%$@^-") in ("idle", "mix", "alloc") for s in states):
        why = p.stderr.strip().splitlines()[-1] if p.stderr.strip() else f"node states {states or 'none'}"
        pytest.skip(f"no SLURM node is up ({why}): {hint}")
    try:
        import snakemake_executor_plugin_slurm  # noqa: F401
    except ImportError:
        pytest.fail("SLURM is up but snakemake-executor-plugin-slurm is not installed (environment-requirements.txt)")


def command(*extra) -> list:
    return [sys.executable, "tools/build_book.py", "--profile", PROFILE, "--cores", "2", "--", *TARGETS, *SLURM,
            *extra]


def slurm_logs(repo: Path, job: str) -> dict:
    """{SLURM job id: log text} of the batch jobs that ran ``job`` (the plugin's logs, kept)."""
    d = repo / ".snakemake" / "slurm_logs" / f"rule_{job}"
    return {int(p.stem): p.read_text(errors="replace") for p in d.glob("*.log")} if d.is_dir() else {}


def slurm_state(jobid: int) -> str:
    p = subprocess.run(["squeue", "-h", "-t", "all", "-j", str(jobid), "-o", "%T"], capture_output=True, text=True,
                       timeout=30)
    return p.stdout.strip()


def cancel_ours(repo: Path):
    """scancel every batch job this test submitted that may still run (a failed or timed-out test)."""
    ids = [str(i) for j in JOBS for i in slurm_logs(repo, j)]
    if ids:
        subprocess.run(["scancel", *ids], capture_output=True, timeout=30)


def finish(proc: subprocess.Popen, log: Path, repo: Path) -> int:
    try:
        return proc.wait(timeout=RUN_TIMEOUT)
    except subprocess.TimeoutExpired:
        os.killpg(proc.pid, signal.SIGKILL)
        proc.wait()
        cancel_ours(repo)
        pytest.fail(f"the SLURM run took more than {RUN_TIMEOUT} s:\n{log.read_text()[-4000:]}")


def without(d, keys=("seconds", "hash")):
    """A JSON value without its wall-clock times (and the hash of a config that holds one)."""
    if isinstance(d, dict):
        return {k: without(v, keys) for k, v in d.items() if k not in keys}
    if isinstance(d, list):
        return [without(v, keys) for v in d]
    return d


def same_output(mine: Path, ref: Path) -> None:
    """A file written through SLURM is the local build's: byte for byte (so they are here: data, setup,
    weights), but for the wall-clock times in JSON (generation and training seconds, and the hash of the
    observer's config, which holds them); arrays and weights are compared by value if their bytes differ."""
    if mine.read_bytes() == ref.read_bytes():
        return
    if mine.suffix == ".json":
        assert without(json.loads(mine.read_text())) == without(json.loads(ref.read_text())), mine
    elif mine.suffix == ".npz":
        a, b = np.load(mine, allow_pickle=False), np.load(ref, allow_pickle=False)
        assert sorted(a.files) == sorted(b.files), mine
        for k in a.files:
            np.testing.assert_array_equal(a[k], b[k], err_msg=f"{mine}: {k}")
    elif mine.suffix == ".pt":
        import torch  # the same seed and one thread give the same bytes here; another BLAS may round apart
        torch.testing.assert_close(torch.load(mine, map_location="cpu"), torch.load(ref, map_location="cpu"),
                                   rtol=1e-6, atol=1e-7, msg=f"{mine}: other weights")
    else:
        raise AssertionError(f"{mine} differs from the local build's {ref}")


def same_page(mine: Path, ref: Path) -> None:
    """An executed page: the same cells, the same kinds of output and the same figures (text outputs may carry
    timings, the cell metadata carries the execution times)."""
    a, b = (json.loads(p.read_text())["cells"] for p in (mine, ref))
    assert [c["source"] for c in a] == [c["source"] for c in b], mine
    for k, (ca, cb) in enumerate(zip(a, b)):
        oa, ob = ca.get("outputs", []), cb.get("outputs", [])
        assert [(o["output_type"], sorted(o.get("data", {}))) for o in oa] == \
               [(o["output_type"], sorted(o.get("data", {}))) for o in ob], f"{mine} cell {k}"
        assert not [o for o in oa if o["output_type"] == "error"], f"{mine} cell {k}"
        assert [o.get("data", {}).get("image/png") for o in oa] == [o.get("data", {}).get("image/png") for o in ob], \
            f"{mine} cell {k}: another figure"


def test_the_workflow_runs_through_slurm_resumes_after_scancel_and_matches_the_local_build(request, tmp_path):
    slurm_or_skip()
    t0 = time.perf_counter()
    repo = copy_repo(tmp_path / "repo")
    table = J.job_table(repo / PROFILE)
    env = env_for(repo)
    log1, log2 = tmp_path / "run1.log", tmp_path / "run2.log"
    try:
        # run 1: cancel data_main on the cluster once its runner has started (setup_main has finished by then)
        with open(log1, "w") as fh:
            proc = subprocess.Popen(command(), cwd=repo, env=env, stdout=fh, stderr=subprocess.STDOUT,
                                    start_new_session=True)
        killed = None
        deadline = time.time() + RUN_TIMEOUT
        while killed is None and time.time() < deadline and proc.poll() is None:
            for jobid, text in slurm_logs(repo, KILLED).items():
                if f"[book] start {KILLED}" in text:
                    subprocess.run(["scancel", str(jobid)], check=True, timeout=30)
                    killed = jobid
            time.sleep(0.1)
        rc = finish(proc, log1, repo)
        out1 = log1.read_text()
        assert killed is not None, f"{KILLED} never started through SLURM (rc {rc}):\n{out1[-4000:]}"
        assert rc != 0, f"the run went on after {KILLED} was cancelled:\n{out1[-4000:]}"
        assert slurm_state(killed).startswith("CANCELLED"), slurm_state(killed)
        assert "SLURM run ID" in out1 and "Exiting because a job execution failed" in out1, out1[-4000:]
        timings = repo / J.TIMINGS
        assert (timings / "setup_main.json").exists() and not (timings / f"{KILLED}.json").exists()
        setup_done = (timings / "setup_main.json").stat().st_mtime_ns
        t1 = time.perf_counter()

        # run 2: resumes; setup_main is not redone, the cancelled job and those after it run
        with open(log2, "w") as fh:
            proc = subprocess.Popen(command(), cwd=repo, env=env, stdout=fh, stderr=subprocess.STDOUT,
                                    start_new_session=True)
        rc = finish(proc, log2, repo)
        out2 = log2.read_text()
        assert rc == 0, f"the resumed SLURM run failed ({rc}):\n{out2[-6000:]}"
        t2 = time.perf_counter()
    finally:
        cancel_ours(repo)
    assert (timings / "setup_main.json").stat().st_mtime_ns == setup_done, "setup_main was redone"
    ran = set(re.findall(r"Finished jobid: \d+ \(Rule: (\w+)\)", out2))
    assert ran == set(JOBS) - {"setup_main"}, ran
    # every job went through SLURM: one batch job each (two for the cancelled one), completed, its log the runner's
    for job in JOBS:
        logs = slurm_logs(repo, job)
        assert len(logs) == (2 if job == KILLED else 1), (job, sorted(logs))
        jobid = max(logs)
        assert f"[book] done  {job}" in logs[jobid], (job, logs[jobid][-2000:])
        assert slurm_state(jobid) == "COMPLETED", (job, jobid, slurm_state(jobid))
    assert not (repo / "_build/html").exists()       # only the targets ran, not the book

    # the outputs are those of the local build of the tiny book
    ref = request.getfixturevalue("tiny_book")
    for job in JOBS:
        for f in table[job].writes:
            same_output(repo / f, ref / f)
    same_page(repo / table["02_data"].executed, ref / table["02_data"].executed)
    print(f"SLURM: run 1 (cancelled) {t1 - t0:.0f} s, run 2 (resumed) {t2 - t1:.0f} s")
