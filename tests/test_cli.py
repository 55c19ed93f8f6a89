"""``kkl-fdi`` (:mod:`kkl_fdi.cli`): files and streams, errors as one line, the method and thresholds it
picks through the library's front door."""
import io
import json

import numpy as np
import pytest
from _models import bias_record, write_csv

from kkl_fdi.cli import main
from kkl_fdi.scenario import simulate_case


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
    ("t,y1,y2,y3,y4,y5\n" + "".join(f"{k / 100},1,2,3,4,5\n" for k in range(6)), "mean spacing 0.01 s"),
    ("t,y1,y2,y3,y4,y5\n0,1,2,3,4,5\n0.0075,1,2,3,4,5\n0.0225,1,2,3,4,5\n", "line 4: a gap of"),
])
def test_cli_errors(model, tmp_path, capsys, content, msg):
    path, _ = model
    out = tmp_path / "out.csv"
    assert main(["detect", str(write_csv(tmp_path / "in.csv", content)), "-o", str(out), "--model", str(path)]) == 2
    err = capsys.readouterr().err
    assert msg in err and err.count("\n") == 1 and "INPUT" in err
    assert not out.exists()


def test_cli_model_without_thresholds(model, tmp_path, capsys):
    path, obs = model
    bare = tmp_path / "bare"
    obs.save(bare)
    src = write_csv(tmp_path / "in.csv", "t,y1,y2,y3,y4,y5\n0,1,2,3,4,5\n")
    assert main(["detect", str(src), "-o", str(tmp_path / "o.csv"), "--model", str(bare)]) == 2
    assert "thresholds" in capsys.readouterr().err
    assert not (tmp_path / "o.csv").exists()
    assert main(["simulate", "--case", "z", "-o", str(tmp_path / "x.csv"), "--model", str(path)]) == 2
    bad_fault = ["simulate", "--fault", "kind=bias,sensor=one", "-o", str(tmp_path / "x.csv"), "--model", str(path)]
    assert main(bad_fault) == 2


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


def test_cli_false_alarms_per_day_picks_a_calibration_or_refuses(daily_model, model, tmp_path, capsys):
    d, obs, summ, _ = daily_model
    src, out = bias_record(d, tmp_path, capsys)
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


def test_cli_method_default_choice_and_errors(cusum_model, model, tmp_path, capsys):
    from kkl_fdi.thresholds import load_thresholds, thresholds_path
    d, obs, summ, _ = cusum_model
    vals = load_thresholds(d, "daily")
    chosen = vals["method"]["default"]
    assert chosen in ("paper", "cusum-r") and set(vals["method"]["rates"]) == {"paper", "cusum-r"}
    src, out = bias_record(d, tmp_path, capsys)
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
                      (["--method", "cusum-r", "--model", str(d), "--detection", "tau"], "belong to the paper"),
                      (["--method", "cusum-r", "--model", str(d), "--false-alarms-per-day", "3"], "saved: 0.1, 1, 10"),
                      (["--model", str(other)], "other weights")):
        assert main(["detect", str(src), "-o", str(out)] + argv) == 2
        err = capsys.readouterr().err
        assert msg in err and err.count("\n") == 1, err
        assert not out.exists()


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


def test_the_cli_does_not_depend_on_the_book():
    """``kkl-fdi detect`` reads a saved observer through the library's front door: importing the CLI pulls
    in nothing of the book's plumbing (kkl_fdi.book)."""
    import subprocess
    import sys
    code = "import sys, kkl_fdi.cli; print([m for m in sys.modules if m.startswith('kkl_fdi.book')])"
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True).stdout
    assert out.strip() == "[]", out


