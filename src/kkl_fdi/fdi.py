"""Fault detection and isolation (Sec. III-B/C): residuals, decisions, results.

r_i(t) = |y_i(t) − ŷ_i(t)| (book eq-residual-i, the paper's residual-i) and
r̃_i(t_k) = |r_i(t_k) − r_i(t_{k−1})|/δ (book eq-diff-residual, the paper's inc_residual-i). A fault
is *detected* at the first t ≥ t_start with r_i > τ_i for some i; sensor i is *isolated* at the first
t ≥ t_start with r̃_i > r_Δ.

**CUSUM on r_i** (``Detector(..., cusum=...)``, the benchmark's ``geometry-cusum-r``): the one-sided
CUSUM g_i(t_k) = max(0, g_i(t_{k−1}) + (r_i(t_k) − μ_i)/s_i − ν) from t_start on (Page 1954), with μ_i and
s_i the fault-free mean and standard deviation of r_i. A fault is detected at the first t with g_i > h_i
for some i, and sensor i is isolated at the first t with g_i > h_i: one statistic does both.

Three forms give identical decisions: :meth:`Detector.run` (a whole record, vectorised),
:meth:`Detector.run_chunks` (a record of any length in blocks of samples, the filter state and the
decisions carried from block to block, so memory stays bounded) and :meth:`Detector.online` (one
sample at a time, for a live stream).

Bad readings (:func:`kkl_fdi.observer.screen`) never reach the filter: each is replaced by the last
valid reading of its sensor. A *missing* reading (NaN, an empty field) is counted and held, not an
alarm, unless it is one of a long run (a lost sensor, below). An *invalid* one (±inf, or beyond
:data:`kkl_fdi.observer.INVALID_ABS`) is a fault of that sensor: detected and isolated at once, at that
time, whatever the thresholds.

A *frozen* sensor (``Detector(..., frozen=N)``): a reading equal to the sensor's previous N − 1
readings, exactly. Noise of any size makes that all but impossible for a live sensor, and a stuck
one (the "fixed value" fault of the field's benchmarks, :mod:`kkl_fdi.faults`) does it at once, while
its residual may stay under every threshold: so it is a fault of that sensor, detected and isolated
at the N-th repeated reading, like an invalid one. Off by default (the book's numbers); on in
``kkl-fdi detect``. Sensors quantised more coarsely than their noise repeat readings by themselves:
give them a larger N, or 0.

A *lost* sensor (``Detector(..., lost=N)``): one whose reading is missing N times in a row (N ≥ 1; 1 makes
every missing reading a fault). A held reading tells as little as a stuck one, and a record whose sensors
are missing for most of it would otherwise end with "no fault" on data the detector could not use: so
it is a fault of that sensor, detected and isolated at the N-th consecutive missing reading, and for
as long as the run lasts, like a frozen one. Off by default (the book's numbers); on in ``kkl-fdi
detect``. Shorter gaps stay held and counted (``samples_with_missing_readings``).
"""
from __future__ import annotations

from dataclasses import dataclass, field, replace

import numpy as np

from .bounds import differentiated
from .observer import screen, uniform_dt
from .utils import lindley  # noqa: F401  (the CUSUM recursion; kept importable from here)


def residuals(obs, t, y) -> np.ndarray:
    """r = |y − ŷ| for a record (..., T, n_y), with ŷ from the observer run on the same record."""
    est = obs.estimate(t, y)
    return np.abs(np.asarray(y) - est.y_hat)


