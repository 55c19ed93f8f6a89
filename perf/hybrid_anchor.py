"""The hybrid bank (kkl_fdi.hybrid, "hybrid-glr") anchored on a real trained KKL observer, every figure
measured in this one run (issue 24, item 1):

1. **the anchor**: the observer's error at the anchor times (``--anchors``, default 2, 5 and 8 s) on
   fault-free calibration records (the benchmark's stream 1), wrapped on the circle where the system
   declares its coordinates periodic: the per-state RMSE (which becomes ``x0_sd``), the second moment
   E[e eᵀ] (tried as ``P0``), and how heavy the tail is (median and 90th percentile of the largest
   unmeasured error, records off by more than 1 rad);
2. **fault-free records** (the benchmark's stream 2, ``--records`` of ``--t-end`` s, σ = 0.02 with
   process noise): for each row, the GLR maxima (median, max), the records whose GLR explodes (> 50;
   the issue's lost filter reached 153 where the locked ones stay below 10), the same maxima of a CUSUM
   begun at 10 s (past the anchor's transient), the re-anchors per record, and the records in which the
   nominal filter is more than 1 rad off the truth on an unmeasured phase at some time from 10 s on (the
   truth scores, it never enters a bank). Rows: the hybrid anchored on the KKL estimate at ``--anchor``
   (5 s) with ``reanchor_k`` in ``--ks``, and without re-anchoring; at ``--k`` (8): anchored at
   ``--row-anchors`` (2 s) with that time's x0_sd, at 5 s with the 2-s x0_sd (which separates the
   anchor time from the width of the anchor's covariance), and at 5 s with P0 instead of x0_sd; the same
   bank started from the prior (the box's centre and the box's uniform variance on the unmeasured
   phases, the readings on the measured ones, as :func:`kkl_fdi.ukf.bias_bank` starts without x0) at
   0 s, with nothing to re-anchor on; and the ceiling, :func:`kkl_fdi.ukf.bias_bank` from each record's
   true initial state (for reference only: no detector can start there);
3. **faulty records**: a 0.5-rad sigmoid, a 0.05 rad/s drift and a 0.5-rad bias on each sensor,
   ``--faulty-seeds`` records each, onsets uniform in 10–15 s: detection within ``--window`` s of the
   onset at the row's own threshold, **the largest fault-free GLR maximum of that row** (so 0 of the
   row's fault-free records alarm), the delay, and the isolation (the argmax hypothesis at detection;
   the count of records in which a healthy sensor is isolated), against the ceiling's delay on the same
   records at its own threshold.

Every row's CUSUM is run over the same decision window, from ``--decide`` s (default 5 s) to the end,
from the bank's log-likelihood ratios (a row whose bank starts earlier has had that time to converge;
restarts reset it, as in the bank). All rows see the same records; each bank is one batched call.

    python perf/hybrid_anchor.py [--model DIR] [--records 30] [--seed 0] [--faulty-seeds 2]
                                 [--ks 4 8 12] [--anchors 2 5 8] [--row-anchors 2] [--t-end 30]
"""
import argparse
import json
import time

import numpy as np
import pandas as pd
import torch

EXPLODE = 50.0       # a fault-free GLR maximum beyond this: the filter lost lock (locked ones stay < 10)
OFF_LOCK = 1.0       # rad: the nominal filter this far off the truth on an unmeasured phase
FAULTS = (("sigmoid", 0.5), ("drift", 0.05), ("bias", 0.5))
NO_REANCHOR = 1e6    # reanchor_k that never fires
LATE = 10.0          # s: the fault-free statistics again from here on (the first onset), past the anchor's transient


