"""The detector (:mod:`kkl_fdi.fdi`): one decision rule, driven on a whole record, in blocks and online;
bad, frozen and lost readings; the CUSUM on r_i; the front door from a saved observer."""

import numpy as np
import pytest

from kkl_fdi import ObserverDesign, kuramoto
from kkl_fdi.data import generate
from kkl_fdi.faults import Fault
from kkl_fdi.fdi import Detector, frozen_mask, lost_mask, run_lengths, score_case
from kkl_fdi.scenario import simulate_case


def test_detection_fires_on_step_not_on_clean(model):
    path, obs = model
    det = Detector.from_thresholds(obs, path)
    clean = simulate_case(obs.system, [], sigma=0.0, seed=5, t_end=8.0, dt=obs.meta["dt"])
    assert det.run(clean["t"], clean["y"]).detection_time is None
    faulty = simulate_case(obs.system, [Fault("bias", 2, onset=4.0, magnitude=3.0)], sigma=0.0,
                           seed=5, t_end=8.0, dt=obs.meta["dt"])
    res = det.run(faulty["t"], faulty["y"])
    assert res.detection_time is not None and 4.0 <= res.detection_time < 4.1
    assert 2 in res.isolation_times and res.isolation_times[2] == pytest.approx(4.0, abs=0.02)
    sc = score_case(res, {2: 4.0})
    assert sc["sensors"][2]["isolated_at_onset"] and sc["detection_delay"] < 0.1


def test_online_equals_whole_record_and_nan(model):
    path, obs = model
    det = Detector.from_thresholds(obs, path)
    faults = [Fault("bias", 1, onset=3.0), Fault("bias", 5, onset=6.0)]
    sim = simulate_case(obs.system, faults, sigma=0.02, seed=3, t_end=8.0,
                        dt=obs.meta["dt"])
    full = det.run(sim["t"], sim["y"])
    on = det.online(obs.meta["dt"])
    steps = [on.step(tk, yk) for tk, yk in zip(sim["t"], sim["y"])]
    np.testing.assert_allclose(np.stack([s.r for s in steps]), full.r, atol=1e-4)
    assert np.array_equal(np.array([s.detected for s in steps]), full.detected)
    assert np.array_equal(np.stack([s.isolated for s in steps]), full.isolated)
    assert on.summary() == full.summary()
    # a NaN sample: flagged, held, never poisons the state
    on2 = det.online(obs.meta["dt"])
    for k, (tk, yk) in enumerate(zip(sim["t"][:300], sim["y"][:300])):
        yk = yk.copy()
        if k == 150:
            yk[:] = np.nan
        s = on2.step(tk, yk)
        if k == 150:
            assert s.missing
        assert np.all(np.isfinite(s.r))
    assert np.all(np.isfinite(on2.obs.z))


def test_blocks_give_the_decisions_of_the_whole_record(model):
    """A record fed in blocks of any size (filter state and decisions carried across) decides exactly
    as the whole record at once."""
    path, obs = model
    det = Detector.from_thresholds(obs, path)
    sim = simulate_case(obs.system, [Fault("bias", 2, onset=4.0), Fault("failure", 4, onset=6.0)],
                        sigma=0.02, seed=5, t_end=8.0, dt=obs.meta["dt"])
    t, y = sim["t"], sim["y"]
    full = det.run(t, y)
    for size in (1000, 333, 7):
        edges = list(range(0, t.size, size)) + [t.size]
        parts = list(det.run_chunks((t[a:b], y[a:b]) for a, b in zip(edges[:-1], edges[1:])))
        np.testing.assert_allclose(np.concatenate([p.y_hat for p in parts]), full.y_hat, rtol=0, atol=1e-6)
        assert np.array_equal(np.concatenate([p.detected for p in parts]), full.detected)
        assert np.array_equal(np.concatenate([p.isolated for p in parts]), full.isolated)
    st = det.state()
    list(det.run_chunks([(t[:500], y[:500]), (t[500:], y[500:])], st))
    assert {k: v for k, v in st.summary().items()} == full.summary()
    with pytest.raises(ValueError, match="^t: block starts"):
        list(det.run_chunks([(t[:500], y[:500]), (t[501:], y[501:])]))


