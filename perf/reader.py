"""Reading and writing the files of ``kkl-fdi detect``, every figure measured in this one run, on a CSV
of ``--minutes`` at the model's sample spacing (five phases, σ = 0.02 noise, written as ``%.12g``):

* the reader: the line-by-line ``csv`` reader that ``detect`` used before :mod:`kkl_fdi.records`
  (taken from the git revision ``--before``, default ``0542cff``) against today's block reader (pandas'
  C parser, the time grid and the unwrapping included): samples per second and their ratio;
* the writer: ``numpy.savetxt`` with ``%.9g`` (before) against :func:`kkl_fdi.records.format_rows`,
  on the 27 columns of ``detect``'s output;
* ``kkl-fdi detect`` end to end, parsing, detection and writing included (a subprocess): samples per
  second and its peak resident memory.

    python perf/reader.py [--minutes 60] [--model DIR] [--before REV]

Goal (issue "builds anywhere … real CSVs at C speed"): ≥ 2·10⁵ samples/s end to end on a 24-h file, in
≤ 1 GB (``--minutes 1440`` measures that; it writes a file of about 1 GB first).
"""
import argparse
import io
import json
import resource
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


def old_reader(rev: str):
    """The line reader of ``kkl_fdi.cli`` at ``rev`` (LineReader, _blocks), as a module."""
    src = subprocess.run(["git", "-C", str(ROOT), "show", f"{rev}:src/kkl_fdi/cli.py"], check=True,
                         capture_output=True, text=True).stdout
    mod = types.ModuleType("cli_before")
    mod.__dict__["__name__"] = "cli_before"
    exec(compile(src.replace("from .", "from kkl_fdi."), "cli_before", "exec"), mod.__dict__)
    return mod


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--minutes", type=float, default=60.0)
    ap.add_argument("--model", default=None, help="observer folder (default: the book's default observer)")
    ap.add_argument("--before", default="0542cff", help="the git revision whose line reader is compared")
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

        old = old_reader(a.before)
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
        w_old = time.perf_counter() - t0
        t0 = time.perf_counter()
        R.format_rows(floats, flags)
        w_new = time.perf_counter() - t0
        out.update({"write_before_rows_per_s": k / w_old, "write_rows_per_s": k / w_new, "write_ratio": w_old / w_new})
        print(f"writer on {k} rows of {floats.shape[1] + flags.shape[1]} columns: before {k / w_old:.3g} rows/s, "
              f"now {k / w_new:.3g} rows/s ({w_old / w_new:.1f}x)", flush=True)

        cmd = [sys.executable, "-m", "kkl_fdi.cli", "detect", str(src), "-o", str(Path(d) / "out.csv"), "--model",
               str(model)]
        t0 = time.perf_counter()
        subprocess.run(cmd, check=True, capture_output=True)
        el = time.perf_counter() - t0
        rss = resource.getrusage(resource.RUSAGE_CHILDREN).ru_maxrss / 1024.0
    out.update({"detect_s": el, "detect_samples_per_s": m / el, "detect_rss_peak_mb": rss})
    print(f"kkl-fdi detect end to end ({det.method}): {el:.1f} s, {m / el:.3g} samples/s (goal >= 2e5 on 24 h); "
          f"peak resident memory {rss:.0f} MB (goal <= 1024 MB)", flush=True)
    print(json.dumps(out))


if __name__ == "__main__":
    main()
