"""Reading and writing the files of ``kkl-fdi detect``, every figure measured in this one run, on a CSV
of ``--minutes`` at the model's sample spacing (five phases, σ = 0.02 noise, written as ``%.12g``):

* the reader: the line-by-line ``csv`` reader that ``detect`` used before :mod:`kkl_fdi.records`
  (taken from the git revision ``--before``, default ``0542cff``) against today's block reader (pandas'
  C parser, the time grid and the unwrapping included): samples per second and their ratio;
* the writer: ``numpy.savetxt`` with ``%.9g``, and :func:`kkl_fdi.records.format_rows` as it was at
  ``--before-detect`` (default ``526e899``: one column at a time, a (rows, 9) integer division per
  column), against today's (two characters per uint16 word, every column at once), on the 27 columns of
  ``detect``'s output; the two ``format_rows`` must write the same bytes;
* ``kkl-fdi detect`` end to end, parsing, detection and writing included (a subprocess, the package of
  ``--before-detect`` from ``git archive`` against today's; today's writes in a thread beside the
  detector): samples per second, their ratio, and each one's peak resident memory; and today's on the
  same record as Parquet, in and out (when pyarrow is installed).

    python perf/reader.py [--minutes 60] [--model DIR] [--before REV] [--before-detect REV]

Goal (issue "builds anywhere … real CSVs at C speed"): ≥ 2·10⁵ samples/s end to end on a 24-h file, in
≤ 1 GB (``--minutes 1440`` measures that; it writes a file of about 1 GB first).
"""
import argparse
import io
import json
import subprocess
import sys
import tempfile
import time
import types
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / "perf"))
from detector import synthetic  # noqa: E402


def old_module(rev: str, path: str, name: str):
    """The file ``path`` of the package at the git revision ``rev``, as a module called ``name``."""
    src = subprocess.run(["git", "-C", str(ROOT), "show", f"{rev}:{path}"], check=True,
                         capture_output=True, text=True).stdout
    mod = types.ModuleType(name)
    mod.__dict__["__name__"] = name
    exec(compile(src.replace("from .", "from kkl_fdi."), name, "exec"), mod.__dict__)
    return mod


def old_package(rev: str, into: Path) -> Path:
    """``src/`` of the git revision ``rev``, unpacked under ``into`` (for a subprocess's PYTHONPATH)."""
    tar = subprocess.run(["git", "-C", str(ROOT), "archive", rev, "src/kkl_fdi"], check=True,
                         capture_output=True).stdout
    subprocess.run(["tar", "-x", "-C", str(into)], input=tar, check=True)
    return into / "src"


#: Runs a command and prints its seconds and peak resident memory (kB). A child's ru_maxrss starts at its
#: parent's resident size when it forks, so the command is started from this small process, not from the
#: benchmark, which holds the record and would inflate the figure.
_MEASURE = ("import resource, subprocess, sys, time\n"
            "t0 = time.perf_counter()\n"
            "rc = subprocess.run(sys.argv[1:], stdout=subprocess.DEVNULL).returncode\n"
            "print(rc, time.perf_counter() - t0, resource.getrusage(resource.RUSAGE_CHILDREN).ru_maxrss)\n")