def anchor_error(obs, spec, n, anchors, dt):
    """The KKL's wrapped error at each anchor time on n fault-free calibration records (stream 1)."""
    from kkl_fdi.benchmark.grid import calibration_rows, simulate_records
    from kkl_fdi.hybrid import periodic_coordinates
    from kkl_fdi.utils import wrap
    s = obs.system
    sp = type(spec)(**{**spec.to_dict(), "t_end": max(anchors) + 1.0, "n_calib": n})
    t, y, x = simulate_records(s, sp, calibration_rows(sp), dt, stream=1, n_total=n)
    x_hat = obs.estimate(t, y).x_hat
    per = periodic_coordinates(s)
    un = [j for j in range(s.n_x) if j not in s.measured]
    out = {}
    for ta in anchors:
        k = int(np.argmax(t >= ta - 1e-9))
        e = x_hat[:, k] - x[:, k]
        e[:, per] = wrap(e[:, per])
        worst = np.abs(e[:, un]).max(-1)
        P0 = e.T @ e / n
        P0 = 0.5 * (P0 + P0.T) + 1e-8 * np.eye(s.n_x)
        out[ta] = {"rmse": np.sqrt((e ** 2).mean(0)), "P0": P0, "median_worst": float(np.median(worst)),
                   "p90_worst": float(np.quantile(worst, 0.9)), "n_over_1rad": int((worst > 1.0).sum()),
                   "n": int(n)}
    return out


def eval_records(system, spec, n_free, faulty_seeds, dt, seed):
    """Fault-free and faulty evaluation records (stream 2): t, y, x and their rows."""
    from kkl_fdi.benchmark.grid import simulate_records
    rng = np.random.default_rng(seed + 24)
    rows = [{"kind": "none", "sensor": 0, "magnitude": 0.0, "rep": j, "onset": np.nan} for j in range(n_free)]
    for kind, mag in FAULTS:
        for s in range(1, system.n_y + 1):
            for j in range(faulty_seeds):
                rows.append({"kind": kind, "sensor": s, "magnitude": mag, "rep": j,
                             "onset": float(rng.uniform(10.0, 15.0))})
    df = pd.DataFrame(rows)
    df["run"] = np.arange(len(df))
    t, y, x = simulate_records(system, spec, df, dt, stream=2, n_total=len(df))
    return t, y, x, df


def cusum(llr, cause, k0):
    """g_k = max(0, g_{k−1} + λ_k) from sample k0 on, reset to 0 where the bank restarted."""
    g = np.zeros_like(llr)
    gk = np.zeros(llr.shape[::2])
    reset = cause > 0
    for k in range(k0, llr.shape[1]):
        gk = np.maximum(0.0, gk + llr[:, k])
        gk[reset[:, k]] = 0.0
        g[:, k] = gk
    return g


def off_lock(system, x_nom, x, t, t_from):
    """Records whose nominal filter is > OFF_LOCK rad off the truth on an unmeasured coordinate at some
    sample from t_from on (the truth scores here; it never enters a bank)."""
    from kkl_fdi.hybrid import periodic_coordinates
    from kkl_fdi.utils import wrap
    un = [j for j in range(system.n_x) if j not in system.measured]
    per = periodic_coordinates(system)[un]
    k = t >= t_from - 1e-9
    e = x_nom[:, k][..., un] - x[:, k][..., un]
    e[..., per] = wrap(e[..., per])
    return np.abs(e).max(axis=(1, 2)) > OFF_LOCK


