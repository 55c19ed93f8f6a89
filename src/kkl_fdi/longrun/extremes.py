"""Extreme values of the long records: thresholds for a stated number of false alarms per day.

* **Calibration** (:func:`calibrate`): the long-run versions of the thresholds of Sec. III-B/C (τ_i of book
  eq-tau, r_Δ of book eq-rdelta (the paper's empirical_threshold)). Per sensor, the maxima of r_i over blocks
  of ``gumbel_s`` seconds are fitted by a Gumbel law (the extreme-value limit of block maxima of light-tailed
  noise; Coles, *An Introduction to Statistical Modeling of Extreme Values*, 2001, ch. 3). The threshold is
  the block-maximum quantile exceeded on average ``R·gumbel_s/86 400`` times per block, R the sensor's share
  of the target rate: half of the target goes to detection (split evenly over the sensors), half to
  isolation (one r_Δ, fitted on the block maxima of max_i r̃_i).
* **CUSUM on r_i** (:func:`calibrate_cusum`): each sensor's threshold h_i is fitted the same way on the
  maxima of its statistic g_i, with the whole target split over the sensors (one statistic detects and
  isolates). Its drift ν_i is chosen per sensor (:func:`choose_drift`) as the smallest candidate whose
  maxima pass a tail check (:func:`tail_check`, the light tail that the Gumbel extrapolation assumes).
"""
from __future__ import annotations

import numpy as np

from ..thresholds import target_key
from .records import LongRunSpec

DAY_S = 86_400.0