@pytest.mark.parametrize("bad", [1e308, np.inf, -np.inf])
def test_an_invalid_reading_is_a_fault_of_its_sensor_not_poison(model, bad):
    """One absurd reading (a sentinel, a bit flip, an overflow) is detected and isolated to its sensor at
    once; it never enters the filter, the state stays finite, and a real fault later is still caught.
    The whole-record form and the online form agree."""
    path, obs = model
    det = Detector.from_thresholds(obs, path)
    sim = simulate_case(obs.system, [Fault("bias", 5, onset=6.0, magnitude=1.0)], sigma=0.02, seed=7,
                        t_end=8.0, dt=obs.meta["dt"])
    t, y = sim["t"], sim["y"].copy()
    k = int(np.searchsorted(t, 2.0))
    y[k, 2] = bad
    full = det.run(t, y)
    assert full.invalid[k, 2] and full.invalid.sum() == 1
    assert full.detected[k] and full.isolated[k, 2]
    assert full.invalid_times == {3: float(t[k])} and full.isolation_times[3] <= float(t[k])
    assert np.all(np.isfinite(full.r)) and np.all(np.isfinite(full.y_hat))
    clean = det.run(t, sim["y"])                                        # the same record without the bad reading
    after = t > t[k] + 0.5
    np.testing.assert_allclose(full.r[after], clean.r[after], atol=1e-3)  # its effect is gone within 0.5 s
    assert np.array_equal(full.detected[after], clean.detected[after])
    assert (full.r[(t >= 6.0) & (t < 6.1), 4] > det.tau[4]).any()      # and the real fault later is still seen
    on = det.online(obs.meta["dt"])
    steps = [on.step(tk, yk) for tk, yk in zip(t, y)]
    assert np.array_equal(np.array([s.detected for s in steps]), full.detected)
    assert np.array_equal(np.stack([s.isolated for s in steps]), full.isolated)
    assert on.summary() == full.summary()


def test_missing_readings_are_held_counted_and_not_alarms(model):
    path, obs = model
    det = Detector.from_thresholds(obs, path)
    sim = simulate_case(obs.system, [], sigma=0.02, seed=8, t_end=6.0, dt=obs.meta["dt"])
    t, y = sim["t"], sim["y"].copy()
    y[300, 1] = np.nan
    y[301:305, :] = np.nan
    clean = det.run(t, sim["y"])
    res = det.run(t, y)
    assert res.summary()["samples_with_missing_readings"] == 5 and not res.invalid.any()
    assert np.all(np.isfinite(res.r)) and res.y[300, 1] == y[299, 1]      # held
    assert res.detection_time == clean.detection_time
    on = det.online(obs.meta["dt"])
    steps = [on.step(tk, yk) for tk, yk in zip(t, y)]
    assert np.array_equal(np.stack([s.isolated for s in steps]), res.isolated)
    assert on.summary() == res.summary()
    y[0, 3] = np.nan
    with pytest.raises(ValueError, match="^y: sensor 4 has no valid reading"):
        det.run(t, y)


def test_cusum_detector_is_the_same_whole_in_blocks_and_online(cusum_model):
    from kkl_fdi.fdi import lindley
    from kkl_fdi.thresholds import load_thresholds
    d, obs, summ, _ = cusum_model
    cu = load_thresholds(d, "daily")["cusum"]
    h1, h01 = cu["calibrations"]["1"]["h"], cu["calibrations"]["0.1"]["h"]
    assert all(a < b for a, b in zip(h1, h01))            # fewer false alarms need higher thresholds
    det = Detector(obs, np.inf, np.inf, 1.0, cusum={**{k: cu[k] for k in ("mu", "sd", "drift")}, "h": h1})
    sim = simulate_case(obs.system, [Fault("bias", 2, onset=4.0, magnitude=3.0)], sigma=0.02, seed=3,
                        t_end=8.0, dt=obs.meta["dt"])
    whole = det.run(sim["t"], sim["y"])
    e = (whole.r - np.asarray(cu["mu"])) / np.asarray(cu["sd"]) - cu["drift"]
    live = sim["t"] >= 1.0
    np.testing.assert_allclose(whole.g[live], lindley(e[live], 0.0), atol=1e-9)
    assert np.all(whole.g[~live] == 0)
    assert whole.detection_time is not None and whole.detection_time >= 4.0 and 2 in whole.isolation_times
    st = det.state()
    blocks = list(det.run_chunks([(sim["t"][i:i + 97], sim["y"][i:i + 97]) for i in range(0, sim["t"].size, 97)], st))
    np.testing.assert_allclose(np.concatenate([b.g for b in blocks]), whole.g, atol=1e-9)
    assert st.detection_time == whole.detection_time and st.isolation_times == whole.isolation_times
    on = det.online(obs.meta["dt"])
    steps = [on.step(tk, yk) for tk, yk in zip(sim["t"], sim["y"])]
    assert on.detection_time == whole.detection_time and on.isolation_times == whole.isolation_times
    np.testing.assert_allclose(np.stack([s.g for s in steps]), whole.g, atol=1e-3)
    with pytest.raises(ValueError, match="^cusum: sd"):
        Detector(obs, np.inf, np.inf, 1.0, cusum={"mu": 0.0, "sd": 0.0, "drift": 1.0, "h": 1.0})


