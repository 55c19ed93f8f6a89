"""A batched unscented Kalman filter with the true model: the model-based residual generator.

Why written here rather than taken from a library: filterpy (the usual choice) is unmaintained and
runs one filter at a time in Python; the benchmark needs thousands of filters in lock-step, on the CPU
or a CUDA device. The filter below is the standard additive-noise UKF (Julier & Uhlmann; scaled sigma
points of van der Merwe with α = 1, β = 2, κ = 0, so every weight is ≥ 0 and the covariance update
stays positive semi-definite), vectorised over a batch of records with torch in float64.

Model (the same one that generated the data, book eq-system (the paper's system) with the noise model of
:func:`kkl_fdi.simulate.rk4`): x_{k+1} = RK4_δ(x_k) + δ·w_k with w_k ~ N(0, σ_w² I) held over the step,
y_k = h(x_k) + v_k with v_k ~ N(0, σ_v² I). So Q = (σ_w δ)² I and R = σ_v² I.

The residual is the innovation ν_k = y_k − ŷ_k⁻ (the one-step prediction, before the update); under
no fault it is zero-mean with covariance S_k, which the filter also returns.
"""
from __future__ import annotations

import numpy as np
import torch

from .simulate import rk4_step
from .utils import default_device, time_steps


def ukf(system, t, y, sigma_w: float = 0.02, sigma_v: float = 0.02, x0=None, P0=None,
        q_inflation: float = 1.0, device=None, jitter: float = 1e-10) -> dict:
    """Run a UKF on records ``y`` (B, T, n_y) sampled on ``t``; returns numpy arrays

    ``x_hat`` (B, T, n_x) filtered states, ``innovation`` (B, T, n_y) = y_k − h(x̂_k⁻) (0 at k = 0),
    ``S_diag`` (B, T, n_y) the innovation variances.

    Initialisation (when ``x0``/``P0`` are not given): measured states from the first sample
    (variance σ_v²), unmeasured states at the centre of the initial-condition box with the box's
    uniform variance (hi − lo)²/12.
    """
    y = np.asarray(y, dtype=np.float64)
    squeeze = y.ndim == 2
    if squeeze:
        y = y[None]
    dts, y = _checked(system, t, y, sigma_w, sigma_v, q_inflation)
    dt = float(np.mean(dts))
    n_x, n_y = system.n_x, system.n_y
    dev = default_device(device)
    dd = dict(dtype=torch.float64, device=dev)
    B = y.shape[0]
    meas = list(system.measured)
    Y = torch.as_tensor(y, **dd)
    lo, hi = system.box
    if x0 is None:
        x = torch.full((B, n_x), 0.5 * (lo + hi), **dd)
        x[:, meas] = Y[:, 0]
    else:
        x = torch.as_tensor(np.broadcast_to(x0, (B, n_x)).copy(), **dd)
    if P0 is None:
        p = torch.full((n_x,), (hi - lo) ** 2 / 12.0, **dd)
        p[meas] = sigma_v ** 2
        P = torch.diag_embed(p.expand(B, n_x).clone())
    else:
        P = torch.as_tensor(np.broadcast_to(P0, (B, n_x, n_x)).copy(), **dd)
    Q = (q_inflation * (sigma_w * dt) ** 2 + jitter) * torch.eye(n_x, **dd)
    R = sigma_v ** 2 * torch.eye(n_y, **dd)
    f = system.f_torch

    def predict(X, h):
        return rk4_step(f, X, h)

    out = _filter(predict, lambda Xs: Xs[..., meas], x, P, Y, dts, Q, R, jitter)
    del out["loglik"]
    if squeeze:
        out = {k: v[0] for k, v in out.items()}
    return out


