"""The long fault-free records: how long they are, how they are simulated, and what is kept of them.

:class:`LongRunSpec` holds the sizes and targets of the study (the parameters of notebook 10);
:func:`simulate_blocks` simulates fault-free operation as long records (hours each, the phases drifting
as they do), block by block; :func:`run_parts` runs the detector over them
(:meth:`kkl_fdi.fdi.Detector.process`, memory bounded) and keeps the running maxima of r_i, r̃_i and the
CUSUM statistics g_i at a resolution of about a second, with the estimation error of each block.
"""
from __future__ import annotations

import math
import time
from dataclasses import asdict, dataclass, field

import numpy as np

from ..data import lhs
from ..simulate import rk4
from ..utils import wrap

#: Seeds of the long records are offset by this, away from the datasets, the Fig. 2 cases and the
#: benchmark (50 000).
SEED_OFFSET = 70_000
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
    from ..fdi import Detector
    from ..utils import lindley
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

