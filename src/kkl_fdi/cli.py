"""``kkl-fdi`` command line.

    kkl-fdi detect INPUT.csv -o OUTPUT.csv [--model DIR] [--method paper|cusum-r|hybrid-glr]
                                                             residuals and FDI decisions for a record
    kkl-fdi detect - [--model DIR]                           a live stream on standard input
    kkl-fdi simulate --case a -o FILE.csv [--model DIR]      a Fig. 2 case as an input CSV
    kkl-fdi simulate --fault kind=bias,sensor=2,onset=5 -o FILE.csv
    kkl-fdi info                                             where the artefacts are

Input CSV: header ``t,y1,…,y{n_y}``, one row per sample, t strictly increasing with the spacing the
model was trained for. A file of any length is read and decided in blocks (memory stays bounded).
An empty field or ``nan`` is a missing reading (held, counted); ``inf`` or a reading beyond
``kkl_fdi.observer.INVALID_ABS`` is an invalid reading, a fault of its sensor; so is a frozen reading,
repeated exactly ``--frozen`` times in a row (a stuck sensor), and a lost sensor, whose reading is
missing ``--lost`` times in a row. Output CSV: ``t,
r1..r{n_y}, dr1..dr{n_y}, detected, isolated1..isolated{n_y}, missing1.., invalid1..``. ``detect``
prints one JSON object ``{"detected_at": s|null, "isolated": {"<sensor>": s, …}, "invalid": {…},
"frozen": {…}, "lost": {…}, "samples_with_missing_readings": n, "samples": n, "method": …,
"thresholds": …, "threshold_values": {…}}``;
with ``-`` it prints one JSON line per alarm as it happens, and the summary at the end of the input
(or when interrupted). A file or a stream with missing readings in more than :data:`MISSING_WARN` of its samples
also gets one warning line on stderr (``kkl-fdi: warning: …``), whatever the decision. Errors are one
line on stderr and exit status 2; nothing is written to OUTPUT on error.
"""
from __future__ import annotations

import argparse
import csv
import io
import json
import os
import sys
from pathlib import Path

import numpy as np

#: ``detect --frozen``: readings repeated exactly this many times in a row freeze a sensor (0.75 s at the
#: paper's sample spacing; noise at the paper's σ makes even two equal readings in a row all but impossible).
FROZEN_DEFAULT = 100

#: ``detect --lost``: a sensor whose reading is missing this many times in a row is lost (0.75 s at the
#: paper's sample spacing, as for a frozen one).
LOST_DEFAULT = 100

#: ``detect`` on a file warns on stderr when more than this share of its samples have a missing reading.
MISSING_WARN = 0.05


class CLIError(Exception):
    """A user error: printed as one line, exit status 2."""


class _Stopped(Exception):
    """A live stream stopped by a signal (SIGTERM): its summary is written, then it exits."""


def _model_dir(arg) -> Path:
    from .artifacts import MissingArtifactError
    from .layout import default_observer_dir, is_observer_dir
    if arg:
        d = Path(arg)
        if not is_observer_dir(d):
            raise CLIError(f"--model: {d} holds no observer (config.json missing)")
        return d
    try:
        return default_observer_dir()
    except MissingArtifactError as e:
        raise CLIError(f"--model: no default observer; build the book first (make book): {e}") from None


def _load(model_dir: Path):
    from .observer import KKLObserver
    try:
        return KKLObserver.load(model_dir)
    except (FileNotFoundError, ValueError, KeyError) as e:
        raise CLIError(f"--model: cannot load the observer in {model_dir}: {e}") from None


def _atomic_csv(path: Path, header, rows: np.ndarray, fmt) -> None:
    from .artifacts import atomic_write_bytes
    buf = io.StringIO()
    buf.write(",".join(header) + "\n")
    np.savetxt(buf, rows, delimiter=",", fmt=fmt)
    atomic_write_bytes(Path(path), buf.getvalue().encode())


#: The library's parameter names and the flags that set them: a library error that starts with a
#: parameter's name is printed with the flag's.
FLAGS = {"model_dir": "--model", "method": "--method", "false_alarms_per_day": "--false-alarms-per-day",
         "detection": "--detection", "isolation": "--isolation", "frozen": "--frozen", "lost": "--lost"}


def _flagged(e: Exception) -> CLIError:
    """A library error as the CLI's: its leading parameter name (``name:``) becomes the flag's."""
    text = str(e)
    name, sep, rest = text.partition(":")
    return CLIError(f"{FLAGS[name]}:{rest}" if sep and name in FLAGS else text)