def test_cli_without_a_build_uses_the_shipped_observer_and_says_so(tmp_path, capsys, monkeypatch):
    """``pip install .`` then ``kkl-fdi detect FILE``: with no observer built, the observer shipped with the
    package decides, and a line on standard error says which one; a shipped file changed since it was
    shipped is refused, naming it, before any reading."""
    import shutil

    from kkl_fdi import cli
    monkeypatch.setenv("KKL_FDI_ARTIFACTS", str(tmp_path / "no-build"))
    rec, out = tmp_path / "a.csv", tmp_path / "out.csv"
    assert main(["simulate", "--case", "a", "-o", str(rec), "--t-end", "12", "--seed", "3"]) == 0
    capsys.readouterr()
    assert main(["detect", str(rec), "-o", str(out)]) == 0
    got = capsys.readouterr()
    assert "shipped with the package" in got.err and "geometry observer" in got.err
    res = json.loads(got.out)
    assert res["detected_at"] is not None and 10.0 <= res["detected_at"] < 10.5 and "4" in res["isolated"]
    info = cli.check_shipped(cli.shipped_observer())
    assert set(info["sha256"]) >= {"config.json", "weights.pt", "thresholds_detection.json"}
    damaged = tmp_path / "shipped"
    shutil.copytree(cli.shipped_observer(), damaged)
    with open(damaged / "weights.pt", "ab") as f:
        f.write(b"\0")
    monkeypatch.setattr(cli, "shipped_observer", lambda: damaged)
    assert main(["detect", str(rec), "-o", str(tmp_path / "o2.csv")]) == 2
    err = capsys.readouterr().err
    assert "weights.pt" in err and "changed since it was shipped" in err and not (tmp_path / "o2.csv").exists()


def test_the_cli_page_quick_start_is_what_the_commands_print(tmp_path, capsys, monkeypatch):
    """book/cli.md's quick start shows the first lines of ``kkl-fdi simulate --case a`` and what
    ``kkl-fdi detect`` prints for it with the shipped observer: both are rerun here and compared, the
    input to the digit and the summary's decisions to within 0.05 s."""
    import re
    from pathlib import Path
    page = (Path(__file__).resolve().parents[1] / "book" / "cli.md").read_text()
    quick = page.split("## Quick start", 1)[1].split("\n## ", 1)[0]
    shown_csv = re.search(r"```text\n(t,y1.*?)```", quick, re.S).group(1).strip().splitlines()
    shown = json.loads(re.search(r"```json\n(.*?)```", quick, re.S).group(1))
    monkeypatch.setenv("KKL_FDI_ARTIFACTS", str(tmp_path / "no-build"))
    monkeypatch.chdir(tmp_path)
    assert main(["simulate", "--case", "a", "-o", "case_a.csv"]) == 0
    assert (tmp_path / "case_a.csv").read_text().splitlines()[:len(shown_csv)] == shown_csv
    capsys.readouterr()
    assert main(["detect", "case_a.csv", "-o", "decisions.csv"]) == 0
    got = json.loads(capsys.readouterr().out)
    for key, value in shown.items():
        if isinstance(value, dict):
            assert set(got[key]) == set(value), key
            for s, t in value.items():
                assert abs(got[key][s] - t) < 0.05, (key, s)
        elif isinstance(value, float):
            assert abs(got[key] - value) < 0.05, key
        else:
            assert got[key] == value, key


def test_cli_refuses_an_output_it_cannot_write_before_any_compute(model, tmp_path, capsys, monkeypatch):
    import kkl_fdi.fdi as F
    path, _ = model
    src = write_csv(tmp_path / "in.csv", "t,y1,y2,y3,y4,y5\n0,1,2,3,4,5\n0.0075018754688672,1,2,3,4,5\n")
    monkeypatch.setattr(F.Detector, "process", lambda *a, **k: pytest.fail("detected before refusing"))
    for out, msg in ((tmp_path, "is a folder"), (src / "out.csv", "cannot write")):
        assert main(["detect", str(src), "-o", str(out), "--model", str(path)]) == 2
        err = capsys.readouterr().err
        assert "-o/--output" in err and msg in err and err.count("\n") == 1


