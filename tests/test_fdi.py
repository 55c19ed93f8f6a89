import io
import json

import numpy as np
import pytest

from kkl_fdi import KKLObserver, ObserverDesign, kuramoto, thresholds
from kkl_fdi.cli import main
from kkl_fdi.data import generate
from kkl_fdi.faults import FIG2_CASES, Fault, apply, make_faults
from kkl_fdi.fdi import Detector, frozen_mask, lost_mask, run_lengths, score_case
from kkl_fdi.scenario import simulate_case
from kkl_fdi.training import train

T_GRID = np.arange(0, 3000) * 0.01


def test_bias_and_failure_shapes():
    z = Fault("bias", 2, onset=5.0, magnitude=0.7).zeta(T_GRID)
    assert np.all(z[T_GRID < 5] == 0) and np.all(z[T_GRID >= 5] == 0.7)
    phi = Fault("failure", 1, onset=10.0).phi(T_GRID)
    assert np.all(phi[T_GRID < 10] == 1) and np.all(phi[T_GRID >= 10] == 0)


def test_sigmoid_is_continuous_zero_at_onset_and_reaches_magnitude():
    f = Fault("sigmoid", 1, onset=5.0, magnitude=2.0, rate=2.0)
    z = f.zeta(T_GRID)
    assert np.all(z[T_GRID <= 5.0] == 0)
    assert np.max(np.abs(np.diff(z))) < 0.02          # no jump anywhere
    assert z[-1] == pytest.approx(2.0, rel=1e-3)
    assert np.all(np.diff(z[T_GRID >= 5]) >= -1e-12)  # monotone


def test_the_field_kinds_follow_their_definitions():
    y = np.stack([np.linspace(0.0, 30.0, T_GRID.size), np.cos(T_GRID)], axis=-1)   # (T, 2): a drifting phase
    k5 = int(np.searchsorted(T_GRID, 5.0))
    stuck, _, _ = apply(T_GRID, y, [{"kind": "stuck", "sensor": 1, "onset": 5.0}])
    assert np.allclose(stuck[k5:, 0], y[k5 - 1, 0], rtol=0, atol=1e-12) and np.array_equal(stuck[:k5], y[:k5])
    assert np.array_equal(stuck[:, 1], y[:, 1])
    gain, _, _ = apply(T_GRID, y, [{"kind": "gain", "sensor": 1, "onset": 5.0, "magnitude": 0.2}])
    assert np.allclose(gain[k5:, 0] - y[k5 - 1, 0], 1.2 * (y[k5:, 0] - y[k5 - 1, 0]))
    drift = Fault("drift", 1, onset=5.0, magnitude=0.05).zeta(T_GRID)
    assert np.all(drift[:k5] == 0) and drift[-1] == pytest.approx(0.05 * (T_GRID[-1] - 5.0))
    inter = Fault("intermittent", 1, onset=5.0, magnitude=0.5, frequency=0.5).zeta(T_GRID)
    on_s = T_GRID[inter > 0] - 5.0
    assert set(np.unique(inter)) == {0.0, 0.5} and np.all((on_s % 2.0) < 1.0) and on_s.min() == pytest.approx(0.0)
    with pytest.raises(ValueError, match="^y:"):
        Fault("stuck", 1).zeta(T_GRID)
    with pytest.raises(ValueError, match="^magnitude:"):
        Fault("stuck", 1, magnitude=0.3)
    with pytest.raises(ValueError, match="^magnitude:"):
        Fault("gain", 1, magnitude=-1.5)


@pytest.mark.parametrize("kind", ["noise", "sinusoid"])
def test_growing_amplitude(kind):
    f = Fault(kind, 3, onset=5.0, magnitude=5.0, rate=0.1, frequency=1.0, seed=1)
    z = f.zeta(T_GRID)
    assert np.all(z[T_GRID < 5] == 0)
    stat = np.std if kind == "noise" else (lambda a: np.abs(a).max())
    early = stat(z[(T_GRID >= 5) & (T_GRID < 7)])
    late = stat(z[(T_GRID >= 20)])
    assert early < 1.2 and 4.0 < late < 6.0     # amplitude grows from 0 to 5 over 1/rate = 10 s
    if kind == "sinusoid":
        assert late == pytest.approx(5.0, rel=1e-3)


