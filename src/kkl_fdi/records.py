"""Reading the records that instruments write, for ``kkl-fdi detect`` (book chapter cli, "Real files").

A record is a table ``t, y1, …, y{n_y}``: a CSV file (read in blocks by pandas' C parser) or a Parquet
file (read in row groups through pyarrow, when it is installed). Three things that real loggers do are
handled here, before any reading reaches a detector:

* **Time stamps with jitter.** A logger stamps to the millisecond, or writes a clock that started at
  1000 s with nine significant digits, so the spacing between two stamps is not the model's dt to the
  last digit. :class:`TimeGrid` decides every record on the *nominal grid* k·dt from its first sample
  (the observer starts with the record, so its settling time and the decisions' start count from there;
  every time reported is mapped back to the file's own stamp). It accepts each spacing within
  :data:`JITTER` · dt of dt, and a mean spacing within :data:`RATE_RTOL` of dt (a clock off by up to
  0.1 %). A stamp that does not increase (swapped or repeated rows), a gap, or a spacing really off is
  refused, naming the line; a record at another sample rate is refused with the rate it has and the
  rate the model needs.
* **Wrapped phases.** An encoder or a PMU reports angles in (−π, π]; each wrap is a 2π step in y that
  any residual takes for a fault. For the coordinates the system declares periodic
  (:func:`kkl_fdi.hybrid.periodic_coordinates`), :class:`Unwrapper` unwraps each sensor online against
  its last valid reading (a step of more than π between two samples is taken as a wrap), counts the
  wraps, and counts every unwrap made across a run of missing readings, which the summary reports.
* **A byte-order mark** (a spreadsheet's UTF-8) is skipped; Windows line endings and spaces after the
  commas are read as well.

Every refusal is a :class:`RecordError` whose message names the file and the line (or row).
"""
from __future__ import annotations

import csv
import io
from pathlib import Path

import numpy as np

#: Each spacing between two stamps may differ from dt by this share of it (stamps written to the
#: millisecond at the paper's 7.5 ms are at most 0.07 off; a spacing of 1.5·dt or more is a gap).
JITTER = 0.5

#: The mean spacing since the first stamp may differ from dt by this share (a logger's clock off by up
#: to 0.1 %), beyond what the jitter of the first and the last stamp explains.
RATE_RTOL = 1e-3

#: Lines (CSV) or rows (Parquet) read at once.
BLOCK_LINES = 100_000


class RecordError(ValueError):
    """A record that cannot be used as it is; the message names the file and the line."""


def _columns(n_y: int) -> list:
    return ["t"] + [f"y{i}" for i in range(1, n_y + 1)]


def check_header(source: str, header: list, n_y: int) -> None:
    """Refuse a header other than ``t,y1,…,y{n_y}`` (names stripped of spaces), saying what differs."""
    expected = _columns(n_y)
    header = [h.strip() for h in header]
    if header == expected:
        return
    missing = [c for c in expected if c not in header]
    extra = [c for c in header if c not in expected]
    what = "; ".join(x for x in (f"missing column(s) {missing}" if missing else "",
                                 f"unexpected column(s) {extra}" if extra else "",
                                 "columns out of order" if not missing and not extra else "") if x)
    raise RecordError(f"INPUT: {source} header must be {','.join(expected)}: {what}")


def _number(name, text, where):
    text = text.strip()
    if not text:
        return float("nan")                      # an empty field: a missing reading
    try:
        return float(text)
    except ValueError:
        raise RecordError(f"{where}, column {name}: {text!r} is not a number") from None


def parse_line(text: str, n_y: int, where: str):
    """(t, y) of one CSV data line, or None for a blank line; errors name ``where`` (the file and line)."""
    if not text.strip():
        return None
    row = next(csv.reader([text]))
    if len(row) != n_y + 1:
        raise RecordError(f"{where}: expected {n_y + 1} values, got {len(row)}")
    vals = [_number(n, c, where) for n, c in zip(_columns(n_y), row)]
    if not np.isfinite(vals[0]):
        raise RecordError(f"{where}: t must be a finite number")
    return vals[0], vals[1:]


