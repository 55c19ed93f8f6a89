"""Offline detection speed through the front door, measured in this one run (issue 24, item 8): samples per
second of ``hybrid-glr`` (:class:`kkl_fdi.hybrid.HybridDetector`) against ``cusum-r``
(:class:`kkl_fdi.fdi.Detector`) on the same fault-free record of ``--t-end`` s, on one CPU thread, and their
ratio. The goal of the issue is ≥ 10⁵ samples/s for the default method (``cusum-r``: about 2·10⁵).

The hybrid's speed does not depend on its thresholds; when the model folder has no
``thresholds_hybrid.json`` the script uses h_i = 10 and ``--x0-sd`` so that it runs on any saved observer.
Each method is timed ``--repeat`` times and the best run is kept.

    python perf/hybrid_detect.py [--model DIR] [--t-end 30] [--repeat 3] [--threads 1]
"""
import argparse
import time

import torch


def main():
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--model", default=None, help="observer folder (default: the book's default observer)")
    ap.add_argument("--t-end", type=float, default=30.0)
    ap.add_argument("--repeat", type=int, default=3)
    ap.add_argument("--threads", type=int, default=1)
    ap.add_argument("--x0-sd", type=float, default=0.5, help="the anchor's sd when the folder has no hybrid file")
    a = ap.parse_args()
    torch.set_num_threads(a.threads)
    from pathlib import Path

    from kkl_fdi.benchmark import HYBRID
    from kkl_fdi.fdi import Detector
    from kkl_fdi.hybrid import HybridDetector
    from kkl_fdi.layout import default_observer_dir
    from kkl_fdi.observer import KKLObserver
    from kkl_fdi.scenario import simulate_case
    from kkl_fdi.thresholds import Calibration, hybrid_calibration, thresholds_path
    model = Path(a.model) if a.model else default_observer_dir()
    obs = KKLObserver.load(model)
    s = obs.system
    rec = simulate_case(s, [], sigma=0.02, seed=7, t_end=a.t_end, dt=float(obs.meta["dt"]))
    t, y = rec["t"], rec["y"]
    if thresholds_path(model, "hybrid").exists():
        hyb = HybridDetector(obs, hybrid_calibration(model, obs.variant))
    else:
        hyb = HybridDetector(obs, Calibration("hybrid-glr", {"h": [10.0] * s.n_y, "x0_sd": [a.x0_sd] * s.n_x,
                                                             "settings": dict(HYBRID), "sigma": 0.02}, HYBRID["start"],
                                              "perf: h = 10"))
    try:
        cus = Detector.from_saved(model, method="cusum-r", obs=obs)
    except ValueError as e:
        cus = None
        print(f"cusum-r: not measured ({e})")

    def best(fn):
        times = []
        for _ in range(a.repeat):
            t0 = time.perf_counter()
            fn()
            times.append(time.perf_counter() - t0)
        return min(times)
    th = best(lambda: hyb.run(t, y))
    print(f"{model}: one record of {t.size} samples ({a.t_end:g} s), {a.threads} thread(s)")
    print(f"hybrid-glr  {t.size / th:12.0f} samples/s")
    if cus is not None:
        tc = best(lambda: cus.run(t, y))
        print(f"cusum-r     {t.size / tc:12.0f} samples/s")
        print(f"ratio hybrid-glr / cusum-r: {tc / th:.4f}; goal for the default method: >= 1e5 samples/s")


if __name__ == "__main__":
    main()