def test_faults_compose_and_validate():
    t = T_GRID
    y0 = np.ones((t.size, 5))
    y, phi, zeta = apply(t, y0, make_faults(FIG2_CASES["b"]["faults"]))
    assert np.all(y[t < 5] == 1)
    assert np.all(y[(t >= 5), 0] == 2) and np.all(y[(t >= 5) & (t < 15), 4] == 1) and np.all(y[t >= 15, 4] == 2)
    y, *_ = apply(t, y0, [Fault("failure", 4, onset=10.0)])
    assert np.all(y[t >= 10, 3] == 0) and np.all(y[:, 2] == 1)
    for kw, name in ((dict(kind="spike", sensor=1), "kind"), (dict(kind="bias", sensor=0), "sensor"),
                     (dict(kind="sigmoid", sensor=1, rate=0), "rate"),
                     (dict(kind="bias", sensor=1, onset=-1), "onset")):
        with pytest.raises(ValueError, match=name):
            Fault(**kw)
    with pytest.raises(ValueError, match="sensor"):
        apply(t, y0, [Fault("bias", 6)])


@pytest.fixture(scope="module")
def model(tmp_path_factory):
    """A small trained observer with thresholds calibrated on one clean run."""
    d = tmp_path_factory.mktemp("model")
    system, design = kuramoto(), ObserverDesign(10, 5)
    ds = generate(system, design, 3, 1, t_end=8.0, n_samples=1067, burn_in=1.0)
    T, Ts, *_ = train(system, design, ds, "geometry", epochs=3, hidden=32, layers=2, pde_batch=32,
                      progress=False, seed=0)
    obs = KKLObserver(system, design, "geometry", T, Ts, {"dt": ds.dt})
    obs.save(d / "obs")
    clean = simulate_case(system, [], sigma=0.0, seed=5, t_end=8.0, dt=ds.dt)
    r = np.abs(clean["y"] - obs.estimate(clean["t"], clean["y"]).y_hat)[clean["t"] >= 1.0]
    tau = (3 * r.max(0) + 0.05).tolist()
    dr = np.abs(np.diff(r, axis=0)).max() / ds.dt
    thresholds.save_thresholds(d / "obs", "detection", {"tau_empirical": tau, "tau_printed": tau, "tau": tau}, {})
    thresholds.save_thresholds(d / "obs", "isolation", {"r_delta": 3 * dr + 5.0, "r_delta_paper": 3 * dr + 5.0,
                                                    "t_c": 1.0}, {})
    return d / "obs", obs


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


def _write(path, text):
    path.write_text(text)
    return path


def test_cli_round_trip(model, tmp_path, capsys):
    path, obs = model
    out_in, out = tmp_path / "in.csv", tmp_path / "out.csv"
    assert main(["simulate", "--case", "a", "-o", str(out_in), "--model", str(path), "--t-end", "12",
                 "--sigma", "0", "--seed", "5"]) == 0
    capsys.readouterr()
    assert main(["detect", str(out_in), "-o", str(out), "--model", str(path)]) == 0
    res = json.loads(capsys.readouterr().out)
    assert res["detected_at"] is not None and res["detected_at"] >= 10.0
    assert "4" in res["isolated"]
    header = out.read_text().splitlines()[0].split(",")
    assert header == ["t"] + [f"r{i}" for i in range(1, 6)] + [f"dr{i}" for i in range(1, 6)] + ["detected"] + \
        [f"{k}{i}" for k in ("isolated", "missing", "invalid") for i in range(1, 6)]
    # blocks of any size give the same file
    out2 = tmp_path / "out2.csv"
    assert main(["detect", str(out_in), "-o", str(out2), "--model", str(path), "--block", "77"]) == 0
    assert json.loads(capsys.readouterr().out) == res
    a, b = np.loadtxt(out, delimiter=",", skiprows=1), np.loadtxt(out2, delimiter=",", skiprows=1)
    assert np.array_equal(a[:, 11:], b[:, 11:])                                  # the decisions, exactly
    np.testing.assert_allclose(a[:, :11], b[:, :11], rtol=0, atol=1e-6)          # residuals, to float32 rounding
    capsys.readouterr()
    assert main(["simulate", "--fault", "kind=bias,sensor=2,onset=5,magnitude=2", "-o", str(out_in),
                 "--model", str(path), "--t-end", "8"]) == 0
    assert json.loads(capsys.readouterr().out)["description"] == "bias of 2 on sensor 2 from 5 s"
    for bad in ("0", "1", "-5"):
        assert main(["detect", str(out_in), "-o", str(tmp_path / "o3.csv"), "--model", str(path), "--block", bad]) == 2
        assert "--block" in capsys.readouterr().err and not (tmp_path / "o3.csv").exists()


