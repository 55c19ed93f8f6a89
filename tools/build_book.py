"""Build the book: a thin wrapper around the Snakemake workflow in workflow/Snakefile.

    python tools/build_book.py                           # the whole book at paper scale (make book)
    python tools/build_book.py --profile src/kkl_fdi/profiles/tiny.yaml      # the tiny profile
    python tools/build_book.py --dry-run                 # what would run, and why
    python tools/build_book.py -- --forcerun 06_case_b   # anything after -- goes to snakemake

Executed notebooks go to _build/executed/, artefacts to _build/artifacts/, job records and logs to
_build/logs/, the staged book sources to _build/stage/ and the site to _build/html/. The source tree
is left untouched (committed notebooks keep no outputs). Snakemake keeps its own records in .snakemake/.
"""
from __future__ import annotations

import argparse
import os
import subprocess
import sys
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]


def snakemake_command(profile: str | None = None, cores: int | None = None, dry_run: bool = False,
                      extra=()) -> list:
    """The snakemake command line. Options that take several values come first, and a flag without
    values stands last before ``extra``, so targets and options in ``extra`` are read as such."""
    cmd = [sys.executable, "-m", "snakemake", "--snakefile", str(ROOT / "workflow" / "Snakefile")]
    if profile:
        cmd += ["--config", f"profile={profile}"]
    cmd += ["--quiet", "rules", "host", "--directory", str(ROOT), "--cores", str(cores or os.cpu_count() or 1)]
    if dry_run:
        cmd += ["--dry-run"]
    return cmd + ["--rerun-incomplete"] + list(extra)


def stale_lock() -> bool:
    """True when Snakemake's lock on this folder is left over from a build that was killed (no
    Snakemake process of this folder is alive)."""
    locks = ROOT / ".snakemake" / "locks"
    if not locks.is_dir() or not any(locks.iterdir()):
        return False
    import psutil
    me = os.getpid()
    for p in psutil.process_iter(["pid", "cmdline", "cwd"]):
        try:
            cmd = " ".join(p.info["cmdline"] or [])
            ours = "snakemake" in cmd and "workflow/Snakefile" in cmd and p.info["cwd"] == str(ROOT)
            if p.info["pid"] != me and ours:
                return False
        except (psutil.Error, TypeError):
            continue
    return True


def foreign(profile) -> list:
    """``--forcerun`` for every job whose output was changed behind the workflow's back, with a message
    naming the file: the job runs again (and so does every job that reads it), so no page is rendered
    from an artefact another run wrote."""
    sys.path.insert(0, str(ROOT / "workflow"))
    import jobs as J
    edits = J.foreign_edits(J.job_table(profile))
    for job, f in edits:
        print(f"[book] {f} was changed outside the build since job {job} wrote it: rerunning {job} and the "
              "jobs that read it", flush=True)
    names = sorted({job for job, _ in edits})
    return ["--forcerun", *names] if names else []


def main(argv=None) -> int:
    argv = list(sys.argv[1:] if argv is None else argv)
    extra = []
    if "--" in argv:
        k = argv.index("--")
        argv, extra = argv[:k], argv[k + 1:]
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--profile", help="YAML of papermill parameters: {all: {...}, <notebook>: {...}}")
    ap.add_argument("--cores", type=int, default=None, help="jobs side by side (default: every core)")
    ap.add_argument("--dry-run", "-n", action="store_true", help="print what would run, and why")
    a = ap.parse_args(argv)
    profile = a.profile
    if profile and not Path(profile).is_absolute():
        profile = str((Path.cwd() / profile).resolve())
    t0 = time.perf_counter()
    if stale_lock():   # a killed build: release its lock; --rerun-incomplete redoes its unfinished jobs
        print("[book] releasing the lock of a build that was killed", flush=True)
        subprocess.call(snakemake_command(profile, a.cores, False, ["--unlock"]), cwd=str(ROOT),
                        stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    forced = foreign(profile)
    if forced and "--forcerun" in extra:    # one --forcerun list: the user's and the edited jobs'
        k = extra.index("--forcerun") + 1
        extra = extra[:k] + forced[1:] + extra[k:]
    else:
        extra = forced + extra
    rc = subprocess.call(snakemake_command(profile, a.cores, a.dry_run, extra), cwd=str(ROOT))
    print(f"[book] {'dry run' if a.dry_run else 'build'} {'finished' if rc == 0 else 'FAILED'} in "
          f"{time.perf_counter() - t0:.0f} s", flush=True)
    return rc


if __name__ == "__main__":
    sys.exit(main())