def _detector(a):
    """The detector that ``detect`` uses (:meth:`kkl_fdi.fdi.Detector.from_saved`): the CLI only names the
    observer's folder and passes the flags on."""
    from .fdi import Detector
    from .thresholds import METHODS
    if a.method is not None and a.method not in METHODS:
        raise CLIError(f"--method: unknown method {a.method!r}; choose one of {', '.join(METHODS)}")
    model = _model_dir(a.model)
    obs = _load(model)
    try:
        return Detector.from_saved(model, method=a.method, false_alarms_per_day=a.false_alarms_per_day,
                                   detection=a.detection, isolation=a.isolation, frozen=a.frozen, lost=a.lost,
                                   obs=obs)
    except ValueError as e:
        raise _flagged(e) from None


def _number(name, text, where):
    text = text.strip()
    if not text:
        return float("nan")                      # an empty field: a missing reading
    try:
        return float(text)
    except ValueError:
        raise CLIError(f"{where}, column {name}: {text!r} is not a number") from None


class LineReader:
    """Validates a measurement CSV line by line (header, field count, numbers, time steps) and turns it
    into samples; every error names the source and the line, as a :class:`CLIError`."""

    def __init__(self, source: str, header_line: str | None, n_y: int, dt_model: float | None,
                 rtol: float = 1e-3):
        self.source, self.n_y, self.dt, self.rtol = source, n_y, dt_model, rtol
        self.expected = ["t"] + [f"y{i}" for i in range(1, n_y + 1)]
        if header_line is None or not header_line.strip():
            raise CLIError(f"INPUT: {source} is empty")
        header = [h.strip() for h in next(csv.reader([header_line]))]
        if header != self.expected:
            missing = [c for c in self.expected if c not in header]
            extra = [c for c in header if c not in self.expected]
            what = "; ".join(x for x in (f"missing column(s) {missing}" if missing else "",
                                         f"unexpected column(s) {extra}" if extra else "",
                                         "columns out of order" if not missing and not extra else "") if x)
            raise CLIError(f"INPUT: {source} header must be {','.join(self.expected)}: {what}")
        self.line = 1
        self.t_last = None

    def parse(self, text: str):
        """(t, y) of one data line, or None for a blank line."""
        self.line += 1
        where = f"INPUT: {self.source} line {self.line}"
        if not text.strip():
            return None
        row = next(csv.reader([text]))
        if len(row) != len(self.expected):
            raise CLIError(f"{where}: expected {len(self.expected)} values, got {len(row)}")
        vals = [_number(n, c, where) for n, c in zip(self.expected, row)]
        t = vals[0]
        if not np.isfinite(t):
            raise CLIError(f"{where}: t must be a finite number")
        if self.t_last is not None:
            d = t - self.t_last
            if not d > 0:
                raise CLIError(f"{where}: t must be strictly increasing")
            if self.dt is not None and abs(d - self.dt) > self.rtol * self.dt:
                raise CLIError(f"{where}: sample spacing {d:.6g} s differs from the model's dt = {self.dt:.6g} s "
                               f"(tolerance {self.rtol:g} relative)")
        self.t_last = t
        return t, vals[1:]


def _blocks(reader: LineReader, fh, size: int = 20000):
    """Blocks (t, y) of ``size`` samples from the rest of ``fh``."""
    ts, ys = [], []
    for text in fh:
        got = reader.parse(text)
        if got is None:
            continue
        ts.append(got[0])
        ys.append(got[1])
        if len(ts) == size:
            yield np.asarray(ts), np.asarray(ys, dtype=np.float64)
            ts, ys = [], []
    if ts:
        yield np.asarray(ts), np.asarray(ys, dtype=np.float64)


