"""Long fault-free operation: thresholds for a stated number of false alarms per day, and the
observer after hours of phase drift.

The thresholds of Sec. III-B/C (τ_i of book eq-tau, r_Δ of book eq-rdelta (the paper's empirical_threshold)) and their
empirical versions are calibrated on 30-s runs: a false-alarm rate of a few percent per 30-s run is
dozens of alarms per day. This module simulates fault-free operation as long records (hours each, the
phases drifting as they do), runs the detector over them block by block (:meth:`kkl_fdi.fdi.Detector.process`,
memory bounded) and keeps the running maxima of r_i and r̃_i at a resolution of about a second.

* **Calibration** (:func:`calibrate`): per sensor, the maxima of r_i over blocks of ``gumbel_s`` seconds are
  fitted by a Gumbel law (the extreme-value limit of block maxima of light-tailed noise; Coles, *An
  Introduction to Statistical Modeling of Extreme Values*, 2001, ch. 3). The threshold is the block-maximum
  quantile exceeded on average ``R·gumbel_s/86 400`` times per block, R the sensor's share of the target
  rate: half of the target goes to detection (split evenly over the sensors), half to isolation (one
  r_Δ, fitted on the block maxima of max_i r̃_i).
* **CUSUM on r_i** (the benchmark's ``geometry-cusum-r``, standardised by the benchmark's fault-free μ_i, s_i):
  the running maxima of its statistics g_i are kept too, and each sensor's threshold h_i is fitted the same
  way with the whole target split over the sensors (one statistic detects and isolates).
* **Validation** (:func:`count_events`): on records of independent seeds, every maximal run of seconds in
  which a threshold is exceeded is one false alarm. The rate per hour carries an exact (Garwood) 95 %
  Poisson interval.
"""
from __future__ import annotations

import math
import time
from dataclasses import asdict, dataclass, field

import numpy as np

from .data import lhs
from .simulate import rk4
from .utils import wrap

#: Seeds of the long records are offset by this, away from the datasets, the Fig. 2 cases and the
#: benchmark (50 000).
SEED_OFFSET = 70_000
DAY_S = 86_400.0
PARTS = {"calib": 1, "eval": 2}


@dataclass
class LongRunSpec:
    """Sizes and targets of the long-run study (every field is a parameter of notebook 10)."""

    sigma: float = 0.02                 # process and measurement noise, as in the benchmark
    hours_calib: float = 6.0            # fault-free hours for the calibration (all records together)
    hours_eval: float = 24.0            # fault-free hours for the validation (independent seeds)
    record_hours: float = 2.0           # validation records last about this long (the phases drift for hours)
    calib_record_hours: float = 2.0     # calibration records likewise (the same length: one batch)
    block_s: float = 60.0               # samples decided at once (memory) and the error resolution
    max_s: float = 1.0                  # resolution of the stored running maxima
    gumbel_s: float = 10.0              # block length of the extreme-value fit
    t_start: float = 1.0                # decisions start here (the filter transient is over)
    targets_per_day: list = field(default_factory=lambda: [10.0, 1.0, 0.1])
    default_per_day: float = 1.0        # the calibration `kkl-fdi detect` uses unless told otherwise
    cusum_drifts: list = field(default_factory=lambda: [1.0, 1.5, 2.0, 3.0])   # candidate CUSUM drifts ν (in s_i)
    tail_s: float = 60.0                # block length of the CUSUM's tail check (choose_drift)
    seed: int = 0

    def validate(self) -> LongRunSpec:
        for name in ("sigma", "hours_calib", "hours_eval", "record_hours", "calib_record_hours", "block_s", "max_s",
                     "gumbel_s", "tail_s"):
            v = getattr(self, name)
            if not (isinstance(v, (int, float)) and math.isfinite(v) and v > 0):
                raise ValueError(f"{name}: must be a finite number > 0, got {v!r}")
        if not self.max_s <= self.gumbel_s <= self.block_s:
            raise ValueError(f"gumbel_s: need max_s ≤ gumbel_s ≤ block_s, got {self.max_s}, {self.gumbel_s}, "
                             f"{self.block_s}")
        if not self.max_s <= self.tail_s:
            raise ValueError(f"tail_s: need max_s ≤ tail_s, got {self.max_s}, {self.tail_s}")
        n_rec, rec_s = self.records("calib")
        if n_rec * math.floor(rec_s / self.tail_s + 1e-9) < 5:
            raise ValueError(f"tail_s: the calibration records hold fewer than 5 blocks of {self.tail_s} s for the "
                             f"CUSUM's tail check ({self.hours_calib} h in records of {self.calib_record_hours} h)")
        if not 0 <= self.t_start < self.gumbel_s:
            raise ValueError(f"t_start: must lie in [0, gumbel_s), got {self.t_start}")
        if not self.targets_per_day or any(not (math.isfinite(x) and x > 0) for x in self.targets_per_day):
            raise ValueError(f"targets_per_day: need positive false-alarm rates, got {self.targets_per_day}")
        d = self.cusum_drifts
        if (not isinstance(d, (list, tuple)) or not d or any(not (isinstance(x, (int, float)) and math.isfinite(x)
                                                                  and x >= 0) for x in d)
                or list(d) != sorted(set(d))):
            raise ValueError(f"cusum_drifts: need increasing numbers ≥ 0 (candidate CUSUM drifts), got {d!r}")
        if not any(math.isclose(self.default_per_day, x) for x in self.targets_per_day):
            raise ValueError(f"default_per_day: {self.default_per_day} is not one of targets_per_day "
                             f"{self.targets_per_day}")
        return self

    def records(self, part: str) -> tuple[int, float]:
        """(number of records, seconds per record) of a part ('calib' or 'eval')."""
        hours = {"calib": self.hours_calib, "eval": self.hours_eval}[part]
        per = {"calib": self.calib_record_hours, "eval": self.record_hours}[part]
        n = max(1, math.ceil(hours / per - 1e-9))
        return n, hours * 3600.0 / n

    def to_dict(self) -> dict:
        return asdict(self)

    @classmethod
    def from_parameters(cls, params: dict) -> LongRunSpec:
        keys = set(cls.__dataclass_fields__)
        return cls(**{k: v for k, v in params.items() if k in keys and v is not None}).validate()