def _checked(system, t, y, sigma_w, sigma_v, q_inflation):
    """(time steps, y as float64 (B, T, n_y)) after the checks both filters make; ValueError names the
    parameter."""
    if not sigma_v > 0:
        raise ValueError(f"sigma_v: the UKF needs a measurement noise level > 0, got {sigma_v}")
    if sigma_w < 0:
        raise ValueError(f"sigma_w: must be ≥ 0, got {sigma_w}")
    if not q_inflation > 0:
        raise ValueError(f"q_inflation: must be > 0, got {q_inflation}")
    dts = time_steps(t)
    y = np.asarray(y, dtype=np.float64)
    if y.ndim != 3 or y.shape[-1] != system.n_y or y.shape[1] != len(t):
        raise ValueError(f"y: expected shape (B, {len(t)}, {system.n_y}), got {y.shape}")
    if not np.all(np.isfinite(y)):
        raise ValueError("y: contains NaN or inf")
    return dts, y


def _wsum(w, a):
    """Σ_s w_s a[:, s] for a (B, S, n): the weighted mean of sigma points."""
    return (w[:, None] * a).sum(1)


def _wouter(w, a, b):
    """Σ_s w_s a[:, s] b[:, s]ᵀ for a (B, S, n), b (B, S, m): a weighted covariance of sigma points."""
    return (w[:, None, None] * a[..., :, None] * b[..., None, :]).sum(1)


def _mv(a, v):
    """The batched product a v of (B, n, k) and (B, k)."""
    return (a * v[:, None, :]).sum(-1)


def _filter(predict, measure, x, P, Y, dts, Q, R, jitter: float, keep: bool = True,
            loglik: bool = False) -> dict:
    """The additive-noise UKF over a batch (the scaled sigma points of the module docstring).

    ``predict(X, δ)`` propagates states (N, n) over one step, ``measure(Xs)`` maps sigma points
    (B, n_sig, n) to outputs (B, n_sig, n_y); ``x`` (B, n), ``P`` (B, n, n) the prior; ``Y`` (B, T, n_y);
    ``Q`` (n, n) or (B, n, n), ``R`` (n_y, n_y). Returns numpy ``x_hat``, ``innovation``, ``S_diag``
    (those three only when ``keep``) and, when ``loglik``, ``loglik`` (B, T): the Gaussian log-likelihood
    of each innovation, −½(νᵀS⁻¹ν + ln det S + n_y ln 2π), 0 at k = 0.

    A record's result does not depend on the records beside it, nor on its place in the batch. The update's
    sums over sigma points and its gain product are elementwise sums (:func:`_wsum`, :func:`_wouter`,
    :func:`_mv`): as batched matrix products (einsum), the innovation covariance S of a record at an odd
    place in the batch came out 1e-22 different from the same record alone, and a filter started from the
    prior that loses lock turned that into 0.5–1.3 rad within 8 s. The prediction's einsum and K S Kᵀ
    were found position-invariant here and stay (as elementwise sums they cost a bank about 10 % more);
    tests/test_benchmark.py checks the whole filter.
    """
    dd = dict(dtype=Y.dtype, device=Y.device)
    B, T, n_y = Y.shape
    n_x = x.shape[-1]
    n_sig = 2 * n_x + 1
    lam = 0.0  # α = 1, κ = 0
    wm = torch.full((n_sig,), 1.0 / (2 * (n_x + lam)), **dd)
    wm[0] = lam / (n_x + lam)
    wc = wm.clone()
    wc[0] = wm[0] + 2.0  # + (1 − α² + β)
    scale = float(np.sqrt(n_x + lam))
    eye = torch.eye(n_x, **dd)
    log2pi = n_y * float(np.log(2 * np.pi))

    x_hat = np.empty((B, T, n_x)) if keep else None
    innov = np.zeros((B, T, n_y)) if keep else None
    s_diag = np.zeros((B, T, n_y)) if keep else None
    ll = torch.zeros((B, T), **dd) if loglik else None

    def update(xp, Pp, yk, Xs):
        Ys = measure(Xs)                                     # (B, n_sig, n_y)
        ym = _wsum(wm, Ys)
        dY = Ys - ym[:, None]
        dX = Xs - xp[:, None]
        S = _wouter(wc, dY, dY) + R
        Pxy = _wouter(wc, dX, dY)
        K = torch.linalg.solve(S, Pxy.transpose(1, 2)).transpose(1, 2)   # Pxy S^{-1} (S symmetric)
        nu = yk - ym
        xn = xp + _mv(K, nu)
        Pn = Pp - K @ S @ K.transpose(1, 2)
        return xn, 0.5 * (Pn + Pn.transpose(1, 2)), nu, S

    def sigma_points(xm, Pm):
        L = torch.linalg.cholesky(Pm + jitter * eye)
        D = scale * L.transpose(1, 2)                        # rows: scaled columns of L
        return torch.cat([xm[:, None], xm[:, None] + D, xm[:, None] - D], 1)

    # k = 0: update the prior with the first sample (its innovation is not a residual)
    x, P, _, _ = update(x, P, Y[:, 0], sigma_points(x, P))
    if keep:
        x_hat[:, 0] = x.cpu().numpy()
    for k in range(1, T):
        Xs = sigma_points(x, P)
        Xp = predict(Xs.reshape(-1, n_x), float(dts[k - 1])).reshape(B, n_sig, n_x)
        xp = torch.einsum("s,bsi->bi", wm, Xp)
        dX = Xp - xp[:, None]
        Pp = torch.einsum("s,bsi,bsj->bij", wc, dX, dX) + Q
        # re-draw sigma points around the prediction (includes Q in the spread)
        Xs2 = sigma_points(xp, Pp)
        x, P, nu, S = update(xp, Pp, Y[:, k], Xs2)
        if loglik:
            Ls = torch.linalg.cholesky(S)
            w = torch.linalg.solve_triangular(Ls, nu[..., None], upper=False)[..., 0]
            ll[:, k] = -0.5 * ((w * w).sum(-1) + 2 * torch.log(torch.diagonal(Ls, dim1=1, dim2=2)).sum(-1)
                               + log2pi)
        if keep:
            x_hat[:, k] = x.cpu().numpy()
            innov[:, k] = nu.cpu().numpy()
            s_diag[:, k] = torch.diagonal(S, dim1=1, dim2=2).cpu().numpy()
    return {"x_hat": x_hat, "innovation": innov, "S_diag": s_diag,
            "loglik": ll.cpu().numpy() if loglik else None}


