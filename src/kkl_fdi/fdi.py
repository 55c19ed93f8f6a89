"""Residuals for fault detection and isolation (eqs. (residual-i), (inc_residual-i)).

r_i(t) = |y_i(t) − ŷ_i(t)| and r̃_i(t_k) = |r_i(t_k) − r_i(t_{k−1})|/δ.
"""
from __future__ import annotations

import numpy as np

from .bounds import differentiated  # noqa: F401  (r̃, re-exported here with the residual)


def residuals(obs, t, y) -> np.ndarray:
    """r = |y − ŷ| for a record (..., T, n_y), with ŷ from the observer run on the same record."""
    est = obs.estimate(t, y)
    return np.abs(np.asarray(y) - est.y_hat)