def cmd_detect(a) -> int:
    if a.block < 2:      # 0 or less would read the whole file at once, 1 could not give a first spacing
        raise CLIError(f"--block: must be at least 2 samples, got {a.block}")
    from .fdi import check_frozen, check_lost
    try:
        check_frozen(a.frozen), check_lost(a.lost)
    except ValueError as e:
        raise CLIError(f"--{e}") from None
    det = _detector(a)
    obs = det.obs
    if det.method == "hybrid-glr":
        return _detect_hybrid(a, obs, det)
    if str(a.input) == "-":
        return _detect_stream(a, obs, det)
    p = _input_file(a)
    n = obs.system.n_y
    header = (["t"] + [f"r{i}" for i in range(1, n + 1)] + [f"dr{i}" for i in range(1, n + 1)] + ["detected"]
              + [f"isolated{i}" for i in range(1, n + 1)] + [f"missing{i}" for i in range(1, n + 1)]
              + [f"invalid{i}" for i in range(1, n + 1)])
    fmt = ["%.9g"] * (1 + 2 * n) + ["%d"] * (1 + 3 * n)
    from .artifacts import atomic_open
    state = det.state()
    with open(p) as fh, atomic_open(a.output, "w", guard=False) as w:
        reader = LineReader(str(p), fh.readline(), n, obs.meta.get("dt"))
        w.write(",".join(header) + "\n")
        blocks = _blocks(reader, fh, a.block)
        first = next(blocks, None)
        if first is None or first[0].size < 2:
            raise CLIError(f"INPUT: {p} needs at least 2 samples")
        import itertools
        try:
            for res in det.run_chunks(itertools.chain([first], blocks), state):
                np.savetxt(w, np.column_stack([res.t, res.r, res.dr, res.detected.astype(int),
                                               res.isolated.astype(int), res.missing.astype(int),
                                               res.invalid.astype(int)]), delimiter=",", fmt=fmt)
        except ValueError as e:
            raise CLIError(f"INPUT: {p}: {e}") from None
    summ = state.summary()
    print(json.dumps({**summ, **det.describe()}))
    _warn_missing(summ)
    return 0


def _input_file(a) -> Path:
    """The input file of ``detect`` on a file, once it is known that an output was named and the input exists."""
    if a.output is None:
        raise CLIError("-o/--output: needed for a file (only a stream on standard input, '-', goes without)")
    p = Path(a.input)
    if not p.exists():
        raise CLIError(f"INPUT: {p} does not exist")
    return p


def _detect_hybrid(a, obs, det) -> int:
    """``--method hybrid-glr`` on a file (:class:`kkl_fdi.hybrid.HybridDetector`): the bank runs over the
    whole record, so the file is read at once (and decided far more slowly than by the other rules:
    perf/hybrid_detect.py), and a live stream is refused. Output CSV: ``t, g1..g{n_y}, detected,
    isolated1..{n_y}, restart, invalid1..``; the summary lists the restarts (re-anchors on the KKL estimate)."""
    if str(a.input) == "-":
        raise CLIError("--method: hybrid-glr decides a whole record (its filter bank runs over the file); a live "
                       "stream ('-') needs paper or cusum-r")
    p = _input_file(a)
    n = obs.system.n_y
    with open(p) as fh:
        reader = LineReader(str(p), fh.readline(), n, obs.meta.get("dt"))
        parts = list(_blocks(reader, fh, max(a.block, 2)))
    if not parts or sum(b[0].size for b in parts) < 2:
        raise CLIError(f"INPUT: {p} needs at least 2 samples")
    t = np.concatenate([b[0] for b in parts])
    y = np.concatenate([b[1] for b in parts])
    try:
        res = det.run(t, y)
    except ValueError as e:
        raise CLIError(f"INPUT: {p}: {e}") from None
    header = (["t"] + [f"g{i}" for i in range(1, n + 1)] + ["detected"] + [f"isolated{i}" for i in range(1, n + 1)]
              + ["restart"] + [f"invalid{i}" for i in range(1, n + 1)])
    fmt = ["%.9g"] * (1 + n) + ["%d"] * (2 + 2 * n)
    from .artifacts import atomic_open
    with atomic_open(a.output, "w", guard=False) as w:
        w.write(",".join(header) + "\n")
        np.savetxt(w, np.column_stack([t, res.glr, res.detected.astype(int), res.isolated.astype(int),
                                       res.restart.astype(int), res.invalid.astype(int)]), delimiter=",", fmt=fmt)
    print(json.dumps({**res.summary(), **det.describe()}))
    return 0


def _warn_missing(summ) -> None:
    """One warning line on stderr when more than :data:`MISSING_WARN` of the samples had a missing reading
    (held at the sensor's last valid one): the decisions then rest on readings the record did not have."""
    n, total = summ["samples_with_missing_readings"], summ["samples"]
    if total and n > MISSING_WARN * total:
        lost = f"lost sensor(s) {', '.join(summ['lost'])}" if summ["lost"] else "no sensor lost"
        print(f"kkl-fdi: warning: {n} of {total} samples ({100 * n / total:.1f} %) have missing readings, held "
              f"at the last valid reading ({lost}); the decisions rest on readings the record does not have",
              file=sys.stderr)


