"""Local observability along a trajectory: the empirical observability Gramian of a sliding window (issue 28).

An estimator's large errors are the learned map's fault or the system's. This module measures the second:
how well the readings of a short window determine the state at the window's start, along the true
trajectory, with the true model.

For the discrete model of the records, x_{k+1} = F_k(x_k) (one RK4 step of book eq-system over δ_k, no
process noise) and y_k = C x_k + v_k, v_k ~ N(0, σ_v² I), the sensitivity of the reading y_m to the state at
the window's start k is C S_{k,m}, with S_{k,k} = I and S_{k,m+1} = D_m S_{k,m}, D_m = ∂F_m/∂x (x_m). The
window's observability Gramian over M samples is

    W_k = Σ_{m=k}^{k+M−1} S_{k,m}ᵀ Cᵀ C S_{k,m},

and σ_v⁻² W_k is the Fisher information of the window's readings about x_k. So

    b_k,j = σ_v √[W_k⁻¹]_jj

is the Cramér–Rao bound on the standard deviation of any unbiased estimate of coordinate j of x_k made from
those M readings alone, with the model exact and no process noise (:func:`local_bound`). A filter estimates
the state at the window's *end* from the readings before it; the same readings bound that estimate by
σ_v √[S W_k⁻¹ Sᵀ]_jj, S = S_{k,k+M−1} (``at="end"``), which is the bound to set beside a filter's error at
the end of the window. Either is a *local* bound,
in the state's units (rad for a phase), that grows where the coupling that carries an unmeasured coordinate
into the readings is weak. It is not a bound on a filter that also remembers the readings before the window
(over a long record such a filter can do better), and process noise makes the true bound larger. The page
"How good can an estimate be" sets it beside each estimator's error.

For a linear system ẋ = A x, F_k = e^{A δ} and S_{k,m} = e^{A (t_m − t_k)}, so W_k is the sampled Gramian
Σ_m e^{Aᵀ(t_m − t_k)} Cᵀ C e^{A(t_m − t_k)}, which tests/test_observability.py checks in closed form.

The Jacobians D_m are central differences of the RK4 step (float64, step :data:`EPS` scaled by the state),
exact to rounding for a linear f and accurate to about 10⁻⁹ for the book's smooth vector fields.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

#: Relative step of the central differences of the RK4 step.
EPS = 1e-6


@dataclass
class Observability:
    """The sliding-window Gramians along B trajectories.

    ``t_start`` (K,): the window starts (s); ``gramian`` (B, K, n_x, n_x): W_k; ``window`` (s) and
    ``samples`` (M): the window's length; ``transition`` (B, K, n_x, n_x): S_{k,k+M−1}, the sensitivity of
    the state at the window's last sample (``t_end`` (K,), ``end_index``) to its first; ``eig_min`` (B, K):
    the smallest eigenvalue of W_k; ``cond`` (B, K): its condition number."""

    t_start: np.ndarray
    start_index: np.ndarray
    gramian: np.ndarray
    window: float
    samples: int
    eig_min: np.ndarray
    cond: np.ndarray
    transition: np.ndarray = None
    t_end: np.ndarray = None
    end_index: np.ndarray = None


def step_jacobians(system, t, x, device=None) -> np.ndarray:
    """D_m = ∂F_m/∂x (x_m) (B, T − 1, n_x, n_x): the Jacobian of the RK4 step from t_m to t_{m+1} at the
    states ``x`` (B, T, n_x) of a trajectory, by central differences."""
    import torch

    from .simulate import rk4_step
    from .utils import checked_records, default_device
    t, x = checked_records("x", x, t, system.n_x, "states", "the trajectory holds non-finite states")
    dev = default_device(device)
    B, T, n = x.shape
    dts = torch.as_tensor(np.diff(t), dtype=torch.float64, device=dev)          # (T − 1,)
    xs = torch.as_tensor(x[:, :-1], dtype=torch.float64, device=dev)            # (B, T − 1, n)
    h = EPS * torch.clamp(xs.abs(), min=1.0)                                      # (B, T − 1, n)
    eye = torch.eye(n, dtype=torch.float64, device=dev)
    # every perturbed state in one batch: (2, n, B, T − 1, n)
    pert = xs[None, None] + torch.stack([eye, -eye])[:, :, None, None, :] * h.permute(2, 0, 1)[None, :, :, :, None]
    out = rk4_step(system.f_torch, pert, dts[:, None])                          # dts broadcast over (T − 1, n)
    D = (out[0] - out[1]) / (2 * h.permute(2, 0, 1)[..., None])                  # (n, B, T − 1, n): column j
    return D.permute(1, 2, 3, 0).cpu().numpy()                                    # (B, T − 1, n, n): [.., i, j]


def window_gramian(system, t, x, window: float = 1.0, every: int = 1, device=None) -> Observability:
    """The Gramian W_k (module docstring) over windows of ``window`` s (M = round(window / median δ) + 1
    samples, the reading at the start included), starting at every ``every``-th sample whose window lies
    inside the record, along the trajectories ``x`` (B, T, n_x) sampled on ``t``."""
    import torch

    from .utils import default_device
    t = np.asarray(t, dtype=np.float64)
    try:
        window = float(window)
    except (TypeError, ValueError):
        raise ValueError(f"window: must be a duration in s, got {window!r}") from None
    if not (np.isfinite(window) and window > 0):
        raise ValueError(f"window: must be a positive duration in s, got {window!r}")
    if not (isinstance(every, (int, np.integer)) and every >= 1):
        raise ValueError(f"every: must be an integer >= 1, got {every!r}")
    D = step_jacobians(system, t, x, device)                                      # (B, T − 1, n, n)
    B, T, n = np.asarray(x).shape
    M = int(round(window / float(np.median(np.diff(t))))) + 1
    if M > T:
        raise ValueError(f"window: {window} s is longer than the record ({t[-1] - t[0]:.3g} s)")
    starts = np.arange(0, T - M + 1, int(every))
    dev = default_device(device)
    Dt = torch.as_tensor(D, device=dev)
    C = torch.as_tensor(system.output_matrix(), dtype=torch.float64, device=dev)
    CtC = C.T @ C
    S = torch.eye(n, dtype=torch.float64, device=dev).repeat(B, starts.size, 1, 1)
    W = torch.zeros_like(S)
    idx = torch.as_tensor(starts, device=dev)
    for m in range(M):
        W = W + S.transpose(-1, -2) @ CtC @ S
        if m < M - 1:
            S = Dt[:, idx + m] @ S
    W = 0.5 * (W + W.transpose(-1, -2))
    ev = torch.linalg.eigvalsh(W)
    Wn = W.cpu().numpy()
    e = ev.cpu().numpy()
    with np.errstate(divide="ignore"):
        cond = np.where(e[..., 0] > 0, e[..., -1] / np.maximum(e[..., 0], 1e-300), np.inf)
    return Observability(t_start=t[starts], start_index=starts, gramian=Wn, window=window, samples=M,
                         eig_min=e[..., 0], cond=cond, transition=S.cpu().numpy(), t_end=t[starts + M - 1],
                         end_index=starts + M - 1)


def local_bound(obs: Observability, sigma_v: float, coords=None, at: str = "start") -> np.ndarray:
    """b_k,j = σ_v √[W_k⁻¹]_jj (B, K, len(coords)): the window's Cramér–Rao bound on coordinate j of the
    state at each window start (``at="start"``), or σ_v √[S W_k⁻¹ Sᵀ]_jj on the state at its end
    (``at="end"``, times ``obs.t_end``; module docstring), for the coordinates ``coords`` (default: all). A
    singular Gramian (an unobservable direction) gives ∞."""
    if at not in ("start", "end"):
        raise ValueError(f"at: 'start' or 'end', got {at!r}")
    sigma_v = float(sigma_v)
    if not (np.isfinite(sigma_v) and sigma_v > 0):
        raise ValueError(f"sigma_v: must be a positive noise level, got {sigma_v!r}")
    W = obs.gramian
    n = W.shape[-1]
    coords = list(range(n)) if coords is None else list(coords)
    if any(not 0 <= c < n for c in coords):
        raise ValueError(f"coords: indices must lie in [0, {n}), got {coords}")
    ev, V = np.linalg.eigh(W)
    if at == "end":                      # S W⁻¹ Sᵀ = (S V) diag(1/e) (S V)ᵀ
        V = obs.transition @ V
    tol = ev[..., -1:] * n * np.finfo(float).eps
    inv_ev = np.where(ev > tol, 1.0 / np.where(ev > tol, ev, 1.0), np.inf)
    # diag(W⁻¹)_j = Σ_i V_ji² / e_i; an unobservable direction that touches j makes it ∞
    with np.errstate(invalid="ignore"):
        d = np.einsum("...ji,...i->...j", V ** 2, np.where(np.isinf(inv_ev), 0.0, inv_ev))
        touched = np.einsum("...ji,...i->...j", V ** 2, np.isinf(inv_ev).astype(float)) > 1e-12
    d = np.where(touched, np.inf, d)
    return sigma_v * np.sqrt(d[..., coords])


def pcrb(system, t, x, sigma_w: float, sigma_v: float, P0=None, device=None) -> np.ndarray:
    """The posterior Cramér–Rao bound along the trajectories ``x`` (B, T, n_x): the diagonal (B, T, n_x) of
    P_k, a lower bound on the error covariance of any estimator of x_k from y_0..y_k.

    For the records' model, x_{k+1} = F_k(x_k) + δ_k w_k (w_k ~ N(0, σ_w² I), which is how the process noise
    enters one RK4 step to first order, as the UKF assumes) and y_k = C x_k + v_k, the recursion of
    Tichavský, Muravchik and Nehorai (1998) for additive Gaussian noise is, with the matrix inversion lemma,
    a Riccati recursion in covariance form:

        P⁻_{k+1} = D_k P_k D_kᵀ + Q_k,   P_{k+1} = (P⁻_{k+1}⁻¹ + Cᵀ C / σ_v²)⁻¹,   Q_k = (σ_w δ_k)² I,

    with D_k the Jacobian of F_k. The recursion takes the expectation over the trajectories; here D_k is
    evaluated along each given trajectory (the bound *conditional on* that trajectory, as is usual when the
    expectation cannot be computed), so it is a local bound: it knows nothing of the wrong branches a
    filter started far away may take. ``P0`` (n_x, n_x) or (B, n_x, n_x): the prior covariance before the
    first reading (None: 0, a start from the truth, where only the process noise and the readings count)."""
    import torch
    sigma_w, sigma_v = float(sigma_w), float(sigma_v)
    if not (np.isfinite(sigma_w) and sigma_w >= 0):
        raise ValueError(f"sigma_w: must be a noise level >= 0, got {sigma_w!r}")
    if not (np.isfinite(sigma_v) and sigma_v > 0):
        raise ValueError(f"sigma_v: must be a positive noise level, got {sigma_v!r}")
    D = torch.as_tensor(step_jacobians(system, t, x, device))                     # (B, T − 1, n, n)
    B, T, n = np.asarray(x).shape
    dts = np.diff(np.asarray(t, dtype=np.float64))
    C = torch.as_tensor(system.output_matrix(), dtype=torch.float64)
    eye = torch.eye(n, dtype=torch.float64)
    if P0 is None:
        P = torch.zeros(B, n, n, dtype=torch.float64)
    else:
        P0 = np.asarray(P0, dtype=np.float64)
        if P0.shape not in ((n, n), (B, n, n)) or not np.isfinite(P0).all():
            raise ValueError(f"P0: expected a finite covariance of shape {(n, n)} or {(B, n, n)}, got {P0.shape}")
        if np.any(np.linalg.eigvalsh(0.5 * (P0 + np.swapaxes(P0, -1, -2))) < 0):
            raise ValueError("P0: must be positive semi-definite")
        P = torch.as_tensor(np.broadcast_to(P0, (B, n, n)).copy())
    out = np.empty((B, T, n))

    def update(Pm):
        # (P⁻⁻¹ + I_y)⁻¹ = P⁻ − P⁻ Cᵀ (C P⁻ Cᵀ + σ_v² I)⁻¹ C P⁻: no inverse of a singular P⁻ (a start from the truth)
        S = C @ Pm @ C.T + sigma_v ** 2 * torch.eye(C.shape[0], dtype=torch.float64)
        K = torch.linalg.solve(S, C @ Pm).transpose(-1, -2)                        # P⁻ Cᵀ S⁻¹
        Pn = Pm - K @ C @ Pm
        return 0.5 * (Pn + Pn.transpose(-1, -2))

    P = update(P)
    out[:, 0] = torch.diagonal(P, dim1=-2, dim2=-1).numpy()
    for k in range(T - 1):
        P = update(D[:, k] @ P @ D[:, k].transpose(-1, -2) + (sigma_w * dts[k]) ** 2 * eye)
        out[:, k + 1] = torch.diagonal(P, dim1=-2, dim2=-1).numpy()
    return out
