"""How often ``kkl-fdi detect`` isolates a healthy sensor too (issue 24's "isolation spreads"), measured in
this one run, for today's rule and for a single-fault alternative computed from the same statistics:

* **today** (:meth:`kkl_fdi.fdi.Detector.decide`): every sensor whose statistic is over its threshold is
  isolated (``cusum-r``: g_i > h_i; ``paper``: r̃_i > r_Δ);
* **leader**: at each sample, only the sensor with the largest statistic/threshold ratio among those over
  their thresholds is isolated (a single-fault hypothesis, with no model of how a fault spreads);
* **leader, then re-based** (``cusum-r`` only): the first leader, and then a sensor j only when a CUSUM of
  r_j against its own level just after that first isolation (what the first fault spreads into it, over
  ``HOLD_S``) crosses h_j: a second fault must add evidence beyond the first's spread;
* **hybrid window** (``cusum-r`` only): the detector's first alarm decides when, and the hybrid's bank on a
  window around it decides which sensor (:func:`kkl_fdi.hybrid.window_isolation`, ``--look``, ``--horizon``,
  ``--skip``, ``--bias-sd``), with the observer folder's saved hybrid calibration: one sensor per record, or
  none when no single bias explains the readings better than no fault.

Records: the benchmark's grid (:mod:`kkl_fdi.benchmark.grid`) at σ = ``--sigma``, ``--seeds`` records per
(kind, sensor, magnitude), the paper's kinds by default, and the paper's five Fig. 2 cases, two of which
fault two sensors (case b: sensors 1 and 5, ten seconds apart), where a single-fault rule can miss the
second. For each rule: the faulty records in which a healthy sensor is isolated, those whose first
isolated sensor is the faulty one, and those whose faulty sensor is never isolated within the window.

    python perf/isolation_spread.py [--model DIR] [--method cusum-r] [--seeds 2] [--sigma 0.02]
                                    [--look 5] [--horizon 2] [--skip 1] [--bias-sd 1]
"""
import argparse
import time

import numpy as np
import pandas as pd

from kkl_fdi.benchmark.grid import PAPER_KINDS, BenchmarkSpec, fault_class, scenarios, simulate_records
from kkl_fdi.faults import FIG2_CASES, make_faults, onsets
from kkl_fdi.fdi import Detector
from kkl_fdi.hybrid import window_isolation
from kkl_fdi.observer import KKLObserver
from kkl_fdi.scenario import simulate_case


def ratios(det, res) -> np.ndarray:
    """(T, n_y) statistic/threshold of the rule that isolates (∞ where a reading is flagged)."""
    if det.cusum is not None:
        q = res.g / det.cusum["h"]
    else:
        q = res.dr / det.r_delta
    flagged = np.zeros(q.shape, bool)
    for m in (res.invalid, res.frozen, res.lost):
        if m is not None:
            flagged |= m
    return np.where(flagged, np.inf, q)


def isolations(t, q, t_from: float, t_until: float, rule: str) -> dict:
    """{sensor (1-based): first isolation time} between t_from and t_until, under ``rule``."""
    keep = (t >= t_from) & (t <= t_until)
    over = q > 1
    if rule == "leader":
        lead = np.argmax(np.where(over, q, -np.inf), axis=1)
        over = over & (np.arange(q.shape[1])[None] == lead[:, None])
    over = over & keep[:, None]
    out = {}
    for i in range(q.shape[1]):
        idx = np.flatnonzero(over[:, i])
        if idx.size:
            out[i + 1] = float(t[idx[0]])
    return out


def rebased(t, r, cusum: dict, first: dict, hold: float, t_until: float, proportional: bool = False) -> dict:
    """The second-fault test of the rule "leader, then re-based": after the first isolation (sensor i at
    t_i, ``first``), each other sensor j gets a CUSUM of its own residual measured against its level over
    [t_i, t_i + hold] (what the first fault spreads into it), with the detector's spread s_j, drift ν_j
    and threshold h_j; j is isolated when that CUSUM crosses h_j. Returns {sensor: time}."""
    if not first:
        return {}
    (i, ti), = first.items()
    base = (t >= ti) & (t < ti + hold)
    out = {}
    m = cusum["mu"]
    xi = r[:, i - 1] - m[i - 1]          # the first fault's excess in its own residual
    for j in range(r.shape[1]):
        if j + 1 == i or not base.any():
            continue
        xj = r[:, j] - m[j]
        if proportional:               # the spread as a share α_j of the first sensor's excess
            a = float(xj[base] @ xi[base] / max(xi[base] @ xi[base], 1e-12))
            e = xj - a * xi
        else:                          # the spread as a level
            e = xj - xj[base].mean()
        g = 0.0
        for k in np.flatnonzero((t >= ti + hold) & (t <= t_until)):
            g = max(0.0, g + e[k] / cusum["sd"][j] - cusum["drift"][j])
            if g > cusum["h"][j]:
                out[j + 1] = float(t[k])
                break
    return out


def score(iso: dict, faulty: set) -> dict:
    first = min(iso, key=iso.get) if iso else None
    return {"healthy_isolated": bool(set(iso) - faulty), "first_is_faulty": first in faulty,
            "faulty_missed": bool(faulty - set(iso)), "isolated": ",".join(map(str, sorted(iso, key=iso.get)))}


RULES = ("today", "leader", "leader, then re-based", "leader, then proportional")
HYBRID_RULE = "hybrid window"
HOLD_S = 1.0     # the re-based rule's window for the spread level (s)


def first_alarm(t, res, t_from: float, t_until: float):
    """The detector's first alarm time in [t_from, t_until], or None."""
    k = np.flatnonzero(res.detected & (t >= t_from) & (t <= t_until))
    return float(t[k[0]]) if k.size else None


