"""The learned maps T_θ: x → z and T*_η: z → x of the NN-KKL observer (book eq-observer, the
paper's observer_estimate).

Two variants share one interface (``forward`` maps physical units to physical units, so Lipschitz
constants and the PDE residual are those of the maps the observer uses):

* ``paper`` — the recipe the paper describes: MLPs on standardised inputs and outputs that learn
  the unwrapped angles x ∈ ℝ^{n_x} from z, and z from x.
* ``geometry`` — for phase oscillators, where the state lives on a torus. Two facts are built in:
  (i) a measured phase x_i enters z through the linear term x_i g_i, g_i = (−A)^{-1}B e_i, and a
  common shift c of all phases moves z by c Σ_i g_i; (ii) an unmeasured phase is observable only
  modulo 2π. So T(x) = Σ_i x_i g_i + N_θ(sin, cos of x_j − x_ref), and T*(z) first removes the
  read-out levels ℓ_i(z) (ℓ_i(g_j) = δ_ij), feeds the shift-invariant remainder plus sin/cos of the
  measured phase differences to an MLP, and returns x̂_i = ℓ_i(z) + d_i for measured phases and
  x̂_j = ℓ_ref(z) + atan2(s_j, c_j) for unmeasured ones.
"""
from __future__ import annotations

import numpy as np
import torch
from torch import nn

from .design import VARIANTS  # noqa: F401  (the variants built here)


def mlp(n_in: int, n_out: int, hidden: int = 250, layers: int = 3) -> nn.Sequential:
    """``layers`` hidden layers of ``hidden`` ReLU units (the paper: 3 × 250)."""
    mods, d = [], n_in
    for _ in range(layers):
        mods += [nn.Linear(d, hidden), nn.ReLU()]
        d = hidden
    mods.append(nn.Linear(d, n_out))
    return nn.Sequential(*mods)


def mlp_tangent(net: nn.Sequential, h: torch.Tensor, dh: torch.Tensor):
    """(net(h), J_net(h)·dh) for an MLP of Linear and ReLU layers, in one pass.

    The value and the tangent are stacked along the batch, so each layer is one matrix product over
    twice the rows (the bias enters the value half only, ReLU's derivative masks the tangent). This is
    forward-mode differentiation written out for this architecture: the same numbers as
    ``torch.func.jvp`` (see the tests), at about half its cost on the CPU, and differentiable."""
    n = h.shape[0]
    s = torch.cat([h, dh], 0)
    for m in net:
        if isinstance(m, nn.Linear):
            s = s @ m.weight.T
            s = torch.cat([s[:n] + m.bias, s[n:]], 0)
        elif isinstance(m, nn.ReLU):
            on = s[:n] > 0
            s = s * torch.cat([on, on], 0)
        else:  # pragma: no cover - the maps are built from Linear and ReLU only
            raise TypeError(f"net: no tangent rule for {type(m).__name__}")
    return s[:n], s[n:]


def exact(t: torch.Tensor):
    """A context in which matrix products run in the tensors' own precision even under an enclosing
    ``torch.autocast`` (training may run the MLPs in bfloat16; the linear read-outs of the phases
    cancel large, nearly equal numbers and must not be rounded to 8 bits)."""
    return torch.autocast(t.device.type, enabled=False)


def _buf(module: nn.Module, name: str, value) -> None:
    module.register_buffer(name, torch.as_tensor(np.asarray(value), dtype=torch.float32))


class _Base(nn.Module):
    def __init__(self, n_x, n_y, n_z, measured, hidden, layers):
        super().__init__()
        self.n_x, self.n_y, self.n_z = n_x, n_y, n_z
        self.measured = list(measured)
        self.unmeasured = [j for j in range(n_x) if j not in self.measured]
        self.hidden, self.layers = hidden, layers


