"""Data generation (Sec. IV-B): Latin-hypercube initial conditions, batched RK4, the z-filter.

A :class:`Dataset` holds trajectories x (P, T, n_x), the clean outputs h(x), the measured outputs
y = h(x) + v, and the filter state z driven by y (book eq-observer, the paper's observer_state), on the
grid t. The filter is started at z0 = (−A)^{-1}B y0 and its initial condition is forgotten after
``burn_in`` seconds:
‖exp(At)‖ ≤ κ(V)e^{−ct} (the exponential-bounds lemma, ``lem-exp`` of the theory page, the paper's
appendix lemma ``exp_ineq``), so with c = 15 a burn-in of 1 s leaves e^{−15} ≈ 3·10⁻⁷ of the initial
error. Samples with t < burn_in are never used for training or for error statistics.

Noise: w, v ~ N(0, 0.02) in Sec. IV-B is read as a *standard deviation* σ = 0.02 (so variance
4·10⁻⁴); w is held constant over each sample interval, v is drawn independently at each sample.
"""
from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from .artifacts import atomic_save_npz, atomic_write_json, check_config, config_hash, require
from .design import ObserverDesign
from .simulate import PAPER_N_SAMPLES, PAPER_T_END, rk4, time_grid
from .systems import make_system
from .utils import check_nonneg


def lhs(n: int, box, dim: int, seed: int) -> np.ndarray:
    """``n`` Latin-hypercube points in box^dim (scipy.stats.qmc, seeded)."""
    from scipy.stats import qmc  # here, not at the top: importing scipy.stats costs most of a second
    if int(n) < 1:
        raise ValueError(f"n_traj: need at least 1 initial condition, got {n}")
    lo, hi = float(box[0]), float(box[1])
    if not hi > lo:
        raise ValueError(f"box: upper bound must exceed lower bound, got {box}")
    u = qmc.LatinHypercube(d=dim, seed=np.random.default_rng(seed)).random(int(n))
    return qmc.scale(u, [lo] * dim, [hi] * dim)


@dataclass
class Dataset:
    t: np.ndarray
    x: np.ndarray
    y_clean: np.ndarray
    y: np.ndarray
    z: np.ndarray
    x0: np.ndarray
    config: dict = field(default_factory=dict)

    @property
    def dt(self) -> float:
        return float(self.t[1] - self.t[0])

    @property
    def mask(self) -> np.ndarray:
        """True for samples after the burn-in."""
        return self.t >= self.config["burn_in"] - 1e-12

    def pairs(self):
        """(x, z) pairs after the burn-in, flattened over trajectories and time."""
        m = self.mask
        return (self.x[:, m].reshape(-1, self.x.shape[-1]), self.z[:, m].reshape(-1, self.z.shape[-1]))

    def save(self, path) -> Path:
        path = Path(path)
        cfg = dict(self.config, hash=config_hash(self.config))
        atomic_save_npz(path.with_suffix(".npz"), t=self.t, x=self.x.astype(np.float64),
                        y_clean=self.y_clean, y=self.y, z=self.z, x0=self.x0)
        atomic_write_json(path.with_suffix(".json"), cfg)
        return path.with_suffix(".npz")

    @classmethod
    def load(cls, path, expect: dict | None = None) -> Dataset:
        path = Path(path)
        require(path.with_suffix(".npz"), "dataset")
        require(path.with_suffix(".json"), "dataset")
        import json
        cfg = json.loads(path.with_suffix(".json").read_text())
        cfg.pop("hash", None)
        check_config(expect, cfg, f"dataset {path.name}")
        with np.load(path.with_suffix(".npz")) as d:
            return cls(t=d["t"], x=d["x"], y_clean=d["y_clean"], y=d["y"], z=d["z"], x0=d["x0"],
                       config=cfg)