@dataclass
class FDIResult:
    """Time series and decisions of one record. Sensors are numbered from 1 in the dictionaries."""

    t: np.ndarray
    y: np.ndarray
    y_hat: np.ndarray
    r: np.ndarray
    dr: np.ndarray
    detected: np.ndarray          # (T,) bool, any sensor over τ_i
    isolated: np.ndarray          # (T, n_y) bool, r̃_i over r_Δ (CUSUM: g_i over h_i)
    tau: np.ndarray
    r_delta: float
    t_start: float
    detection_time: float | None = None
    isolation_times: dict = field(default_factory=dict)
    missing: np.ndarray | None = None      # (T, n_y) bool: NaN readings, held
    invalid: np.ndarray | None = None      # (T, n_y) bool: ±inf or absurd readings, held and flagged
    invalid_times: dict = field(default_factory=dict)
    x_hat: np.ndarray | None = None        # (T, n_x): the state estimate behind ŷ
    g: np.ndarray | None = None            # (T, n_y): the CUSUM statistics (CUSUM detectors only)
    frozen: np.ndarray | None = None       # (T, n_y) bool: frozen readings, flagged (Detector(frozen=N))
    frozen_times: dict = field(default_factory=dict)
    lost: np.ndarray | None = None         # (T, n_y) bool: lost sensors, flagged (Detector(lost=N))
    lost_times: dict = field(default_factory=dict)
    alarm: np.ndarray | None = None        # (T, n_y) bool: the sensors that alarm (statistic over, or flagged)

    def summary(self) -> dict:
        n_missing = int(self.missing.any(axis=-1).sum()) if self.missing is not None else 0
        return _summary(self, n_missing, int(np.asarray(self.t).size))


def check_cusum(cusum: dict, n_y: int) -> dict:
    """The CUSUM settings {'mu', 'sd', 'drift', 'h'} as arrays of n_y, checked (ValueError names the key). The
    drift ν may be one number or one per sensor (the long-run calibration chooses it per sensor)."""
    out = {}
    for k in ("mu", "sd", "h"):
        if k not in cusum:
            raise ValueError(f"cusum: missing {k!r} (need mu, sd, drift, h)")
        v = np.broadcast_to(np.asarray(cusum[k], dtype=np.float64), (n_y,)).copy()
        bad = np.any(np.isnan(v)) or (k != "h" and not np.all(np.isfinite(v))) or (k != "mu" and np.any(v <= 0))
        if bad:
            raise ValueError(f"cusum: {k} must be {'finite' if k == 'mu' else '> 0'} per sensor, got {v}")
        out[k] = v
    try:
        d = np.broadcast_to(np.asarray(cusum.get("drift", np.nan), dtype=np.float64), (n_y,)).copy()
    except (TypeError, ValueError):
        raise ValueError(f"cusum: drift must be one number ≥ 0, or one per sensor, got {cusum.get('drift')!r}") \
            from None
    if not (np.all(np.isfinite(d)) and np.all(d >= 0)):
        raise ValueError(f"cusum: drift must be finite and ≥ 0 (one number, or one per sensor), got "
                         f"{cusum.get('drift')}")
    out["drift"] = d
    return out


def check_frozen(n) -> int | None:
    """The frozen-reading count N of ``Detector(frozen=N)``, checked: a whole number ≥ 2, or 0 / None for
    off (returned as None); ValueError names ``frozen``."""
    if n is not None and (int(n) != n or int(n) < 0 or int(n) == 1):
        raise ValueError(f"frozen: need a whole number of readings ≥ 2 (or 0 for off), got {n}")
    return int(n) if n else None


def check_lost(n) -> int | None:
    """The missing-reading count N of ``Detector(lost=N)``, checked: a whole number ≥ 1, or 0 / None for
    off (returned as None); ValueError names ``lost``."""
    if n is not None and (int(n) != n or int(n) < 0):
        raise ValueError(f"lost: need a whole number of readings ≥ 1 (or 0 for off), got {n}")
    return int(n) if n else None


def run_lengths(cond, run=None):
    """(runs (T, n), run (n,)) for a condition ``cond`` (T, n) bool: how many samples in a row, up to and
    including each one, the condition has held (0 where it does not). ``run`` (n,) is that count just
    before this block (a stream goes on from it); the count at the end of the block is returned for the
    next one."""
    cond = np.asarray(cond, dtype=bool)
    c = np.cumsum(cond, axis=0)
    since = c - np.maximum.accumulate(np.where(cond, 0, c), axis=0)   # true samples since the last false one
    carry = np.zeros(cond.shape[1]) if run is None else np.asarray(run, dtype=np.float64)
    runs = since + np.where(np.cumsum(~cond, axis=0) == 0, carry, 0)
    return runs, runs[-1].copy()