# ------------------------------------------------------------------------------------- paper
class _Standardised(_Base):
    """An MLP between standardised coordinates, with the statistics of x and z as buffers (the paper's
    maps); ``to_z``: the net maps x to z (T_θ), else z to x (T*_η)."""

    def __init__(self, n_x, n_y, n_z, measured, stats, hidden, layers, to_z: bool):
        super().__init__(n_x, n_y, n_z, measured, hidden, layers)
        self.net = mlp(n_x, n_z, hidden, layers) if to_z else mlp(n_z, n_x, hidden, layers)
        for k in ("x_mean", "x_std", "z_mean", "z_std"):
            _buf(self, k, stats[k])


class PaperT(_Standardised):
    """T_θ(x) = σ_z · MLP((x − μ_x)/σ_x) + μ_z."""

    def __init__(self, n_x, n_y, n_z, measured, stats, hidden=250, layers=3):
        super().__init__(n_x, n_y, n_z, measured, stats, hidden, layers, to_z=True)

    def forward(self, x):
        return self.net((x - self.x_mean) / self.x_std) * self.z_std + self.z_mean

    def value_and_tangent(self, x, v):
        """(T(x), (∂T/∂x)(x) v), the two terms of the KKL PDE residual."""
        y, dy = mlp_tangent(self.net, (x - self.x_mean) / self.x_std, v / self.x_std)
        return y * self.z_std + self.z_mean, dy * self.z_std

    def loss(self, x, z):
        return (((self(x) - z) / self.z_std) ** 2).mean()


class PaperTStar(_Standardised):
    """T*_η(z) = σ_x · MLP((z − μ_z)/σ_z) + μ_x (unwrapped angles)."""

    def __init__(self, n_x, n_y, n_z, measured, stats, hidden=250, layers=3):
        super().__init__(n_x, n_y, n_z, measured, stats, hidden, layers, to_z=False)

    def forward(self, z):
        # inputs may be float64 (inference): standardise in that precision, run the net in its own
        return self.net(((z - self.z_mean) / self.z_std).to(self.z_std.dtype)) * self.x_std + self.x_mean

    def loss(self, x, z):
        return (((self(z) - x) / self.x_std) ** 2).mean()


# ---------------------------------------------------------------------------------- geometry
class _GeoCommon(_Base):
    """Holds g_i (as a matrix G, n_y × n_z) and the read-out weights of ℓ_i(z)."""

    def __init__(self, n_x, n_y, n_z, measured, G, readout, hidden, layers):
        super().__init__(n_x, n_y, n_z, measured, hidden, layers)
        _buf(self, "G", G)              # rows g_i
        _buf(self, "readout", readout)  # (m,)
        self.m = n_z // n_y
        self.ref = 0                    # index within measured used as phase reference

    def levels(self, z):
        """ℓ_i(z) = Σ_k w_k z[k n_y + i], shape (..., n_y)."""
        zr = z.reshape(*z.shape[:-1], self.m, self.n_y)
        return (zr * self.readout[:, None]).sum(-2)

    def shift_free(self, z):
        """z − Σ_i ℓ_i(z) g_i: invariant to 2π shifts of measured phases and to common shifts."""
        with exact(z):
            return z - self.levels(z) @ self.G.to(z.dtype)

    def embed_x(self, x):
        """sin, cos of x_j − x_ref for j ≠ ref: a function on the torus modulo common shifts."""
        r = self.measured[self.ref]
        idx = [j for j in range(self.n_x) if j != r]
        d = x[..., idx] - x[..., r:r + 1]
        return torch.cat([torch.sin(d), torch.cos(d)], -1)