def test_cusum_drift_is_one_number_or_one_per_sensor():
    from kkl_fdi.fdi import check_cusum
    c = check_cusum({"mu": 0.0, "sd": 1.0, "drift": [1.0, 1.5, 2.0], "h": 5.0}, 3)
    assert c["drift"].tolist() == [1.0, 1.5, 2.0]
    assert check_cusum({"mu": 0.0, "sd": 1.0, "drift": 1.0, "h": 5.0}, 3)["drift"].tolist() == [1.0] * 3
    for bad in ([1.0, 2.0], -1.0, float("nan"), float("inf"), "x", None):
        with pytest.raises(ValueError, match="^cusum: drift"):
            check_cusum({"mu": 0.0, "sd": 1.0, "drift": bad, "h": 5.0}, 3)


def test_frozen_mask_counts_exact_repeats_across_blocks():
    y = np.array([[0.1, 1.0], [0.2, 1.0], [0.2, 1.0], [0.2, 1.0], [0.3, np.nan], [0.3, np.nan]])
    m, run = frozen_mask(y, 3)
    assert m[:, 0].tolist() == [False, False, False, True, False, False]     # the third 0.2 in a row
    assert m[:, 1].tolist() == [False, False, True, True, False, False]      # NaN equals nothing
    m1, r1 = frozen_mask(y[:2], 3)
    m2, r2 = frozen_mask(y[2:], 3, last=y[1], run=r1)                          # a stream goes on
    assert np.array_equal(np.concatenate([m1, m2]), m) and np.array_equal(r2, run)


def test_a_frozen_sensor_is_detected_and_isolated_in_every_form(model):
    """Detector(frozen=N): a stuck reading (exactly repeated), which the thresholds may miss, is a fault of
    its sensor at the N-th repeat, in a whole record, in blocks and online alike; off by default."""
    path, obs = model
    sim = simulate_case(obs.system, [], sigma=0.02, seed=3, t_end=8.0, dt=obs.meta["dt"])
    t, y = sim["t"], sim["y"].copy()
    k0 = int(np.searchsorted(t, 5.0))
    y[k0:, 2] = y[k0 - 1, 2]                   # sensor 3 stuck at its last reading from 5 s
    assert Detector.from_thresholds(obs, path).run(t, y).summary()["frozen"] == {}
    det = Detector.from_thresholds(obs, path)
    det.frozen = 50
    res = det.run(t, y)
    assert res.frozen_times == {3: pytest.approx(t[k0 + 48])}                # readings k0 − 1 … k0 + 48: 50
    assert res.isolation_times[3] <= t[k0 + 48] and res.detection_time <= t[k0 + 48]
    blocks = [(t[i:i + 97], y[i:i + 97]) for i in range(0, t.size, 97)]
    state = det.state()
    parts = list(det.run_chunks(blocks, state))
    assert np.array_equal(np.concatenate([p.frozen for p in parts]), res.frozen)
    assert state.summary() == res.summary()
    on = det.online(obs.meta["dt"])
    steps = [on.step(tk, yk) for tk, yk in zip(t, y)]
    assert np.array_equal(np.stack([s.frozen for s in steps]), res.frozen)
    assert on.summary() == res.summary()
    with pytest.raises(ValueError, match="^frozen:"):
        Detector(obs, 1.0, 1.0, frozen=1)