def block_maxima(m: np.ndarray, n: int) -> np.ndarray:
    """Maxima over consecutive groups of ``n`` bins of per-bin maxima (B, bins, k) → (B·blocks, k); a
    trailing partial group is dropped."""
    B, T, k = m.shape
    n_full = (T // n) * n
    return m[:, :n_full].reshape(B, -1, n, k).max(axis=2).reshape(-1, k)


def gumbel_threshold(maxima: np.ndarray, p_exceed: float) -> dict:
    """Fit a Gumbel law to block maxima (maximum likelihood) and return the level exceeded with
    probability ``p_exceed`` per block, with the fit and the sample it rests on."""
    from scipy.stats import gumbel_r
    maxima = np.asarray(maxima, dtype=np.float64)
    if maxima.size < 5:
        raise ValueError(f"maxima: need at least 5 block maxima for a fit, got {maxima.size}")
    loc, scale = gumbel_r.fit(maxima)
    level = float(gumbel_r.isf(p_exceed, loc, scale))
    return {"level": level, "loc": float(loc), "scale": float(scale), "blocks": int(maxima.size),
            "largest_seen": float(maxima.max()), "p_exceed": float(p_exceed)}


def calibrate(part: dict, spec: LongRunSpec) -> dict:
    """Thresholds per target rate (false alarms per day, detection and isolation together): τ_i per
    sensor and one r_Δ, each from a Gumbel fit to block maxima of the calibration records."""
    n_g = max(1, int(round(spec.gumbel_s / part["grid"]["bin_s"])))
    block_s = n_g * part["grid"]["bin_s"]
    R = block_maxima(part["r_max"], n_g)                       # (blocks, n_y)
    D = block_maxima(part["dr_max"].max(axis=-1, keepdims=True), n_g)[:, 0]
    n_y = R.shape[1]
    out = {}
    for target in spec.targets_per_day:
        det_fits = [gumbel_threshold(R[:, i], target / 2 / n_y * block_s / DAY_S) for i in range(n_y)]
        iso_fit = gumbel_threshold(D, target / 2 * block_s / DAY_S)
        out[target_key(target)] = {"false_alarms_per_day": float(target), "tau": [f["level"] for f in det_fits],
                             "r_delta": iso_fit["level"], "fits": {"detection": det_fits, "isolation": iso_fit},
                             "block_s": block_s}
    hours = part["r_max"].shape[0] * part["timing"]["record_s"] / 3600.0
    return {"calibrations": out, "calibration_hours": hours,
            "extrapolation": {target_key(x): DAY_S / x * 2 * n_y / (hours * 3600.0) for x in spec.targets_per_day}}


def calibrate_cusum(part: dict, spec: LongRunSpec, g: np.ndarray | None = None) -> dict:
    """CUSUM thresholds h_i per target rate: Gumbel fits to block maxima of g_i (``g``, default the
    benchmark drift's ``g_max``), the target split evenly over the sensors (g_i detects and isolates at once)."""
    n_g = max(1, int(round(spec.gumbel_s / part["grid"]["bin_s"])))
    block_s = n_g * part["grid"]["bin_s"]
    G = block_maxima(part["g_max"] if g is None else g, n_g)
    n_y = G.shape[1]
    out = {}
    for target in spec.targets_per_day:
        fits = [gumbel_threshold(G[:, i], target / n_y * block_s / DAY_S) for i in range(n_y)]
        out[target_key(target)] = {"false_alarms_per_day": float(target), "h": [f["level"] for f in fits],
                             "fits": fits, "block_s": block_s}
    return out


def tail_check(maxima: np.ndarray) -> dict:
    """Are these block maxima light-tailed, as the Gumbel extrapolation of :func:`gumbel_threshold`
    assumes? A generalised extreme-value law is fitted (maximum likelihood, from the Gumbel fit; Coles,
    2001, ch. 3): its shape ξ = 0 is the Gumbel law, ξ < 0 a bounded tail, ξ > 0 a heavy (Fréchet) tail,
    whose rare levels lie far above the Gumbel extrapolation. A CUSUM whose drift lies below the
    residual's slow local excursions adds them up for minutes, and its maxima are heavy-tailed. Holds
    when the fitted ξ ≤ 0. Maxima that never vary (a CUSUM whose drift is so large that it never rises on
    the calibration records) leave nothing to fit: they do not hold, marked ``degenerate``."""
    from scipy.stats import genextreme, gumbel_r
    m = np.asarray(maxima, dtype=np.float64)
    if m.size < 5:
        raise ValueError(f"maxima: need at least 5 block maxima for a fit, got {m.size}")
    if not np.all(np.isfinite(m)):
        raise ValueError(f"maxima: need finite block maxima for a tail fit, got {m.size} from {m.min()} to {m.max()}")
    if np.ptp(m) == 0:
        return {"xi": float("nan"), "loc": float(m[0]), "scale": 0.0, "blocks": int(m.size), "largest": float(m[0]),
                "holds": False, "degenerate": True}
    loc, scale = gumbel_r.fit(m)
    c, loc, scale = genextreme.fit(m, 0.0, loc=loc, scale=scale)
    xi = float(-c)                                      # scipy's shape c is −ξ
    return {"xi": xi, "loc": float(loc), "scale": float(scale), "blocks": int(m.size),
            "largest": float(m.max()), "holds": bool(xi <= 0)}


def choose_drift(part: dict, spec: LongRunSpec) -> dict:
    """The long-run CUSUM's drift ν_i per sensor, from the calibration records only: the smallest candidate
    of ``spec.cusum_drifts`` whose maxima of g_i over blocks of ``spec.tail_s`` seconds (the residual's slow
    excursions last minutes) pass :func:`tail_check` (the light tail that the Gumbel extrapolation to a day
    assumes). A sensor where none passes takes the largest whose maxima vary, marked
    ``holds = False`` (a ValueError naming the sensor when the maxima vary at no candidate).
    A smaller ν detects a smaller mean shift of r_i sooner (Page's CUSUM, ν half the
    shift it is tuned for; Basseville & Nikiforov 1993, §2.2); a ν below the residual's slow local
    excursions makes g_i add them up for minutes. Returns {'drift': [ν_i], 'index': [j_i], 'holds': [bool],
    'checks': [[tail_check per candidate] per sensor]}."""
    n_g = max(1, int(round(spec.tail_s / part["grid"]["bin_s"])))
    G = part["g_nu_max"]
    nus = list(part["cusum"]["drifts"])
    checks, index = [], []
    for i in range(G.shape[2]):
        ci = [tail_check(block_maxima(G[:, :, i, j:j + 1], n_g)[:, 0]) for j in range(len(nus))]
        checks.append(ci)
        varying = [j for j, c in enumerate(ci) if not c.get("degenerate")]
        if not varying:
            raise ValueError(f"cusum_drifts: the CUSUM of sensor {i + 1} never rises on the calibration records at "
                             f"any drift of {nus}; its standardisation does not fit them")
        index.append(next((j for j, c in enumerate(ci) if c["holds"]), varying[-1]))
    return {"drift": [float(nus[j]) for j in index], "index": index, "checks": checks,
            "holds": [bool(checks[i][j]["holds"]) for i, j in enumerate(index)]}


def chosen_g(part: dict, index) -> np.ndarray:
    """The maxima of g_i at drift index j_i per sensor: (B, bins, n_y) out of ``g_nu_max``."""
    G = part["g_nu_max"]
    return np.stack([G[:, :, i, j] for i, j in enumerate(index)], axis=-1)

