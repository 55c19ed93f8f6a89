"""The benchmark pages (notebooks 09, 10 and 11) as a reader meets them (issue #29).

* :data:`METHOD_STYLE` and :func:`style`: one fixed colour, line style and marker per method, used by every
  benchmark figure, so that a method looks the same on every panel and page;
* :func:`curves`: delay, detection and isolation against false alarms, as small multiples (fault class ×
  learned or true-model methods), one legend for the whole figure;
* :func:`heatmap`: a method × (fault kind, magnitude) table of rates or delays as an annotated heat map;
* :func:`goal_tables`, :func:`operating_tables`: the wide result tables split into narrow ones
  (:func:`kkl_fdi.book.tables.table`);
* :func:`matched_best`: the best method of each class at a matched false-alarm rate (the numbers the
  summaries glue).

This module only reads results; the benchmark's chunk jobs never import it, so editing it reruns only pages.
"""
from __future__ import annotations

import numpy as np
import pandas as pd

from ..benchmark.grid import ABRUPT, FIELD, SMOOTH
from ..benchmark.report import MODEL_BASED
from .tables import table

#: method → (colour, line style, marker). Families share a hue range: the paper observer orange/brown, the
#: geometry observer blue/green/purple, the UKF red/pink, the bank grey/olive, the ceiling black, the hybrid brown.
METHOD_STYLE = {
    "paper": ("#ff7f0e", "-", "o"),
    "paper-cusum-r": ("#8c510a", "--", "s"),
    "paper-glr": ("#e6ab02", ":", "^"),
    "paper-manifold": ("#bf812d", "-.", "v"),
    "geometry": ("#1f77b4", "-", "o"),
    "geometry-cusum-r": ("#17becf", "--", "s"),
    "geometry-cusum-dr": ("#08306b", ":", "D"),
    "geometry-glr": ("#2ca02c", "-.", "^"),
    "geometry-manifold": ("#006d2c", ":", "v"),
    "geometry-slow-cusum-r": ("#9467bd", "--", "P"),
    "ukf": ("#d62728", "-", "X"),
    "ukf-cusum": ("#e377c2", "--", "*"),
    "bank": ("#7f7f7f", "-", "h"),
    "bank-cusum": ("#bcbd22", "--", "p"),
    "ceiling": ("#000000", "-", "*"),
    "hybrid-glr": ("#8c564b", "-.", "d"),
    "paper-hybrid-glr": ("#c49c94", ":", "d"),
    "hybrid-prior": ("#7b3294", ":", "x"),
}
_SPARE = [("#666666", ls, mk) for ls in ("-", "--", ":") for mk in ("o", "s", "^")]

#: Short names of the fault classes, for headers and panel titles.
SHORT = {ABRUPT: "abrupt", SMOOTH: "smooth and growing", FIELD: "field kinds"}


def style(method: str) -> dict:
    """Plot keywords (color, ls, marker) of ``method``: :data:`METHOD_STYLE`, or a grey spare for a method
    it does not know (the same spare for the same name)."""
    c, ls, mk = METHOD_STYLE.get(method) or _SPARE[sum(map(ord, method)) % len(_SPARE)]
    return {"color": c, "ls": ls, "marker": mk}


def is_model_based(method: str) -> bool:
    """Whether ``method`` knows the true model (the UKFs, the ceiling and the hybrids' banks)."""
    return method in MODEL_BASED or method.startswith(("hybrid", "paper-hybrid")) or method == "ceiling"


def groups(methods) -> list:
    """``methods`` split into [(title, methods)]: the learned (KKL) ones and those that know the true model;
    an empty group is left out."""
    ms = list(methods)
    out = [("learned (KKL)", [m for m in ms if not is_model_based(m)]),
           ("true model", [m for m in ms if is_model_based(m)])]
    return [(t, g) for t, g in out if g]


METRIC_LABEL = {"delay_median": "median delay [s]", "detection": "detection rate", "isolation": "isolation accuracy"}