class GeoT(_GeoCommon):
    """T_θ(x) = Σ_i x_i g_i + σ·N_θ(embed(x)) + μ."""

    def __init__(self, n_x, n_y, n_z, measured, stats, G, readout, hidden=250, layers=3):
        super().__init__(n_x, n_y, n_z, measured, G, readout, hidden, layers)
        self.net = mlp(2 * (n_x - 1), n_z, hidden, layers)
        _buf(self, "p_mean", stats["p_mean"])
        _buf(self, "p_std", stats["p_std"])

    def linear_part(self, x):
        with exact(x):
            return x[..., self.measured] @ self.G.to(x.dtype)

    def forward(self, x):
        return self.linear_part(x) + self.net(self.embed_x(x)) * self.p_std + self.p_mean

    def value_and_tangent(self, x, v):
        """(T(x), (∂T/∂x)(x) v): the embedding's tangent is [cos d, −sin d]·dd for the phase differences d."""
        r = self.measured[self.ref]
        idx = [j for j in range(self.n_x) if j != r]
        d = x[..., idx] - x[..., r:r + 1]
        dd = v[..., idx] - v[..., r:r + 1]
        sd, cd = torch.sin(d), torch.cos(d)
        y, dy = mlp_tangent(self.net, torch.cat([sd, cd], -1), torch.cat([cd * dd, -sd * dd], -1))
        return (self.linear_part(x) + y * self.p_std + self.p_mean,
                self.linear_part(v) + dy * self.p_std)

    def loss(self, x, z):
        target = (z - self.linear_part(x) - self.p_mean) / self.p_std
        return ((self.net(self.embed_x(x)) - target) ** 2).mean()


class GeoTStar(_GeoCommon):
    """T*_η(z): measured x̂_i = ℓ_i(z) + d_i, unmeasured x̂_j = ℓ_ref(z) + atan2(s_j, c_j)."""

    def __init__(self, n_x, n_y, n_z, measured, stats, G, readout, hidden=250, layers=3):
        super().__init__(n_x, n_y, n_z, measured, G, readout, hidden, layers)
        n_un = n_x - n_y
        self.net = mlp(n_z + 2 * (n_y - 1), n_y + 2 * n_un, hidden, layers)
        for k in ("q_mean", "q_std", "d_mean", "d_std"):
            _buf(self, k, stats[k])

    def features(self, z):
        lev = self.levels(z)
        q = (self.shift_free(z) - self.q_mean) / self.q_std
        others = [i for i in range(self.n_y) if i != self.ref]
        dl = lev[..., others] - lev[..., self.ref:self.ref + 1]
        return torch.cat([q, torch.sin(dl), torch.cos(dl)], -1), lev

    def raw(self, z):
        # z may be float64 (inference): ℓ(z) and z − Σℓ_i g_i cancel large numbers, so they are formed in
        # the input's precision; the network runs in its own (float32)
        feats, lev = self.features(z)
        out = self.net(feats.to(self.q_std.dtype))
        d = out[..., :self.n_y]
        sc = out[..., self.n_y:].reshape(*out.shape[:-1], self.n_x - self.n_y, 2)
        return d, sc, lev

    def forward(self, z):
        d, sc, lev = self.raw(z)
        meas = lev + d * self.d_std + self.d_mean
        unmeas = lev[..., self.ref:self.ref + 1] + torch.atan2(sc[..., 0], sc[..., 1])
        order = self.measured + self.unmeasured  # out-of-place, so vmap/jacrev can trace it
        inv = [order.index(j) for j in range(self.n_x)]
        return torch.cat([meas, unmeas], -1)[..., inv]

    def loss(self, x, z):
        d, sc, lev = self.raw(z)
        d_t = (x[..., self.measured] - lev - self.d_mean) / self.d_std
        rel = x[..., self.unmeasured] - lev[..., self.ref:self.ref + 1]
        sc_t = torch.stack([torch.sin(rel), torch.cos(rel)], -1)
        return ((d - d_t) ** 2).mean() + ((sc - sc_t) ** 2).mean()


