"""``kkl-fdi`` command line.

    kkl-fdi detect INPUT.csv -o OUTPUT.csv [--model DIR] [--method paper|cusum-r|hybrid-glr]
                                                             residuals and FDI decisions for a record
    kkl-fdi detect - [--model DIR]                           a live stream on standard input
    kkl-fdi simulate --case a -o FILE.csv [--model DIR]      a Fig. 2 case as an input CSV
    kkl-fdi simulate --fault kind=bias,sensor=2,onset=5 -o FILE.csv
    kkl-fdi fit path/to/file.py:Name -o DIR [--profile quick]  an observer, its thresholds and its daily
                                                             calibration for a system of your own
    kkl-fdi info [--model DIR]                               where the artefacts are, or what an observer is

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


def shipped_observer() -> Path:
    """The observer shipped with the package (``kkl_fdi/data/observer``, written by
    ``tools/ship_observer.py`` from a paper-scale build): the book's default observer for the paper's
    Kuramoto network, with every threshold saved beside it. Its ``shipped.json`` says where it came from."""
    return Path(__file__).resolve().parent / "data" / "observer"


def check_shipped(d: Path) -> dict:
    """``shipped.json`` of the shipped observer ``d``, after checking every file it lists against its
    SHA-256; a missing or changed file is a :class:`CLIError` that names it (a damaged install would
    otherwise decide with weights nobody built)."""
    import hashlib
    import json
    try:
        info = json.loads((d / "shipped.json").read_text())
    except (OSError, ValueError) as e:
        raise CLIError(f"--model: the observer shipped with the package ({d}) has no readable shipped.json: "
                       f"{e}") from None
    for name, digest in info["sha256"].items():
        p = d / name
        if not p.exists() or hashlib.sha256(p.read_bytes()).hexdigest() != digest:
            raise CLIError(f"--model: the shipped observer's {p} is missing or changed since it was shipped; "
                           "reinstall the package, or give --model DIR")
    return info


def _model_dir(arg) -> Path:
    from .artifacts import MissingArtifactError, artifacts_dir
    from .layout import default_observer_dir, is_observer_dir
    if arg:
        d = Path(arg)
        if not is_observer_dir(d):
            raise CLIError(f"--model: {d} holds no observer (config.json missing)")
        return d
    try:
        return default_observer_dir()
    except MissingArtifactError as e:
        d = shipped_observer()
        if not is_observer_dir(d):
            raise CLIError(f"--model: no default observer; build the book first (make book): {e}") from None
        info = check_shipped(d)
        print(f"kkl-fdi: no observer built in {artifacts_dir()}: using the one shipped with the package "
              f"({info['variant']} observer of the paper's Kuramoto network, built at {info['commit']} on "
              f"{info['date']}); --model DIR for another", file=sys.stderr)
        return d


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
    _warn_fit(model)
    try:
        return Detector.from_saved(model, method=a.method, false_alarms_per_day=a.false_alarms_per_day,
                                   detection=a.detection, isolation=a.isolation, frozen=a.frozen, lost=a.lost,
                                   obs=obs)
    except ValueError as e:
        raise _flagged(e) from None


def _warn_fit(model: Path) -> None:
    """One stderr line per warning that ``kkl-fdi fit`` saved with the observer (its checks of Assumptions 1
    and 2, :func:`kkl_fdi.fit.check_assumptions`): a detector on such an observer is used at the user's risk."""
    from .fit import load_record
    try:
        rec = load_record(model)
    except (OSError, ValueError):
        raise CLIError(f"--model: {model}/fit.json is unreadable; refit the observer") from None
    for w in (rec or {}).get("warnings", []):
        print(f"kkl-fdi: warning: the fit of this observer found: {w}", file=sys.stderr)


