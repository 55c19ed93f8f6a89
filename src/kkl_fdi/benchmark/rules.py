"""The benchmark's residual sources and decision rules, and their calibration.

**Residual sources** (each (runs, T, n_y)):

* ``r_<variant>``, ``dr_<variant>`` — the paper's r_i = |y_i − ŷ_i| and r̃_i = |Δr_i|/δ
  (book eqs. eq-residual-i and eq-diff-residual; the paper's residual-i and inc_residual-i)
  from a trained KKL observer (``paper``, ``geometry``, or :data:`SLOW`, the geometry-aware one with a
  slower z-filter);
* ``sm_<variant>`` — the signature-matched statistic |G_iᵀ e| / ‖G_i‖ of the signed residual vector
  e = y − ŷ, with G_i the steady-state response of e to a unit bias on sensor i
  (:func:`kkl_fdi.benchmark.signatures.step_gain_matrix`): the matched filter of "a bias on sensor i" in white noise
  of equal variance on every sensor, one statistic per hypothesis, so that one CUSUM detects and the
  largest isolates (the GLR of Willsky & Jones 1976 with the signature's steady state);
* ``m_<variant>`` — the manifold-consistency residual |d̂_iᵀ (z − T_θ(T*_η(z)))|, the part of the filter
  state that the learned maps cannot explain, projected on the unit direction d̂_i along which a bias on
  sensor i moves z (:meth:`kkl_fdi.observer.KKLObserver.estimate` with ``directions``);
* ``nu_ukf`` — |ν_i|, the innovation of an unscented Kalman filter that knows the true model
  (:mod:`kkl_fdi.ukf`);
* ``s_bank`` — s_i = |y_i − ŷ_i^{(i)}|, sensor i against its prediction by the KKL observer trained
  without it (:mod:`kkl_fdi.bank`);
* ``hy_<variant>`` — the hybrid (:mod:`kkl_fdi.hybrid`): g_i of the same multi-hypothesis GLR from a bank
  of bias-augmented UKFs with the true model, started at ``t_anchor`` from the KKL estimate of observer
  ``variant`` (never from the record's initial state), with the KKL's error at the anchor, measured on
  the calibration records, as its covariance, and re-anchored on the KKL estimate when it loses lock
  (settings :data:`HYBRID`);
* ``hy_prior`` — the same bank started from the prior (the box's centre), with nothing to re-anchor on:
  what the learned observer buys is the difference between this source and ``hy_<variant>``;
* ``glr_bank`` — the true-model ceiling: g_i, the CUSUM of the log-likelihood ratio of "sensor i is
  biased" against "no fault" from a bank of bias-augmented UKFs (:func:`kkl_fdi.ukf.bias_bank`, with
  the settings :data:`CEILING`). It is already a sequential test, so its rule is a threshold.

**Decision rules.** ``threshold``: alarm when a statistic exceeds its per-sensor threshold.
``cusum``: the one-sided CUSUM g_k = max(0, g_{k−1} + (u_k − μ)/s − ν) of the statistic u, with μ and s
its fault-free mean and standard deviation and drift ν (Page 1954; Basseville & Nikiforov 1993).
A method detects with one statistic and isolates with another; the isolated sensor is the one whose
normalised isolation statistic is largest at the first isolation alarm after the onset.

**Calibration** is the same for every method: each per-sensor threshold is the largest value of its
statistic over separate fault-free calibration runs (t ≥ t_start), i.e. no false alarm on the
calibration set, exactly how notebook 04 calibrates τ_emp. A multiplier m ≥ 0 scales all thresholds
of a method at once; sweeping it traces the delay versus false-alarm curve.
"""
from __future__ import annotations

from typing import TYPE_CHECKING

import numpy as np
import pandas as pd

from ..bounds import differentiated

if TYPE_CHECKING:
    from .grid import BenchmarkSpec


