"""The claims ledger of Sec. IV-C and the abstract: each claim, what was measured, and a verdict.

Verdict rules (all computed, none typed), each judged with the quantity its claim names:

* a case claim (a)–(e) is *reproduced* when the faulty sensor's own residual crosses its threshold, is
  isolated, and no healthy sensor is isolated ("at onset" meaning within 0.1 s, the default of
  :func:`kkl_fdi.fdi.score_case`); these are the decisions of the thresholds the case ran with (its
  ``detection`` and ``isolation`` keys, named in the measured column), not of the τ_i of eq. (taui);
* r_Δ is reproduced within ±20 % of 4.74 (the paper's definition, noise-free runs);
* robustness needs ≤ 1 % of fault-free noisy runs with a false alarm at τ_i as printed and ≤ 1 % with a
  false isolation at the paper's r_Δ;
* "τ_i from eq. (taui) detects faults" is judged with τ_i *as printed*, and a row of its own with the
  corrected τ_i (ℓ_η restored): each needs ≤ 1 % of fault-free noisy runs with a false alarm at that τ_i,
  and in every Fig. 2 case every faulty sensor's own residual r_i crossing that τ_i after its onset (from
  the isolation file's t_c on, where the detector's decisions start). The crossings are read from the
  residuals notebook 06 saved (``fdi/case_<c>_<variant>.npz``): the case scores record crossings of the τ
  the case ran with (the empirical τ), which this row does not use;
* stable estimation needs a median wrapped error below 0.1 rad and a 95th percentile below 0.5 rad on the
  noisy test set.

:func:`claim_rows` gives each row in full and in a few words (what the paper states, what was measured);
:func:`ledger_table` shows the ledger of notebook 07 and :func:`glance_table` its summary for the front page,
each verdict marked ✓ (reproduced) or ✗ (not reproduced).
"""
from __future__ import annotations

import numpy as np

from ..artifacts import require
from ..layout import case_record_path
from ..observer import estimation_errors
from ..thresholds import load_thresholds
from . import pipeline
from .tables import fmt_value

#: How the measured column names the thresholds a case ran with (notebook 06's ``detection`` key).
DETECTION = {"tau_empirical": "τ_emp", "tau_printed": "τ_i as printed", "tau": "τ_i corrected"}


def isolation_label(key: str, iso: dict) -> str:
    """How the measured column names the r_Δ a case ran with (notebook 06's ``isolation`` key)."""
    return {"r_delta": f"the {iso.get('rule', 'default')} rule's r_Δ", "r_delta_paper": "the paper's r_Δ",
            "r_delta_noisy": "the noisy rule's r_Δ", "r_delta_filtered": "the filtered rule's r_Δ"}.get(key, key)


def fmt(x):
    return "–" if x is None else f"{x:.3f} s"


def case_residuals(case: str, v: str, root=None) -> dict:
    """The saved time grid and residuals r of case ``case`` for observer ``v`` (notebook 06's npz)."""
    p = require(case_record_path(case, v, root), "fault case")
    with np.load(p) as d:
        return {"t": d["t"], "r": d["r"]}


def crossings(S: dict, res: dict, tau, t_start: float) -> dict:
    """{case: (whether every faulty sensor's own r_i crosses ``tau``[i] after its onset and from ``t_start``
    on, the largest such r_i)} from the case scores ``S`` (the faulty sensors and their onsets) and the
    saved residuals ``res`` ({case: {'t', 'r'}})."""
    out = {}
    for c, sc in S.items():
        t, r = res[c]["t"], res[c]["r"]
        hit, top = True, -np.inf
        for s, d in sc["sensors"].items():
            i = int(s) - 1
            after = r[(t >= d["onset"] - 1e-12) & (t >= t_start), i]
            hit = hit and bool(after.size and np.any(after > tau[i]))
            top = max(top, float(after.max()) if after.size else -np.inf)
        out[c] = (hit, top)
    return out


def _names(sensors) -> str:
    """Sensor numbers as text: "2, 5", or "none"."""
    return ", ".join(map(str, sensors)) or "none"


def _healthy(sc) -> str:
    """The short form's note on false isolations: '' when none, else '; healthy 2, 3 isolated'."""
    h = sc["isolated_healthy"]
    return f"; healthy {', '.join(map(str, h))} isolated" if h else ""


def _after(what: str, delay) -> str:
    """A decision in the short form: "isolated after 0.420 s" (the book's number format), or "not isolated"."""
    return f"not {what}" if delay is None else f"{what} after {fmt_value(delay)} s"


def _both(d) -> str:
    """The short form of one faulty sensor: "detected after 0 s, isolated after 0.420 s"."""
    return f"{_after('detected', d['detection_delay'])}, {_after('isolated', d['isolation_delay'])}"


def _row(key, claim, short, paper, measured, value, ok) -> dict:
    return {"key": key, "claim": claim, "short": short, "paper": paper, "measured": measured, "value": value,
            "ok": bool(ok)}