def _reading(a, obs, source: str):
    """The time grid and the unwrapper of a record (:mod:`kkl_fdi.records`): the model's dt, and the
    sensors the system declares periodic unless ``--no-unwrap``."""
    from .hybrid import periodic_coordinates
    from .records import TimeGrid, Unwrapper
    periodic = periodic_coordinates(obs.system)[list(obs.system.measured)]
    return TimeGrid(obs.meta.get("dt"), source), Unwrapper(periodic & (not a.no_unwrap))


def _records(p: Path, obs, grid, unwrap, size: int):
    """Blocks (stamps, nominal times, readings unwrapped) of the file ``p``; a RecordError becomes the
    CLI's error. When standard error is a terminal, a progress bar shows the share of the file read."""
    from .records import RecordError, blocks, is_parquet
    bar = None

    def progress(done, total):
        nonlocal bar
        if bar is None:
            import shutil

            from tqdm import tqdm
            bar = tqdm(total=total, unit="rows" if is_parquet(p) else "B", unit_scale=True, desc=p.name,
                       file=sys.stderr, leave=False, ncols=min(100, shutil.get_terminal_size().columns))
        bar.update(done - bar.n)
    try:
        for t, y, lines in blocks(p, obs.system.n_y, size, progress if sys.stderr.isatty() else None):
            yield t, grid.check(t, lines), unwrap(y)
    except RecordError as e:
        raise CLIError(str(e)) from None
    finally:
        if bar is not None:
            bar.close()


def _times(summ) -> list:
    """Every time a summary reports (first detection, first isolation, invalid, frozen, lost, re-anchors)."""
    out = [summ["detected_at"]] if summ.get("detected_at") is not None else []
    for key in ("isolated", "invalid", "frozen", "lost"):
        out += list(summ.get(key, {}).values())
    out += [r["t"] for r in summ.get("reanchors", [])]
    out += [v for r in summ.get("held", []) for v in (r["from"], r["until"]) if v is not None]
    return out


def _learn(tmap: dict, summ, tn, t) -> None:
    """Map the nominal times of ``summ`` that fall in this block (``tn``) to the file's stamps ``t``."""
    for v in _times(summ):
        if v not in tmap:
            i = int(np.searchsorted(tn, v))
            if i < tn.size and tn[i] == v:
                tmap[v] = float(t[i])


def _stamped(summ, tmap: dict, grid, unwrap) -> dict:
    """The summary with its times on the file's own stamps, and what the reading did (time grid, unwrapping)."""
    out = dict(summ)
    if out.get("detected_at") is not None:
        out["detected_at"] = tmap.get(out["detected_at"], out["detected_at"])
    for key in ("isolated", "invalid", "frozen", "lost"):
        if key in out:
            out[key] = {k: tmap.get(v, v) for k, v in out[key].items()}
    if "reanchors" in out:
        out["reanchors"] = [{**r, "t": tmap.get(r["t"], r["t"])} for r in out["reanchors"]]
    if "held" in out:
        out["held"] = [{k: tmap.get(v, v) for k, v in r.items()} for r in out["held"]]
    out["time"] = grid.describe()
    out["unwrapped"] = unwrap.describe()
    return out


