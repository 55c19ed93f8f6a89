"""The hybrid bank's EKF, compiled: one record's filters stepped in numba (:func:`kkl_fdi.hybrid.hybrid_bank`
with ``filter="ekf"``, ``engine="numba"``).

The same algorithm as the torch loop of :func:`kkl_fdi.hybrid.hybrid_bank` with the EKF prediction (every rule of
that module's docstring: anchor, circle, lock test, settling gate, restarts, invalid readings), written per record
and per sample so that a bank costs its arithmetic and not torch's dispatch of some hundred small operations per
sample. The two agree to rounding (tests/test_hybrid_numba.py). The model is one of the book's own, whose
Jacobian is written out here (:func:`model_spec`): the RK4 step's Jacobian F is propagated exactly through the
four stages, D₁ = J(x), D₂ = J(x₂)(I + δ/2 D₁), D₃ = J(x₃)(I + δ/2 D₂), D₄ = J(x₄)(I + δ D₃),
F = I + δ/6 (D₁ + 2D₂ + 2D₃ + D₄), which is what forward-mode differentiation of the torch step computes.
A system of another kind has no compiled model and keeps the torch engine.

Compiled on first use and cached on disk (numba's ``cache=True``, beside this file or in ``NUMBA_CACHE_DIR``).
"""
from __future__ import annotations

import math

import numpy as np

try:                                   # numba is a dependency; without it the torch engine still works
    from numba import njit
except ImportError:                    # pragma: no cover - exercised only where numba is missing
    njit = None

#: The lock test's cap on one sample's NIS, in units of its valid readings: :data:`kkl_fdi.hybrid.NIS_CLIP`
#: (the same number; not imported, since hybrid imports this module; tests/test_hybrid_numba.py checks).
NIS_CLIP = 2.0
#: Compiled models: (code, name).
KURAMOTO_AUTHORS, KURAMOTO_PRINTED, ROSSLER = 0, 1, 2


def model_spec(system):
    """(code, ω (n_x,), A (n_x, n_x), κ, p (3,)) of the compiled model of ``system``, or None when the system
    is not one the kernel knows (a Kuramoto network of either form, the Rössler system)."""
    from .systems import Kuramoto, Rossler
    n = system.n_x
    if type(system) is Kuramoto:
        code = KURAMOTO_AUTHORS if system.form == "authors" else KURAMOTO_PRINTED
        return (code, np.ascontiguousarray(system.omega, dtype=np.float64),
                np.ascontiguousarray(system.A, dtype=np.float64), float(system.K) / n, np.zeros(3))
    if type(system) is Rossler:
        return (ROSSLER, np.zeros(n), np.zeros((n, n)), 0.0, np.array([system.a, system.b, system.c]))
    return None


def available(system) -> bool:
    """Whether the compiled engine can run on ``system`` (numba importable and a known model)."""
    return njit is not None and model_spec(system) is not None


