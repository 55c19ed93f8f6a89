"""Lipschitz constants ℓ_θ, ℓ_η of the learned maps (Assumption 2(i)), three ways.

1. ``spectral_product``: ∏_k ‖W_k‖₂ with the standardisation folded into the first and last layer
   (the bound of the paper's remark after Prop. 1).
2. ``averaged_bound``: a certified bound that is never larger than (1). For ReLU the Jacobian is
   W_m D_{m−1} ⋯ D_1 W_1 with diagonal D_k ∈ [0, 1]; writing D_k = (I + N_k)/2 with ‖N_k‖ ≤ 1 and
   expanding gives ‖J‖ ≤ 2^{−(m−1)} Σ_{S ⊆ {1..m−1}} ∏_{groups} ‖W_j ⋯ W_i‖, where each subset S
   cuts the product W_m ⋯ W_1 into consecutive groups (the bound of Combettes and Pesquet for
   1/2-averaged activations; proved in the theory chapter).
3. ``sampled_lower_bound``: max ‖∂F/∂u(u)‖₂ over sample points, a lower bound on the true constant.

The observer's maps are compositions of an MLP with fixed affine or trigonometric layers; the bounds
of those layers are multiplied in (:func:`map_bounds`).
"""
from __future__ import annotations

import itertools

import numpy as np
import torch
from torch.func import jacrev, vmap

from .models import GeoT, GeoTStar, PaperT, PaperTStar


def linear_weights(net: torch.nn.Sequential) -> list[np.ndarray]:
    return [m.weight.detach().double().numpy() for m in net if isinstance(m, torch.nn.Linear)]


def spectral_product(Ws: list[np.ndarray]) -> float:
    """∏ ‖W_k‖₂ (Ws in the order they are applied)."""
    return float(np.prod([np.linalg.norm(W, 2) for W in Ws]))


def averaged_bound(Ws: list[np.ndarray]) -> float:
    """2^{−(m−1)} Σ over the 2^{m−1} cuttings of W_m⋯W_1 of the product of the groups' norms."""
    m = len(Ws)
    total = 0.0
    for cuts in itertools.product([0, 1], repeat=m - 1):
        val, P = 1.0, Ws[0]
        for k in range(1, m):
            if cuts[k - 1]:
                val *= np.linalg.norm(P, 2)
                P = Ws[k]
            else:
                P = Ws[k] @ P
        total += val * np.linalg.norm(P, 2)
    return float(total / 2 ** (m - 1))


def _folded(net, in_scale=None, out_scale=None, in_matrix=None):
    """The MLP's weights with fixed linear pre/post maps folded into the first and last layer."""
    Ws = linear_weights(net)
    if in_scale is not None:
        Ws[0] = Ws[0] * np.asarray(in_scale)[None, :]
    if in_matrix is not None:
        Ws[0] = Ws[0] @ in_matrix
    if out_scale is not None:
        Ws[-1] = np.asarray(out_scale)[:, None] * Ws[-1]
    return Ws


def sampled_lower_bound(fn, points: torch.Tensor, chunk: int = 512) -> float:
    """max_u ‖J_fn(u)‖₂ over ``points`` (a lower bound on the Lipschitz constant)."""
    best = 0.0
    for i in range(0, len(points), chunk):
        J = vmap(jacrev(fn))(points[i:i + chunk])
        best = max(best, float(torch.linalg.matrix_norm(J.detach(), ord=2).max()))
    return best