#: The model name of the geometry-aware observer with a slower z-filter (smaller |λ|), trained for the limit
#: page (notebook 11's ``slow_lambda_range``); its residual sources are ``r_geometry-slow`` and the like.
SLOW = "geometry-slow"

#: method → (detection source, isolation source, rule)
METHODS = {
    "paper": ("r_paper", "dr_paper", "threshold"),
    "paper-cusum-r": ("r_paper", "r_paper", "cusum"),
    "geometry": ("r_geometry", "dr_geometry", "threshold"),
    "geometry-cusum-r": ("r_geometry", "r_geometry", "cusum"),
    "geometry-cusum-dr": ("dr_geometry", "dr_geometry", "cusum"),
    "paper-glr": ("sm_paper", "sm_paper", "cusum"),
    "paper-manifold": ("m_paper", "m_paper", "cusum"),
    "geometry-glr": ("sm_geometry", "sm_geometry", "cusum"),
    "geometry-manifold": ("m_geometry", "m_geometry", "cusum"),
    f"{SLOW}-cusum-r": (f"r_{SLOW}", f"r_{SLOW}", "cusum"),
    "ukf": ("nu_ukf", "nu_ukf", "threshold"),
    "ukf-cusum": ("nu_ukf", "nu_ukf", "cusum"),
    "bank": ("s_bank", "s_bank", "threshold"),
    "bank-cusum": ("s_bank", "s_bank", "cusum"),
    "ceiling": ("glr_bank", "glr_bank", "threshold"),
    "hybrid-glr": ("hy_geometry", "hy_geometry", "threshold"),
    "paper-hybrid-glr": ("hy_paper", "hy_paper", "threshold"),
    "hybrid-prior": ("hy_prior", "hy_prior", "threshold"),
}

#: Methods a benchmark runs only when its ``methods`` name them: the ceiling costs about six UKFs per
#: record, so the book runs it on a run of its own (notebooks/benchmark_runs.yml).
ON_REQUEST = ("ceiling", "hybrid-glr", "paper-hybrid-glr", "hybrid-prior")

#: The ceiling's filters (:func:`kkl_fdi.ukf.bias_bank`). The ceiling is a bound: it knows the true model,
#: the noise levels and, unlike any real detector, the record's initial state to within ``x0_sd`` rad, so
#: its filters have converged when the test starts. Measured at σ = 0.02 on the benchmark's records, the
#: alternatives mislead the likelihood-ratio test: started from the box's prior with the true process
#: noise, the UKF is overconfident while it converges (normalised innovations averaging 2 to 6 over
#: seconds 1 to 5 on some records); with 1000 × that noise it stays consistent, but the bias filters then
#: out-fit it on fault-free runs (CUSUMs of several hundred). ``bias_rate``: each bias is a random walk of
#: 0.05 per √s, so a bias of 0.1 is learned within seconds.
CEILING = {"q_inflation": 1.0, "bias_rate": 0.05, "x0_sd": 0.02}

