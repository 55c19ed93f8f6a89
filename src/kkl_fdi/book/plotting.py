"""One house style for every figure, the paper's Fig. 1 and Fig. 2, and the words their captions start with.

Images are drawn at 160 dpi (inline and saved alike) with 10 pt text, so that a figure shown at the
page's width keeps legible labels; the figure functions size their figures for that width."""
from __future__ import annotations

import matplotlib.pyplot as plt
import numpy as np

STYLE = {
    "figure.dpi": 160, "savefig.dpi": 160, "font.size": 10, "axes.titlesize": 10, "axes.labelsize": 10,
    "xtick.labelsize": 9, "ytick.labelsize": 9, "legend.fontsize": 9, "axes.grid": True, "grid.alpha": 0.3,
    "axes.spines.top": False, "axes.spines.right": False, "legend.frameon": False,
    "lines.linewidth": 1.2,
}
TRUE = dict(color="black", lw=1.4, label="true")
EST = {"paper": dict(color="tab:orange", ls="--", label="paper observer"),
       "geometry": dict(color="tab:blue", ls="--", label="geometry-aware observer")}


def use_style() -> None:
    plt.rcParams.update(STYLE)


def is_paper_system(config: dict) -> bool:
    """Whether a system's configuration (``system.config``) is the paper's: the authors' 10-node Kuramoto
    network with θ1 … θ5 measured."""
    return (config.get("system") == "kuramoto" and config.get("form") == "authors" and config.get("n") == 10
            and list(config.get("measured", [])) == [1, 2, 3, 4, 5])


def system_name(config: dict) -> str:
    """A system in a few words, from its configuration: "the Rössler system", "a random 6-node Kuramoto
    network", ..."""
    kind = config.get("system")
    if kind == "rossler":
        return "the Rössler system"
    if kind == "kuramoto":
        form = {"authors": "the authors'", "printed": "the printed", "random": "a random"}.get(config.get("form"),
                                                                                             "a")
        return f"{form} {config.get('n', '')}-node Kuramoto network".replace(" -node", "")
    return f"the {kind} system" if kind else "this system"