def _tau_row(key, claim, short, name, tau, fa, hits, tau_emp):
    missed = [c for c, (h, _) in hits.items() if not h]
    top = max(m for _, m in hits.values())
    ok = fa <= 0.01 and not missed
    measured = (f"{name} = {max(tau):.3g} rad vs largest fault-free residual ≈ {max(tau_emp):.3g} rad "
                f"(empirical τ); false alarms at it: {100 * fa:.1f} % of runs; the faulty sensors' own residuals "
                f"cross it in {len(hits) - len(missed)} of {len(hits)} cases"
                f"{' (not in ' + ', '.join(missed) + ')' if missed else ''}, reaching at most {top:.3g} rad")
    value = (f"crossed in {len(hits) - len(missed)} of {len(hits)} cases; false alarms in {fmt_value(100 * fa)} % "
             f"of runs")
    return _row(key, claim, short, "faults detected, no false alarms", measured, value, ok)


def claim_rows(v, meta, cases=("a", "b", "c", "d", "e"), paper_r_delta: float = 4.74, artifacts=None) -> list:
    """The ledger's rows for observer variant ``v``, from the saved case results ``meta`` (and the residuals
    saved beside them, for the τ_i rows): one dict per claim with ``key`` (a, b, c, d, e, r_delta, robust, tau,
    tau_corrected, estimation), ``claim`` (in full), ``short`` (a few words, for the front page), ``paper``
    (what the paper states), ``measured`` (in full, naming the thresholds used), ``value`` (the measured
    value in a few words) and ``ok`` (reproduced by the rule of the module's docstring)."""
    S = {c: meta[c]["scores"][v] for c in cases}
    det = load_thresholds(pipeline.observer_dir(v, artifacts), "detection")
    iso = load_thresholds(pipeline.observer_dir(v, artifacts), "isolation")
    used = {c: f"with {DETECTION.get(meta[c]['detection'], meta[c]['detection'])} and "
               f"{isolation_label(meta[c]['isolation'], iso)}" for c in cases}
    rows = []
    a = S["a"]["sensors"]["4"]
    ok = a["detection_delay"] is not None and a["isolation_delay"] is not None and not S["a"]["isolated_healthy"]
    rows.append(_row("a", "(a) failure of sensor 4 is detected and isolated", "(a) failure of sensor 4",
                     "detected and isolated",
                     f"{used['a']}: own residual over τ after {fmt(a['detection_delay'])}, isolated after "
                     f"{fmt(a['isolation_delay'])}; healthy sensors isolated: {_names(S['a']['isolated_healthy'])}",
                     _both(a) + _healthy(S["a"]), ok))
    b1, b5 = S["b"]["sensors"]["1"], S["b"]["sensors"]["5"]
    ok = all(s["detected_at_onset"] and s["isolated_at_onset"] for s in (b1, b5)) and not S["b"]["isolated_healthy"]
    rows.append(_row("b", "(b) sensors 1 and 5 are each detected and isolated at onset",
                     "(b) degradation of sensors 1 and 5", "each detected and isolated at onset",
                     f"{used['b']}: sensor 1: over τ after {fmt(b1['detection_delay'])}, isolated after "
                     f"{fmt(b1['isolation_delay'])}; sensor 5: over τ after {fmt(b5['detection_delay'])}, isolated "
                     f"after {fmt(b5['isolation_delay'])}; healthy sensors isolated: "
                     f"{_names(S['b']['isolated_healthy'])}",
                     f"sensor 1: {_both(b1)}; sensor 5: {_both(b5)}" + _healthy(S["b"]), ok))
    c2 = S["c"]["sensors"]["2"]
    ok = S["c"]["detected"] and c2["isolation_delay"] is None and not S["c"]["isolated_healthy"]
    rows.append(_row("c", "(c) the smooth fault is detected but not isolated", "(c) smooth fault on sensor 2",
                     "detected, not isolated",
                     f"{used['c']}: detected: {'yes' if S['c']['detected'] else 'no'} "
                     f"(after {fmt(S['c']['detection_delay'])}); sensor 2 "
                     f"isolated after {fmt(c2['isolation_delay'])}; healthy sensors isolated: "
                     f"{_names(S['c']['isolated_healthy'])}",
                     (("detected" if S["c"]["detection_delay"] is None
                       else _after("detected", S["c"]["detection_delay"])) if S["c"]["detected"] else "not detected")
                     + ", " + _after("isolated", c2["isolation_delay"]) + _healthy(S["c"]), ok))
    for case, lab in (("d", "growing white noise"), ("e", "growing sinusoid")):
        s3 = S[case]["sensors"]["3"]
        ok = s3["detection_delay"] is not None and s3["isolation_delay"] is not None and not S[case]["isolated_healthy"]
        rows.append(_row(case, f"({case}) {lab} on sensor 3 is detected and isolated after a small delay",
                         f"({case}) {lab} on sensor 3", "detected and isolated after a small delay",
                         f"{used[case]}: detected after {fmt(S[case]['detection_delay'])}, isolated after "
                         f"{fmt(s3['isolation_delay'])}; healthy sensors isolated: "
                         f"{_names(S[case]['isolated_healthy'])}",
                         _both(s3) + _healthy(S[case]), ok))
    rd = iso["r_delta_paper"]
    rows.append(_row("r_delta", f"r_Δ = {paper_r_delta:g} (eq. empirical_threshold)", "isolation threshold r_Δ",
                     f"r_Δ = {paper_r_delta:g}",
                     f"{rd:.3g} by the paper's definition (noise-free runs); {iso['r_delta_noisy']:.3g} on noisy runs",
                     f"r_Δ = {rd:.3g}", abs(rd - paper_r_delta) <= 0.2 * paper_r_delta))
    fa_d = det["false_alarm_runs"]
    fa_i = iso["false_isolation_runs"]
    ok = fa_d["tau_printed"] <= 0.01 and fa_i["paper"] <= 0.01
    rows.append(_row("robust", "robust to measurement noise (no false alarms on fault-free noisy runs)",
                     "robust to measurement noise", "no false alarms under noise",
                     f"false alarms at τ_i as printed: {100 * fa_d['tau_printed']:.1f} % of runs; false isolations at "
                     f"the paper's r_Δ: {100 * fa_i['paper']:.1f} % (noise-calibrated r_Δ: "
                     f"{100 * fa_i['noisy']:.1f} %)",
                     f"false alarms in {fmt_value(100 * fa_d['tau_printed'])} %, false isolations in "
                     f"{fmt_value(100 * fa_i['paper'])} % of runs", ok))
    res = {c: case_residuals(c, v, artifacts) for c in cases}
    t_start = float(iso.get("t_c", 1.0))   # where the detector's decisions start (thresholds.short_calibration)
    for key, rkey, claim, short, name in (
            ("tau_printed", "tau", "τ_i from eq. (taui) detects faults (\"computed using tight inequalities\")",
             "detection threshold τ_i, as printed", "τ_i as printed"),
            ("tau", "tau_corrected", "τ_i from eq. (taui), corrected (ℓ_η restored), detects faults",
             "τ_i, corrected (ℓ_η restored)", "τ_i corrected")):
        rows.append(_tau_row(rkey, claim, short, name, det[key], fa_d[key], crossings(S, res, det[key], t_start),
                             det["tau_empirical"]))
    ds = pipeline.load_dataset("test_noisy", artifacts)
    e = estimation_errors(pipeline.load_observer(v, artifacts), ds)
    ok = e["median"] < 0.1 and e["p95"] < 0.5
    rows.append(_row("estimation", "estimation stays stable under noise (Fig. 1)", "stable estimation under noise",
                     "estimation error stable under noise",
                     f"median wrapped error {e['median']:.3f} rad, p95 {e['p95']:.3f} rad over {len(ds.y)} noisy "
                     f"test runs", f"median error {e['median']:.3f} rad, p95 {e['p95']:.3f} rad", ok))
    return rows


