"""Residual signatures: how a residual generator answers a sensor fault on the benchmark's records.

For a fault ζ on sensor i, the *signature* of a residual generator is the response of its signed
residual vector e = y − ŷ (the KKL observers of book eq-observer, the paper's observer) or ν = y − ŷ⁻
(the UKF's innovation) to that fault on a noise-free record, minus the response on the same record
without it: Υ(t) = e(y + ζ) − e(y). Its value on sensor i long after a unit step is the steady-state gain
g_i, the share of a bias that stays in the residual. The records are the noise-free twins of the
benchmark's evaluation records (:func:`twin_records`).

The benchmark's signature-matched statistic (``sm_<variant>``, :mod:`kkl_fdi.benchmark.rules`) projects the
residual on the step signatures (:func:`step_gain_matrix`); the limit study (:mod:`kkl_fdi.limit`) turns
the signatures into gains and ideal delays.
"""
from __future__ import annotations

import numpy as np

from ..data import lhs
from ..simulate import rk4
from .seeds import record_seed_base


def twin_records(system, n: int, t, seed: int = 0) -> np.ndarray:
    """Noise-free outputs (n, T, n_y) from the first ``n`` initial conditions of the benchmark's
    evaluation set (its Latin hypercube, stream 2): the noise-free twins of its records."""
    x0 = lhs(int(n), system.box, system.n_x, record_seed_base(seed, 2))
    return system.h(rk4(system, x0, t))


def unit_signatures(res_fn, y: np.ndarray, t, onset: float, n_y: int) -> dict:
    """Mean response (T, n_y) of the signed residuals to a unit step and a unit ramp (1 per second) on
    each sensor i, from noise-free twins ``y`` (B, T, n_y); ``res_fn(y)`` gives {name: residuals}.
    Returns {kind: {name: (n_y, T, n_y)}} (faulty sensor, time, residual of sensor)."""
    B = y.shape[0]
    shapes = {"step": (t >= onset - 1e-12).astype(float), "ramp": np.clip(t - onset, 0.0, None)}
    batch = []
    for kind in shapes:
        for i in range(n_y):
            yf = y.copy()
            yf[..., i] += shapes[kind]
            batch.append(yf)
    base, r = res_fn(y), res_fn(np.concatenate(batch))
    out = {}
    for a, kind in enumerate(shapes):
        out[kind] = {k: np.stack([(r[k][(a * n_y + i) * B:(a * n_y + i + 1) * B] - base[k]).mean(axis=0)
                                  for i in range(n_y)]) for k in base}
    return out


def step_gain_matrix(obs, dt: float, n_twins: int = 4, onset: float = 3.0, t_end: float = 8.0,
                     settle: float = 2.0, seed: int = 0) -> np.ndarray:
    """G (n_y, n_y): G[i, j] is the steady-state response of the KKL residual e_j = y_j − ŷ_j to a unit step
    bias on sensor i (the mean of its step signature Υ over the last ``settle`` s, :func:`unit_signatures`),
    from ``n_twins`` noise-free twins of the benchmark's records. Row i is the direction in which a bias
    on sensor i moves the residual vector long after its onset: the signature that
    :func:`kkl_fdi.benchmark.rules.sources` matches (``sm_<variant>``)."""
    n = int(round(t_end / dt)) + 1
    t = dt * np.arange(n)
    y = twin_records(obs.system, n_twins, t, seed)
    sig = unit_signatures(lambda yy: {"e": yy - obs.estimate(t, yy).y_hat}, y, t, onset, obs.system.n_y)
    return sig["step"]["e"][:, t >= t[-1] - settle, :].mean(axis=1)