def _warn_unwrap(summ) -> None:
    """One warning line on stderr for each sensor unwrapped across a run of missing or invalid readings: over
    a long gap a phase may have turned by more than π, and the unwrapped reading may be 2π off."""
    for s, g in summ["unwrapped"]["across_gaps"].items():
        print(f"kkl-fdi: warning: sensor {s} was unwrapped across {g['gaps']} run(s) of missing or invalid "
              f"readings (the longest {g['longest_samples']} samples); a phase that turned by more than π during "
              "a gap is then off by 2π", file=sys.stderr)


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
        if a.isolate_by_model:
            raise CLIError("--isolate-by-model: the hybrid isolates by its model already; give it with paper or "
                           "cusum-r")
        return _detect_hybrid(a, obs, det)
    if str(a.input) == "-":
        if a.isolate_by_model:
            raise CLIError("--isolate-by-model: files only for now (it reads the window around the first alarm "
                           "again); a live stream ('-') goes without")
        return _detect_stream(a, obs, det)
    hy = _model_isolator(a, obs) if a.isolate_by_model else None
    p = _input_file(a)
    parquet = _parquet_output(a.output)
    n = obs.system.n_y
    header = (["t"] + [f"r{i}" for i in range(1, n + 1)] + [f"dr{i}" for i in range(1, n + 1)] + ["detected"]
              + [f"isolated{i}" for i in range(1, n + 1)] + [f"missing{i}" for i in range(1, n + 1)]
              + [f"invalid{i}" for i in range(1, n + 1)])
    from .artifacts import atomic_open
    state = det.state()
    grid, unwrap = _reading(a, obs, str(p))
    tmap = {}
    with atomic_open(a.output, "wb", guard=False) as fh, _RowWriter(fh, a.output, header, 1 + 2 * n, parquet) as w:
        parts = _records(p, obs, grid, unwrap, a.block)
        first = next(parts, None)
        if first is None or first[0].size < 2:
            raise CLIError(f"INPUT: {p} needs at least 2 samples")
        import itertools
        for t, tn, y in itertools.chain([first], parts):
            try:
                res = det.process(state, tn, y)
            except ValueError as e:
                raise CLIError(f"INPUT: {p}: {e}") from None
            _learn(tmap, state.summary(), tn, t)
            w.write(np.column_stack([t, res.r, res.dr]),
                    np.column_stack([res.detected, res.isolated, res.missing, res.invalid]))
    summ = _stamped(state.summary(), tmap, grid, unwrap)
    if hy is not None:
        summ["model_isolation"] = _isolate_by_model(a, p, obs, hy, state.summary())
    print(json.dumps({**summ, **det.describe()}))
    _warn_missing(summ)
    _warn_unwrap(summ)
    return 0


def _model_isolator(a, obs):
    """The hybrid of the observer's folder (its saved calibration), for ``--isolate-by-model``; refused, naming the
    flag, before any compute when the folder has none."""
    from .fdi import Detector
    try:
        return Detector.from_saved(_model_dir(a.model), method="hybrid-glr", obs=obs)
    except ValueError as e:
        raise CLIError(f"--isolate-by-model: needs the hybrid's calibration beside the observer ({e})") from None


def _isolate_by_model(a, p: Path, obs, hy, summ):
    """``--isolate-by-model``: the sensor the hybrid's bank names on the window around the first alarm
    (:func:`kkl_fdi.hybrid.window_isolation`, its defaults), None without an alarm. The file is read again up to
    the window's end; the observer starts cold :data:`kkl_fdi.hybrid.HybridDetector`'s anchor time before the
    window (its settling), so nothing else of the record is needed. Times on the file's stamps. A window that
    does not fit the record answers ``sensor`` None with the reason, also a warning on stderr. An alarm less
    than the window's 5 s after the observer has settled gets the window from there, decided later. A first
    alarm that is a sensor's flagged readings (invalid, frozen or lost, which never enter a filter) is that
    sensor's, and the model is not asked (``summ``: the detector's summary, on nominal times)."""
    from .hybrid import WINDOW_HORIZON, WINDOW_LOOK, window_isolation
    from .observer import screen
    alarm = summ["detected_at"]
    if alarm is None:
        return None
    flagged = sorted({f"{s} ({key})" for key in ("invalid", "frozen", "lost") for s, v in summ.get(key, {}).items()
                      if v == alarm})
    if flagged:
        return {"method": "hybrid-glr window", "alarm": None, "sensor": None,
                "note": f"the first alarm is the flagged readings of sensor {', '.join(flagged)}, which never enter "
                        "a filter: the model names a biased sensor only"}
    look, horizon = WINDOW_LOOK, WINDOW_HORIZON
    settle = float(hy.settings["t_anchor"]) + 0.5     # the observer's settling, and a margin of samples
    grid, unwrap = _reading(a, obs, str(p))
    keep, lo, hi = [], None, None
    for t, tn, y in _records(p, obs, grid, unwrap, a.block):
        if lo is None:      # an alarm early in the record: the window starts once the observer has settled
            lo = max(alarm - look - settle, tn[0])
            hi = max(alarm + horizon, lo + settle + look + horizon) + 0.1
        m = (tn >= lo - 1e-9) & (tn <= hi)
        if m.any():
            keep.append((t[m], tn[m], y[m]))
        if tn[-1] > hi:
            break
    t, tn, y = (np.concatenate([b[i] for b in keep]) for i in range(3))
    out = {"method": "hybrid-glr window", "alarm": float(t[np.searchsorted(tn, alarm)])}
    try:
        x_hat = obs.estimate(tn, screen(y)[0]).x_hat
        r = window_isolation(hy, tn - tn[0], y, x_hat, [alarm - tn[0]], look=look, horizon=horizon)[0]
    except ValueError as e:
        print(f"kkl-fdi: warning: --isolate-by-model named no sensor: {e}", file=sys.stderr)
        return {**out, "sensor": None, "note": str(e)}
    at = lambda v: float(t[int(np.argmin(np.abs(tn - tn[0] - v)))])   # noqa: E731 - a window time on the stamps
    return {**out, "sensor": r["sensor"], "at": at(r["time"]), "window_from": at(r["anchor"]),
            "evidence": {str(i + 1): round(v, 3) for i, v in enumerate(r["evidence"])}, "reanchors": r["reanchors"]}


