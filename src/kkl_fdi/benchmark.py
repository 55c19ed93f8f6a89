"""A quantitative FDI benchmark: scenarios, residual generators, decision rules, metrics.

Every method sees exactly the same records. A record is a held-out initial condition, process and
measurement noise of standard deviation σ, and at most one sensor fault (eq. (system_output)) whose
onset is drawn after the observer's transient.

**Residual sources** (each (runs, T, n_y)):

* ``r_<variant>``, ``dr_<variant>`` — the paper's r_i = |y_i − ŷ_i| and r̃_i = |Δr_i|/δ
  (eqs. residual-i, inc_residual-i) from a trained KKL observer (``paper`` or ``geometry``);
* ``nu_ukf`` — |ν_i|, the innovation of an unscented Kalman filter that knows the true model
  (:mod:`kkl_fdi.ukf`);
* ``s_bank`` — s_i = |y_i − ŷ_i^{(i)}|, sensor i against its prediction by the KKL observer trained
  without it (:mod:`kkl_fdi.bank`).

**Decision rules.** ``threshold``: alarm when a statistic exceeds its per-sensor threshold.
``cusum``: the one-sided CUSUM g_k = max(0, g_{k−1} + (u_k − μ)/s − ν) of the statistic u, with μ and s
its fault-free mean and standard deviation and drift ν (Page 1954; Basseville & Nikiforov 1993).
A method detects with one statistic and isolates with another; the isolated sensor is the one whose
normalised isolation statistic is largest at the first isolation alarm after the onset.

**Calibration** is the same for every method: each per-sensor threshold is the largest value of its
statistic over separate fault-free calibration runs (t ≥ t_start), i.e. no false alarm on the
calibration set, exactly how notebook 04 calibrates τ_emp. A multiplier m ≥ 0 scales all thresholds
of a method at once; sweeping it traces the delay versus false-alarm curve.
"""
from __future__ import annotations

import time
from dataclasses import asdict, dataclass, field

import numpy as np
import pandas as pd

from .bounds import differentiated
from .data import lhs
from .faults import KINDS, PAPER_KINDS, Fault, apply
from .simulate import rk4
from .utils import default_device

#: method → (detection source, isolation source, rule)
METHODS = {
    "paper": ("r_paper", "dr_paper", "threshold"),
    "paper-cusum-r": ("r_paper", "r_paper", "cusum"),
    "geometry": ("r_geometry", "dr_geometry", "threshold"),
    "geometry-cusum-r": ("r_geometry", "r_geometry", "cusum"),
    "geometry-cusum-dr": ("dr_geometry", "dr_geometry", "cusum"),
    "ukf": ("nu_ukf", "nu_ukf", "threshold"),
    "ukf-cusum": ("nu_ukf", "nu_ukf", "cusum"),
    "bank": ("s_bank", "s_bank", "threshold"),
    "bank-cusum": ("s_bank", "s_bank", "cusum"),
}
#: What each method is, for tables.
METHOD_LABELS = {
    "paper": "paper observer, paper rule (τ_i, r_Δ)",
    "paper-cusum-r": "paper observer, CUSUM on r_i",
    "geometry": "geometry observer, paper rule (τ_i, r_Δ)",
    "geometry-cusum-r": "geometry observer, CUSUM on r_i",
    "geometry-cusum-dr": "geometry observer, CUSUM on r̃_i",
    "ukf": "UKF (true model), innovation threshold",
    "ukf-cusum": "UKF (true model), CUSUM on |ν_i|",
    "bank": "bank of KKL observers, threshold on s_i",
    "bank-cusum": "bank of KKL observers, CUSUM on s_i",
}
DEFAULT_MAGNITUDES = {"failure": [1.0], "bias": [0.1, 0.5, 1.0], "sigmoid": [0.1, 0.5, 1.0],
                      "noise": [0.1, 0.5, 1.0], "sinusoid": [0.5, 1.0, 5.0],
                      # the field's kinds (kkl_fdi.faults): a drift of 0.01 and 0.05 rad/s reaches the small and
                      # the middle bias (0.1, 0.5 rad) at the end of the 10-s window; the wind-turbine benchmark's
                      # gain factor 1.2; an intermittent offset the size of the middle bias
                      "stuck": [1.0], "drift": [0.01, 0.05], "gain": [0.2], "intermittent": [0.5]}
#: Seeds of the benchmark's initial conditions and noise are offset by this, away from the datasets
#: (1, 2, 3), the notebooks' noise seeds and the Fig. 2 cases (10 000 + seed).
SEED_OFFSET = 50_000


