"""A true-model reference estimator: a bootstrap particle filter with wrapped states (issue 28).

The learned observer's estimation error means little until the best possible estimator has been measured
on the same records. For a system with angles (the Kuramoto phases) that estimator lives on the torus:
this particle filter knows the true model f, the process and measurement noise levels and the box of
initial conditions, and it compares angles on the circle. It is a reference, not a product: it costs
thousands of model evaluations per sample.

The model is the one the records are simulated with (:func:`kkl_fdi.simulate.rk4`):
x_{k+1} = RK4(f + w_k, x_k, Δt), with w_k ~ N(0, σ_w² I) held over the step, and y_k = h(x_k) + v_k,
v_k ~ N(0, σ_v² I).

* **Start.** The prior is uniform on the box. The first reading is used at once: each measured coordinate
  starts from N(y_0, σ_v²), its posterior under a flat prior, and each unmeasured one from the uniform
  prior. (Drawing every coordinate from the box would leave no particle within σ_v of y_0 in five
  measured dimensions.)
* **Step.** Each particle takes the RK4 step with a noise draw of its own; its log-weight adds the
  Gaussian log-likelihood of the reading.
* **Estimate.** The weighted mean, on the circle for the periodic coordinates: around the heaviest
  particle, x̂ = x_ref + atan2(Σ w sin(x − x_ref), Σ w cos(x − x_ref)), so that an estimate of an
  unwrapped phase stays unwrapped.
* **Resampling** (systematic) when the effective sample size falls under half the particles, then the
  kernel of Liu and West (2001): each particle is drawn towards the particles' mean by a = √(1 − h²) and
  jittered by h = ``roughen`` times their spread per coordinate, so that resampling keeps the mean and
  the variance while it gives copies of one particle room to differ (the process noise alone is
  σ_w·Δt per step). The kernel is an approximation, so the filter's own convergence is checked by
  doubling the particles (``perf/estimation_reference.py``).
* **From the truth** (``x0``): every particle starts at the record's true initial state. That filter is
  the estimation counterpart of the FDI page's ceiling: the best estimate *given* the initial state, a
  bound that no estimator started from the prior can beat on average. Started from the prior, this
  filter needs far more particles to find the unmeasured phases than a reference run can afford (the
  closing notes of issue 28 give the measurements).
* **Why not pyRecEst.** pyRecEst's ``HypertoroidalParticleFilter`` (KIT-ISAS), the maintained one on the
  torus, was read and not used: it is one filter object per record (this one runs every record of a batch in
  one torch computation, on a GPU where there is one), it resamples without a kernel, so that with process
  noise of σ_w·Δt per step copies of a particle stay identical and the cloud degenerates, and it would add a
  dependency outside the pinned environment for what is a few dozen lines here.
* **Collapse.** A step whose effective sample size before resampling is under :data:`ESS_FLOOR` is
  counted, per record, and reported: it is never hidden by the resampling that follows it.
"""
from __future__ import annotations

import time
from dataclasses import dataclass

import numpy as np

#: A step whose effective sample size is below this many particles is counted as a collapse.
ESS_FLOOR = 10.0


@dataclass
class PFResult:
    """Estimates (B, T, n_x), and per record: steps with a collapse (ESS under :data:`ESS_FLOOR`),
    resamplings, the smallest ESS; the seconds per sample and record."""

    x_hat: np.ndarray
    collapses: np.ndarray
    resamples: np.ndarray
    ess_min: np.ndarray
    n_particles: int
    seconds_per_sample: float


def _periodic(system) -> np.ndarray:
    from .hybrid import periodic_coordinates
    return periodic_coordinates(system)


def check_inputs(system, t, y, sigma_w: float, sigma_v: float, n_particles: int, roughen: float):
    """The checks of :func:`particle_filter`, each naming its parameter, before any compute."""
    if not isinstance(n_particles, (int, np.integer)) or n_particles <= 0:
        raise ValueError(f"n_particles: must be a positive integer, got {n_particles!r}")
    if not np.isfinite(sigma_v) or sigma_v <= 0:
        raise ValueError(f"sigma_v: the measurement noise must be > 0 (the likelihood divides by it), got {sigma_v}")
    if not np.isfinite(sigma_w) or sigma_w < 0:
        raise ValueError(f"sigma_w: the process noise must be ≥ 0, got {sigma_w}")
    if not np.isfinite(roughen) or not 0 <= roughen < 1:
        raise ValueError(f"roughen: the kernel's share h of the spread must lie in [0, 1) (its shrinkage is "
                         f"√(1 − h²)), got {roughen}")
    if not _periodic(system).any():
        raise ValueError(f"system: {getattr(system, 'name', system)} declares no periodic coordinate; this is the "
                         "filter on the torus (for a system without angles, the UKF of kkl_fdi.ukf is the reference)")
    from .utils import checked_records
    return checked_records("y", y, t, system.n_y, "readings",
                           "every reading must be finite (the reference filter has no missing-reading rule)")


