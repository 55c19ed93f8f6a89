"""The claims ledger of Sec. IV-C and the abstract: each claim, what was measured, and a verdict.

Verdict rules (all computed, none typed): a case claim is *reproduced* when the faulty sensor's own
residual crosses its threshold, is isolated, and no healthy sensor is isolated (with "at onset" meaning
within 0.1 s, the default of :func:`kkl_fdi.fdi.score_case`); r_Δ is reproduced within ±20 % of 4.74;
robustness needs ≤ 1 % of fault-free
noisy runs with a false alarm at the paper's τ_i and r_Δ; stable estimation needs a median wrapped error
below 0.1 rad and a 95th percentile below 0.5 rad on the noisy test set.
"""
from __future__ import annotations

from ..artifacts import load_thresholds
from ..observer import estimation_errors
from . import pipeline


def fmt(x):
    return "–" if x is None else f"{x:.3f} s"


def claims(v, meta, cases=("a", "b", "c", "d", "e"), paper_r_delta: float = 4.74, artifacts=None):
    """Rows (claim, measured, reproduced?) for observer variant ``v`` from the saved case results ``meta``."""
    S = {c: meta[c]["scores"][v] for c in cases}
    det = load_thresholds(pipeline.observer_dir(v, artifacts), "detection")
    iso = load_thresholds(pipeline.observer_dir(v, artifacts), "isolation")
    rows = []
    a = S["a"]["sensors"]["4"]
    ok = a["detection_delay"] is not None and a["isolation_delay"] is not None and not S["a"]["isolated_healthy"]
    rows.append(("(a) failure of sensor 4 is detected and isolated",
                 f"own residual over τ after {fmt(a['detection_delay'])}, isolated after {fmt(a['isolation_delay'])}; "
                 f"healthy sensors isolated: {S['a']['isolated_healthy'] or 'none'}", ok))
    b1, b5 = S["b"]["sensors"]["1"], S["b"]["sensors"]["5"]
    ok = all(s["detected_at_onset"] and s["isolated_at_onset"] for s in (b1, b5)) and not S["b"]["isolated_healthy"]
    rows.append(("(b) sensors 1 and 5 are each detected and isolated at onset",
                 f"sensor 1: over τ after {fmt(b1['detection_delay'])}, isolated after "
                 f"{fmt(b1['isolation_delay'])}; sensor 5: over τ after {fmt(b5['detection_delay'])}, isolated after "
                 f"{fmt(b5['isolation_delay'])}; healthy sensors isolated: {S['b']['isolated_healthy'] or 'none'}", ok))
    c2 = S["c"]["sensors"]["2"]
    ok = S["c"]["detected"] and c2["isolation_delay"] is None and not S["c"]["isolated_healthy"]
    rows.append(("(c) the smooth fault is detected but not isolated",
                 f"detected: {S['c']['detected']} (after {fmt(S['c']['detection_delay'])}); sensor 2 isolated after "
                 f"{fmt(c2['isolation_delay'])}; healthy sensors isolated: {S['c']['isolated_healthy'] or 'none'}", ok))
    for case, lab in (("d", "growing white noise"), ("e", "growing sinusoid")):
        s3 = S[case]["sensors"]["3"]
        ok = s3["detection_delay"] is not None and s3["isolation_delay"] is not None and not S[case]["isolated_healthy"]
        rows.append((f"({case}) {lab} on sensor 3 is detected and isolated after a small delay",
                     f"detected after {fmt(S[case]['detection_delay'])}, isolated after {fmt(s3['isolation_delay'])}; "
                     f"healthy sensors isolated: {S[case]['isolated_healthy'] or 'none'}", ok))
    rd = iso["r_delta_paper"]
    rows.append(("r_Δ = 4.74 (eq. empirical_threshold)",
                 f"{rd:.3g} by the paper's definition (noise-free runs); {iso['r_delta_noisy']:.3g} on noisy runs",
                 abs(rd - paper_r_delta) <= 0.2 * paper_r_delta))
    fa_d = det["false_alarm_runs"]
    fa_i = iso["false_isolation_runs"]
    ok = fa_d["tau_printed"] <= 0.01 and fa_i["paper"] <= 0.01
    rows.append(("robust to measurement noise (no false alarms on fault-free noisy runs)",
                 f"false alarms at τ_i as printed: {100 * fa_d['tau_printed']:.1f} % of runs; false isolations at the "
                 f"paper's r_Δ: {100 * fa_i['paper']:.1f} % (noise-calibrated r_Δ: {100 * fa_i['noisy']:.1f} %)", ok))
    ok = fa_d["tau_printed"] <= 0.01 and S["b"]["sensors"]["1"]["detected_at_onset"]
    rows.append(("τ_i from eq. (taui) detects faults (\"computed using tight inequalities\")",
                 f"τ_i as printed = {max(det['tau_printed']):.3g} rad, corrected = {max(det['tau']):.3g} rad, "
                 f"vs largest fault-free residual ≈ {max(det['tau_empirical']):.3g} rad (empirical τ)", ok))
    ds = pipeline.load_dataset("test_noisy", artifacts)
    e = estimation_errors(pipeline.load_observer(v, artifacts), ds)
    ok = e["median"] < 0.1 and e["p95"] < 0.5
    rows.append(("estimation stays stable under noise (Fig. 1)",
                 f"median wrapped error {e['median']:.3f} rad, p95 {e['p95']:.3f} rad over {len(ds.y)} noisy test runs",
                 ok))
    return rows