class TimeGrid:
    """The nominal grid of a record (see the module's docstring): :meth:`check` takes the stamps of each
    block in turn, checks them, and returns their samples' times k·dt from the record's first sample, or
    raises :class:`RecordError` naming the line. ``dt=None`` (an observer that records no spacing) takes it
    from the first block.

    Two checks: each spacing lies within :data:`JITTER` · dt of dt (a shorter one is a spacing really off,
    a longer one a gap of missing samples), and the mean spacing since the first stamp lies within
    :data:`RATE_RTOL` of dt, plus what the jitter of two stamps explains over the span (2·JITTER·dt / k),
    else the record is at another sample rate."""

    def __init__(self, dt: float | None, source: str):
        self.dt, self.source = (None if dt is None else float(dt)), source
        self.t0 = None
        self.k = 0                  # samples accepted so far
        self.t_last = None
        self.max_step_error = 0.0   # the largest |spacing − dt| seen [s]

    def _rate_off(self, mean, m):
        """Whether a mean spacing over ``m`` samples is off dt by more than RATE_RTOL and the stamps' jitter."""
        return np.abs(mean / self.dt - 1) > RATE_RTOL + 2 * JITTER / m

    def _rate(self, spacing, m, line):
        return (f"INPUT: {self.source} line {line}: the record is sampled at {1 / spacing:.6g} Hz (mean spacing "
                f"{spacing:.6g} s over {m} samples); the model needs {1 / self.dt:.6g} Hz (dt = {self.dt:.6g} s)")

    def check(self, t: np.ndarray, lines) -> np.ndarray:
        """Nominal times (n,) of the stamps ``t`` (n,); ``lines(i)`` gives the file line of sample i."""
        t = np.asarray(t, dtype=np.float64)
        if t.size == 0:
            return t
        before = np.concatenate([[np.nan if self.t_last is None else self.t_last], t[:-1]])
        d = t - before                           # the spacing before each sample (nan for the very first)
        bad = np.flatnonzero(d <= 0)
        if bad.size:
            i = int(bad[0])
            raise RecordError(f"INPUT: {self.source} line {lines(i)}: t must be strictly increasing "
                              f"({t[i]:.9g} s after {before[i]:.9g} s: rows swapped or repeated)")
        if self.t0 is None:
            self.t0 = float(t[0])
            if self.dt is None:
                if t.size < 2:
                    raise RecordError(f"INPUT: {self.source} needs at least 2 samples")
                self.dt = float((t[-1] - t[0]) / (t.size - 1))
        dt = self.dt
        k = self.k + np.arange(t.size)
        off_rate = (k >= 2) & self._rate_off((t - self.t0) / np.maximum(k, 1), np.maximum(k, 1))
        off_step = np.abs(d - dt) > JITTER * dt                     # nan (the first stamp) is never off
        worst = np.flatnonzero(off_rate | off_step)
        if worst.size:
            i = int(worst[0])
            step = float(d[i])
            # a spacing off early in the record: the rate the block goes on at tells another sample rate
            j = i if off_rate[i] or step >= 1.5 * dt else min(t.size - 1, i + 100) if k[i] < 100 else i
            mean_j = (t[j] - self.t0) / max(k[j], 1)
            if off_step[i] and step >= 1.5 * dt:
                msg = (f"INPUT: {self.source} line {lines(i)}: a gap of {step:.6g} s (about {round(step / dt) - 1} "
                       f"missing sample(s)) after t = {before[i]:.9g} s; the model's dt is {dt:.6g} s")
            elif k[j] >= 2 and self._rate_off(mean_j, max(k[j], 1)):
                msg = self._rate(mean_j, int(k[j]), lines(i))
            else:
                msg = (f"INPUT: {self.source} line {lines(i)}: sample spacing {step:.6g} s differs from the model's "
                       f"dt = {dt:.6g} s by more than the jitter bound of {JITTER:g}·dt")
            raise RecordError(msg)
        if t.size > 1 or self.t_last is not None:
            self.max_step_error = max(self.max_step_error, float(np.nanmax(np.abs(d - dt))))
        self.k += t.size
        self.t_last = float(t[-1])
        return k * dt           # the detector's time runs from the record's first sample

    def one(self, t: float, line) -> float:
        """:meth:`check` for one stamp (a live stream), in plain floats: the same checks, at a fraction of
        the cost of numpy on one-element arrays."""
        dt, k = self.dt, self.k
        if self.t_last is not None and dt is not None:
            d = t - self.t_last
            if d > 0 and abs(d - dt) <= JITTER * dt and (k < 2 or not self._rate_off((t - self.t0) / k, k)):
                self.max_step_error = max(self.max_step_error, abs(d - dt))
                self.k, self.t_last = k + 1, t
                return k * dt
        return float(self.check(np.array([t]), lambda i: line)[0])     # the first stamp, or an error to name

    def describe(self) -> dict:
        """What a summary says about the time stamps."""
        mean = (self.t_last - self.t0) / (self.k - 1) if self.k > 1 else None
        return {"dt": self.dt, "first_stamp": self.t0, "mean_spacing_s": mean,
                "max_spacing_error_s": self.max_step_error,
                "bounds": f"each spacing within {JITTER:g}·dt of dt; the mean within {RATE_RTOL:g} of it"}