#: The hybrid's settings (:func:`kkl_fdi.hybrid.hybrid_bank`; the noise levels are the benchmark's σ).
#: ``start`` is the start of the CUSUM: before it the hybrid cannot alarm, so its false alarms are counted
#: over t_end − start, not t_end − t_start (the page states both). Chosen with perf/hybrid_settings.py on the
#: trained geometry observer at σ = 0.02 (60 fault-free records of the calibration stream for the GLR's
#: tail, 30 fault-free and 50 faulty records of the evaluation stream for the delays; the benchmark's
#: ceiling run draws from the same streams, so its hybrid rows are not wholly out of sample):
#:
#: * anchored at 2 s with the 2-s error as its covariance, the CUSUM from 5 s, past the anchor's transient
#:   (a CUSUM started at the anchor keeps what the transient left);
#: * ``reanchor_k`` = 3: the KKL's error at 2 s is 0.4–0.7 rad per unmeasured phase, so k = 8 asked for a
#:   disagreement beyond π, which a wrapped angle never reaches, and the lock test never fired; three
#:   records whose KKL was 1.6–2.4 rad off at the anchor then stayed locked onto a wrong state (fault-free
#:   GLR maxima of 205–3138, against the ceiling's 11). With k = 3 they restart about 1 s after the anchor
#:   (the test also needs the filter's own readings to be inconsistent, which a locked filter rarely is);
#: * ``q_inflation`` = 10: with the true process noise, a filter whose covariance collapsed keeps an error
#:   in a weakly observed direction (0.27 rad on one record, for the whole run) and its GLR grows to 205;
#:   ten times the noise lets it correct, and the largest fault-free GLR maximum falls to 9.7, the delays
#:   to within 0.0–0.14 s of the ceiling's on drifts, sigmoids, sinusoids and biases;
#: * ``settle_p`` = 0.2, ``settle_max`` = 3 s (the settling gate of :mod:`kkl_fdi.hybrid`), added after the
#:   ceiling run's matched comparison found no operating point for the hybrid: two of its 60 fault-free
#:   evaluation records alarmed at every threshold multiplier up to 5 (one to 10). On both the KKL was
#:   1.9–2.0 rad off at the anchor. One bank restarted at 4.9 s and its CUSUM, running at once, gathered a
#:   g of 7× h while the new filter converged; on the other, no restart fired (the KKL agreed with the
#:   wrong filter), and a bias hypothesis absorbed the slow convergence, to 432× h. Measured on that run's
#:   records with this observer (perf/hybrid_settle.py): the nominal filter's windowed NIS/ν is
#:   0.83–1.1 once settled and 1.3–2.0 while converging; with the gate, the two records' largest g/h fall to
#:   0.7 and 1.6, the calibration's h_i are unchanged, and at the first multiplier with no fault-free alarm
#:   (1.75) the hybrid is within 2× of the ceiling's time to detection on 17 of 18 cells (1.2× on 10), with
#:   smooth and abrupt faults 100 / 100 % detected / isolated. ``settle_p`` = 0.05 leaves one fault-free
#:   record alarming up to 3× h: operating point 5×, within 2× on 14 of 18 cells.
HYBRID = {"t_anchor": 2.0, "start": 5.0, "reanchor_k": 3.0, "bias_rate": 0.05, "q_inflation": 10.0,
          "settle_p": 0.2, "settle_max": 3.0}


#: What each method is, for tables.
METHOD_LABELS = {
    "paper": "paper observer, paper rule (τ_i, r_Δ)",
    "paper-cusum-r": "paper observer, CUSUM on r_i",
    "geometry": "geometry observer, paper rule (τ_i, r_Δ)",
    "geometry-cusum-r": "geometry observer, CUSUM on r_i",
    "geometry-cusum-dr": "geometry observer, CUSUM on r̃_i",
    "paper-glr": "paper observer, signature-matched CUSUM on e = y − ŷ",
    "paper-manifold": "paper observer, CUSUM on the manifold residual z − T(T*(z))",
    "geometry-glr": "geometry observer, signature-matched CUSUM on e = y − ŷ",
    "geometry-manifold": "geometry observer, CUSUM on the manifold residual z − T(T*(z))",
    f"{SLOW}-cusum-r": "geometry observer with a slower z-filter, CUSUM on r_i",
    "ukf": "UKF (true model), innovation threshold",
    "ukf-cusum": "UKF (true model), CUSUM on |ν_i|",
    "bank": "bank of KKL observers, threshold on s_i",
    "bank-cusum": "bank of KKL observers, CUSUM on s_i",
    "ceiling": "ceiling: bias-augmented UKF bank (true model), multi-hypothesis GLR",
    "hybrid-glr": "hybrid: the ceiling's bank anchored on the geometry observer, re-anchored on lock loss",
    "paper-hybrid-glr": "hybrid: the ceiling's bank anchored on the paper observer, re-anchored on lock loss",
    "hybrid-prior": "the hybrid's bank started from the prior (no observer), nothing to re-anchor on",
}