@pytest.mark.parametrize("content,msg", [
    ("", "empty"),
    ("t,y1,y2,y3,y4\n0,1,2,3,4\n", "missing column"),
    ("t,y1,y2,y3,y4,y5,y6\n0,1,2,3,4,5,6\n", "unexpected column"),
    ("t,y1,y2,y3,y4,y5\n0,1,2,3,4,5\n0.0075019,1,abc,3,4,5\n", "not a number"),
    ("t,y1,y2,y3,y4,y5\n0,1,2,3,4,5\n0,1,2,3,4,5\n", "increasing"),
    ("t,y1,y2,y3,y4,y5\n0,1,2,3,4,5\n0.01,1,2,3,4,5\n", "spacing"),
])
def test_cli_errors(model, tmp_path, capsys, content, msg):
    path, _ = model
    out = tmp_path / "out.csv"
    assert main(["detect", str(_write(tmp_path / "in.csv", content)), "-o", str(out), "--model", str(path)]) == 2
    err = capsys.readouterr().err
    assert msg in err and err.count("\n") == 1 and "INPUT" in err
    assert not out.exists()


def test_cli_model_without_thresholds(model, tmp_path, capsys):
    path, obs = model
    bare = tmp_path / "bare"
    obs.save(bare)
    src = _write(tmp_path / "in.csv", "t,y1,y2,y3,y4,y5\n0,1,2,3,4,5\n")
    assert main(["detect", str(src), "-o", str(tmp_path / "o.csv"), "--model", str(bare)]) == 2
    assert "thresholds" in capsys.readouterr().err
    assert not (tmp_path / "o.csv").exists()
    assert main(["simulate", "--case", "z", "-o", str(tmp_path / "x.csv"), "--model", str(path)]) == 2
    bad_fault = ["simulate", "--fault", "kind=bias,sensor=one", "-o", str(tmp_path / "x.csv"), "--model", str(path)]
    assert main(bad_fault) == 2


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
    with pytest.raises(ValueError, match="sensor 4 has no valid reading"):
        det.run(t, y)


def _garbage_csv(path, obs, tmp_path, capsys):
    """A simulated record with a sentinel, an infinity, a NaN and an empty field in it."""
    src = tmp_path / "clean.csv"
    assert main(["simulate", "--fault", "kind=bias,sensor=5,onset=6,magnitude=1", "-o", str(src), "--model", str(path),
                 "--t-end", "8", "--seed", "2"]) == 0
    capsys.readouterr()
    lines = src.read_text().splitlines()
    def put(k, col, val):
        f = lines[k].split(",")
        f[col] = val
        lines[k] = ",".join(f)
    put(300, 3, "1e308")        # sensor 3 at sample 300: absurd
    put(400, 1, "inf")          # sensor 1: infinite
    put(410, 2, "-inf")         # sensor 2
    put(500, 4, "nan")          # sensor 4: missing
    put(501, 4, "")             # sensor 4: missing (an empty field)
    bad = tmp_path / "garbage.csv"
    bad.write_text("\n".join(lines) + "\n")
    return bad, lines


def test_cli_garbage_readings_are_faults_not_poison(model, tmp_path, capsys):
    path, obs = model
    bad, lines = _garbage_csv(path, obs, tmp_path, capsys)
    out = tmp_path / "out.csv"
    assert main(["detect", str(bad), "-o", str(out), "--model", str(path), "--block", "128"]) == 0
    summ = json.loads(capsys.readouterr().out)
    t = [float(line.split(",")[0]) for line in lines[1:]]
    assert summ["invalid"] == {"1": t[399], "2": t[409], "3": t[299]}
    assert summ["samples_with_missing_readings"] == 2
    rows = np.loadtxt(out, delimiter=",", skiprows=1)
    assert np.all(np.isfinite(rows)) and rows[299, 1 + 10 + 1 + 2] == 1          # isolated3 at that sample
    assert rows[(rows[:, 0] >= 6.0) & (rows[:, 0] < 6.1), 11].any()               # the bias at 6 s still detected


