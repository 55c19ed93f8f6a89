"""How the hybrid's settings (kkl_fdi.benchmark.HYBRID: reanchor_k, q_inflation) were chosen, every figure
measured in this one run on a trained observer at σ = 0.02:

* 60 fault-free records of the benchmark's calibration stream (stream 1): the bank's thresholds h_i, the
  largest g^i from the CUSUM's start on; the largest of them (``h_max``) shows the GLR's tail;
* 30 fault-free and 50 faulty records of its evaluation stream (stream 2; a sigmoid of 0.5, a drift of
  0.05 rad/s, biases of 0.5 and 0.1 and a sinusoid of 0.5 on each sensor, two records each, onsets
  uniform in 5–10 s): the share of fault-free records with an alarm (``fa_eval``), and per fault the
  records detected within 10 s, the median delay and the records whose first alarm isolates the faulty
  sensor, at those thresholds;
* the same for the ceiling (:func:`kkl_fdi.ukf.bias_bank` from each record's true initial state).

Rows: each ``--rows k,q`` (reanchor_k, q_inflation), anchored at 2 s with the KKL's 2-s error as x0_sd,
the CUSUM from 5 s. The benchmark's ceiling run uses the same streams, so the settings chosen here are not
wholly out of sample there (the module docstring of kkl_fdi.benchmark.rules says so).

    python perf/hybrid_settings.py [--model DIR] [--rows 8,1 3,1 3,3 3,10] [--threads 1]
"""
import argparse
import time

import numpy as np
import pandas as pd
import torch

KINDS = (("sigmoid", 0.5), ("drift", 0.05), ("bias", 0.5), ("bias", 0.1), ("sinusoid", 0.5))


def main():
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--model", default=None, help="observer folder (default: the book's default observer)")
    ap.add_argument("--rows", nargs="+", default=["8,1", "3,1", "3,3", "3,10"], help="reanchor_k,q_inflation")
    ap.add_argument("--threads", type=int, default=1)
    a = ap.parse_args()
    torch.set_num_threads(a.threads)
    from pathlib import Path

    from kkl_fdi import benchmark as bm
    from kkl_fdi.benchmark.grid import calibration_rows, simulate_records
    from kkl_fdi.hybrid import anchor_sd, hybrid_bank
    from kkl_fdi.layout import default_observer_dir
    from kkl_fdi.observer import KKLObserver
    from kkl_fdi.ukf import bias_bank
    model = Path(a.model) if a.model else default_observer_dir()
    obs = KKLObserver.load(model)
    s, dt = obs.system, float(obs.meta["dt"])
    spec = bm.BenchmarkSpec(sigma=0.02, t_end=20.0, n_calib=60)
    tc, yc, xc = simulate_records(s, spec, calibration_rows(spec), dt, stream=1, n_total=60)
    xhc = obs.estimate(tc, yc).x_hat
    sd = anchor_sd(s, tc, xhc, xc, 2.0)
    rng = np.random.default_rng(7)
    rows = [{"kind": "none", "sensor": 0, "magnitude": 0.0, "rep": j, "onset": np.nan} for j in range(30)]
    for kind, mag in KINDS:
        for sn in range(1, s.n_y + 1):
            for j in range(2):
                rows.append({"kind": kind, "sensor": sn, "magnitude": mag, "rep": j,
                             "onset": float(rng.uniform(5, 10))})
    df = pd.DataFrame(rows)
    df["run"] = np.arange(len(df))
    t, y, x = simulate_records(s, spec, df, dt, stream=2, n_total=len(df))
    xh = obs.estimate(t, y).x_hat
    ff = df["kind"].eq("none").to_numpy()

    def score(name, gc, g, secs):
        h = gc[:, tc >= 5.0 - 1e-9].max(axis=(0, 1))
        n = (g / h).max(-1)
        out = {"row": name, "seconds": round(secs, 1), "h_max": float(h.max()),
               "fa_eval": float((n[ff][:, t >= 5.0 - 1e-9] > 1).any(-1).mean())}
        for (kind, mag), grp in df[~ff].groupby(["kind", "magnitude"], sort=False):
            dl, iso = [], 0
            for b in grp.index:
                on = df["onset"].iat[b]
                k = np.flatnonzero((n[b] > 1) & (t >= on) & (t <= on + 10))
                if k.size:
                    dl.append(t[k[0]] - on)
                    iso += int(np.argmax(g[b, k[0]] / h) + 1 == df["sensor"].iat[b])
            out[f"{kind} {mag:g}"] = f"{len(dl)}/{len(grp)} {np.median(dl) if dl else np.nan:.2f} s iso {iso}"
        return out
    res = []
    for r in a.rows:
        k, q = (float(v) for v in r.split(","))
        t0 = time.perf_counter()
        kw = dict(t_anchor=2.0, x0_sd=sd, start=5.0, reanchor_k=k, bias_rate=0.05, q_inflation=q)
        res.append(score(f"hybrid k={k:g} q={q:g}", hybrid_bank(s, tc, yc, xhc, **kw).glr,
                         hybrid_bank(s, t, y, xh, **kw).glr, time.perf_counter() - t0))
    t0 = time.perf_counter()
    gc = bias_bank(s, tc, yc, start=int(tc.searchsorted(5.0)), x0=xc[:, 0], x0_sd=0.02)["glr"]
    g = bias_bank(s, t, y, start=int(t.searchsorted(5.0)), x0=x[:, 0], x0_sd=0.02)["glr"]
    res.append(score("ceiling (true x0)", gc, g, time.perf_counter() - t0))
    pd.set_option("display.width", 250)
    print(f"{model}: x0_sd at 2 s {np.round(sd, 3).tolist()}")
    print(pd.DataFrame(res).to_string(index=False))


if __name__ == "__main__":
    main()
