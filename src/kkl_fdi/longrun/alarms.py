"""Counting false alarms on fault-free records, with the rate's exact interval.

Every maximal run of seconds in which a threshold is exceeded is one false alarm (:func:`episodes`):
:func:`count_events` counts those of thresholds (τ_i, r_Δ), :func:`count_cusum_events` those of CUSUM
thresholds h_i. The rate per hour and per day carries an exact (Garwood) 95 % Poisson interval
(:func:`poisson_interval`).
"""
from __future__ import annotations

import numpy as np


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