@dataclass
class BenchmarkSpec:
    """The scenario grid and the evaluation settings (every field is a papermill parameter)."""

    kinds: list = field(default_factory=lambda: list(KINDS))
    magnitudes: dict = field(default_factory=lambda: {k: list(v) for k, v in DEFAULT_MAGNITUDES.items()})
    sensors: list | None = None         # 1-based; None: every sensor
    n_seeds: int = 20                   # records per (kind, sensor, magnitude)
    n_fault_free: int = 300             # fault-free evaluation records
    n_calib: int = 100                  # fault-free calibration records (separate seeds)
    sigma: float = 0.02
    t_end: float = 20.0
    onset_range: tuple = (5.0, 10.0)
    window: float = 10.0                # detection/isolation window after the onset (s)
    t_start: float = 1.0                # decisions start here (the filter transient is over)
    sigmoid_rate: float = 2.0
    ramp_rate: float = 0.1              # growth rate of noise and sinusoid amplitudes (1/s)
    frequency: float = 1.0
    intermittent_frequency: float = 0.5  # an intermittent offset is on 1 s, off 1 s
    cusum_drift: float = 1.0
    multipliers: list = field(default_factory=lambda: [0.5, 0.7, 0.85, 0.9, 0.95, 1.0, 1.05, 1.1, 1.2, 1.35, 1.5,
                                                         1.75, 2.0, 2.5, 3.0, 5.0, 10.0])
    methods: list = field(default_factory=lambda: list(METHODS))
    seed: int = 0
    chunk: int = 200                    # records evaluated at once (memory)

    def validate(self, n_y: int) -> BenchmarkSpec:
        """Raise ``ValueError`` naming the first invalid parameter."""
        for k in self.kinds:
            if k not in KINDS:
                raise ValueError(f"kinds: unknown fault kind {k!r}; choose from {KINDS}")
        for m in self.methods:
            if m not in METHODS:
                raise ValueError(f"methods: unknown method {m!r}; choose from {sorted(METHODS)}")
        if not self.methods:
            raise ValueError("methods: need at least one method")
        for k in self.kinds:
            mags = self.magnitudes.get(k)
            if not mags:
                raise ValueError(f"magnitudes: no magnitudes given for fault kind {k!r}")
            for v in mags:
                if not np.isfinite(v) or v == 0:
                    raise ValueError(f"magnitudes: {k} magnitudes must be finite and non-zero, got {v}")
                if k in ("noise", "sinusoid", "failure") and v < 0:
                    raise ValueError(f"magnitudes: a {k} amplitude must be > 0, got {v}")
                if k == "stuck" and v != 1.0:
                    raise ValueError(f"magnitudes: a stuck sensor has no magnitude; give [1.0], got {v}")
                if k == "gain" and not v > -1:
                    raise ValueError(f"magnitudes: a gain fault scales by 1 + magnitude, need > −1, got {v}")
        if self.sensors is not None:
            if not self.sensors or any(int(s) < 1 or int(s) > n_y for s in self.sensors):
                raise ValueError(f"sensors: must be 1-based sensor numbers in 1..{n_y}, got {self.sensors}")
        for name in ("n_seeds", "n_fault_free", "n_calib", "chunk"):
            if int(getattr(self, name)) < 1:
                raise ValueError(f"{name}: must be ≥ 1, got {getattr(self, name)}")
        if not self.sigma > 0:
            raise ValueError(f"sigma: must be > 0 (the UKF and the calibration need noise), got {self.sigma}")
        lo, hi = (float(v) for v in self.onset_range)
        if not (0 <= lo <= hi):
            raise ValueError(f"onset_range: need 0 ≤ lo ≤ hi, got {self.onset_range}")
        if not 0 <= self.t_start < lo:
            raise ValueError(f"t_start: must lie in [0, first onset {lo}) s, got {self.t_start}")
        if not self.window > 0:
            raise ValueError(f"window: must be > 0 s, got {self.window}")
        if hi + self.window > self.t_end + 1e-9:
            raise ValueError(f"window: {self.window} s after the latest onset ({hi} s) runs past the horizon "
                             f"t_end = {self.t_end} s")
        for name in ("sigmoid_rate", "ramp_rate", "frequency", "intermittent_frequency", "cusum_drift"):
            if not getattr(self, name) > 0:
                raise ValueError(f"{name}: must be > 0, got {getattr(self, name)}")
        if not self.multipliers or any(not m > 0 for m in self.multipliers):
            raise ValueError(f"multipliers: need positive threshold multipliers, got {self.multipliers}")
        if 1.0 not in [float(m) for m in self.multipliers]:
            raise ValueError("multipliers: must include 1.0 (the calibrated operating point)")
        return self

    def to_dict(self) -> dict:
        return asdict(self)

    @classmethod
    def from_parameters(cls, params: dict, models: dict | None = None) -> BenchmarkSpec:
        """The spec of notebook 9's parameters (``None`` keeps a field's default; ``methods=None``
        takes every method that ``models`` can run, see :func:`available_methods`)."""
        kw = {k: params[k] for k in ("sigma", "n_seeds", "n_fault_free", "n_calib", "t_end", "window",
                                      "t_start", "cusum_drift", "seed", "chunk", "sensors") if k in params}
        if params.get("onset_range") is not None:
            kw["onset_range"] = tuple(float(v) for v in params["onset_range"])
        for k in ("kinds", "magnitudes", "multipliers"):
            if params.get(k) is not None:
                kw[k] = params[k]
        if params.get("methods"):
            kw["methods"] = list(params["methods"])
        elif models is not None:
            kw["methods"] = available_methods(models)
        return cls(**kw)

    def n_records(self, n_y: int) -> int:
        """Evaluation records of the grid (faulty and fault-free), calibration records excluded."""
        n_s = len(self.sensors) if self.sensors else n_y
        return n_s * self.n_seeds * sum(len(self.magnitudes[k]) for k in self.kinds) + self.n_fault_free


# ------------------------------------------------------------------------------------- scenarios
def scenarios(spec: BenchmarkSpec, n_y: int) -> pd.DataFrame:
    """One row per evaluation record: kind (``none`` for fault-free), sensor, magnitude, seed, onset."""
    spec.validate(n_y)
    sensors = spec.sensors or list(range(1, n_y + 1))
    rows = []
    for k in spec.kinds:
        for s in sensors:
            for m in spec.magnitudes[k]:
                for j in range(spec.n_seeds):
                    rows.append({"kind": k, "sensor": int(s), "magnitude": float(m), "rep": j})
    rows += [{"kind": "none", "sensor": 0, "magnitude": 0.0, "rep": j} for j in range(spec.n_fault_free)]
    df = pd.DataFrame(rows)
    rng = np.random.default_rng(spec.seed + SEED_OFFSET)
    lo, hi = spec.onset_range
    df["onset"] = np.where(df["kind"] == "none", np.nan, rng.uniform(lo, hi, len(df)))
    df["run"] = np.arange(len(df))
    return df


