"""The hybrid's settling gate (kkl_fdi.hybrid, ``settle_p``/``settle_max``), measured in this one run on a
book build's ceiling benchmark: the same records (its spec, streams and seeds), its geometry observer, the
ceiling and the hybrid with the gate off and on, each calibrated on the run's fault-free calibration
records and evaluated on all its evaluation records.

Printed per row: the fault-free evaluation runs with an alarm at each threshold multiplier of the sweep,
the matched operating point (the smallest multiplier with none), and there the cells within 2× and 1.2× of
the ceiling's time to detection, detection / isolation of smooth and abrupt faults, and the bank's restarts.

    python perf/hybrid_settle.py --artifacts _build/artifacts [--settle 0.2,3 0.05,3] [--threads 1]
                                 [--filter ekf]

About 2 minutes per row and 2 for the ceiling on one thread of this 2-core machine.
"""
import argparse
import json
import time
from pathlib import Path

import numpy as np
import pandas as pd
import torch


def main():
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--artifacts", required=True, help="a built book's _build/artifacts folder")
    ap.add_argument("--settle", nargs="+", default=["0.2,3"], help="settle_p,settle_max rows (off is always run)")
    ap.add_argument("--threads", type=int, default=1)
    ap.add_argument("--filter", default=None, choices=("ukf", "ekf"),
                    help="the bank's prediction in every hybrid row (default: the benchmark's, rules.HYBRID)")
    a = ap.parse_args()
    torch.set_num_threads(a.threads)
    from kkl_fdi import benchmark as bm
    from kkl_fdi.benchmark import rules
    from kkl_fdi.benchmark.grid import spec_from_dict
    from kkl_fdi.benchmark.runs import run_benchmark
    from kkl_fdi.observer import KKLObserver
    root = Path(a.artifacts)
    saved = json.loads((root / "benchmark" / "ceiling.json").read_text())
    obs = KKLObserver.load(root / "observers" / "geometry")
    base = dict(rules.HYBRID)
    if a.filter:
        base["filter"] = a.filter
    rows = [("off", {"settle_p": None})] + [
        (f"settle_p {p}, settle_max {m} s", {"settle_p": float(p), "settle_max": float(m)})
        for p, m in (r.split(",") for r in a.settle)]
    decs, t0 = [], time.perf_counter()
    spec = spec_from_dict(saved["spec"])
    spec.methods = ["ceiling"]
    decs.append(run_benchmark(obs.system, {"geometry": obs}, spec, saved["dt"], progress=False)["decisions"])
    print(f"ceiling: {time.perf_counter() - t0:.0f} s")
    try:                # the benchmark reads its settings from rules.HYBRID: set each row's, then restore them
        for name, over in rows:
            rules.HYBRID.clear()
            rules.HYBRID.update({k: v for k, v in {**base, **over}.items() if v is not None})
            spec = spec_from_dict(saved["spec"])
            spec.methods = ["hybrid-glr"]
            t0 = time.perf_counter()
            d = run_benchmark(obs.system, {"geometry": obs}, spec, saved["dt"], progress=False)["decisions"]
            d = d.assign(method=d["method"].replace({"hybrid-glr": f"hybrid-glr ({name})"}))
            print(f"{name}: {time.perf_counter() - t0:.0f} s")
            decs.append(d)
    finally:
        rules.HYBRID.clear()
        rules.HYBRID.update(base)
    dec = pd.concat(decs, ignore_index=True)
    ff = dec[dec["kind"] == "none"]
    print("\nfault-free evaluation runs with an alarm, per threshold multiplier:")
    print(ff.groupby(["method", "multiplier"])["fa"].sum().unstack().to_string())
    for m in [m for m in dec["method"].unique() if m != "ceiling"]:
        # hybrid_summary names its methods; give it each row under the name it expects
        one = dec[dec["method"].isin(["ceiling", m])].replace({"method": {m: "hybrid-glr"}})
        h1 = bm.matched_delays(one, ["ceiling", "hybrid-glr"], resolution=saved["dt"])
        s = bm.hybrid_summary(h1, one).get("hybrid-glr", {})
        if "hybrid-glr" in set(h1.attrs.get("unmatched", ())):
            print(f"\n{m}: no multiplier of the sweep keeps every fault-free run free of alarms")
            continue
        sm, ab = s.get("smooth", (np.nan,) * 3), s.get("abrupt", (np.nan,) * 3)
        print(f"\n{m}: operating point ×{s.get('multiplier')}; within 2× of the ceiling {s.get('within2')}, "
              f"within 1.2× {s.get('within12')}; smooth {100 * sm[0]:.0f} / {100 * sm[1]:.0f} %, abrupt "
              f"{100 * ab[0]:.0f} / {100 * ab[1]:.0f} %; healthy sensor isolated {s.get('healthy')}; restarted "
              f"{s.get('restarted')} (fault-free {s.get('ff_restarted')}), fault-free off lock {s.get('ff_off_lock')}")


if __name__ == "__main__":
    main()