def test_run_lengths_and_lost_mask_go_on_across_blocks():
    """The run length of a condition (shared by the frozen and the lost checks) and the lost mask: a sensor
    is lost at its N-th missing reading in a row, and stays lost while the run lasts; a stream cut into
    blocks anywhere gives the mask and the run of the whole."""
    runs, run = run_lengths(np.array([[True], [True], [False], [True]]), run=[3])
    assert runs[:, 0].tolist() == [4, 5, 0, 1] and run.tolist() == [1]      # the carry counts the leading run
    nan = np.nan
    y = np.array([[0.1, nan], [nan, nan], [nan, nan], [nan, 1.0], [0.2, nan], [nan, nan], [nan, np.inf]])
    m, run = lost_mask(y, 2)
    assert m[:, 0].tolist() == [False, False, True, True, False, False, True]
    assert m[:, 1].tolist() == [False, True, True, False, False, True, False]   # inf is a reading, not missing
    assert run.tolist() == [2, 0]
    assert np.array_equal(lost_mask(y, 1)[0], np.isnan(y)) and not lost_mask(y, 4)[0].any()
    for k in range(1, len(y)):
        m1, r1 = lost_mask(y[:k], 2)
        m2, r2 = lost_mask(y[k:], 2, run=r1)
        assert np.array_equal(np.concatenate([m1, m2]), m) and np.array_equal(r2, run), k
    z = np.array([[0.1, 1.0], [0.2, 1.0], [0.2, 1.0], [0.2, 1.0], [0.3, nan], [0.3, nan], [0.3, 2.0]])
    fm, frun = frozen_mask(z, 3)
    for k in range(1, len(z)):                                  # the frozen check, on the shared code
        m1, r1 = frozen_mask(z[:k], 3)
        m2, r2 = frozen_mask(z[k:], 3, last=z[k - 1], run=r1)
        assert np.array_equal(np.concatenate([m1, m2]), fm) and np.array_equal(r2, frun), k


def test_a_lost_sensor_is_detected_and_isolated_in_every_form(model):
    """Detector(lost=N): a sensor whose reading is missing N times in a row is a fault of that sensor at the
    N-th missing reading, in a whole record, in blocks (the run carried across them) and online alike; a
    shorter gap is only held and counted; off by default."""
    path, obs = model
    sim = simulate_case(obs.system, [], sigma=0.02, seed=3, t_end=8.0, dt=obs.meta["dt"])
    t, y = sim["t"], sim["y"].copy()
    k0 = int(np.searchsorted(t, 5.0))
    y[k0:k0 + 200, 1] = np.nan                 # sensor 2 missing for 200 readings from 5 s
    y[k0 + 10:k0 + 30, 3] = np.nan             # sensor 4 missing for 20: a gap, held
    off = Detector.from_thresholds(obs, path).run(t, y)
    assert off.summary()["lost"] == {} and not off.lost.any()
    det = Detector.from_thresholds(obs, path)
    det.lost = 50
    res = det.run(t, y)
    assert res.lost_times == {2: t[k0 + 49]}                                 # readings k0 … k0 + 49: 50
    assert np.flatnonzero(res.lost[:, 1]).tolist() == list(range(k0 + 49, k0 + 200)) and not res.lost[:, 3].any()
    assert res.detected[k0 + 49] and res.isolated[k0 + 49:k0 + 200, 1].all()
    assert res.isolation_times[2] <= t[k0 + 49] and res.detection_time <= t[k0 + 49]
    assert res.summary()["lost"] == {"2": t[k0 + 49]} and res.summary()["samples_with_missing_readings"] == 200
    assert list(res.summary()) == ["detected_at", "isolated", "invalid", "frozen", "lost",
                                   "samples_with_missing_readings", "samples"]
    for size in (97, 37):                      # blocks shorter than the run too
        state = det.state()
        parts = list(det.run_chunks([(t[i:i + size], y[i:i + size]) for i in range(0, t.size, size)], state))
        assert np.array_equal(np.concatenate([p.lost for p in parts]), res.lost)
        assert np.array_equal(np.concatenate([p.isolated for p in parts]), res.isolated)
        assert state.summary() == res.summary()
    on = det.online(obs.meta["dt"])
    steps = [on.step(tk, yk) for tk, yk in zip(t, y)]
    assert np.array_equal(np.stack([s.lost for s in steps]), res.lost)
    assert np.array_equal(np.stack([s.isolated for s in steps]), res.isolated)
    assert on.summary() == res.summary()
    det.lost = 1                               # every missing reading
    assert det.run(t, y).lost_times == {2: t[k0], 4: t[k0 + 10]}
    for bad in (-1, 2.5):
        with pytest.raises(ValueError, match="^lost:"):
            Detector(obs, 1.0, 1.0, lost=bad)