def frozen_mask(y, n: int, last=None, run=None):
    """(frozen (T, n_y) bool, run (n_y,)) for readings y (T, n_y): a reading is frozen when it equals the
    sensor's previous ``n − 1`` readings exactly. ``last`` (n_y,) is the reading just before this block
    and ``run`` (n_y,) the number of equal consecutive readings up to it (a stream goes on from them);
    ``run`` at the end of the block is returned for the next one. NaN never equals anything."""
    y = np.asarray(y, dtype=np.float64)
    prev = np.concatenate([np.full((1, y.shape[1]), np.nan) if last is None else
                           np.asarray(last, dtype=np.float64)[None], y[:-1]])
    runs, run = run_lengths(y == prev, run)                              # equalities since the last change
    return runs >= int(n) - 1, run


def lost_mask(y, n: int, run=None):
    """(lost (T, n_y) bool, run (n_y,)) for readings y (T, n_y): a sensor is lost at a reading that is
    missing (NaN) together with its previous ``n − 1`` readings. ``run`` (n_y,) is the number of missing
    readings in a row just before this block (a stream goes on from it); ``run`` at the end of the block
    is returned for the next one."""
    runs, run = run_lengths(np.isnan(np.asarray(y, dtype=np.float64)), run)
    return runs >= int(n), run


def _first(t, mask):
    idx = np.flatnonzero(mask)
    return float(t[idx[0]]) if idx.size else None


