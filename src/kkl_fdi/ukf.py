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
    if not sigma_v > 0:
        raise ValueError(f"sigma_v: the UKF needs a measurement noise level > 0, got {sigma_v}")
    if sigma_w < 0:
        raise ValueError(f"sigma_w: must be ≥ 0, got {sigma_w}")
    if not q_inflation > 0:
        raise ValueError(f"q_inflation: must be > 0, got {q_inflation}")
    dts = time_steps(t)
    dt = float(np.mean(dts))
    y = np.asarray(y, dtype=np.float64)
    squeeze = y.ndim == 2
    if squeeze:
        y = y[None]
    n_x, n_y = system.n_x, system.n_y
    if y.ndim != 3 or y.shape[-1] != n_y or y.shape[1] != len(t):
        raise ValueError(f"y: expected shape (B, {len(t)}, {n_y}), got {y.shape}")
    if not np.all(np.isfinite(y)):
        raise ValueError("y: contains NaN or inf")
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
    n_sig = 2 * n_x + 1
    lam = 0.0  # α = 1, κ = 0
    wm = torch.full((n_sig,), 1.0 / (2 * (n_x + lam)), **dd)
    wm[0] = lam / (n_x + lam)
    wc = wm.clone()
    wc[0] = wm[0] + 2.0  # + (1 − α² + β)
    scale = float(np.sqrt(n_x + lam))
    f = system.f_torch
    eye = torch.eye(n_x, **dd)

    x_hat = np.empty((B, len(t), n_x))
    innov = np.zeros((B, len(t), n_y))
    s_diag = np.zeros((B, len(t), n_y))

    def update(xp, Pp, yk, Xs):
        Ys = Xs[..., meas]                                   # (B, n_sig, n_y)
        ym = torch.einsum("s,bsi->bi", wm, Ys)
        dY = Ys - ym[:, None]
        dX = Xs - xp[:, None]
        S = torch.einsum("s,bsi,bsj->bij", wc, dY, dY) + R
        Pxy = torch.einsum("s,bsi,bsj->bij", wc, dX, dY)
        K = torch.linalg.solve(S, Pxy.transpose(1, 2)).transpose(1, 2)   # Pxy S^{-1} (S symmetric)
        nu = yk - ym
        xn = xp + torch.einsum("bij,bj->bi", K, nu)
        Pn = Pp - K @ S @ K.transpose(1, 2)
        return xn, 0.5 * (Pn + Pn.transpose(1, 2)), nu, torch.diagonal(S, dim1=1, dim2=2)

    def sigma_points(xm, Pm):
        L = torch.linalg.cholesky(Pm + jitter * eye)
        D = scale * L.transpose(1, 2)                        # rows: scaled columns of L
        return torch.cat([xm[:, None], xm[:, None] + D, xm[:, None] - D], 1)

    # k = 0: update the prior with the first sample (its innovation is not a residual)
    x, P, _, _ = update(x, P, Y[:, 0], sigma_points(x, P))
    x_hat[:, 0] = x.cpu().numpy()
    for k in range(1, len(t)):
        Xs = sigma_points(x, P)
        Xp = rk4_step(f, Xs.reshape(-1, n_x), float(dts[k - 1])).reshape(B, n_sig, n_x)
        xp = torch.einsum("s,bsi->bi", wm, Xp)
        dX = Xp - xp[:, None]
        Pp = torch.einsum("s,bsi,bsj->bij", wc, dX, dX) + Q
        # re-draw sigma points around the prediction (includes Q in the spread)
        Xs2 = sigma_points(xp, Pp)
        x, P, nu, sd = update(xp, Pp, Y[:, k], Xs2)
        x_hat[:, k] = x.cpu().numpy()
        innov[:, k] = nu.cpu().numpy()
        s_diag[:, k] = sd.cpu().numpy()
    out = {"x_hat": x_hat, "innovation": innov, "S_diag": s_diag}
    if squeeze:
        out = {k: v[0] for k, v in out.items()}
    return out