def delay_fa(ax, cur, cls: str, methods, metric: str = "delay_median") -> list:
    """One line per method of ``metric`` against the false-alarm rate along the threshold multiplier
    (:func:`kkl_fdi.benchmark.curve`), in the method's :func:`style`; the calibrated point (multiplier 1) is
    circled. Returns the methods drawn."""
    drawn = []
    for m in methods:
        c = cur[(cur["method"] == m) & (cur["class"] == cls)].sort_values("multiplier")
        if c.empty:
            continue
        s = style(m)
        ax.plot(100 * c["fa_runs"], c[metric], color=s["color"], ls=s["ls"], marker=s["marker"], ms=4, lw=1.2,
                label=m)
        one = c[c["multiplier"] == 1.0]
        ax.plot(100 * one["fa_runs"], one[metric], "o", mfc="none", ms=10, mew=1.2, color=s["color"])
        drawn.append(m)
    return drawn


def legend(fig, methods, ncol: int = 4, y: float = 0.0):
    """One legend for a whole figure, below it: a line and marker per method in its :func:`style`."""
    from matplotlib.lines import Line2D
    handles = [Line2D([], [], **{**style(m), "ms": 5}, label=m) for m in methods]
    return fig.legend(handles=handles, loc="upper center", bbox_to_anchor=(0.5, y), ncol=ncol, fontsize=9)


def curves(cur, methods, classes=(ABRUPT, SMOOTH), metrics=("delay_median", "detection", "isolation")):
    """Small multiples of :func:`delay_fa`: one row per metric, one column per fault class × group of
    methods (:func:`groups`), the x axis symlog in % of fault-free runs. Returns the figure."""
    import matplotlib.pyplot as plt
    cols = [(cls, t, g) for cls in classes for t, g in groups(methods)]
    fig, axes = plt.subplots(len(metrics), len(cols), figsize=(3.3 * len(cols), 2.7 * len(metrics) + 0.6),
                             sharex=True, sharey="row", squeeze=False)
    drawn = []
    for j, (cls, title, g) in enumerate(cols):
        for i, metric in enumerate(metrics):
            ax = axes[i, j]
            drawn += delay_fa(ax, cur, cls, g, metric)
            ax.set_xscale("symlog", linthresh=1)
            if i == 0:
                ax.set_title(f"{SHORT.get(cls, cls)}\n{title}", fontsize=10)
            if j == 0:
                ax.set_ylabel(METRIC_LABEL.get(metric, metric))
            if i == len(metrics) - 1:
                ax.set_xlabel("false alarms [% of runs]")
    fig.tight_layout(rect=(0, 0.06, 1, 1))
    legend(fig, list(dict.fromkeys(drawn)), ncol=min(5, max(1, len(set(drawn)))), y=0.05)
    return fig


def _col_label(kind, magnitude) -> str:
    return f"{kind}\n{magnitude:g}" if kind != "failure" else "failure"


def heatmap(by, value: str, methods=None, kinds=None, scale: float = 1.0, fmt: str = "{:.0f}", vmin=0, vmax=100,
            cmap: str = "viridis", na: str = "–", title: str | None = None, log: bool = False, ax=None):
    """An annotated heat map of column ``value`` of :func:`kkl_fdi.benchmark.summarize` ``by`` (grouped by
    method, kind and magnitude): rows the methods, columns the (kind, magnitude) cells, each cell's value
    (× ``scale``, written with ``fmt``; missing as ``na``). ``log``: a logarithmic colour scale (delays).
    Returns the figure."""
    import matplotlib.pyplot as plt
    from matplotlib.colors import LogNorm, Normalize
    b = by if kinds is None else by[by["kind"].isin(list(kinds))]
    order = list(kinds) if kinds is not None else list(dict.fromkeys(b["kind"]))
    p = b.pivot_table(index="method", columns=["kind", "magnitude"], values=value, aggfunc="first", dropna=False)
    have = set(zip(b["kind"], b["magnitude"]))
    cols = sorted((c for c in p.columns if c in have),
                  key=lambda c: (order.index(c[0]) if c[0] in order else len(order), c[1]))
    p = p[cols]
    rows = [m for m in (methods if methods is not None else p.index) if m in p.index]
    M = scale * p.loc[rows].to_numpy(dtype=float)
    if ax is None:
        fig, ax = plt.subplots(figsize=(1.0 + 0.62 * M.shape[1] + 1.6, 0.9 + 0.36 * M.shape[0]))
    else:
        fig = ax.figure
    norm = LogNorm(vmin=vmin, vmax=vmax) if log else Normalize(vmin=vmin, vmax=vmax)
    cm = plt.get_cmap(cmap).with_extremes(bad="#eeeeee")
    im = ax.imshow(np.ma.masked_invalid(np.clip(M, vmin, vmax)), cmap=cm, norm=norm, aspect="auto")
    for i in range(M.shape[0]):
        for j in range(M.shape[1]):
            v = M[i, j]
            txt = na if not np.isfinite(v) else fmt.format(v)
            dark = False
            if np.isfinite(v):
                r, g_, b_, _ = cm(norm(np.clip(v, vmin, vmax)))
                dark = 0.299 * r + 0.587 * g_ + 0.114 * b_ < 0.5
            ax.text(j, i, txt, ha="center", va="center", fontsize=8, color="white" if dark else "black")
    ax.set_xticks(range(len(p.columns)), [_col_label(*c) for c in p.columns], fontsize=8)
    ax.set_yticks(range(len(rows)), rows, fontsize=9)
    ax.tick_params(length=0)
    ax.grid(False)
    for s in ax.spines.values():
        s.set_visible(False)
    if title:
        ax.set_title(title, fontsize=10, loc="left")
    fig.colorbar(im, ax=ax, fraction=0.025, pad=0.01)
    fig.tight_layout()
    return fig