class Detector:
    """Residual evaluation for an observer with thresholds τ (per sensor) and r_Δ."""

    def __init__(self, obs, tau, r_delta: float, t_start: float = 1.0, cusum: dict | None = None,
                 frozen: int | None = None, lost: int | None = None):
        """``cusum`` ({'mu', 'sd', 'drift', 'h'}) makes it a CUSUM detector on r_i (τ and r_Δ are then unused
        and may be ``inf``). ``frozen=N`` flags a sensor whose reading repeats exactly N times in a row,
        ``lost=N`` one whose reading is missing N times in a row (see the module's docstring); None or 0:
        off."""
        self.frozen = check_frozen(frozen)
        self.lost = check_lost(lost)
        self.cusum = None if cusum is None else check_cusum(cusum, obs.system.n_y)
        tau = np.broadcast_to(np.asarray(tau, dtype=np.float64), (obs.system.n_y,)).copy()
        if np.any(~(tau > 0)):
            raise ValueError(f"tau: thresholds must be > 0, got {tau}")
        if not r_delta > 0:
            raise ValueError(f"r_delta: must be > 0, got {r_delta}")
        if not t_start >= 0:
            raise ValueError(f"t_start: must be ≥ 0, got {t_start}")
        self.obs, self.tau, self.r_delta, self.t_start = obs, tau, float(r_delta), float(t_start)
        from .thresholds import Calibration
        #: the thresholds and how they were calibrated (:meth:`from_calibration` sets the saved calibration)
        self.calibration = Calibration("paper" if cusum is None else "cusum-r", self.values, self.t_start,
                                       "given thresholds")

    @property
    def method(self) -> str:
        """The decision rule's name, as ``kkl-fdi detect --method`` gives it: 'paper' or 'cusum-r'."""
        return self.calibration.method

    def describe(self) -> dict:
        """What a summary says about the detector: the method, how its thresholds were calibrated, their values."""
        return {"method": self.method, "thresholds": self.calibration.text, "threshold_values": self.values}

    @property
    def values(self) -> dict:
        """The thresholds in use ({'tau', 'r_delta'} or {'mu', 'sd', 'drift', 'h'}), as lists of numbers."""
        if self.cusum is None:
            return {"tau": self.tau.tolist(), "r_delta": self.r_delta}
        return {k: self.cusum[k].tolist() for k in ("mu", "sd", "drift", "h")}

    @classmethod
    def from_thresholds(cls, obs, directory, detection: str = "tau_empirical", isolation: str = "r_delta",
                        t_start: float | None = None) -> Detector:
        """Build from the 30-s calibration beside an observer (:func:`kkl_fdi.thresholds.short_calibration`):
        ``detection`` names the τ key ('tau', 'tau_printed', 'tau_empirical'), ``isolation`` the r_Δ key
        ('r_delta' = the default rule, 'r_delta_paper', …); the decisions start at the isolation file's t_c
        unless ``t_start`` is given."""
        from .thresholds import short_calibration
        cal = short_calibration(directory, detection, isolation)
        if t_start is not None:
            cal = replace(cal, t_start=float(t_start))
        return cls.from_calibration(obs, cal)

    @classmethod
    def from_calibration(cls, obs, cal, frozen: int | None = None, lost: int | None = None) -> Detector:
        """The detector of a saved :class:`kkl_fdi.thresholds.Calibration`: its rule, its thresholds, and its
        decisions from the time the thresholds were fitted from; it carries ``cal`` (``calibration``)."""
        v = cal.values
        if cal.method == "cusum-r":
            out = cls(obs, np.inf, np.inf, cal.t_start, cusum=v, frozen=frozen, lost=lost)
        else:
            out = cls(obs, v["tau"], v["r_delta"], cal.t_start, frozen=frozen, lost=lost)
        out.calibration = cal
        return out

    @classmethod
    def from_saved(cls, model_dir, method: str | None = None, false_alarms_per_day: float | None = None,
                   detection: str | None = None, isolation: str | None = None, frozen: int | None = None,
                   lost: int | None = None, obs=None) -> Detector:
        """The front door: the detector for the observer saved in ``model_dir``, with the thresholds saved
        beside it (:mod:`kkl_fdi.thresholds`).

        ``method``: 'paper' (τ_i and r_Δ), 'cusum-r' (the CUSUM on r_i) or 'hybrid-glr' (the KKL-anchored
        filter bank, :class:`kkl_fdi.hybrid.HybridDetector`, returned instead of a Detector; it decides whole
        records, with its calibration from the benchmark); None takes the one the build chose
        (the daily file's default), else the paper's rule. Thresholds: the long-run calibration for
        ``false_alarms_per_day`` (None: its default target) when the folder has one; for the paper's rule,
        ``detection``/``isolation`` (the τ and r_Δ keys) ask for the 30-s calibration of notebooks 04 and 05,
        which is also used when there is no long-run calibration. ``obs``: the observer, when already loaded.
        The decisions start from the time the chosen thresholds were fitted from.

        Every refusal is raised before any compute, as a ValueError whose message starts with the
        parameter's name (``model_dir:``, ``method:``, ``false_alarms_per_day:``, ``detection:``, …)."""
        import math
        from pathlib import Path

        from . import thresholds as th
        from .layout import is_observer_dir
        if method is not None and method not in th.METHODS:
            raise ValueError(f"method: unknown method {method!r}; choose one of {', '.join(th.METHODS)}")
        explicit = detection is not None or isolation is not None
        if false_alarms_per_day is not None and not (math.isfinite(false_alarms_per_day) and false_alarms_per_day > 0):
            raise ValueError(f"false_alarms_per_day: must be a number > 0, got {false_alarms_per_day}")
        if explicit and method == "cusum-r":
            raise ValueError("detection: the 30-s τ and r_Δ keys (detection/isolation) belong to the paper's "
                             "method")
        if explicit and false_alarms_per_day is not None:
            raise ValueError("false_alarms_per_day: give it or detection/isolation, not both")
        model_dir = Path(model_dir)
        if not is_observer_dir(model_dir):
            raise ValueError(f"model_dir: {model_dir} holds no observer (config.json missing)")
        check_frozen(frozen), check_lost(lost)
        if obs is None:
            from .observer import KKLObserver
            try:
                obs = KKLObserver.load(model_dir)
            except (FileNotFoundError, ValueError, KeyError) as e:
                raise ValueError(f"model_dir: cannot load the observer in {model_dir}: {e}") from None
        if method == "hybrid-glr":
            if explicit or false_alarms_per_day is not None:
                raise ValueError("false_alarms_per_day: the hybrid has one calibration (the benchmark's); "
                                 "detection/isolation keys and a per-day target belong to the other methods")
            from .hybrid import HybridDetector
            return HybridDetector(obs, th.hybrid_calibration(model_dir, obs.variant))
        try:
            daily = th.has_daily(model_dir)
            if method is None:
                method = "paper" if explicit else (th.daily_default_method(model_dir) or "paper")
            if method == "cusum-r" or (daily and not explicit) or false_alarms_per_day is not None:
                cal = th.daily_calibration(model_dir, method, false_alarms_per_day, obs.variant)
            else:
                cal = th.short_calibration(model_dir, detection or "tau_empirical", isolation or "r_delta")
        except FileNotFoundError as e:
            raise ValueError(f"model_dir: {e}") from None
        try:
            return cls.from_calibration(obs, cal, frozen, lost)
        except ValueError as e:
            what = "CUSUM calibration" if cal.method == "cusum-r" else "calibration"
            raise ValueError(f"method: {cal.method}: the {what} in {cal.source} is unusable ({e}); rerun the "
                             "notebook that made it") from None

    # ------------------------------------------------------------------ whole record
    def run(self, t, y) -> FDIResult:
        """Decisions on a whole record (T, n_y) in one block; the result carries the first alarm times."""
        state = self.state()
        res = self.process(state, t, y)
        res.detection_time, res.isolation_times = state.detection_time, dict(state.isolation_times)
        res.invalid_times, res.frozen_times = dict(state.invalid_times), dict(state.frozen_times)
        res.lost_times = dict(state.lost_times)
        return res

    def state(self, dt: float | None = None) -> StreamState:
        """A fresh state for :meth:`process` (a stream that has not started); ``dt``: the sample spacing when
        it is known before the first block (a live stream), else it comes from the first block."""
        return StreamState(dt=None if dt is None else float(dt))

    def run_chunks(self, blocks, state: StreamState | None = None):
        """Decisions on a record given as consecutive blocks ``(t, y)``, yielding one :class:`FDIResult`
        per block; the filter state, the last residual and the first alarm times go from block to block
        (in ``state``), so the decisions are those of :meth:`run` on the whole record while memory holds
        one block."""
        state = self.state() if state is None else state
        for t, y in blocks:
            yield self.process(state, t, y)

    def _check_times(self, state: StreamState, t) -> float | None:
        """The sample spacing of a block that goes on from ``state`` (ValueError names ``t``)."""
        if t.size == 0:
            raise ValueError("t: empty block")
        if state.t_last is None:
            return uniform_dt(t) if t.size > 1 else state.dt
        dt = state.dt
        gap = t[0] - state.t_last
        if not abs(gap - dt) <= 1e-4 * dt + 1e-12:
            raise ValueError(f"t: block starts {gap:.6g} s after the previous one, not one sample spacing "
                             f"({dt:.6g} s)")
        if t.size > 1 and abs(uniform_dt(t) - dt) > 1e-4 * dt:
            raise ValueError("t: the sample spacing changed between blocks")
        return dt

    def _flags(self, state: StreamState, y, invalid) -> tuple[np.ndarray, np.ndarray]:
        """(frozen, lost) (T, n_y) bool for the raw readings ``y`` of a block, going on from ``state``."""
        frozen = np.zeros_like(invalid)
        if self.frozen:
            frozen, state.frozen_run = frozen_mask(y, self.frozen, state.y_raw_last, state.frozen_run)
            state.y_raw_last = np.asarray(y, dtype=np.float64)[-1].copy()
        lost = np.zeros_like(invalid)
        if self.lost:
            lost, state.lost_run = lost_mask(y, self.lost, state.lost_run)
        return frozen, lost

    def _statistics(self, state: StreamState, t, r, dt) -> tuple[np.ndarray, np.ndarray, np.ndarray | None]:
        """(live, r̃, g) of a block: the samples decided (t ≥ t_start), the differentiated residual (book
        eq-diff-residual, going on from the last residual of ``state``) and, for a CUSUM detector, its
        statistics g_i (the recursion from the last g of ``state``)."""
        live = t >= self.t_start - 1e-12
        if state.r_last is not None:
            dr = differentiated(np.concatenate([state.r_last[None], r]), dt)[1:]
        else:
            dr = differentiated(r, dt)
        g = None
        if self.cusum is not None:
            c = self.cusum
            g = np.zeros_like(r)
            k0 = int(np.argmax(live)) if live.any() else r.shape[0]     # t increases: live is a suffix
            g[k0:] = lindley((r[k0:] - c["mu"]) / c["sd"] - c["drift"], state.g if state.g is not None else 0.0)
            state.g = g[-1].copy()
        return live, dr, g

    def decide(self, r, dr, live, flagged, g=None, dr_valid=None) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """The decision rule, once, for samples (T, n_y) of any driver (whole record, blocks, one sample):
        (alarm (T, n_y), detected (T,), isolated (T, n_y)).

        * The paper's rule: sensor i alarms when r_i > τ_i (book eq-tau) at a decided sample, and is isolated
          when r̃_i > r_Δ (book eq-rdelta); ``dr_valid`` (T,) marks the samples whose r̃ has a previous
          residual (False for the first sample of a stream).
        * The CUSUM on r_i: sensor i alarms and is isolated when g_i > h_i.
        * A flagged reading (invalid, frozen or lost) alarms and isolates its sensor whatever the thresholds.

        A fault is detected at a sample where any sensor alarms."""
        if self.cusum is not None:
            over = g > self.cusum["h"]
            alarm, iso = over | flagged, over | flagged
        else:
            alarm = (live[:, None] & (r > self.tau)) | flagged
            ok = live if dr_valid is None else live & dr_valid
            iso = (ok[:, None] & (dr > self.r_delta)) | flagged
        return alarm, alarm.any(axis=-1), iso

    def _step_block(self, state: StreamState, t, y_raw, y_used, missing, invalid, y_hat, dt):
        """What every driver does once it has ŷ for a block: the statistics, the decision (:meth:`decide`),
        the first alarm times and the counts, all kept in ``state``; returns the block's arrays."""
        frozen, lost = self._flags(state, y_raw, invalid)
        flagged = invalid | frozen | lost
        r = np.abs(y_used - y_hat)
        first = state.r_last is None
        live, dr, g = self._statistics(state, t, r, dt)
        dr_valid = None
        if first:
            dr_valid = np.ones(t.shape, bool)
            dr_valid[0] = False
        alarm, det, iso = self.decide(r, dr, live, flagged, g, dr_valid)
        state.record(t, det, iso, invalid, frozen, lost, missing)
        state.r_last, state.y_last, state.t_last, state.dt = r[-1].copy(), y_used[-1].copy(), float(t[-1]), dt
        return dict(r=r, dr=dr, g=g, alarm=alarm, detected=det, isolated=iso, frozen=frozen, lost=lost)

    def process(self, state: StreamState, t, y) -> FDIResult:
        """One block of a stream (see :meth:`run_chunks`); updates ``state``."""
        t = np.asarray(t, dtype=np.float64)
        obs = self.obs
        dt = self._check_times(state, t)
        y_used, missing, invalid = screen(y, state.y_last)
        if y_used.shape[-1] != obs.system.n_y:
            raise ValueError(f"y: expected {obs.system.n_y} sensors, got {y_used.shape[-1]}")
        if state.z is None:
            if dt is None:
                raise ValueError("t: the first block needs at least 2 samples (the spacing comes from the data)")
            z = obs.design.filter(y_used, dt, z0="steady")
        else:
            z = obs.design.filter(np.concatenate([state.y_last[None], y_used]), dt, z0=state.z)[1:]
        x_hat = obs.tstar(z)
        y_hat = obs.system.h(x_hat)
        b = self._step_block(state, t, y, y_used, missing, invalid, y_hat, dt)
        state.z = z[-1].copy()
        n = y_used.shape[-1]

        def firsts(mask):
            return {i + 1: _first(t, mask[:, i]) for i in range(n) if mask[:, i].any()}
        return FDIResult(t=t, y=y_used, y_hat=y_hat, r=b["r"], dr=b["dr"], detected=b["detected"],
                         isolated=b["isolated"], tau=self.tau, r_delta=self.r_delta, t_start=self.t_start,
                         detection_time=_first(t, b["detected"]), isolation_times=firsts(b["isolated"]),
                         missing=missing, invalid=invalid, invalid_times=firsts(invalid), x_hat=x_hat, g=b["g"],
                         frozen=b["frozen"], frozen_times=firsts(b["frozen"]), lost=b["lost"],
                         lost_times=firsts(b["lost"]), alarm=b["alarm"])

    # ------------------------------------------------------------------ online
    def online(self, dt: float, nan_policy: str = "hold") -> OnlineDetector:
        """The detector one sample at a time, for a live stream (:class:`OnlineDetector`)."""
        return OnlineDetector(self, dt, nan_policy)