class Unwrapper:
    """Online unwrapping of the readings of the periodic sensors (mask ``periodic`` (n_y,)): each valid
    reading (finite, within :data:`kkl_fdi.observer.INVALID_ABS`) is moved by the multiple of 2π that
    keeps it within π of the sensor's last valid reading; missing and invalid readings pass unchanged
    (the detector flags them). The first reading of a sensor stays as it is."""

    def __init__(self, periodic):
        from .observer import INVALID_ABS
        self.periodic = np.asarray(periodic, bool)
        self.limit = INVALID_ABS
        n = self.periodic.size
        self.last_raw = np.full(n, np.nan)   # the last valid reading, as read
        self.offset = np.zeros(n)            # the multiple of 2π added to it
        self.gap = np.zeros(n, np.int64)     # missing or invalid readings since it
        self.wraps = np.zeros(n, np.int64)
        self.gaps_crossed = np.zeros(n, np.int64)
        self.longest_gap = np.zeros(n, np.int64)
        self.sensors = [int(j) for j in np.flatnonzero(self.periodic)]

    def __call__(self, y: np.ndarray) -> np.ndarray:
        y = np.array(y, dtype=np.float64)
        two_pi = 2 * np.pi
        for j in np.flatnonzero(self.periodic):
            col = y[:, j]
            ok = np.isfinite(col) & (np.abs(col) <= self.limit)
            idx = np.flatnonzero(ok)
            if idx.size == 0:
                self.gap[j] += col.size
                continue
            v = col[idx]
            first = np.isnan(self.last_raw[j])
            d = v - np.concatenate([[self.last_raw[j]], v[:-1]])
            if first:
                d[0] = 0.0
            turns = np.round(d / two_pi)
            self.wraps[j] += int(np.abs(turns).sum())
            shift = self.offset[j] - two_pi * np.cumsum(turns)
            col[idx] = v + shift
            # runs of missing or invalid readings unwrapped across (the first one may go on from the last block)
            gaps = np.diff(np.concatenate([[-1 - self.gap[j]], idx])) - 1
            if first:
                gaps[0] = 0
            crossed = gaps[gaps > 0]
            self.gaps_crossed[j] += crossed.size
            if crossed.size:
                self.longest_gap[j] = max(self.longest_gap[j], int(crossed.max()))
            self.last_raw[j], self.offset[j] = v[-1], shift[-1]
            self.gap[j] = col.size - 1 - idx[-1]
            y[:, j] = col
        return y

    def one(self, y) -> list:
        """:meth:`__call__` for one sample (a live stream), in plain floats."""
        out = list(y)
        two_pi = 2 * np.pi
        for j in self.sensors:
            v = out[j]
            if not (abs(v) <= self.limit):          # missing (nan) or invalid: passes unchanged
                self.gap[j] += 1
                continue
            last = self.last_raw[j]
            if last != last:                        # the sensor's first valid reading
                self.last_raw[j], self.offset[j] = v, 0.0
                self.gap[j] = 0
                continue
            turns = round((v - last) / two_pi)
            if turns:
                self.wraps[j] += abs(turns)
                self.offset[j] -= two_pi * turns
            if self.gap[j]:
                self.gaps_crossed[j] += 1
                self.longest_gap[j] = max(self.longest_gap[j], self.gap[j])
                self.gap[j] = 0
            self.last_raw[j] = v
            out[j] = v + self.offset[j]
        return out

    def describe(self) -> dict:
        """What a summary says: the sensors unwrapped, the wraps per sensor, the gaps unwrapped across."""
        s = np.flatnonzero(self.periodic)
        return {"sensors": [int(i) + 1 for i in s],
                "wraps": {str(i + 1): int(self.wraps[i]) for i in s if self.wraps[i]},
                "across_gaps": {str(i + 1): {"gaps": int(self.gaps_crossed[i]),
                                             "longest_samples": int(self.longest_gap[i])}
                                for i in s if self.gaps_crossed[i]}}


