"""The benchmark's records: the scenario grid, its seeds and chunks, and the simulation of a set of records.

A record is a held-out initial condition, process and measurement noise of standard deviation σ, and at
most one sensor fault (book eq-system, the paper's system_output) whose onset is drawn after
the observer's transient. Every method sees exactly the same records, and a record is the same whichever
batch or job simulates it. The scenario classes of the summaries (abrupt, smooth and growing, the
field's kinds) are defined here too.
"""
from __future__ import annotations

from dataclasses import asdict, dataclass, field, fields

import numpy as np
import pandas as pd

from ..data import lhs
from ..faults import KINDS, PAPER_KINDS, Fault
from ..scenario import simulate_batch
from .rules import METHODS, ON_REQUEST, available_methods
from .seeds import SEED_OFFSET, record_seed_base

DEFAULT_MAGNITUDES = {"failure": [1.0], "bias": [0.1, 0.5, 1.0], "sigmoid": [0.1, 0.5, 1.0],
                      "noise": [0.1, 0.5, 1.0], "sinusoid": [0.5, 1.0, 5.0],
                      # the field's kinds (kkl_fdi.faults): a drift of 0.01 and 0.05 rad/s reaches the small and
                      # the middle bias (0.1, 0.5 rad) at the end of the 10-s window; the wind-turbine benchmark's
                      # gain factor 1.2; an intermittent offset the size of the middle bias
                      "stuck": [1.0], "drift": [0.01, 0.05], "gain": [0.2], "intermittent": [0.5]}

#: The fields of :class:`BenchmarkSpec` that are no parameter of notebook 9: the shapes of the smooth,
#: growing and intermittent faults, which the benchmark fixes.
FAULT_SHAPE = ("sigmoid_rate", "ramp_rate", "frequency", "intermittent_frequency")
#: The fields that a parameter set to None leaves at their default (the scalar ones take None as it is).
_NONE_KEEPS_DEFAULT = ("kinds", "magnitudes", "multipliers", "onset_range", "methods")


@dataclass
class BenchmarkSpec:
    """The scenario grid and the evaluation settings (every field but :data:`FAULT_SHAPE` is a parameter of
    notebook 9, :data:`PARAMETERS`)."""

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
    methods: list = field(default_factory=lambda: [m for m in METHODS if m not in ON_REQUEST])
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
        """The spec of notebook 9's parameters (:data:`PARAMETERS`; others are ignored). ``None`` keeps the
        default of ``kinds``, ``magnitudes``, ``multipliers`` and ``onset_range``; ``methods=None`` (or empty)
        takes every method that ``models`` can run, see :func:`available_methods`."""
        kw = {k: params[k] for k in PARAMETERS if k in params and k not in _NONE_KEEPS_DEFAULT}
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


#: Notebook 9's parameters that make a :class:`BenchmarkSpec` (:meth:`~BenchmarkSpec.from_parameters`): its
#: fields but :data:`FAULT_SHAPE`.
PARAMETERS = tuple(f.name for f in fields(BenchmarkSpec) if f.name not in FAULT_SHAPE)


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
    x0 = lhs(int(n_total), system.box, system.n_x, base)[runs]
    w = np.stack([np.random.default_rng([base, int(r), 1]).standard_normal((n - 1, system.n_x)) for r in runs])
    v = np.stack([np.random.default_rng([base, int(r), 2]).standard_normal((n, system.n_y)) for r in runs])
    faults = [fault_of(row, spec, seed=base + 3 + int(row["run"])) for _, row in rows.iterrows()]
    r = simulate_batch(system, x0, t, spec.sigma, w, v, faults, device=device)
    y, x = r["y"], r["x"]
    return t, y, x


def calibration_rows(spec: BenchmarkSpec) -> pd.DataFrame:
    return pd.DataFrame({"kind": "none", "sensor": 0, "magnitude": 0.0, "rep": range(spec.n_calib),
                         "onset": np.nan, "run": range(spec.n_calib)})


def chunk_rows(rows: pd.DataFrame, job: int, n_jobs: int) -> pd.DataFrame:
    """The records of chunk ``job`` of ``n_jobs``: those whose seed index (``rep``) is ``job`` modulo
    ``n_jobs``, so every chunk holds a share of every cell of the grid and of the fault-free runs."""
    if not (int(n_jobs) >= 1 and 0 <= int(job) < int(n_jobs)):
        raise ValueError(f"job: need 0 ≤ job < n_jobs, got job={job}, n_jobs={n_jobs}")
    return rows[rows["rep"] % int(n_jobs) == int(job)]


# ------------------------------------------------------------------------------------- classes
#: A bias at least this large is an abrupt fault (with a failure); smaller ones are near the noise floor.
ABRUPT_BIAS = 0.5
ABRUPT = f"abrupt (failure, bias ≥ {ABRUPT_BIAS:g})"
SMOOTH = "smooth and growing (sigmoid, noise, sinusoid)"
FIELD = "the field's kinds (stuck, drift, gain, intermittent)"


#: The fault kinds of the field's benchmarks that the paper lacks (:mod:`kkl_fdi.faults`).
FIELD_KINDS = tuple(k for k in KINDS if k not in PAPER_KINDS)


def fault_class(row) -> str | None:
    """The summaries' class of a scenario row (None: a small bias, in no class)."""
    if row["kind"] == "failure" or (row["kind"] == "bias" and abs(row["magnitude"]) >= ABRUPT_BIAS):
        return ABRUPT
    if row["kind"] in ("sigmoid", "noise", "sinusoid"):
        return SMOOTH
    if row["kind"] in FIELD_KINDS:
        return FIELD
    return None


def spec_from_dict(d: dict) -> BenchmarkSpec:
    """A :class:`BenchmarkSpec` from its saved dictionary (``to_dict``)."""
    return BenchmarkSpec(**{k: (tuple(v) if k == "onset_range" else v) for k, v in d.items()})


def smallest_magnitudes(spec: BenchmarkSpec) -> str:
    """The smallest magnitude of each fault kind of ``spec`` that has several, in words (the faults that
    :func:`kkl_fdi.benchmark.report.drop_smallest` leaves out), e.g. ``"0.1 for bias, 0.5 for sinusoid"``."""
    parts = [f"{min(spec.magnitudes[k]):g} for {k}" for k in spec.kinds if len(set(spec.magnitudes[k])) > 1]
    return ", ".join(parts) if parts else "no kind has several magnitudes"
