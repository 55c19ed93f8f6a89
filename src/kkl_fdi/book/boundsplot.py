"""Notebook 4's figures and its one-line verdicts on the statements of the theory chapter.

The figures are drawn at the width the book shows them (about 7 inches), so their text stays legible:
one panel per observer and sensor would shrink thirteen inches of panels to that width, so
:func:`residuals_figure` puts the sensors in rows and the observers in columns.

The ``*_status`` functions turn numbers notebook 4 computed into the short verdicts of the status table
at the top of ``book/theory.md``: each says yes or no and why, in words built from those numbers, so no
verdict is typed by hand.
"""
from __future__ import annotations

import matplotlib.pyplot as plt
import numpy as np

from .pages import each
from .tables import fmt_value

#: Font sizes of the figures of notebook 4 (points, at the figure's own size).
FONT = {"title": 10, "label": 10, "tick": 9, "legend": 8.5}


def _style(ax, xlabel=None, ylabel=None, title=None):
    if xlabel:
        ax.set_xlabel(xlabel, fontsize=FONT["label"])
    if ylabel:
        ax.set_ylabel(ylabel, fontsize=FONT["label"])
    if title:
        ax.set_title(title, fontsize=FONT["title"])
    ax.tick_params(labelsize=FONT["tick"])


def exp_figure(ex: dict):
    """The exponential-bounds lemma on a time grid, from :func:`kkl_fdi.bounds.exp_bound_check`: the
    norm of exp(At) against κ(V)e^{−ct} (left) and the integral against its bound (right)."""
    fig, axes = plt.subplots(1, 2, figsize=(7.2, 2.8))
    axes[0].semilogy(ex["t"], ex["norm_exp"], label=r"$\|e^{At}\|$")
    axes[0].semilogy(ex["t"], ex["bound_exp"], ls="--", label=r"$\kappa(V)e^{-ct}$")
    axes[1].plot(ex["t"], ex["integral"], label=r"$\int_0^t\|e^{A\tau}B\|d\tau$")
    axes[1].plot(ex["t"], ex["bound_int"], ls="--", label=r"$\frac{\kappa(V)}{c}\|B\|(1-e^{-ct})$")
    for ax in axes:
        _style(ax, xlabel="t [s]")
        ax.legend(fontsize=FONT["legend"])
    fig.tight_layout()
    return fig


def psi_figure(t, x_noisy, x_clean, growth):
    """ψ(w̄): the deviation ‖x(t; w) − x(t; 0)‖ of each noisy test run from its noise-free twin (gray)
    and its maximum over the runs (black)."""
    fig, ax = plt.subplots(figsize=(6.0, 3.0))
    ax.semilogy(t, np.linalg.norm(x_noisy - x_clean, axis=-1).T, color="gray", lw=0.4)
    ax.semilogy(t, growth, color="black", label="max over initial conditions")
    _style(ax, xlabel="t [s]", ylabel=r"$\|x(t;w)-x(t;0)\|$")
    ax.legend(fontsize=FONT["legend"])
    fig.tight_layout()
    return fig


def lemma1_figure(t, err_max, bound, err_tr, bound_tr, t_max=5.0):
    """Lemma 1: the largest filter error over the noisy test runs and its bound, and the run started
    with an error along the slowest mode and its bound."""
    fig, ax = plt.subplots(figsize=(6.0, 3.6))
    ax.semilogy(t, err_max, label=r"$\max_j\|\tilde z(t)\|$, noisy test runs")
    ax.semilogy(t, bound, ls="--", label="Lemma 1 bound")
    ax.semilogy(t, err_tr, label=r"$\|\tilde z(t)\|$, $\tilde z_0$ on the slowest mode")
    ax.semilogy(t, bound_tr, ls=":", label="its bound")
    ax.set_xlim(0, t_max)
    _style(ax, xlabel="t [s]", ylabel=r"$\|\tilde z(t)\|$")
    ax.legend(fontsize=FONT["legend"], loc="upper center", bbox_to_anchor=(0.5, -0.2), ncol=2)
    fig.tight_layout()
    return fig


def residuals_figure(t, resid: dict, tau: dict, unit: str = ""):
    """Fault-free residuals against a threshold: ``resid`` maps an observer to residuals of shape
    (runs, T, n_y), ``tau`` maps it to one threshold per sensor. One row per sensor, one column per
    observer; the largest and the median residual over the runs, and the threshold as a dashed line."""
    names = list(resid)
    n_y = next(iter(resid.values())).shape[-1]
    fig, axes = plt.subplots(n_y, len(names), figsize=(3.6 * len(names) + 0.6, 1.55 * n_y + 0.9),
                             sharex=True, squeeze=False)
    for c, v in enumerate(names):
        r = resid[v]
        for i in range(n_y):
            ax = axes[i, c]
            ax.semilogy(t, r[:, :, i].max(0), lw=0.8, label="max over runs")
            ax.semilogy(t, np.median(r[:, :, i], 0), lw=0.8, label="median")
            ax.axhline(tau[v][i], color="tab:red", ls="--", label="τ_i as printed")
            _style(ax, title=f"{v} observer" if i == 0 else None,
                   ylabel=f"$r_{i + 1}$" + (f" [{unit.strip()}]" if unit.strip() else "") if c == 0 else None,
                   xlabel="t [s]" if i == n_y - 1 else None)
    handles, labels = axes[0, 0].get_legend_handles_labels()
    fig.legend(handles, labels, loc="upper center", ncol=3, fontsize=FONT["legend"], bbox_to_anchor=(0.5, 1.0))
    fig.tight_layout(rect=(0, 0, 1, 1 - 0.35 / (1.55 * n_y + 0.9)))
    return fig


