"""One house style for every figure, and the paper's Fig. 1."""
from __future__ import annotations

import matplotlib.pyplot as plt
import numpy as np

STYLE = {
    "figure.dpi": 110, "savefig.dpi": 150, "font.size": 9, "axes.grid": True, "grid.alpha": 0.3,
    "axes.spines.top": False, "axes.spines.right": False, "legend.frameon": False,
    "lines.linewidth": 1.2,
}
TRUE = dict(color="black", lw=1.4, label="true")
EST = {"paper": dict(color="tab:orange", ls="--", label="paper observer"),
       "geometry": dict(color="tab:blue", ls="--", label="geometry-aware observer")}


def use_style() -> None:
    plt.rcParams.update(STYLE)


def trajectories(ax, t, x, nodes=None, title=None, angles=True):
    """sin θ_i(t) for the given 0-based nodes (the convention of Sec. IV-A); with ``angles=False``
    (a system that is not a phase network) the states x_i(t) themselves."""
    nodes = range(x.shape[-1]) if nodes is None else nodes
    for i in nodes:
        ax.plot(t, np.sin(x[:, i]) if angles else x[:, i], lw=0.9, label=f"θ{i + 1}" if angles else f"x{i + 1}")
    ax.set_xlabel("t [s]")
    ax.set_ylabel("sin θ" if angles else "x")
    if title:
        ax.set_title(title)


def fig1(t, x_true, estimates: dict, nodes=(6, 7), t_max=20.0, angles=True):
    """Fig. 1: estimated and true θ7, θ8 plotted as sin θ; one column per observer variant. With
    ``angles=False`` the states are drawn as they are."""
    g = np.sin if angles else np.asarray
    m = t <= t_max
    n_x = np.asarray(x_true).shape[-1]
    nodes = [j for j in nodes if j < n_x] or [n_x - 2, n_x - 1]  # smaller networks: the last two
    fig, axes = plt.subplots(len(nodes), len(estimates), figsize=(4.2 * len(estimates), 2.4 * len(nodes)),
                             sharex=True, squeeze=False)
    for c, (name, xh) in enumerate(estimates.items()):
        for r, j in enumerate(nodes):
            ax = axes[r, c]
            ax.plot(t[m], g(x_true[m, j]), **TRUE)
            ax.plot(t[m], g(xh[m, j]), **EST.get(name, dict(ls="--", label=name)))
            ax.set_ylabel(f"sin θ{j + 1}" if angles else f"x{j + 1}")
            if r == 0:
                ax.set_title(EST.get(name, {}).get("label", name))
            if r == len(nodes) - 1:
                ax.set_xlabel("t [s]")
    axes[0, 0].legend(loc="lower left")
    fig.tight_layout()
    return fig


def loss_curves(histories: dict):
    fig, axes = plt.subplots(1, len(histories), figsize=(4.2 * len(histories), 2.8), squeeze=False)
    for ax, (name, h) in zip(axes[0], histories.items()):
        ep = h["epoch"]
        ax.semilogy(ep, h["loss_T"], label="T_θ (x→z)")
        ax.semilogy(ep, h["loss_Tstar"], label="T*_η (z→x)")
        ax.semilogy(ep, h["loss_pde"], label="PDE residual")
        if h.get("val_Tstar"):
            ax.semilogy(ep, h["val_Tstar"], ls=":", label="T*_η, validation")
        ax.set_title(EST.get(name, {}).get("label", name))
        ax.set_xlabel("epoch")
        ax.set_ylabel("loss (standardised)")
    axes[0, 0].legend()
    fig.tight_layout()
    return fig


def fig2_column(axes, t, y, y_hat, phi, zeta, r, dr, tau, r_delta, faulty=(), title=None):
    """One column of Fig. 2: (1) measured y and estimated ŷ, (2) fault signals, (3) r_i with τ_i,
    (4) r̃_i with r_Δ. ``faulty`` holds 1-based sensor numbers to highlight."""
    n = y.shape[-1]
    colors = [f"C{i}" for i in range(n)]
    for i in range(n):
        axes[0].plot(t, y[:, i], color=colors[i], lw=0.8, label=f"y{i + 1}")
        axes[0].plot(t, y_hat[:, i], color=colors[i], lw=0.8, ls="--")
        lw = 1.4 if (i + 1) in faulty else 0.6
        axes[1].plot(t, zeta[:, i] + (1 - phi[:, i]) * np.nan_to_num(0.0), color=colors[i], lw=lw)
        if np.any(phi[:, i] == 0):
            axes[1].plot(t, 1 - phi[:, i], color=colors[i], lw=lw, ls=":", label=f"1−φ{i + 1}")
        axes[2].plot(t, r[:, i], color=colors[i], lw=0.7)
        axes[2].axhline(np.asarray(tau)[i], color=colors[i], ls="--", lw=0.6)
        axes[3].semilogy(t[1:], np.maximum(dr[1:, i], 1e-6), color=colors[i], lw=0.6)
    axes[3].axhline(r_delta, color="black", ls="--", lw=1.0, label="r_Δ")
    axes[0].set_ylabel("y, ŷ")
    axes[1].set_ylabel("fault ζ, 1−φ")
    axes[2].set_ylabel("r_i (τ_i dashed)")
    axes[3].set_ylabel("r̃_i")
    axes[3].set_xlabel("t [s]")
    axes[3].set_ylim(1e-3, None)
    if title:
        axes[0].set_title(title, fontsize=9)


def confusion(ax, M, title: str = ""):
    """A confusion matrix (counts, rows true sensor, columns isolated sensor + 'none') as a heat map
    of row fractions, with the counts written in the cells."""
    import numpy as np
    counts = M.to_numpy()
    frac = counts / np.maximum(counts.sum(1, keepdims=True), 1)
    ax.imshow(frac, cmap="Blues", vmin=0, vmax=1)
    for i in range(counts.shape[0]):
        for j in range(counts.shape[1]):
            ax.text(j, i, str(counts[i, j]), ha="center", va="center", fontsize=7,
                    color="white" if frac[i, j] > 0.6 else "black")
    ax.set_xticks(range(counts.shape[1]), M.columns)
    ax.set_yticks(range(counts.shape[0]), M.index)
    ax.set_xlabel("isolated sensor")
    ax.set_ylabel("true sensor")
    ax.set_title(title, fontsize=8)


def delay_fa(ax, cur, cls: str, methods, metric: str = "delay_median"):
    """Median detection delay (or another column of :func:`kkl_fdi.benchmark.curve`) against the
    false-alarm rate per fault-free run, one line per method, traced by the threshold multiplier;
    the calibrated point (multiplier 1) is circled."""
    for m in methods:
        c = cur[(cur["method"] == m) & (cur["class"] == cls)].sort_values("multiplier")
        if c.empty:
            continue
        line, = ax.plot(100 * c["fa_runs"], c[metric], marker=".", label=m)
        one = c[c["multiplier"] == 1.0]
        ax.plot(100 * one["fa_runs"], one[metric], "o", mfc="none", ms=9, color=line.get_color())
    ax.set_xlabel("false alarms [% of fault-free runs]")
    ax.set_ylabel({"delay_median": "median detection delay [s]", "detection": "detection rate",
                   "isolation": "isolation accuracy"}.get(metric, metric))
    ax.set_title(cls, fontsize=8)