def is_parquet(path: Path) -> bool:
    if path.suffix.lower() in (".parquet", ".pq"):
        return True
    try:
        with open(path, "rb") as fh:
            return fh.read(4) == b"PAR1"
    except OSError:
        return False


def blocks(path, n_y: int, size: int = BLOCK_LINES, progress=None):
    """Raw blocks ``(t, y, lines)`` of the record in ``path`` (CSV or Parquet), each of at most ``size``
    samples; ``lines(i)`` gives the file line (CSV) or row (Parquet) of the block's sample i, for errors.
    The header is checked first; a malformed line is refused naming its line. ``progress(done, total)``,
    when given, is called after each block with the bytes (CSV) or rows (Parquet) read so far."""
    path = Path(path)
    if is_parquet(path):
        yield from _parquet_blocks(path, n_y, size, progress)
    else:
        yield from _csv_blocks(path, n_y, size, progress)


def _parquet_blocks(path: Path, n_y: int, size: int, progress=None):
    try:
        import pyarrow.parquet as pq
    except ImportError:
        raise RecordError(f"INPUT: {path} is a Parquet file; reading Parquet needs pyarrow "
                          "(pip install pyarrow)") from None
    try:
        f = pq.ParquetFile(path)
    except Exception as e:      # pyarrow raises its own error types for a damaged file
        raise RecordError(f"INPUT: {path} is not a readable Parquet file: {e}") from None
    check_header(str(path), list(f.schema_arrow.names), n_y)
    row = 0
    # one iterator per row group: a single iterator over the file keeps what it decoded (pyarrow 26 grew by
    # about 1 MB per block of 20 000 rows, 0.5 GB over a day's record), one per group lets it go
    batches = (b for g in range(f.num_row_groups)
               for b in f.iter_batches(batch_size=size, row_groups=[g], columns=_columns(n_y)))
    for batch in batches:
        a = np.column_stack([batch.column(i).to_numpy(zero_copy_only=False).astype(np.float64)
                             for i in range(n_y + 1)])
        base = row

        def lines(i, base=base):
            return f"{base + i + 1} (row)"
        nonfinite = np.flatnonzero(~np.isfinite(a[:, 0]))
        if nonfinite.size:
            raise RecordError(f"INPUT: {path} row {base + nonfinite[0] + 1}: t must be a finite number")
        row += a.shape[0]
        if progress:
            progress(row, f.metadata.num_rows)
        yield a[:, 0], a[:, 1:], lines


