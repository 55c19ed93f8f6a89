"""A transient-matched test on the KKL residual: a GLR whose signature is the residual's exact response to
a step, not its steady-state gain.

The z-filter of the observer (book eq-observer, ż = Az + By, run with the exact first-order hold of
:meth:`kkl_fdi.design.ObserverDesign.filter`) is linear. A step of size b on sensor i at sample j₀ therefore
moves z by exactly b·ψ_i(j − j₀), where ψ_i(ℓ) is the filter's response to a unit step ℓ samples after its
onset (:func:`step_response`): nonzero only in the components k·n_y + i, and growing from b₁ ≈ 0.06/|λ_k| at
the onset sample to its steady value 1/|λ_k|. To first order in b, the signed residual e = y − h(T*(z))
then moves by

    b · s_i(j; j₀),    s_i(j; j₀) = e_i − J(z_j) ψ_i(j − j₀),    J(z) = ∂h(T*(z))/∂z        (the signature)

with J the decoder's output Jacobian at the record's own z (:func:`output_jacobian`), recomputed at every
sample. Right after the onset s_i ≈ e_i: the bias is almost whole in the residual. Within a few
1/|λ| ≈ 60 ms the filter has followed it and s_i settles to the steady gain, the few percent that the
book's limit study measured (notebook 11, "How far from the limit"). Measured on the shipped observer at
eight moments of one noise-free record: at the onset sample 97–99 % of the step is in its own sensor's
residual; 1.5 s later −10 to +23 %, with the sign of the coupling there. A static map of the current
residual weighs both phases alike; this test weighs each sample by what a step would leave there.

The statistic is the windowed GLR of Willsky and Jones for a signature of unknown size and onset, each
hypothesis a change of the residual's mean at its onset (:func:`glr`):

    g(j) = max over sensors i and onsets j₀ in (j − W, j] of  N_i(j, j₀)² / D_i(j, j₀),
    N_i = Σ_{m=j₀}^{j} s_i(m; j₀)ᵀ Σ⁻¹ (e_m − ē),     D_i = Σ_{m=j₀}^{j} s_i(m; j₀)ᵀ Σ⁻¹ s_i(m; j₀) + …,

with ē the residual's mean just before j₀ and Σ the fault-free residual's covariance (:func:`fit_noise`).
The most likely (i, j₀) isolates and dates the fault. Cost: W·n_y hypotheses per sample, a few matrix
products each. The threshold is calibrated on fault-free records, as for every detector of the book.

What it can and cannot do, by construction: a unit step leaves Σ_ℓ |s_i(ℓ)|² of evidence over the
window, 9–16 samples' worth at full size on the shipped observer (0.15 s, at the eight moments above),
so it catches a step of a few σ at once. A slow fault (a sigmoid, a drift) has no transient to match:
its residual is the steady few percent, and the test sees no more of it than the residual does.

Measured (``perf/transient.py``: the shipped observer, σ = 0.02, 20-s records decided from 3 s, each
threshold the largest statistic of 30 fault-free records, a step at an onset in [8, 12] s, 20 records
per magnitude over the five sensors): no false alarm on 30 independent fault-free records for either
test; steps of 0.05 / 0.1 / 0.2 / 0.5 rad detected and isolated on 95 / 100 / 100 / 100 % of the records,
at a median of 0.038 / 0.008 / 0 / 0 s (0: at the onset sample), where the CUSUM on r_i (the benchmark's
``cusum-r`` rule, calibrated on the same records) detected 0 / 50 / 95 / 95 % and alarmed early on one
of the 20. At 8·10³ samples/s on one thread (0.08 × that CUSUM, the observer's estimate included),
it is not fast enough to be a default detector; it is not yet a method of the benchmark.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import torch

from .observer import uniform_dt

#: samples of one block of a long record (a block's signatures are (block + W) · W · n_y² floats: 16 MB for
#: the shipped observer's 20-sample window)
BLOCK = 4096


def step_response(design, dt: float, n: int) -> np.ndarray:
    """ψ (m, n): the response of each of the design's m filters to a unit step on its input, ℓ = 0, …, n − 1
    samples after the onset sample, under the exact first-order hold of the filter
    (z_j = a z_{j−1} + b₁ y_j + b₀ y_{j−1}, :meth:`kkl_fdi.design.ObserverDesign.foh_coefficients`):
    ψ(0) = b₁ and ψ(ℓ) = a ψ(ℓ − 1) + b₀ + b₁, which tends to (b₀ + b₁)/(1 − a) = 1/|λ|."""
    n = int(n)
    if n < 1:
        raise ValueError(f"n: must be at least 1, got {n}")
    a, b0, b1 = design.foh_coefficients(dt)
    psi = np.empty((design.m, n))
    psi[:, 0] = b1
    for k in range(1, n):
        psi[:, k] = a * psi[:, k - 1] + b0 + b1
    return psi


def output_jacobian(obs, z: np.ndarray, chunk: int = 4096) -> np.ndarray:
    """J (..., n_y, n_z) = ∂h(T*(z))/∂z at each z (..., n_z), by reverse-mode differentiation of the
    decoder (h selects the measured coordinates, so J is the rows of ∂T*/∂z that h keeps). In float64,
    as :meth:`kkl_fdi.observer.KKLObserver.tstar` evaluates T*."""
    z = np.asarray(z, dtype=np.float64)
    flat = z.reshape(-1, z.shape[-1])
    rows = list(obs.system.measured)
    out = np.empty((flat.shape[0], len(rows), flat.shape[1]))
    for s in range(0, flat.shape[0], chunk):
        zz = torch.as_tensor(flat[s:s + chunk]).clone().requires_grad_(True)
        with torch.enable_grad():
            y = obs.Tstar(zz).double()[:, rows]
            for r in range(len(rows)):   # each sample's output depends on its own z only
                (g,) = torch.autograd.grad(y[:, r].sum(), zz, retain_graph=r + 1 < len(rows))
                out[s:s + chunk, r] = g.numpy()
    return out.reshape(z.shape[:-1] + (len(rows), z.shape[-1]))


def signatures(jac: np.ndarray, psi: np.ndarray) -> np.ndarray:
    """s (T, W, n_y, n_y): s[j, ℓ, i] = e_i − J(z_j) ψ_i(ℓ), the residual's first-order response at
    sample j to a unit step on sensor i that began ℓ samples earlier (the module's signature), from the
    output Jacobians ``jac`` (T, n_y, n_z) and the step responses ``psi`` (m, W)."""
    T, n_y, n_z = jac.shape
    m = n_z // n_y
    jr = jac.reshape(T, n_y, m, n_y)                        # [j, output, filter k, input sensor i]
    resp = np.einsum("joki,kl->jlio", jr, psi)              # [j, ℓ, i, output] = (J ψ_i(ℓ))_output
    return np.eye(n_y)[None, None] - resp


@dataclass
class Noise:
    """The fault-free residual's mean ``mu`` (n_y,) and covariance ``cov`` (n_y, n_y), from ``n`` samples."""

    mu: np.ndarray
    cov: np.ndarray
    n: int


def check_noise(noise: Noise) -> Noise:
    """``noise`` after checking it: a finite mean and a symmetric positive definite covariance of the
    residual's size; anything else is refused naming the field."""
    mu, cov = np.asarray(noise.mu, float), np.asarray(noise.cov, float)
    if mu.ndim != 1 or not np.all(np.isfinite(mu)):
        raise ValueError(f"noise.mu: a finite vector is needed, got {mu!r}")
    if cov.shape != (mu.size, mu.size) or not np.all(np.isfinite(cov)) or not np.allclose(cov, cov.T):
        raise ValueError(f"noise.cov: a finite symmetric ({mu.size}, {mu.size}) matrix is needed, got shape "
                         f"{cov.shape}")
    if np.linalg.eigvalsh(cov).min() <= 0:
        raise ValueError("noise.cov: must be positive definite")
    return noise


def fit_noise(e) -> Noise:
    """:class:`Noise` of fault-free signed residuals ``e`` (..., T, n_y), or a list of records of any
    lengths, every sample pooled (cut the observer's settling off before). :func:`glr` uses the
    covariance; the mean is kept as a check of the calibration (each hypothesis is measured against the
    residual's own recent mean instead)."""
    parts = [np.asarray(x, float) for x in e] if isinstance(e, (list, tuple)) else [np.asarray(e, float)]
    n_y = parts[0].shape[-1]
    if any(p.shape[-1] != n_y for p in parts):
        raise ValueError(f"e: every record needs {n_y} sensors, got {sorted({p.shape[-1] for p in parts})}")
    flat = np.concatenate([p.reshape(-1, n_y) for p in parts])
    if flat.shape[0] < 2 * flat.shape[1] or not np.all(np.isfinite(flat)):
        raise ValueError(f"e: need at least {2 * flat.shape[1]} finite samples of fault-free residual")
    return check_noise(Noise(flat.mean(0), np.cov(flat, rowvar=False), flat.shape[0]))


def glr(obs, t, y, noise: Noise, window_s: float = 0.15, ref_s: float = 0.5, start_s: float = 0.0) -> dict:
    """The transient-matched GLR of one record (module docstring) for the observer ``obs``, each hypothesis a
    change of the residual's mean at its onset j₀ against its mean over the ``ref_s`` before j₀ (ē):

        N_i = Σ_{m=j₀}^{j} s_i(m; j₀)ᵀ Σ⁻¹ (e_m − ē),    D_i = Σ sᵀ Σ⁻¹ s + (Σ s)ᵀ Σ⁻¹ (Σ s) / M,

    the second term of D being the variance that the reference mean of M samples adds. The reference
    makes the test blind to the learned observer's own slow error: on fault-free records at σ = 0.02
    the signed residual is white at the sample scale but carries offsets of one or two σ that last
    seconds, and against the calibrated mean μ alone a window of steps fits them (the fault-free
    statistic's 90 % quantile was 80 where white noise gives about 15).

    The window and the reference are short because the transient is: after 0.15 s (about 2.5/|λ|) a
    step's signature is its steady few percent, and a longer window or reference only lets the
    hypotheses fit the observer's slow error. Measured on the shipped observer, σ = 0.02, four
    fault-free 9-s stretches and a step at 7 s on each sensor: with (0.5 s, 1 s) the fault-free
    maxima were 20–55 against 25–60 for a 0.05-rad step; with (0.15 s, 0.5 s) they were 17–21
    against 24–57, and 95–158 for a 0.1-rad step, each isolated on the right sensor.

    Returns ``g`` (T,), zero before the first onset hypothesised (``start_s`` + ``ref_s``: the
    observer's settling, then the reference), the most likely ``sensor`` (T,) (0-based) and ``lag``
    (T,) (samples since the most likely onset), and the signed residual ``e`` (T, n_y). Long records
    run in blocks of :data:`BLOCK` samples. A record too short for any onset is refused, naming
    ``start_s`` and ``ref_s``. ``y`` is read on the model's grid and with periodic coordinates unwrapped,
    as :mod:`kkl_fdi.records` reads files: a wrapped phase is a 2π step, and the test alarms on it."""
    t = np.asarray(t, dtype=np.float64)
    y = np.asarray(y, dtype=np.float64)
    if y.ndim != 2:
        raise ValueError(f"y: one record (T, n_y) is needed, got shape {y.shape}")
    for name, v in (("window_s", window_s), ("ref_s", ref_s)):
        if not v > 0:
            raise ValueError(f"{name}: must be > 0, got {v}")
    check_noise(noise)
    if noise.mu.size != y.shape[1]:
        raise ValueError(f"noise: fitted for {noise.mu.size} sensors, the record has {y.shape[1]}")
    est = obs.estimate(t, y, keep_z=True)
    dt = uniform_dt(t)
    W = max(1, int(round(window_s / dt)))
    M = max(1, int(round(ref_s / dt)))
    psi = step_response(obs.design, dt, W)
    e = y - est.y_hat
    P = np.linalg.inv(noise.cov)
    T, n_y = e.shape
    cum = np.concatenate([np.zeros((1, n_y)), np.cumsum(e, axis=0)])
    first = int(np.searchsorted(t, t[0] + start_s - 1e-9)) + M      # the first onset hypothesised
    if first >= T:      # no onset could be tested: say so, never answer g = 0 ("no fault")
        raise ValueError(f"start_s, ref_s: the record's {t[-1] - t[0]:.3g} s end before the first onset tested "
                         f"({start_s:g} s of settling + {ref_s:g} s of reference)")
    g = np.zeros(T)
    sensor = np.zeros(T, dtype=int)
    lag = np.zeros(T, dtype=int)
    lags = np.arange(W)
    for b0 in range(first, T, BLOCK):
        b1 = min(T, b0 + BLOCK)
        lo = max(first, b0 - W + 1)                 # the block's onsets: those of its samples' windows
        n = b1 - lo
        s = signatures(output_jacobian(obs, est.z[lo:b1]), psi)          # (n, W, i, out)
        sp = s @ P                                                       # Σ⁻¹ s (Σ⁻¹ is symmetric)
        c = np.einsum("jlio,jo->jli", sp, e[lo:b1])                     # sᵀ Σ⁻¹ e
        d = np.einsum("jlio,jlio->jli", sp, s)                          # sᵀ Σ⁻¹ s
        # onset lo + a; its term at lag q sits at row a + q: sum along the diagonals
        a = np.arange(n)[:, None] + lags[None, :]
        ok = a < n
        ar = np.where(ok, a, 0)
        cd = np.where(ok[..., None], c[ar, lags[None, :]], 0.0).cumsum(1)            # (onset, q, i)
        dd = np.where(ok[..., None], d[ar, lags[None, :]], 0.0).cumsum(1)
        sd = np.where(ok[..., None, None], sp[ar, lags[None, :]], 0.0).cumsum(1)     # Σ Σ⁻¹ s, (onset, q, i, o)
        on = np.arange(lo, b1)
        ref = (cum[on] - cum[on - M]) / M                                # ē of each onset, (onset, o)
        N = cd - np.einsum("aqio,ao->aqi", sd, ref)
        D = dd + np.einsum("aqio,op,aqip->aqi", sd, noise.cov, sd) / M
        # at sample lo + j, the onsets j − q for q < W that are in the block
        rows = np.arange(b0 - lo, n)
        o = rows[:, None] - lags[None, :]
        valid = o >= 0
        orr = np.where(valid, o, 0)
        Nj, Dj = N[orr, lags[None, :]], D[orr, lags[None, :]]           # (rows, W, i)
        ratio = np.where(valid[..., None] & (Dj > 0), Nj * Nj / np.where(Dj > 0, Dj, 1.0), 0.0)
        flat = ratio.reshape(len(rows), -1)
        k = flat.argmax(1)
        g[b0:b1] = flat[np.arange(len(rows)), k]
        lag[b0:b1], sensor[b0:b1] = np.divmod(k, n_y)
    return {"g": g, "sensor": sensor, "lag": lag, "e": e, "window": W, "ref": M}
