"""The verdicts of :func:`kkl_fdi.book.ledger.claims`: every row is reproduced on a synthetic record that meets
its rule, and each verdict flips when one of its conditions fails.

The records are built by hand (the shape :func:`kkl_fdi.fdi.score_case` saves, read back from JSON, so the
sensor keys are strings); the thresholds are written with :func:`kkl_fdi.thresholds.save_thresholds` beside a
stub observer folder under the test's own artefact folder (conftest), and each case's residuals as notebook 06
saves them (``fdi/case_<c>_<variant>.npz``, read by the τ_i rows): small everywhere, and 1.0 on each faulty
sensor from its onset on. The last row reads the noisy test set and the observer; those two loads and the
error computation are replaced by stubs.
"""
import copy
import json
from types import SimpleNamespace

import numpy as np
import pytest

from kkl_fdi.artifacts import MissingArtifactError
from kkl_fdi.book import ledger, pipeline
from kkl_fdi.layout import case_record_path
from kkl_fdi.thresholds import save_thresholds

V = "paper"
ROWS = ["a", "b", "c", "d", "e", "r_delta", "robust", "tau", "tau_corrected", "estimation"]
T = np.round(np.arange(0.0, 30.0, 0.01), 10)   # the saved time grid of a case
LOW, HIGH = 0.05, 1.0                          # a healthy residual and a faulty one after its onset


def _sensor(detection_delay=0.01, isolation_delay=0.02, at_onset=True):
    return {"onset": 5.0, "detection_delay": detection_delay, "isolation_delay": isolation_delay,
            "detected_at_onset": at_onset, "isolated_at_onset": at_onset}


def _score(sensors, detected=True, detection_delay=0.01, healthy=()):
    return {"detected": detected, "detection_delay": detection_delay, "false_alarm_before_onset": False,
            "sensors": sensors, "isolated_healthy": list(healthy), "isolated_before_onset": []}


def good_meta():
    """Case records on which every case claim is reproduced."""
    scores = {"a": _score({"4": _sensor()}),
              "b": _score({"1": _sensor(), "5": _sensor()}),
              "c": _score({"2": _sensor(detection_delay=0.3, isolation_delay=None, at_onset=False)}),
              "d": _score({"3": _sensor(detection_delay=0.8, isolation_delay=1.2, at_onset=False)}),
              "e": _score({"3": _sensor(detection_delay=0.6, isolation_delay=0.9, at_onset=False)})}
    return json.loads(json.dumps({c: {"detection": "tau_empirical", "isolation": "r_delta", "scores": {V: s}}
                                  for c, s in scores.items()}))


def residuals(meta, V=V):
    """{case: (t, r)}: LOW everywhere, HIGH on each faulty sensor of the case's scores from its onset on."""
    out = {}
    for c, m in meta.items():
        r = np.full((T.size, 5), LOW)
        for s, d in m["scores"][V]["sensors"].items():
            r[T >= d["onset"], int(s) - 1] = HIGH
        out[c] = (T, r)
    return out


def good_thresholds():
    det = {"tau": [0.3] * 5, "tau_printed": [0.2] * 5, "tau_empirical": [0.1] * 5,
           "false_alarm_runs": {"tau": 0.0, "tau_printed": 0.0, "tau_empirical": 0.05}}
    iso = {"r_delta": 9.0, "rule": "noisy", "r_delta_paper": 4.74, "r_delta_noisy": 9.0, "t_c": 1.0,
           "false_isolation_runs": {"paper": 0.0, "noisy": 0.0}}
    return det, iso


@pytest.fixture
def run(monkeypatch):
    """``run(meta=None, det=None, iso=None, errors=None, edit=None)`` → {row name: verdict} (and the rows);
    ``edit(case, t, r)`` changes a case's saved residuals in place before they are written."""
    d = pipeline.observer_dir(V)
    d.mkdir(parents=True)
    (d / "config.json").write_text(json.dumps({"variant": V}))
    monkeypatch.setattr(ledger.pipeline, "load_dataset", lambda name, root=None: SimpleNamespace(y=[0] * 7))
    monkeypatch.setattr(ledger.pipeline, "load_observer", lambda v, root=None: object())

    def go(meta=None, det=None, iso=None, errors=None, edit=None):
        det0, iso0 = good_thresholds()
        save_thresholds(d, "detection", det or det0, {})
        save_thresholds(d, "isolation", iso or iso0, {})
        meta = meta or good_meta()
        for c, (t, r) in residuals(meta).items():
            if edit:
                edit(c, t, r)
            p = case_record_path(c, V)
            p.parent.mkdir(parents=True, exist_ok=True)
            np.savez(p, t=t, r=r, tau=np.zeros(5))
        e = errors or {"median": 0.05, "p95": 0.3}
        monkeypatch.setattr(ledger, "estimation_errors", lambda obs, ds: e)
        rows = ledger.claims(V, meta)
        assert len(rows) == len(ROWS)
        for claim, measured, ok in rows:
            assert isinstance(claim, str) and isinstance(measured, str) and isinstance(ok, bool)
        return dict(zip(ROWS, (r[2] for r in rows))), rows
    return go