def particle_filter(system, t, y, sigma_w: float, sigma_v: float, n_particles: int = 20000, seed: int = 0,
                    roughen: float = 0.05, x0=None, device=None) -> PFResult:
    """Run the particle filter on records ``y`` (B, T, n_y) sampled at ``t`` (T,); see the module docstring.
    ``x0`` (B, n_x): start every particle of each record there (the filter from the truth) instead of the
    prior. Runs in torch, float64, on ``device`` (default: CUDA when present, else the CPU), all records at
    once."""
    import torch

    from .simulate import rk4_step
    from .utils import default_device
    t, y = check_inputs(system, t, y, sigma_w, sigma_v, n_particles, roughen)
    dev = default_device(device)
    B, T, _ = y.shape
    N, n_x = int(n_particles), system.n_x
    meas = list(system.measured)
    per = torch.as_tensor(_periodic(system), device=dev)
    gen = torch.Generator(device=dev).manual_seed(int(seed))
    dd = dict(dtype=torch.float64, device=dev)

    def normal(*shape):
        return torch.randn(*shape, generator=gen, **dd)

    lo, hi = (float(v) for v in system.box)
    yt = torch.as_tensor(y, **dd)
    if x0 is None:
        x = lo + (hi - lo) * torch.rand(B, N, n_x, generator=gen, **dd)
        x[..., meas] = yt[:, None, 0] + sigma_v * normal(B, N, len(meas))
    else:
        x0 = np.asarray(x0, dtype=np.float64)
        if x0.shape != (B, n_x) or not np.isfinite(x0).all():
            raise ValueError(f"x0: expected finite initial states of shape {(B, n_x)}, got {x0.shape}")
        x = torch.as_tensor(x0, **dd)[:, None].repeat(1, N, 1)
    logw = torch.zeros(B, N, **dd)
    out = np.empty((B, T, n_x))
    collapses = np.zeros(B, dtype=int)
    resamples = np.zeros(B, dtype=int)
    ess_min = np.full(B, float(N))
    shrink = float(np.sqrt(max(0.0, 1.0 - roughen ** 2)))
    rows = torch.arange(B, device=dev)[:, None]
    f = system.f_torch
    t0 = time.perf_counter()
    for k in range(T):
        if k > 0:
            w = sigma_w * normal(B, N, n_x) if sigma_w > 0 else None
            x = rk4_step(f, x, float(t[k] - t[k - 1]), w)
            logw = logw - 0.5 * (((yt[:, None, k] - x[..., meas]) / sigma_v) ** 2).sum(-1)
        logw = logw - logw.max(dim=1, keepdim=True).values
        wts = torch.exp(logw)
        wts = wts / wts.sum(dim=1, keepdim=True)
        ess = 1.0 / (wts ** 2).sum(dim=1)
        out[:, k] = _mean(x, wts, per).cpu().numpy()
        ess_np = ess.cpu().numpy()
        ess_min = np.minimum(ess_min, ess_np)
        collapses += ess_np < ESS_FLOOR
        low = ess < 0.5 * N
        if k > 0 and bool(low.any()):
            idx = _systematic(wts, gen)
            new = x[rows, idx]
            # Liu-West kernel: shrink towards the mean by a, then a jitter of h times the spread, with
            # a² + h² = 1, so that resampling keeps the particles' mean and variance
            mu = new.mean(dim=1, keepdim=True)
            dev_ = new - mu
            sd = dev_.std(dim=1, keepdim=True)
            new = mu + shrink * dev_ + roughen * sd * normal(B, N, n_x)
            keep = low[:, None, None]
            x = torch.where(keep, new, x)
            logw = torch.where(low[:, None], torch.zeros_like(logw), logw)
            resamples += low.cpu().numpy()
    el = time.perf_counter() - t0
    return PFResult(x_hat=out, collapses=collapses, resamples=resamples, ess_min=ess_min, n_particles=N,
                    seconds_per_sample=el / (T * B))


def _mean(x, wts, per):
    """Weighted mean (B, n_x) of particles (B, N, n_x); periodic coordinates on the circle, around the heaviest
    particle (so an unwrapped phase stays unwrapped)."""
    import torch
    ref = x[torch.arange(x.shape[0], device=x.device), wts.argmax(dim=1)]          # (B, n_x)
    d = x - ref[:, None]
    lin = (wts[..., None] * x).sum(1)
    circ = ref + torch.atan2((wts[..., None] * torch.sin(d)).sum(1), (wts[..., None] * torch.cos(d)).sum(1))
    return torch.where(per, circ, lin)


def _systematic(wts, gen):
    """Systematic resampling, per record: indices (B, N) drawn with one uniform offset per record."""
    import torch
    B, N = wts.shape
    u = (torch.rand(B, 1, generator=gen, dtype=wts.dtype, device=wts.device)
         + torch.arange(N, dtype=wts.dtype, device=wts.device)) / N
    c = torch.cumsum(wts, dim=1)
    c[:, -1] = 1.0
    return torch.searchsorted(c, u).clamp_(max=N - 1)