def detect_run(cmd, env=None):
    """Seconds and peak resident memory (MB) of one ``kkl-fdi detect`` subprocess (:data:`_MEASURE`)."""
    import os
    p = subprocess.run([sys.executable, "-c", _MEASURE, *cmd], env=dict(os.environ, **(env or {})),
                       capture_output=True, text=True, check=True)
    rc, el, kb = p.stdout.split()
    if rc != "0":
        raise RuntimeError(f"{' '.join(cmd)} failed: {p.stderr}")
    return float(el), int(kb) / 1024.0


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--minutes", type=float, default=60.0)
    ap.add_argument("--model", default=None, help="observer folder (default: the book's default observer)")
    ap.add_argument("--before", default="0542cff", help="the git revision whose line reader is compared")
    ap.add_argument("--before-detect", default="526e899",
                    help="the git revision whose writer and whole detect are compared")
    a = ap.parse_args()
    from kkl_fdi import records as R
    from kkl_fdi.fdi import Detector
    from kkl_fdi.hybrid import periodic_coordinates
    from kkl_fdi.layout import default_observer_dir
    model = Path(a.model) if a.model else default_observer_dir()
    det = Detector.from_saved(model)
    obs = det.obs
    dt, n_y = obs.meta["dt"], obs.system.n_y
    m = int(a.minutes * 60 / dt)
    out = {"model": str(model), "minutes": a.minutes, "samples": m}
    with tempfile.TemporaryDirectory() as d:
        src = Path(d) / "in.csv"
        with open(src, "w") as fh:
            fh.write("t," + ",".join(f"y{i}" for i in range(1, n_y + 1)) + "\n")
            for tt, yy in synthetic(m, n_y, dt, 100_000):
                fh.write(R.format_rows(np.column_stack([tt, yy]), np.zeros((tt.size, 0))).decode())
        out["file_mb"] = src.stat().st_size / 2**20

        old = old_module(a.before, "src/kkl_fdi/cli.py", "cli_before")
        import pandas  # noqa: F401  (imported before the clocks start, as in a running detect)

        import kkl_fdi.observer  # noqa: F401
        t0 = time.perf_counter()
        with open(src) as fh:
            reader = old.LineReader(str(src), fh.readline(), n_y, dt)
            n_old = sum(b[0].size for b in old._blocks(reader, fh, 20000))
        old_s = time.perf_counter() - t0

        per = periodic_coordinates(obs.system)[list(obs.system.measured)]
        t0 = time.perf_counter()
        grid, unwrap = R.TimeGrid(dt, str(src)), R.Unwrapper(per)
        n_new = 0
        for t, y, lines in R.blocks(src, n_y):
            grid.check(t, lines)
            unwrap(y)
            n_new += t.size
        new_s = time.perf_counter() - t0
        assert n_old == n_new == m
        out.update({"read_before_samples_per_s": m / old_s, "read_samples_per_s": m / new_s,
                    "read_ratio": old_s / new_s})
        print(f"reader on {m} samples ({out['file_mb']:.0f} MB): before {m / old_s:.3g} samples/s, now "
              f"{m / new_s:.3g} samples/s ({old_s / new_s:.1f}x)", flush=True)

        k = min(m, 200_000)
        rng = np.random.default_rng(0)
        floats = np.column_stack([np.arange(k) * dt, np.abs(rng.normal(0, 0.02, (k, 2 * n_y)))])
        flags = rng.random((k, 1 + 3 * n_y)) < 0.05
        t0 = time.perf_counter()
        np.savetxt(io.StringIO(), np.column_stack([floats, flags]), delimiter=",",
                   fmt=["%.9g"] * floats.shape[1] + ["%d"] * flags.shape[1])
        w_savetxt = time.perf_counter() - t0
        old_rows = old_module(a.before_detect, "src/kkl_fdi/records.py", "records_before").format_rows
        t0 = time.perf_counter()
        before_bytes = old_rows(floats, flags)
        w_old = time.perf_counter() - t0
        t0 = time.perf_counter()
        now_bytes = R.format_rows(floats, flags)
        w_new = time.perf_counter() - t0
        assert now_bytes == before_bytes, "format_rows writes other bytes than at --before-detect"
        out.update({"write_savetxt_rows_per_s": k / w_savetxt, "write_before_rows_per_s": k / w_old,
                    "write_rows_per_s": k / w_new, "write_ratio": w_old / w_new})
        print(f"writer on {k} rows of {floats.shape[1] + flags.shape[1]} columns: savetxt {k / w_savetxt:.3g} rows/s, "
              f"format_rows at {a.before_detect} {k / w_old:.3g} rows/s, now {k / w_new:.3g} rows/s "
              f"({w_old / w_new:.1f}x), the same bytes", flush=True)

        def cmd(src_file, out_name):
            return [sys.executable, "-m", "kkl_fdi.cli", "detect", str(src_file), "-o", str(Path(d) / out_name),
                    "--model", str(model)]
        before_src = old_package(a.before_detect, Path(d))
        el_old, rss_old = detect_run(cmd(src, "before.csv"), {"PYTHONPATH": str(before_src)})
        el, rss = detect_run(cmd(src, "now.csv"))
        same = (Path(d) / "before.csv").read_bytes() == (Path(d) / "now.csv").read_bytes()
        out.update({"detect_before_s": el_old, "detect_before_samples_per_s": m / el_old,
                    "detect_before_rss_peak_mb": rss_old, "detect_s": el, "detect_samples_per_s": m / el,
                    "detect_rss_peak_mb": rss, "detect_ratio": el_old / el, "detect_same_output": same})
        print(f"kkl-fdi detect end to end ({det.method}), CSV in and out: at {a.before_detect} {el_old:.1f} s, "
              f"{m / el_old:.3g} samples/s, {rss_old:.0f} MB; now {el:.1f} s, {m / el:.3g} samples/s, {rss:.0f} MB "
              f"({el_old / el:.2f}x; the same output file: {same}). Goal >= 2e5 samples/s on 24 h, <= 1024 MB",
              flush=True)
        try:
            import pyarrow as pa
            import pyarrow.parquet as pq
        except ImportError:
            print("Parquet: pyarrow is not installed, not measured", flush=True)
        else:
            import pandas as pd
            src_pq = Path(d) / "in.parquet"
            pq.write_table(pa.Table.from_pandas(pd.read_csv(src), preserve_index=False), src_pq)
            el_pq, rss_pq = detect_run(cmd(src_pq, "now.parquet"))
            out.update({"detect_parquet_s": el_pq, "detect_parquet_samples_per_s": m / el_pq,
                        "detect_parquet_rss_peak_mb": rss_pq})
            print(f"kkl-fdi detect end to end, Parquet in and out: {el_pq:.1f} s, {m / el_pq:.3g} samples/s, "
                  f"{rss_pq:.0f} MB", flush=True)
    print(json.dumps(out))


if __name__ == "__main__":
    main()