@pytest.mark.parametrize("case, faulty, alarm_before", [("a", 4, 10.0), ("e", 3, 6.0)])
def test_isolate_by_model_names_the_faulty_sensor(tmp_path, capsys, case, faulty, alarm_before):
    """The Fig. 2 cases through the shipped observer: today's rule isolates healthy neighbours too; the hybrid's
    bank on the window of the first alarm names the faulty sensor only (case e's alarm comes 3.5 s after the
    observer settles, so its window starts there and is decided 7 s after it)."""
    from kkl_fdi.cli import shipped_observer
    src, out = tmp_path / "in.csv", tmp_path / "out.csv"
    model = str(shipped_observer())
    assert main(["simulate", "--case", case, "-o", str(src), "--model", model]) == 0
    capsys.readouterr()
    assert main(["detect", str(src), "-o", str(out), "--model", model, "--isolate-by-model"]) == 0
    res = json.loads(capsys.readouterr().out)
    m = res["model_isolation"]
    assert res["detected_at"] <= alarm_before and str(faulty) in res["isolated"]
    assert m["sensor"] == faulty and m["method"] == "hybrid-glr window" and m["alarm"] == res["detected_at"]
    assert m["window_from"] >= 2.0 and m["at"] == pytest.approx(max(m["alarm"] + 2.0, m["window_from"] + 7.0),
                                                                abs=0.01)
    assert max(m["evidence"], key=m["evidence"].get) == str(faulty)


def test_isolate_by_model_without_an_alarm_names_nothing(tmp_path, capsys):
    from kkl_fdi.cli import shipped_observer
    src, out = tmp_path / "in.csv", tmp_path / "out.csv"
    model = str(shipped_observer())
    from kkl_fdi.observer import KKLObserver
    obs = KKLObserver.load(model)
    rec = simulate_case(obs.system, [], sigma=0.02, seed=3, t_end=12.0, dt=float(obs.meta["dt"]))
    np.savetxt(src, np.column_stack([rec["t"], rec["y"]]), delimiter=",", header="t,y1,y2,y3,y4,y5", comments="")
    assert main(["detect", str(src), "-o", str(out), "--model", model, "--isolate-by-model"]) == 0
    res = json.loads(capsys.readouterr().out)
    assert res["detected_at"] is None and res["model_isolation"] is None


def test_isolate_by_model_is_refused_where_it_cannot_run(model, tmp_path, capsys, monkeypatch):
    from kkl_fdi.cli import shipped_observer
    path, obs = model
    src = tmp_path / "in.csv"
    assert main(["simulate", "--case", "a", "-o", str(src), "--model", str(path), "--t-end", "12"]) == 0
    capsys.readouterr()
    for args in (["--model", str(path)],                                     # no hybrid calibration there
                 ["--model", str(shipped_observer()), "--method", "hybrid-glr"]):
        assert main(["detect", str(src), "-o", str(tmp_path / "o.csv"), "--isolate-by-model", *args]) == 2
        assert capsys.readouterr().err.startswith("kkl-fdi: error: --isolate-by-model:")
        assert not (tmp_path / "o.csv").exists()
    monkeypatch.setattr("sys.stdin", io.StringIO("t,y1,y2,y3,y4,y5\n"))
    assert main(["detect", "-", "--model", str(shipped_observer()), "--isolate-by-model"]) == 2
    assert "--isolate-by-model" in capsys.readouterr().err


def test_isolate_by_model_leaves_a_flagged_sensors_alarm_to_the_detector(tmp_path, capsys):
    """Sensor 2's readings missing from 8 s (lost at the detector's count): that is the first alarm, the
    sensor's own, and its readings never enter a filter, so the model is not asked, and says why."""
    from kkl_fdi.cli import shipped_observer
    from kkl_fdi.observer import KKLObserver
    src, out = tmp_path / "in.csv", tmp_path / "out.csv"
    model = str(shipped_observer())
    obs = KKLObserver.load(model)
    rec = simulate_case(obs.system, [], sigma=0.02, seed=4, t_end=14.0, dt=float(obs.meta["dt"]))
    y = rec["y"].copy()
    y[rec["t"] > 8.0, 1] = np.nan
    np.savetxt(src, np.column_stack([rec["t"], y]), delimiter=",", header="t,y1,y2,y3,y4,y5", comments="")
    assert main(["detect", str(src), "-o", str(out), "--model", model, "--isolate-by-model"]) == 0
    res = json.loads(capsys.readouterr().out)
    m = res["model_isolation"]
    assert "2" in res["lost"] and res["detected_at"] == res["lost"]["2"]
    assert m["sensor"] is None and "sensor 2 (lost)" in m["note"]