GOAL_NAMES = {"detection": "detection", "isolation": "isolation", "fa_runs": "false alarms", "delay_median": "delay"}


def _missed(text: str) -> str:
    """The goal table's "missed" (column names) in words; "none" when every goal is met."""
    parts = [p.strip() for p in str(text).split(",") if p.strip() and p.strip() != "—"]
    return ", ".join(GOAL_NAMES.get(p, p) for p in parts) or "none"


def goal_tables(goals: pd.DataFrame, methods=None) -> dict:
    """The goal table (:func:`kkl_fdi.benchmark.goal_table`) as three narrow tables, one row per method and
    the classes side by side: ``rates`` (detected and isolated %, false alarms % of runs with its 95 %
    interval), ``delays`` (median and 90th-percentile delay, false alarms per hour) and ``missed`` (the goals
    each method misses). A delay with no detection reads "never"."""
    classes = [c for c in (ABRUPT, SMOOTH) if (goals["class"] == c).any()]
    ms = [m for m in (methods if methods is not None else dict.fromkeys(goals["method"]))
          if (goals["method"] == m).any()]
    g = goals.set_index(["method", "class"])

    def col(cls, name, scale=1.0):
        return [scale * g.loc[(m, cls), name] if (m, cls) in g.index else np.nan for m in ms]
    first = {m: goals[goals["method"] == m].iloc[0] for m in ms}
    rates = {"method": ms}
    delays = {"method": ms}
    missed = {"method": ms}
    for cls in classes:
        k = SHORT[cls]
        rates[f"{k}: detected %"] = col(cls, "detection", 100)
        rates[f"{k}: isolated %"] = col(cls, "isolation", 100)
        delays[f"{k}: median delay"] = col(cls, "delay_median")
        delays[f"{k}: p90 delay"] = col(cls, "delay_p90")
        missed[f"{k}: goals missed"] = [_missed(g.loc[(m, cls), "missed"]) if (m, cls) in g.index else "–"
                                    for m in ms]
    rates["false alarms % of runs"] = [100 * first[m]["fa_runs"] for m in ms]
    rates["its 95 % interval"] = [first[m]["fa_runs_95ci"] for m in ms]
    delays["false alarms / h"] = [first[m]["fa_per_hour"] for m in ms]
    units = {c: "s" for c in delays if "delay" in c}
    return {"rates": table(rates, digits=3, caption="Detection and isolation rates, and false alarms per "
                                                   "fault-free run"),
            "delays": table(delays, digits=3, na="never", units=units,
                            caption="Detection delays (never: no fault of the class detected), and false alarms "
                                    "per hour of fault-free operation"),
            "missed": table(missed, caption="The goals each method misses")}


