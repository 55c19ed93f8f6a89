"""The hybrid bank's speed (kkl_fdi.hybrid, method "hybrid-glr"), each figure measured in this one run:

* samples per second of :func:`kkl_fdi.hybrid.hybrid_bank` on a batch of Kuramoto records, with the
  UKF prediction (the default) and the EKF one, and of the true-model ceiling
  :func:`kkl_fdi.ukf.bias_bank` on the same records: the ratios are what to read;
* how they behave on the same records: the fault-free GLR maxima, and the delay of a fault on one
  sensor (default a drift of 0.05 rad/s) at a fixed threshold, with the sensor each isolates.

The KKL estimate is the true state plus noise of ``--kkl-sd`` from the anchor on (what the observer
gives, to its measured error); the ceiling starts from the true initial state, as in the benchmark.

    python perf/hybrid.py [--records 8] [--t-end 10] [--kind drift] [--magnitude 0.05] [--threads 1]
                          [--device cpu] [--system kuramoto]
"""
import argparse
import time

import numpy as np
import torch

from kkl_fdi.hybrid import METHOD, hybrid_bank
from kkl_fdi.scenario import simulate_case
from kkl_fdi.systems import kuramoto, rossler
from kkl_fdi.ukf import bias_bank


def records(system, n: int, t_end: float, kind: str, onset: float, magnitude: float):
    """n fault-free and n faulty records (a fault on sensor 1 + b mod n_y), stacked."""
    faults = [[]] * n + [[{"kind": kind, "sensor": 1 + b % system.n_y, "onset": onset,
                           "magnitude": magnitude}] for b in range(n)]
    recs = [simulate_case(system, f, sigma=0.02, seed=100 + i, t_end=t_end) for i, f in enumerate(faults)]
    sensors = np.array([f[0]["sensor"] if f else 0 for f in faults])
    return (recs[0]["t"], np.stack([r["y"] for r in recs]), np.stack([r["x"] for r in recs]), sensors)


def behaviour(t, glr, sensors, onset, threshold):
    free = glr[sensors == 0].max(axis=(1, 2))
    delays, right = [], 0
    for b in np.nonzero(sensors)[0]:
        over = glr[b].max(-1) > threshold
        k = int(np.argmax(over)) if over.any() else None
        if k is not None and t[k] >= onset:
            delays.append(t[k] - onset)
            right += int(np.argmax(glr[b, k]) + 1 == sensors[b])
    n_f = int((sensors > 0).sum())
    d = f"median delay {np.median(delays):.3f} s" if delays else "never detected"
    return (f"fault-free GLR max {free.min():.1f}–{free.max():.1f}; faulty: {len(delays)}/{n_f} detected at "
            f"g > {threshold:g} ({d}), {right} isolated to the right sensor")


def main():
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--records", type=int, default=8, help="fault-free records (as many faulty ones)")
    ap.add_argument("--t-end", type=float, default=10.0)
    ap.add_argument("--t-anchor", type=float, default=2.0)
    ap.add_argument("--onset", type=float, default=5.0)
    ap.add_argument("--kind", default="drift", help="fault kind (kkl_fdi.faults.KINDS)")
    ap.add_argument("--magnitude", type=float, default=0.05)
    ap.add_argument("--kkl-sd", type=float, default=0.05)
    ap.add_argument("--threshold", type=float, default=15.0)
    ap.add_argument("--threads", type=int, default=1)
    ap.add_argument("--device", default="cpu")
    ap.add_argument("--system", choices=("kuramoto", "rossler"), default="kuramoto")
    a = ap.parse_args()
    torch.set_num_threads(a.threads)
    system = kuramoto() if a.system == "kuramoto" else rossler()
    t, y, x, sensors = records(system, a.records, a.t_end, a.kind, a.onset, a.magnitude)
    x_hat = x + np.random.default_rng(0).normal(0.0, a.kkl_sd, x.shape)
    B = y.shape[0]
    print(f"{system.name}: {B} records of {t.size} samples (anchor at {a.t_anchor} s), device {a.device}, "
          f"{a.threads} thread(s)")
    rows = {}
    for flt in ("ukf", "ekf"):
        t0 = time.perf_counter()
        r = hybrid_bank(system, t, y, x_hat, t_anchor=a.t_anchor, x0_sd=a.kkl_sd, filter=flt, device=a.device)
        dt = time.perf_counter() - t0
        rows[f"{METHOD} ({flt})"] = (B * (t.size - r.anchor) / dt, r.glr, r.n_reanchors.sum())
    t0 = time.perf_counter()
    c = bias_bank(system, t, y, sigma_w=0.02, sigma_v=0.02, start=r.anchor, x0=x[:, 0], x0_sd=0.02,
                  device=a.device)
    dt = time.perf_counter() - t0
    rows["ceiling (bias_bank, true x0)"] = (B * t.size / dt, c["glr"], 0)   # it filters from sample 0
    base = rows["ceiling (bias_bank, true x0)"][0]
    for name, (rate, glr, n_re) in rows.items():
        print(f"{name:32s} {rate:9.0f} samples/s ({rate / base:.2f}× the ceiling), re-anchors {n_re}")
        print(f"{'':32s} {behaviour(t, glr, sensors, a.onset, a.threshold)}")


if __name__ == "__main__":
    main()
