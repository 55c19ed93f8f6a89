"""Noisy records with sensor faults: the one simulator of such records, batched
(:func:`simulate_batch`), and one record drawn from a seed (:func:`simulate_case`), the input of the
FDI pages, the CLI and the tests. The FDI benchmark's record sets
(:func:`kkl_fdi.benchmark.grid.simulate_records`) call :func:`simulate_batch` with seeds of their
own."""
from __future__ import annotations

import numpy as np

from .data import lhs
from .faults import apply, make_faults
from .simulate import PAPER_DT, PAPER_T_END, rk4
from .utils import check_nonneg

#: Initial conditions of fault scenarios are drawn from LHS seeds offset by this, away from the
#: training (1), validation (3) and test (2) seeds.
IC_SEED_OFFSET = 10_000


def simulate_batch(system, x0, t: np.ndarray, sigma: float, w=None, v=None, faults=None, device=None) -> dict:
    """Simulate ẋ = f(x) + w and y = φ ⊙ (h(x) + v + ζ) (book eq-system) for a batch of records.

    ``x0`` (B, n_x) initial conditions on the grid ``t``; ``w`` (B, T − 1, n_x) and ``v`` (B, T, n_y) are
    standard-normal draws, scaled here by ``sigma`` (None: no process or no measurement noise); ``w``
    is held over each RK4 step (:func:`kkl_fdi.simulate.rk4`). ``faults``: one list of faults per record
    (:func:`kkl_fdi.faults.make_faults`), or None. Returns (B, …) arrays ``x``, ``y_clean`` (h(x)),
    ``y``, ``phi`` and ``zeta``.
    """
    x0 = np.atleast_2d(np.asarray(x0, dtype=np.float64))
    B = x0.shape[0]
    noise = None if w is None else sigma * np.asarray(w, dtype=np.float64)
    x = rk4(system, x0, t, sigma_w=sigma if w is not None else 0.0, noise=noise, device=device)
    del noise
    y_clean = system.h(x)
    y = y_clean + sigma * np.asarray(v, dtype=np.float64) if v is not None else y_clean.copy()
    phi, zeta = np.ones_like(y), np.zeros_like(y)
    for b, fl in enumerate(faults or [[]] * B):
        if fl:
            y[b], phi[b], zeta[b] = apply(t, y[b], make_faults(fl))
    return {"x": x, "y_clean": y_clean, "y": y, "phi": phi, "zeta": zeta}


def simulate_case(system, faults, sigma: float = 0.02, seed: int = 0, t_end: float = PAPER_T_END,
                  dt: float | None = None, x0=None) -> dict:
    """One record of :func:`simulate_batch` on a grid of spacing ``dt`` (the model's; default the
    paper's), with its initial condition and noise drawn from ``seed``.

    ``x0`` defaults to a Latin-hypercube point drawn from ``seed`` (held out from all datasets);
    w and v have standard deviation ``sigma`` (seeds ``seed + 1`` and ``seed + 2``).
    """
    check_nonneg("sigma", sigma)
    if dt is None:
        dt = PAPER_DT
    if not dt > 0:
        raise ValueError(f"dt: must be > 0, got {dt}")
    if not t_end > 2 * dt:
        raise ValueError(f"t_end: must exceed two samples ({2 * dt:.3g} s), got {t_end}")
    faults = make_faults(faults)
    for f in faults:
        if f.onset > t_end:
            raise ValueError(f"onset: fault on sensor {f.sensor} starts at {f.onset} s, after t_end = {t_end} s")
    n = int(round(t_end / dt)) + 1
    t = dt * np.arange(n)
    if x0 is None:
        x0 = lhs(1, system.box, system.n_x, seed + IC_SEED_OFFSET)
    w = v = None
    if sigma > 0:
        w = np.random.default_rng(seed + 1).standard_normal((1, n - 1, system.n_x))
        v = np.random.default_rng(seed + 2).standard_normal((1, n, system.n_y))
    r = simulate_batch(system, x0, t, sigma, w, v, [faults])
    return {"t": t, **{k: a[0] for k, a in r.items()}, "x0": np.asarray(x0)[0], "faults": [f.to_dict() for f in faults]}