def score(name, g, t, df, window, n_re=None, n_re_after=None, lost=None, secs=0.0, g_late=None):
    """Fault-free GLR maxima, the row's threshold (its largest fault-free maximum) and, on the faulty
    records, detection within the window, delay and isolation at that threshold."""
    free = (df["kind"] == "none").to_numpy()
    gmax = g.max(axis=(1, 2))
    h = float(gmax[free].max())
    top = g.max(-1)
    det = []
    for b in np.nonzero(~free)[0]:
        on, end = df["onset"].iat[b], df["onset"].iat[b] + window
        pre = bool((top[b][t < on] > h).any())
        k = np.nonzero((top[b] > h) & (t >= on) & (t <= end))[0]
        hit = k.size > 0
        det.append({"run": b, "kind": df["kind"].iat[b], "sensor": int(df["sensor"].iat[b]), "early": pre,
                    "detected": hit, "delay": float(t[k[0]] - on) if hit else np.nan,
                    "isolated": int(np.argmax(g[b, k[0]]) + 1) if hit else 0,
                    "reanchors_after": int(n_re_after[b]) if n_re_after is not None else 0})
    det = pd.DataFrame(det)
    row = {"row": name, "seconds": round(secs, 1), "ff_glr_median": float(np.median(gmax[free])),
           "ff_glr_max": h, "ff_glr_top3": sorted(gmax[free].round(1).tolist())[-3:],
           "ff_explode": int((gmax[free] > EXPLODE).sum()), "threshold": h}
    if g_late is not None:
        late = g_late[free].max(axis=(1, 2))
        row.update(ff_glr_late_median=float(np.median(late)), ff_glr_late_max=float(late.max()))
    if n_re is not None:
        row.update(ff_reanchors_mean=float(n_re[free].mean()), ff_reanchors_max=int(n_re[free].max()),
                   ff_records_reanchored=int((n_re[free] > 0).sum()))
    if lost is not None:
        row.update(ff_off_lock=int(lost[free].sum()), faulty_off_lock=int(lost[~free].sum()))
    for kind, _ in FAULTS:
        d = det[det["kind"] == kind]
        ok = d[d["detected"]]
        row[kind] = {"n": int(len(d)), "detected": int(len(ok)), "early": int(d["early"].sum()),
                     "median_delay": float(ok["delay"].median()) if len(ok) else None,
                     "healthy_isolated": int((ok["isolated"] != ok["sensor"]).sum()),
                     "reanchors_after_onset": int(d["reanchors_after"].sum())}
    return row, det