def test_cli_stream_on_stdin(model, tmp_path, capsys):
    """`kkl-fdi detect -` as it would run behind a pipe: JSON lines as alarms happen, the summary at the end,
    the same decisions as the file; a malformed line stops it with exit status 2 after what it wrote."""
    import subprocess
    import sys
    path, obs = model
    bad, lines = _garbage_csv(path, obs, tmp_path, capsys)
    assert main(["detect", str(bad), "-o", str(tmp_path / "o.csv"), "--model", str(path)]) == 0
    whole = json.loads(capsys.readouterr().out)
    cmd = [sys.executable, "-m", "kkl_fdi.cli", "detect", "-", "--model", str(path)]
    p = subprocess.run(cmd, input="\n".join(lines) + "\n", capture_output=True, text=True)
    assert p.returncode == 0, p.stderr
    events = [json.loads(x) for x in p.stdout.splitlines()]
    assert events[-1]["event"] == "summary"
    summ = {k: v for k, v in events[-1].items() if k != "event"}
    assert summ == whole
    assert {e["sensor"] for e in events if e["event"] == "invalid"} == {1, 2, 3}
    assert any(e["event"] == "detected" for e in events)
    broken = lines[:600] + ["7.5,1,2,oops,4,5"] + lines[600:]
    p = subprocess.run(cmd, input="\n".join(broken) + "\n", capture_output=True, text=True)
    assert p.returncode == 2 and p.stderr.count("\n") == 1 and "<stdin> line 601, column y3" in p.stderr
    assert any(json.loads(x)["event"] == "invalid" for x in p.stdout.splitlines())   # alarms already written stay


def test_cli_stream_interrupted_prints_what_it_saw(model, tmp_path, capsys):
    import signal
    import subprocess
    import sys
    import time
    path, obs = model
    src = tmp_path / "in.csv"
    assert main(["simulate", "--fault", "kind=bias,sensor=2,onset=2", "-o", str(src), "--model", str(path),
                 "--t-end", "4"]) == 0
    capsys.readouterr()
    lines = src.read_text().splitlines()
    # started with SIGINT ignored, as a shell starts a background job: the stream still answers it
    p = subprocess.Popen([sys.executable, "-m", "kkl_fdi.cli", "detect", "-", "--model", str(path)],
                         stdin=subprocess.PIPE, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
                         preexec_fn=lambda: signal.signal(signal.SIGINT, signal.SIG_IGN))
    p.stdin.write("\n".join(lines[:301]) + "\n")   # 300 samples, past the onset at 2 s
    p.stdin.flush()
    import select
    first = ""
    t0 = time.monotonic()
    while '"detected"' not in first and time.monotonic() - t0 < 120:   # it has read up to the fault
        if select.select([p.stdout], [], [], 1.0)[0]:
            first = p.stdout.readline()
    assert '"detected"' in first, "no detection event"
    time.sleep(0.5)                           # it has read the rest; the stream stays open, as a live one does
    p.send_signal(signal.SIGINT)
    out, err = p.communicate(timeout=30)
    assert p.returncode == 130, err
    last = json.loads(out.splitlines()[-1])
    assert last["event"] == "summary" and last["stopped"] == "interrupted" and last["samples"] == 300
    assert last["method"] == "paper" and "thresholds" in last            # named as at the end of the input


def test_cli_simulate_into_a_pipe_to_detect(model, tmp_path):
    """The README's pipe, `kkl-fdi simulate ... -o - | kkl-fdi detect -`."""
    import subprocess
    import sys
    path, _ = model
    cli = [sys.executable, "-m", "kkl_fdi.cli"]
    sim = subprocess.Popen(cli + ["simulate", "--fault", "kind=bias,sensor=2,onset=3,magnitude=1", "-o", "-",
                                  "--model", str(path), "--t-end", "5"], stdout=subprocess.PIPE)
    det = subprocess.run(cli + ["detect", "-", "--model", str(path)], stdin=sim.stdout, capture_output=True,
                         text=True)
    sim.wait()
    assert sim.returncode == 0 and det.returncode == 0, det.stderr
    events = [json.loads(x) for x in det.stdout.splitlines()]
    assert events[-1]["event"] == "summary" and events[-1]["samples"] == 667
    assert any(e["event"] == "detected" for e in events)


# ------------------------------------------------------------------------------ long runs (notebook 10)
def _tiny_long_spec():
    from kkl_fdi.longrun import LongRunSpec
    return LongRunSpec(hours_calib=120 / 3600, calib_record_hours=60 / 3600, hours_eval=60 / 3600,
                       record_hours=60 / 3600, block_s=20.0, max_s=1.0, gumbel_s=5.0,
                       tail_s=5.0).validate()


