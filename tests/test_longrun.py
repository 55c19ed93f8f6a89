"""The long-run study's statistics: calibration for a rate per day, counting false alarms, intervals."""
import numpy as np
import pytest

from kkl_fdi import longrun as L


def test_spec_errors_name_the_parameter():
    with pytest.raises(ValueError, match="^hours_eval:"):
        L.LongRunSpec(hours_eval=0).validate()
    with pytest.raises(ValueError, match="^default_per_day:"):
        L.LongRunSpec(targets_per_day=[1.0], default_per_day=2.0).validate()
    with pytest.raises(ValueError, match="^targets_per_day:"):
        L.LongRunSpec(targets_per_day=[1.0, -1.0]).validate()
    with pytest.raises(ValueError, match="^gumbel_s:"):
        L.LongRunSpec(gumbel_s=120.0, block_s=60.0).validate()
    with pytest.raises(ValueError, match="^tail_s:"):
        L.LongRunSpec(hours_calib=0.05, calib_record_hours=0.05, tail_s=60.0).validate()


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


def test_spec_refuses_bad_cusum_drifts():
    for bad in ([], [1.0, -1.0], [2.0, 1.0], [1.0, float("nan")], 1.0):
        with pytest.raises(ValueError, match="^cusum_drifts:"):
            L.LongRunSpec(cusum_drifts=bad).validate()


def _cusum_maxima(rng, n_bins, nu, excursion, n_rec=2):
    """Per-second maxima of a standardised CUSUM g ← max(0, g + u − ν) on white N(0, 1) noise u whose mean
    rises by ``excursion`` for one minute in every ten (a slow local bias of the residual)."""
    from kkl_fdi.utils import lindley
    n = 133                                  # samples per second, as the detector's
    u = rng.standard_normal((n_bins * n, n_rec))
    t = np.arange(n_bins * n) / n
    u += excursion * ((t % 600) < 60)[:, None]
    g = lindley(u - nu, 0.0)
    return g.reshape(n_bins, n, n_rec).max(axis=1).T[:, :, None]          # (records, bins, 1)


def test_tail_check_refuses_heavy_tails_and_added_up_excursions():
    """The GEV shape of block maxima: a bounded (ξ = −0.2) sample passes, a Fréchet (ξ = +0.3) one does not; a
    CUSUM on white noise has maxima near the Gumbel law (ξ ≈ 0), and one whose drift lies below slow
    excursions of the mean adds them up: its maxima are far heavier-tailed."""
    from scipy.stats import genextreme
    rng = np.random.default_rng(1)
    assert L.tail_check(genextreme.rvs(0.2, size=400, random_state=rng))["holds"]
    heavy = L.tail_check(genextreme.rvs(-0.3, size=400, random_state=rng))
    assert not heavy["holds"] and heavy["xi"] == pytest.approx(0.3, abs=0.12)
    white = L.tail_check(L.block_maxima(_cusum_maxima(rng, 7200, 1.0, 0.0), 60)[:, 0])
    added = L.tail_check(L.block_maxima(_cusum_maxima(rng, 7200, 1.0, 1.0), 60)[:, 0])
    assert abs(white["xi"]) < 0.2 and not added["holds"] and added["xi"] > 0.6
    for bad in (np.ones(3), np.r_[np.ones(9), np.nan]):
        with pytest.raises(ValueError, match="^maxima:"):
            L.tail_check(bad)
    flat = L.tail_check(np.zeros(50))          # a CUSUM that never rose: nothing to fit, and it does not hold
    assert flat["degenerate"] and not flat["holds"]


