"""The detector on long records, every figure measured in this one run, with the book's default observer:

* detection itself (filter, T*, residuals, decisions) on a record of ``--hours`` at the model's sample
  spacing, fed in blocks (``Detector.run_chunks``): samples per second and the peak resident memory of
  the process, which must not grow with the length (the record is generated block by block, so only
  the detector holds memory);
* the same through the command line on a CSV file of ``--csv-minutes`` (parsing included);
* the online detector, one sample at a time: seconds per sample and the margin over real time.

    python perf/detector.py [--hours 24] [--csv-minutes 10] [--model DIR]

Goals (issue "a detector you can leave running"): ≥ 2·10⁵ samples/s for the detection itself at any
length, ≤ 1 GB of resident memory for a 24-hour record, ≥ 100× real time online.
"""
import argparse
import json
import resource
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np


def synthetic(n: int, n_y: int, dt: float, block: int, seed: int = 0):
    """Blocks (t, y) of a long record: measured phases drifting at their own rates plus σ = 0.02 noise
    (the values matter little for the cost; the generator keeps the input itself out of memory)."""
    rng = np.random.default_rng(seed)
    rate = rng.normal(0.0, 1.0, n_y)
    for a in range(0, n, block):
        k = np.arange(a, min(a + block, n))
        t = k * dt
        yield t, t[:, None] * rate + 0.3 * np.sin(0.7 * t)[:, None] + 0.02 * rng.standard_normal((k.size, n_y))


def rss_mb() -> float:
    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--hours", type=float, default=24.0)
    ap.add_argument("--csv-minutes", type=float, default=10.0)
    ap.add_argument("--block", type=int, default=20000)
    ap.add_argument("--model", default=None, help="observer folder (default: the book's default observer)")
    a = ap.parse_args()
    from kkl_fdi.fdi import Detector
    from kkl_fdi.layout import default_observer_dir
    model = Path(a.model) if a.model else default_observer_dir()
    det = Detector.from_saved(model)          # the detector kkl-fdi detect runs on this folder
    obs = det.obs
    dt, n_y = obs.meta["dt"], obs.system.n_y
    out = {"model": str(model), "dt": dt, "method": det.method}

    n = int(a.hours * 3600 / dt)
    list(det.run_chunks(synthetic(2 * a.block, n_y, dt, a.block)))      # warm up (lazy imports, allocations)
    rss0 = rss_mb()
    t0 = time.perf_counter()
    state = det.state()
    for _ in det.run_chunks(synthetic(n, n_y, dt, a.block), state):
        pass
    el = time.perf_counter() - t0
    out.update({"hours": a.hours, "samples": n, "detect_s": el, "samples_per_s": n / el, "rss_before_mb": rss0,
                "rss_peak_mb": rss_mb()})
    print(f"{a.hours:g} h record ({n} samples) in blocks of {a.block}: {el:.1f} s, {n / el:.3g} samples/s "
          f"(goal >= 2e5); peak resident memory {rss_mb():.0f} MB (goal <= 1024 MB)", flush=True)

    on = det.online(dt)
    t, y = next(synthetic(4000, n_y, dt, 4000))
    t0 = time.perf_counter()
    for k in range(t.size):
        on.step(t[k], y[k])
    per = (time.perf_counter() - t0) / t.size
    out.update({"online_s_per_sample": per, "realtime_margin": dt / per})
    print(f"online: {1e6 * per:.0f} µs per sample, {dt / per:.0f}x real time (goal >= 100x)", flush=True)

    m = int(a.csv_minutes * 60 / dt)
    with tempfile.TemporaryDirectory() as d:
        src = Path(d) / "in.csv"
        with open(src, "w") as fh:
            fh.write("t," + ",".join(f"y{i}" for i in range(1, n_y + 1)) + "\n")
            for tt, yy in synthetic(m, n_y, dt, a.block):
                np.savetxt(fh, np.column_stack([tt, yy]), delimiter=",", fmt="%.12g")
        cmd = [sys.executable, "-m", "kkl_fdi.cli", "detect", str(src), "-o", str(Path(d) / "out.csv"), "--model",
               str(model)]
        t0 = time.perf_counter()
        subprocess.run(cmd, check=True, capture_output=True)
        el = time.perf_counter() - t0
    out.update({"csv_minutes": a.csv_minutes, "csv_samples": m, "csv_s": el, "csv_samples_per_s": m / el})
    print(f"kkl-fdi detect on a {a.csv_minutes:g}-minute CSV ({m} samples), parsing and writing included: "
          f"{el:.1f} s, {m / el:.3g} samples/s", flush=True)
    print(json.dumps(out))


if __name__ == "__main__":
    main()