def grid(spec: LongRunSpec, dt: float, part: str) -> dict:
    """Sample counts of a part: per maximum bin, per block (a whole number of bins), per record."""
    n_bin = max(1, int(round(spec.max_s / dt)))
    n_block = n_bin * max(1, int(round(spec.block_s / (n_bin * dt))))
    n_rec, rec_s = spec.records(part)
    n_blocks = max(1, int(math.ceil(rec_s / (n_block * dt) - 1e-9)))
    return {"n_bin": n_bin, "n_block": n_block, "n_records": n_rec, "n_blocks": n_blocks,
            "n_samples": n_blocks * n_block, "bin_s": n_bin * dt, "block_s": n_block * dt}


def simulate_blocks(system, spec: LongRunSpec, parts, dt: float):
    """Fault-free records of one part or several ('calib', 'eval'), block by block, all in one batch:
    yields (t (S,), x (B, S, n_x), y (B, S, n_y)), the records of the parts in order.

    Record b of a part starts from point b of a Latin hypercube over the system's box (seeded by the
    part); its process noise (σ_w = σ, held over each step as in :func:`kkl_fdi.simulate.rk4`) and
    measurement noise come from seeds of its own, so a record does not depend on how many others are
    simulated beside it. Parts simulated together need records of the same length."""
    parts = (parts,) if isinstance(parts, str) else tuple(parts)
    grids = [grid(spec, dt, p) for p in parts]
    if len({(g["n_block"], g["n_blocks"]) for g in grids}) != 1:
        raise ValueError("calib_record_hours: parts simulated together need records of one length "
                         f"(record_hours = {spec.record_hours}, calib_record_hours = {spec.calib_record_hours})")
    S, n_blocks = grids[0]["n_block"], grids[0]["n_blocks"]
    x, proc, meas = [], [], []
    for p, g in zip(parts, grids):
        base = SEED_OFFSET + 1000 * PARTS[p] + 97 * int(spec.seed)
        x.append(lhs(g["n_records"], system.box, system.n_x, base))
        proc += [np.random.default_rng([base, b, 1]) for b in range(g["n_records"])]
        meas += [np.random.default_rng([base, b, 2]) for b in range(g["n_records"])]
    x = np.concatenate(x)
    y0 = system.h(x) + spec.sigma * np.stack([m.standard_normal(system.n_y) for m in meas])
    for k in range(n_blocks):
        # block k holds samples k·S+1 … (k+1)·S; sample 0 (t = 0) leads block 0
        t = dt * np.arange(k * S, (k + 1) * S + 1)
        w = np.stack([spec.sigma * p.standard_normal((S, system.n_x)) for p in proc])
        xs = rk4(system, x, t, sigma_w=spec.sigma, noise=w)
        x = xs[:, -1]
        v = np.stack([m.standard_normal((S, system.n_y)) for m in meas])
        y = system.h(xs[:, 1:]) + spec.sigma * v
        if k == 0:
            yield t, xs, np.concatenate([y0[:, None], y], axis=1)
        else:
            yield t[1:], xs[:, 1:], y


def _bin_max(a: np.ndarray, n_bin: int) -> np.ndarray:
    """Maxima of (T, n) over consecutive bins of ``n_bin`` samples (T a multiple of n_bin)."""
    return a.reshape(-1, n_bin, a.shape[-1]).max(axis=1)


def run_part(obs, spec: LongRunSpec, part: str, dt: float, progress=None) -> dict:
    """:func:`run_parts` for one part."""
    return run_parts(obs, spec, (part,), dt, progress)[part]


