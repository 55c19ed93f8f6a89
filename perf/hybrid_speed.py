"""The hybrid detector's speed on one long record (issue 24, item 8), every figure measured in this one run.

On a fault-free Kuramoto record of ``--minutes`` at the observer's sample spacing, with the shipped observer
(or ``--model``) and its saved hybrid calibration:

* ``cusum-r``, today's default of ``kkl-fdi detect``, on the whole record: the reference rate;
* the KKL estimate alone (the hybrid's front end), on the whole record;
* the bank of :func:`kkl_fdi.hybrid.hybrid_bank` on that estimate:
  - ``ukf`` (the calibrated default) and ``ekf`` in torch, on the first ``--torch-seconds`` of the record
    (their cost per sample is torch's dispatch of some hundred small operations, so it does not depend on
    the length);
  - ``ekf`` compiled (:mod:`kkl_fdi._bank_numba`), on the whole record, after one call that compiles it;
* the largest g/h of each bank on the span they share, with the settings and thresholds of the saved
  calibration (those were calibrated with the UKF; the EKF's are printed to compare, not to decide).

One thread for torch and numba alike (the online step's budget is one core). Goals (issue 24): the default
method at ≥ 10⁵ samples/s offline on one long record, and its online step ≤ 50 µs per sample; the compiled
bank's µs per sample is its online step's arithmetic (there is no online API for the hybrid yet).

    python perf/hybrid_speed.py [--minutes 5] [--torch-seconds 20] [--model DIR]
"""
import argparse
import json
import time
from pathlib import Path

import numpy as np
import torch


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--minutes", type=float, default=5.0)
    ap.add_argument("--torch-seconds", type=float, default=20.0)
    ap.add_argument("--model", default=None, help="observer folder (default: the shipped observer)")
    ap.add_argument("--seed", type=int, default=11)
    a = ap.parse_args()
    torch.set_num_threads(1)
    from kkl_fdi.cli import shipped_observer
    from kkl_fdi.fdi import Detector
    from kkl_fdi.hybrid import bank_kwargs, hybrid_bank
    from kkl_fdi.observer import screen
    from kkl_fdi.scenario import simulate_case
    model = Path(a.model) if a.model else shipped_observer()
    det = Detector.from_saved(model)
    hy = Detector.from_saved(model, method="hybrid-glr")
    obs, st = hy.obs, hy.settings
    rec = simulate_case(obs.system, [], sigma=hy.sigma, seed=a.seed, t_end=60.0 * a.minutes)
    t, y = rec["t"], rec["y"]
    n = t.size
    out = {"model": str(model), "samples": n, "dt": float(np.median(np.diff(t)))}

    def timed(fn):
        t0 = time.perf_counter()
        r = fn()
        return r, time.perf_counter() - t0

    list(det.run_chunks([(t[:2000], y[:2000])]))                          # warm up
    _, el = timed(lambda: list(det.run_chunks([(t, y)])))
    out["cusum-r"] = n / el
    est, el = timed(lambda: obs.estimate(t, screen(y)[0]).x_hat)
    out["kkl estimate"] = n / el
    kw = dict(t_anchor=st["t_anchor"], x0_sd=hy.x0_sd, sigma_w=hy.sigma, sigma_v=hy.sigma, **bank_kwargs(st))
    m = int(np.searchsorted(t, st["start"] + a.torch_seconds))
    k_a = int(np.searchsorted(t, st["t_anchor"] - 1e-9))
    g = {}
    for name, flt, eng, upto in (("ukf (torch)", "ukf", "torch", m), ("ekf (torch)", "ekf", "torch", m),
                                 ("ekf (numba)", "ekf", "numba", n)):
        if eng == "numba":
            hybrid_bank(obs.system, t[:m], y[:m], est[:m], filter=flt, engine=eng, **kw)     # compiles (or loads)
        r, el = timed(lambda f=flt, e=eng, u=upto: hybrid_bank(obs.system, t[:u], y[:u], est[:u], filter=f, engine=e,
                                                             **kw))
        out[f"bank {name}"] = (upto - k_a) / el
        g[name] = r.glr[:m] / hy.h
    print(f"{model}: one fault-free record of {a.minutes:g} min ({n} samples), one thread")
    base = out["cusum-r"]
    for key in ("cusum-r", "kkl estimate", "bank ukf (torch)", "bank ekf (torch)", "bank ekf (numba)"):
        print(f"  {key:18s} {out[key]:10.3g} samples/s  {out[key] / base:8.4f}× cusum-r  "
              f"{1e6 / out[key]:8.1f} µs/sample")
    both = 1.0 / (1.0 / out["kkl estimate"] + 1.0 / out["bank ekf (numba)"])
    out["hybrid ekf (numba), estimate + bank"] = both
    print(f"  hybrid end to end with the compiled bank: {both:.3g} samples/s ({both / base:.4f}× cusum-r; goal "
          f"≥ 1e5); the bank's step {1e6 / out['bank ekf (numba)']:.1f} µs (goal ≤ 50 µs)")
    for name, r in g.items():
        print(f"  largest g/h on the first {a.torch_seconds:g} s after the start, {name}: {r.max():.3f}")
    d = np.abs(g["ekf (numba)"] - g["ekf (torch)"]).max()
    print(f"  compiled against torch EKF: largest |Δ(g/h)| {d:.2e}")
    out["max_abs_diff_g_over_h_numba_torch_ekf"] = float(d)
    print(json.dumps(out))


if __name__ == "__main__":
    main()
