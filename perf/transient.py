"""The transient-matched GLR (kkl_fdi.transient) against the CUSUM on r_i (the benchmark's ``cusum-r``, the
default of ``kkl-fdi detect``), at matched false alarms, on steps of a few σ: every figure measured in this
one run.

Both detectors run on the same records with the shipped observer at σ = 0.02 (process and measurement
noise): ``--calib`` fault-free records calibrate each one (the GLR's residual mean and covariance, the
CUSUM's mean and spread of |r_i| with the benchmark's drift of one spread), and each threshold is the
largest statistic those records reach after ``--start`` s, so each detector alarms on about one
fault-free run in ``--calib`` + 1. Then ``--eval`` independent fault-free records count the false
alarms, and a step of each magnitude on each sensor, at an onset drawn in [8, 12] s, ``--seeds`` records
each, gives the detections (an alarm at or after the onset; one before it is a false alarm), the
isolations (the sensor of the first alarm) and the delays. Also prints each detector's speed on one
record, as a ratio.

    python perf/transient.py [--calib 30] [--eval 30] [--seeds 4] [--magnitudes 0.05 0.1 0.2 0.5]
"""
import argparse
import time

import numpy as np


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--calib", type=int, default=30)
    ap.add_argument("--eval", type=int, default=30)
    ap.add_argument("--seeds", type=int, default=4)
    ap.add_argument("--magnitudes", type=float, nargs="+", default=[0.05, 0.1, 0.2, 0.5])
    ap.add_argument("--t-end", type=float, default=20.0)
    ap.add_argument("--start", type=float, default=3.0, help="seconds of settling before any decision")
    ap.add_argument("--sigma", type=float, default=0.02)
    a = ap.parse_args()

    import torch
    torch.set_num_threads(1)
    from kkl_fdi import KKLObserver
    from kkl_fdi import transient as TR
    from kkl_fdi.benchmark.rules import cusum
    from kkl_fdi.cli import shipped_observer
    from kkl_fdi.scenario import simulate_case

    obs = KKLObserver.load(shipped_observer())
    dt, n_y = obs.meta["dt"], obs.system.n_y

    def record(seed):
        return simulate_case(obs.system, [], sigma=a.sigma, seed=seed, t_end=a.t_end, dt=dt)

    calib = [record(9000 + s) for s in range(a.calib)]
    t = calib[0]["t"]
    j_start = int(np.searchsorted(t, a.start))
    e = [r["y"] - obs.estimate(t, r["y"]).y_hat for r in calib]
    noise = TR.fit_noise([x[j_start:] for x in e])
    absr = np.concatenate([np.abs(x[j_start:]) for x in e])
    mu, sd = absr.mean(0), absr.std(0)

    def stat_cusum(y):
        g = cusum(np.abs(y - obs.estimate(t, y).y_hat), mu, sd, 1.0, j_start)
        return g.max(1), g.argmax(1)

    def stat_glr(y):
        out = TR.glr(obs, t, y, noise, start_s=a.start)
        return out["g"], out["sensor"]

    methods = {"cusum-r": stat_cusum, "transient-glr": stat_glr}
    h = {m: max(f(r["y"])[0].max() for r in calib) for m, f in methods.items()}
    print(f"shipped observer, sigma = {a.sigma}, {a.t_end:g}-s records decided from {a.start:g} s; thresholds "
          f"from {a.calib} fault-free records: " + ", ".join(f"{m} {v:.1f}" for m, v in h.items()))

    free = [record(19000 + s) for s in range(a.eval)]
    fa = {m: sum(f(r["y"])[0].max() > h[m] for r in free) for m, f in methods.items()}
    print(f"false alarms on {a.eval} independent fault-free records: " +
          ", ".join(f"{m} {v}" for m, v in fa.items()))

    rng = np.random.default_rng(7)
    rows = {m: [] for m in methods}
    for b in a.magnitudes:
        for i in range(n_y):
            for s in range(a.seeds):
                rec = record(29000 + 100 * i + s)
                onset = rng.uniform(8.0, 12.0)
                j0 = int(np.searchsorted(t, onset))
                y = rec["y"].copy()
                y[j0:, i] += b
                for m, f in methods.items():
                    g, who = f(y)
                    hit = np.flatnonzero(g > h[m])
                    k = hit[0] if hit.size else None
                    rows[m].append({"b": b, "early": k is not None and k < j0,
                                    "det": k is not None and k >= j0,
                                    "iso": k is not None and k >= j0 and who[k] == i,
                                    "delay": (t[k] - t[j0]) if k is not None and k >= j0 else np.nan})
    n = n_y * a.seeds
    print(f"\nsteps on each sensor, {n} records per magnitude (detected / isolated %, median delay s, alarms "
          "before the onset):")
    print(f"{'magnitude':>10} " + " ".join(f"{m:>34}" for m in methods))
    for b in a.magnitudes:
        cells = []
        for m in methods:
            r = [x for x in rows[m] if x["b"] == b]
            det = 100 * np.mean([x["det"] for x in r])
            iso = 100 * np.mean([x["iso"] for x in r])
            d = [x["delay"] for x in r if x["det"]]
            med = f"{np.median(d):.3f}" if d else "-"
            cells.append(f"{det:5.0f} / {iso:3.0f} %, {med:>6} s, {sum(x['early'] for x in r):2d} early")
        print(f"{b:>10g} " + " ".join(f"{c:>34}" for c in cells))

    y = free[0]["y"]
    speed = {}
    for m, f in methods.items():
        t0 = time.perf_counter()
        f(y)
        speed[m] = y.shape[0] / (time.perf_counter() - t0)
    print(f"\nspeed on one {a.t_end:g}-s record (one thread, the observer's estimate included): " +
          ", ".join(f"{m} {v:.3g} samples/s" for m, v in speed.items()) +
          f"; transient-glr / cusum-r = {speed['transient-glr'] / speed['cusum-r']:.3f}")


if __name__ == "__main__":
    main()