def only_false(verdicts, *names):
    """Exactly the rows ``names`` differ; every other row is still reproduced."""
    return {k for k, ok in verdicts.items() if not ok} == set(names)


def test_all_reproduced(run):
    verdicts, rows = run()
    assert all(verdicts.values()), verdicts
    # the rows are the ones named, in order (a)–(e), then r_Δ, robustness, τ_i (printed, corrected), estimation
    assert [r[0][:3] for r in rows[:5]] == ["(a)", "(b)", "(c)", "(d)", "(e)"]
    assert rows[5][0].startswith("r_Δ") and rows[6][0].startswith("robust")
    assert rows[7][0].startswith("τ_i from eq. (taui) detects") and "τ_i as printed = 0.2 rad" in rows[7][1]
    assert "corrected" in rows[8][0] and "τ_i corrected = 0.3 rad" in rows[8][1]
    assert rows[9][0].startswith("estimation")
    assert "7 noisy test runs" in rows[9][1]
    # the case rows name the thresholds their case ran with
    assert all(r[1].startswith("with τ_emp and the noisy rule's r_Δ: ") for r in rows[:5]), rows[:5]


def _edit(path, value):
    meta = good_meta()
    *keys, last = path
    node = meta
    for k in keys:
        node = node[k]
    node[last] = value
    return meta


S = ("scores", V)

CASE_FLIPS = [
    # (a): sensor 4 must cross its τ, be isolated, and no healthy sensor may be isolated
    (("a", *S, "sensors", "4", "detection_delay"), None, ["a"]),
    (("a", *S, "sensors", "4", "isolation_delay"), None, ["a"]),
    (("a", *S, "isolated_healthy"), [2], ["a"]),
    # (b): sensors 1 and 5 each detected and isolated within the onset window (a crossing of the τ the case ran
    # with, the empirical one: the τ_i rows do not read it)
    (("b", *S, "sensors", "1", "detected_at_onset"), False, ["b"]),
    (("b", *S, "sensors", "1", "isolated_at_onset"), False, ["b"]),
    (("b", *S, "sensors", "5", "detected_at_onset"), False, ["b"]),
    (("b", *S, "sensors", "5", "isolated_at_onset"), False, ["b"]),
    (("b", *S, "isolated_healthy"), [3], ["b"]),
    # (c): detected, but sensor 2 not isolated, and no healthy sensor isolated
    (("c", *S, "detected"), False, ["c"]),
    (("c", *S, "sensors", "2", "isolation_delay"), 0.4, ["c"]),
    (("c", *S, "isolated_healthy"), [1], ["c"]),
    # (d), (e): sensor 3 detected and isolated (after a delay), no healthy sensor isolated
    (("d", *S, "sensors", "3", "detection_delay"), None, ["d"]),
    (("d", *S, "sensors", "3", "isolation_delay"), None, ["d"]),
    (("d", *S, "isolated_healthy"), [5], ["d"]),
    (("e", *S, "sensors", "3", "detection_delay"), None, ["e"]),
    (("e", *S, "sensors", "3", "isolation_delay"), None, ["e"]),
    (("e", *S, "isolated_healthy"), [1, 2], ["e"]),
]


@pytest.mark.parametrize("path, value, rows", CASE_FLIPS,
                         ids=[f"{p[0]}-{p[-2]}-{p[-1]}={v}" for p, v, _ in CASE_FLIPS])
def test_case_verdict_flips(run, path, value, rows):
    verdicts, _ = run(meta=_edit(path, value))
    assert only_false(verdicts, *rows), verdicts


def test_case_claims_do_not_need_onset_for_delayed_cases(run):
    """(a), (d) and (e) ask for detection and isolation, not within the onset window; (c) for no isolation."""
    meta = good_meta()
    for c, s in (("a", "4"), ("d", "3"), ("e", "3")):
        meta[c]["scores"][V]["sensors"][s].update(detected_at_onset=False, isolated_at_onset=False,
                                                   detection_delay=3.0, isolation_delay=4.0)
    verdicts, _ = run(meta=meta)
    assert all(verdicts.values()), verdicts