def test_noisy_twins_and_false_alarm_fractions():
    """The twins share the dataset's initial conditions and grid and differ only by the noise seed; the
    false-alarm fractions count runs with any crossing and samples over the threshold."""
    from kkl_fdi.fdi import false_alarm_fractions, noisy_twins
    system, design = kuramoto(), ObserverDesign(10, 5)
    ds = generate(system, design, 2, 1, t_end=2.0, n_samples=201, burn_in=0.5)
    a, b = noisy_twins(system, design, ds, [7, 8], 0.02)
    for tw in (a, b):
        assert np.array_equal(tw.x0, ds.x0) and np.array_equal(tw.t, ds.t)
        assert tw.config["sigma_v"] == tw.config["sigma_w"] == 0.02
    again = noisy_twins(system, design, ds, [7], 0.02)[0]
    assert np.array_equal(again.y, a.y) and not np.array_equal(a.y, b.y)
    same = generate(system, design, 2, 1, t_end=2.0, n_samples=201, burn_in=0.5, sigma_w=0.02, sigma_v=0.02,
                    noise_seed=7, x0=ds.x0)
    assert np.array_equal(same.y, a.y)
    r = np.zeros((4, 5, 2))
    r[0, 3, 1] = 2.0                      # one crossing, in run 0, sensor 2
    r[1, 0, 0] = 2.0                      # one crossing in run 1, before the mask
    assert false_alarm_fractions(r, 1.0) == (0.5, 2 / 40)
    m = np.arange(5) >= 1
    assert false_alarm_fractions(r, [1.0, 1.0], m) == (0.25, 1 / 32)
    assert false_alarm_fractions(r, [1.0, 3.0], m) == (0.0, 0.0)   # a threshold per sensor


def test_the_rule_decides_every_driver_the_same_way(model):
    """Detector.decide, the one rule: r_i > τ_i at decided samples alarms, r̃_i > r_Δ isolates where r̃ has a
    previous residual, a flagged reading alarms and isolates whatever the thresholds; the CUSUM's g_i > h_i
    does both."""
    _, obs = model
    det = Detector(obs, [1.0] * 5, 10.0, t_start=1.0)
    r = np.zeros((3, 5))
    r[:, 0] = 2.0                                  # over τ_1 at every sample
    dr = np.zeros((3, 5))
    dr[:, 1] = 20.0                                # over r_Δ at every sample
    live = np.array([False, True, True])
    flagged = np.zeros((3, 5), bool)
    flagged[0, 4] = True
    alarm, detected, iso = det.decide(r, dr, live, flagged, dr_valid=np.array([True, False, True]))
    assert detected.tolist() == [True, True, True]
    assert alarm[:, 0].tolist() == [False, True, True] and alarm[0, 4] and not alarm[1:, 4].any()
    assert iso[:, 1].tolist() == [False, False, True] and iso[0, 4]
    cus = Detector(obs, np.inf, np.inf, 1.0, cusum={"mu": 0.0, "sd": 1.0, "drift": 0.5, "h": 3.0})
    g = np.array([[0.0] * 5, [4.0] + [0.0] * 4])
    alarm, detected, iso = cus.decide(r[:2], dr[:2], live[:2], flagged[:2], g=g)
    assert detected.tolist() == [True, True] and (alarm == iso).all() and iso[1, 0] and not iso[0, 0]


def test_from_saved_carries_its_calibration_and_starts_when_it_was_fitted(daily_model, tmp_path):
    """The front door: the daily thresholds apply from the time they were fitted from (the long-run spec's
    t_start, recorded in the file), not from notebook 05's t_c; refusals name the parameter."""
    import json
    import shutil

    from kkl_fdi.thresholds import thresholds_path
    d, obs, summ, _ = daily_model
    det = Detector.from_saved(d)
    assert det.method == "paper" and det.calibration.per_day == 1.0
    assert det.calibration.text.startswith("long-run: 1 false alarm(s) per day")
    assert det.values["tau"] == summ["calibration"]["calibrations"]["1"]["tau"]
    other = tmp_path / "later"
    shutil.copytree(d, other)
    p = thresholds_path(other, "daily")
    doc = json.loads(p.read_text())
    doc["config"]["spec"]["t_start"] = 2.5          # fitted from 2.5 s on; notebook 05's t_c stays 1 s
    p.write_text(json.dumps(doc))
    assert Detector.from_saved(other).t_start == 2.5
    assert Detector.from_saved(other, detection="tau_empirical").t_start == 1.0      # the 30-s calibration's t_c
    for kw, name in (({"method": "kalman"}, "method"), ({"false_alarms_per_day": 0.0}, "false_alarms_per_day"),
                     ({"false_alarms_per_day": 3.0}, "false_alarms_per_day"),
                     ({"method": "cusum-r", "detection": "tau"}, "detection"),
                     ({"false_alarms_per_day": 1.0, "isolation": "r_delta"}, "false_alarms_per_day"),
                     ({"detection": "tau_nowhere"}, "detection")):
        with pytest.raises(ValueError, match=f"^{name}:"):
            Detector.from_saved(d, **kw)
    with pytest.raises(ValueError, match="^model_dir:"):
        Detector.from_saved(tmp_path / "nowhere")