def map_bounds(model, output: str = "full") -> dict:
    """Upper bounds (spectral product and averaged) of a learned map, standardisation included.

    ``output='measured'`` bounds z ↦ h(T*(z)) = ŷ instead of T*, which is what a residual sees
    (and, for the geometry observer, the only part of T* that is Lipschitz in ℝ^n: the unmeasured
    phases come out of atan2).
    """
    if isinstance(model, PaperT):
        Ws = _folded(model.net, 1 / model.x_std.numpy(), model.z_std.numpy())
        return {"spectral": spectral_product(Ws), "averaged": averaged_bound(Ws)}
    if isinstance(model, PaperTStar):
        out = model.x_std.numpy()
        Ws = _folded(model.net, 1 / model.z_std.numpy(), out)
        if output == "measured":
            Ws[-1] = Ws[-1][model.measured]
        return {"spectral": spectral_product(Ws), "averaged": averaged_bound(Ws)}
    if isinstance(model, GeoT):
        # T(x) = Σ x_i g_i + σ N(emb(x)) + μ; emb = (sin d, cos d) with d = D x: ‖∂emb/∂d‖ = 1,
        # ‖D‖ = √n_x (rows e_j − e_ref).
        lin = float(np.linalg.norm(model.G.numpy(), 2))
        Ws = _folded(model.net, None, model.p_std.numpy())
        emb = np.sqrt(model.n_x)
        return {"spectral": lin + emb * spectral_product(Ws), "averaged": lin + emb * averaged_bound(Ws)}
    if isinstance(model, GeoTStar):
        if output != "measured":
            return {"spectral": float("inf"), "averaged": float("inf")}
        # ŷ_i = ℓ_i(z) + σ_d d_i(q(z), sin/cos(ℓ_k − ℓ_ref)) + μ_d, with q = (z − L(z)G)/σ_q.
        n_y, n_z = model.n_y, model.n_z
        w = model.readout.numpy()
        Lmat = np.zeros((n_y, n_z))
        for i in range(n_y):
            Lmat[i, i::n_y] = w  # z[k n_y + i]
        G = model.G.numpy()
        Q = (np.eye(n_z) - G.T @ Lmat) / model.q_std.numpy()[:, None]
        others = [i for i in range(n_y) if i != model.ref]
        Dl = Lmat[others] - Lmat[[model.ref]]
        # feature map φ(z) = [Q z, sin(Dl z), cos(Dl z)]: ‖∂φ‖² ≤ ‖Q‖² + ‖Dl‖² (the sin/cos pair has
        # unit-norm derivative per coordinate)
        feat = float(np.sqrt(np.linalg.norm(Q, 2) ** 2 + np.linalg.norm(Dl, 2) ** 2))
        Ws = _folded(model.net, None, None)
        Ws[-1] = model.d_std.numpy()[:, None] * Ws[-1][:n_y]
        lin = float(np.linalg.norm(Lmat, 2))
        return {"spectral": lin + feat * spectral_product(Ws), "averaged": lin + feat * averaged_bound(Ws)}
    raise TypeError(f"model: no Lipschitz bound for {type(model).__name__}")


def output_fn(model, output: str = "full"):
    """The function whose Jacobian :func:`sampled_lower_bound` takes (float64 copy of the map)."""
    meas = list(model.measured)
    if output == "measured":
        return lambda u: model(u)[..., meas]
    return lambda u: model(u)


def lipschitz_table(obs, x: np.ndarray, z: np.ndarray) -> dict:
    """Three figures (spectral product, averaged bound, sampled lower bound) for T_θ, T*_η and z ↦ ŷ.

    ``x``, ``z`` are sample points (test pairs); the maps are evaluated in float64.
    """
    Td, Tsd = _double(obs.T), _double(obs.Tstar)
    X = torch.as_tensor(x, dtype=torch.float64)
    Z = torch.as_tensor(z, dtype=torch.float64)
    rows = {}
    for name, model, pts, out in (("T_theta", Td, X, "full"), ("T_eta_star", Tsd, Z, "full"),
                                  ("z_to_yhat", Tsd, Z, "measured")):
        b = map_bounds(model, out)
        rows[name] = {**b, "sampled": sampled_lower_bound(output_fn(model, out), pts)}
    return rows


def _double(model):
    import copy
    return copy.deepcopy(model).double().eval()
