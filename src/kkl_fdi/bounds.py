"""The bounds of Sec. III, evaluated numerically: Prop. 1, Lemma 1, the exponential-bounds lemma (``lem-exp``,
the paper's appendix lemma ``exp_ineq``), Prop. 2, τ_i, r_Δ, and
the empirical thresholds the book uses beside them (τ_emp, the noise-aware variants of r_Δ).

Notation as in the paper: ℓ_h, ℓ_{h_i} (output map), κ(V), c, ‖B‖ (design), ℓ_θ, ℓ_η (networks),
ε̂ = max ‖z − T_θ(x)‖ and ε̂* = max ‖x − T*_η(z)‖ over the test set, ψ(w̄) of Assumption 1(ii), v̄, w̄.

Correction to the paper. Substituting Lemma 1 into r_i ≤ v̄ + ℓ_{h_i}[ξ* + ℓ_η‖z̃‖] multiplies the
*whole* bound on ‖z̃‖ by ℓ_η, but Prop. 2 and the boxed τ_i keep ℓ_η only on the transient term. The
rederived threshold is

    τ_i = v̄ + ℓ_{h_i}[ε̂* + ℓ_η (κ(V)/c) ‖B‖ (ℓ_h ψ(w̄) + √n_y v̄)]                       (corrected)

and the paper's printed form (ℓ_η = 1 in the steady-state term) is kept as ``tau_printed``.
"""
from __future__ import annotations

import numpy as np

from .utils import wrap


# ----------------------------------------------------------------------------- the exponential-bounds lemma (lem-exp)
def exp_bound_check(design, t: np.ndarray) -> dict:
    """Check ‖exp(At)‖ ≤ κ(V)e^{−ct} and ∫₀ᵗ‖exp(Aτ)B‖dτ ≤ (κ(V)/c)‖B‖(1 − e^{−ct}) on a grid.

    A is diagonal here, so exp(At) is exact; the integral is evaluated by the trapezoidal rule on a
    fine grid (its error is far below the margins shown).
    """
    ch = design.checks()
    lam = design.eig_diag
    norm_exp = np.array([np.abs(np.exp(lam * s)).max() for s in t])
    bound_exp = ch["kappa_V"] * np.exp(-ch["c"] * t)
    B = design.B
    f = np.array([np.linalg.norm(np.exp(lam * s)[:, None] * B, 2) for s in t])
    integral = np.concatenate([[0.0], np.cumsum(0.5 * (f[1:] + f[:-1]) * np.diff(t))])
    bound_int = ch["kappa_V"] / ch["c"] * ch["norm_B"] * (1 - np.exp(-ch["c"] * t))
    return {"t": t, "norm_exp": norm_exp, "bound_exp": bound_exp, "integral": integral,
            "bound_int": bound_int,
            "exp_holds": bool(np.all(norm_exp <= bound_exp * (1 + 1e-12))),
            "int_holds": bool(np.all(integral <= bound_int * (1 + 1e-6) + 1e-12))}


# ----------------------------------------------------------------------------- Lemma 1
def lemma1_bound(t, z0_err: float, kappa: float, c: float, norm_B: float, l_h: float, psi: float,
                 n_y: int, v_bar: float) -> np.ndarray:
    """‖z̃(t)‖ ≤ ‖z̃0‖κe^{−ct} + (κ/c)‖B‖(1 − e^{−ct})[ℓ_h ψ(w̄) + √n_y v̄]  (Lemma 1)."""
    t = np.asarray(t, dtype=np.float64)
    return z0_err * kappa * np.exp(-c * t) + kappa / c * norm_B * (1 - np.exp(-c * t)) * (
        l_h * psi + np.sqrt(n_y) * v_bar)


def lemma1_check(z: np.ndarray, z_hat: np.ndarray, t, bound: np.ndarray) -> dict:
    """Compare ‖z − ẑ‖ with the bound at every sample; ``z``/``z_hat`` (..., T, n_z)."""
    err = np.linalg.norm(z - z_hat, axis=-1)
    ratio = err / bound
    return {"err": err, "bound": bound, "holds": bool(np.all(err <= bound)),
            "max_ratio": float(ratio.max()), "frac_violations": float(np.mean(err > bound))}


# ----------------------------------------------------------------------------- Prop. 1 / 2, τ_i
def prop1_bound(l_hi, l_theta, l_eta, eps, eps_star, v_bar):
    """r_i ≤ ℓ_{h_i}(ℓ_η ξ + ξ*)/(1 − ℓ_θℓ_η) + v̄ (Prop. 1); ∞ when ℓ_θℓ_η ≥ 1 (vacuous)."""
    prod = l_theta * l_eta
    if prod >= 1:
        return float("inf")
    return float(l_hi * (l_eta * eps + eps_star) / (1 - prod) + v_bar)