@dataclass
class StreamState:
    """What a detector carries from one block of a stream to the next (or from one sample to the next):
    the filter's state, the last reading and residual, the CUSUM statistics, the runs of frozen and
    missing readings, the first alarm times, and the counts."""

    z: np.ndarray | None = None
    y_last: np.ndarray | None = None     # the last reading as it entered the filter
    r_last: np.ndarray | None = None
    g: np.ndarray | None = None          # the CUSUM statistics at the last sample (CUSUM detectors)
    t_last: float | None = None
    dt: float | None = None
    detection_time: float | None = None
    isolation_times: dict = field(default_factory=dict)
    invalid_times: dict = field(default_factory=dict)
    frozen_times: dict = field(default_factory=dict)
    lost_times: dict = field(default_factory=dict)
    y_raw_last: np.ndarray | None = None     # the last reading as read (the frozen-reading check)
    frozen_run: np.ndarray | None = None     # equal consecutive readings up to it, per sensor
    lost_run: np.ndarray | None = None       # missing readings in a row up to the last one, per sensor
    n_samples: int = 0
    n_missing: int = 0

    def record(self, t, detected, isolated, invalid, frozen, lost, missing) -> None:
        """Keep the first time of each kind of alarm per sensor, and count the samples of a block."""
        if self.detection_time is None and detected.any():
            self.detection_time = float(t[np.argmax(detected)])
        for times, mask in ((self.isolation_times, isolated), (self.invalid_times, invalid),
                            (self.frozen_times, frozen), (self.lost_times, lost)):
            for i in np.flatnonzero(mask.any(axis=0)):
                times.setdefault(int(i) + 1, float(t[np.argmax(mask[:, i])]))
        self.n_samples += int(t.size)
        self.n_missing += int(missing.any(axis=-1).sum())

    def summary(self) -> dict:
        return _summary(self)