def paper_figure(number: int, config: dict, recomputed: str = "recomputed") -> str:
    """How a caption names a figure redrawn from the paper, for the system of ``config``: "The paper's
    Fig. 1, recomputed" (or ``recomputed``'s other words) on the paper's system, "The paper's Fig. 1 layout,
    for the Rössler system" on another. (The book numbers its own figures; this text never starts like a
    figure number.)"""
    if is_paper_system(config):
        return f"The paper's Fig. {number}, {recomputed}"
    return f"The paper's Fig. {number} layout, for {system_name(config)}"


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
    fig, axes = plt.subplots(len(nodes), len(estimates), figsize=(4.0 * len(estimates), 2.3 * len(nodes)),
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
    fig, axes = plt.subplots(1, len(histories), figsize=(4.0 * len(histories), 2.8), squeeze=False)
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
    axes[0, 0].legend(fontsize=8)
    fig.tight_layout()
    return fig


#: The width [s] of the bins whose largest value Fig. 2's residual rows draw (see :func:`envelope`).
FIG2_BIN_S = 0.2


def envelope(t, x, width: float = FIG2_BIN_S):
    """The upper envelope of ``x`` (samples × channels) over ``t``: the largest value in each bin of
    ``width`` seconds, at the bin's centre. A threshold test looks at the largest value, so the envelope
    crosses a threshold in a bin exactly when some sample of that bin does."""
    t, x = np.asarray(t), np.asarray(x)
    n_bins = max(1, int(round((t[-1] - t[0]) / width)))       # a last sample on the edge joins the last bin
    k = np.minimum(np.floor((t - t[0]) / width + 1e-9).astype(int), n_bins - 1)
    edges = np.flatnonzero(np.diff(k)) + 1
    starts = np.r_[0, edges]
    top = np.maximum.reduceat(x, starts, axis=0)
    mid = t[0] + (k[starts] + 0.5) * width
    return mid, top


def fig2_column(axes, t, y, y_hat, phi, zeta, r, dr, tau, r_delta, faulty=(), title=None, bin_s=FIG2_BIN_S):
    """One column of Fig. 2: (1) measured y and estimated ŷ, (2) fault signals, (3) r_i with τ_i,
    (4) r̃_i with r_Δ. ``faulty`` holds 1-based sensor numbers, drawn thicker. The residual rows draw the
    upper envelope (:func:`envelope`, bins of ``bin_s`` s): thousands of samples of noise per sensor
    would fill the panel; the largest value per bin is what a threshold crossing depends on, and
    every crossing shows. Row 4 is on a log axis. :func:`fig2_legend` adds the sensors' legend."""
    n = y.shape[-1]
    colors = [f"C{i}" for i in range(n)]
    tr, r_top = envelope(t, r, bin_s)
    td, dr_top = envelope(t[1:], dr[1:], bin_s)
    for i in range(n):
        hot = (i + 1) in faulty
        lw, alpha = (1.3, 1.0) if hot else (0.8, 0.75)
        axes[0].plot(t, y[:, i], color=colors[i], lw=0.7)
        axes[0].plot(t, y_hat[:, i], color=colors[i], lw=0.9, ls="--")
        axes[1].plot(t, zeta[:, i], color=colors[i], lw=lw)
        if np.any(phi[:, i] == 0):
            axes[1].plot(t, 1 - phi[:, i], color=colors[i], lw=lw, ls=":")
        axes[2].plot(tr, r_top[:, i], color=colors[i], lw=lw, alpha=alpha)
        axes[2].axhline(np.asarray(tau)[i], color=colors[i], ls="--", lw=0.8)
        axes[3].semilogy(td, np.maximum(dr_top[:, i], 1e-6), color=colors[i], lw=lw, alpha=alpha)
    axes[3].axhline(r_delta, color="black", ls="--", lw=1.0)
    axes[0].set_ylabel("y, ŷ")
    axes[1].set_ylabel("ζ, 1−φ")
    axes[2].set_ylabel("residual r")
    axes[3].set_ylabel("differentiated r̃")
    axes[3].set_xlabel("t [s]")
    axes[3].set_ylim(max(1e-3, 0.5 * float(np.nanmin(dr_top))), None)
    _log_ticks(axes[3])
    if title:
        import textwrap
        axes[0].set_title("\n".join(textwrap.wrap(title, 28)), fontsize=9.5)


def _log_ticks(ax):
    """Plain-number labels on a log y axis (1, 2, 5 per decade when it spans less than two decades)."""
    from matplotlib.ticker import FuncFormatter, LogLocator, NullFormatter
    lo, hi = ax.get_ylim()
    ax.yaxis.set_major_locator(LogLocator(base=10, subs=(1.0, 2.0, 5.0) if hi / lo < 100 else (1.0,)))
    ax.yaxis.set_major_formatter(FuncFormatter(lambda v, _: f"{v:g}"))
    ax.yaxis.set_minor_formatter(NullFormatter())


def fig2_legend(fig, n: int, faulty: bool = True):
    """The legend of a Fig. 2 figure, above its panels: one colour per sensor (1 … ``n``) and the line
    styles (measured solid, estimated and thresholds dashed, 1−φ dotted, r_Δ black dashed). Call it after
    ``tight_layout``: the legend sits outside the axes and the saved image grows to hold it."""
    from matplotlib.lines import Line2D
    h = [Line2D([], [], color=f"C{i}", lw=2.0, label=f"sensor {i + 1}") for i in range(n)]
    h += [Line2D([], [], color="gray", lw=1.0, label="y; r, r̃ (envelope)"),
          Line2D([], [], color="gray", lw=1.0, ls="--", label="ŷ; threshold τ_i"),
          Line2D([], [], color="gray", lw=1.0, ls=":", label="1−φ (failure)"),
          Line2D([], [], color="black", lw=1.0, ls="--", label="r_Δ")]
    if faulty:
        h.append(Line2D([], [], color="gray", lw=2.0, label="thick: faulty sensor"))
    per_row = max(2, int(fig.get_figwidth() / 1.7))   # as many entries a row as the figure's width holds
    fig.legend(handles=h, loc="lower center", bbox_to_anchor=(0.5, 1.0), ncol=min(len(h), per_row), fontsize=9,
               frameon=False)


def confusion(ax, M, title: str = ""):
    """A confusion matrix (counts, rows true sensor, columns isolated sensor + 'none') as a heat map
    of row fractions, with the counts written in the cells."""
    import numpy as np
    counts = M.to_numpy()
    frac = counts / np.maximum(counts.sum(1, keepdims=True), 1)
    ax.imshow(frac, cmap="Blues", vmin=0, vmax=1)
    for i in range(counts.shape[0]):
        for j in range(counts.shape[1]):
            ax.text(j, i, str(counts[i, j]), ha="center", va="center", fontsize=8,
                    color="white" if frac[i, j] > 0.6 else "black")
    ax.set_xticks(range(counts.shape[1]), M.columns)
    ax.set_yticks(range(counts.shape[0]), M.index)
    ax.set_xlabel("isolated sensor")
    ax.set_ylabel("true sensor")
    ax.set_title(title, fontsize=9)
