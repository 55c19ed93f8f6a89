"""The performance page's goal verdicts (kkl_fdi.book.timing): met / missed in both directions, the
bound itself meets, and a missing measurement is "not measured", never met."""
import math

import pytest

from kkl_fdi.book import timing as T


@pytest.mark.parametrize("measured, target, direction, expected", [
    (80.0, 100.0, "≤", T.MET), (100.0, 100.0, "≤", T.MET), (118.0, 100.0, "≤", T.MISSED),
    (6.0, 5.0, "≥", T.MET), (5.0, 5.0, "≥", T.MET), (3.5, 5.0, "≥", T.MISSED),
    (None, 5.0, "≥", T.NOT_MEASURED), (float("nan"), 100.0, "≤", T.NOT_MEASURED),
    (float("inf"), 100.0, "≤", T.NOT_MEASURED), ("–", 100.0, "≤", T.NOT_MEASURED),
])
def test_verdict(measured, target, direction, expected):
    assert T.verdict(measured, target, direction) == expected


def test_verdict_rejects_an_unknown_direction():
    with pytest.raises(ValueError, match="direction"):
        T.verdict(1.0, 2.0, "<")


def test_shortfall_is_the_factor_missed_by_in_either_direction():
    assert T.shortfall(120.0, 100.0, "≤") == pytest.approx(1.2)
    assert T.shortfall(2.5, 5.0, "≥") == pytest.approx(2.0)
    assert T.shortfall(10.0, 5.0, "≥") == pytest.approx(0.5)
    assert math.isnan(T.shortfall(None, 5.0, "≥")) and math.isnan(T.shortfall(0.0, 5.0, "≥"))


def test_goal_table_counts_and_notes():
    goals = (T.Goal("a", "speed-up", 5.0, "≥", "×"), T.Goal("b", "per sample", 100.0, "≤", "µs"),
             T.Goal("c", "whole run", 10.0, "≤", "min"))
    tab = T.goal_table({"a": 3.5, "b": 80.0}, goals)          # c missing: not measured
    assert list(tab["met?"]) == [T.MISSED, T.MET, T.NOT_MEASURED]
    nb = "\u00a0"                                              # number and unit do not wrap apart
    assert list(tab["target"]) == [f"≥{nb}5×", f"≤{nb}100{nb}µs", f"≤{nb}10{nb}min"]
    assert list(tab["measured"]) == ["3.50×", f"80.0{nb}µs", "–"]
    assert T.goal_counts(tab) == {"met": 1, "missed": 1, "not_measured": 1, "n": 3}
    notes = T.goal_notes(tab, {"a": "Overhead dominates."})
    lines = notes.splitlines()
    assert len(lines) == 2 and "missed by a factor of 1.4" in lines[0] and lines[0].endswith("Overhead dominates.")
    assert "not measured" in lines[1]
    assert T.goal_notes(T.goal_table({"a": 6.0, "b": 1.0}, goals[:2]), {}) == "Every goal is met in this build."


def test_the_causes_read_from_the_measured_breakdowns():
    assert "one trajectory" in T.why_rk4({"rk4_s": 1.0, "rk4_one_s": 0.9, "n_traj": 100, "n_samples": 4000})
    assert "arithmetic of f dominates" in T.why_rk4({"rk4_s": 1.0, "rk4_one_s": 0.1, "n_traj": 100})
    on = T.why_online({"online_per_sample_s": 160e-6, "online_observer_s": 40e-6})
    assert "residuals and decisions dominate" in on and "40 µs (25 %)" in on
    off = T.why_offline({"offline_record_s": 0.03, "offline_filter_s": 0.002, "offline_tstar_s": 0.02,
                         "n_record": 4000})
    assert "The inverse map T* on every sample dominates" in off
    bm = T.why_benchmark({"simulate": 30.0, "residuals": 600.0, "decide": 20.0, "jobs": 7,
                          "sources": {"ukf": 400.0, "paper": 200.0}}, cores=2)
    assert "those of ukf" in bm and "2 cores" in bm
    assert "did not run" in T.why_benchmark({})
    assert T.measured_values({"ratio": 3.0}, {"ratio_full": 200.0},
                             {"online_per_sample_s": 1e-4, "offline_record_s": 0.02}, None)["benchmark_min"] != 0


def test_benchmark_parts_share_adds_up():
    p = T.benchmark_parts({"simulate": 30.0, "residuals": 60.0, "decide": 10.0, "n_records": 10,
                           "sources": {"x": 20.0, "y": 40.0}})
    assert list(p["part"]) == ["simulation", "residuals: y", "residuals: x", "decisions"]
    assert p["share"].sum() == pytest.approx(100.0) and p["per_record_ms"].iloc[0] == pytest.approx(3000.0)
    assert T.benchmark_parts(None).empty