def named(iso) -> dict:
    """{sensor: time} of :func:`kkl_fdi.hybrid.window_isolation`'s answer for one record ({} when none)."""
    return {} if iso is None or iso["sensor"] is None else {iso["sensor"]: iso["time"]}


def decide(det, t, res, q, t_from, t_until, rule) -> dict:
    if not rule.startswith("leader, then"):
        return isolations(t, q, t_from, t_until, rule)
    lead = isolations(t, q, t_from, t_until, "leader")
    first = dict([min(lead.items(), key=lambda kv: kv[1])]) if lead else {}
    if det.cusum is None:
        return first
    return {**first, **rebased(t, res.r, det.cusum, first, HOLD_S, t_until, rule.endswith("proportional"))}


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--model", default=None, help="observer folder (default: the shipped one)")
    ap.add_argument("--method", default="cusum-r", choices=["cusum-r", "paper"])
    ap.add_argument("--seeds", type=int, default=2)
    ap.add_argument("--sigma", type=float, default=0.02)
    ap.add_argument("--look", type=float, default=5.0, help="hybrid window: seconds before the alarm")
    ap.add_argument("--horizon", type=float, default=2.0, help="hybrid window: seconds after the alarm")
    ap.add_argument("--skip", type=float, default=1.0, help="hybrid window: seconds after its anchor left out")
    ap.add_argument("--bias-sd", type=float, default=1.0, help="hybrid window: the biases' prior sd")
    a = ap.parse_args()
    if a.model is None:
        from kkl_fdi.cli import shipped_observer
        a.model = shipped_observer()
    obs = KKLObserver.load(a.model)
    det = Detector.from_saved(a.model, method=a.method, obs=obs)
    dt = obs.meta["dt"]
    spec = BenchmarkSpec(kinds=list(PAPER_KINDS), n_seeds=a.seeds, n_fault_free=1, sigma=a.sigma)
    rows = scenarios(spec, obs.system.n_y)
    rows = rows[rows["kind"] != "none"].reset_index(drop=True)
    t0 = time.perf_counter()
    t, y, _ = simulate_records(obs.system, spec, rows, dt, stream=2, n_total=int(rows["run"].max()) + 1)
    sim_s = time.perf_counter() - t0
    out = []
    t0 = time.perf_counter()
    results = []
    for b, row in rows.iterrows():
        res = det.run(t, y[b])
        results.append(res)
        q = ratios(det, res)
        for rule in RULES:
            iso = decide(det, t, res, q, row["onset"], row["onset"] + spec.window, rule)
            out.append({"kind": row["kind"], "class": fault_class(row) or "small bias", "rule": rule,
                        **score(iso, {int(row["sensor"])})})
    det_s = time.perf_counter() - t0
    hy = None
    if a.method == "cusum-r":
        hy = Detector.from_saved(a.model, method="hybrid-glr", obs=obs)
        t0 = time.perf_counter()
        al = [first_alarm(t, res, o, o + spec.window) for res, o in zip(results, rows["onset"])]
        isos = window_isolation(hy, t, y, np.stack([r.x_hat for r in results]), al, a.look, a.horizon, a.skip,
                                a.bias_sd)
        for (_, row), iso in zip(rows.iterrows(), isos):
            out.append({"kind": row["kind"], "class": fault_class(row) or "small bias", "rule": HYBRID_RULE,
                        **score(named(iso), {int(row["sensor"])})})
        print(f"{HYBRID_RULE} ({a.look:g} s before the alarm, {a.horizon:g} s after, bias prior sd {a.bias_sd:g}): "
              f"{time.perf_counter() - t0:.1f} s for {sum(x is not None for x in al)} windows; no sensor named "
              f"after {sum(1 for i in isos if i is not None and i['sensor'] is None)} alarms")
    d = pd.DataFrame(out)
    print(f"model {a.model}, method {a.method}, σ = {a.sigma:g}: {len(rows)} faulty records "
          f"(simulated in {sim_s:.1f} s, decided in {det_s:.1f} s)")
    g = d.groupby(["rule", "class"])[["healthy_isolated", "first_is_faulty", "faulty_missed"]].mean() * 100
    print((g.round(1)).to_string())
    print(d.groupby("rule")[["healthy_isolated", "first_is_faulty", "faulty_missed"]].mean().mul(100).round(1)
          .to_string())
    print("\nthe paper's Fig. 2 cases (isolated sensors in the order of their first isolation):")
    for case, c in FIG2_CASES.items():
        fl = make_faults(c["faults"])
        on = onsets(fl)
        sim = simulate_case(obs.system, fl, sigma=a.sigma, seed=0, t_end=30.0, dt=dt)
        res = det.run(sim["t"], sim["y"])
        q = ratios(det, res)
        line = []
        for rule in RULES:
            iso = decide(det, sim["t"], res, q, min(on.values()), sim["t"][-1], rule)
            s = score(iso, set(on))
            line.append(f"{rule}: {s['isolated'] or 'none'}" + (" (misses a faulty sensor)" if s["faulty_missed"]
                                                                else ""))
        if hy is not None:
            al = [first_alarm(sim["t"], res, min(on.values()), sim["t"][-1])]
            s = score(named(window_isolation(hy, sim["t"], sim["y"], res.x_hat, al, a.look, a.horizon, a.skip,
                                             a.bias_sd)[0]), set(on))
            line.append(f"{HYBRID_RULE}: {s['isolated'] or 'none'}" + (" (misses a faulty sensor)"
                                                                       if s["faulty_missed"] else ""))
        print(f"  case ({case}), faulty {sorted(on)}: " + "; ".join(line))


if __name__ == "__main__":
    main()