def test_drift_is_chosen_per_sensor_on_the_calibration_records():
    """choose_drift takes, per sensor, the smallest candidate drift whose maxima are light-tailed: sensor 1
    keeps the smallest, sensor 2 (heavy-tailed at the small drift) takes the next, sensor 3 (heavy at both)
    the largest, marked as not holding; chosen_g picks each sensor's statistic."""
    from scipy.stats import genextreme
    rng = np.random.default_rng(2)
    shapes = [(0.2, 0.2), (-0.4, 0.2), (-0.4, -0.4)]           # scipy's c = −ξ, per sensor and candidate
    G = np.stack([np.stack([genextreme.rvs(c, size=(2, 300), random_state=rng) for c in cs], axis=-1)
                  for cs in shapes], axis=2)                      # (B, bins, n_y = 3, D = 2)
    part = {"g_nu_max": G, "cusum": {"drifts": [1.0, 3.0]}, "grid": {"bin_s": 1.0}}
    spec = L.LongRunSpec(max_s=1.0, tail_s=1.0, cusum_drifts=[1.0, 3.0])
    ch = L.choose_drift(part, spec)
    assert ch["drift"] == [1.0, 3.0, 3.0] and ch["holds"] == [True, True, False]
    g = L.chosen_g(part, ch["index"])
    assert np.array_equal(g[..., 0], G[..., 0, 0]) and np.array_equal(g[..., 1], G[..., 1, 1])
    # a CUSUM that never rises at the large drift (flat maxima): the last candidate whose maxima vary, not it
    G2 = G.copy()
    G2[:, :, 2, 1] = 0.0
    ch = L.choose_drift({**part, "g_nu_max": G2}, spec)
    assert ch["drift"][2] == 1.0 and not ch["holds"][2]
    G2[:, :, 2, 0] = 0.0                      # and at none: refused, naming the sensor
    with pytest.raises(ValueError, match="cusum_drifts: the CUSUM of sensor 3 never rises"):
        L.choose_drift({**part, "g_nu_max": G2}, spec)


def _decisions(rows):
    import pandas as pd
    out = []
    for method, n_ok, n_bad, n_fa in rows:          # n_ok isolated right, n_bad missed, n_fa of 10 fault-free
        out += [{"method": method, "kind": "bias", "sensor": 1, "isolated": 1, "detected": True}] * n_ok
        out += [{"method": method, "kind": "bias", "sensor": 1, "isolated": 0, "detected": False}] * n_bad
        out += [{"method": method, "kind": "none", "sensor": 0, "isolated": 0, "detected": k < n_fa}
                for k in range(10)]
    d = pd.DataFrame(out)
    return d.assign(multiplier=1.0, run=range(len(d)), fa=d["detected"] & (d["kind"] == "none"))


def test_default_method_is_ranked_on_what_detect_runs():
    """With the cost decisions (the daily thresholds on the benchmark's records), the default is ranked on them,
    not on the benchmark's own thresholds; a method whose daily rate misses its target does not qualify."""
    bench = _decisions([("geometry", 9, 1, 0), ("geometry-cusum-r", 5, 5, 0)])       # paper better here
    cost = _decisions([("long-run, 1 per day", 4, 6, 0), ("CUSUM, 1 per day", 8, 2, 0)])
    labels = {"paper": "long-run, 1 per day", "cusum-r": "CUSUM, 1 per day"}
    one = {"per_day": 1.0, "per_day_95ci": [0.02, 5.6]}
    ok = {"paper": one, "cusum-r": one}
    assert L.choose_method(bench, "b", ok, 1.0)["default"] == "paper"
    m = L.choose_method(bench, "b", ok, 1.0, cost=cost, cost_labels=labels)
    assert m["default"] == "cusum-r" and m["ranked_on"] == "cost"
    assert m["rates"]["cusum-r"]["isolation"] == pytest.approx(0.8)
    assert m["rates"]["cusum-r"]["benchmark_isolation"] == pytest.approx(0.5)
    bad = {**ok, "cusum-r": {"per_day": 14.0, "per_day_95ci": [8.0, 25.0]}}
    assert L.choose_method(bench, "b", bad, 1.0, cost=cost, cost_labels=labels)["default"] == "paper"
    with pytest.raises(ValueError, match="^cost: no decisions"):
        L.choose_method(bench, "b", ok, 1.0, cost=cost, cost_labels={**labels, "cusum-r": "nowhere"})


