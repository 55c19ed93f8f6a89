"""Small shared helpers: device choice, seeding, angle wrapping, the CPU's name."""
from __future__ import annotations

import random
from typing import TYPE_CHECKING

import numpy as np

if TYPE_CHECKING:   # torch loads lazily, on first use
    import torch


def default_device(device=None) -> torch.device:
    """The given device, else CUDA when present, else the CPU."""
    import torch
    if device is not None:
        return torch.device(device)
    return torch.device("cuda" if torch.cuda.is_available() else "cpu")


def seed_everything(seed: int) -> None:
    """Seed Python, numpy and torch (CPU and CUDA)."""
    import torch
    random.seed(seed)
    np.random.seed(seed % (2 ** 32))
    torch.manual_seed(seed)


def wrap(angle):
    """Wrap angles to (−π, π] (the book's convention for estimation errors)."""
    a = np.asarray(angle, dtype=np.float64)
    w = np.mod(a + np.pi, 2 * np.pi) - np.pi
    return np.where(w == -np.pi, np.pi, w)


def check_nonneg(name: str, value: float) -> float:
    value = float(value)
    if not value >= 0:
        raise ValueError(f"{name}: must be ≥ 0, got {value}")
    return value


def time_steps(t) -> np.ndarray:
    """The steps of a time grid ``t``; ``ValueError`` naming ``t`` unless it is 1-D, ≥ 2 samples and
    strictly increasing."""
    t = np.asarray(t, dtype=np.float64)
    if t.ndim != 1 or t.size < 2:
        raise ValueError("t: need a 1-D time grid with at least 2 samples")
    d = np.diff(t)
    if np.any(d <= 0):
        raise ValueError("t: must be strictly increasing")
    return d


def lindley(e: np.ndarray, g0) -> np.ndarray:
    """g_k = max(0, g_{k−1} + e_k) along axis 0 of e (T, n) from g_{−1} = g0 ≥ 0, without a loop over k:
    with T_k = g0 + Σ_{m≤k} e_m, g_k = T_k − min(0, min_{j≤k} T_j)."""
    c = np.asarray(g0, dtype=np.float64) + np.cumsum(np.asarray(e, dtype=np.float64), axis=0)
    return c - np.minimum(0.0, np.minimum.accumulate(c, axis=0))


def checked_records(name: str, a, t, width: int, what: str, not_finite: str):
    """(t, a) as float64 after the checks of a batch of records ``a`` (B, T, ``width``) on the times ``t``
    (T,): the shape (``what`` names the axes in the message), at least two strictly increasing times, and
    finite values (``not_finite``: the message's reason). A ``ValueError`` names ``name`` or ``t``."""
    t = np.asarray(t, dtype=np.float64)
    a = np.asarray(a, dtype=np.float64)
    if a.ndim != 3 or a.shape[1] != t.size or a.shape[2] != width:
        raise ValueError(f"{name}: expected {what} of shape (B, {t.size}, {width}), got {a.shape}")
    if t.size < 2 or not np.all(np.diff(t) > 0):
        raise ValueError("t: need at least 2 strictly increasing times")
    if not np.isfinite(a).all():
        raise ValueError(f"{name}: {not_finite}")
    return t, a


def cpu_name() -> str:
    """The CPU's model name (``/proc/cpuinfo``, else the platform's): results depend on the CPU kind (bfloat16
    training where it is native), so the records that carry timings or trained weights name it."""
    from pathlib import Path
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                return line.split(":", 1)[1].strip()
    except OSError:
        pass
    import platform
    return platform.processor() or platform.machine()