def tau(v_bar, l_hi, eps_star, l_eta, kappa, c, norm_B, l_h, psi, n_y, printed: bool = False):
    """τ_i of book eq-tau (the paper's taui); ``printed=True`` gives the paper's form, else the corrected
    one (ℓ_η kept)."""
    gain = 1.0 if printed else l_eta
    return float(v_bar + l_hi * (eps_star + gain * kappa / c * norm_B * (l_h * psi + np.sqrt(n_y) * v_bar)))


# ----------------------------------------------------------------------------- approximation errors
def approximation_errors(obs, ds) -> dict:
    """ε̂ = max‖z − T_θ(x)‖, ε̂* = max‖x − T*_η(z)‖ over the post-burn-in test pairs.

    For ε̂* the unmeasured phases of an oscillator network are compared on the circle (wrapped), the measured
    ones as they are; ``eps_star_y`` is the same maximum over the measured coordinates only (what a residual sees).
    """
    x, z = ds.pairs()
    zt = obs.t_map(x)
    xh = obs.tstar(z)
    meas = list(obs.system.measured)
    un = [j for j in range(obs.system.n_x) if j not in meas]
    e = xh - x
    if obs.system.phase_symmetric:
        e[:, un] = wrap(e[:, un])
    return {"eps": float(np.linalg.norm(z - zt, axis=-1).max()),
            "eps_star": float(np.linalg.norm(e, axis=-1).max()),
            "eps_star_y": float(np.abs(e[:, meas]).max()),
            "eps_star_y_per_sensor": np.abs(e[:, meas]).max(0).tolist()}


# ----------------------------------------------------------------------------- r_Δ
def differentiated(r: np.ndarray, dt: float) -> np.ndarray:
    """r̃(t_k) = |r(t_k) − r(t_{k−1})|/δ along the time axis −2 (book eq-diff-residual, the paper's
    inc_residual-i); r̃(t_0) = 0."""
    d = np.abs(np.diff(r, axis=-2)) / dt
    pad = np.zeros_like(r[..., :1, :])
    return np.concatenate([pad, d], axis=-2)


def r_delta(r: np.ndarray, t: np.ndarray, t_c: float) -> dict:
    """r_Δ = max over k ≥ c, trajectories j and sensors i of r̃_i^j(t_k)  (book eq-rdelta, the paper's
    boxed empirical_threshold).

    ``r`` is (p, T, n_y) fault-free residuals on the grid ``t``.
    """
    t = np.asarray(t, dtype=np.float64)
    if r.ndim != 3:
        raise ValueError(f"r: expected (trajectories, T, sensors), got shape {r.shape}")
    if not (t[0] <= t_c < t[-1]):
        raise ValueError(f"t_c: {t_c} s lies outside the horizon [{t[0]}, {t[-1]}) s")
    dt = float(t[1] - t[0])
    rt = differentiated(r, dt)
    m = t >= t_c - 1e-12
    val = rt[:, m]
    j, k, i = np.unravel_index(np.argmax(val), val.shape)
    return {"r_delta": float(val.max()), "argmax": {"trajectory": int(j), "t": float(t[m][k]), "sensor": int(i) + 1},
            "t_c": float(t_c), "dt": dt}


def smooth(r: np.ndarray, dt: float, tau_f: float) -> np.ndarray:
    """First-order low-pass of r along axis −2 with time constant ``tau_f`` (exact discretisation)."""
    if tau_f <= 0:
        return r
    a = np.exp(-dt / tau_f)
    from scipy.signal import lfilter
    zi = (a * r[..., :1, :])
    return lfilter([1 - a], [1, -a], r, axis=-2, zi=zi)[0]


#: The rules for r_Δ (book rem-rdelta-noise): the paper's definition on noise-free runs, the same maximum on
#: noisy calibration runs (variant 1), and that maximum on the low-pass-filtered residual (variant 2).
R_DELTA_RULES = ("paper", "noisy", "filtered")


def r_delta_rules(r_clean: np.ndarray, r_noisy: np.ndarray, t: np.ndarray, t_c: float, tau_f: float) -> dict:
    """The isolation threshold by each rule of :data:`R_DELTA_RULES`: {rule: :func:`r_delta` result}.

    * ``paper``: book eq-rdelta (the paper's boxed empirical_threshold) on the fault-free, noise-free residuals
      ``r_clean``, as the paper defines it;
    * ``noisy``: the same maximum on the fault-free residuals ``r_noisy`` of noisy calibration runs (variant 1
      of book rem-rdelta-noise: the threshold contains the noise floor);
    * ``filtered``: the same maximum on ``r_noisy`` low-pass filtered with time constant ``tau_f`` before it is
      differenced (variant 2 of book rem-rdelta-noise, :func:`smooth`; ``tau_f`` ≤ 0 leaves it
      unfiltered).

    ``r_clean`` and ``r_noisy`` are (runs, T, n_y) on the grid ``t``; the maximum runs over t_k ≥ ``t_c``.
    A detector compares each rule's threshold with :func:`isolation_statistic` of the same rule.
    """
    t = np.asarray(t, dtype=np.float64)
    dt = float(t[1] - t[0])
    return {"paper": r_delta(r_clean, t, t_c), "noisy": r_delta(r_noisy, t, t_c),
            "filtered": r_delta(smooth(r_noisy, dt, tau_f), t, t_c)}