def test_starts_raise_the_cusum_thresholds_and_the_validation_is_counted_again():
    """with_start raises each h_i to the largest g_i over the starts where that is higher, keeps the daily
    fit's h_i beside, and recounts the validation with the raised h_i (fewer alarms, never more)."""
    rng = np.random.default_rng(3)
    g_nu = rng.uniform(0.0, 2.0, (2, 600, 2, 2)).astype(np.float32)
    g_nu[0, 100, 1, 1] = 9.0                                    # one excursion on sensor 2 at the chosen drift
    evalp = {"g_nu_max": g_nu, "timing": {"record_s": 600.0}}
    cu = {"drift_choice": {"index": [0, 1]},
          "calibration": {"1": {"false_alarms_per_day": 1.0, "h": [5.0, 5.0]}},
          "validation": {"1": {"alarms": 99}}}
    out = L.with_start(cu, np.array([[4.0, 3.0], [4.5, 9.5]]), evalp)
    c = out["calibration"]["1"]
    assert c["h"] == [5.0, 9.5] and c["h_daily"] == [5.0, 5.0] and c["h_start"] == [4.5, 9.5]
    assert out["validation"]["1"]["alarms"] == 0 and out["starts"]["records"] == 2
    low = L.with_start(cu, np.array([[1.0, 1.0]]), evalp)
    assert low["calibration"]["1"]["h"] == [5.0, 5.0] and low["validation"]["1"]["alarms"] >= 1


def test_obtain_loads_a_study_saved_for_these_settings_and_refuses_another_in_the_build(tmp_path, monkeypatch):
    """obtain loads the saved summary, validation part and cost table when the summary's spec, observer weights
    and cost sizes are the ones asked for (it computes nothing then); inside the book's workflow another
    setting is refused, naming the key that differs and the job that makes the study."""
    from types import SimpleNamespace

    import pandas as pd

    from kkl_fdi.artifacts import MissingArtifactError, atomic_write_json
    from kkl_fdi.layout import longrun_cost_path, longrun_summary_path
    spec = L.LongRunSpec()
    obs = SimpleNamespace(config=lambda: {"weights_sha256": "w1", "variant": "v"}, meta={"dt": 0.0075})
    arrays = {k: np.zeros((1, 4, 5), np.float32) for k in L.ARRAYS}
    L.save_part({"part": "eval", **arrays, "timing": {}, "grid": {}, "dt": 0.0075, "cusum": None},
                L.part_stem(tmp_path, "eval"), spec, obs.config())
    saved = {"spec": spec.to_dict(), "observer": obs.config(), "cost": {"seeds": 2, "fault_free": 3, "seconds": 1.5}}
    atomic_write_json(longrun_summary_path(tmp_path), saved)
    pd.DataFrame({"run": [0, 1]}).to_csv(longrun_cost_path(tmp_path), index=False)

    def computed(*args, **kwargs):
        raise AssertionError("obtain computed a study that is saved")
    monkeypatch.setattr(L.study, "run_parts", computed)
    s, ev, dec = L.obtain(tmp_path, obs, tmp_path / "obs", spec, 2, 3)
    assert s == saved and ev["part"] == "eval" and ev["r_max"].shape == (1, 4, 5) and list(dec["run"]) == [0, 1]
    monkeypatch.setenv("KKL_FDI_BUILD", "1")
    assert L.obtain(tmp_path, obs, tmp_path / "obs", spec, 2, 3)[0] == saved
    with pytest.raises(MissingArtifactError, match=r"^long-run study under .*cost\.seeds \(expected 4, found 2\).*"
                                                   r"long_main_gather"):
        L.obtain(tmp_path, obs, tmp_path / "obs", spec, 4, 3)
    other = SimpleNamespace(config=lambda: {"weights_sha256": "w2"}, meta=obs.meta)
    with pytest.raises(MissingArtifactError, match=r"^long-run study under .*observer\.weights_sha256"):
        L.obtain(tmp_path, other, tmp_path / "obs", spec, 2, 3)
    with pytest.raises(MissingArtifactError, match=r"^long-run study under .*spec\.hours_eval"):
        L.obtain(tmp_path, obs, tmp_path / "obs", L.LongRunSpec(hours_eval=12.0), 2, 3)
