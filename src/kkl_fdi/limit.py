"""How far from the limit: residual signatures, their gains, the residuals' effective noise, and the
ideal CUSUM delay that each residual allows for each fault of the benchmark.

For a fault ζ on sensor i, the *signature* of a residual generator is the response of its signed
residual to that fault on a noise-free twin of a benchmark record, Υ(t) = e(y + ζ) − e(y)
(:mod:`kkl_fdi.benchmark.signatures`, where the benchmark's signature-matched statistic takes it from). Its
value on sensor i long after a unit step is the steady-state gain g_i, the share of a bias that stays in the
residual; its peak is the share that shows for a moment.

The fault-free residual is coloured, so its *effective* noise is its long-run standard deviation
σ_eff (batch means over one-second batches, from the onset time on; the per-sample standard deviation
understates it when the noise is positively correlated).

The **ideal delay** is that of a CUSUM test matched to the fault, at a mean time between false alarms
of ARL0 samples. For a mean shift μ in Gaussian noise of variance σ², the Kullback–Leibler information
per sample is μ²/(2σ²), and the worst-case delay of the optimal test is about ln(ARL0) over it (Lorden
1971): for a step, 2σ²·δ·ln(ARL0)/(g·b)² seconds. When the shift changes with time (an observer that
follows the fault, a sigmoid, a growing sinusoid), the delay is the first time at which the
information gathered since the onset, Σ_k Σ_j μ_j(k)²/(2σ_eff,j²), reaches ln(ARL0), with μ the
twin's signature: a bound no detector on that residual can beat by much, and one a fault that the
residual forgets may never reach. Siegmund's approximation (Siegmund 1985) corrects Lorden's for a
CUSUM with a finite threshold and reference value; it is given for the steady-state gain.
"""
from __future__ import annotations

import math
import time

import numpy as np

from .artifacts import config_differences, sha256_file
from .artifacts import obtain as obtain_artifact
from .benchmark import SLOW
from .benchmark.signatures import step_gain_matrix, twin_records, unit_signatures  # noqa: F401  (notebook 11)
from .layout import limit_dir, limit_paths

#: The residual generators of the study (signed residuals): KKL observers by variant (and the geometry-aware
#: one with a slower z-filter, :data:`kkl_fdi.benchmark.SLOW`), and the UKF.
GENERATORS = ("paper", "geometry", SLOW, "ukf")


def signed_residuals(models: dict, system, t, y, sigma: float, which) -> dict:
    """{name: (B, T, n_y)}: y − ŷ for the KKL observers in ``which``, the innovation for 'ukf'."""
    out = {}
    for name in which:
        if name == "ukf":
            from .ukf import ukf
            out[name] = ukf(system, t, y, sigma_w=sigma, sigma_v=sigma)["innovation"]
        else:
            out[name] = y - models[name].estimate(t, y).y_hat
    return out