def test_case_c_detection_delay_may_be_none(run):
    """(c) is about the record as a whole: a detection counts even when its delay is not defined."""
    verdicts, rows = run(meta=_edit(("c", *S, "detection_delay"), None))
    assert all(verdicts.values()), verdicts
    assert "after –" in rows[2][1]
    assert ledger.claim_rows(V, _edit(("c", *S, "detection_delay"), None))[2]["value"].startswith("detected, not")


@pytest.mark.parametrize("rd, ok", [(4.74, True), (4.74 * 1.2, True), (4.74 * 0.8, True),
                                    (4.74 * 1.21, False), (4.74 * 0.79, False), (0.5, False), (40.0, False)])
def test_r_delta_within_20_percent(run, rd, ok):
    _, iso = good_thresholds()
    iso["r_delta_paper"] = rd
    verdicts, _ = run(iso=iso)
    assert only_false(verdicts, *([] if ok else ["r_delta"])), verdicts


def test_r_delta_uses_the_paper_definition_not_the_noisy_one(run):
    _, iso = good_thresholds()
    iso["r_delta_noisy"] = 4.74      # the noise-calibrated value does not decide the row
    iso["r_delta_paper"] = 1.0
    verdicts, _ = run(iso=iso)
    assert only_false(verdicts, "r_delta"), verdicts


def test_r_delta_reference_is_a_parameter(run, monkeypatch):
    _, iso = good_thresholds()
    iso["r_delta_paper"] = 10.0
    verdicts, _ = run(iso=iso)
    assert not verdicts["r_delta"]
    rows = ledger.claims(V, good_meta(), paper_r_delta=10.0)
    assert rows[5][2]


@pytest.mark.parametrize("fa_printed, fa_corrected, fa_emp, fa_paper, fa_noisy, rows", [
    (0.01, 0.01, 0.0, 0.01, 0.0, []),                # 1 % of runs is still within the rule
    (0.02, 0.0, 0.0, 0.0, 0.0, ["robust", "tau"]),   # false alarms at τ_i as printed: both rows that use it differ
    (0.0, 0.02, 0.0, 0.0, 0.0, ["tau_corrected"]),   # false alarms at the corrected τ_i: its own row only
    (0.0, 0.0, 1.0, 0.0, 0.0, []),                   # the empirical τ's false alarms decide no row
    (0.0, 0.0, 0.0, 0.02, 0.0, ["robust"]),          # false isolations at the paper's r_Δ
    (0.0, 0.0, 0.0, 0.0, 1.0, []),                   # the noise-calibrated r_Δ is reported, not judged
])
def test_false_alarm_rates(run, fa_printed, fa_corrected, fa_emp, fa_paper, fa_noisy, rows):
    det, iso = good_thresholds()
    det["false_alarm_runs"].update(tau_printed=fa_printed, tau=fa_corrected, tau_empirical=fa_emp)
    iso["false_isolation_runs"].update(paper=fa_paper, noisy=fa_noisy)
    verdicts, _ = run(det=det, iso=iso)
    assert only_false(verdicts, *rows), verdicts


@pytest.mark.parametrize("median, p95, ok", [(0.05, 0.3, True), (0.0999, 0.4999, True), (0.1, 0.3, False),
                                             (0.05, 0.5, False), (0.2, 0.9, False)])
def test_estimation_stability(run, median, p95, ok):
    verdicts, rows = run(errors={"median": median, "p95": p95})
    assert only_false(verdicts, *([] if ok else ["estimation"])), verdicts
    assert f"{median:.3f} rad" in rows[9][1]


def test_only_the_variant_asked_for_is_read(run):
    meta = good_meta()
    for c in meta:
        bad = copy.deepcopy(meta[c]["scores"][V])
        bad["isolated_healthy"] = [1]
        meta[c]["scores"]["geometry"] = bad
    verdicts, _ = run(meta=meta)
    assert all(verdicts.values()), verdicts


def test_missing_thresholds_name_the_notebook(run):
    (pipeline.observer_dir(V) / "thresholds_detection.json").unlink(missing_ok=True)
    with pytest.raises(FileNotFoundError, match="04_bounds"):
        ledger.claims(V, good_meta())


