"""Observer design (A, B) of Sec. IV-B and the linear z-filter of book eq-observer (the paper's observer_state).

A = Λ ⊗ I_{n_y}, B = Γ ⊗ I_{n_y}, with Λ diagonal (entries linearly spaced in ``lambda_range``)
and Γ a column of ones, so that n_z = n_y·m with m = 2n_x + 1 filters per output. The state is
ordered ``z[k*n_y + i]`` = filter k of output i.

Because A is diagonal, the filter ż = Az + By is discretised exactly for a measurement that is
linear between samples (first-order hold), ``z_{k+1} = a z_k + b0 y_k + b1 y_{k+1}``.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

#: The observer variants (the maps T_θ, T*_η of :mod:`kkl_fdi.models`).
VARIANTS = ("paper", "geometry")


def slow_design(n_x: int, n_y: int, n_z: int, lambda_range, epochs) -> ObserverDesign:
    """The design of the slower z-filter of notebook 11 (``slow_lambda_range``, n_z kept), with its
    ``slow_epochs`` checked: a clear error naming the parameter, before any training."""
    try:
        lo, hi = (float(v) for v in lambda_range)
    except (TypeError, ValueError):
        raise ValueError(f"slow_lambda_range: expected two negative numbers, got {lambda_range!r}") from None
    if not (lo < 0 and hi < 0):
        raise ValueError(f"slow_lambda_range: Λ must be Hurwitz (both entries < 0), got {lambda_range!r}")
    if isinstance(epochs, bool) or not isinstance(epochs, int) or epochs < 1:
        raise ValueError(f"slow_epochs: expected a whole number ≥ 1, got {epochs!r}")
    return ObserverDesign(n_x, n_y, (lo, hi), n_z=n_z, allow_small_nz=True)


def variants_for(system) -> list:
    """The observer variants that apply to ``system``: both for a phase network, only ``paper``
    otherwise (the geometry-aware maps need the shift symmetry of a phase network)."""
    return [v for v in VARIANTS if v != "geometry" or system.phase_symmetric]


@dataclass(frozen=True)
class ObserverDesign:
    """The pair (A, B) and the quantities the bounds need (κ(V), c of book eq-min-evalue, the paper's
    min_evalue, ‖B‖)."""

    n_x: int
    n_y: int
    lambda_range: tuple = (-15.0, -21.0)
    n_z: int | None = None
    allow_small_nz: bool = False

    def __post_init__(self):
        lo, hi = (float(v) for v in self.lambda_range)
        if not (lo < 0 and hi < 0):
            raise ValueError(f"lambda_range: Λ must be Hurwitz (all entries < 0), got {self.lambda_range}")
        object.__setattr__(self, "lambda_range", (lo, hi))
        rule = self.n_y * (2 * self.n_x + 1)
        nz = rule if self.n_z is None else int(self.n_z)
        if nz % self.n_y:
            raise ValueError(f"n_z: must be a multiple of n_y={self.n_y}, got {nz}")
        if nz < rule and not self.allow_small_nz:
            raise ValueError(f"n_z: {nz} is below the dimension rule n_y(2n_x+1) = {rule}; "
                             "pass allow_small_nz=True to override")
        if nz < self.n_y:
            raise ValueError(f"n_z: must be at least n_y={self.n_y}")
        object.__setattr__(self, "n_z", nz)

    # ----------------------------------------------------------------- matrices
    @property
    def m(self) -> int:
        """Number of filters per output (2n_x + 1 by the rule)."""
        return self.n_z // self.n_y

    @property
    def lambdas(self) -> np.ndarray:
        """Diagonal of Λ."""
        return np.linspace(self.lambda_range[0], self.lambda_range[1], self.m)

    @property
    def A(self) -> np.ndarray:
        return np.kron(np.diag(self.lambdas), np.eye(self.n_y))

    @property
    def B(self) -> np.ndarray:
        return np.kron(np.ones((self.m, 1)), np.eye(self.n_y))

    @property
    def eig_diag(self) -> np.ndarray:
        """Diagonal of A (A is diagonal), length n_z."""
        return np.repeat(self.lambdas, self.n_y)

    def shift_vectors(self) -> np.ndarray:
        """g_i = (−A)^{-1} B e_i for each output i, shape (n_y, n_z).

        A constant output y ≡ c e_i drives z to c g_i; so shifting all phases by c moves
        z by c Σ_i g_i = c (−A)^{-1} B 1.
        """
        return np.linalg.solve(-self.A, self.B).T

    def readout_weights(self) -> np.ndarray:
        """Weights w with ℓ_i(z) = Σ_k w_k z[k n_y + i] and ℓ_i(g_j) = δ_ij (a linear read-out of y_i)."""
        return np.abs(self.lambdas) / self.m

    # ----------------------------------------------------------------- checks
    def checks(self) -> dict:
        """Hurwitz, controllability (PBH test), κ(V), c and ‖B‖, all computed."""
        A, B = self.A, self.B
        ev, V = np.linalg.eig(A)
        pbh = min(np.linalg.matrix_rank(np.hstack([lam * np.eye(self.n_z) - A, B]))
                  for lam in np.unique(np.round(ev.real, 12)))
        return {
            "hurwitz": bool(np.all(ev.real < 0)),
            "max_real_eig": float(ev.real.max()),
            "controllable": bool(pbh == self.n_z),
            "pbh_min_rank": int(pbh),
            "kappa_V": float(np.linalg.cond(V)),
            "c": float(np.min(np.abs(ev.real))),
            "norm_B": float(np.linalg.norm(B, 2)),
            "n_z": int(self.n_z),
        }

    def burn_in_time(self, tol: float = 1e-6) -> float:
        """Time after which ‖exp(At) z̃0‖ ≤ tol ‖z̃0‖ (the exponential-bounds lemma, ``lem-exp`` of the
        theory page, the paper's appendix lemma ``exp_ineq``): t = ln(κ(V)/tol)/c."""
        ch = self.checks()
        return float(np.log(ch["kappa_V"] / tol) / ch["c"])

    def config(self) -> dict:
        return {"n_x": self.n_x, "n_y": self.n_y, "lambda_range": list(self.lambda_range),
                "n_z": self.n_z}

    # ----------------------------------------------------------------- the filter
    def foh_coefficients(self, dt: float):
        """Exact first-order-hold coefficients (a, b0, b1) per filter, each of length m."""
        if not dt > 0:
            raise ValueError(f"dt: must be > 0, got {dt}")
        lam = self.lambdas
        a = np.exp(lam * dt)
        i0 = (a - 1.0) / lam
        i1 = i0 - a / lam + (a - 1.0) / (lam ** 2 * dt)
        return a, i0 - i1, i1

    def steady_state(self, y0: np.ndarray) -> np.ndarray:
        """z0 = (−A)^{-1} B y0: the filter state for a constant output (used to start the filter)."""
        y0 = np.asarray(y0, dtype=np.float64)
        g = 1.0 / np.abs(self.lambdas)  # (m,)
        return (g[:, None] * y0[..., None, :]).reshape(*y0.shape[:-1], self.n_z)

    def filter(self, y: np.ndarray, dt: float, z0: np.ndarray | str = "steady") -> np.ndarray:
        """Run ż = Az + By over a whole record ``y`` of shape (..., T, n_y); returns (..., T, n_z).

        ``z0`` is ``'steady'`` (z0 = (−A)^{-1}B y0), ``'zero'`` or an array (..., n_z).
        """
        y = np.asarray(y, dtype=np.float64)
        if y.ndim < 2 or y.shape[-1] != self.n_y:
            raise ValueError(f"y: expected shape (..., T, {self.n_y}), got {y.shape}")
        if y.shape[-2] < 2:
            raise ValueError(f"y: need at least 2 samples, got {y.shape[-2]}")
        from scipy.signal import lfilter
        z0 = self._initial(y[..., 0, :], z0)
        a, b0, b1 = self.foh_coefficients(dt)
        T = y.shape[-2]
        z = np.empty(y.shape[:-1] + (self.n_z,))
        zr = z.reshape(y.shape[:-2] + (T, self.m, self.n_y))
        z0r = z0.reshape(y.shape[:-2] + (self.m, self.n_y))
        for k in range(self.m):
            # z_{j} = a z_{j-1} + b1 y_j + b0 y_{j-1}, for j ≥ 1, started at z0 for j = 0
            zi = np.expand_dims(a[k] * z0r[..., k, :] + b0[k] * y[..., 0, :], -2)
            out, _ = lfilter([b1[k], b0[k]], [1.0, -a[k]], y[..., 1:, :], axis=-2, zi=zi)
            zr[..., 0, k, :] = z0r[..., k, :]
            zr[..., 1:, k, :] = out
        return z

    def _initial(self, y0, z0):
        if isinstance(z0, str):
            if z0 == "steady":
                return self.steady_state(y0)
            if z0 == "zero":
                return np.zeros(y0.shape[:-1] + (self.n_z,))
            raise ValueError(f"z0: unknown initialisation {z0!r}; use 'steady', 'zero' or an array")
        z0 = np.broadcast_to(np.asarray(z0, dtype=np.float64), y0.shape[:-1] + (self.n_z,))
        return np.array(z0)

    def step(self, z: np.ndarray, y_prev: np.ndarray, y_new: np.ndarray, coeffs) -> np.ndarray:
        """One exact FOH step of the filter (the online form of :meth:`filter`)."""
        a, b0, b1 = coeffs
        zr = z.reshape(z.shape[:-1] + (self.m, self.n_y))
        out = a[:, None] * zr + b0[:, None] * y_prev[..., None, :] + b1[:, None] * y_new[..., None, :]
        return out.reshape(z.shape)