def _ci(c) -> str:
    return f"[{100 * c[0]:.1f}, {100 * c[1]:.1f}]" if isinstance(c, tuple) and np.isfinite(c[0]) else ""


def _with_ci(v, c) -> str:
    return "–" if not np.isfinite(v) else f"{100 * v:.1f} {_ci(c)}".strip()


def _class_rank(cls) -> int:
    return list(SHORT).index(cls) if cls in SHORT else len(SHORT)


def operating_tables(opc: pd.DataFrame) -> dict:
    """:func:`kkl_fdi.benchmark.operating_points` as one table per target false-alarm rate, whose caption says
    whether the target is resolved: class, method, multiplier, and each rate with its 95 % interval in one
    cell. A method with no point at a target (no multiplier of the sweep reaches it) is left out of that table."""
    out = {}
    for target, o in opc.groupby("target_fa", sort=False):
        o = o[o["multiplier"].notna()]
        o = o.assign(_c=o["class"].map(_class_rank)).sort_values("_c", kind="stable")
        rows = {"class": [SHORT.get(c, c) for c in o["class"]], "method": list(o["method"]),
                "multiplier": list(o["multiplier"]),
                "false alarms %": [_with_ci(v, c) for v, c in zip(o["fa_runs"], o["fa_95ci"])],
                "detected %": [_with_ci(v, c) for v, c in zip(o["detection"], o["detection_95ci"])],
                "isolated %": [_with_ci(v, c) for v, c in zip(o["isolation"], o["isolation_95ci"])],
                "median delay": list(o["delay_median"])}
        res = "resolved" if o["resolved"].astype(bool).all() else (
            "not resolved: below one false alarm in the fault-free runs" if not o["resolved"].astype(bool).any()
            else "resolved for some methods only")
        out[target] = table(rows, digits=3, na={"median delay": "never"}, units={"median delay": "s"},
                            caption=f"Target: at most {100 * target:g} % false alarms per fault-free run ({res}); "
                                    "each rate with its 95 % interval")
    return out


def matched_best(opc: pd.DataFrame, target: float = 0.01, classes=(ABRUPT, SMOOTH), methods=None) -> dict:
    """For each class: the method with the highest detection rate and the one with the highest isolation
    accuracy at the matched false-alarm rate ``target`` (resolved points only; ``methods`` restricts the
    candidates), as {class: {"det": (method, rate), "iso": (method, rate), "delay": (method, delay)}} where
    "delay" is the shortest median delay among the methods detecting at least half the faults. A class
    with no resolved point is left out."""
    o = opc[(opc["target_fa"] == target) & opc["resolved"].astype(bool) & opc["multiplier"].notna()]
    if methods is not None:
        o = o[o["method"].isin(list(methods))]
    out = {}
    for cls in classes:
        c = o[o["class"] == cls].dropna(subset=["detection"])
        if c.empty:
            continue
        d = c.sort_values(["detection", "isolation"], ascending=False).iloc[0]
        i = c.sort_values(["isolation", "detection"], ascending=False).iloc[0]
        fast = c[c["detection"] >= 0.5].dropna(subset=["delay_median"]).sort_values("delay_median")
        out[cls] = {"det": (d["method"], float(d["detection"])), "iso": (i["method"], float(i["isolation"])),
                    "delay": (fast.iloc[0]["method"], float(fast.iloc[0]["delay_median"])) if len(fast) else None}
    return out


SPLIT_CAPTIONS = {"detected": "Detected % of each cell, with its 95 % interval",
                  "delay": "Median delay of the detected faults, with its 95 % interval (never: none detected)",
                  "× ref.": "Time to detection over the reference's (the ceiling's) in the same cell"}


def split_view(view: pd.DataFrame) -> list:
    """:func:`kkl_fdi.benchmark.matched_view` (rows: kind and magnitude; columns: method × field) as one
    narrow table per field (detected, delay, × ref.), the methods side by side."""
    fields = list(dict.fromkeys(f for _, f in view.columns))
    out = []
    for f in fields:
        part = view.loc[:, [c for c in view.columns if c[1] == f]]
        part.columns = [m for m, _ in part.columns]
        out.append(table(part, index=True, caption=SPLIT_CAPTIONS.get(f, f)))
    return out