def long_run_sd(e: np.ndarray, batch: int) -> np.ndarray:
    """Long-run standard deviation per sensor of residuals e (B, T, n_y) by batch means: the batch means
    of ``batch`` samples have variance σ_eff²/batch when the batches are long against the correlation."""
    B, T, n = e.shape
    m = (T // batch) * batch
    means = e[:, :m].reshape(B, -1, batch, n).mean(axis=2).reshape(-1, n)
    return np.sqrt(batch * means.var(axis=0, ddof=1))


def gains(sig_step: np.ndarray, t, onset: float, settle: float = 2.0) -> dict:
    """From step signatures (n_y, T, n_y): per sensor the steady-state gain g_i (mean of Υ_ii over the last
    ``settle`` seconds), the peak gain max |Υ_ii|, the time of the peak after the onset, and the largest
    cross-gain max_{j≠i} |Υ_ji| at the end relative to |g_i|."""
    n_y = sig_step.shape[0]
    end = t >= t[-1] - settle
    after = t >= onset - 1e-12
    own = np.stack([sig_step[i, :, i] for i in range(n_y)])            # (n_y, T)
    g_ss = own[:, end].mean(axis=1)
    peak_idx = np.argmax(np.where(after, np.abs(own), -1), axis=1)
    g_peak = np.abs(own[np.arange(n_y), peak_idx])
    cross = np.array([max(abs(sig_step[i, end, j].mean()) for j in range(n_y) if j != i) for i in range(n_y)])
    return {"g_ss": g_ss, "g_peak": g_peak, "t_peak": t[peak_idx] - onset,
            "cross_ratio": cross / np.maximum(np.abs(g_ss), 1e-12)}


def lorden_step_delay(g: float, b: float, sigma: float, dt: float, arl0: float) -> float:
    """Lorden's delay (s) for a step b seen with gain g in noise σ: 2σ²·δ·ln(ARL0)/(g·b)²."""
    s = (g * b) ** 2
    return float("inf") if s == 0 else 2 * sigma ** 2 * dt * math.log(arl0) / s


def siegmund_arl(delta: float, k: float, h: float) -> float:
    """Siegmund's approximation of the average run length (samples) of a one-sided CUSUM on standardised
    observations with mean ``delta``, reference value k and threshold h:
    (e^{−2Δb} + 2Δb − 1)/(2Δ²) with Δ = delta − k and b = h + 1.166 (b² when Δ = 0)."""
    d, b = delta - k, h + 1.166
    if abs(d) < 1e-12:
        return b * b
    return (math.exp(-2 * d * b) + 2 * d * b - 1) / (2 * d * d)


def siegmund_step_delay(g: float, b: float, sigma: float, dt: float, arl0: float) -> float:
    """Delay (s) of the CUSUM matched to a step b·g in noise σ (reference value half the standardised
    shift), its threshold set so that Siegmund's ARL0 equals ``arl0`` samples."""
    delta = abs(g * b) / sigma
    if delta == 0:
        return float("inf")
    k = delta / 2
    lo, hi = 0.0, 1.0
    while siegmund_arl(0.0, k, hi) < arl0:
        hi *= 2
        if hi > 1e9:
            return float("inf")
    for _ in range(100):
        mid = (lo + hi) / 2
        lo, hi = (mid, hi) if siegmund_arl(0.0, k, mid) < arl0 else (lo, mid)
    return siegmund_arl(delta, k, hi) * dt


def information_delay(mu: np.ndarray, sd: np.ndarray, t, onset: float, arl0: float) -> float | None:
    """First time after ``onset`` (s) at which Σ_k Σ_j μ_j(k)²/(2σ_j²) since the onset reaches ln(ARL0), for
    one record's signature μ (T, n_y); None when it never does within the record."""
    after = t >= onset - 1e-12
    info = np.cumsum(np.where(after[:, None], mu ** 2 / (2 * sd ** 2), 0.0).sum(axis=1))
    hit = np.flatnonzero(info >= math.log(arl0))
    return float(t[hit[0]] - onset) if hit.size else None


def study(models: dict, system, dt: float, sigma: float = 0.02, n_twins: int = 8, n_noise: int = 40,
          t_end: float = 20.0, onset: float = 5.0, fa_per_run: float = 0.01, run_s: float = 30.0,
          magnitudes: dict | None = None, which=GENERATORS, seed: int = 0) -> dict:
    """Signatures, gains, σ_eff and ideal delays for the generators ``which`` (those whose models exist).

    ARL0 = run_s/fa_per_run seconds (the benchmark's goal: 1 % false alarms per 30-s run), in samples.
    Ideal delays are computed for the fault kinds whose signature is a deterministic mean change
    (failure, bias, sigmoid, sinusoid; growing noise changes the variance, not the mean), at the
    benchmark's magnitudes, on each of ``n_twins`` noise-free twins, with the benchmark's onset rules
    replaced by one onset at ``onset`` s."""
    from . import benchmark as bm
    from .faults import Fault, apply
    t0 = time.perf_counter()
    which = [w for w in which if w == "ukf" or w in models]
    n = int(round(t_end / dt)) + 1
    t = dt * np.arange(n)
    n_y = system.n_y
    y = twin_records(system, n_twins, t, seed)

    def res_fn(yy):
        return signed_residuals(models, system, t, yy, sigma, which)
    sig = unit_signatures(res_fn, y, t, onset, n_y)
    g = {k: gains(sig["step"][k], t, onset) for k in which}
    # effective noise: fault-free noisy records of the benchmark's calibration stream
    spec = bm.BenchmarkSpec(sigma=sigma, t_end=t_end, n_calib=n_noise, methods=["geometry"], seed=seed)
    rows = bm.calibration_rows(spec)
    tn, yn, _ = bm.simulate_records(system, spec, rows, dt, stream=1, n_total=n_noise)
    rn = signed_residuals(models, system, tn, yn, sigma, which)
    live = tn >= onset - 1e-12        # where the faults start: the filters' transients are over (the UKF's is long)
    batch = max(2, int(round(1.0 / dt)))
    noise = {k: {"sd": rn[k][:, live].std(axis=(0, 1)), "sd_eff": long_run_sd(rn[k][:, live], batch),
                 "mean": rn[k][:, live].mean(axis=(0, 1))} for k in which}
    arl0 = run_s / fa_per_run / dt
    mags = magnitudes or bm.DEFAULT_MAGNITUDES
    cases = []
    for kind in ("failure", "bias", "sigmoid", "sinusoid"):
        for b in mags[kind]:
            for i in range(1, n_y + 1):
                kw = {"kind": kind, "sensor": i, "onset": onset, "magnitude": float(b)}
                if kind == "sigmoid":
                    kw["rate"] = spec.sigmoid_rate
                elif kind == "sinusoid":
                    kw.update(rate=spec.ramp_rate, frequency=spec.frequency)
                cases.append((kind, float(b), i, Fault(**kw)))
    # every fault on every twin in one batch (the UKF runs its records in lock-step)
    yf = np.stack([apply(t, y[r], [f])[0] for *_, f in cases for r in range(n_twins)])
    base = res_fn(y)
    rf = res_fn(yf)
    rows_out = []
    for c, (kind, b, i, _) in enumerate(cases):
        for k in which:
            mu = rf[k][c * n_twins:(c + 1) * n_twins] - base[k]
            d = [information_delay(mu[r], noise[k]["sd_eff"], t, onset, arl0) for r in range(n_twins)]
            ok = [v for v in d if v is not None]
            step = kind in ("bias", "sigmoid")
            gi, si = g[k]["g_ss"][i - 1], noise[k]["sd_eff"][i - 1]
            rows_out.append({"generator": k, "kind": kind, "magnitude": b, "sensor": i,
                             "ideal_delay": float(np.median(ok)) if len(ok) * 2 > n_twins else np.nan,
                             "ideal_detectable": len(ok) / n_twins,
                             "lorden_step": lorden_step_delay(gi, b, si, dt, arl0) if step else np.nan,
                             "siegmund_step": siegmund_step_delay(gi, b, si, dt, arl0) if step else np.nan})
    return {"t": t, "onset": onset, "signatures": sig, "gains": g, "noise": noise, "arl0": arl0,
            "ideal": rows_out, "which": which, "dt": dt, "sigma": sigma, "n_twins": n_twins,
            "seconds": time.perf_counter() - t0}


# ----------------------------------------------------------------------------------- artefacts
#: The settings of :func:`study` that decide a saved study (parameters of notebook 11 of the same names).
SETTINGS = ("sigma", "n_twins", "n_noise", "t_end", "onset", "fa_per_run", "run_s", "seed")


def settings(**kw) -> dict:
    """The study's settings as saved (what :func:`obtain` compares)."""
    return {k: kw[k] for k in SETTINGS}


def save(res: dict, root, cfg: dict, observers: dict) -> None:
    """``limit/limit.npz`` (signatures), then ``limit/limit.json`` (the rest, settings, observer hashes)."""
    import hashlib
    import io

    from .artifacts import atomic_write_bytes, atomic_write_json
    npz, js = limit_paths(root)
    buf = io.BytesIO()
    arrays = {f"{kind}__{k}": v.astype(np.float32) for kind, dd in res["signatures"].items() for k, v in dd.items()}
    np.savez_compressed(buf, t=res["t"], **arrays)
    blob = buf.getvalue()
    atomic_write_bytes(npz, blob)
    meta = {k: res[k] for k in ("onset", "arl0", "ideal", "which", "dt", "sigma", "n_twins", "seconds")}
    meta["gains"] = {k: {a: np.asarray(v).tolist() for a, v in g.items()} for k, g in res["gains"].items()}
    meta["noise"] = {k: {a: np.asarray(v).tolist() for a, v in g.items()} for k, g in res["noise"].items()}
    atomic_write_json(js, {**meta, "settings": cfg, "observers": observers,
                                         "npz_sha256": hashlib.sha256(blob).hexdigest()})


def _made_with(cfg: dict | None, observers: dict | None) -> dict:
    """What a saved study is compared on: its settings and its observers' weights, the set of observers
    included (a list of (name, hash) pairs, so an observer more or less differs); None: not compared."""
    out = {"settings": cfg, "observers": None if observers is None else sorted(observers.items())}
    return {k: v for k, v in out.items() if v is not None}


def _saved_with(root) -> dict | None:
    """:func:`_made_with` of the study saved under ``root``; None when there is none, or its ``limit.npz`` is
    not the file its ``limit.json`` was saved with."""
    import json
    npz, js = limit_paths(root)
    if not (npz.exists() and js.exists()):
        return None
    meta = json.loads(js.read_text())
    if sha256_file(npz) != meta.get("npz_sha256"):
        return None
    return _made_with(meta["settings"], meta["observers"])


def load(root, cfg: dict | None = None, observers: dict | None = None) -> dict:
    """The study saved under ``root``; refused (ValueError) when it was made with other settings ``cfg`` or
    other ``observers`` (:func:`observer_hashes`), or its files do not belong together."""
    import json

    from .artifacts import require
    npz, js = limit_paths(root)
    d = limit_dir(root)
    meta = json.loads(require(js, "limit study").read_text())
    if sha256_file(require(npz, "limit study")) != meta["npz_sha256"]:
        raise ValueError(f"limit study {d}: limit.npz is not the file limit.json was saved with")
    bad = config_differences(_made_with(cfg, observers), _made_with(meta["settings"], meta["observers"]))
    if bad:
        raise ValueError(f"limit study {d}: made with other settings: " + "; ".join(bad))
    sig: dict = {}
    with np.load(npz) as z:
        t = z["t"]
        for key in z.files:
            if "__" in key:
                kind, k = key.split("__", 1)
                sig.setdefault(kind, {})[k] = z[key]
    return {**meta, "t": t, "signatures": sig}


def observer_hashes(models: dict) -> dict:
    return {k: m.weights_sha256 for k, m in sorted(models.items())}


def obtain(root, models: dict, system, dt: float, **kw) -> dict:
    """The saved study for these settings and observers, or (outside the book's workflow) a new one
    (:func:`kkl_fdi.artifacts.obtain`)."""
    cfg, obs = settings(**kw), observer_hashes(models)

    def compute():
        save(study(models, system, dt, **kw), root, cfg, obs)
        return load(root, cfg, obs)
    return obtain_artifact(f"limit study under {limit_dir(root)}", _made_with(cfg, obs), lambda: _saved_with(root),
                           lambda: load(root, cfg, obs), compute, maker="the limit_main job")