def sources(models: dict, system, t, y, spec: BenchmarkSpec, needed: set, device=None, x0=None,
            anchor: dict | None = None, truth=None, onset=None) -> dict:
    """The residual sources named in ``needed`` for records y (B, T, n_y), as float32 arrays. ``x0``
    (B, n_x): the records' true initial states, which only the ceiling (``glr_bank``) is given.
    ``anchor``: {variant: x0_sd (n_x,)}, the KKL's error at the hybrid's anchor as measured on the
    calibration records (:func:`anchor_errors`), for the ``hy_<variant>`` sources. ``truth`` (B, T, n_x):
    the records' states, used only to score the hybrid banks (never given to one): each ``hy_*`` source
    adds per-record diagnostics ``<source>:restarts`` (the bank's restarts after its anchor) and
    ``<source>:off_lock`` (1 when the nominal filter is more than 1 rad off the truth on an unmeasured
    phase between the CUSUM's start and ``onset`` (B,) s, NaN for a fault-free record;
    :func:`kkl_fdi.hybrid.off_lock`)."""
    out = {}
    dt = float(t[1] - t[0])
    kkl_x = {}
    for v in ("paper", "geometry", SLOW):
        if not {f"r_{v}", f"dr_{v}", f"sm_{v}", f"m_{v}", f"hy_{v}"} & set(needed):
            continue
        obs = models[v]
        d = obs.design.shift_vectors() if f"m_{v}" in needed else None
        est = obs.estimate(t, y, directions=None if d is None else d / np.linalg.norm(d, axis=1, keepdims=True))
        if f"hy_{v}" in needed:
            kkl_x[v] = est.x_hat
        e = y - est.y_hat
        r = np.abs(e)
        out[f"r_{v}"] = r.astype(np.float32)
        out[f"dr_{v}"] = differentiated(r, dt).astype(np.float32)
        if f"sm_{v}" in needed:
            from .signatures import step_gain_matrix
            G = step_gain_matrix(obs, dt)
            out[f"sm_{v}"] = np.abs(e @ (G / np.linalg.norm(G, axis=1, keepdims=True)).T).astype(np.float32)
        if d is not None:
            out[f"m_{v}"] = np.abs(est.off_manifold).astype(np.float32)
    if "nu_ukf" in needed:
        from ..ukf import ukf
        u = ukf(system, t, y, sigma_w=spec.sigma, sigma_v=spec.sigma, device=device)
        out["nu_ukf"] = np.abs(u["innovation"]).astype(np.float32)
    if "s_bank" in needed:
        from ..bank import bank_residuals
        out["s_bank"] = bank_residuals(models["bank"], system, t, y).astype(np.float32)
    if "glr_bank" in needed:
        from ..ukf import bias_bank
        if x0 is None:
            raise ValueError("x0: the ceiling (glr_bank) needs the records' true initial states")
        start = max(1, int(np.argmax(t >= spec.t_start - 1e-12)))
        out["glr_bank"] = bias_bank(system, t, y, sigma_w=spec.sigma, sigma_v=spec.sigma, start=start, x0=x0,
                                    device=device, **CEILING)["glr"].astype(np.float32)
    for name in sorted(n for n in needed if n.startswith("hy_")):
        out.update(_hybrid_source(name, system, t, y, spec, kkl_x, anchor, truth, onset, device))
    return out


