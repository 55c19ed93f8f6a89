"""The records that instruments write (:mod:`kkl_fdi.records`, ``kkl-fdi detect``): wrapped phases, time
stamps to the millisecond or on a clock that started late, a byte-order mark, Windows line endings,
spaces after the commas, Parquet; errors that name the line; the fast writer."""
import io
import json

import numpy as np
import pytest

from kkl_fdi import records as R
from kkl_fdi.cli import main
from kkl_fdi.utils import wrap

HEADER = "t,y1,y2,y3,y4,y5"


@pytest.fixture(scope="module")
def record(model, tmp_path_factory):
    """A 12-s record with a bias of 1 on sensor 4 from 8 s (σ = 0.02), its phases drifting over several
    turns: (observer folder, t, y)."""
    path, _ = model
    src = tmp_path_factory.mktemp("rec") / "in.csv"
    assert main(["simulate", "--fault", "kind=bias,sensor=4,onset=8,magnitude=1", "-o", str(src),
                 "--model", str(path), "--t-end", "12", "--seed", "3"]) == 0
    d = np.loadtxt(src, delimiter=",", skiprows=1)
    return path, d[:, 0], d[:, 1:]


def _write(path, t, y, tfmt="%.12g", yfmt="%.12g", sep=",", newline="\n", bom=False):
    rows = np.column_stack([t, y])
    buf = io.StringIO()
    np.savetxt(buf, rows, delimiter=sep, fmt=[tfmt] + [yfmt] * y.shape[1], newline=newline)
    path.write_text(("\ufeff" if bom else "") + HEADER + newline + buf.getvalue(), newline="")
    return path


def _detect(model_dir, src, tmp_path, capsys, *extra):
    out = tmp_path / (src.stem + ".out.csv")
    code = main(["detect", str(src), "-o", str(out), "--model", str(model_dir), *extra])
    cap = capsys.readouterr()
    return code, (json.loads(cap.out) if code == 0 else None), cap.err, out


def _decisions(out):
    a = np.loadtxt(out, delimiter=",", skiprows=1)
    return a[:, 11:]


def test_wrapped_phases_decide_as_the_continuous_record(record, tmp_path, capsys):
    path, t, y = record
    assert np.ptp(y, axis=0).max() > 2 * np.pi                 # the phases turn: the wrapped file has wraps
    c0, clean, _, o0 = _detect(path, _write(tmp_path / "clean.csv", t, y), tmp_path, capsys)
    c1, wrapped, err, o1 = _detect(path, _write(tmp_path / "wrapped.csv", t, wrap(y)), tmp_path, capsys)
    assert c0 == c1 == 0 and clean["detected_at"] is not None and "4" in clean["isolated"]
    assert sum(wrapped["unwrapped"]["wraps"].values()) > 0 and clean["unwrapped"]["wraps"] == {}
    assert wrapped["unwrapped"]["sensors"] == [1, 2, 3, 4, 5] and err == ""
    for key in ("detected_at", "isolated", "invalid", "frozen", "lost"):
        assert wrapped[key] == clean[key]
    assert np.array_equal(_decisions(o0), _decisions(o1))
    r0, r1 = (np.loadtxt(o, delimiter=",", skiprows=1)[:, 1:6] for o in (o0, o1))
    np.testing.assert_allclose(r1, r0, rtol=0, atol=1e-6)
    # without unwrapping, each wrap is a 2π step in y: the test above can fail
    _, raw, _, o2 = _detect(path, tmp_path / "wrapped.csv", tmp_path, capsys, "--no-unwrap")
    r2 = np.loadtxt(o2, delimiter=",", skiprows=1)[:, 1:6]
    assert raw["unwrapped"]["sensors"] == [] and np.abs(r2 - r0).max() > 1.0


def test_unwrapping_across_missing_readings_is_reported(record, tmp_path, capsys):
    path, t, y = record
    yw = wrap(y)
    yw[300:340, 1] = np.nan                                    # 40 missing readings of sensor 2
    src = _write(tmp_path / "gap.csv", t, yw)
    code, summ, err, _ = _detect(path, src, tmp_path, capsys, "--lost", "0")
    assert code == 0
    assert summ["unwrapped"]["across_gaps"] == {"2": {"gaps": 1, "longest_samples": 40}}
    assert "sensor 2 was unwrapped across 1 run" in err