@dataclass
class OnlineStep:
    """One sample's statistics and decisions (``kkl-fdi detect -`` reports its rising edges)."""

    r: np.ndarray
    dr: np.ndarray
    detected: bool
    isolated: np.ndarray
    missing: bool
    invalid: np.ndarray                 # (n_y,) bool: the sensors whose reading was invalid
    frozen: np.ndarray                  # (n_y,) bool: the sensors whose reading is frozen
    lost: np.ndarray                    # (n_y,) bool: the sensors that are lost (missing N times in a row)
    alarm: np.ndarray                   # (n_y,) bool: the sensors that alarm (their statistic over, or flagged)
    g: np.ndarray | None = None         # (n_y,): the CUSUM statistics (CUSUM detectors)


class OnlineDetector:
    """The detector one sample at a time: :meth:`step` processes one sample on a :class:`StreamState`,
    through the same statistics and the same rule (:meth:`Detector.decide`) as the whole record; only ŷ
    comes from the observer's step-wise form (numpy, no per-sample torch call). The decisions equal
    :meth:`Detector.run` on the same record."""

    def __init__(self, det: Detector, dt: float, nan_policy: str = "hold"):
        self.det = det
        self.obs = det.obs.online(dt, nan_policy=nan_policy)
        self.state = det.state(dt)

    def step(self, t_k: float, y_k) -> OnlineStep:
        st = self.state
        t = np.array([float(t_k)])
        n_before = self.obs.n_nan
        y_raw = np.array(y_k, dtype=np.float64).reshape(1, -1)
        _, y_hat = self.obs.step(y_k)
        miss, inv = self.obs.last_flags
        y_used = self.obs.y_prev[None]   # the sample as it entered the filter (held where missing or invalid)
        missing = bool(self.obs.n_nan > n_before and miss.any())
        b = self.det._step_block(st, t, y_raw, y_used, (miss & missing)[None], inv[None], np.asarray(y_hat)[None],
                                 st.dt)
        return OnlineStep(r=b["r"][0], dr=b["dr"][0], detected=bool(b["detected"][0]), isolated=b["isolated"][0],
                          missing=missing, invalid=inv, frozen=b["frozen"][0], lost=b["lost"][0],
                          alarm=b["alarm"][0], g=None if b["g"] is None else b["g"][0].copy())

    def summary(self) -> dict:
        return _summary(self.state)