def fit_stats(variant: str, x: np.ndarray, z: np.ndarray, design, measured) -> dict:
    """Standardisation statistics from training pairs (x, z), for the chosen variant."""
    eps = 1e-8
    if variant == "paper":
        return {"x_mean": x.mean(0), "x_std": x.std(0) + eps, "z_mean": z.mean(0), "z_std": z.std(0) + eps}
    G = design.shift_vectors()
    w = design.readout_weights()
    zr = z.reshape(len(z), design.m, design.n_y)
    lev = (zr * w[:, None]).sum(1)
    p = z - x[:, measured] @ G
    q = z - lev @ G
    d = x[:, measured] - lev
    return {"p_mean": p.mean(0), "p_std": p.std(0) + eps, "q_mean": q.mean(0), "q_std": q.std(0) + eps,
            "d_mean": d.mean(0), "d_std": d.std(0) + eps}


def build_maps(variant: str, n_x, n_y, n_z, measured, stats, design, hidden=250, layers=3):
    """(T_θ, T*_η) for a variant; ``stats`` from :func:`fit_stats`."""
    if variant == "paper":
        return (PaperT(n_x, n_y, n_z, measured, stats, hidden, layers),
                PaperTStar(n_x, n_y, n_z, measured, stats, hidden, layers))
    if variant == "geometry":
        G, w = design.shift_vectors(), design.readout_weights()
        return (GeoT(n_x, n_y, n_z, measured, stats, G, w, hidden, layers),
                GeoTStar(n_x, n_y, n_z, measured, stats, G, w, hidden, layers))
    raise ValueError(f"variant: unknown observer variant {variant!r}; choose one of {VARIANTS}")


def numpy_tstar(Ts: nn.Module):
    """T*_η as a numpy function of z (..., n_z), the same arithmetic as ``Ts.forward`` on float64 input
    (standardisation and read-outs in float64, the network in float32).

    The online observer calls T* on one sample at a time, where torch's per-operation overhead (tens of
    µs per call, a dozen calls) dominates; plain numpy on the extracted weights avoids it.
    """
    lin = [m for m in Ts.net if isinstance(m, nn.Linear)]
    W = [(m.weight.detach().cpu().numpy().T.copy(), m.bias.detach().cpu().numpy().copy()) for m in lin]
    buf = {k: v.detach().cpu().numpy() for k, v in Ts.named_buffers()}

    def net(h):
        for i, (w, b) in enumerate(W):
            h = h @ w + b
            if i < len(W) - 1:
                np.maximum(h, 0.0, out=h)
        return h

    if isinstance(Ts, PaperTStar):
        zm, zs, xm, xs = (np.asarray(buf[k], np.float64) for k in ("z_mean", "z_std", "x_mean", "x_std"))
        return lambda z: net(((np.asarray(z, np.float64) - zm) / zs).astype(np.float32)) * xs + xm
    if not isinstance(Ts, GeoTStar):
        raise TypeError(f"Ts: no numpy form for {type(Ts).__name__}")
    m, n_y, n_x, ref = Ts.m, Ts.n_y, Ts.n_x, Ts.ref
    others = np.array([i for i in range(n_y) if i != ref])
    meas, unmeas = np.array(Ts.measured), np.array(Ts.unmeasured)
    n_un = n_x - n_y

    G, w, qm, qs, dm, ds = (np.asarray(buf[k], np.float64) for k in ("G", "readout", "q_mean", "q_std",
                                                                       "d_mean", "d_std"))

    def f(z):
        z = np.asarray(z, np.float64)
        lev = w @ z.reshape(z.shape[:-1] + (m, n_y))                 # ℓ_i(z), (..., n_y)
        q = (z - lev @ G - qm) / qs
        ref_lev = lev[..., ref:ref + 1]
        dl = (lev[..., 1:] if ref == 0 else lev[..., others]) - ref_lev
        out = net(np.concatenate([q, np.sin(dl), np.cos(dl)], -1).astype(np.float32)).astype(np.float64)
        sc = out[..., n_y:].reshape(out.shape[:-1] + (n_un, 2))
        x = np.empty(z.shape[:-1] + (n_x,))
        x[..., meas] = lev + out[..., :n_y] * ds + dm
        x[..., unmeas] = ref_lev + np.arctan2(sc[..., 0], sc[..., 1])
        return x
    return f