@pytest.mark.parametrize("kind", ["ms", "late_clock", "jitter"])
def test_time_stamps_as_loggers_write_them(record, tmp_path, capsys, kind):
    path, t, y = record
    _, clean, _, o0 = _detect(path, _write(tmp_path / "clean.csv", t, y), tmp_path, capsys)
    if kind == "ms":                       # stamps to the millisecond: spacings of 7 and 8 ms
        tt, fmt = np.round(t, 3), "%.3f"
    elif kind == "late_clock":             # a clock that started at 1000 s, nine significant digits
        tt, fmt = 1000.0 + t, "%.9g"
    else:                                  # ±20 % of a spacing of jitter
        tt, fmt = t + 0.2 * (t[1] - t[0]) * np.random.default_rng(0).uniform(-1, 1, t.size), "%.12g"
    code, summ, err, o1 = _detect(path, _write(tmp_path / f"{kind}.csv", tt, y, tfmt=fmt), tmp_path, capsys)
    assert code == 0, err
    assert np.array_equal(_decisions(o0), _decisions(o1))
    written = np.loadtxt(tmp_path / f"{kind}.csv", delimiter=",", skiprows=1)[:, 0]
    assert summ["detected_at"] in set(written.tolist())                 # reported on the file's own stamps
    k = int(np.argmin(np.abs(t - clean["detected_at"])))
    assert summ["detected_at"] == pytest.approx(written[k], abs=1e-9)
    assert summ["isolated"].keys() == clean["isolated"].keys()
    np.testing.assert_allclose(np.loadtxt(o1, delimiter=",", skiprows=1)[:, 0], written, atol=1e-9)


def test_time_stamps_refused(record, tmp_path, capsys):
    path, t, y = record
    dt = t[1] - t[0]
    t_rate = np.arange(t.size) * 0.01                          # 100 Hz, the model needs about 133 Hz
    code, _, err, out = _detect(path, _write(tmp_path / "rate.csv", t_rate, y), tmp_path, capsys)
    assert code == 2 and "sampled at 100 Hz" in err and f"needs {1 / dt:.6g} Hz" in err and not out.exists()
    tg = t.copy()
    tg[500:] += 5 * dt                                        # five samples missing before line 502
    code, _, err, _ = _detect(path, _write(tmp_path / "gap.csv", tg, y), tmp_path, capsys)
    assert code == 2 and "line 502: a gap of" in err and "about 5 missing sample(s)" in err
    ts = t.copy()
    ts[[700, 701]] = ts[[701, 700]]                            # rows swapped (lines 702 and 703)
    code, _, err, _ = _detect(path, _write(tmp_path / "swap.csv", ts, y), tmp_path, capsys)
    assert code == 2 and "line 703: t must be strictly increasing" in err
    tj = t.copy()
    tj[900:] -= 0.6 * dt                                       # a spacing of 0.4·dt, before line 902
    code, _, err, _ = _detect(path, _write(tmp_path / "off.csv", tj, y), tmp_path, capsys)
    assert code == 2 and "line 902: sample spacing" in err and "jitter bound" in err


def test_bom_crlf_spaces_and_parquet(record, tmp_path, capsys):
    path, t, y = record
    _, clean, _, o0 = _detect(path, _write(tmp_path / "clean.csv", t, y), tmp_path, capsys)
    variants = {"bom": dict(bom=True), "crlf": dict(newline="\r\n"), "spaces": dict(sep=", ")}
    for name, kw in variants.items():
        code, summ, err, o1 = _detect(path, _write(tmp_path / f"{name}.csv", t, y, **kw), tmp_path, capsys)
        assert code == 0, (name, err)
        assert summ["isolated"] == clean["isolated"] and np.array_equal(_decisions(o0), _decisions(o1)), name
    pa = pytest.importorskip("pyarrow")
    import pyarrow.parquet as pq
    d = np.loadtxt(tmp_path / "clean.csv", delimiter=",", skiprows=1)
    table = pa.table({c: d[:, i] for i, c in enumerate(HEADER.split(","))})
    pq.write_table(table, tmp_path / "rec.parquet", row_group_size=333)
    code, summ, err, o1 = _detect(path, tmp_path / "rec.parquet", tmp_path, capsys)
    assert code == 0, err
    assert summ["isolated"] == clean["isolated"] and np.array_equal(_decisions(o0), _decisions(o1))
    pq.write_table(table.drop(["y3"]), tmp_path / "bad.parquet")
    code, _, err, _ = _detect(path, tmp_path / "bad.parquet", tmp_path, capsys)
    assert code == 2 and "missing column(s) ['y3']" in err