class _RowWriter:
    """Writes the output table block by block, in one thread beside the detector and in order, so that the
    next block is decided while this one is written (numpy, pyarrow and the file release the GIL): a CSV
    (:func:`kkl_fdi.records.format_rows`), or Parquet when the output's name ends in ``.parquet`` or
    ``.pq`` (floats as float64, 0/1 columns as booleans, a row group per block). Leaving the ``with`` block
    waits for every block; the first error of the thread is raised there (an OSError as one line naming the
    output), so that :func:`kkl_fdi.artifacts.atomic_open` keeps no half-written file."""

    def __init__(self, fh, path, columns: list, n_float: int, parquet: bool):
        from concurrent.futures import ThreadPoolExecutor
        self.fh, self.path, self.columns, self.n_float, self.pq = fh, path, columns, n_float, None
        if parquet:
            import pyarrow as pa
            import pyarrow.parquet as pq
            schema = pa.schema([(c, pa.float64() if k < n_float else pa.bool_()) for k, c in enumerate(columns)])
            self.pq = pq.ParquetWriter(fh, schema)
        else:
            fh.write((",".join(columns) + "\n").encode())
        self.pool, self.pending = ThreadPoolExecutor(max_workers=1), []

    def _write(self, floats, flags):
        try:
            self._write_block(floats, flags)
        except OSError as e:                    # a full disk, a lost mount: the output named, one line
            raise CLIError(f"-o/--output: writing {self.path} failed: {e}; nothing was saved") from None

    def _write_block(self, floats, flags):
        if self.pq is None:
            from .records import format_rows
            self.fh.write(format_rows(floats, flags))
            return
        import pyarrow as pa
        cols = [pa.array(floats[:, k]) for k in range(floats.shape[1])]
        cols += [pa.array(np.asarray(flags[:, k]) != 0) for k in range(flags.shape[1])]
        self.pq.write_table(pa.Table.from_arrays(cols, names=self.columns))

    def write(self, floats, flags) -> None:
        """Queue one block; at most two wait, so that a slow disk holds the detector back, not the memory."""
        while self.pending and (self.pending[0].done() or len(self.pending) >= 2):
            self.pending.pop(0).result()        # a failed block's error is raised here
        self.pending.append(self.pool.submit(self._write, floats, flags))

    def __enter__(self):
        return self

    def __exit__(self, kind, err, tb):
        if kind is not None:
            for f in self.pending:
                f.cancel()
        self.pool.shutdown(wait=True)
        if kind is None:
            for f in self.pending:
                f.result()
        if self.pq is not None:
            try:
                self.pq.close()                 # the footer
            except Exception:
                if kind is None:
                    raise
                # after an error the file is removed anyway: that error, not this one, is reported
        return False