def _detect_stream(a, obs, det) -> int:
    """Samples from standard input, one line at a time; one JSON line per alarm the moment it happens
    (the rising edge of a detection, of each sensor's isolation, each sensor's first invalid reading, the
    moment a sensor freezes or is lost),
    flushed at once; the summary at the end of the input, or when interrupted."""
    dt = obs.meta.get("dt")
    out = sys.stdout

    def emit(obj):
        out.write(json.dumps(obj) + "\n")
        out.flush()
    on = None
    reader = None
    was_det, was_iso = False, np.zeros(obs.system.n_y, bool)
    import signal

    def _terminated(signum, frame):
        raise _Stopped("terminated")
    # SIGINT stops the stream with its summary even when the parent ignored it (a shell starts background
    # jobs with SIGINT ignored, and Python then installs no KeyboardInterrupt handler); SIGTERM too
    signal.signal(signal.SIGINT, signal.default_int_handler)
    signal.signal(signal.SIGTERM, _terminated)
    try:
        reader = LineReader("<stdin>", sys.stdin.readline(), obs.system.n_y, dt)
        for text in sys.stdin:
            got = reader.parse(text)
            if got is None:
                continue
            t, y = got
            if on is None:
                if dt is None:
                    raise CLIError("--model: the observer records no sample spacing (dt); a stream needs it")
                on = det.online(dt)
            try:
                st = on.step(t, y)
            except ValueError as e:
                raise CLIError(f"INPUT: <stdin> line {reader.line}: {e}") from None
            for kind, mask, times in (("invalid", st.invalid, on.invalid_times), ("frozen", st.frozen, on.frozen_times),
                                      ("lost", st.lost, on.lost_times)):
                for i in np.flatnonzero(mask):
                    if times.get(int(i) + 1) == t:
                        emit({"event": kind, "t": t, "sensor": int(i) + 1})
            if st.detected and not was_det:     # the detector says which sensors alarm
                emit({"event": "detected", "t": t, "sensors": [int(i) + 1 for i in np.flatnonzero(st.alarm)]})
            for i in np.flatnonzero(st.isolated & ~was_iso):
                emit({"event": "isolated", "t": t, "sensor": int(i) + 1})
            was_det, was_iso = st.detected, st.isolated.copy()
        emit({"event": "summary", **(on.summary() if on else {"samples": 0}), **det.describe()})
        if on:
            _warn_missing(on.summary())
        return 0
    except KeyboardInterrupt:
        _final(emit, on, "interrupted", det)
        return 130
    except _Stopped as e:
        _final(emit, on, str(e), det)
        return 143
    except BrokenPipeError:
        try:
            sys.stdout = open(os.devnull, "w")   # the reader went away: the summary goes to standard error
        finally:
            print(json.dumps({"event": "summary", "stopped": "output closed", **(on.summary() if on else {}),
                              **det.describe()}), file=sys.stderr)
        return 0


def _final(emit, on, why, det):
    """The summary of a stream that stopped early, naming the detector like the end-of-input summary."""
    try:
        emit({"event": "summary", "stopped": why, **(on.summary() if on else {"samples": 0}), **det.describe()})
    except BrokenPipeError:
        pass


def _parse_fault(text: str) -> dict:
    out = {}
    for part in text.split(","):
        if "=" not in part:
            raise CLIError(f"--fault: expected key=value pairs, got {part!r}")
        k, v = (s.strip() for s in part.split("=", 1))
        if k == "kind":
            out[k] = v
        elif k in ("sensor", "seed"):
            try:
                out[k] = int(v)
            except ValueError:
                raise CLIError(f"--fault: {k} must be an integer, got {v!r}") from None
        elif k in ("onset", "magnitude", "rate", "frequency"):
            try:
                out[k] = float(v)
            except ValueError:
                raise CLIError(f"--fault: {k} must be a number, got {v!r}") from None
        else:
            raise CLIError(f"--fault: unknown key {k!r} (kind, sensor, onset, magnitude, rate, frequency, seed)")
    return out


def cmd_simulate(a) -> int:
    from .faults import FIG2_CASES, describe, make_faults
    from .scenario import simulate_case
    if (a.case is None) == (not a.fault):
        raise CLIError("simulate: give either --case or at least one --fault")
    if a.case is not None:
        if a.case not in FIG2_CASES:
            raise CLIError(f"--case: unknown case {a.case!r}; choose one of {sorted(FIG2_CASES)}")
        spec = FIG2_CASES[a.case]["faults"]
    else:
        spec = [_parse_fault(f) for f in a.fault]
    try:
        faults = make_faults(spec)
    except (TypeError, ValueError) as e:
        raise CLIError(f"--fault: {e}") from None
    if a.sigma < 0:
        raise CLIError(f"--sigma: must be ≥ 0, got {a.sigma}")
    obs = _load(_model_dir(a.model))
    try:
        sim = simulate_case(obs.system, faults, sigma=a.sigma, seed=a.seed, t_end=a.t_end,
                            dt=obs.meta.get("dt"))
    except ValueError as e:
        raise CLIError(str(e)) from None
    n = obs.system.n_y
    info = sys.stdout
    header, rows = ["t"] + [f"y{i}" for i in range(1, n + 1)], np.column_stack([sim["t"], sim["y"]])
    if str(a.output) == "-":           # to standard output, for a pipe: `simulate ... -o - | detect -`
        sys.stdout.write(",".join(header) + "\n")
        np.savetxt(sys.stdout, rows, delimiter=",", fmt="%.12g")
        sys.stdout.flush()
        info = sys.stderr
    else:
        _atomic_csv(a.output, header, rows, "%.12g")
    print(json.dumps({"output": str(a.output), "samples": int(sim["t"].size), "description": describe(faults),
                      "faults": [f.to_dict() for f in faults]}), file=info)
    return 0