def fault_of(row, spec: BenchmarkSpec, seed: int) -> list:
    if row["kind"] == "none":
        return []
    kw = {"kind": row["kind"], "sensor": int(row["sensor"]), "onset": float(row["onset"]),
          "magnitude": float(row["magnitude"])}
    if row["kind"] == "sigmoid":
        kw["rate"] = spec.sigmoid_rate
    elif row["kind"] in ("noise", "sinusoid"):
        kw["rate"] = spec.ramp_rate
        kw["frequency"] = spec.frequency
        kw["seed"] = int(seed)
    elif row["kind"] == "intermittent":
        kw["frequency"] = spec.intermittent_frequency
    return [Fault(**kw)]


def record_seed_base(seed: int, stream: int) -> int:
    """The seed base of a record set: the Latin hypercube of its initial conditions, and with the record's
    index, its noise (stream 1: calibration, 2: evaluation)."""
    return SEED_OFFSET + 1000 * int(stream) + 97 * int(seed)


def simulate_records(system, spec: BenchmarkSpec, rows: pd.DataFrame, dt: float, stream: int,
                     n_total: int, device=None) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Simulate the records of ``rows`` (t, y (B, T, n_y), x (B, T, n_x)).

    ``stream`` separates the calibration (1) and evaluation (2) sets. Record ``run`` starts from point
    ``run`` of one Latin hypercube of ``n_total`` points over the system's box (seeded by spec.seed and
    the stream), and its process noise, measurement noise and fault noise come from seeds of its own
    (spec.seed, stream, run): a record is the same whichever batch or job simulates it.
    """
    n = int(round(spec.t_end / dt)) + 1
    t = dt * np.arange(n)
    base = record_seed_base(spec.seed, stream)
    runs = rows["run"].to_numpy()
    if runs.max() >= n_total:
        raise ValueError(f"n_total: run {runs.max()} is beyond the {n_total} records of the set")
    x0_all = lhs(int(n_total), system.box, system.n_x, base)
    x0 = x0_all[runs]
    w = np.stack([spec.sigma * np.random.default_rng([base, int(r), 1]).standard_normal((n - 1, system.n_x))
                  for r in runs])
    x = rk4(system, x0, t, sigma_w=spec.sigma, noise=w, device=device)
    del w
    yc = system.h(x)
    v = np.stack([np.random.default_rng([base, int(r), 2]).standard_normal((n, system.n_y)) for r in runs])
    y = yc + spec.sigma * v
    for b, (_, row) in enumerate(rows.iterrows()):
        fl = fault_of(row, spec, seed=base + 3 + int(row["run"]))
        if fl:
            y[b] = apply(t, y[b], fl)[0]
    return t, y, x


# ------------------------------------------------------------------------------------- residuals
def sources(models: dict, system, t, y, spec: BenchmarkSpec, needed: set, device=None) -> dict:
    """The residual sources named in ``needed`` for records y (B, T, n_y), as float32 arrays."""
    out = {}
    dt = float(t[1] - t[0])
    for v in ("paper", "geometry"):
        if f"r_{v}" in needed or f"dr_{v}" in needed:
            est = models[v].estimate(t, y)
            r = np.abs(y - est.y_hat)
            out[f"r_{v}"] = r.astype(np.float32)
            out[f"dr_{v}"] = differentiated(r, dt).astype(np.float32)
    if "nu_ukf" in needed:
        from .ukf import ukf
        u = ukf(system, t, y, sigma_w=spec.sigma, sigma_v=spec.sigma, device=device)
        out["nu_ukf"] = np.abs(u["innovation"]).astype(np.float32)
    if "s_bank" in needed:
        from .bank import bank_residuals
        out["s_bank"] = bank_residuals(models["bank"], system, t, y).astype(np.float32)
    return out


def cusum(u: np.ndarray, mu, sd, drift: float, start: int = 0) -> np.ndarray:
    """One-sided CUSUM along axis −2 of u (…, T, n): g_k = max(0, g_{k−1} + (u_k − μ)/sd − ν), g = 0
    before sample ``start`` (computed by :func:`kkl_fdi.utils.lindley`, the detector's own recursion)."""
    from .utils import lindley
    e = (np.asarray(u, dtype=np.float64) - np.asarray(mu)) / np.asarray(sd) - drift
    g = np.zeros_like(e)
    g[..., start:, :] = np.moveaxis(lindley(np.moveaxis(e[..., start:, :], -2, 0), 0.0), 0, -2)
    return g


# ------------------------------------------------------------------------------------- metrics
def alarm_episodes(alarm) -> int:
    """Number of alarm episodes (rising edges, an alarm at the first sample counts as one)."""
    a = np.asarray(alarm, bool).astype(np.int8)
    return int(a[0] + np.sum(np.diff(a) == 1)) if a.size else 0


def confusion_matrix(true_sensor, isolated, n_y: int) -> pd.DataFrame:
    """Counts of true sensor (rows 1..n_y) × isolated sensor (columns 1..n_y, then 'none'); an isolated
    value of 0 (or None/NaN) means no sensor was isolated."""
    cols = [str(i) for i in range(1, n_y + 1)] + ["none"]
    M = pd.DataFrame(0, index=[str(i) for i in range(1, n_y + 1)], columns=cols)
    for s, k in zip(true_sensor, isolated):
        s = int(s)
        if not 1 <= s <= n_y:
            raise ValueError(f"true_sensor: must lie in 1..{n_y}, got {s}")
        key = "none" if k is None or (isinstance(k, float) and np.isnan(k)) or int(k) == 0 else str(int(k))
        if key not in cols:
            raise ValueError(f"isolated: must lie in 0..{n_y}, got {k}")
        M.loc[str(s), key] += 1
    M.index.name, M.columns.name = "true sensor", "isolated"
    return M


def _first_cross(cm: np.ndarray, m: float):
    """Per row of a running maximum ``cm`` (B, K): first column with cm > m (−1 if none)."""
    hit = cm > m
    first = np.argmax(hit, axis=1)
    return np.where(hit[:, -1], first, -1)


def evaluate_method(D: np.ndarray, Iso: np.ndarray, hD: np.ndarray, hI: np.ndarray, t: np.ndarray,
                    rows: pd.DataFrame, spec: BenchmarkSpec) -> pd.DataFrame:
    """Decisions of one method on records (B, T, n_y) at every multiplier; one row per (run, multiplier).

    Faulty runs: ``pre_alarm`` (an alarm in [t_start, onset)), ``delay`` (first alarm in the window after
    the onset), ``isolated`` (the sensor of the first isolation alarm in the window, 0 for none) and
    ``iso_delay``. Fault-free runs: ``fa`` (any alarm after t_start) and ``episodes`` (at each m).
    """
    ND = (D / hD).max(-1)
    NI_all = Iso / hI
    NI = NI_all.max(-1)
    argI = NI_all.argmax(-1)
    live = t >= spec.t_start - 1e-12
    onset = rows["onset"].to_numpy()
    B = len(rows)
    ff = np.isnan(onset)
    out = []
    dt = float(t[1] - t[0])
    on_ix = np.where(ff, 0, np.searchsorted(t, np.nan_to_num(onset) - 1e-12))
    K = int(np.ceil(spec.window / dt)) + 1
    idx = np.clip(on_ix[:, None] + np.arange(K)[None], 0, len(t) - 1)
    in_win = (on_ix[:, None] + np.arange(K)[None]) < len(t)
    postD = np.where(in_win, np.take_along_axis(ND, idx, 1), -np.inf)
    postI = np.where(in_win, np.take_along_axis(NI, idx, 1), -np.inf)
    cmD = np.maximum.accumulate(postD, axis=1)
    cmI = np.maximum.accumulate(postI, axis=1)
    pre_mask = live[None] & (t[None] < np.where(ff, np.inf, onset)[:, None] - 1e-12)
    preD = np.where(pre_mask, ND, -np.inf).max(1)
    allD = np.where(live[None], ND, -np.inf).max(1)
    for m in spec.multipliers:
        fd = _first_cross(cmD, m)
        fi = _first_cross(cmI, m)
        at = idx[np.arange(B), np.maximum(fi, 0)]          # the sample of the first isolation alarm
        iso = np.where(fi >= 0, argI[np.arange(B), at] + 1, 0)
        ep = np.array([alarm_episodes(ND[b, live] > m) if ff[b] else 0 for b in range(B)])
        out.append(pd.DataFrame({
            "run": rows["run"].to_numpy(), "multiplier": float(m),
            "fa": np.where(ff, allD > m, False), "episodes": ep,
            "pre_alarm": np.where(ff, False, preD > m),
            "detected": (fd >= 0) & ~ff,
            "delay": np.where((fd >= 0) & ~ff, fd * dt, np.nan),
            "isolated": np.where(ff, 0, iso),
            "iso_delay": np.where((fi >= 0) & ~ff, fi * dt, np.nan)}))
    return pd.concat(out, ignore_index=True)


# ------------------------------------------------------------------------------------- driver
def _needed(methods) -> set:
    return {s for m in methods for s in METHODS[m][:2]}


def _model_of(source: str) -> str | None:
    """The entry of ``models`` a residual source needs (None: the UKF, which needs only the system)."""
    if source == "nu_ukf":
        return None
    return "bank" if source == "s_bank" else source.split("_", 1)[1]


def available_methods(models: dict) -> list:
    """The methods whose residual sources the given ``models`` can produce."""
    return [m for m in METHODS if all(_model_of(s) in (None, *models) for s in METHODS[m][:2])]


def calibrate(src: dict, methods, t, spec: BenchmarkSpec) -> dict:
    """Per method: CUSUM statistics (μ, s of each source) and per-sensor thresholds (max over the
    calibration runs after t_start) of its detection and isolation statistics."""
    live = t >= spec.t_start - 1e-12
    start = int(np.argmax(live))
    cal = {}
    for m in methods:
        dsrc, isrc, rule = METHODS[m]
        entry = {"rule": rule}
        for role, s in (("D", dsrc), ("I", isrc)):
            u = src[s][:, live]
            entry[role] = {"source": s, "mu": u.mean(axis=(0, 1)).astype(np.float64),
                           "sd": u.std(axis=(0, 1)).astype(np.float64) + 1e-12}
            h = _stat(src, entry, role, spec, start)[:, live].max(axis=(0, 1)).astype(np.float64)
            entry[role]["h"] = np.maximum(h, 1e-12)
        cal[m] = entry
    return cal


def _stat(src, entry, role, spec, start):
    e = entry[role]
    u = src[e["source"]]
    return cusum(u, e["mu"], e["sd"], spec.cusum_drift, start) if entry["rule"] == "cusum" else u


def _check_models(system, models: dict, spec: BenchmarkSpec) -> set:
    spec.validate(system.n_y)
    need = _needed(spec.methods)
    for s in need:
        key = _model_of(s)
        if key is not None and key not in models:
            raise ValueError(f"methods: {sorted(m for m in spec.methods if s in METHODS[m][:2])} need the "
                             f"{key!r} model, which was not given")
    return need


def calibration_rows(spec: BenchmarkSpec) -> pd.DataFrame:
    return pd.DataFrame({"kind": "none", "sensor": 0, "magnitude": 0.0, "rep": range(spec.n_calib),
                         "onset": np.nan, "run": range(spec.n_calib)})


def calibrate_run(system, models: dict, spec: BenchmarkSpec, dt: float, device=None) -> dict:
    """Simulate the ``spec.n_calib`` fault-free calibration records and calibrate every method on them
    (:func:`calibrate`). Returns {'calibration', 'timing'}."""
    need = _check_models(system, models, spec)
    dev = default_device(device)
    timing, timing_src = {"simulate": 0.0, "residuals": 0.0, "decide": 0.0}, {}
    t0 = time.perf_counter()
    rows = calibration_rows(spec)
    t, y, _ = simulate_records(system, spec, rows, dt, stream=1, n_total=spec.n_calib, device=dev)
    timing["simulate"] += time.perf_counter() - t0
    src = _timed_sources(models, system, t, y, spec, need, dev, timing_src)
    timing["residuals"] = sum(timing_src.values())
    timing["sources"] = timing_src
    timing["n_records"] = int(spec.n_calib)
    return {"calibration": calibrate(src, spec.methods, t, spec), "timing": timing, "dt": float(dt)}


def chunk_rows(rows: pd.DataFrame, job: int, n_jobs: int) -> pd.DataFrame:
    """The records of chunk ``job`` of ``n_jobs``: those whose seed index (``rep``) is ``job`` modulo
    ``n_jobs``, so every chunk holds a share of every cell of the grid and of the fault-free runs."""
    if not (int(n_jobs) >= 1 and 0 <= int(job) < int(n_jobs)):
        raise ValueError(f"job: need 0 ≤ job < n_jobs, got job={job}, n_jobs={n_jobs}")
    return rows[rows["rep"] % int(n_jobs) == int(job)]


def evaluate_rows(system, models: dict, spec: BenchmarkSpec, dt: float, cal: dict, rows: pd.DataFrame,
                  n_total: int, device=None, progress: bool = False) -> dict:
    """Decisions of every method on the evaluation records ``rows`` (a subset of :func:`scenarios`,
    of ``n_total`` records in all), in batches of ``spec.chunk``. Returns {'decisions', 'timing'}."""
    need = _check_models(system, models, spec)
    dev = default_device(device)
    timing, timing_src = {"simulate": 0.0, "residuals": 0.0, "decide": 0.0}, {}
    decisions = []
    batches = [rows.iloc[i:i + spec.chunk] for i in range(0, len(rows), spec.chunk)]
    if progress:
        from tqdm import tqdm
        batches = tqdm(batches, desc="benchmark")
    n_t = 0
    for part in batches:
        t0 = time.perf_counter()
        t, y, _ = simulate_records(system, spec, part, dt, stream=2, n_total=n_total, device=dev)
        timing["simulate"] += time.perf_counter() - t0
        src = _timed_sources(models, system, t, y, spec, need, dev, timing_src)
        start = int(np.argmax(t >= spec.t_start - 1e-12))
        n_t = len(t)
        t0 = time.perf_counter()
        for m in spec.methods:
            D = _stat(src, cal[m], "D", spec, start)
            Iso = D if cal[m]["I"]["source"] == cal[m]["D"]["source"] else _stat(src, cal[m], "I", spec, start)
            dec = evaluate_method(D, Iso, cal[m]["D"]["h"], cal[m]["I"]["h"], t, part, spec)
            dec.insert(0, "method", m)
            decisions.append(dec)
        timing["decide"] += time.perf_counter() - t0
    timing["residuals"] = sum(timing_src.values())
    timing["sources"] = timing_src
    timing["n_records"] = int(len(rows))
    timing["samples_per_record"] = int(n_t)
    return {"decisions": pd.concat(decisions, ignore_index=True), "timing": timing}


def gather(spec: BenchmarkSpec, n_y: int, cal_part: dict, parts: list, dt: float) -> dict:
    """One benchmark result from its calibration and its chunks (in any order): the decisions of all
    records, sorted by method, multiplier and run, and the timings summed."""
    rows_all = scenarios(spec, n_y)
    dec = pd.concat([p["decisions"] for p in parts], ignore_index=True)
    order = {m: k for k, m in enumerate(spec.methods)}
    dec = (dec.assign(_m=dec["method"].map(order)).sort_values(["_m", "multiplier", "run"], kind="stable")
           .drop(columns="_m").reset_index(drop=True))
    if sorted(dec["run"].unique()) != sorted(rows_all["run"]):
        raise ValueError("parts: the chunks do not cover the scenario grid exactly once")
    timing = {"simulate": 0.0, "residuals": 0.0, "decide": 0.0, "sources": {}}
    for p in [cal_part] + list(parts):
        for k in ("simulate", "residuals", "decide"):
            timing[k] += p["timing"][k]
        for k, v in p["timing"]["sources"].items():
            timing["sources"][k] = timing["sources"].get(k, 0.0) + v
    timing["n_records"] = int(len(rows_all) + spec.n_calib)
    timing["samples_per_record"] = max(p["timing"].get("samples_per_record", 0) for p in parts)
    timing["jobs"] = len(parts)
    return {"scenarios": rows_all, "decisions": dec.merge(rows_all, on="run"),
            "calibration": cal_part["calibration"], "timing": timing,
            "monitored_s": spec.t_end - spec.t_start, "t_end": spec.t_end, "dt": dt, "spec": spec.to_dict()}


def run_benchmark(system, models: dict, spec: BenchmarkSpec, dt: float, device=None,
                  progress: bool = True, n_jobs: int = 1) -> dict:
    """Calibrate every method on ``spec.n_calib`` fault-free records, then evaluate them on the
    scenario grid, in one process: the same records and decisions as the book's workflow, which runs
    the calibration and each of the ``n_jobs`` chunks (:func:`chunk_rows`) as jobs of their own.
    ``models``: {'paper': KKLObserver, 'geometry': KKLObserver, 'bank': {i: KKLObserver}} as needed by
    ``spec.methods``. Returns {'scenarios', 'decisions', 'calibration', 'timing', ...}."""
    cal = calibrate_run(system, models, spec, dt, device)
    rows_all = scenarios(spec, system.n_y)
    parts = [evaluate_rows(system, models, spec, dt, cal["calibration"], chunk_rows(rows_all, k, n_jobs),
                           len(rows_all), device, progress) for k in range(n_jobs)]
    return gather(spec, system.n_y, cal, parts, dt)


def _timed_sources(models, system, t, y, spec, need, dev, timing_src):
    out = {}
    for s in sorted(need):
        if s in out:
            continue
        t0 = time.perf_counter()
        got = sources(models, system, t, y, spec, {s}, device=dev)
        el = time.perf_counter() - t0
        key = s.split("_", 1)[1] if s.startswith(("r_", "dr_")) else s
        timing_src[key] = timing_src.get(key, 0.0) + el
        out.update(got)
    return out


# ------------------------------------------------------------------------------------- summaries
ABRUPT = "abrupt (failure, bias ≥ 0.5)"
SMOOTH = "smooth and growing (sigmoid, noise, sinusoid)"
FIELD = "the field's kinds (stuck, drift, gain, intermittent)"
#: The fault kinds of the field's benchmarks that the paper lacks (:mod:`kkl_fdi.faults`).
FIELD_KINDS = tuple(k for k in KINDS if k not in PAPER_KINDS)


def fault_class(row) -> str | None:
    if row["kind"] == "failure" or (row["kind"] == "bias" and abs(row["magnitude"]) >= 0.5):
        return ABRUPT
    if row["kind"] in ("sigmoid", "noise", "sinusoid"):
        return SMOOTH
    if row["kind"] in FIELD_KINDS:
        return FIELD
    return None


def summarize(dec: pd.DataFrame, monitored_s: float, by=("method",), multiplier: float = 1.0) -> pd.DataFrame:
    """Detection rate, isolation accuracy, delays and false alarms at one threshold multiplier.

    Rates are fractions of the faulty runs of each group; false alarms come from the fault-free runs
    of each method (the same for every group of that method); ``monitored_s`` is the monitored time of
    one run (t_end − t_start), for the rate per hour."""
    d = dec[dec["multiplier"] == multiplier]
    faulty = d[d["kind"] != "none"].copy()
    free = d[d["kind"] == "none"]
    fa = free.groupby("method").apply(
        lambda g: pd.Series({"fa_runs": g["fa"].mean(), "fa_per_hour": g["episodes"].sum() / (
            len(g) * monitored_s / 3600.0)}), include_groups=False)
    g = faulty.groupby(list(by))
    res = g.apply(lambda x: pd.Series({
        "runs": len(x),
        "detection": x["detected"].mean(),
        "isolation": (x["isolated"] == x["sensor"]).mean(),
        "no_isolation": (x["isolated"] == 0).mean(),
        "delay_median": x["delay"].median(),
        "delay_p90": x["delay"].quantile(0.9),
        "iso_delay_median": x.loc[x["isolated"] == x["sensor"], "iso_delay"].median(),
        "pre_alarm": x["pre_alarm"].mean()}), include_groups=False).reset_index()
    return res.merge(fa.reset_index(), on="method", how="left")


def with_classes(dec: pd.DataFrame) -> pd.DataFrame:
    dec = dec.copy()
    dec["class"] = dec.apply(fault_class, axis=1)
    return dec


def curve(dec: pd.DataFrame, group: str | None = None) -> pd.DataFrame:
    """Delay versus false alarms along the threshold multiplier, per method (and ``group``)."""
    free = dec[dec["kind"] == "none"].groupby(["method", "multiplier"])["fa"].mean().rename("fa_runs")
    faulty = dec[dec["kind"] != "none"]
    keys = ["method", "multiplier"] + ([group] if group else [])
    det = (faulty.assign(ok=faulty["isolated"] == faulty["sensor"]).groupby(keys)
           .agg(detection=("detected", "mean"), delay_median=("delay", "median"), isolation=("ok", "mean")))
    return det.reset_index().merge(free.reset_index(), on=["method", "multiplier"])


#: The goals of the benchmark issue at the paper's noise level (fractions and seconds).
GOALS = {ABRUPT: {"detection": 0.99, "isolation": 0.95, "delay_median": 0.1, "fa_runs": 0.01},
         SMOOTH: {"detection": 0.90, "isolation": 0.80, "delay_median": None, "fa_runs": 0.01}}


def wilson(k: float, n: float, z: float = 1.96) -> tuple[float, float]:
    """Wilson score interval (95 % by default) for k successes in n trials."""
    if n <= 0:
        return (np.nan, np.nan)
    p = k / n
    den = 1 + z * z / n
    mid = (p + z * z / (2 * n)) / den
    half = z * np.sqrt(p * (1 - p) / n + z * z / (4 * n * n)) / den
    return (max(0.0, mid - half), min(1.0, mid + half))


def goal_table(dec: pd.DataFrame, monitored_s: float, multiplier: float = 1.0) -> pd.DataFrame:
    """Per method and fault class: the measured detection, isolation, median delay and false-alarm
    rate, the goals missed, and a 95 % (Wilson) interval for the false-alarm rate, which rests on
    the fault-free runs only."""
    n_free = dec[(dec["kind"] == "none") & (dec["multiplier"] == multiplier)].groupby("method").size()
    s = summarize(dec, monitored_s, by=("method", "class"), multiplier=multiplier)
    s = s[s["class"].isin(list(GOALS))]
    rows = []
    for _, r in s.iterrows():
        g = GOALS[r["class"]]
        met = {"detection": r["detection"] >= g["detection"], "isolation": r["isolation"] >= g["isolation"],
               "fa_runs": r["fa_runs"] <= g["fa_runs"]}
        if g["delay_median"] is not None:
            met["delay_median"] = bool(r["delay_median"] <= g["delay_median"])
        rows.append({"method": r["method"], "class": r["class"], "runs": int(r["runs"]),
                     "detection": r["detection"], "isolation": r["isolation"],
                     "delay_median": r["delay_median"], "delay_p90": r["delay_p90"],
                     "fa_runs": r["fa_runs"],
                     "fa_runs_95ci": "[{:.1f}, {:.1f}] %".format(*(100 * v for v in wilson(
                         r["fa_runs"] * n_free.get(r["method"], 0), n_free.get(r["method"], 0)))),
                     "fa_per_hour": r["fa_per_hour"],
                     "goals_met": all(met.values()),
                     "missed": ", ".join(k for k, v in met.items() if not v) or "—"})
    return pd.DataFrame(rows)


def operating_points(dec: pd.DataFrame, targets=(0.01, 0.001), classes=None) -> pd.DataFrame:
    """Each method at matched false-alarm rates, the way diagnosis competitions report (DXC; Kurtoglu
    et al. 2009): for every target rate, the smallest threshold multiplier of the sweep whose
    false-alarm rate on the fault-free evaluation runs is at most the target, and there the detection
    rate, isolation accuracy and median delay per fault class, with 95 % Wilson intervals.

    The operating point is chosen on the evaluation runs themselves (a point of the operating
    characteristic, not a calibration). A target below 1/n of the n fault-free runs cannot be told apart
    from zero: ``resolved`` is False there, and the point is the one with no false alarm at all, whose
    rate the Wilson interval only bounds."""
    classes = list(classes) if classes is not None else [c for c in (ABRUPT, SMOOTH, FIELD)
                                                         if (dec.get("class") == c).any()]
    free = dec[dec["kind"] == "none"].groupby(["method", "multiplier"])["fa"].agg(["sum", "count"])
    rows = []
    for m in dict.fromkeys(dec["method"]):
        f = free.loc[m].sort_index()
        n_ff = int(f["count"].iloc[0])
        for target in targets:
            ok = f[f["sum"] / f["count"] <= target + 1e-12]
            if ok.empty:
                rows.append({"method": m, "target_fa": target, "multiplier": np.nan, "resolved": False})
                continue
            mult = float(ok.index.min())
            k_fa = int(ok.loc[mult, "sum"])
            d = dec[(dec["method"] == m) & (dec["multiplier"] == mult) & (dec["kind"] != "none")]
            for cls in classes:
                g = d[d["class"] == cls]
                n, k_d, k_i = len(g), int(g["detected"].sum()), int((g["isolated"] == g["sensor"]).sum())
                rows.append({"method": m, "target_fa": target, "multiplier": mult, "resolved": target * n_ff >= 1,
                             "fa_runs": k_fa / n_ff, "fa_95ci": wilson(k_fa, n_ff), "class": cls, "runs": n,
                             "detection": k_d / n if n else np.nan, "detection_95ci": wilson(k_d, n),
                             "isolation": k_i / n if n else np.nan, "isolation_95ci": wilson(k_i, n),
                             "delay_median": g["delay"].median()})
    return pd.DataFrame(rows)


def best_method(goals: pd.DataFrame, cls: str) -> str:
    """The method of class ``cls`` that meets the false-alarm goal and has the highest isolation
    accuracy (then detection); if none meets it, the one with the fewest false alarms."""
    g = goals[goals["class"] == cls]
    ok = g[g["fa_runs"] <= GOALS[cls]["fa_runs"]]
    pool = ok if len(ok) else g.nsmallest(1, "fa_runs")
    return str(pool.sort_values(["isolation", "detection"], ascending=False).iloc[0]["method"])


def _cal_to_json(cal: dict) -> dict:
    return {m: {"rule": c["rule"], **{role: {k: np.asarray(v).tolist() if k != "source" else v
                                             for k, v in c[role].items()} for role in ("D", "I")}}
            for m, c in cal.items()}


def _cal_from_json(cal: dict) -> dict:
    return {m: {"rule": c["rule"], **{role: {k: (np.asarray(v, dtype=np.float64) if k != "source" else v)
                                             for k, v in c[role].items()} for role in ("D", "I")}}
            for m, c in cal.items()}


def save_calibration(part: dict, path, spec: BenchmarkSpec) -> None:
    from .artifacts import atomic_write_json
    atomic_write_json(path, {"spec": spec.to_dict(), "calibration": _cal_to_json(part["calibration"]),
                             "timing": part["timing"], "dt": part["dt"]})


def spec_from_dict(d: dict) -> BenchmarkSpec:
    """A :class:`BenchmarkSpec` from its saved dictionary (``to_dict``)."""
    return BenchmarkSpec(**{k: (tuple(v) if k == "onset_range" else v) for k, v in d.items()})


def load_calibration(path, spec: BenchmarkSpec | None = None) -> dict:
    """The saved calibration; refused when ``spec`` differs from the one it was made for."""
    import json
    from pathlib import Path

    from .artifacts import require
    d = json.loads(require(Path(path), "benchmark calibration").read_text())
    _check_spec(d["spec"], spec, path)
    return {"calibration": _cal_from_json(d["calibration"]), "timing": d["timing"], "dt": d["dt"],
            "spec": spec_from_dict(d["spec"])}


def _check_spec(saved: dict, spec, path) -> None:
    if spec is None:
        return
    from .artifacts import diff_keys
    bad = diff_keys(spec.to_dict(), saved)
    if bad:
        raise ValueError(f"{path}: made for another benchmark specification: " + "; ".join(bad))


def save_part(part: dict, stem, spec: BenchmarkSpec) -> None:
    """One chunk's decisions (``<stem>.csv.gz``) and timing (``<stem>.json``), each written atomically."""
    from pathlib import Path

    from .artifacts import atomic_write_bytes, atomic_write_json
    stem = Path(stem)
    import io
    buf = io.BytesIO()
    part["decisions"].to_csv(buf, index=False, compression={"method": "gzip", "mtime": 0})
    atomic_write_bytes(stem.with_name(stem.name + ".csv.gz"), buf.getvalue())
    atomic_write_json(stem.with_name(stem.name + ".json"), {"spec": spec.to_dict(), "timing": part["timing"]})


def load_part(stem, spec: BenchmarkSpec | None = None) -> dict:
    import json
    from pathlib import Path
    stem = Path(stem)
    meta = json.loads(stem.with_name(stem.name + ".json").read_text())
    _check_spec(meta["spec"], spec, stem)
    return {"decisions": pd.read_csv(stem.with_name(stem.name + ".csv.gz")), "timing": meta["timing"]}


def save_results(res: dict, directory, label: str) -> dict:
    """Write the decisions (CSV, gzip) and a JSON summary atomically under ``directory``."""
    import io
    from pathlib import Path

    from .artifacts import atomic_write_bytes, atomic_write_json
    directory = Path(directory)
    buf = io.BytesIO()
    res["decisions"].to_csv(buf, index=False, compression={"method": "gzip", "mtime": 0})
    atomic_write_bytes(directory / f"{label}_decisions.csv.gz", buf.getvalue())
    meta = {"label": label, "timing": res["timing"], "calibration": _cal_to_json(res["calibration"]),
            "monitored_s": res["monitored_s"], "dt": res["dt"], "t_end": res["t_end"], "spec": res.get("spec")}
    atomic_write_json(directory / f"{label}.json", meta)
    return meta


def load_results(directory, label: str, spec: BenchmarkSpec | None = None) -> dict:
    """The saved result of :func:`save_results` (refused when ``spec`` differs from the saved one)."""
    import json
    from pathlib import Path

    from .artifacts import require
    directory = Path(directory)
    meta = json.loads(require(directory / f"{label}.json", "benchmark").read_text())
    _check_spec(meta.get("spec") or {}, spec, directory / f"{label}.json")
    dec = pd.read_csv(require(directory / f"{label}_decisions.csv.gz", "benchmark"))
    sp = spec_from_dict(meta["spec"])
    return {"decisions": dec, "calibration": _cal_from_json(meta["calibration"]), "timing": meta["timing"],
            "monitored_s": meta["monitored_s"], "dt": meta["dt"], "t_end": meta["t_end"], "spec": meta["spec"],
            "scenarios": dec[dec["multiplier"] == dec["multiplier"].iloc[0]].drop_duplicates("run")[
                ["kind", "sensor", "magnitude", "rep", "onset", "run"]].reset_index(drop=True),
            "spec_obj": sp}


def obtain_results(system, models: dict, spec: BenchmarkSpec, dt: float, directory, label: str,
                   progress: bool = False):
    """(result, how): the saved result of ``label`` under ``directory`` when it was made for exactly
    ``spec`` (``how = "loaded"``), else the benchmark run now and saved (``"ran"``). Inside the book's
    workflow the benchmark's own jobs make it, and a missing or mismatched result raises instead."""
    from .artifacts import build_mode
    try:
        return load_results(directory, label, spec), "loaded"
    except (FileNotFoundError, ValueError) as e:
        if build_mode():
            raise RuntimeError(f"benchmark {label!r}: {e}; in the book's workflow the benchmark jobs make it "
                               "(a notebook never runs the benchmark there)") from None
    res = run_benchmark(system, models, spec, dt, progress=progress)
    save_results(res, directory, label)
    return res, "ran"


def drop_smallest(dec: pd.DataFrame) -> pd.DataFrame:
    """The decisions without the smallest magnitude of each fault kind that has several (failures and
    fault-free runs are kept): how the classes fare once the faults are not at the noise floor."""
    mags = dec[dec["kind"] != "none"].groupby("kind")["magnitude"].agg(["min", "nunique"])
    small = dec["kind"].map(lambda k: mags.loc[k, "min"] if k in mags.index and mags.loc[k, "nunique"] > 1
                            else -np.inf)
    return dec[(dec["kind"] == "none") | (dec["magnitude"].abs() > small)]


def shortfalls(dec: pd.DataFrame, monitored_s: float, method: str, cls: str) -> pd.DataFrame:
    """For one method and fault class: the (kind, magnitude) cells below the class's detection or
    isolation goal, with their rates (the "why" behind a missed goal)."""
    g = GOALS[cls]
    by = summarize(dec[dec["class"].eq(cls) | dec["kind"].eq("none")], monitored_s,
                   by=("method", "kind", "magnitude"))
    by = by[by["method"] == method]
    bad = by[(by["detection"] < g["detection"]) | (by["isolation"] < g["isolation"])]
    return bad[["kind", "magnitude", "runs", "detection", "isolation", "delay_median"]].reset_index(drop=True)


def confusion_grid(dec: pd.DataFrame, methods, n_y: int, plot, ncol: int = 4):
    """One confusion matrix (true sensor × isolated sensor, :func:`confusion_matrix`) per method of the
    faulty decisions ``dec``, each drawn by ``plot(ax, matrix, method)`` (the book passes
    :func:`kkl_fdi.plotting.confusion`; this module does not import the plotting module, so that an edit of
    it does not rerun the benchmark) on a grid of ``ncol`` columns; the unused axes are switched off.
    Returns the figure."""
    import matplotlib.pyplot as plt
    methods = list(methods)
    nrow = int(np.ceil(len(methods) / ncol))
    fig, axes = plt.subplots(nrow, ncol, figsize=(3.2 * ncol, 2.9 * nrow), squeeze=False)
    for ax, m in zip(axes.flat, methods):
        g = dec[dec["method"] == m]
        plot(ax, confusion_matrix(g["sensor"], g["isolated"], n_y), m)
    for ax in list(axes.flat)[len(methods):]:
        ax.axis("off")
    fig.tight_layout()
    return fig