def claims(v, meta, cases=("a", "b", "c", "d", "e"), paper_r_delta: float = 4.74, artifacts=None):
    """Rows (claim, measured, reproduced?) for observer variant ``v``: :func:`claim_rows` in three columns."""
    return [(r["claim"], r["measured"], r["ok"]) for r in claim_rows(v, meta, cases, paper_r_delta, artifacts)]


#: How the ledger's columns name an observer variant.
OBSERVER = {"paper": "paper's observer", "geometry": "geometry observer"}
#: The verdict marks.
MARK = {True: "✓", False: "✗"}


def _order(rows: dict) -> list:
    """The variants in the ledger's column order: the paper's observer first, then the others as given."""
    return sorted(rows, key=lambda v: v != "paper")


def ledger_table(rows: dict, caption=None):
    """The full ledger as one :func:`kkl_fdi.book.tables.table`, from ``rows`` = {variant: :func:`claim_rows`}:
    columns "claim", "paper's value" and one "rebuilt, <observer>" per variant, whose cells start with the
    verdict (✓ reproduced / ✗ not reproduced) and then give what was measured."""
    from .tables import table
    vs = _order(rows)
    first = rows[vs[0]]
    data = {"claim": [r["claim"] for r in first], "paper's value": [r["paper"] for r in first]}
    for v in vs:
        data[f"rebuilt, {OBSERVER.get(v, v + ' observer')}"] = [
            f"{MARK[r['ok']]} {'reproduced' if r['ok'] else 'not reproduced'}: {r['measured']}" for r in rows[v]]
    return table(data, caption=caption)


def glance_table(rows: dict, caption=None):
    """The ledger at a glance (for the front page), from ``rows`` = {variant: :func:`claim_rows`}: the claim in a
    few words, the paper's value, and per observer the verdict mark with the measured value in a few words."""
    from .tables import table
    vs = _order(rows)
    first = rows[vs[0]]
    data = {"claim": [r["short"] for r in first], "paper's value": [r["paper"] for r in first]}
    for v in vs:
        data[OBSERVER.get(v, v + " observer")] = [f"{MARK[r['ok']]} {r['value']}" for r in rows[v]]
    return table(data, caption=caption)