def bias_bank(system, t, y, sigma_w: float = 0.02, sigma_v: float = 0.02, bias_rate: float = 0.05,
              q_inflation: float = 1.0, start: int = 1, x0=None, x0_sd: float = 0.0, device=None,
              jitter: float = 1e-10) -> dict:
    """The true-model ceiling's residuals: a bank of n_y + 1 UKFs on each record ``y`` (B, T, n_y), and
    the multi-hypothesis generalised likelihood ratio (GLR) of a bias on each sensor.

    Filter 0 is the nominal UKF of :func:`ukf`. Filter i (1..n_y) carries the bias b_i of sensor i in
    its state: y_k = h(x_k) + b_i e_i + v_k, with b_i a random walk of ``bias_rate`` (units of y per √s;
    b_i(0) ~ N(0, bias_rate² · 1 s)), so it follows a bias that appears at any time and changes slowly.
    With ℓ^j_k the Gaussian log-likelihood of filter j's innovation at step k, the log-likelihood ratio
    of "sensor i is biased" against "no fault" is λ^i_k = ℓ^i_k − ℓ^0_k, and the statistic is its CUSUM
    (Page 1954; the multiple-model GLR of Willsky & Jones 1976 with the onset left to the recursion):
    g^i_k = max(0, g^i_{k−1} + λ^i_k) from sample ``start`` on (0 before). A fault is detected when some
    g^i crosses its threshold, and the most likely hypothesis (the largest g^i) isolates.

    The symmetry of a phase network: a common bias on every sensor equals a shift of every phase, so no
    filter can tell it from no fault; a bias on one sensor is seen through the coupling only.

    Initialisation: from ``x0`` (B, n_x), the records' initial states, with standard deviation ``x0_sd``
    on every state (the ceiling's oracle start, :data:`kkl_fdi.benchmark.CEILING`), else as :func:`ukf`
    does (measured states from the first sample, the others at the centre of the box).

    Returns numpy ``glr`` (B, T, n_y) = g^i, ``llr`` (B, T, n_y) = λ^i, and ``loglik`` (B, T, n_y + 1).
    """
    if not bias_rate > 0:
        raise ValueError(f"bias_rate: must be > 0, got {bias_rate}")
    dts, y = _checked(system, t, y, sigma_w, sigma_v, q_inflation)
    dt = float(np.mean(dts))
    n_x, n_y = system.n_x, system.n_y
    if not 1 <= int(start) <= len(t):
        raise ValueError(f"start: must lie in 1..{len(t)}, got {start}")
    if x0 is not None and np.shape(x0) != (y.shape[0], n_x):
        raise ValueError(f"x0: expected shape ({y.shape[0]}, {n_x}), got {np.shape(x0)}")
    if not x0_sd >= 0:
        raise ValueError(f"x0_sd: must be ≥ 0, got {x0_sd}")
    dd = dict(dtype=torch.float64, device=default_device(device))
    B, H = y.shape[0], n_y + 1
    meas = list(system.measured)
    Y = torch.as_tensor(y, **dd).repeat_interleave(H, dim=0)          # filter b·H + j: record b, hypothesis j
    E = torch.zeros((H, n_y), **dd)
    E[1:] = torch.eye(n_y, **dd)
    E = E.repeat(B, 1)                                                 # (B·H, n_y): the sensor of the bias
    lo, hi = system.box
    x = torch.zeros((B * H, n_x + 1), **dd)
    if x0 is None:
        x[:, :n_x] = 0.5 * (lo + hi)
        x[:, meas] = Y[:, 0]
        p = torch.full((n_x + 1,), (hi - lo) ** 2 / 12.0, **dd)
        p[meas] = sigma_v ** 2
    else:
        x[:, :n_x] = torch.as_tensor(np.asarray(x0, dtype=np.float64), **dd).repeat_interleave(H, dim=0)
        p = torch.full((n_x + 1,), x0_sd ** 2 + jitter, **dd)
    q = torch.full((n_x + 1,), q_inflation * (sigma_w * dt) ** 2 + jitter, **dd)
    ps, qs = p.repeat(B * H, 1), q.repeat(B * H, 1)
    biased = E.any(-1)
    ps[:, n_x] = torch.where(biased, bias_rate ** 2 * 1.0, 0.0)
    qs[:, n_x] = torch.where(biased, bias_rate ** 2 * dt, 0.0) + jitter
    P, Q = torch.diag_embed(ps), torch.diag_embed(qs)
    R = sigma_v ** 2 * torch.eye(n_y, **dd)
    f = system.f_torch

    def predict(X, h):
        return torch.cat([rk4_step(f, X[:, :n_x], h), X[:, n_x:]], 1)

    E_sig = E[:, None, :]

    def measure(Xs):
        return Xs[..., meas] + Xs[..., n_x:] * E_sig

    ll = _filter(predict, measure, x, P, Y, dts, Q, R, jitter, keep=False, loglik=True)["loglik"]
    ll = ll.reshape(B, H, len(t)).transpose(0, 2, 1)                   # (B, T, H)
    lam = ll[..., 1:] - ll[..., :1]
    g = np.zeros_like(lam)
    from .utils import lindley
    g[:, start:] = np.moveaxis(lindley(np.moveaxis(lam[:, start:], 1, 0), 0.0), 0, 1)
    return {"glr": g, "llr": lam, "loglik": ll}