def test_long_run_in_blocks_keeps_the_maxima_of_a_whole_record_run(model):
    """run_part decides its records block by block; its per-second maxima are those of one whole-record
    run of the same record, and its error is that of the observer on it."""
    from kkl_fdi import longrun as L
    from kkl_fdi.utils import wrap
    _, obs = model
    spec, dt = _tiny_long_spec(), obs.meta["dt"]
    part = L.run_part(obs, spec, "eval", dt)
    blocks = list(L.simulate_blocks(obs.system, spec, "eval", dt))
    t = np.concatenate([b[0] for b in blocks])
    x = np.concatenate([b[1] for b in blocks], axis=1)[0]
    y = np.concatenate([b[2] for b in blocks], axis=1)[0]
    whole = Detector(obs, np.inf, np.inf, spec.t_start).run(t, y)
    g = L.grid(spec, dt, "eval")
    n = (t.size // g["n_bin"]) * g["n_bin"]
    r = np.where((t >= spec.t_start)[:, None], whole.r, 0.0)[:n]
    want = r.reshape(-1, g["n_bin"], 5).max(1)
    np.testing.assert_allclose(part["r_max"][0], want, rtol=1e-5, atol=1e-6)
    assert part["r_max"].shape == (1, n // g["n_bin"], 5) and part["t_bin"][-1] == pytest.approx(t[n - 1])
    un = [j for j in range(10) if j not in obs.system.measured]
    S = g["n_block"]
    e = wrap(whole.x_hat[1:S + 1, un] - x[1:S + 1, un])  # the second block's error (block 0 has t = 0 too)
    e2 = wrap(whole.x_hat[S + 1:2 * S + 1, un] - x[S + 1:2 * S + 1, un])
    assert part["err_rmse"][0, 1] == pytest.approx(float(np.sqrt(np.mean(e2 ** 2))), rel=1e-6)
    assert np.isfinite(e).all()


@pytest.fixture(scope="module")
def daily_model(model, tmp_path_factory):
    """A copy of the model with a long-run calibration (the whole of notebook 10's computation, tiny)."""
    import shutil

    from kkl_fdi import longrun as L
    path, obs = model
    root = tmp_path_factory.mktemp("long")
    d = root / "obs"
    shutil.copytree(path, d)
    summ, ev, dec = L.obtain(root, obs, d, _tiny_long_spec(), cost_seeds=1, cost_fault_free=2)
    return d, obs, summ, dec


def test_long_run_study_saves_calibrations_with_their_target_and_rate(daily_model):
    from kkl_fdi.thresholds import load_thresholds
    d, obs, summ, dec = daily_model
    vals = load_thresholds(d, "daily")
    assert vals["default"] == "1"
    assert sorted(c["false_alarms_per_day"] for c in vals["calibrations"].values()) == [0.1, 1.0, 10.0]
    c1, c01 = vals["calibrations"]["1"], vals["calibrations"]["0.1"]
    assert all(a < b for a, b in zip(c1["tau"], c01["tau"])) and c1["r_delta"] < c01["r_delta"]
    assert c1["validation_hours"] == pytest.approx(summ["eval_hours"]) and c1["measured_per_day_95ci"][1] > 0
    # the cost table ran every setting on the same records
    assert dec.groupby("method")["run"].apply(lambda r: tuple(sorted(r))).nunique() == 1
    assert len(dec["method"].unique()) == 4


def _bias_record(model_dir, tmp_path, capsys):
    """An input CSV (a bias of 3 on sensor 2 at 5 s, noise-free) made by the CLI, and an output path."""
    src = tmp_path / "in.csv"
    assert main(["simulate", "--fault", "kind=bias,sensor=2,onset=5,magnitude=3", "-o", str(src),
                 "--model", str(model_dir), "--t-end", "8", "--sigma", "0"]) == 0
    capsys.readouterr()
    return src, tmp_path / "o.csv"


def test_cli_false_alarms_per_day_picks_a_calibration_or_refuses(daily_model, model, tmp_path, capsys):
    d, obs, summ, _ = daily_model
    src, out = _bias_record(d, tmp_path, capsys)
    assert main(["detect", str(src), "-o", str(out), "--model", str(d)]) == 0
    res = json.loads(capsys.readouterr().out)
    assert res["thresholds"].startswith("long-run: 1 false alarm(s) per day")
    assert main(["detect", str(src), "-o", str(out), "--model", str(d), "--false-alarms-per-day", "0.1"]) == 0
    assert json.loads(capsys.readouterr().out)["thresholds"].startswith("long-run: 0.1 false alarm")
    assert main(["detect", str(src), "-o", str(out), "--model", str(d), "--detection", "tau_empirical"]) == 0
    assert json.loads(capsys.readouterr().out)["thresholds"] == "30-s runs: tau_empirical, r_delta"
    out.unlink()
    for argv, msg in ((["--false-alarms-per-day", "3"], "saved: 0.1, 1, 10"),
                      (["--false-alarms-per-day", "1", "--detection", "tau"], "not both"),
                      (["--false-alarms-per-day", "-1"], "must be a number > 0")):
        assert main(["detect", str(src), "-o", str(out), "--model", str(d)] + argv) == 2
        err = capsys.readouterr().err
        assert msg in err and err.count("\n") == 1 and "--false-alarms-per-day" in err
        assert not out.exists()
    path, _ = model   # no long-run calibration there: refused with the list it has (none)
    assert main(["detect", str(src), "-o", str(out), "--model", str(path), "--false-alarms-per-day", "1"]) == 2
    assert "saved: none" in capsys.readouterr().err and not out.exists()


# ------------------------------------------------------------------------------ CUSUM and --method
@pytest.fixture(scope="module")
def cusum_model(model, tmp_path_factory):
    """A copy of the model with a tiny benchmark run (its calibration standardises the CUSUM, its results
    choose the default method) and a long-run calibration of both methods."""
    import shutil

    from kkl_fdi import benchmark as bm
    from kkl_fdi import longrun as L
    path, obs = model
    root = tmp_path_factory.mktemp("cusum")
    d = root / "obs"
    shutil.copytree(path, d)
    spec = bm.BenchmarkSpec(kinds=["bias"], magnitudes={"bias": [3.0]}, sensors=[1, 2], n_seeds=1, n_fault_free=2,
                            n_calib=2, t_end=8.0, onset_range=(3.0, 4.0), window=4.0, t_start=1.0,
                            methods=["geometry", "geometry-cusum-r"])
    dt = obs.meta["dt"]
    cal = bm.calibrate_run(obs.system, {"geometry": obs}, spec, dt)
    bm.save_calibration(cal, root / "benchmark" / "tiny" / "calibration.json", spec)
    res = bm.run_benchmark(obs.system, {"geometry": obs}, spec, dt, progress=False)
    bm.save_results(res, root / "benchmark", "tiny")
    summ, ev, dec = L.obtain(root, obs, d, _tiny_long_spec(), cost_seeds=1, cost_fault_free=2, bench="tiny")
    return d, obs, summ, dec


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


def test_long_run_cusum_drift_is_chosen_among_candidates_that_hold_the_detectors_own(cusum_model):
    """The long-run records carry the CUSUM at every candidate drift; at the benchmark's drift it is the
    detector's own g_i, and the drift saved for kkl-fdi detect is the one chosen per sensor."""
    from kkl_fdi import longrun as L
    from kkl_fdi.thresholds import load_thresholds
    d, obs, summ, _ = cusum_model
    ev = L.load_part(L.part_stem(d.parent, "eval"))
    nus = ev["cusum"]["drifts"]
    assert ev["g_nu_max"].shape == ev["g_max"].shape + (len(nus),)
    np.testing.assert_allclose(ev["g_nu_max"][..., nus.index(ev["cusum"]["drift"])], ev["g_max"], rtol=1e-5,
                               atol=1e-5)
    assert np.all(np.diff(ev["g_nu_max"], axis=-1) <= 1e-6)          # a larger drift never sums more
    ch = summ["cusum"]["drift_choice"]
    assert len(ch["drift"]) == obs.system.n_y and set(ch["drift"]) <= set(nus)
    assert load_thresholds(d, "daily")["cusum"]["drift"] == ch["drift"]


def test_cusum_drift_is_one_number_or_one_per_sensor():
    from kkl_fdi.fdi import check_cusum
    c = check_cusum({"mu": 0.0, "sd": 1.0, "drift": [1.0, 1.5, 2.0], "h": 5.0}, 3)
    assert c["drift"].tolist() == [1.0, 1.5, 2.0]
    assert check_cusum({"mu": 0.0, "sd": 1.0, "drift": 1.0, "h": 5.0}, 3)["drift"].tolist() == [1.0] * 3
    for bad in ([1.0, 2.0], -1.0, float("nan"), float("inf"), "x", None):
        with pytest.raises(ValueError, match="^cusum: drift"):
            check_cusum({"mu": 0.0, "sd": 1.0, "drift": bad, "h": 5.0}, 3)


def test_cli_method_default_choice_and_errors(cusum_model, model, tmp_path, capsys):
    from kkl_fdi.thresholds import load_thresholds, thresholds_path
    d, obs, summ, _ = cusum_model
    vals = load_thresholds(d, "daily")
    chosen = vals["method"]["default"]
    assert chosen in ("paper", "cusum-r") and set(vals["method"]["rates"]) == {"paper", "cusum-r"}
    src, out = _bias_record(d, tmp_path, capsys)
    assert main(["detect", str(src), "-o", str(out), "--model", str(d)]) == 0
    res = json.loads(capsys.readouterr().out)
    assert res["method"] == chosen and res["thresholds"].startswith("long-run: 1 false alarm(s) per day")
    for m, key in (("paper", "tau"), ("cusum-r", "h")):
        assert main(["detect", str(src), "-o", str(out), "--model", str(d), "--method", m]) == 0
        res = json.loads(capsys.readouterr().out)
        assert res["method"] == m and key in res["threshold_values"]
        assert res["detected_at"] is not None and (m == "paper" or "2" in res["isolated"])
    assert main(["detect", str(src), "-o", str(out), "--model", str(d), "--method", "cusum-r",
                 "--false-alarms-per-day", "0.1"]) == 0
    assert json.loads(capsys.readouterr().out)["threshold_values"]["h"] == vals["cusum"]["calibrations"]["0.1"]["h"]
    out.unlink()
    # thresholds saved for another observer (other weights) beside this one: refused
    import shutil
    other = tmp_path / "other"
    shutil.copytree(d, other)
    th = json.loads(thresholds_path(other, "daily").read_text())
    th["config"]["observer"]["weights_sha256"] = "0" * 64
    thresholds_path(other, "daily").write_text(json.dumps(th))
    broken = tmp_path / "broken"             # a CUSUM calibration with one drift too few: refused, named
    shutil.copytree(d, broken)
    th = json.loads(thresholds_path(broken, "daily").read_text())
    th["values"]["cusum"]["drift"] = th["values"]["cusum"]["drift"][:-1] if isinstance(
        th["values"]["cusum"]["drift"], list) else [1.0, 2.0]
    thresholds_path(broken, "daily").write_text(json.dumps(th))
    assert main(["detect", str(src), "-o", str(out), "--model", str(broken), "--method", "cusum-r"]) == 2
    err = capsys.readouterr().err
    assert "CUSUM calibration in" in err and "drift" in err and err.count("\n") == 1, err
    assert not out.exists()
    nowhere = str(tmp_path / "nowhere")     # the method is refused before the model folder is looked at
    for argv, msg in ((["--method", "kalman", "--model", nowhere], "--method: unknown method 'kalman'"),
                      (["--method", "cusum-r", "--model", str(model[0])], "no long-run CUSUM calibration"),
                      (["--method", "cusum-r", "--model", str(d), "--detection", "tau"], "belong to the paper's method"),
                      (["--method", "cusum-r", "--model", str(d), "--false-alarms-per-day", "3"], "saved: 0.1, 1, 10"),
                      (["--model", str(other)], "other weights")):
        assert main(["detect", str(src), "-o", str(out)] + argv) == 2
        err = capsys.readouterr().err
        assert msg in err and err.count("\n") == 1, err
        assert not out.exists()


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


def test_cli_flags_a_stuck_sensor_by_default(model, tmp_path, capsys):
    """The silent miss of a stuck sensor: kkl-fdi detect flags it as frozen by default; --frozen 0 turns the
    check off, and a bad --frozen is refused before the model is read."""
    path, obs = model
    src, out = tmp_path / "stuck.csv", tmp_path / "o.csv"
    assert main(["simulate", "--fault", "kind=stuck,sensor=3,onset=4", "-o", str(src), "--model", str(path),
                 "--t-end", "8"]) == 0
    capsys.readouterr()
    assert main(["detect", str(src), "-o", str(out), "--model", str(path), "--method", "paper"]) == 0
    got = json.loads(capsys.readouterr().out)
    assert "3" in got["frozen"] and 4.0 < got["frozen"]["3"] < 4.0 + 100 * obs.meta["dt"]
    assert got["isolated"]["3"] <= got["frozen"]["3"] and got["detected_at"] is not None
    assert main(["detect", str(src), "-o", str(out), "--model", str(path), "--frozen", "0"]) == 0
    assert json.loads(capsys.readouterr().out)["frozen"] == {}
    for bad in ("1", "-3"):
        assert main(["detect", str(src), "-o", str(out), "--model", str(tmp_path / "none"), "--frozen", bad]) == 2
        assert "--frozen" in capsys.readouterr().err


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


def _lost_record(obs, tmp_path, n_lost=2000):
    """A noise-free fault-free input CSV of 20 s, the same with its sensors all empty for the last ``n_lost``
    samples, the times of its samples (as written) and the first empty sample."""
    sim = simulate_case(obs.system, [], sigma=0.0, seed=5, t_end=20.0, dt=obs.meta["dt"])
    src = tmp_path / "clean.csv"
    buf = io.StringIO()
    np.savetxt(buf, np.column_stack([sim["t"], sim["y"]]), delimiter=",", fmt="%.12g")
    src.write_text("t,y1,y2,y3,y4,y5\n" + buf.getvalue())
    lines = src.read_text().splitlines()
    t = [float(line.split(",")[0]) for line in lines[1:]]
    k0 = len(t) - n_lost
    for k in range(k0, len(t)):
        lines[k + 1] = lines[k + 1].split(",")[0] + "," * 5
    bad = tmp_path / "lost.csv"
    bad.write_text("\n".join(lines) + "\n")
    return src, bad, t, k0


def test_cli_flags_a_record_it_could_not_use(model, tmp_path, capsys, monkeypatch):
    """The silent "no fault": sensors all missing for most of a record. kkl-fdi detect finds them lost by
    default (the file and the stream alike) and warns on stderr (both too); --lost 0 gives the old, silent decision
    but still the warning; a bad --lost is refused before the model is read."""
    import sys

    from kkl_fdi.cli import LOST_DEFAULT
    path, obs = model
    src, bad, t, k0 = _lost_record(obs, tmp_path)
    out = tmp_path / "o.csv"
    assert main(["detect", str(src), "-o", str(out), "--model", str(path), "--method", "paper"]) == 0
    clean = capsys.readouterr()
    assert json.loads(clean.out)["lost"] == {} and clean.err == ""         # no missing readings: no warning
    assert main(["detect", str(bad), "-o", str(out), "--model", str(path), "--method", "paper"]) == 0
    cap = capsys.readouterr()
    got = json.loads(cap.out)
    at = t[k0 + LOST_DEFAULT - 1]
    assert got["lost"] == {str(i): at for i in range(1, 6)} and got["samples_with_missing_readings"] == 2000
    assert got["detected_at"] is not None and got["detected_at"] <= at
    assert all(got["isolated"][str(i)] <= at for i in range(1, 6))
    share = 100 * 2000 / len(t)
    assert cap.err.count("\n") == 1 and cap.err.startswith("kkl-fdi: warning: ")
    assert f"2000 of {len(t)} samples ({share:.1f} %)" in cap.err and "lost sensor(s) 1, 2, 3, 4, 5" in cap.err
    rows = np.loadtxt(out, delimiter=",", skiprows=1)
    assert rows.shape[1] == 1 + 2 * 5 + 1 + 3 * 5                           # the per-sample CSV is unchanged
    assert main(["detect", str(bad), "-o", str(out), "--model", str(path), "--method", "paper", "--lost", "0"]) == 0
    cap = capsys.readouterr()
    old = json.loads(cap.out)
    assert old["lost"] == {} and old["detected_at"] is None and old["isolated"] == {}    # the silent "no fault"
    assert cap.err.startswith("kkl-fdi: warning: ") and "no sensor lost" in cap.err
    assert main(["detect", str(bad), "-o", str(out), "--model", str(path), "--method", "paper", "--lost", "1"]) == 0
    assert json.loads(capsys.readouterr().out)["lost"] == {str(i): t[k0] for i in range(1, 6)}
    # the stream: one "lost" event per sensor when it is lost, and the summary of the file
    monkeypatch.setattr(sys, "stdin", io.StringIO(bad.read_text()))
    assert main(["detect", "-", "--model", str(path), "--method", "paper"]) == 0
    cap = capsys.readouterr()
    events = [json.loads(x) for x in cap.out.splitlines()]
    assert cap.err.startswith("kkl-fdi: warning: ") and cap.err.count("\n") == 1      # the stream warns too
    assert [e for e in events if e["event"] == "lost"] == [{"event": "lost", "t": at, "sensor": i} for i in range(1, 6)]
    assert {k: v for k, v in events[-1].items() if k != "event"} == got
    assert main(["detect", str(bad), "-o", str(tmp_path / "n.csv"), "--model", str(tmp_path / "none"),
                 "--lost", "-1"]) == 2                              # refused before the (missing) model is read
    err = capsys.readouterr().err
    assert err.startswith("kkl-fdi: error: --lost:") and err.count("\n") == 1 and not (tmp_path / "n.csv").exists()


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