def _parquet_output(path) -> bool:
    """Whether ``-o`` names a Parquet file (by its suffix); refuses it, before any compute, without pyarrow."""
    if Path(path).suffix.lower() not in (".parquet", ".pq"):
        return False
    try:
        import pyarrow.parquet  # noqa: F401
    except ImportError:
        raise CLIError(f"-o/--output: {path} is a Parquet file; writing Parquet needs pyarrow "
                       "(pip install pyarrow, or name a .csv)") from None
    return True


def _input_file(a) -> Path:
    """The input file of ``detect`` on a file, once it is known that an output was named and the input exists."""
    if a.output is None:
        raise CLIError("-o/--output: needed for a file (only a stream on standard input, '-', goes without)")
    p = Path(a.input)
    if not p.exists():
        raise CLIError(f"INPUT: {p} does not exist")
    _check_output(Path(a.output))
    return p


def _check_output(out: Path) -> None:
    """Refuse, before any compute, an output that cannot be written: a folder, or a place where no file can be
    made (the output is written under a temporary name beside it, :func:`kkl_fdi.artifacts.atomic_open`)."""
    import tempfile
    if out.is_dir():
        raise CLIError(f"-o/--output: {out} is a folder; name a file")
    try:
        out.parent.mkdir(parents=True, exist_ok=True)
        with tempfile.TemporaryFile(dir=out.parent):
            pass
    except OSError as e:
        raise CLIError(f"-o/--output: cannot write {out}: {e.strerror or e}") from None