def main():
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--model", default=None, help="observer folder (default: the book's default observer)")
    ap.add_argument("--records", type=int, default=30, help="fault-free evaluation records")
    ap.add_argument("--faulty-seeds", type=int, default=2, help="records per fault kind and sensor")
    ap.add_argument("--calib", type=int, default=60, help="calibration records for the KKL's anchor error")
    ap.add_argument("--seed", type=int, default=0, help="the benchmark's seed (records and onsets)")
    ap.add_argument("--t-end", type=float, default=30.0)
    ap.add_argument("--anchors", type=float, nargs="+", default=[2.0, 5.0, 8.0], help="anchor times (s)")
    ap.add_argument("--row-anchors", type=float, nargs="+", default=[2.0],
                    help="anchor times of the extra bank rows (at --k, with their own x0_sd)")
    ap.add_argument("--anchor", type=float, default=5.0, help="the main rows' anchor time (s)")
    ap.add_argument("--decide", type=float, default=5.0, help="every row's CUSUM starts here (s)")
    ap.add_argument("--ks", type=float, nargs="+", default=[4.0, 8.0, 12.0], help="reanchor_k tried")
    ap.add_argument("--k", type=float, default=8.0, help="reanchor_k of the 2-s and P0 rows")
    ap.add_argument("--window", type=float, default=10.0, help="detection window after the onset (s)")
    ap.add_argument("--threads", type=int, default=1)
    a = ap.parse_args()
    torch.set_num_threads(a.threads)
    from pathlib import Path

    from kkl_fdi.benchmark.grid import BenchmarkSpec
    from kkl_fdi.benchmark.rules import CEILING
    from kkl_fdi.hybrid import hybrid_bank
    from kkl_fdi.layout import default_observer_dir
    from kkl_fdi.observer import KKLObserver
    from kkl_fdi.ukf import bias_bank

    t_run, cpu_run = time.perf_counter(), time.process_time()
    model = Path(a.model) if a.model else default_observer_dir()
    obs = KKLObserver.load(model)
    s, dt = obs.system, float(obs.meta["dt"])
    anchors = sorted(set(a.anchors) | {a.anchor} | set(a.row_anchors))
    spec = BenchmarkSpec(sigma=0.02, t_end=a.t_end, seed=a.seed, onset_range=(10.0, 15.0))
    err = anchor_error(obs, spec, a.calib, anchors, dt)
    un = [j for j in range(s.n_x) if j not in s.measured]
    print(f"{model}: {s.name}, dt {dt:.5f} s; KKL error at the anchor on {a.calib} fault-free calibration "
          f"records (stream 1), wrapped:")
    print(f"{'anchor':>7} {'RMSE measured':>14}  RMSE unmeasured (= x0_sd)"
          f"{'':14}median/p90 of worst unmeas.  records > 1 rad")
    for ta, e in err.items():
        r = e["rmse"]
        print(f"{ta:6.1f}s {r[list(s.measured)].max():14.4f}  {np.array2string(r[un], precision=3):40s}"
              f"{e['median_worst']:6.3f} / {e['p90_worst']:.3f}{'':12}{e['n_over_1rad']}/{e['n']}")

    t, y, x, df = eval_records(s, spec, a.records, a.faulty_seeds, dt, a.seed)
    x_hat = obs.estimate(t, y).x_hat
    k0 = int(np.argmax(t >= a.decide - 1e-9))
    k_late = int(np.argmax(t >= LATE - 1e-9))
    onset = df["onset"].to_numpy()
    print(f"\n{len(df)} evaluation records (stream 2, seed {a.seed}) of {a.t_end:g} s: {a.records} fault-free, "
          f"{len(df) - a.records} faulty (onset 10–15 s); every CUSUM from {a.decide:g} s; threshold of "
          f"each row = its largest fault-free GLR maximum")

    rows, dets = [], {}

    def run_hybrid(name, xh, t_anchor, k, **cov):
        t0 = time.perf_counter()
        r = hybrid_bank(s, t, y, xh, t_anchor=t_anchor, reanchor_k=k, **cov)
        secs = time.perf_counter() - t0
        g = cusum(r.llr, r.cause, k0)
        g_late = cusum(r.llr, r.cause, k_late)
        after = np.array([(r.cause[b, t >= onset[b]] > 0).sum() if np.isfinite(onset[b]) else 0
                          for b in range(len(df))])
        row, det = score(name, g, t, df, a.window, r.n_reanchors, after,
                         off_lock(s, r.x_nominal, x, t, LATE), secs, g_late)
        rows.append(row)
        dets[name] = det

    main_sd = err[a.anchor]["rmse"]
    for k in a.ks:
        run_hybrid(f"hybrid {a.anchor:g}s x0_sd k={k:g}", x_hat, a.anchor, k, x0_sd=main_sd)
    run_hybrid(f"hybrid {a.anchor:g}s x0_sd no re-anchor", x_hat, a.anchor, NO_REANCHOR, x0_sd=main_sd)
    for ta in a.row_anchors:
        if ta != a.anchor:
            run_hybrid(f"hybrid {ta:g}s x0_sd k={a.k:g}", x_hat, ta, a.k, x0_sd=err[ta]["rmse"])
    wide = min(anchors)
    if wide != a.anchor:   # the main anchor with the (wider) error of the earliest anchor time
        run_hybrid(f"hybrid {a.anchor:g}s x0_sd({wide:g}s) k={a.k:g}", x_hat, a.anchor, a.k, x0_sd=err[wide]["rmse"])
    run_hybrid(f"hybrid {a.anchor:g}s P0 k={a.k:g}", x_hat, a.anchor, a.k, P0=err[a.anchor]["P0"])
    lo, hi = s.box
    prior = np.full_like(x_hat, 0.5 * (lo + hi))
    prior[..., list(s.measured)] = y
    p_sd = np.full(s.n_x, (hi - lo) / np.sqrt(12.0))
    p_sd[list(s.measured)] = 0.02
    run_hybrid("prior (box) at 0s, bank", prior, 0.0, NO_REANCHOR, x0_sd=p_sd)
    t0 = time.perf_counter()
    c = bias_bank(s, t, y, sigma_w=0.02, sigma_v=0.02, bias_rate=CEILING["bias_rate"], start=k0,
                  x0=x[:, 0], x0_sd=CEILING["x0_sd"])
    secs = time.perf_counter() - t0
    none = np.zeros(c["llr"].shape[:2])
    row, det = score("ceiling (true x0, bias_bank)", cusum(c["llr"], none, k0), t, df, a.window, secs=secs,
                     g_late=cusum(c["llr"], none, k_late))
    rows.append(row)
    dets[row["row"]] = det
    ceil = dets[row["row"]]

    print(f"\nfault-free ({a.records} records): GLR maxima, explosions (> {EXPLODE:g}), re-anchors, off-lock "
          f"(> {OFF_LOCK:g} rad off the truth from 10 s on)")
    print(f"{'row':34s} {'GLR med':>7} {'GLR max':>8} {'top 3':>22} {'expl':>4} {'from 10s med/max':>16} "
          f"{'re-anch/rec':>11} {'rec re-anch':>11} {'off-lock ff/faulty':>18} {'s':>5}")
    for r in rows:
        re = (f"{r['ff_reanchors_mean']:.2f} (≤{r['ff_reanchors_max']})" if "ff_reanchors_mean" in r else "–")
        rr = f"{r['ff_records_reanchored']}/{a.records}" if "ff_records_reanchored" in r else "–"
        ol = f"{r['ff_off_lock']}/{r['faulty_off_lock']}" if "ff_off_lock" in r else "–"
        late = f"{r['ff_glr_late_median']:.1f}/{r['ff_glr_late_max']:.1f}"
        print(f"{r['row']:34s} {r['ff_glr_median']:7.1f} {r['ff_glr_max']:8.1f} {str(r['ff_glr_top3']):>22} "
              f"{r['ff_explode']:4d} {late:>16} {re:>11} {rr:>11} {ol:>18} {r['seconds']:5.0f}")

    print(f"\nfaulty records, at each row's threshold, within {a.window:g} s of the onset: detected/n "
          f"(early alarms), median delay (s) [ceiling's median delay on the records both detect], "
          f"healthy sensor isolated, re-anchors after the onset")
    head = "".join(f" | {f'{k} {m:g}':^40s}" for k, m in FAULTS)
    print(f"{'row':34s} {'h':>6}{head}")
    for r in rows:
        cells = []
        for kind, _ in FAULTS:
            v = r[kind]
            d = dets[r["row"]]
            both = d[(d["kind"] == kind) & d["detected"]].merge(
                ceil[ceil["detected"]][["run", "delay"]], on="run", suffixes=("", "_c"))
            cd = f"[{both['delay_c'].median():.2f}]" if len(both) else "[–]"
            v["ceiling_median_delay_same"] = float(both["delay_c"].median()) if len(both) else None
            md = f"{v['median_delay']:.2f}" if v["median_delay"] is not None else "–"
            cells.append(f"{v['detected']:2d}/{v['n']} ({v['early']}) {md:>5} {cd:>7} iso✗{v['healthy_isolated']} "
                         f"re{v['reanchors_after_onset']}")
        print(f"{r['row']:34s} {r['threshold']:6.1f}" + "".join(f" | {c:^40s}" for c in cells))
    total, cpu = time.perf_counter() - t_run, time.process_time() - cpu_run
    print(f"\ntotal {total:.0f} s wall, {cpu:.0f} s CPU")
    print(json.dumps({"model": str(model), "system": s.name, "seed": a.seed, "records": a.records,
                      "faulty": int(len(df) - a.records), "t_end": a.t_end, "decide": a.decide,
                      "anchor_error": {str(k): {"rmse": v["rmse"].round(4).tolist(),
                                                "median_worst": round(v["median_worst"], 4),
                                                "p90_worst": round(v["p90_worst"], 4),
                                                "n_over_1rad": v["n_over_1rad"], "n": v["n"]}
                                       for k, v in err.items()},
                      "rows": rows, "seconds": round(total, 1), "cpu_seconds": round(cpu, 1)}))


if __name__ == "__main__":
    main()
