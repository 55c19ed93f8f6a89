"""The CLI page's "Which detector should I use?" table (kkl_fdi.book.choose)."""
import math

import numpy as np
import pandas as pd
import pytest

from kkl_fdi.benchmark import ABRUPT, SMOOTH
from kkl_fdi.book import choose
from kkl_fdi.longrun.choice import setting_label


def _summary(target=1.0, default="cusum-r"):
    k = f"{target:g}"
    return {"default": k,
            "calibration": {"calibrations": {k: {"false_alarms_per_day": target}}},
            "validation": {k: {"any": {"alarms": 2, "per_day": 2.0, "per_day_95ci": [0.24, 7.2]}}},
            "cusum": {"validation": {k: {"alarms": 0, "per_day": 0.0, "per_day_95ci": [0.0, 3.7]}}},
            "method": {"default": default, "target_per_day": target,
                       "rates": {"paper": {"detection": 0.5, "isolation": 0.25},
                                 "cusum-r": {"detection": 0.75, "isolation": 0.5}}},
            "cost": {"monitored_s": 29.0}}


def _row(method, kind, cls, detected, delay, sensor=1, isolated=1, fa=False):
    return {"method": method, "kind": kind, "class": cls, "multiplier": 1.0, "detected": detected,
            "isolated": isolated if detected else 0, "sensor": sensor, "delay": delay if detected else np.nan,
            "iso_delay": delay, "pre_alarm": False, "fa": fa, "episodes": int(fa), "run": 0}


def _cost(target=1.0):
    rows = []
    for m, scale in (("paper", 2.0), ("cusum-r", 1.0)):
        lab = setting_label(m, target)
        rows += [_row(lab, "failure", ABRUPT, True, 0.01 * scale), _row(lab, "failure", ABRUPT, True, 0.03 * scale),
                 _row(lab, "sigmoid", SMOOTH, True, 1.0 * scale), _row(lab, "sigmoid", SMOOTH, False, None),
                 _row(lab, "none", "none", False, None, sensor=0, isolated=0)]
    return pd.DataFrame(rows)


def test_rows_carry_each_methods_own_rates_delays_and_cost():
    speed = {"paper": {"online_us": 80.0, "offline_per_s": 2e5}, "cusum-r": {"online_us": 90.0, "offline_per_s": 1e5}}
    rows = {r["--method"]: r for r in choose.which_detector(_summary(), _cost(), speed)}
    assert set(rows) == {"paper", "cusum-r (default)"}
    p, c = rows["paper"], rows["cusum-r (default)"]
    assert p["false alarms per day"] == 2.0 and p["95 % CI per day"] == "[0.24, 7.20]"
    assert c["false alarms per day"] == 0.0 and c["95 % CI per day"] == "[0.00, 3.70]"
    assert (p["detection %"], p["isolation %"], c["detection %"], c["isolation %"]) == (50, 25, 75, 50)
    assert p["delay, abrupt"] == pytest.approx(0.04) and c["delay, abrupt"] == pytest.approx(0.02)
    assert p["delay, smooth"] == pytest.approx(2.0) and c["delay, smooth"] == pytest.approx(1.0)   # detected only
    assert p["online µs per sample"] == 80.0 and c["offline samples per s"] == 1e5
    assert choose.finite(list(rows.values()))
    assert choose.n_faulty(_summary(), _cost()) == 4


def test_a_method_without_a_cusum_calibration_has_no_row_and_a_class_without_records_no_delay():
    s = _summary(default="paper")
    del s["cusum"]
    cost = _cost()
    cost = cost[cost["class"] != SMOOTH]
    rows = choose.which_detector(s, cost, {})
    assert [r["--method"] for r in rows] == ["paper (default)"]
    assert rows[0]["delay, smooth"] is None and rows[0]["online µs per sample"] is None


def test_finite_refuses_a_nan_rate():
    assert not choose.finite([{"false alarms per day": math.nan}])
    assert choose.finite([{"delay, smooth": None, "what it is": "text"}])


def test_speeds_times_the_detectors_that_detect_builds():
    from kkl_fdi.cli import shipped_observer
    from kkl_fdi.observer import KKLObserver
    d = shipped_observer()
    obs = KKLObserver.load(d)
    out = choose.speeds(d, obs, ["paper", "cusum-r"], n_online=20, n_record=200, repeat=1)
    for m in ("paper", "cusum-r"):
        assert out[m]["online_us"] > 0 and math.isfinite(out[m]["online_us"])
        assert out[m]["offline_per_s"] > 0 and math.isfinite(out[m]["offline_per_s"])
    with pytest.raises(ValueError, match="^n_online"):
        choose.speeds(d, obs, ["paper"], n_online=300, n_record=200)


def test_the_page_table_has_a_row_per_quantity_and_a_column_per_method():
    from kkl_fdi.book.tables import fmt_value
    speed = {"paper": {"online_us": 80.0, "offline_per_s": 2e5}, "cusum-r": {"online_us": 90.0, "offline_per_s": 1e5}}
    rows = choose.which_detector(_summary(), _cost(), speed)
    rows[0]["delay, smooth"] = None
    t = choose.transposed(rows, fmt_value)
    assert list(t) == ["quantity", "paper", "cusum-r (default)"]
    assert t["quantity"] == list(choose.LABELS.values())
    k = list(choose.LABELS)
    assert t["paper"][k.index("false alarms per day")] == "2.00" and t["paper"][k.index("delay, smooth")] == "never"
    assert t["cusum-r (default)"][k.index("95 % CI per day")] == "[0.00, 3.70]"