def generate(system, design: ObserverDesign, n_traj: int, seed: int, t_end: float = PAPER_T_END,
             n_samples: int = PAPER_N_SAMPLES, burn_in: float = 1.0, sigma_w: float = 0.0, sigma_v: float = 0.0,
             noise_seed: int | None = None, x0=None, device=None) -> Dataset:
    """Simulate ``n_traj`` trajectories from LHS initial conditions (or the given ``x0``).

    Returns a :class:`Dataset` whose config records every argument, so it can be rebuilt.
    """
    check_nonneg("sigma_w", sigma_w)
    check_nonneg("sigma_v", sigma_v)
    check_nonneg("burn_in", burn_in)
    if design.n_x != system.n_x or design.n_y != system.n_y:
        raise ValueError(f"design: built for n_x={design.n_x}, n_y={design.n_y}, but the system has "
                         f"n_x={system.n_x}, n_y={system.n_y}")
    t = time_grid(t_end, n_samples)
    if burn_in >= t[-1]:
        raise ValueError(f"burn_in: {burn_in} s leaves no samples on [0, {t_end}]")
    ic = "lhs" if x0 is None else "given"
    if x0 is None:
        x0 = lhs(n_traj, system.box, system.n_x, seed)
    x0 = np.atleast_2d(np.asarray(x0, dtype=np.float64))
    noise_seed = seed + 1 if noise_seed is None else noise_seed
    st = {}
    x = rk4(system, x0, t, sigma_w=sigma_w, seed=noise_seed, device=device, stats=st)
    y_clean = system.h(x)
    rng = np.random.default_rng(noise_seed + 7919)
    y = y_clean + (sigma_v * rng.standard_normal(y_clean.shape) if sigma_v > 0 else 0.0)
    z = design.filter(y, t[1] - t[0], z0="steady")
    v_max = float(np.abs(y - y_clean).max()) if sigma_v > 0 else 0.0
    cfg = {"system": system.config, "design": design.config(), "n_traj": int(x0.shape[0]),
           "seed": int(seed), "t_end": float(t_end), "n_samples": int(n_samples),
           "burn_in": float(burn_in), "sigma_w": float(sigma_w), "sigma_v": float(sigma_v),
           "noise_seed": int(noise_seed), "ic": ic,
           "w_abs_max": float(st.get("w_abs_max", 0.0)), "v_abs_max": v_max}
    return Dataset(t=t, x=x, y_clean=y_clean, y=y, z=z, x0=x0, config=cfg)


def refiltered(ds: Dataset, design: ObserverDesign, burn_in: float | None = None) -> Dataset:
    """The same trajectories and outputs through another z-filter ż = Az + By (book eq-observer, with the A
    and B of ``design``), started as :func:`generate` starts it. ``burn_in`` defaults to the larger of the
    dataset's and the time in which the new filter forgets its start to 1e-3
    (:meth:`~kkl_fdi.design.ObserverDesign.burn_in_time`): a slower filter needs longer."""
    if design.n_x != ds.x.shape[-1] or design.n_y != ds.y.shape[-1]:
        raise ValueError(f"design: built for n_x={design.n_x}, n_y={design.n_y}, but the dataset has "
                         f"n_x={ds.x.shape[-1]}, n_y={ds.y.shape[-1]}")
    b = max(float(ds.config["burn_in"]), design.burn_in_time(1e-3)) if burn_in is None else float(burn_in)
    if b >= ds.t[-1]:
        raise ValueError(f"burn_in: {b} s leaves no samples on [0, {ds.t[-1]}]")
    z = design.filter(ds.y, ds.dt, z0="steady")
    return Dataset(t=ds.t, x=ds.x, y_clean=ds.y_clean, y=ds.y, z=z, x0=ds.x0,
                   config={**ds.config, "design": design.config(), "burn_in": b})


def system_and_design(cfg: dict):
    """Rebuild (system, design) from a dataset or observer configuration."""
    system = make_system(cfg["system"])
    d = cfg["design"]
    design = ObserverDesign(d["n_x"], d["n_y"], tuple(d["lambda_range"]), n_z=d["n_z"],
                            allow_small_nz=True)
    return system, design