def _detect_hybrid(a, obs, det) -> int:
    """``--method hybrid-glr`` on a file (:class:`kkl_fdi.hybrid.HybridDetector`): the bank runs over the
    whole record, so the file is read at once (and decided far more slowly than by the other rules:
    perf/hybrid_detect.py), and a live stream is refused. Output CSV: ``t, g1..g{n_y}, detected,
    isolated1..{n_y}, restart, invalid1..``; the summary lists the restarts (re-anchors on the KKL estimate) and
    the spans where the test was held while the bank settled, each also a warning on stderr."""
    if str(a.input) == "-":
        raise CLIError("--method: hybrid-glr decides a whole record (its filter bank runs over the file); a live "
                       "stream ('-') needs paper or cusum-r")
    p = _input_file(a)
    parquet = _parquet_output(a.output)
    n = obs.system.n_y
    grid, unwrap = _reading(a, obs, str(p))
    parts = list(_records(p, obs, grid, unwrap, max(a.block, 2)))
    if not parts or sum(b[0].size for b in parts) < 2:
        raise CLIError(f"INPUT: {p} needs at least 2 samples")
    t, tn, y = (np.concatenate([b[i] for b in parts]) for i in range(3))
    try:
        res = det.run(tn, y)
    except ValueError as e:
        raise CLIError(f"INPUT: {p}: {e}") from None
    header = (["t"] + [f"g{i}" for i in range(1, n + 1)] + ["detected"] + [f"isolated{i}" for i in range(1, n + 1)]
              + ["restart"] + [f"invalid{i}" for i in range(1, n + 1)])
    from .artifacts import atomic_open
    with atomic_open(a.output, "wb", guard=False) as fh, _RowWriter(fh, a.output, header, 1 + n, parquet) as w:
        for k in range(0, t.size, max(a.block, 2)):
            sl = slice(k, k + max(a.block, 2))
            w.write(np.column_stack([t[sl], res.glr[sl]]),
                    np.column_stack([res.detected[sl], res.isolated[sl], res.restart[sl], res.invalid[sl]]))
    tmap = {}
    summ = res.summary()
    _learn(tmap, summ, tn, t)
    summ = _stamped(summ, tmap, grid, unwrap)
    print(json.dumps({**summ, **det.describe()}))
    _warn_unwrap(summ)
    for r in summ["held"]:     # a span with no test is no "no fault": say so
        until = "the end of the record" if r["until"] is None else f"{r['until']:g} s"
        print(f"kkl-fdi: warning: the hybrid's test was held from {r['from']:g} s to {until} while its filter "
              "bank settled (re-anchored on the observer); nothing in that span was decided", file=sys.stderr)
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
    grid, unwrap = _reading(a, obs, "<stdin>")
    tmap = {}

    def summary():
        return _stamped(on.summary(), tmap, grid, unwrap) if on else {"samples": 0}
    was_det, was_iso = False, np.zeros(obs.system.n_y, bool)
    import signal

    def _terminated(signum, frame):
        raise _Stopped("terminated")
    # SIGINT stops the stream with its summary even when the parent ignored it (a shell starts background
    # jobs with SIGINT ignored, and Python then installs no KeyboardInterrupt handler); SIGTERM too
    signal.signal(signal.SIGINT, signal.default_int_handler)
    signal.signal(signal.SIGTERM, _terminated)
    try:
        from .records import RecordError, check_header, parse_line
        header = sys.stdin.readline().lstrip("\ufeff")
        if not header.strip():
            raise CLIError("INPUT: <stdin> is empty")
        n, line = obs.system.n_y, 1
        try:
            check_header("<stdin>", next(csv.reader([header])), n)
        except RecordError as e:
            raise CLIError(str(e)) from None
        for text in sys.stdin:
            line += 1
            try:
                got = parse_line(text, n, f"INPUT: <stdin> line {line}")
                if got is None:
                    continue
                t = got[0]
                tn = grid.one(t, line)
                y = unwrap.one(got[1])
            except RecordError as e:
                raise CLIError(str(e)) from None
            if on is None:
                if dt is None:
                    raise CLIError("--model: the observer records no sample spacing (dt); a stream needs it")
                on = det.online(dt)
            try:
                st = on.step(tn, y)
            except ValueError as e:
                raise CLIError(f"INPUT: <stdin> line {line}: {e}") from None
            for kind, mask, times in (("invalid", st.invalid, on.invalid_times), ("frozen", st.frozen, on.frozen_times),
                                      ("lost", st.lost, on.lost_times)):
                for i in np.flatnonzero(mask):
                    if times.get(int(i) + 1) == tn:
                        emit({"event": kind, "t": t, "sensor": int(i) + 1})
            if st.detected and not was_det:     # the detector says which sensors alarm
                emit({"event": "detected", "t": t, "sensors": [int(i) + 1 for i in np.flatnonzero(st.alarm)]})
            for i in np.flatnonzero(st.isolated & ~was_iso):
                emit({"event": "isolated", "t": t, "sensor": int(i) + 1})
            was_det, was_iso = st.detected, st.isolated.copy()
            _learn(tmap, on.summary(), np.array([tn]), np.array([t]))
        emit({"event": "summary", **summary(), **det.describe()})
        if on:
            _warn_missing(on.summary())
            _warn_unwrap(summary())
        return 0
    except KeyboardInterrupt:
        _final(emit, summary(), "interrupted", det)
        return 130
    except _Stopped as e:
        _final(emit, summary(), str(e), det)
        return 143
    except BrokenPipeError:
        try:
            sys.stdout = open(os.devnull, "w")   # the reader went away: the summary goes to standard error
        finally:
            print(json.dumps({"event": "summary", "stopped": "output closed", **summary(),
                              **det.describe()}), file=sys.stderr)
        return 0