def _csv_blocks(path: Path, n_y: int, size: int, progress=None):
    import pandas as pd
    ncol = n_y + 1
    total = path.stat().st_size
    with open(path, encoding="utf-8-sig", newline="") as fh:     # utf-8-sig: a byte-order mark is skipped
        header = fh.readline()
        if not header.strip():
            raise RecordError(f"INPUT: {path} is empty")
        check_header(str(path), next(csv.reader([header])), n_y)
        line0 = 2                                # the file line of the block's first line
        while True:
            chunk = fh.readlines(size * 16 * ncol)   # about `size` lines of numbers
            if not chunk:
                return
            text = "".join(chunk)
            try:
                if text.count(",") != (ncol - 1) * len(chunk):
                    raise ValueError("field count")      # a short, long, quoted or blank line: the slow path
                df = pd.read_csv(io.StringIO(text), header=None, names=_columns(n_y), dtype=np.float64,
                                 engine="c", skipinitialspace=True, skip_blank_lines=False, na_filter=True,
                                 keep_default_na=False, na_values=["", "nan", "NaN", "NAN"])
                a = df.to_numpy(dtype=np.float64)
                if a.shape[0] != len(chunk) or not np.isfinite(a[:, 0]).all():
                    raise ValueError("rows")
                base = line0

                def lines(i, base=base):
                    return base + i
            except (ValueError, pd.errors.ParserError):
                a, rows = _slow_block(path, chunk, n_y, line0)

                def lines(i, rows=rows):
                    return rows[i]
            line0 += len(chunk)
            if progress:
                progress(fh.buffer.tell(), total)
            if a.shape[0]:
                yield a[:, 0], a[:, 1:], lines


def _slow_block(path, chunk, n_y, line0):
    """A block that the fast parser would not take as it is, line by line: the error names its line;
    blank lines are skipped. Returns (array (n, 1 + n_y), file line of each row)."""
    vals, rows = [], []
    for i, text in enumerate(chunk):
        got = parse_line(text, n_y, f"INPUT: {path} line {line0 + i}")
        if got is not None:
            vals.append([got[0], *got[1]])
            rows.append(line0 + i)
    return np.asarray(vals, dtype=np.float64).reshape(-1, n_y + 1), rows


# ---------------------------------------------------------------------------------------------- writing
def _pair_table(first: np.ndarray, second: np.ndarray) -> np.ndarray:
    """uint16 words whose two bytes, in memory order, are ``first`` and ``second`` (one word per entry)."""
    return np.stack([first, second], axis=-1).astype(np.uint8).copy().view(np.uint16)[..., 0]