#: What an online detector reads from its stream state (first alarm times, counts, the sample spacing).
STATE_FIELDS = ("detection_time", "isolation_times", "invalid_times", "frozen_times", "lost_times", "n_samples",
                "n_missing", "dt")
for _name in STATE_FIELDS:
    setattr(OnlineDetector, _name, property(lambda self, _n=_name: getattr(self.state, _n)))


def _summary(s, n_missing: int | None = None, n_samples: int | None = None) -> dict:
    """The summary of a record or a stream (an :class:`FDIResult`, a :class:`StreamState` or an
    :class:`OnlineDetector`): first alarm times, and the counts of samples (``s.n_missing`` and
    ``s.n_samples`` unless given)."""
    return {"detected_at": s.detection_time,
            "isolated": {str(k): v for k, v in sorted(s.isolation_times.items())},
            "invalid": {str(k): v for k, v in sorted(s.invalid_times.items())},
            "frozen": {str(k): v for k, v in sorted(s.frozen_times.items())},
            "lost": {str(k): v for k, v in sorted(s.lost_times.items())},
            "samples_with_missing_readings": s.n_missing if n_missing is None else n_missing,
            "samples": s.n_samples if n_samples is None else n_samples}


def score_case(res: FDIResult, onsets: dict, window: float = 0.1) -> dict:
    """Delays and verdict inputs for one record: detection and isolation delays after each onset
    (seconds), isolations of healthy sensors, and whether each faulty sensor's own residual crossed its
    threshold within ``window`` s after its onset."""
    first = min(onsets.values()) if onsets else None
    det_delay = None
    if res.detection_time is not None and first is not None and res.detection_time >= first:
        det_delay = res.detection_time - first
    early = res.detection_time is not None and first is not None and res.detection_time < first
    per = {}
    for s, t0 in sorted(onsets.items()):
        i = s - 1
        after = res.t >= t0 - 1e-12
        own = np.flatnonzero(after & (res.t >= res.t_start) & (res.r[:, i] > res.tau[i]))
        iso = np.flatnonzero(after & res.isolated[:, i])
        per[s] = {"onset": t0,
                  "detection_delay": float(res.t[own[0]] - t0) if own.size else None,
                  "isolation_delay": float(res.t[iso[0]] - t0) if iso.size else None,
                  "detected_at_onset": bool(own.size and res.t[own[0]] - t0 <= window),
                  "isolated_at_onset": bool(iso.size and res.t[iso[0]] - t0 <= window)}
    healthy = [k for k in res.isolation_times if k not in onsets]
    before = {k: v for k, v in res.isolation_times.items() if k in onsets and v < onsets[k]}
    return {"detected": res.detection_time is not None, "detection_delay": det_delay,
            "false_alarm_before_onset": bool(early), "sensors": per,
            "isolated_healthy": sorted(healthy), "isolated_before_onset": sorted(before)}