def _final(emit, summ, why, det):
    """The summary of a stream that stopped early, naming the detector like the end-of-input summary."""
    try:
        emit({"event": "summary", "stopped": why, **summ, **det.describe()})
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
    if a.system is not None and a.model is not None:
        raise CLIError("simulate: give --system or --model, not both")
    if a.system is not None:             # a system of the user's own file: no observer needed
        from .systems import SystemFileError, load_system
        try:
            system = load_system(a.system)
        except SystemFileError as e:
            raise CLIError(f"--system: {e}") from None
        dt = None
    else:
        obs = _load(_model_dir(a.model))
        system, dt = obs.system, obs.meta.get("dt")
    for f in faults:
        if not 1 <= f.sensor <= system.n_y:
            raise CLIError(f"--fault: sensor {f.sensor} does not exist; the system has sensors 1..{system.n_y}")
    try:
        sim = simulate_case(system, faults, sigma=a.sigma, seed=a.seed, t_end=a.t_end, dt=dt)
    except ValueError as e:
        raise CLIError(str(e)) from None
    if not np.isfinite(sim["y"]).all():      # a declared f can diverge: never write a record of NaNs as if fine
        k = int(np.argmax(~np.isfinite(sim["y"]).all(-1)))
        raise CLIError(f"simulate: the trajectory is not finite from t = {sim['t'][k]:.4g} s on (the system "
                       f"diverged; try a smaller --sigma or --t-end, or check f); nothing written")
    n = system.n_y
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


def _parse_set(items) -> dict:
    """``--set STAGE.NAME=VALUE`` (the notebooks' parameter names, :data:`kkl_fdi.fit.STAGES`) as {stage: {name:
    value}}; VALUE is read as JSON when it parses (numbers, lists, true), else kept as text."""
    out = {}
    for item in items:
        key, sep, value = item.partition("=")
        stage, dot, name = key.strip().rpartition(".")
        if not sep or not dot or not stage or not name:
            raise CLIError(f"--set: expected STAGE.NAME=VALUE (for example 03_observer.epochs=20), got {item!r}")
        try:
            v = json.loads(value)
        except ValueError:
            v = value
        out.setdefault(stage, {})[name] = v
    return out


#: ``fit``'s parameter names and the flags that set them (:func:`_flagged`'s rule for ``fit``).
FIT_FLAGS = {"out": "-o", "profile": "--profile", "sigma": "--sigma", "set": "--set", "system": "SYSTEM"}


def cmd_fit(a) -> int:
    from .fit import FitError, fit, partial_dir
    from .systems import SystemFileError
    overrides = _parse_set(a.set)

    def log(line):
        print(line, file=sys.stderr, flush=True)
    try:
        record = fit(a.system, a.output, profile=a.profile, overrides=overrides, sigma=a.sigma, log=log,
                     progress=sys.stderr.isatty() if a.progress is None else a.progress, keep_work=a.keep_work)
    except SystemFileError as e:
        raise CLIError(str(e)) from None
    except FitError as e:
        name, sep, rest = str(e).partition(":")
        raise CLIError(f"{FIT_FLAGS.get(name, name)}:{rest}" if sep else str(e)) from None
    except KeyboardInterrupt:
        print(f"kkl-fdi: fit interrupted; {a.output} was not written. Run the same command again to resume from "
              f"{partial_dir(a.output)}", file=sys.stderr)
        return 130
    print(json.dumps({"model": str(a.output), "variant": record["variant"], "profile": record["profile"],
                      "warnings": record["warnings"], "thresholds": record["thresholds"],
                      "seconds": round(record["seconds"]["total"], 1)}))
    return 0