def run_parts(obs, spec: LongRunSpec, parts, dt: float, progress=None, cusum: dict | None = None) -> dict:
    """Run the observer and the residual evaluation over the fault-free records of ``parts`` (simulated
    in one batch, see :func:`simulate_blocks`). Returns {part: result}; each result holds per record:
    ``r_max``, ``dr_max`` (B, bins, n_y), the maxima of r_i and r̃_i in each bin of about ``max_s``
    seconds (0 before t_start); ``err_rmse``, ``err_max`` (B, blocks), the wrapped estimation error of
    the unmeasured states in each block (phases on the circle); ``drift`` (B, blocks), the mean of the
    unwrapped phases at the block's end; ``t_bin``, ``t_block`` (end times); and the timing (simulation,
    detection, samples; a batch's times are shared among its parts by their records). With ``cusum``
    ({'mu', 'sd', 'drift'}), also ``g_max`` (B, bins, n_y), the maxima of the CUSUM statistics on r_i, and
    ``g_nu_max`` (B, bins, n_y, D), those of the same CUSUM with each candidate drift of ``spec.cusum_drifts``
    (g_i ← max(0, g_i + (r_i − μ_i)/s_i − ν), from t_start on, as the detector computes it)."""
    from .fdi import Detector
    from .utils import lindley
    spec.validate()
    parts = tuple(parts)
    system = obs.system
    grids = {p: grid(spec, dt, p) for p in parts}
    counts = [grids[p]["n_records"] for p in parts]
    B, n_bin = sum(counts), grids[parts[0]]["n_bin"]
    det = Detector(obs, tau=np.inf, r_delta=np.inf, t_start=spec.t_start,
                   cusum=None if cusum is None else {**cusum, "h": np.inf})
    states = [det.state() for _ in range(B)]
    nus = np.asarray(spec.cusum_drifts, dtype=np.float64) if cusum is not None else np.zeros(0)
    g_nu = np.zeros((B, system.n_y, nus.size))          # the candidate CUSUMs' state, carried over blocks
    un = [j for j in range(system.n_x) if j not in system.measured]
    r_max, dr_max, g_max, e_rmse, e_max, drift = [], [], [], [], [], []
    t_sim = t_det = 0.0
    t0 = time.perf_counter()
    t_bin, t_block = [], []
    carry_t = carry_r = carry_dr = carry_g = None
    for t, x, y in simulate_blocks(system, spec, parts, dt):
        t1 = time.perf_counter()
        t_sim += t1 - t0
        rb, db, gb, er, em = [], [], [], [], []
        for b in range(B):
            res = det.process(states[b], t, y[b])
            live = (res.t >= spec.t_start - 1e-12)[:, None]
            r, dr = np.where(live, res.r, 0.0), np.where(live, res.dr, 0.0)
            gd = np.zeros((r.shape[0], system.n_y, nus.size))
            if cusum is not None and live.any():
                k0 = int(np.argmax(live[:, 0]))
                u = (np.asarray(res.r[k0:], dtype=np.float64) - det.cusum["mu"]) / det.cusum["sd"]
                gd[k0:] = lindley(u[:, :, None] - nus, g_nu[b])
                g_nu[b] = gd[-1]
            gb.append(np.concatenate([res.g if cusum is not None else r[:, :0], gd.reshape(r.shape[0], -1)], axis=1))
            e = res.x_hat[:, un] - x[b][:, un]
            if system.phase_symmetric:
                e = wrap(e)
            rb.append(r)
            db.append(dr)
            er.append(float(np.sqrt(np.mean(e ** 2))))
            em.append(float(np.abs(e).max()))
        r, dr, g = np.stack(rb), np.stack(db), np.stack(gb)
        if carry_r is not None:           # block 0 has one sample more (t = 0): it goes to the next bin set
            r, dr = np.concatenate([carry_r, r], axis=1), np.concatenate([carry_dr, dr], axis=1)
            g = np.concatenate([carry_g, g], axis=1)
            t = np.concatenate([carry_t, t])
        n_full = (r.shape[1] // n_bin) * n_bin
        carry_t, carry_r, carry_dr, carry_g = t[n_full:], r[:, n_full:], dr[:, n_full:], g[:, n_full:]
        r_max.append(np.stack([_bin_max(a[:n_full], n_bin) for a in r]))
        dr_max.append(np.stack([_bin_max(a[:n_full], n_bin) for a in dr]))
        if cusum is not None:
            g_max.append(np.stack([_bin_max(a[:n_full], n_bin) for a in g]))
        t_bin.append(t[:n_full][n_bin - 1::n_bin])
        e_rmse.append(er)
        e_max.append(em)
        drift.append(x[:, -1].mean(axis=-1))
        t_block.append(float(t[-1]))
        t0 = time.perf_counter()
        t_det += t0 - t1
        if progress is not None:
            progress(len(t_block), grids[parts[0]]["n_blocks"])
    arrays = {"r_max": np.concatenate(r_max, axis=1).astype(np.float32),
              "dr_max": np.concatenate(dr_max, axis=1).astype(np.float32),
              "err_rmse": np.array(e_rmse).T, "err_max": np.array(e_max).T, "drift": np.array(drift).T}
    if cusum is not None:
        G = np.concatenate(g_max, axis=1).astype(np.float32)
        n_y = system.n_y
        arrays["g_max"] = G[..., :n_y]
        arrays["g_nu_max"] = G[..., n_y:].reshape(*G.shape[:2], n_y, nus.size)
    out, a = {}, 0
    for p, n in zip(parts, counts):
        g = grids[p]
        out[p] = {"part": p, **{k: v[a:a + n] for k, v in arrays.items()},
                  "t_bin": np.concatenate(t_bin), "t_block": np.array(t_block),
                  "timing": {"simulate": t_sim * n / B, "detect": t_det * n / B,
                             "samples": int(n * (g["n_samples"] + 1)), "records": n,
                             "record_s": float(g["n_samples"] * dt), "batch_records": B},
                  "grid": g, "dt": float(dt),
                  "cusum": None if cusum is None else {**{k: np.asarray(v, dtype=np.float64).tolist()
                                                          for k, v in cusum.items()}, "drifts": nus.tolist()}}
        a += n
    return out


# ----------------------------------------------------------------------------------- calibration
def block_maxima(m: np.ndarray, n: int) -> np.ndarray:
    """Maxima over consecutive groups of ``n`` bins of per-bin maxima (B, bins, k) → (B·blocks, k); a
    trailing partial group is dropped."""
    B, T, k = m.shape
    n_full = (T // n) * n
    return m[:, :n_full].reshape(B, -1, n, k).max(axis=2).reshape(-1, k)


def gumbel_threshold(maxima: np.ndarray, p_exceed: float) -> dict:
    """Fit a Gumbel law to block maxima (maximum likelihood) and return the level exceeded with
    probability ``p_exceed`` per block, with the fit and the sample it rests on."""
    from scipy.stats import gumbel_r
    maxima = np.asarray(maxima, dtype=np.float64)
    if maxima.size < 5:
        raise ValueError(f"maxima: need at least 5 block maxima for a fit, got {maxima.size}")
    loc, scale = gumbel_r.fit(maxima)
    level = float(gumbel_r.isf(p_exceed, loc, scale))
    return {"level": level, "loc": float(loc), "scale": float(scale), "blocks": int(maxima.size),
            "largest_seen": float(maxima.max()), "p_exceed": float(p_exceed)}


def calibrate(part: dict, spec: LongRunSpec) -> dict:
    """Thresholds per target rate (false alarms per day, detection and isolation together): τ_i per
    sensor and one r_Δ, each from a Gumbel fit to block maxima of the calibration records."""
    n_g = max(1, int(round(spec.gumbel_s / part["grid"]["bin_s"])))
    block_s = n_g * part["grid"]["bin_s"]
    R = block_maxima(part["r_max"], n_g)                       # (blocks, n_y)
    D = block_maxima(part["dr_max"].max(axis=-1, keepdims=True), n_g)[:, 0]
    n_y = R.shape[1]
    out = {}
    for target in spec.targets_per_day:
        det_fits = [gumbel_threshold(R[:, i], target / 2 / n_y * block_s / DAY_S) for i in range(n_y)]
        iso_fit = gumbel_threshold(D, target / 2 * block_s / DAY_S)
        out[_key(target)] = {"false_alarms_per_day": float(target), "tau": [f["level"] for f in det_fits],
                             "r_delta": iso_fit["level"], "fits": {"detection": det_fits, "isolation": iso_fit},
                             "block_s": block_s}
    hours = part["r_max"].shape[0] * part["timing"]["record_s"] / 3600.0
    return {"calibrations": out, "calibration_hours": hours,
            "extrapolation": {_key(x): DAY_S / x * 2 * n_y / (hours * 3600.0) for x in spec.targets_per_day}}


def calibrate_cusum(part: dict, spec: LongRunSpec, g: np.ndarray | None = None) -> dict:
    """CUSUM thresholds h_i per target rate: Gumbel fits to block maxima of g_i (``g``, default the
    benchmark drift's ``g_max``), the target split evenly over the sensors (g_i detects and isolates at once)."""
    n_g = max(1, int(round(spec.gumbel_s / part["grid"]["bin_s"])))
    block_s = n_g * part["grid"]["bin_s"]
    G = block_maxima(part["g_max"] if g is None else g, n_g)
    n_y = G.shape[1]
    out = {}
    for target in spec.targets_per_day:
        fits = [gumbel_threshold(G[:, i], target / n_y * block_s / DAY_S) for i in range(n_y)]
        out[_key(target)] = {"false_alarms_per_day": float(target), "h": [f["level"] for f in fits],
                             "fits": fits, "block_s": block_s}
    return out


def tail_check(maxima: np.ndarray) -> dict:
    """Are these block maxima light-tailed, as the Gumbel extrapolation of :func:`gumbel_threshold`
    assumes? A generalised extreme-value law is fitted (maximum likelihood, from the Gumbel fit; Coles,
    2001, ch. 3): its shape ξ = 0 is the Gumbel law, ξ < 0 a bounded tail, ξ > 0 a heavy (Fréchet) tail,
    whose rare levels lie far above the Gumbel extrapolation. A CUSUM whose drift lies below the
    residual's slow local excursions adds them up for minutes, and its maxima are heavy-tailed. Holds
    when the fitted ξ ≤ 0."""
    from scipy.stats import genextreme, gumbel_r
    m = np.asarray(maxima, dtype=np.float64)
    if m.size < 5:
        raise ValueError(f"maxima: need at least 5 block maxima for a fit, got {m.size}")
    if not np.all(np.isfinite(m)) or np.ptp(m) == 0:
        raise ValueError(f"maxima: need finite block maxima that vary for a tail fit, got {m.size} from "
                         f"{m.min()} to {m.max()}")
    loc, scale = gumbel_r.fit(m)
    c, loc, scale = genextreme.fit(m, 0.0, loc=loc, scale=scale)
    xi = float(-c)                                      # scipy's shape c is −ξ
    return {"xi": xi, "loc": float(loc), "scale": float(scale), "blocks": int(m.size),
            "largest": float(m.max()), "holds": bool(xi <= 0)}


def choose_drift(part: dict, spec: LongRunSpec) -> dict:
    """The long-run CUSUM's drift ν_i per sensor, from the calibration records only: the smallest candidate
    of ``spec.cusum_drifts`` whose maxima of g_i over blocks of ``spec.tail_s`` seconds (the residual's slow
    excursions last minutes) pass :func:`tail_check` (the light tail that the Gumbel extrapolation to a day
    assumes). A sensor where none passes takes the largest, marked
    ``holds = False``. A smaller ν detects a smaller mean shift of r_i sooner (Page's CUSUM, ν half the
    shift it is tuned for; Basseville & Nikiforov 1993, §2.2); a ν below the residual's slow local
    excursions makes g_i add them up for minutes. Returns {'drift': [ν_i], 'index': [j_i], 'holds': [bool],
    'checks': [[tail_check per candidate] per sensor]}."""
    n_g = max(1, int(round(spec.tail_s / part["grid"]["bin_s"])))
    G = part["g_nu_max"]
    nus = list(part["cusum"]["drifts"])
    checks, index = [], []
    for i in range(G.shape[2]):
        ci = [tail_check(block_maxima(G[:, :, i, j:j + 1], n_g)[:, 0]) for j in range(len(nus))]
        checks.append(ci)
        index.append(next((j for j, c in enumerate(ci) if c["holds"]), len(nus) - 1))
    return {"drift": [float(nus[j]) for j in index], "index": index, "checks": checks,
            "holds": [bool(checks[i][j]["holds"]) for i, j in enumerate(index)]}


def chosen_g(part: dict, index) -> np.ndarray:
    """The maxima of g_i at drift index j_i per sensor: (B, bins, n_y) out of ``g_nu_max``."""
    G = part["g_nu_max"]
    return np.stack([G[:, :, i, j] for i, j in enumerate(index)], axis=-1)


def count_cusum_events(part: dict, h, g: np.ndarray | None = None) -> dict:
    """False alarms of CUSUM thresholds h_i on fault-free records (episodes of some g_i > h_i; ``g`` the
    maxima of the statistics, default the benchmark drift's ``g_max``)."""
    e = ((part["g_max"] if g is None else g) > np.asarray(h, dtype=np.float64)).any(axis=-1)
    hours = e.shape[0] * part["timing"]["record_s"] / 3600.0
    return {"hours": hours, **_alarm_rate(episodes(e), hours)}


def _alarm_rate(k: int, hours: float) -> dict:
    """k false alarms over ``hours``: the count, the rates per hour and per day, their 95 % intervals."""
    lo, hi = poisson_interval(k, hours)
    return {"alarms": k, "per_hour": k / hours, "per_hour_95ci": [lo, hi], "per_day": 24 * k / hours,
            "per_day_95ci": [24 * lo, 24 * hi]}


def _key(per_day: float) -> str:
    return f"{float(per_day):g}"


def poisson_interval(k: int, exposure: float, level: float = 0.95) -> tuple[float, float]:
    """Exact (Garwood) interval for a Poisson rate from ``k`` events over ``exposure``."""
    from scipy.stats import chi2
    a = (1 - level) / 2
    lo = 0.0 if k == 0 else chi2.ppf(a, 2 * k) / 2
    hi = chi2.ppf(1 - a, 2 * k + 2) / 2
    return lo / exposure, hi / exposure


def episodes(exceed: np.ndarray) -> int:
    """Maximal runs of True along the last axis, summed (each run is one false alarm)."""
    e = np.asarray(exceed, bool)
    if e.size == 0:
        return 0
    return int(e[..., 0].sum() + (np.diff(e.astype(np.int8), axis=-1) == 1).sum())


def count_events(part: dict, tau, r_delta: float) -> dict:
    """False alarms of thresholds (τ, r_Δ) on fault-free records: detection episodes (some r_i > τ_i),
    isolation episodes (some r̃_i > r_Δ) and alarms of either kind, with rates per hour and per day and
    95 % intervals; also the fraction of 30-s stretches with an alarm, to compare with the
    per-run rates of notebooks 04 and 05."""
    tau = np.asarray(tau, dtype=np.float64)
    det = (part["r_max"] > tau).any(axis=-1)                  # (B, bins)
    iso = (part["dr_max"] > float(r_delta)).any(axis=-1)
    hours = det.shape[0] * part["timing"]["record_s"] / 3600.0
    out = {"hours": hours}
    for name, e in (("detection", det), ("isolation", iso), ("any", det | iso)):
        out[name] = _alarm_rate(episodes(e), hours)
    n30 = max(1, int(round(30.0 / part["grid"]["bin_s"])))
    full = (det.shape[1] // n30) * n30
    runs = (det | iso)[:, :full].reshape(det.shape[0], -1, n30).any(axis=-1)
    out["fraction_of_30s_stretches"] = float(runs.mean()) if runs.size else float("nan")
    return out


# ----------------------------------------------------------------------------------- the cost
def cost_of_thresholds(obs, settings: dict, sigma: float = 0.02, n_seeds: int = 8, n_fault_free: int = 300,
                       seed: int = 0, cusum_settings: dict | None = None) -> tuple:
    """Decisions of the paper rule with each threshold setting ``{label: (tau, r_delta)}`` on records of the
    benchmark's scenario grid at noise ``sigma`` (:mod:`kkl_fdi.benchmark`, its default grid and seeds:
    the first ``n_seeds`` seeds of every cell and the first ``n_fault_free`` fault-free records are the
    benchmark page's own records). ``cusum_settings`` ({label: {'mu', 'sd', 'drift', 'h'}}) adds CUSUM
    detectors on r_i (a per-sensor ``drift`` allowed). Returns (decisions, monitored seconds per record); the
    decisions carry ``first_alarm``, the time of each record's first detection alarm (NaN for none), which
    shows when a fault-free record's false alarm came: a record is a start of the observer."""
    import pandas as pd

    from . import benchmark as bm
    spec = bm.BenchmarkSpec(sigma=sigma, methods=["geometry"], multipliers=[1.0], seed=seed).validate(obs.system.n_y)
    rows_all = bm.scenarios(spec, obs.system.n_y)
    keep = np.where(rows_all["kind"] == "none", rows_all["rep"] < n_fault_free, rows_all["rep"] < n_seeds)
    rows = rows_all[keep]
    out = []
    for part, t, src in _geometry_records(obs, spec, rows, 2, len(rows_all), {"r_geometry", "dr_geometry"}):
        for label, (tau, r_delta) in settings.items():
            hI = np.full(obs.system.n_y, float(r_delta))
            dec = bm.evaluate_method(src["r_geometry"], src["dr_geometry"], np.asarray(tau, float), hI, t, part, spec)
            dec.insert(0, "method", label)
            out.append(dec.assign(first_alarm=_first_alarm(src["r_geometry"], np.asarray(tau, float), t, spec.t_start)))
        start = int(np.argmax(t >= spec.t_start - 1e-12))
        for label, c in (cusum_settings or {}).items():
            g = bm.cusum(src["r_geometry"], c["mu"], c["sd"], np.asarray(c["drift"], float), start)
            h = np.asarray(c["h"], float)
            dec = bm.evaluate_method(g, g, h, h, t, part, spec)
            dec.insert(0, "method", label)
            out.append(dec.assign(first_alarm=_first_alarm(g, h, t, spec.t_start)))
    dec = pd.concat(out, ignore_index=True).merge(rows_all, on="run")
    return bm.with_classes(dec), spec.t_end - spec.t_start


def _geometry_records(obs, spec, rows, stream: int, n_total: int, need: set):
    """The benchmark's records ``rows`` (of ``n_total`` in its ``stream``), in batches of ``spec.chunk``,
    with the geometry observer's residual sources ``need``: yields (rows of the batch, t, sources)."""
    from . import benchmark as bm
    dt = float(obs.meta["dt"])
    for i in range(0, len(rows), spec.chunk):
        part = rows.iloc[i:i + spec.chunk]
        t, y, _ = bm.simulate_records(obs.system, spec, part, dt, stream=stream, n_total=n_total)
        yield part, t, bm.sources({"geometry": obs}, obs.system, t, y, spec, need)


def start_maxima(obs, cusum: dict, bench_spec: dict) -> np.ndarray:
    """The largest CUSUM statistic g_i from t_start on, per fault-free calibration record of a benchmark run
    (its ``spec``, the records its own thresholds are calibrated on, seeds apart from its evaluation
    records and from the long records): (n_calib, n_y). Each record is a start of the observer, from a
    point of the initial-condition box, a regime that long operation visits only once."""
    from . import benchmark as bm
    spec = bm.BenchmarkSpec.from_parameters(bench_spec).validate(obs.system.n_y)
    out = []
    for _, t, src in _geometry_records(obs, spec, bm.calibration_rows(spec), 1, spec.n_calib, {"r_geometry"}):
        start = int(np.argmax(t >= spec.t_start - 1e-12))
        g = bm.cusum(src["r_geometry"], cusum["mu"], cusum["sd"], np.asarray(cusum["drift"], float), start)
        out.append(g[:, start:].max(axis=1))
    return np.concatenate(out)


def with_start(cu: dict, maxima: np.ndarray, evalp: dict) -> dict:
    """The CUSUM calibration ``cu`` (of :func:`summarize`) with each h_i raised to at least the largest g_i
    over the starts ``maxima`` (:func:`start_maxima`; the benchmark's own rule for its thresholds), so that
    a start raises no more false alarms than the benchmark's calibrated rate; the daily fit's h_i and the
    starts' are kept beside, and the validation is counted again with the raised h_i."""
    m = np.asarray(maxima, dtype=np.float64).max(axis=0)
    ch = cu.get("drift_choice")
    ge = chosen_g(evalp, ch["index"]) if ch is not None else None
    cal, val = {}, {}
    for k, c in cu["calibration"].items():
        h = np.maximum(np.asarray(c["h"], dtype=np.float64), m)
        cal[k] = {**c, "h": h.tolist(), "h_daily": list(c["h"]), "h_start": m.tolist()}
        val[k] = count_cusum_events(evalp, h, ge)
    return {**cu, "calibration": cal, "validation": val, "starts": {"records": int(len(maxima)),
                                                                      "largest": m.tolist()}}


def _first_alarm(D: np.ndarray, h: np.ndarray, t: np.ndarray, t_start: float) -> np.ndarray:
    """Per record of (B, T, n_y) statistics: the time of the first sample from t_start on where some
    D_i > h_i (the benchmark's detection rule), NaN where there is none."""
    hit = ((D / h).max(-1) > 1.0) & (t >= t_start - 1e-12)[None]
    return np.where(hit.any(axis=1), t[np.argmax(hit, axis=1)], np.nan)


# ----------------------------------------------------------------------------------- artefacts
ARRAYS = ("r_max", "dr_max", "t_bin", "t_block", "err_rmse", "err_max", "drift")


def part_stem(root, part: str):
    from pathlib import Path
    return Path(root) / "longrun" / part


def save_part(part: dict, stem, spec: LongRunSpec, observer: dict) -> None:
    """``<stem>.npz`` (the arrays) and then ``<stem>.json`` (spec, observer, grid, timing), each written
    atomically; :func:`load_part` refuses a pair that does not belong together."""
    import hashlib
    import io
    from pathlib import Path

    from .artifacts import atomic_write_bytes, atomic_write_json
    stem = Path(stem)
    buf = io.BytesIO()
    np.savez_compressed(buf, **{k: part[k] for k in ARRAYS + ("g_max", "g_nu_max") if k in part})
    blob = buf.getvalue()
    atomic_write_bytes(stem.with_suffix(".npz"), blob)
    meta = {k: part.get(k) for k in ("part", "timing", "grid", "dt", "cusum")}
    atomic_write_json(stem.with_suffix(".json"), {**meta, "spec": spec.to_dict(), "observer": observer,
                                                  "npz_sha256": hashlib.sha256(blob).hexdigest()})


def load_part(stem, spec: LongRunSpec | None = None, observer: dict | None = None) -> dict:
    import json
    from pathlib import Path

    from .artifacts import require, sha256_file
    stem = Path(stem)
    meta = json.loads(require(stem.with_suffix(".json"), "long-run part").read_text())
    npz = require(stem.with_suffix(".npz"), "long-run part")
    if sha256_file(npz) != meta["npz_sha256"]:
        raise ValueError(f"long-run part {npz}: not the file {stem.with_suffix('.json').name} was saved with")
    if spec is not None and meta["spec"] != spec.to_dict():
        raise ValueError(f"long-run part {stem}: made with other settings; rerun it")
    if observer is not None and meta["observer"].get("weights_sha256") != observer.get("weights_sha256"):
        raise ValueError(f"long-run part {stem}: made with another observer; rerun it")
    with np.load(npz) as z:
        arrays = {k: z[k] for k in ARRAYS + ("g_max", "g_nu_max") if k in z.files}
    return {**meta, **arrays}


def summarize(calib: dict, evalp: dict, spec: LongRunSpec, short: dict) -> dict:
    """Calibration and validation in one dictionary: per target, the thresholds and the false alarms
    measured on the validation records; the same for the 30-s thresholds ``short`` ({'tau', 'r_delta'})."""
    cal = calibrate(calib, spec)
    val = {k: count_events(evalp, c["tau"], c["r_delta"]) for k, c in cal["calibrations"].items()}
    out = {"calibration": cal, "validation": val,
           "short": {**short, "validation": count_events(evalp, short["tau"], short["r_delta"])},
           "eval_hours": val[_key(spec.default_per_day)]["hours"], "default": _key(spec.default_per_day),
           "timing": {"calib": calib["timing"], "eval": evalp["timing"]}}
    if "g_max" in calib and "g_max" in evalp:
        if calib.get("cusum") != evalp.get("cusum"):
            raise ValueError("cusum: the calibration and validation parts used other CUSUM settings; rerun them")
        cb = calibrate_cusum(calib, spec)
        bench = {"drift": calib["cusum"]["drift"], "calibration": cb,
                 "validation": {k: count_cusum_events(evalp, c["h"]) for k, c in cb.items()}}
        if "g_nu_max" in calib and "g_nu_max" in evalp:
            ch = choose_drift(calib, spec)
            cc = calibrate_cusum(calib, spec, chosen_g(calib, ch["index"]))
            ge = chosen_g(evalp, ch["index"])
            val = {k: count_cusum_events(evalp, c["h"], ge) for k, c in cc.items()}
            settings = {**calib["cusum"], "drift": ch["drift"]}
            del settings["drifts"]
        else:                               # records of an older build: the benchmark's drift
            ch, cc, val, settings = None, cb, bench["validation"], calib["cusum"]
        out["cusum"] = {"settings": settings, "drift_choice": ch, "calibration": cc, "validation": val,
                        "benchmark_drift": bench}
    return out


def daily_values(summary: dict) -> dict:
    """What ``thresholds_daily.json`` keeps: each calibration's τ_i, r_Δ, target and measured rate."""
    out = {}
    for k, c in summary["calibration"]["calibrations"].items():
        v = summary["validation"][k]["any"]
        out[k] = {"false_alarms_per_day": c["false_alarms_per_day"], "tau": c["tau"], "r_delta": c["r_delta"],
                  "measured_per_day": v["per_day"], "measured_per_day_95ci": v["per_day_95ci"],
                  "validation_hours": summary["validation"][k]["hours"]}
    res = {"calibrations": out, "default": summary["default"]}
    if "cusum" in summary:
        cu = summary["cusum"]
        res["cusum"] = {**{k: cu["settings"][k] for k in ("mu", "sd", "drift")},
                        "variant": summary.get("observer", {}).get("variant"),
                        "t_start": summary.get("spec", {}).get("t_start", 1.0), "calibrations": {
            k: {"false_alarms_per_day": c["false_alarms_per_day"], "h": c["h"],
                "measured_per_day": cu["validation"][k]["per_day"],
                "measured_per_day_95ci": cu["validation"][k]["per_day_95ci"],
                "validation_hours": cu["validation"][k]["hours"]} for k, c in cu["calibration"].items()}}
    if "method" in summary:
        res["method"] = summary["method"]
    return res


#: The methods of ``kkl-fdi detect --method`` and the benchmark methods of the geometry observer they are.
CLI_METHODS = {"paper": "geometry", "cusum-r": "geometry-cusum-r"}


def _rates(dec, names: dict):
    """Isolation accuracy and detection over the faulty records, false alarms per fault-free record, of
    the methods ``names`` ({method in ``dec``: the name to give it}), at multiplier 1."""
    import pandas as pd
    one = dec[(dec["multiplier"] == 1.0) & dec["method"].isin(list(names))]
    d = one[one["kind"] != "none"]
    rates = d.assign(ok=d["isolated"] == d["sensor"]).groupby("method").agg(
        isolation=("ok", "mean"), detection=("detected", "mean"), runs=("run", "size"))
    free = one[one["kind"] == "none"].groupby("method")["fa"].mean()
    rates = rates.join(pd.Series(free, name="fa_runs"))
    rates.index = [names[m] for m in rates.index]
    return rates


def choose_method(dec, label: str, validation: dict | None = None, target: float | None = None,
                  cost=None, cost_labels: dict | None = None) -> dict:
    """The detector that ``kkl-fdi detect`` uses by default, of the methods it offers (:data:`CLI_METHODS`).

    A method qualifies when its default long-run thresholds hold their target on the validation records:
    the 95 % interval of its measured false alarms per day reaches down to ``target`` (``validation``:
    {method: {'per_day', 'per_day_95ci'}}; without it every method qualifies). Of those, the default is
    the one with the highest isolation accuracy over every faulty record (then detection): with ``cost``
    (decisions of :func:`cost_of_thresholds`, ``cost_labels`` {method: its setting there}), at the default
    long-run thresholds, the detector that ``kkl-fdi detect`` runs; else on the benchmark run ``label`` at
    the benchmark's calibrated thresholds. When none qualifies, the one with the fewest false alarms per
    day. The benchmark's rates are reported beside the cost's either way."""
    name = {v: k for k, v in CLI_METHODS.items()}
    bench = _rates(dec, name)
    if bench.empty:
        raise ValueError(f"benchmark {label}: has none of the methods {sorted(CLI_METHODS.values())}")
    if cost is not None:
        rates = _rates(cost, {v: k for k, v in cost_labels.items()})
        missing = sorted(set(cost_labels) - set(rates.index))
        if missing:
            raise ValueError(f"cost: no decisions of the setting(s) {[cost_labels[m] for m in missing]}")
        for c in ("isolation", "detection", "fa_runs"):
            rates[f"benchmark_{c}"] = bench[c].reindex(rates.index)
    else:
        rates = bench
    if validation is not None:
        rates["per_day"] = [validation[m]["per_day"] if m in validation else float("inf") for m in rates.index]
        rates["holds_target"] = [m in validation and validation[m]["per_day_95ci"][0] <= target for m in rates.index]
    else:
        rates["holds_target"] = True
    ok = rates[rates["holds_target"]]
    best = (ok.sort_values(["isolation", "detection"], ascending=False).index[0] if len(ok)
            else rates.sort_values("per_day").index[0])
    where = ("on the benchmark's records at the default long-run thresholds" if cost is not None else
             "on the benchmark at its calibrated thresholds")
    return {"default": str(best), "benchmark": label, "target_per_day": target, "ranked_on": "cost" if cost is not None
            else "benchmark",
            "rule": "of the methods whose long-run thresholds hold their daily target on the validation records, "
                    f"the highest isolation accuracy (then detection) over all faulty records, {where}",
            "rates": {m: {c: (bool(v) if c == "holds_target" else float(v)) for c, v in r.items()}
                      for m, r in rates.iterrows()}}


def pick(values: dict, per_day: float | None) -> tuple[str, dict]:
    """The saved calibration for ``per_day`` false alarms per day (the default one for ``None``);
    ``ValueError`` lists the saved targets when there is none for it."""
    cals = values["calibrations"]
    if per_day is None:
        return values["default"], cals[values["default"]]
    for k, c in cals.items():
        if math.isclose(c["false_alarms_per_day"], float(per_day), rel_tol=1e-9):
            return k, c
    have = sorted(c["false_alarms_per_day"] for c in cals.values())
    raise ValueError(f"--false-alarms-per-day: no calibration for {per_day:g} false alarms per day; saved: "
                     f"{', '.join(f'{x:g}' for x in have)} (rerun notebooks/10_long_horizon.ipynb with "
                     "targets_per_day to add one)")


def setting_label(method: str, per_day: float) -> str:
    """The name of a long-run setting of ``kkl-fdi detect --method`` in the cost table (``longrun/cost.csv.gz``)."""
    return {"paper": "long-run", "cusum-r": "CUSUM on r, long-run"}[method] + f", {float(per_day):g} per day"


def short_thresholds(obs_dir) -> dict:
    """The 30-s calibration that ``kkl-fdi detect`` used before (τ_emp of notebook 04, r_Δ of notebook 05)."""
    from .artifacts import load_thresholds
    return {"tau": list(load_thresholds(obs_dir, "detection")["tau_empirical"]),
            "r_delta": float(load_thresholds(obs_dir, "isolation")["r_delta"])}


def gather(root, obs, obs_dir, spec: LongRunSpec, cost_seeds: int, cost_fault_free: int,
           bench: str | None = None) -> dict:
    """Calibrate on the saved calibration part, count false alarms on the validation part, and measure
    the cost of each setting on the benchmark's records; writes ``thresholds_daily.json`` beside the
    observer, ``longrun/summary.json`` and ``longrun/cost.csv.gz``. ``bench``: the label of the benchmark
    run (under ``root/benchmark``) whose results choose the default method (:func:`choose_method`)."""
    import gzip
    from pathlib import Path

    from .artifacts import atomic_write_bytes, atomic_write_json, save_thresholds
    cfg = obs.config()
    calib = load_part(part_stem(root, "calib"), spec, cfg)
    evalp = load_part(part_stem(root, "eval"), spec, cfg)
    short = short_thresholds(obs_dir)
    summ = summarize(calib, evalp, spec, short)
    t0 = time.perf_counter()
    if "cusum" in summ and bench is not None:
        b = bench_calibration(root, bench)["spec"]
        summ["cusum"] = with_start(summ["cusum"], start_maxima(obs, summ["cusum"]["settings"], b), evalp)
    settings = {"30-s calibration (τ_emp, r_Δ)": (short["tau"], short["r_delta"])}
    for c in summ["calibration"]["calibrations"].values():
        settings[setting_label("paper", c["false_alarms_per_day"])] = (c["tau"], c["r_delta"])
    cus = {}
    if "cusum" in summ:
        st = summ["cusum"]["settings"]
        for c in summ["cusum"]["calibration"].values():
            cus[setting_label("cusum-r", c["false_alarms_per_day"])] = {**st, "h": c["h"]}
    dec, monitored = cost_of_thresholds(obs, settings, spec.sigma, cost_seeds, cost_fault_free, spec.seed, cus)
    settings = {**settings, **cus}
    if bench is not None:
        from .benchmark import load_results
        k = summ["default"]
        val = {"paper": summ["validation"][k]["any"]}
        if "cusum" in summ:
            val["cusum-r"] = summ["cusum"]["validation"][k]
        labels = {m: setting_label(m, spec.default_per_day) for m in val}
        summ["method"] = choose_method(load_results(Path(root) / "benchmark", bench)["decisions"], bench, val,
                                       spec.default_per_day, cost=dec, cost_labels=labels)
    summ["cost"] = {"seconds": time.perf_counter() - t0, "monitored_s": monitored, "seeds": int(cost_seeds),
                    "fault_free": int(cost_fault_free), "settings": list(settings)}
    summ["spec"] = spec.to_dict()
    summ["observer"] = cfg
    root = Path(root)
    atomic_write_bytes(root / "longrun" / "cost.csv.gz", gzip.compress(dec.to_csv(index=False).encode(), mtime=0))
    save_thresholds(obs_dir, "daily", daily_values(summ), {"observer": cfg, "spec": spec.to_dict()})
    atomic_write_json(root / "longrun" / "summary.json", summ)
    return summ


def bench_calibration(root, label: str) -> dict:
    """The saved calibration of benchmark run ``label`` (``root/benchmark/<label>/calibration.json``)."""
    import json
    from pathlib import Path

    from .artifacts import require
    path = Path(root) / "benchmark" / label / "calibration.json"
    return json.loads(require(path, "benchmark calibration").read_text())


def cusum_from_benchmark(root, label: str, method: str = "geometry-cusum-r") -> dict:
    """{'mu', 'sd', 'drift'} of the benchmark's CUSUM on r_i: its standardisation on the fault-free
    calibration records of run ``label`` (:func:`bench_calibration`)."""
    d = bench_calibration(root, label)
    if method not in d["calibration"]:
        raise ValueError(f"benchmark {label}: its calibration has no method {method!r}")
    c = d["calibration"][method]["D"]
    return {"mu": list(c["mu"]), "sd": list(c["sd"]), "drift": float(d["spec"]["cusum_drift"])}


def obtain(root, obs, obs_dir, spec: LongRunSpec, cost_seeds: int, cost_fault_free: int,
           bench: str | None = None) -> dict:
    """The study's summary, its validation records and its cost decisions: loaded when saved for these
    settings and this observer, else (outside the book's workflow) computed now and saved (with the CUSUM
    on r_i and the choice of the default method when the benchmark run ``bench`` is saved)."""
    import json
    from pathlib import Path

    import pandas as pd

    from .artifacts import build_mode
    root = Path(root)
    p = root / "longrun" / "summary.json"
    ok = False
    if p.exists():
        s = json.loads(p.read_text())
        ok = (s.get("spec") == spec.to_dict() and s["observer"].get("weights_sha256") == obs.config().get(
            "weights_sha256") and s["cost"]["seeds"] == cost_seeds and s["cost"]["fault_free"] == cost_fault_free)
    if not ok:
        if build_mode():
            raise RuntimeError(f"long-run study under {root / 'longrun'}: missing or made with other settings; in "
                               "the book's workflow the long_main_* jobs make it")
        cus = None
        if bench is not None and (root / "benchmark" / f"{bench}.json").exists():
            cus = cusum_from_benchmark(root, bench)
        for part, res in run_parts(obs, spec, ("calib", "eval"), obs.meta["dt"], cusum=cus).items():
            save_part(res, part_stem(root, part), spec, obs.config())
        gather(root, obs, obs_dir, spec, cost_seeds, cost_fault_free, bench if cus is not None else None)
        s = json.loads(p.read_text())
    evalp = load_part(part_stem(root, "eval"), spec, obs.config())
    dec = pd.read_csv(root / "longrun" / "cost.csv.gz")
    return s, evalp, dec
