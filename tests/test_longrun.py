"""The long-run study's statistics: calibration for a rate per day, counting false alarms, intervals."""
import numpy as np
import pytest

from kkl_fdi import longrun as L


def test_spec_errors_name_the_parameter():
    with pytest.raises(ValueError, match="hours_eval"):
        L.LongRunSpec(hours_eval=0).validate()
    with pytest.raises(ValueError, match="default_per_day"):
        L.LongRunSpec(targets_per_day=[1.0], default_per_day=2.0).validate()
    with pytest.raises(ValueError, match="targets_per_day"):
        L.LongRunSpec(targets_per_day=[1.0, -1.0]).validate()
    with pytest.raises(ValueError, match="gumbel_s"):
        L.LongRunSpec(gumbel_s=120.0, block_s=60.0).validate()


def test_records_split_each_part_into_records_of_at_most_the_stated_length():
    s = L.LongRunSpec(hours_calib=6.0, calib_record_hours=1.0, hours_eval=24.0, record_hours=2.0)
    assert s.records("calib") == (6, 3600.0)
    assert s.records("eval") == (12, 7200.0)
    assert L.LongRunSpec(hours_eval=0.5, record_hours=2.0).records("eval") == (1, 1800.0)


def test_episodes_count_runs_of_exceedance():
    assert L.episodes(np.array([False, True, True, False, True])) == 2
    assert L.episodes(np.array([[True, False], [False, False]])) == 1
    assert L.episodes(np.zeros((2, 0), bool)) == 0


def test_garwood_interval():
    lo, hi = L.poisson_interval(0, 1.0)
    assert lo == 0 and hi == pytest.approx(3.6889, abs=1e-3)
    lo, hi = L.poisson_interval(10, 2.0)
    assert lo == pytest.approx(4.795 / 2, abs=1e-2) and hi == pytest.approx(18.39 / 2, abs=1e-2)


def _synthetic(rng, n_rec, n_bins, n_y, bin_samples=133):
    """Per-second maxima of white |N(0, 1)| residuals (r) and of their scaled differences (r̃)."""
    from scipy.stats import halfnorm
    # the maximum of n half-normal samples has cdf F(x)^n: draw it by inversion
    u = rng.random((n_rec, n_bins, n_y))
    r = halfnorm.ppf(u ** (1.0 / bin_samples))
    d = halfnorm.ppf(rng.random((n_rec, n_bins, n_y)) ** (1.0 / bin_samples)) * np.sqrt(2)
    return r.astype(np.float32), d.astype(np.float32)


def _part(r, d, bin_s=1.0):
    return {"r_max": r, "dr_max": d, "grid": {"bin_s": bin_s},
            "timing": {"record_s": r.shape[1] * bin_s}}


def test_calibration_for_a_daily_rate_holds_on_fresh_data():
    """Thresholds calibrated for 20 alarms per day on 2 days of synthetic residuals give at most about that
    rate on 10 other days (a calibration that forgot to share the target among the sensors and between
    detection and isolation would give several times more), and not orders of magnitude less."""
    rng = np.random.default_rng(0)
    spec = L.LongRunSpec(targets_per_day=[20.0, 2.0], default_per_day=20.0)
    cal = L.calibrate(_part(*_synthetic(rng, 2, 86_400, 5)), spec)
    c20, c2 = cal["calibrations"]["20"], cal["calibrations"]["2"]
    assert all(a < b for a, b in zip(c20["tau"], c2["tau"])) and c20["r_delta"] < c2["r_delta"]
    ev = L.count_events(_part(*_synthetic(rng, 10, 86_400, 5)), c20["tau"], c20["r_delta"])
    lo, hi = ev["any"]["per_day_95ci"]
    # the Gumbel law is conservative for near-Gaussian tails (maxima converge to it slowly): fewer alarms
    # than the target, but within an order of magnitude of it
    assert 20 / 10 < ev["any"]["per_day"] <= 20 * 1.3, ev["any"]
    assert lo <= 20
    assert ev["hours"] == pytest.approx(240.0)


def test_pick_a_calibration_or_refuse_with_the_list():
    vals = {"calibrations": {"1": {"false_alarms_per_day": 1.0}, "0.1": {"false_alarms_per_day": 0.1}},
            "default": "1"}
    assert L.pick(vals, None)[0] == "1"
    assert L.pick(vals, 0.1)[0] == "0.1"
    with pytest.raises(ValueError, match=r"saved: 0.1, 1"):
        L.pick(vals, 5.0)