if njit is not None:
    @njit(cache=True)
    def _fj(code, x, om, A, kap, pr, fo, J, sn, cs):
        """f(x) into ``fo`` and its Jacobian into ``J`` (book eq-system's vector field; the state is the first
        n_x = len(ω) entries of x)."""
        n = om.shape[0]
        if code == ROSSLER:
            a, b, c = pr[0], pr[1], pr[2]
            fo[0] = -x[1] - x[2]
            fo[1] = x[0] + a * x[1]
            fo[2] = b + x[2] * (x[0] - c)
            for i in range(3):
                for m in range(3):
                    J[i, m] = 0.0
            J[0, 1] = -1.0
            J[0, 2] = -1.0
            J[1, 0] = 1.0
            J[1, 1] = a
            J[2, 0] = x[2]
            J[2, 2] = x[0] - c
            return
        for i in range(n):
            sn[i] = math.sin(x[i])
            cs[i] = math.cos(x[i])
        if code == KURAMOTO_AUTHORS:       # ω_i + κ (c_i Σ_j s_j A_ji − s_i Σ_j c_j A_ji)
            for i in range(n):
                S = 0.0
                C = 0.0
                for j in range(n):
                    S += sn[j] * A[j, i]
                    C += cs[j] * A[j, i]
                fo[i] = om[i] + kap * (cs[i] * S - sn[i] * C)
                for m in range(n):
                    J[i, m] = kap * A[m, i] * (cs[i] * cs[m] + sn[i] * sn[m])
                J[i, i] -= kap * (sn[i] * S + cs[i] * C)
        else:                              # ω_i + s_i Σ_j c_j A_ij − c_i Σ_j s_j A_ij
            for i in range(n):
                S = 0.0
                C = 0.0
                for j in range(n):
                    S += sn[j] * A[i, j]
                    C += cs[j] * A[i, j]
                fo[i] = om[i] + sn[i] * C - cs[i] * S
                for m in range(n):
                    J[i, m] = -A[i, m] * (sn[i] * sn[m] + cs[i] * cs[m])
                J[i, i] += cs[i] * C + sn[i] * S

    @njit(cache=True)
    def _stage(code, x0, dt_stage, kprev, om, A, kap, pr, xs, fo, J, Dprev, D, sn, cs, first):
        """One RK4 stage: xs = x0 + dt_stage·kprev, fo = f(xs), D = J(xs)(I + dt_stage·Dprev) (D = J on the
        first stage)."""
        n = x0.shape[0]
        for i in range(n):
            xs[i] = x0[i] + dt_stage * kprev[i]
        _fj(code, xs, om, A, kap, pr, fo, J, sn, cs)
        for i in range(n):                 # row by row, the inner loops contiguous (axpy form)
            for m in range(n):
                D[i, m] = J[i, m]
            if not first:
                for q in range(n):
                    c = dt_stage * J[i, q]
                    for m in range(n):
                        D[i, m] += c * Dprev[q, m]

    @njit(cache=True)
    def _predict(code, x, P, dt, om, A, kap, pr, q_state, q_bias, ws):
        """The EKF prediction of one filter (x (n,), P (n, n), bias last) over an RK4 step of dt, in place."""
        nx = x.shape[0] - 1
        k1, k2, k3, k4, xs, sn, cs, zero = ws[0], ws[1], ws[2], ws[3], ws[4], ws[5], ws[6], ws[7]
        J, D1, D2, D3, D4, F, T = ws[8], ws[9], ws[10], ws[11], ws[12], ws[13], ws[14]
        xx = x[:nx]
        _stage(code, xx, 0.0, zero, om, A, kap, pr, xs, k1, J, D1, D1, sn, cs, True)
        _stage(code, xx, 0.5 * dt, k1, om, A, kap, pr, xs, k2, J, D1, D2, sn, cs, False)
        _stage(code, xx, 0.5 * dt, k2, om, A, kap, pr, xs, k3, J, D2, D3, sn, cs, False)
        _stage(code, xx, dt, k3, om, A, kap, pr, xs, k4, J, D3, D4, sn, cs, False)
        c = dt / 6.0
        for i in range(nx):
            xx[i] = xx[i] + c * (k1[i] + 2 * k2[i] + 2 * k3[i] + k4[i])
            for m in range(nx):
                F[i, m] = c * (D1[i, m] + 2 * D2[i, m] + 2 * D3[i, m] + D4[i, m])
            F[i, i] += 1.0
        # P ← F_a P F_aᵀ + Q with F_a = diag(F, 1): T = F P[:nx, :], then the blocks
        for i in range(nx):
            for m in range(nx + 1):
                T[i, m] = 0.0
            for q in range(nx):
                c = F[i, q]
                for m in range(nx + 1):
                    T[i, m] += c * P[q, m]
        for q in range(nx):                # F into D1 transposed, so that T Fᵀ runs contiguously too
            for m in range(nx):
                D1[q, m] = F[m, q]
        for i in range(nx):
            for m in range(nx):
                P[i, m] = 0.0
            for q in range(nx):
                c = T[i, q]
                for m in range(nx):
                    P[i, m] += c * D1[q, m]
        for i in range(nx):                # symmetric as computed up to rounding: make it exactly so
            for m in range(i + 1, nx):
                v = 0.5 * (P[i, m] + P[m, i])
                P[i, m] = v
                P[m, i] = v
            P[i, i] += q_state
            P[i, nx] = T[i, nx]
            P[nx, i] = T[i, nx]
        P[nx, nx] += q_bias

    @njit(cache=True)
    def _chol(A, L, n):
        """Cholesky factor of A[:n, :n] into L[:n, :n] (lower); False when A is not positive definite."""
        for i in range(n):
            for j in range(i + 1):
                s = A[i, j]
                for q in range(j):
                    s -= L[i, q] * L[j, q]
                if i == j:
                    if not s > 0.0:
                        return False
                    L[i, i] = math.sqrt(s)
                else:
                    L[i, j] = s / L[j, j]
            for j in range(i + 1, n):
                L[i, j] = 0.0
        return True

    @njit(cache=True)
    def _wrap(d):
        return d - 2.0 * math.pi * math.floor((d + math.pi) / (2.0 * math.pi))

    @njit(cache=True)
    def _chi2q(nu, z):
        a = 2.0 / (9.0 * max(nu, 1.0))
        b = 1.0 - a + z * math.sqrt(a)
        return nu * b * b * b

    @njit(cache=True)
    def _times_ht(M, out, j, mk, meas):
        """out[:, :n_y] = M Hᵀ for filter j's H = the valid rows of [C | e_j]: a selection of M's columns (the
        measured coordinates, plus the bias column for sensor j), 0 for an invalid reading."""
        n = M.shape[0]
        nx = n - 1
        for a in range(n):
            for r in range(mk.shape[0]):
                if mk[r]:
                    v = M[a, meas[r]]
                    if j == r + 1:
                        v += M[a, nx]
                    out[a, r] = v
                else:
                    out[a, r] = 0.0

    @njit(cache=True)
    def _update(x, P, j, yk, mk, meas, per_y, sv2, ws2):
        """The linear update of filter j (0 nominal, i: bias on sensor i) with the valid readings ``mk`` of
        sample k, in place; returns (ℓ, NIS, n_valid, ok)."""
        n = x.shape[0]
        nx = n - 1
        ny = yk.shape[0]
        PHt, S, Ls, K, Amat, T, nu, w = ws2[0], ws2[1], ws2[2], ws2[3], ws2[4], ws2[5], ws2[6, 0], ws2[7, 0]
        nvalid = 0.0
        for r in range(ny):
            if mk[r]:
                nvalid += 1.0
                d = yk[r] - x[meas[r]] - (x[nx] if j == r + 1 else 0.0)
                nu[r] = _wrap(d) if per_y[r] else d
            else:
                nu[r] = 0.0
        # P Hᵀ and S = H P Hᵀ + R, H the valid rows of [C | e_j] (a selection: no products)
        _times_ht(P, PHt, j, mk, meas)
        for r in range(ny):
            for s_ in range(ny):
                if mk[r]:
                    v = PHt[meas[r], s_]
                    if j == r + 1:
                        v += PHt[nx, s_]
                    S[r, s_] = v
                else:
                    S[r, s_] = 0.0
            S[r, r] += sv2 if mk[r] else 1.0
        ok = _chol(S, Ls, ny)
        if not ok:
            return 0.0, 0.0, nvalid, False
        # K = PHt S⁻¹: solve Ls Ls^T Kᵀ = PHtᵀ, row by row of K
        for a in range(n):
            for r in range(ny):
                s = PHt[a, r]
                for q in range(r):
                    s -= Ls[r, q] * K[a, q]
                K[a, r] = s / Ls[r, r]
            for r in range(ny - 1, -1, -1):
                s = K[a, r]
                for q in range(r + 1, ny):
                    s -= Ls[q, r] * K[a, q]
                K[a, r] = s / Ls[r, r]
        for a in range(n):
            s = 0.0
            for r in range(ny):
                s += K[a, r] * nu[r]
            x[a] += s
        # Joseph form: P ← A P Aᵀ + K R Kᵀ, A = I − K H: T = A P = P − K (P Hᵀ)ᵀ, then T Aᵀ = T − (T Hᵀ) Kᵀ
        for a in range(n):
            for c in range(n):
                v = P[a, c]
                for r in range(ny):
                    v -= K[a, r] * PHt[c, r]
                T[a, c] = v
        _times_ht(T, Amat, j, mk, meas)    # Amat[:, :ny] = T Hᵀ
        for a in range(n):
            for c in range(a, n):
                v = T[a, c]
                for r in range(ny):
                    v += K[c, r] * (K[a, r] * (sv2 if mk[r] else 1.0) - Amat[a, r])
                P[a, c] = v
        for a in range(n):
            for c in range(a + 1, n):
                P[c, a] = P[a, c]
        okp = _chol(P, T, n)
        nis = 0.0
        logdet = 0.0
        for r in range(ny):
            s = nu[r]
            for q in range(r):
                s -= Ls[r, q] * w[q]
            w[r] = s / Ls[r, r]
            nis += w[r] * w[r]
            logdet += math.log(Ls[r, r])
        ll = -0.5 * (nis + 2.0 * logdet + nvalid * math.log(2.0 * math.pi))
        tot = ll
        for a in range(n):
            tot += x[a]
            for c in range(n):
                tot += P[a, c]
        return ll, nis, nvalid, okp and math.isfinite(tot)

    @njit(cache=True)
    def _restart(X, P, xk, P_anchor):
        H, n = X.shape
        nx = n - 1
        for j in range(H):
            for a in range(nx):
                X[j, a] = xk[a]
            X[j, nx] = 0.0
            for a in range(n):
                for c in range(n):
                    P[j, a, c] = P_anchor[j, a, c]

    @njit(cache=True)
    def _step(k, first, dtk, code, om, A, kap, pr, yk, mk, xk, X, P, ring, ring_n, g, ist,
              meas, per_y, un, per_u, Pk_u, P_anchor, sv2, q_state, q_bias, W, k_a, k_s, z_lock, z_settle,
              S_max, reanchor_k2, lead_glr, ws, ws2, wu, ll, lam, o_f):
        """One sample of one record's bank (the loop body of :func:`kkl_fdi.hybrid.hybrid_bank`), in place.

        ``ist`` = [n_upd, armed, retried, since]; writes g, λ, ℓ and ``o_f`` = [nis, distance, window NIS,
        tested, cause, armed]."""
        H, n = X.shape
        ny = yk.shape[0]
        nu_n = un.shape[0]
        settle = z_settle == z_settle       # not NaN
        fresh = first
        cause = 0
        dist = 0.0
        wnis = 0.0
        tested = 0
        if not first:
            broken = False
            for j in range(H):
                _predict(code, X[j], P[j], dtk, om, A, kap, pr, q_state, q_bias[j], ws)
                tot = 0.0
                for a in range(n):
                    tot += X[j, a]
                    for c in range(n):
                        tot += P[j, a, c]
                if not math.isfinite(tot):
                    broken = True
            gmax = g[0]
            lead = 0
            for i in range(1, ny):
                if g[i] > gmax:
                    gmax = g[i]
                    lead = i
            js = lead + 1 if gmax > lead_glr else 0
            Mm, Lm, d = wu[0], wu[1], wu[2, 0]
            for a in range(nu_n):
                dd = X[js, un[a]] - xk[un[a]]
                d[a] = _wrap(dd) if per_u[a] else dd
                for c in range(nu_n):
                    Mm[a, c] = P[js, un[a], un[c]] + Pk_u[a, c]
            d2 = 0.0
            if _chol(Mm, Lm, nu_n):
                for a in range(nu_n):
                    s = d[a]
                    for q in range(a):
                        s -= Lm[a, q] * d[q]
                    d[a] = s / Lm[a, a]
                    d2 += d[a] * d[a]
                if not math.isfinite(d2):
                    broken = True
            else:
                broken = True
            N_w = 0.0
            nu_w = 0.0
            for s_ in range(W):
                N_w += ring[js, s_]
                nu_w += ring_n[js, s_]
            full = ist[0] >= W
            incons = full and N_w > _chi2q(nu_w, z_lock)
            far = d2 > reanchor_k2
            if settle:
                far = far or (ist[1] == 0 and ist[2] == 0)
            lock = (not broken) and incons and far
            if settle and lock and ist[1] == 0:
                ist[2] = 1
            dist = 0.0 if broken else math.sqrt(d2)
            wnis = N_w / max(nu_w, 1.0) if full else 0.0
            tested = js
            fresh = broken or lock
            if fresh:
                cause = 2 if broken else 1
                _restart(X, P, xk, P_anchor)
        failed = False
        nv0 = 0.0
        nis0 = 0.0
        slot = (k - k_a) % W
        for j in range(H):
            lj, nisj, nvj, ok = _update(X[j], P[j], j, yk, mk, meas, per_y, sv2, ws2)
            if not ok:
                failed = True
            ll[j] = lj if math.isfinite(lj) else 0.0
            if not math.isfinite(nisj):
                nisj = 0.0
            ring[j, slot] = min(nisj, NIS_CLIP * nvj)
            ring_n[j, slot] = nvj
            if j == 0:
                nv0 = nvj
                nis0 = nisj
        if failed:
            _restart(X, P, xk, P_anchor)
            if not first and cause == 0:
                cause = 2
            fresh = True
        ist[0] += 1
        for i in range(ny):
            lam[i] = ll[i + 1] - ll[0]
        if k >= k_s:
            if not settle:
                ist[1] = 1
            else:
                N0 = 0.0
                n0 = 0.0
                for s_ in range(W):
                    N0 += ring[0, s_]
                    n0 += ring_n[0, s_]
                settled = ist[0] >= W and N0 <= _chi2q(n0, z_settle)
                if settled or k - ist[3] >= S_max:
                    ist[1] = 1
                if ist[1] == 1:
                    ist[2] = 0
            if ist[1] == 1:
                for i in range(ny):
                    g[i] = max(g[i] + lam[i], 0.0)
        nis_o = nis0 / max(nv0, 1.0)
        if fresh:
            for j in range(H):
                ll[j] = 0.0
                for s_ in range(W):
                    ring[j, s_] = 0.0
                    ring_n[j, s_] = 0.0
            for i in range(ny):
                lam[i] = 0.0
                g[i] = 0.0
            nis_o = 0.0
            ist[0] = 0
            if settle:
                if ist[1] == 1:
                    ist[3] = max(k, k_s)
                ist[1] = 0
        o_f[0] = nis_o
        o_f[1] = dist
        o_f[2] = wnis
        o_f[3] = tested
        o_f[4] = cause
        o_f[5] = ist[1] if k >= k_s else 0

    @njit(cache=True)
    def _records(code, om, A, kap, pr, Y, M, Xk, dts, meas, per_y, un, per_u, Pk_u, P_anchor, sv2, q_inf_sw2,
                 jitter, q_bias_rate, W, k_a, k_s, z_lock, z_settle, S_max, reanchor_k2, lead_glr,
                 glr, llr, loglik, nis, dist, wnis, tested, cause, armed, x_nom):
        """Every record of Y (B, T, n_y) with valid mask M, KKL estimates Xk (B, T, n_x): the outputs in place."""
        B, T, ny = Y.shape
        nx = Xk.shape[2]
        n = nx + 1
        H = ny + 1
        m = max(n, ny)
        ws = np.zeros((15, max(n, 3), max(n, 3)))
        wsv = np.zeros((8, max(n, 3)))
        ws_list = (wsv[0], wsv[1], wsv[2], wsv[3], wsv[4], wsv[5], wsv[6], wsv[7],
                   ws[0], ws[1], ws[2], ws[3], ws[4], ws[5], ws[6])
        ws2 = np.zeros((8, m, m))
        wu = np.zeros((3, un.shape[0], un.shape[0]))
        X = np.zeros((H, n))
        P = np.zeros((H, n, n))
        ring = np.zeros((H, W))
        ring_n = np.zeros((H, W))
        g = np.zeros(ny)
        ist = np.zeros(4, dtype=np.int64)
        ll = np.zeros(H)
        lam = np.zeros(ny)
        o_f = np.zeros(6)
        q_bias = np.zeros(H)
        for b in range(B):
            ring[:] = 0.0
            ring_n[:] = 0.0
            g[:] = 0.0
            ist[0] = 0
            ist[1] = 0
            ist[2] = 0
            ist[3] = k_s
            _restart(X, P, Xk[b, k_a], P_anchor)
            for k in range(k_a, T):
                dtk = dts[k - 1] if k > k_a else 0.0
                q_state = q_inf_sw2 * dtk * dtk + jitter
                q_bias[0] = jitter
                for j in range(1, H):
                    q_bias[j] = q_bias_rate * dtk + jitter
                _step(k, k == k_a, dtk, code, om, A, kap, pr, Y[b, k], M[b, k], Xk[b, k], X, P, ring, ring_n,
                      g, ist, meas, per_y, un, per_u, Pk_u, P_anchor, sv2, q_state, q_bias, W, k_a, k_s, z_lock,
                      z_settle, S_max, reanchor_k2, lead_glr, ws_list, ws2, wu, ll, lam, o_f)
                for i in range(ny):
                    glr[b, k, i] = g[i]
                    llr[b, k, i] = lam[i]
                for j in range(H):
                    loglik[b, k, j] = ll[j]
                nis[b, k] = o_f[0]
                dist[b, k] = o_f[1]
                wnis[b, k] = o_f[2]
                tested[b, k] = int(o_f[3])
                cause[b, k] = int(o_f[4])
                armed[b, k] = o_f[5] > 0
                for a in range(nx):
                    x_nom[b, k, a] = X[0, a]
