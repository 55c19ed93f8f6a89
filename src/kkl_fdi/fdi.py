"""Fault detection and isolation (Sec. III-B/C): residuals, decisions, results.

r_i(t) = |y_i(t) − ŷ_i(t)| (eq. residual-i) and r̃_i(t_k) = |r_i(t_k) − r_i(t_{k−1})|/δ
(eq. inc_residual-i). A fault is *detected* at the first t ≥ t_start with r_i > τ_i for some i;
sensor i is *isolated* at the first t ≥ t_start with r̃_i > r_Δ.

Two forms give identical decisions: :meth:`Detector.run` (a whole record, vectorised) and
:meth:`Detector.online` (one sample at a time). The online form inherits the observer's NaN policy:
a missing entry is replaced by the last valid value of that sensor before it reaches the filter or
the residual, so the state is never poisoned; such samples are flagged in ``OnlineStep.missing``.
"""
from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from .bounds import differentiated, load_thresholds


def residuals(obs, t, y) -> np.ndarray:
    """r = |y − ŷ| for a record (..., T, n_y), with ŷ from the observer run on the same record."""
    est = obs.estimate(t, y)
    return np.abs(np.asarray(y) - est.y_hat)


@dataclass
class FDIResult:
    """Time series and decisions of one record. Sensors are numbered from 1 in the dictionaries."""

    t: np.ndarray
    y: np.ndarray
    y_hat: np.ndarray
    r: np.ndarray
    dr: np.ndarray
    detected: np.ndarray          # (T,) bool, any sensor over τ_i
    isolated: np.ndarray          # (T, n_y) bool, r̃_i over r_Δ
    tau: np.ndarray
    r_delta: float
    t_start: float
    detection_time: float | None = None
    isolation_times: dict = field(default_factory=dict)

    def summary(self) -> dict:
        return {"detected_at": self.detection_time,
                "isolated": {str(k): v for k, v in sorted(self.isolation_times.items())}}


def _first(t, mask):
    idx = np.flatnonzero(mask)
    return float(t[idx[0]]) if idx.size else None


class Detector:
    """Residual evaluation for an observer with thresholds τ (per sensor) and r_Δ."""

    def __init__(self, obs, tau, r_delta: float, t_start: float = 1.0):
        tau = np.broadcast_to(np.asarray(tau, dtype=np.float64), (obs.system.n_y,)).copy()
        if np.any(~(tau > 0)):
            raise ValueError(f"tau: thresholds must be > 0, got {tau}")
        if not r_delta > 0:
            raise ValueError(f"r_delta: must be > 0, got {r_delta}")
        if not t_start >= 0:
            raise ValueError(f"t_start: must be ≥ 0, got {t_start}")
        self.obs, self.tau, self.r_delta, self.t_start = obs, tau, float(r_delta), float(t_start)

    @classmethod
    def from_thresholds(cls, obs, directory, detection: str = "tau_empirical", isolation: str = "r_delta",
                        t_start: float | None = None) -> Detector:
        """Build from ``thresholds.json``: ``detection`` names the τ key ('tau', 'tau_printed',
        'tau_empirical'), ``isolation`` the r_Δ key ('r_delta' = the default rule, 'r_delta_paper', …)."""
        det = load_thresholds(directory, "detection")
        iso = load_thresholds(directory, "isolation")
        if detection not in det:
            have = sorted(k for k in det if k.startswith("tau"))
            raise ValueError(f"detection: unknown threshold {detection!r}; have {have}")
        if isolation not in iso:
            have = sorted(k for k in iso if k.startswith("r_delta"))
            raise ValueError(f"isolation: unknown threshold {isolation!r}; have {have}")
        ts = iso.get("t_c", 1.0) if t_start is None else t_start
        return cls(obs, det[detection], iso[isolation], ts)

    # ------------------------------------------------------------------ whole record
    def run(self, t, y) -> FDIResult:
        t = np.asarray(t, dtype=np.float64)
        y = np.asarray(y, dtype=np.float64)
        est = self.obs.estimate(t, y)
        r = np.abs(y - est.y_hat)
        dt = float(t[1] - t[0])
        dr = differentiated(r, dt)
        live = t >= self.t_start - 1e-12
        det = live & np.any(r > self.tau, axis=-1)
        iso = live[:, None] & (dr > self.r_delta)
        iso[0] = False
        times = {i + 1: _first(t, iso[:, i]) for i in range(y.shape[-1]) if iso[:, i].any()}
        return FDIResult(t, y, est.y_hat, r, dr, det, iso, self.tau, self.r_delta, self.t_start,
                         _first(t, det), times)

    # ------------------------------------------------------------------ online
    def online(self, dt: float, nan_policy: str = "hold") -> OnlineDetector:
        return OnlineDetector(self, dt, nan_policy)