# ------------------------------------------------------------------------------------------ the verdicts

def each3(values: dict, unit: str = "") -> str:
    """One number per observer for the text, written as the book's tables write it (three significant
    figures, :func:`kkl_fdi.book.tables.fmt_value`: ``32132``, ``7.34e+06``, ``∞``), so the prose and the
    tables of a page agree: :func:`kkl_fdi.book.pages.each` with that formatter."""
    return each(values, fmt=lambda x: fmt_value(x, 3), unit=unit)


def _verdict(ok: bool, why: str) -> str:
    return ("yes: " if ok else "no: ") + why


def exp_status(ex: dict) -> str:
    """The exponential-bounds lemma checked on the grid of :func:`kkl_fdi.bounds.exp_bound_check`."""
    t = np.asarray(ex["t"])
    ok = ex["exp_holds"] and ex["int_holds"]
    return _verdict(ok, f"{'both inequalities hold' if ok else 'an inequality fails'} at all {t.size} times "
                        f"of [{t[0]:g}, {t[-1]:g}] s")


def psi_status(t, growth) -> str:
    """Assumption 1(ii) asks ψ to bound the noise-driven deviation uniformly in time. ``growth`` is the
    running maximum over runs (:func:`kkl_fdi.bounds.psi_estimate`); the verdict compares its value at
    the end of the horizon with the one at half of it."""
    t, g = np.asarray(t), np.asarray(growth)
    g_half, g_end = float(g[t <= t[-1] / 2].max()), float(g.max())
    ratio = g_end / g_half if g_half > 0 else np.inf
    if ratio > 1.1:
        return (f"no sign of it: the largest deviation over {t[-1]:g} s is {ratio:.2g}× that over the first "
                f"half, so the estimate ψ(w̄) grows with the horizon")
    return f"plausibly: the largest deviation over {t[-1]:g} s is {ratio:.2g}× that over the first half"


def lipschitz_status(lip: dict, names: dict) -> tuple[str, str]:
    """Assumption 2(i) and the averaged bound from the three estimates of notebook 4, ``lip[observer][map]``
    = ``{'spectral', 'averaged', 'sampled'}``; ``names`` gives each map's name for the text. Returns (the
    verdict on 2(i): which certified constants are finite, the verdict on sampled ≤ averaged ≤ product)."""
    inf = [f"{names[m]} of the {v} observer" for v, L in lip.items() for m, r in L.items()
           if not np.isfinite(r["averaged"])]
    n = sum(len(L) for L in lip.values())
    asm = (_verdict(True, f"all {n} certified bounds are finite") if not inf else
           _verdict(False, f"no finite bound for {', '.join(inf)}; the other {n - len(inf)} certified bounds "
                           "are finite"))
    def ordered(r):
        return r["sampled"] <= r["averaged"] * (1 + 1e-9) <= r["spectral"] * (1 + 1e-6)
    bad = [f"{names[m]} of the {v} observer" for v, L in lip.items() for m, r in L.items()
           if np.isfinite(r["averaged"]) and not ordered(r)]
    order = (_verdict(True, f"sampled ≤ averaged ≤ product for every finite bound of the {n} maps") if not bad else
             _verdict(False, f"the order sampled ≤ averaged ≤ product fails for {', '.join(bad)}"))
    return asm, order


def threshold_status(fa: dict, form: str, observers, n_runs: int, cons_key: str) -> str:
    """A threshold against fault-free noisy runs: ``fa[(observer, form)]`` holds the fraction of runs with
    a false alarm and the ratio of the threshold to the largest residual (``cons_key``)."""
    runs = {v: 100 * fa[(v, form)]["runs with a false alarm"] for v in observers}
    ok = all(x == 0 for x in runs.values())
    if ok:
        ratios = [(v, fmt_value(fa[(v, form)][cons_key], 3) + "×") for v in observers]
        named = [r for _, r in ratios] if len(ratios) == 1 else [f"{r} ({v})" for v, r in ratios]
        return _verdict(True, f"no false alarm in {n_runs} fault-free noisy runs; it sits "
                              f"{' and '.join(named)} above the largest residual")
    return _verdict(False, f"false alarms in {each(runs, '.1f', ' %')} of {n_runs} fault-free noisy runs")


def lemma1_status(l1: dict, n_runs: int, max_ratio: float) -> str:
    """Lemma 1 on the noisy test runs (:func:`kkl_fdi.bounds.lemma1_check`)."""
    if l1["holds"]:
        return _verdict(True, f"holds at every sample of {n_runs} noisy test runs; after the transient the "
                              f"worst run uses {max_ratio:.2f} of the bound")
    return _verdict(False, f"the filter error exceeds the bound in the {n_runs} noisy test runs")


def contraction_status(products: dict, sampled: dict) -> str:
    """Proposition 1 needs ℓ_θℓ_η < 1: ``products`` (certified) and ``sampled`` (lower bounds) per observer."""
    ok = all(p < 1 for p in products.values())
    if ok:
        return _verdict(True, f"the certified ℓ_θℓ_η is {each3(products)}, below 1")
    low = all(s >= 1 for s in sampled.values())
    return ("no, vacuous: the certified ℓ_θℓ_η is " + each3(products) +
            (", and even the sampled lower bounds multiply to more than 1" if low else
             ", though the sampled lower bounds multiply to " + each3(sampled)))