def test_a_malformed_line_deep_in_a_file_is_named_and_nothing_is_written(record, tmp_path, capsys):
    path, t, y = record
    n = 2 * R.BLOCK_LINES + 1234                              # beyond the first two blocks of the fast reader
    dt = t[1] - t[0]
    tt = np.arange(n) * dt
    yy = np.tile(y, (n // y.shape[0] + 1, 1))[:n]
    src = _write(tmp_path / "long.csv", tt, yy)
    lines = src.read_text().splitlines(keepends=True)
    bad = n - 10                                               # the data line's number in the file (1-based)
    lines[bad - 1] = lines[bad - 1].rstrip("\n") + ",7\n"
    src.write_text("".join(lines))
    out = tmp_path / "o.csv"
    out.write_text("kept")
    code = main(["detect", str(src), "-o", str(out), "--model", str(path)])
    err = capsys.readouterr().err
    assert code == 2 and f"line {bad}: expected 6 values, got 7" in err
    assert out.read_text() == "kept"                           # the old output is left as it was


def test_blank_lines_and_missing_fields_take_the_slow_path_with_the_same_values(tmp_path):
    text = HEADER + "\n0,1,2,3,4,5\n\n0.0075,1, ,3,nan,inf\n0.015,-1e300,2,3,4,5\n"
    src = tmp_path / "x.csv"
    src.write_text(text)
    (t, y, lines), = list(R.blocks(src, 5))
    assert t.tolist() == [0.0, 0.0075, 0.015] and [lines(i) for i in range(3)] == [2, 4, 5]
    assert np.isnan(y[1, 1]) and np.isnan(y[1, 3]) and np.isinf(y[1, 4]) and y[2, 0] == -1e300
    src.write_text(HEADER + "\n0,1,2,3,4,5\n0.0075,1,2,3,4,5\n")
    (t2, y2, lines2), = list(R.blocks(src, 5))
    assert [lines2(i) for i in range(2)] == [2, 3] and y2.tolist() == [[1, 2, 3, 4, 5]] * 2


@pytest.mark.parametrize("seed", [0, 1])
def test_unwrapper_in_blocks_equals_numpy_unwrap(seed):
    rng = np.random.default_rng(seed)
    y = np.cumsum(rng.normal(0.0, 0.4, (3000, 3)), axis=0) + rng.uniform(-3, 3, 3)
    u = R.Unwrapper([True, True, False])
    cuts = np.sort(rng.choice(np.arange(1, 3000), 12, replace=False))
    w = wrap(y)
    w[:, 2] = y[:, 2]
    out = np.vstack([u(b) for b in np.split(w, cuts)])
    np.testing.assert_allclose(out[:, :2], np.unwrap(w[:, :2], axis=0), atol=1e-12)
    assert np.array_equal(out[:, 2], y[:, 2])


def test_format_rows_round_trips_and_falls_back():
    rng = np.random.default_rng(0)
    f = rng.normal(size=(5000, 7)) * np.logspace(-4, 5, 7)
    f[:10, 0] = [0.0, -0.0, 1.5, -2.25, 1e-12, -1e-12, 0.9999999999, 1e9, -7.0, 123.000000001]
    b = rng.random((5000, 4)) < 0.3
    back = np.loadtxt(io.BytesIO(R.format_rows(f, b)), delimiter=",")
    np.testing.assert_allclose(back[:, :7], f, rtol=1e-14, atol=0.51 * 10.0 ** -R.DECIMALS)
    assert np.array_equal(back[:, 7:], b)
    assert R.format_rows(f[:3, :1], b[:3, :0]).decode().splitlines() == ["0", "0", "1.5"]
    g = f.copy()
    g[3, 2] = np.inf
    g[4, 1] = 1e300
    back = np.loadtxt(io.BytesIO(R.format_rows(g, b)), delimiter=",")
    assert np.isinf(back[3, 2]) and back[4, 1] == pytest.approx(1e300)


def test_one_sample_paths_equal_the_block_paths():
    """A live stream checks and unwraps one sample at a time (TimeGrid.one, Unwrapper.one): the same as the
    blocks of a file."""
    rng = np.random.default_rng(2)
    y = np.cumsum(rng.normal(0, 0.4, (3000, 3)), axis=0)
    w = wrap(y)
    w[100:130, 0] = np.nan
    w[500, 1] = np.inf
    u1, u2 = R.Unwrapper([True, True, False]), R.Unwrapper([True, True, False])
    a, b = u1(w), np.array([u2.one(r) for r in w])
    assert np.array_equal(np.isnan(a), np.isnan(b)) and np.nanmax(np.abs(a - b)) == 0
    assert u1.describe() == u2.describe() and u1.describe()["across_gaps"]["1"] == {"gaps": 1, "longest_samples": 30}
    dt = 0.0075
    t = 1000 + np.arange(3000) * dt + rng.uniform(-1, 1, 3000) * 1e-4
    g1, g2 = R.TimeGrid(dt, "x"), R.TimeGrid(dt, "x")
    assert np.array_equal(g1.check(t, lambda i: i + 2), [g2.one(v, k + 2) for k, v in enumerate(t)])
    assert g1.describe() == g2.describe()
    with pytest.raises(R.RecordError, match="line 7: a gap of"):
        g2.one(t[-1] + 3 * dt, 7)


def test_a_live_stream_reads_wrapped_millisecond_records_as_the_file_does(record, tmp_path, capsys):
    """``kkl-fdi detect -`` on the wrapped record stamped to the millisecond, with a byte-order mark: the
    summary of the clean file, on the stream's own stamps, and every alarm event at a stamp it read."""
    import subprocess
    import sys
    path, t, y = record
    _, clean, _, _ = _detect(path, _write(tmp_path / "clean.csv", t, y, tfmt="%.3f"), tmp_path, capsys)
    src = _write(tmp_path / "w.csv", np.round(t, 3), wrap(y), tfmt="%.3f", bom=True)
    p = subprocess.run([sys.executable, "-m", "kkl_fdi.cli", "detect", "-", "--model", str(path)],
                       input=src.read_text(), capture_output=True, text=True)
    assert p.returncode == 0, p.stderr
    events = [json.loads(x) for x in p.stdout.splitlines()]
    summ = events[-1]
    for key in ("detected_at", "isolated", "invalid", "frozen", "lost"):
        assert summ[key] == clean[key], key
    assert sum(summ["unwrapped"]["wraps"].values()) > 0
    stamps = set(np.round(t, 3).tolist())
    assert all(e["t"] in stamps for e in events[:-1]) and any(e["event"] == "detected" for e in events)


def test_a_terminal_sees_a_progress_bar_and_a_pipe_does_not(record, tmp_path):
    """With standard error on a terminal, ``detect`` on a file shows how much of it it has read (tqdm);
    redirected, standard error stays clean."""
    import fcntl
    import os
    import pty
    import struct
    import subprocess
    import sys
    import termios
    path, t, y = record
    src = _write(tmp_path / "in.csv", t, y)
    cmd = [sys.executable, "-m", "kkl_fdi.cli", "detect", str(src), "-o", str(tmp_path / "o.csv"), "--model",
           str(path)]
    leader, follower = pty.openpty()
    fcntl.ioctl(follower, termios.TIOCSWINSZ, struct.pack("HHHH", 24, 80, 0, 0))   # a terminal of 24 × 80
    p = subprocess.run(cmd, stdout=subprocess.PIPE, stderr=follower, timeout=120)
    os.close(follower)
    seen = b""
    try:
        while chunk := os.read(leader, 4096):
            seen += chunk
    except OSError:                         # the terminal's other end is closed: all of it was read
        pass
    os.close(leader)
    assert p.returncode == 0 and b"in.csv" in seen and b"%" in seen
    p = subprocess.run(cmd, capture_output=True, timeout=120)
    assert p.returncode == 0 and p.stderr == b""


def _reference_field(x: float) -> str:
    """One float as format_rows writes it, in plain Python: |x| rounded to 10⁻⁹ (as numpy rounds |x|·10⁹),
    the integer part, the point and the decimals up to the last non-zero one, a sign when not zero."""
    q = int(np.rint(abs(x) * 10 ** R.DECIMALS))
    ip, fp = divmod(q, 10 ** R.DECIMALS)
    dec = str(fp).rjust(R.DECIMALS, "0").rstrip("0")
    return ("-" if x < 0 and q else "") + str(ip) + ("." + dec if dec else "")


def test_format_rows_writes_every_field_as_a_plain_python_formatter_does():
    rng = np.random.default_rng(3)
    for n, a, b in ((1, 1, 0), (7, 3, 0), (400, 11, 16), (50, 2, 1)):
        f = rng.normal(size=(n, a)) * 10.0 ** rng.integers(-11, 9, (n, a))
        special = [0.0, -0.0, 1.5, -2.0, 4e-10, -6e-10, 0.9999999996, -0.99999999951, 100.0, 1.000000001,
                   999999999.4, 1e9, -123.45]   # all below 10¹⁰: no block falls back to %.9g
        f.flat[:min(f.size, len(special))] = special[:f.size]
        g = rng.random((n, b)) < 0.4
        lines = R.format_rows(f, g).decode().split("\n")
        assert lines[-1] == "" and len(lines) == n + 1
        for i in range(n):
            want = [_reference_field(x) for x in f[i]] + [str(int(v)) for v in g[i]]
            assert lines[i].split(",") == want, (i, lines[i])


def test_detect_writes_parquet_with_the_csvs_table_and_decisions(record, tmp_path, capsys):
    path, t, y = record
    pytest.importorskip("pyarrow")
    import pandas as pd
    src = _write(tmp_path / "clean.csv", t, y)
    code, summ_csv, _, o_csv = _detect(path, src, tmp_path, capsys, "--block", "500")
    out = tmp_path / "out.parquet"
    assert main(["detect", str(src), "-o", str(out), "--model", str(path), "--block", "500"]) == 0
    summ_pq = json.loads(capsys.readouterr().out)
    assert summ_pq == summ_csv and summ_csv["detected_at"] is not None
    a, b = pd.read_parquet(out), pd.read_csv(o_csv)
    assert list(a.columns) == list(b.columns) and len(a) == len(b) == t.size
    assert [str(x) for x in a.dtypes] == ["float64"] * 11 + ["bool"] * 16
    np.testing.assert_allclose(a.iloc[:, :11], b.iloc[:, :11], rtol=0, atol=0.51 * 10.0 ** -R.DECIMALS)
    assert np.array_equal(a.iloc[:, 11:].to_numpy(int), b.iloc[:, 11:].to_numpy())


def test_detect_refuses_parquet_output_without_pyarrow_before_any_compute(record, tmp_path, capsys, monkeypatch):
    import builtins
    path, t, y = record
    src = _write(tmp_path / "clean.csv", t, y)
    real_import = builtins.__import__

    def no_pyarrow(name, *args, **kw):
        if name.startswith("pyarrow"):
            raise ImportError(name)
        return real_import(name, *args, **kw)
    import kkl_fdi.fdi as F
    monkeypatch.setattr(builtins, "__import__", no_pyarrow)
    monkeypatch.setattr(F.Detector, "process", lambda *a, **k: pytest.fail("detected before refusing"))
    out = tmp_path / "out.parquet"
    assert main(["detect", str(src), "-o", str(out), "--model", str(path)]) == 2
    err = capsys.readouterr().err
    assert "-o/--output" in err and "pyarrow" in err and err.count("\n") == 1 and not out.exists()


def test_a_block_that_fails_to_be_written_leaves_no_output(record, tmp_path, capsys, monkeypatch):
    path, t, y = record
    src = _write(tmp_path / "clean.csv", t, y)
    calls = []

    def failing(floats, flags, real=R.format_rows):
        calls.append(floats.shape[0])
        if len(calls) == 3:
            raise OSError("No space left on device")
        return real(floats, flags)
    monkeypatch.setattr(R, "format_rows", failing)
    out = tmp_path / "out.csv"
    assert main(["detect", str(src), "-o", str(out), "--model", str(path), "--block", "200"]) == 2
    err = capsys.readouterr().err
    assert f"writing {out} failed" in err and "No space left" in err and err.count("\n") == 1
    assert len(calls) >= 3 and not out.exists() and not list(tmp_path.glob(".out.csv.*"))