def _hybrid_source(name, system, t, y, spec, kkl_x, anchor, truth, onset, device) -> dict:
    from ..hybrid import bank_kwargs, hybrid_bank, off_lock, prior_start
    v = name.split("_", 1)[1]
    if v == "prior":
        x_hat, P0 = prior_start(system, t, y, spec.sigma)
        kw = {"P0": P0, "t_anchor": float(t[0])}
    else:
        if not anchor or v not in anchor:
            raise ValueError(f"anchor: the hybrid ({name}) needs the KKL's error at its anchor, measured on the "
                             "calibration records (anchor_errors)")
        x_hat, kw = kkl_x[v], {"x0_sd": np.asarray(anchor[v], dtype=np.float64), "t_anchor": HYBRID["t_anchor"]}
    res = hybrid_bank(system, t, y, x_hat, sigma_w=spec.sigma, sigma_v=spec.sigma, device=device,
                      **bank_kwargs(HYBRID), **kw)
    out = {name: res.glr.astype(np.float32),
           f"{name}:restarts": res.n_reanchors.astype(np.float32)}
    if truth is not None:
        out[f"{name}:off_lock"] = off_lock(system, res.x_nominal, truth, t, float(t[res.start]),
                                           onset).astype(np.float32)
    return out


def anchor_errors(models: dict, system, t, y, x, needed) -> dict:
    """{variant: x0_sd}: the KKL's error standard deviation at the hybrid's anchor (``HYBRID['t_anchor']``)
    per state, measured on fault-free records with known truth ``x`` (the benchmark's calibration records),
    for every ``hy_<variant>`` source in ``needed`` (:func:`kkl_fdi.hybrid.anchor_sd`)."""
    from ..hybrid import anchor_sd
    out = {}
    for name in sorted(n for n in needed if n.startswith("hy_") and n != "hy_prior"):
        v = name.split("_", 1)[1]
        out[v] = anchor_sd(system, t, models[v].estimate(t, y).x_hat, x, HYBRID["t_anchor"]).tolist()
    return out


def cusum(u: np.ndarray, mu, sd, drift: float, start: int = 0) -> np.ndarray:
    """One-sided CUSUM along axis −2 of u (…, T, n): g_k = max(0, g_{k−1} + (u_k − μ)/sd − ν), g = 0
    before sample ``start`` (computed by :func:`kkl_fdi.utils.lindley`, the detector's own recursion)."""
    from ..utils import lindley
    e = (np.asarray(u, dtype=np.float64) - np.asarray(mu)) / np.asarray(sd) - drift
    g = np.zeros_like(e)
    g[..., start:, :] = np.moveaxis(lindley(np.moveaxis(e[..., start:, :], -2, 0), 0.0), 0, -2)
    return g


def alarm_episodes(alarm) -> int:
    """Number of alarm episodes (rising edges, an alarm at the first sample counts as one)."""
    a = np.asarray(alarm, bool).astype(np.int8)
    return int(a[0] + np.sum(np.diff(a) == 1)) if a.size else 0


def _first_cross(cm: np.ndarray, m: float):
    """Per row of a running maximum ``cm`` (B, K): first column with cm > m (−1 if none)."""
    hit = cm > m
    first = np.argmax(hit, axis=1)
    return np.where(hit[:, -1], first, -1)