@dataclass
class OnlineStep:
    r: np.ndarray
    dr: np.ndarray
    detected: bool
    isolated: np.ndarray
    missing: bool


class OnlineDetector:
    """The detector one sample at a time; decisions equal :meth:`Detector.run` on finite data."""

    def __init__(self, det: Detector, dt: float, nan_policy: str = "hold"):
        self.det = det
        self.dt = float(dt)
        self.obs = det.obs.online(dt, nan_policy=nan_policy)
        self.r_prev = None
        self.k = 0
        self.t0 = None
        self.detection_time = None
        self.isolation_times: dict[int, float] = {}

    def step(self, t_k: float, y_k) -> OnlineStep:
        n_before = self.obs.n_nan
        _, y_hat = self.obs.step(y_k)
        y_used = self.obs.y_prev  # the sample as it entered the filter (held where missing)
        missing = self.obs.n_nan > n_before
        r = np.abs(y_used - y_hat)
        dr = np.zeros_like(r) if self.r_prev is None else np.abs(r - self.r_prev) / self.dt
        live = t_k >= self.det.t_start - 1e-12
        detected = bool(live and (r > self.det.tau).any())
        isolated = (dr > self.det.r_delta) & live & (self.r_prev is not None)
        if detected and self.detection_time is None:
            self.detection_time = float(t_k)
        if isolated.any():
            for i in np.flatnonzero(isolated):
                self.isolation_times.setdefault(int(i) + 1, float(t_k))
        self.r_prev = r
        self.k += 1
        return OnlineStep(r, dr, detected, isolated, missing)

    def summary(self) -> dict:
        return {"detected_at": self.detection_time,
                "isolated": {str(k): v for k, v in sorted(self.isolation_times.items())}}


def score_case(res: FDIResult, onsets: dict, window: float = 0.1) -> dict:
    """Delays and verdict inputs for one record: detection and isolation delays after each onset
    (seconds), isolations of healthy sensors, and whether each faulty sensor's own residual crossed its
    threshold within ``window`` s after its onset."""
    first = min(onsets.values()) if onsets else None
    det_delay = None
    if res.detection_time is not None and first is not None and res.detection_time >= first:
        det_delay = res.detection_time - first
    early = res.detection_time is not None and first is not None and res.detection_time < first
    per = {}
    for s, t0 in sorted(onsets.items()):
        i = s - 1
        after = res.t >= t0 - 1e-12
        own = np.flatnonzero(after & (res.t >= res.t_start) & (res.r[:, i] > res.tau[i]))
        iso = np.flatnonzero(after & res.isolated[:, i])
        per[s] = {"onset": t0,
                  "detection_delay": float(res.t[own[0]] - t0) if own.size else None,
                  "isolation_delay": float(res.t[iso[0]] - t0) if iso.size else None,
                  "detected_at_onset": bool(own.size and res.t[own[0]] - t0 <= window),
                  "isolated_at_onset": bool(iso.size and res.t[iso[0]] - t0 <= window)}
    healthy = [k for k in res.isolation_times if k not in onsets]
    before = {k: v for k, v in res.isolation_times.items() if k in onsets and v < onsets[k]}
    return {"detected": res.detection_time is not None, "detection_delay": det_delay,
            "false_alarm_before_onset": bool(early), "sensors": per,
            "isolated_healthy": sorted(healthy), "isolated_before_onset": sorted(before)}
