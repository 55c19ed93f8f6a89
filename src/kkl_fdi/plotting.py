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


def trajectories(ax, t, x, nodes=None, title=None):
    """sin θ_i(t) for the given 0-based nodes (the convention of Sec. IV-A)."""
    nodes = range(x.shape[-1]) if nodes is None else nodes
    for i in nodes:
        ax.plot(t, np.sin(x[:, i]), lw=0.9, label=f"θ{i + 1}")
    ax.set_xlabel("t [s]")
    ax.set_ylabel("sin θ")
    if title:
        ax.set_title(title)


def fig1(t, x_true, estimates: dict, nodes=(6, 7), t_max=20.0):
    """Fig. 1: estimated and true θ7, θ8 plotted as sin θ; one column per observer variant."""
    m = t <= t_max
    fig, axes = plt.subplots(len(nodes), len(estimates), figsize=(4.2 * len(estimates), 2.4 * len(nodes)),
                             sharex=True, squeeze=False)
    for c, (name, xh) in enumerate(estimates.items()):
        for r, j in enumerate(nodes):
            ax = axes[r, c]
            ax.plot(t[m], np.sin(x_true[m, j]), **TRUE)
            ax.plot(t[m], np.sin(xh[m, j]), **EST.get(name, dict(ls="--", label=name)))
            ax.set_ylabel(f"sin θ{j + 1}")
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