def isolation_statistic(r: np.ndarray, dt: float, rule: str, tau_f: float) -> np.ndarray:
    """The statistic that the r_Δ of ``rule`` (:func:`r_delta_rules`) is compared with: the differentiated
    residual r̃ of book eq-diff-residual, of the residual low-pass filtered with ``tau_f`` for ``filtered``
    (book rem-rdelta-noise, variant 2) and of the residual itself for ``paper`` and ``noisy``."""
    if rule not in R_DELTA_RULES:
        raise ValueError(f"rule: unknown r_Δ rule {rule!r}; choose from {R_DELTA_RULES}")
    return differentiated(smooth(r, dt, tau_f) if rule == "filtered" else r, dt)


# ----------------------------------------------------------------------------- τ_emp
def tau_empirical(r: np.ndarray, t: np.ndarray, t_start: float) -> list[float]:
    """τ^emp_i: the largest fault-free residual r_i of sensor i (book eq-residual-i) over the calibration runs
    and the samples t_k ≥ ``t_start``, one threshold per sensor.

    The empirical stand-in for τ_i of book eq-tau (sec-theory-tau): the same detection rule r_i > τ_i, with
    the threshold read off noisy fault-free calibration runs (noise seeds of their own) instead of assembled
    from the bounds. ``r`` is (runs, T, n_y) on the grid ``t``; ``t_start`` ends the filter's transient.
    """
    t = np.asarray(t, dtype=np.float64)
    r = np.asarray(r)
    if r.ndim != 3 or r.shape[1] != t.size:
        raise ValueError(f"r: expected (runs, {t.size} samples, sensors), got shape {r.shape}")
    m = t >= t_start
    if not m.any():
        raise ValueError(f"t_start: {t_start} s lies after the last sample ({t[-1]} s)")
    return r[:, m].max(axis=(0, 1)).tolist()


# ----------------------------------------------------------------------------- the whole chain
def psi_estimate(x_noisy: np.ndarray, x_clean: np.ndarray, t: np.ndarray) -> dict:
    """ψ(w̄) of Assumption 1(ii): max_t ‖x(t; x0, w) − x(t; x0, 0)‖ over trajectories, and its growth."""
    d = np.linalg.norm(x_noisy - x_clean, axis=-1)  # (P, T)
    return {"psi": float(d.max()), "growth": d.max(0)}


def detection_constants(obs, test, test_noisy, lip: dict, v_bar: float, w_bar: float) -> dict:
    """Every constant of book eq-tau (the paper's taui) and τ_i per sensor, corrected and as printed.

    ``lip`` holds upper bounds: 'l_theta', 'l_eta' (T* as a whole, may be ∞) and 'l_yhat' (the map
    z ↦ ŷ = h(T*(z))). The corrected τ_i uses ℓ_{h_i}ℓ_η → ℓ_ŷ and ℓ_{h_i}ε̂* → ε̂*_{y,i}; the printed τ_i
    uses ε̂* and no ℓ_η, exactly as the paper's taui (the second line of book eq-tau).
    """
    if test is None or test_noisy is None:
        raise ValueError("test: thresholds need the saved noise-free and noisy test sets "
                         "(notebooks/02_data.ipynb)")
    if not v_bar > 0:
        raise ValueError(f"v_bar: the noise bound must be > 0, got {v_bar}")
    if not w_bar > 0:
        raise ValueError(f"w_bar: the noise bound must be > 0, got {w_bar}")
    sysm, des = obs.system, obs.design
    ch = des.checks()
    C = sysm.output_matrix()
    l_h = float(np.linalg.norm(C, 2))
    l_hi = [float(np.linalg.norm(C[i])) for i in range(sysm.n_y)]
    eps = approximation_errors(obs, test)
    psi = psi_estimate(test_noisy.x, test.x, test.t)["psi"]
    k, c, nb, ny = ch["kappa_V"], ch["c"], ch["norm_B"], sysm.n_y
    tau_c = [tau(v_bar, 1.0, eps["eps_star_y_per_sensor"][i], lip["l_yhat"], k, c, nb, l_h, psi, ny)
             for i in range(ny)]
    tau_p = [tau(v_bar, l_hi[i], eps["eps_star"], 1.0, k, c, nb, l_h, psi, ny, printed=True)
             for i in range(ny)]
    return {"l_h": l_h, "l_hi": l_hi, "kappa_V": k, "c": c, "norm_B": nb, "psi": psi, "v_bar": v_bar,
            "w_bar": w_bar, **eps, **lip, "tau": tau_c, "tau_printed": tau_p,
            "prop1": prop1_bound(1.0, lip["l_theta"], lip["l_eta"], eps["eps"], eps["eps_star"], v_bar),
            "contraction": bool(lip["l_theta"] * lip["l_eta"] < 1)}