def evaluate_method(D: np.ndarray, Iso: np.ndarray, hD: np.ndarray, hI: np.ndarray, t: np.ndarray,
                    rows: pd.DataFrame, spec: BenchmarkSpec) -> pd.DataFrame:
    """Decisions of one method on records (B, T, n_y) at every multiplier; one row per (run, multiplier).

    Faulty runs: ``pre_alarm`` (an alarm in [t_start, onset)), ``delay`` (first alarm in the window after
    the onset), ``isolated`` (the sensor of the first isolation alarm in the window, 0 for none) and
    ``iso_delay``. Fault-free runs: ``fa`` (any alarm after t_start) and ``episodes`` (at each m).
    """
    ND = (D / hD).max(-1)
    NI_all = Iso / hI
    NI = NI_all.max(-1)
    argI = NI_all.argmax(-1)
    live = t >= spec.t_start - 1e-12
    onset = rows["onset"].to_numpy()
    B = len(rows)
    ff = np.isnan(onset)
    out = []
    dt = float(t[1] - t[0])
    on_ix = np.where(ff, 0, np.searchsorted(t, np.nan_to_num(onset) - 1e-12))
    K = int(np.ceil(spec.window / dt)) + 1
    idx = np.clip(on_ix[:, None] + np.arange(K)[None], 0, len(t) - 1)
    in_win = (on_ix[:, None] + np.arange(K)[None]) < len(t)
    postD = np.where(in_win, np.take_along_axis(ND, idx, 1), -np.inf)
    postI = np.where(in_win, np.take_along_axis(NI, idx, 1), -np.inf)
    cmD = np.maximum.accumulate(postD, axis=1)
    cmI = np.maximum.accumulate(postI, axis=1)
    pre_mask = live[None] & (t[None] < np.where(ff, np.inf, onset)[:, None] - 1e-12)
    preD = np.where(pre_mask, ND, -np.inf).max(1)
    allD = np.where(live[None], ND, -np.inf).max(1)
    for m in spec.multipliers:
        fd = _first_cross(cmD, m)
        fi = _first_cross(cmI, m)
        at = idx[np.arange(B), np.maximum(fi, 0)]          # the sample of the first isolation alarm
        iso = np.where(fi >= 0, argI[np.arange(B), at] + 1, 0)
        ep = np.array([alarm_episodes(ND[b, live] > m) if ff[b] else 0 for b in range(B)])
        out.append(pd.DataFrame({
            "run": rows["run"].to_numpy(), "multiplier": float(m),
            "fa": np.where(ff, allD > m, False), "episodes": ep,
            "pre_alarm": np.where(ff, False, preD > m),
            "detected": (fd >= 0) & ~ff,
            "delay": np.where((fd >= 0) & ~ff, fd * dt, np.nan),
            "isolated": np.where(ff, 0, iso),
            "iso_delay": np.where((fi >= 0) & ~ff, fi * dt, np.nan)}))
    return pd.concat(out, ignore_index=True)


def _needed(methods) -> set:
    return {s for m in methods for s in METHODS[m][:2]}


def _model_of(source: str) -> str | None:
    """The entry of ``models`` a residual source needs (None: the UKFs, which need only the system)."""
    if source in ("nu_ukf", "glr_bank", "hy_prior"):
        return None
    return "bank" if source == "s_bank" else source.split("_", 1)[1]


def available_methods(models: dict) -> list:
    """The methods whose residual sources the given ``models`` can produce, but those run only on request
    (:data:`ON_REQUEST`)."""
    return [m for m in METHODS if m not in ON_REQUEST
            and all(_model_of(s) in (None, *models) for s in METHODS[m][:2])]


def calibrate(src: dict, methods, t, spec: BenchmarkSpec) -> dict:
    """Per method: CUSUM statistics (μ, s of each source) and per-sensor thresholds (max over the
    calibration runs after t_start) of its detection and isolation statistics."""
    live = t >= spec.t_start - 1e-12
    start = int(np.argmax(live))
    cal = {}
    for m in methods:
        dsrc, isrc, rule = METHODS[m]
        entry = {"rule": rule}
        for role, s in (("D", dsrc), ("I", isrc)):
            u = src[s][:, live]
            entry[role] = {"source": s, "mu": u.mean(axis=(0, 1)).astype(np.float64),
                           "sd": u.std(axis=(0, 1)).astype(np.float64) + 1e-12}
            h = statistic(src, entry, role, spec, start)[:, live].max(axis=(0, 1)).astype(np.float64)
            entry[role]["h"] = np.maximum(h, 1e-12)
        cal[m] = entry
    return cal


def statistic(src, entry, role, spec, start):
    e = entry[role]
    u = src[e["source"]]
    return cusum(u, e["mu"], e["sd"], spec.cusum_drift, start) if entry["rule"] == "cusum" else u


def check_models(system, models: dict, spec: BenchmarkSpec) -> set:
    spec.validate(system.n_y)
    need = _needed(spec.methods)
    for s in need:
        key = _model_of(s)
        if key is not None and key not in models:
            raise ValueError(f"methods: {sorted(m for m in spec.methods if s in METHODS[m][:2])} need the "
                             f"{key!r} model, which was not given")
    return need
