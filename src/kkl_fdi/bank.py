"""A bank of KKL observers, one per sensor, each trained without that sensor.

Observer O_i is the same kind of NN-KKL observer as the main one (same λ-range, same T/T* variant),
but for the output map h^{(i)} that drops sensor i. It therefore *predicts* the reading of sensor i
from the other sensors. The bank residual is

    s_i(t) = |y_i(t) − ŷ_i^{(i)}(t)|        (wrapped to (−π, π] for phase sensors),

a sensor-by-sensor consistency check. This is the dedicated / generalised observer idea of
Frank (1990) and Clark (1978), with learned observers in place of model-based ones. Why it can see
smooth faults that the paper's residual misses: the main observer is driven by y_i itself and its
read-out ŷ_i follows any slow change of y_i (for the geometry-aware T*, ŷ_i = ℓ_i(z) + d_i with ℓ_i a
fixed linear read-out of the filtered y_i), so r_i = |y_i − ŷ_i| only reacts to fast changes; O_i
never sees y_i, so a slow drift of y_i away from what the others imply shows in s_i in full.

A fault on sensor k also corrupts the inputs of every O_i with i ≠ k; the isolation rule picks the
sensor whose normalised s_i is largest (the one whose exclusion explains the data best).
"""
from __future__ import annotations

from pathlib import Path

import numpy as np

from .data import Dataset
from .design import ObserverDesign
from .layout import bank_member
from .observer import KKLObserver
from .systems import make_system
from .utils import wrap


def system_without(system, sensor: int):
    """The same system with sensor ``sensor`` (1-based) removed from the output map."""
    n_y = system.n_y
    if not 1 <= int(sensor) <= n_y:
        raise ValueError(f"sensor: must lie in 1..{n_y}, got {sensor}")
    if n_y < 2:
        raise ValueError("sensor: a bank needs at least 2 sensors")
    cfg = dict(system.config)
    nodes = [int(m) + 1 for m in system.measured]  # the config stores 1-based coordinates
    cfg["measured"] = [m for j, m in enumerate(nodes) if j != int(sensor) - 1]
    return make_system(cfg)


def design_without(design: ObserverDesign) -> ObserverDesign:
    """The design for one sensor fewer: same λ-range and the dimension rule n_z = n_y(2n_x+1)."""
    return ObserverDesign(design.n_x, design.n_y - 1, design.lambda_range)


def dataset_without(ds: Dataset, system_i, design_i: ObserverDesign) -> Dataset:
    """Re-filter a dataset's (noise-free) trajectories for the reduced output map."""
    if ds.config.get("sigma_v", 0.0) != 0:
        raise ValueError("ds: the bank is trained on noise-free data (sigma_v = 0)")
    y_clean = y = system_i.h(ds.x)
    z = design_i.filter(y, ds.dt, z0="steady")
    cfg = dict(ds.config, system=system_i.config, design=design_i.config())
    return Dataset(t=ds.t, x=ds.x, y_clean=y_clean, y=y, z=z, x0=ds.x0, config=cfg)


def train_bank(system, design, train_ds, val_ds=None, variant: str = "geometry", sensors=None,
               progress: bool = False, **train_kwargs) -> dict:
    """Train O_i for each sensor i (1-based; default all). Returns {i: (KKLObserver, info)}."""
    from .training import train
    sensors = list(range(1, system.n_y + 1)) if sensors is None else [int(s) for s in sensors]
    out = {}
    for s in sensors:
        sys_i, des_i = system_without(system, s), design_without(design)
        tr = dataset_without(train_ds, sys_i, des_i)
        va = dataset_without(val_ds, sys_i, des_i) if val_ds is not None else None
        T, Ts, hist, info = train(sys_i, des_i, tr, variant=variant, val_dataset=va, progress=progress,
                                  **train_kwargs)
        meta = {"dt": train_ds.dt, "training": dict(train_kwargs, variant=variant), "history": hist,
                "info": info, "excluded_sensor": s}
        out[s] = (KKLObserver(sys_i, des_i, variant, T, Ts, meta), info)
    return out


def save_bank(bank: dict, directory) -> Path:
    directory = Path(directory)
    for s, (obs, _) in bank.items():
        obs.save(directory / bank_member(s))
    return directory


def load_bank(directory, n_y: int) -> dict:
    """{i: KKLObserver} for i = 1..n_y, from :func:`save_bank`'s folder."""
    return {s: KKLObserver.load(Path(directory) / bank_member(s)) for s in range(1, n_y + 1)}


def bank_residuals(bank: dict, system, t, y, periodic: bool | None = None) -> np.ndarray:
    """s (…, T, n_y): s_i = |y_i − ŷ_i^{(i)}|, ŷ_i^{(i)} the prediction of sensor i by O_i.

    ``y`` holds all n_y sensors; O_i gets the others. Phase sensors are compared on the circle.
    """
    y = np.asarray(y, dtype=np.float64)
    periodic = system.phase_symmetric if periodic is None else periodic
    s_all = np.empty_like(y)
    for s in range(1, system.n_y + 1):
        obs = bank[s]
        keep = [j for j in range(system.n_y) if j != s - 1]
        est = obs.estimate(t, y[..., keep])
        pred = est.x_hat[..., system.measured[s - 1]]
        d = y[..., s - 1] - pred
        s_all[..., s - 1] = np.abs(wrap(d) if periodic else d)
    return s_all