_PAIRS = _pair_table(48 + np.arange(100) // 10, 48 + np.arange(100) % 10)   # "00" … "99"
_DOT = _pair_table(np.full(10, 46), 48 + np.arange(10))                       # ".0" … ".9"
_COMMA = int(_pair_table(np.array([44]), np.array([0]))[0])                   # "," and a byte never kept
_TRAILING = np.array([2 if i == 0 else 1 if i % 10 == 0 else 0 for i in range(100)], np.int8)  # zeros ending i

#: Floats written by :func:`format_rows` carry this many decimals (trailing zeros dropped); its layout
#: (the point with the first decimal, then four pairs) is made for 9.
DECIMALS = 9
_INT_WIDTH = 10          # |x| < 10¹⁰ in fixed point, else the block goes through "%.9g"


def format_rows(floats: np.ndarray, flags: np.ndarray) -> bytes:
    """CSV lines for rows of float columns (n, a) followed by 0/1 columns (n, b), formatted in numpy
    (vectorised): each float in fixed point with :data:`DECIMALS` decimals, trailing zeros dropped; a block
    with a non-finite float or one of 10¹⁰ or more falls back to ``%.9g`` for all its rows (numpy.savetxt).

    Every float gets a field of the same even width, written two characters at a time as uint16 words
    (``_PAIRS``, ``_DOT``): two spare bytes (the sign goes just before the first digit), the integer part
    zero-padded to an even width, the point and the first decimal, four pairs of decimals, the comma and
    a spare byte. A mask then keeps, per field, the sign, the digits from the first significant one, and
    the decimals up to the last non-zero (no point when there is none), and the comma."""
    floats = np.asarray(floats, dtype=np.float64)
    flags = np.asarray(flags)
    n, a = floats.shape
    b = flags.shape[1]
    if n == 0:
        return b""
    scale = 10 ** DECIMALS
    if not (np.isfinite(floats).all() and (np.abs(floats) < 10.0 ** _INT_WIDTH - 1).all()):
        buf = io.StringIO()
        np.savetxt(buf, np.column_stack([floats, flags]), delimiter=",", fmt=["%.9g"] * a + ["%d"] * b)
        return buf.getvalue().encode()
    q = np.rint(np.abs(floats) * scale).astype(np.int64)
    ip, fp = q // scale, q % scale                  # below 10¹⁰ and 10⁹
    wi = max(len(str(int(ip.max()))), 1)
    wi += wi % 2                                    # the integer part's width, even: written in pairs
    w = wi + 14                                     # bytes per field (even, so the words are aligned)
    m = np.empty((n, a * w // 2 + b), np.uint16)    # the row's words: a fields, then b words "0," or "1,"
    f = m[:, :a * w // 2].reshape(n, a, w // 2)
    f[:, :, 0] = 0
    v = ip
    for k in range(wi // 2, 0, -1):
        f[:, :, k] = _PAIRS[v % 100]
        v = v // 100
    v = fp.astype(np.int32)
    tz = np.zeros((n, a), np.int8)                  # trailing zeros of the decimals
    zeros_so_far = np.ones((n, a), bool)
    for k in range(wi // 2 + 5, wi // 2 + 1, -1):   # decimals 8–9, 6–7, 4–5, 2–3
        pair = v % 100
        f[:, :, k] = _PAIRS[pair]
        tz += zeros_so_far * _TRAILING[pair]
        zeros_so_far &= pair == 0
        v = v // 100
    f[:, :, wi // 2 + 1] = _DOT[v]                  # the point and decimal 1
    tz += zeros_so_far * (v == 0)
    f[:, :, wi // 2 + 6] = _COMMA
    n_int = np.ones((n, a), np.int8)                # digits of the integer part
    for k in range(1, wi):
        n_int += ip >= 10 ** k
    neg = (floats < 0) & (q > 0)
    start = (2 + wi - n_int - neg).astype(np.uint8)
    n_dec = DECIMALS - tz
    end = np.where(n_dec > 0, 3 + wi + n_dec, 2 + wi).astype(np.uint8)
    by = f.view(np.uint8)                           # (n, a, w)
    r_, c_ = np.nonzero(neg)
    by[r_, c_, start[r_, c_]] = 45
    cols = np.arange(w, dtype=np.uint8)
    keep = np.empty((n, a * w + 2 * b), bool)
    k3 = keep[:, :a * w].reshape(n, a, w)
    np.greater_equal(cols, start[:, :, None], out=k3)
    k3 &= cols < end[:, :, None]
    k3[:, :, 12 + wi] = True
    if b:
        fb = m[:, a * w // 2:].view(np.uint8)       # "0," or "1," per flag, the last comma a newline
        fb[:, 0::2] = (flags != 0).astype(np.uint8) + 48
        fb[:, 1::2] = 44
        fb[:, -1] = 10
        keep[:, a * w:] = True
    else:                                           # the last field's comma gives way to the newline
        by[:, -1, 13 + wi] = 10
        k3[:, -1, 12 + wi] = False
        k3[:, -1, 13 + wi] = True
    return m.view(np.uint8)[keep].tobytes()