def cmd_info(a) -> int:
    from .artifacts import MissingArtifactError, artifacts_dir
    from .layout import default_variant
    out = {"artifacts": str(artifacts_dir(a.artifacts))}
    try:
        out["default_observer"] = default_variant(a.artifacts)
    except MissingArtifactError as e:
        out["default_observer"] = None
        out["note"] = str(e)
    print(json.dumps(out))
    return 0


def build_parser() -> argparse.ArgumentParser:
    ap = argparse.ArgumentParser(prog="kkl-fdi", description="Sensor FDI with neural KKL observers")
    sub = ap.add_subparsers(dest="cmd", required=True)
    d = sub.add_parser("detect", help="residuals and FDI decisions for a CSV of measurements")
    d.add_argument("input", help="a CSV file, or - for a live stream on standard input")
    d.add_argument("-o", "--output", type=Path, help="the per-sample CSV (files only)")
    d.add_argument("--block", type=int, default=20000, help="samples decided at once (memory; any size "
                   "gives the same decisions)")
    d.add_argument("--model", help="observer folder (default: the observer the book build trained)")
    d.add_argument("--method", help="the decision rule: paper (τ_i and r_Δ, the paper's), cusum-r (CUSUM on "
                   "r_i) or hybrid-glr (the KKL-anchored filter bank; files only, calibrated on the benchmark's "
                   "fault-free records, not per day); default: the one the build chose from the benchmark, saved "
                   "beside the observer")
    d.add_argument("--false-alarms-per-day", type=float, help="pick the long-run calibration for this many false "
                   "alarms per day (thresholds_daily.json); without it, the default long-run calibration is used "
                   "when there is one, else the 30-s thresholds")
    d.add_argument("--detection", help="use the 30-s calibration, with this τ key of thresholds_detection.json "
                   "(tau_empirical [default], tau_printed, tau)")
    d.add_argument("--isolation", help="use the 30-s calibration, with this r_Δ key (r_delta [default], "
                   "r_delta_paper, …)")
    d.add_argument("--frozen", type=int, default=FROZEN_DEFAULT, help="a sensor whose reading repeats exactly this "
                   f"many times in a row is frozen: a fault of that sensor (default {FROZEN_DEFAULT}; 0: off; "
                   "sensors quantised more coarsely than their noise need more)")
    d.add_argument("--lost", type=int, default=LOST_DEFAULT, help="a sensor whose reading is missing (empty or "
                   f"nan) this many times in a row is lost: a fault of that sensor (default {LOST_DEFAULT}; 1: "
                   "every missing reading; 0: off, missing readings are only held and counted)")
    d.set_defaults(fn=cmd_detect)
    s = sub.add_parser("simulate", help="write an input CSV for a Fig. 2 case or a fault specification")
    s.add_argument("--case", help="a Fig. 2 case: a, b, c, d or e")
    s.add_argument("--fault", action="append", default=[], help="kind=...,sensor=...,onset=...,magnitude=...")
    s.add_argument("-o", "--output", required=True, help="the CSV to write, or - for standard output")
    s.add_argument("--model")
    s.add_argument("--sigma", type=float, default=0.02, help="std of process and measurement noise")
    s.add_argument("--seed", type=int, default=0, help="noise seed and choice of initial condition")
    s.add_argument("--t-end", type=float, default=30.0)
    s.set_defaults(fn=cmd_simulate)
    i = sub.add_parser("info", help="where artefacts live and which observer is the default")
    i.add_argument("--artifacts")
    i.set_defaults(fn=cmd_info)
    return ap


def main(argv=None) -> int:
    a = build_parser().parse_args(argv)
    try:
        return a.fn(a)
    except CLIError as e:
        print(f"kkl-fdi: error: {e}", file=sys.stderr)
        return 2


if __name__ == "__main__":
    sys.exit(main())
