"""How good can an estimate be (issue 28), a first measurement: the learned observers against the true-model
particle filter (:mod:`kkl_fdi.pf`) on the book's noisy test records, every figure measured in this one run.
The book's page (notebook 12, :mod:`kkl_fdi.estimation`) runs the filter from the truth and the hybrid; this
script adds the filter from the prior, which the build leaves out
because it does not converge with the particles a build can afford.

For ``--records`` of the build's noisy test records (σ as the dataset records it), from the dataset's
burn-in on, the wrapped error of the unmeasured phases of:

* the paper's observer and the geometry observer (``KKLObserver.estimate``, the book's own);
* the particle filter started from each record's true initial state, with ``--particles`` N and with 2N
  particles (the true model and noise levels): the best estimate given the start, the estimation
  counterpart of the FDI ceiling, and the doubling check of its convergence (goal: the RMSE changes by
  less than 5 %);
* the same filter started from the prior (the box), with N particles: the global reference the issue
  asks for, if N particles are enough to find the unmeasured phases.

Each gets the median, the RMSE with a 95 % bootstrap interval over records, the 95th percentile, the share
of samples more than 1 rad off, and its seconds per sample and record; then the RMSE ratios, observer over
reference, with their intervals (the same records resampled together). Needs a built book (``make book``).

    python perf/estimation_reference.py [--records 6] [--particles 10000] [--seed 0]
"""
import argparse
import json

import numpy as np

from kkl_fdi import layout as L
from kkl_fdi.book.pipeline import load_dataset
from kkl_fdi.estimation import error_summary as summary
from kkl_fdi.estimation import ratio_ci, wrapped_errors
from kkl_fdi.observer import KKLObserver
from kkl_fdi.pf import particle_filter


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--records", type=int, default=6)
    ap.add_argument("--particles", type=int, default=10000)
    ap.add_argument("--seed", type=int, default=0)
    a = ap.parse_args()
    if a.records <= 0:
        ap.error(f"--records: must be > 0, got {a.records}")
    ds = load_dataset("test_noisy")
    k = min(a.records, ds.y.shape[0])
    t, y, x = ds.t, ds.y[:k], ds.x[:k]
    cfg = ds.config
    sigma_w, sigma_v = float(cfg["sigma_w"]), float(cfg["sigma_v"])
    m = t >= cfg["burn_in"] - 1e-12
    rng = np.random.default_rng(a.seed)
    out = {"records": k, "samples": int(t.size), "burn_in_s": cfg["burn_in"], "sigma_w": sigma_w, "sigma_v": sigma_v}
    est, err = {}, {}
    import time

    import scipy.signal  # noqa: F401  (the z-filter's import, 1.5 s here, before the clocks start)
    for variant in ("paper", "geometry"):
        d = L.observer_dir(variant)
        if not (d / "weights.pt").exists():
            print(f"{variant}: no observer at {d}, left out", flush=True)
            continue
        obs = KKLObserver.load(d)
        t0 = time.perf_counter()
        est[variant] = obs.estimate(t, y).x_hat
        out[f"{variant}_s_per_sample"] = (time.perf_counter() - t0) / (k * t.size)
        system = obs.system
    for n, start in ((a.particles, "truth"), (2 * a.particles, "truth"), (a.particles, "prior")):
        res = particle_filter(system, t, y, sigma_w, sigma_v, n_particles=n, seed=a.seed,
                              x0=x[:, 0] if start == "truth" else None)
        name = f"pf_{start}_{n}"
        est[name] = res.x_hat
        out[f"{name}_s_per_sample"] = res.seconds_per_sample
        out[f"{name}_collapses"] = res.collapses.tolist()
        out[f"{name}_ess_min"] = res.ess_min.tolist()
        print(f"particle filter from the {start}, {n} particles: {res.seconds_per_sample * 1e3:.1f} ms per sample "
              f"and record, collapses (ESS < 10) per record {res.collapses.tolist()}", flush=True)
    for name, xh in est.items():
        err[name] = wrapped_errors(system, xh, x, m)
        out[name] = summary(err[name], rng)
    ref = f"pf_truth_{2 * a.particles}"
    out["doubling_rmse_change"] = out[ref]["rmse"] / out[f"pf_truth_{a.particles}"]["rmse"] - 1
    for name in est:
        if name != ref:
            out[f"{name}_over_ref"] = {"rmse": out[name]["rmse"] / out[ref]["rmse"],
                                       "ci": ratio_ci(err[name], err[ref], rng)}
    print(f"\n{k} noisy test records, σ_w = {sigma_w:g}, σ_v = {sigma_v:g}, from {cfg['burn_in']:g} s on; "
          f"unmeasured phases, wrapped error (rad)")
    print(f"ref: {ref}")
    print(f"{'estimator':<20}{'median':>8}{'RMSE':>8}{'95 % CI':>18}{'p95':>8}{'> 1 rad':>9}{'RMSE / ref':>12}")
    for name in est:
        s = out[name]
        r = out.get(f"{name}_over_ref", {}).get("rmse", 1.0)
        ci = f"[{s['rmse_ci'][0]:.3f}, {s['rmse_ci'][1]:.3f}]"
        print(f"{name:<20}{s['median']:>8.3f}{s['rmse']:>8.3f}{ci:>18}"
              f"{s['p95']:>8.3f}{100 * s['over_1rad']:>8.2f}%{r:>12.2f}")
    change = 100 * out["doubling_rmse_change"]
    print(f"doubling the particles of the filter from the truth changed its RMSE by {change:+.1f} % (goal: under 5 %)")
    print(json.dumps(out))


if __name__ == "__main__":
    main()
