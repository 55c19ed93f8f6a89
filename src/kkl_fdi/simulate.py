"""Batched fixed-step RK4 for ẋ = f(x) + w (book eq-system (the paper's system_state), Sec. IV-B).

All trajectories are integrated at once as one batch (float64): numpy arrays on the CPU, a torch
tensor on a CUDA device when one is present. Process noise ``w`` is a zero-order-hold signal: w(t) = w_k on
[t_k, t_{k+1}), w_k ~ N(0, σ_w² I) — so σ_w is the standard deviation of the signal w(t) itself,
entering ẋ additively as in book eq-system.
"""
from __future__ import annotations

import numpy as np

from .utils import default_device, time_steps

#: The paper's time grid (Sec. IV-B): 4000 samples on [0, 30] s, so the sample spacing is 30/3999 s.
PAPER_T_END = 30.0
PAPER_N_SAMPLES = 4000
PAPER_DT = PAPER_T_END / (PAPER_N_SAMPLES - 1)


def time_grid(t_end: float = PAPER_T_END, n_samples: int = PAPER_N_SAMPLES, t_start: float = 0.0) -> np.ndarray:
    """``n_samples`` equally spaced times on [t_start, t_end] (the paper: 4000 points on [0, 30])."""
    if int(n_samples) < 2:
        raise ValueError(f"n_samples: need at least 2 samples, got {n_samples}")
    if not t_end > t_start:
        raise ValueError(f"t_end: must exceed t_start={t_start}, got {t_end}")
    return np.linspace(t_start, t_end, int(n_samples))


def rk4_step(f, x, dt: float, w=None):
    """One classical RK4 step of ẋ = f(x) + w over ``dt``, with w held constant over the step (book
    eq. book eq-system, the paper's system_state); ``w=None`` is the noise-free step. The one RK4 step
    of the package: :func:`rk4` and the UKF's prediction (:mod:`kkl_fdi.ukf`) both take it. Works on
    numpy arrays and torch tensors alike."""
    if w is None:
        k1 = f(x)
        k2 = f(x + 0.5 * dt * k1)
        k3 = f(x + 0.5 * dt * k2)
        k4 = f(x + dt * k3)
    else:
        k1 = f(x) + w
        k2 = f(x + 0.5 * dt * k1) + w
        k3 = f(x + 0.5 * dt * k2) + w
        k4 = f(x + dt * k3) + w
    return x + (dt / 6.0) * (k1 + 2 * k2 + 2 * k3 + k4)


def rk4(system, x0, t: np.ndarray, sigma_w: float = 0.0, seed: int | None = None,
        device=None, stats: dict | None = None,
        noise: np.ndarray | None = None) -> np.ndarray:
    """Integrate a batch of initial conditions ``x0`` (B, n_x) on the grid ``t``; returns (B, T, n_x).

    One RK4 step per sample interval, with the process noise held constant over the step: drawn
    from ``seed`` for the whole batch at each step, or given as ``noise`` (B, T − 1, n_x), the values
    of w on each interval (so that each record can carry noise of its own seed). When a dict
    ``stats`` is given, the largest realised |w| is stored in it as ``w_abs_max``.
    """
    if sigma_w < 0:
        raise ValueError(f"sigma_w: noise level must be ≥ 0, got {sigma_w}")
    t = np.asarray(t, dtype=np.float64)
    dts = time_steps(t)
    dev = default_device(device)
    x0 = np.atleast_2d(np.asarray(x0, dtype=np.float64))
    if x0.shape[-1] != system.n_x:
        raise ValueError(f"x0: expected {system.n_x} states per initial condition, got {x0.shape[-1]}")
    if noise is not None:
        noise = np.asarray(noise, dtype=np.float64)
        if noise.shape != (x0.shape[0], t.size - 1, system.n_x):
            raise ValueError(f"noise: expected shape {(x0.shape[0], t.size - 1, system.n_x)}, got {noise.shape}")
    gen = np.random.default_rng(int(seed if seed is not None else 0)) if sigma_w > 0 and noise is None else None
    if dev.type == "cpu":  # small batches: numpy has far less per-operation overhead than torch
        x, f, to_np = x0.copy(), system.f_numpy, (lambda a: a)
    else:
        import torch
        x, f = torch.as_tensor(x0, device=dev), system.f_torch
        to_np = lambda a: a.cpu().numpy()  # noqa: E731
    out = np.empty((x0.shape[0], t.size, system.n_x))
    out[:, 0] = x0
    w_max = 0.0
    if noise is not None:
        w_max = float(np.abs(noise).max()) if noise.size else 0.0
    for k, dt in enumerate(dts):
        w = None
        if gen is not None or noise is not None:
            w_np = sigma_w * gen.standard_normal(x0.shape) if noise is None else noise[:, k]
            if noise is None:
                w_max = max(w_max, float(np.abs(w_np).max()))
            w = w_np if dev.type == "cpu" else __import__("torch").as_tensor(w_np, device=dev)
        x = rk4_step(f, x, dt, w)
        out[:, k + 1] = to_np(x)
    if stats is not None:
        stats["w_abs_max"] = w_max
    return out