def noisy_twins(system, design, ds, seeds, sigma: float) -> list:
    """Noisy twins of the runs of dataset ``ds``: for each noise seed, the same initial conditions,
    time grid and burn-in, with process and measurement noise w, v of standard deviation ``sigma``
    (book eq-system, the paper's system_state and system_output; w held over each sample interval). These are
    the fault-free noisy runs on which notebooks 4 and 5 calibrate thresholds and count false alarms."""
    from .data import generate
    cfg = ds.config
    return [generate(system, design, ds.x0.shape[0], cfg["seed"], cfg["t_end"], cfg["n_samples"], cfg["burn_in"],
                     sigma_w=sigma, sigma_v=sigma, noise_seed=s, x0=ds.x0) for s in seeds]


def false_alarm_fractions(stat, threshold, mask=None) -> tuple[float, float]:
    """How often a fault-free statistic of shape (runs, T, n_y) crosses its threshold (a scalar or one
    per sensor) at the samples ``mask`` selects (all when None): the fraction of runs with any crossing
    and the fraction of samples over it. With ``stat`` = r_i and the threshold τ_i this is the detection
    rule r_i > τ_i of book eq-tau; with r̃_i (book eq-diff-residual) and r_Δ the isolation rule."""
    stat = np.asarray(stat)
    over = (stat if mask is None else stat[:, mask]) > np.asarray(threshold)
    return float(over.any(axis=(1, 2)).mean()), float(over.mean())