# ------------------------------------------------------------------ the τ_i rows: their own τ, on the residuals
@pytest.mark.parametrize("key, row", [("tau_printed", "tau"), ("tau", "tau_corrected")])
def test_tau_row_is_judged_with_its_own_tau_not_the_empirical_one(run, key, row):
    """The case scores say every fault crossed the τ the cases ran with (the empirical one, far below every
    faulty residual); the τ_i row still differs when its own τ_i is above every residual, and only then."""
    det, _ = good_thresholds()
    det[key] = [8.08] * 5                         # far above every residual, faulty ones included
    verdicts, rows = run(det=det)
    assert only_false(verdicts, row), verdicts
    measured = rows[ROWS.index(row)][1]
    assert "= 8.08 rad" in measured and "cross it in 0 of 5 cases (not in a, b, c, d, e)" in measured, measured
    assert f"reaching at most {HIGH:.3g} rad" in measured
    det[key] = [0.5] * 5                          # below the faulty residuals, above the healthy ones
    verdicts, rows = run(det=det)
    assert all(verdicts.values()), verdicts
    assert "cross it in 5 of 5 cases, reaching" in rows[ROWS.index(row)][1]


def test_tau_rows_need_every_faulty_sensor_of_every_case(run):
    """Case (b)'s second fault (sensor 5) stays below both τ_i: both τ_i rows differ; the case rows, decided
    with the empirical τ, do not."""
    def edit(c, t, r):
        if c == "b":
            r[:, 4] = LOW
    verdicts, rows = run(edit=edit)
    assert only_false(verdicts, "tau", "tau_corrected"), verdicts
    assert "cross it in 4 of 5 cases (not in b)" in rows[7][1]


def test_tau_rows_count_only_the_faulty_sensors_own_residual(run):
    """A healthy sensor's residual over τ_i after the onset (the coupling of Sec. III-B) is not the claim."""
    def edit(c, t, r):
        if c == "a":
            r[:, 3] = LOW                             # sensor 4, the faulty one, stays low
            r[t >= 10.0, 1] = HIGH                    # sensor 2, healthy, crosses
    verdicts, _ = run(edit=edit)
    assert only_false(verdicts, "tau", "tau_corrected"), verdicts


@pytest.mark.parametrize("t_c, ok", [(1.0, True), (6.0, False)])
def test_tau_rows_count_crossings_after_onset_and_from_t_c(run, t_c, ok):
    """A crossing before the onset does not count, nor one before t_c (the detector's decisions start there)."""
    def edit(c, t, r):
        if c == "c":                                  # sensor 2, onset 5.0: high before it and in [5, 6) only
            r[:, 1] = LOW
            r[(t >= 2.0) & (t < 6.0), 1] = HIGH
    _, iso = good_thresholds()
    iso["t_c"] = t_c
    verdicts, _ = run(iso=iso, edit=edit)
    assert only_false(verdicts, *([] if ok else ["tau", "tau_corrected"])), verdicts


def test_tau_rows_before_onset_only_is_no_detection(run):
    def edit(c, t, r):
        if c == "d":                                  # sensor 3, onset 5.0
            r[:, 2] = LOW
            r[t < 5.0, 2] = HIGH
    verdicts, _ = run(edit=edit)
    assert only_false(verdicts, "tau", "tau_corrected"), verdicts


def test_missing_case_residuals_name_the_notebook(run):
    run()
    case_record_path("e", V).unlink()
    with pytest.raises(MissingArtifactError, match="06_fault_case"):
        ledger.claims(V, good_meta())


# ------------------------------------------------------------------ the tables of notebook 07 and the front page
def test_claims_are_claim_rows_in_three_columns(run):
    _, rows = run()
    full = ledger.claim_rows(V, good_meta())
    assert rows == [(r["claim"], r["measured"], r["ok"]) for r in full]
    assert [r["key"] for r in full] == ROWS
    assert all(r["short"] and r["paper"] and r["value"] for r in full)
    assert full[5]["paper"] == "r_Δ = 4.74"


def test_ledger_table_names_its_columns_and_marks_each_verdict(run):
    meta = _edit(("a", *S, "isolated_healthy"), [2])
    run(meta=meta)
    rows = {V: ledger.claim_rows(V, meta)}
    other = copy.deepcopy(rows[V])
    for r in other:
        r["ok"] = True
    rows = {"geometry": other, **rows}            # the paper's observer still comes first
    t = ledger.ledger_table(rows)
    assert t.header == ["claim", "paper's value", "rebuilt, paper's observer", "rebuilt, geometry observer"]
    assert t.rows[0][2].startswith("✗ not reproduced: with τ_emp") and t.rows[0][3].startswith("✓ reproduced: ")
    assert all(r[2].startswith("✓ reproduced: ") for r in t.rows[1:])
    g = ledger.glance_table(rows)
    assert g.header == ["claim", "paper's value", "paper's observer", "geometry observer"]
    assert g.rows[0][:3] == ["(a) failure of sensor 4", "detected and isolated",
                             "✗ detected after 0.0100 s, isolated after 0.0200 s; healthy 2 isolated"]
    html = g._repr_html_()
    assert html.startswith("<table") and html.endswith("</table>") and html.count("<tr>") == len(ROWS) + 1
