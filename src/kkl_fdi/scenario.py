"""One simulated record with sensor faults: the input of the FDI pages, the CLI and the tests."""
from __future__ import annotations

import numpy as np

from .data import lhs
from .faults import apply, make_faults
from .simulate import PAPER_DT, PAPER_T_END, rk4
from .utils import check_nonneg

#: Initial conditions of fault scenarios are drawn from LHS seeds offset by this, away from the
#: training (1), validation (3) and test (2) seeds.
IC_SEED_OFFSET = 10_000


def simulate_case(system, design, faults, sigma: float = 0.02, seed: int = 0, t_end: float = PAPER_T_END,
                  dt: float | None = None, x0=None) -> dict:
    """Simulate ẋ = f(x) + w and y = φ ⊙ (h(x) + v + ζ) on a grid of spacing ``dt`` (the model's).

    ``x0`` defaults to a Latin-hypercube point drawn from ``seed`` (held out from all datasets);
    w and v have standard deviation ``sigma``.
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
    x = rk4(system, x0, t, sigma_w=sigma, seed=seed + 1)[0]
    y_clean = system.h(x)
    v = sigma * np.random.default_rng(seed + 2).standard_normal(y_clean.shape) if sigma > 0 else 0.0
    y, phi, zeta = apply(t, y_clean + v, faults)
    return {"t": t, "x": x, "y_clean": y_clean, "y": y, "phi": phi, "zeta": zeta, "x0": np.asarray(x0)[0],
            "faults": [f.to_dict() for f in faults]}