def cmd_info(a) -> int:
    from .artifacts import MissingArtifactError, artifacts_dir
    from .layout import default_variant, is_observer_dir
    if a.model is not None:              # one observer folder: where it came from, and how it was fitted
        from .fit import load_record
        d = Path(a.model)
        if not is_observer_dir(d):
            raise CLIError(f"--model: {d} holds no observer (config.json missing)")
        cfg = json.loads((d / "config.json").read_text())
        rec = load_record(d)
        out = {"model": str(d), "variant": cfg.get("variant"), "system": cfg.get("system"),
               "fit": None if rec is None else {k: rec.get(k) for k in ("profile", "warnings", "thresholds", "seconds",
                                                                          "cpu", "date")}}
        print(json.dumps(out))
        return 0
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
    d.add_argument("-o", "--output", type=Path, help="the per-sample table (files only): CSV, or Parquet when "
                   "it ends in .parquet or .pq (needs pyarrow)")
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
    d.add_argument("--no-unwrap", action="store_true", help="leave the readings of the sensors the system declares "
                   "periodic (phases) as they are; by default each is unwrapped online, so a reading wrapped to "
                   "(−π, π] decides as the continuous phase would")
    d.add_argument("--lost", type=int, default=LOST_DEFAULT, help="a sensor whose reading is missing (empty or "
                   f"nan) this many times in a row is lost: a fault of that sensor (default {LOST_DEFAULT}; 1: "
                   "every missing reading; 0: off, missing readings are only held and counted)")
    d.add_argument("--isolate-by-model", action="store_true", help="also name the faulty sensor with the model: "
                   "the hybrid's filter bank on the window from 5 s before the first alarm to 2 s after it "
                   "(summary key model_isolation; files only; needs the hybrid's calibration beside the observer). "
                   "Today's rule isolates every sensor over its threshold, often healthy neighbours too")
    d.set_defaults(fn=cmd_detect)
    s = sub.add_parser("simulate", help="write an input CSV for a Fig. 2 case or a fault specification")
    s.add_argument("--case", help="a Fig. 2 case: a, b, c, d or e")
    s.add_argument("--fault", action="append", default=[], help="kind=...,sensor=...,onset=...,magnitude=...")
    s.add_argument("-o", "--output", required=True, help="the CSV to write, or - for standard output")
    s.add_argument("--model", help="observer folder whose system and sample spacing to use (default: the "
                   "observer the book build trained)")
    s.add_argument("--system", help="a system of your own instead: path/to/file.py:Name or module:Name naming "
                   "a kkl_fdi.systems.Declaration (sampled at the paper's spacing)")
    s.add_argument("--sigma", type=float, default=0.02, help="std of process and measurement noise")
    s.add_argument("--seed", type=int, default=0, help="noise seed and choice of initial condition")
    s.add_argument("--t-end", type=float, default=30.0)
    s.set_defaults(fn=cmd_simulate)
    f = sub.add_parser("fit", help="train an observer for a system and calibrate its thresholds, into a folder "
                       "that detect --model reads")
    f.add_argument("system", help="path/to/file.py:Name or module:Name naming a kkl_fdi.systems.Declaration "
                   "(or kuramoto, rossler)")
    f.add_argument("-o", "--output", required=True, type=Path, help="the observer folder to create (must not "
                   "exist; the work goes to DIR.partial, from which an interrupted fit resumes)")
    f.add_argument("--profile", default="paper", help="paper (the book's parameters, scaled by the state's "
                   "dimension; default) or quick (a small run of a few minutes, for trying things out)")
    f.add_argument("--sigma", type=float, help="the noise level of your sensors and process (std), for the "
                   "data, the calibrations and the long records (default 0.02, the paper's)")
    f.add_argument("--set", action="append", default=[], metavar="STAGE.NAME=VALUE", help="any parameter of a "
                   "stage by the notebook's name, e.g. 03_observer.epochs=20 or 02_data.n_train=30")
    f.add_argument("--progress", action=argparse.BooleanOptionalAction, default=None, help="the training's "
                   "progress bar (default: when standard error is a terminal)")
    f.add_argument("--keep-work", action="store_true", help="keep DIR.partial (datasets, long records) after success")
    f.set_defaults(fn=cmd_fit)
    i = sub.add_parser("info", help="where artefacts live and which observer is the default")
    i.add_argument("--artifacts")
    i.add_argument("--model", help="an observer folder: its system, variant and (for one kkl-fdi fit made) the "
                   "fit's profile, warnings, thresholds and time")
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
