"""Helpers for the book's notebooks."""
from __future__ import annotations

import numpy as np


def glue(name: str, value, display: bool | None = None):
    """``myst_nb.glue`` that stores numpy scalars as plain Python numbers, so that format specs such as
    ``{glue:text}`key:.3f``` work on every glued number (myst-nb cannot format ``np.float64(...)``).

    ``display`` None: a matplotlib figure is displayed too, any other value is not. A reader who runs the
    notebook in JupyterLab, whose MyST extension has no ``glue:figure``, then sees each figure under the
    code that drew it; the book's render hides that copy (``workflow/scripts/render.py``,
    ``fold_cells``), so the page shows the figure once, where its ``glue:figure`` stands."""
    from myst_nb import glue as _glue
    if isinstance(value, np.generic):
        value = value.item()
    if display is None:
        display = is_figure(value)
    return _glue(name, value, display=display)


def is_figure(value) -> bool:
    """Whether ``value`` is a matplotlib figure (without importing matplotlib)."""
    return type(value).__module__.startswith("matplotlib") and hasattr(value, "savefig")


#: Cell tags that make one notebook serve every kind of system: a cell tagged ``phase-network`` is kept
#: only for phase networks (Kuramoto: wrapped errors, two observer variants), one tagged
#: ``general-system`` only for other systems. Untagged cells are kept for both.
KIND_TAGS = {"phase": "phase-network", "general": "general-system"}


def select_cells(src, dst, kind: str):
    """Write notebook ``src`` to ``dst`` without the cells meant for the other kind of system
    (see :data:`KIND_TAGS`). The book build does this before papermill runs a notebook; run a notebook
    in JupyterLab as it is and the cells of both kinds execute (both run for any system)."""
    import nbformat
    if kind not in KIND_TAGS:
        raise ValueError(f"kind: {kind!r}; choose one of {sorted(KIND_TAGS)}")
    drop = {t for k, t in KIND_TAGS.items() if k != kind}
    nb = nbformat.read(str(src), as_version=4)
    nb.cells = [c for c in nb.cells if not drop & set(c.metadata.get("tags", []))]
    nbformat.write(nb, str(dst))
    return dst


def build_records(directory):
    """The build's job records (one JSON per job, written by workflow/scripts/run_job.py when the job
    last ran) as a DataFrame sorted by start time: job, kind, chain, wall_s, cpu_s, threads,
    max_rss_mb, start, end. Empty when there are none (a notebook run outside the build)."""
    import json
    from pathlib import Path

    import pandas as pd
    recs = [json.loads(p.read_text()) for p in sorted(Path(directory).glob("*.json"))]
    cols = ["job", "kind", "chain", "wall_s", "cpu_s", "threads", "max_rss_mb", "start", "end"]
    if not recs:
        return pd.DataFrame(columns=cols)
    return pd.DataFrame(recs)[cols].sort_values("start").reset_index(drop=True)


def build_summary(records) -> dict:
    """Totals of :func:`build_records`: jobs, the span from the first start to the last end, the sum
    of wall and of CPU seconds, and the mean number of busy cores (CPU seconds over the span)."""
    if len(records) == 0:
        return {"jobs": 0, "span_s": float("nan"), "wall_sum_s": float("nan"), "cpu_sum_s": float("nan"),
                "busy_cores": float("nan")}
    span = float(records["end"].max() - records["start"].min())
    cpu = float(records["cpu_s"].sum())
    return {"jobs": int(len(records)), "span_s": span, "wall_sum_s": float(records["wall_s"].sum()),
            "cpu_sum_s": cpu, "busy_cores": cpu / span if span > 0 else float("nan")}


def each(values: dict, fmt: str = "", unit: str = "") -> str:
    """One number per observer as a phrase for the text: ``"0.12 rad (paper) and 0.034 rad (geometry)"``,
    or just ``"0.12 rad"`` when there is one observer, so one sentence reads right for any system.
    ``fmt`` is a format spec (``".3g"``) or a function of the number (``kkl_fdi.book.tables.fmt_value``),
    ``unit`` follows each number (``" rad"``, ``" %"``)."""
    parts = [(fmt(x) if callable(fmt) else f"{float(x):{fmt}}") + unit for x in values.values()]
    if len(parts) == 1:
        return parts[0]
    named = [f"{p} ({k})" for p, k in zip(parts, values)]
    return ", ".join(named[:-1]) + " and " + named[-1]


#: How the text names an observer variant, and what it is in a few words.
VARIANT_WORDS = {"paper": "the paper's recipe", "geometry": "a design for phase networks"}


def observers_phrase(variants, phase_symmetric: bool) -> str:
    """The observers a page trains, as the end of the sentence "This page trains …", for one observer or
    several: ``"two observers, paper (the paper's recipe) and geometry (a design for phase networks)"``, or
    ``"one observer, paper (the paper's recipe): the geometry-aware observer is built on the shift symmetry of
    a phase network, and this system has none"`` on a system that is not a phase network."""
    variants = list(variants)
    named = [f"{v} ({VARIANT_WORDS[v]})" if v in VARIANT_WORDS else v for v in variants]
    if len(named) == 1:
        why = ("" if phase_symmetric or "geometry" in variants else
               ": the geometry-aware observer is built on the shift symmetry of a phase network, and this system "
               "has none")
        return f"one observer, {named[0]}{why}"
    count = {2: "two", 3: "three"}.get(len(named), str(len(named)))
    return f"{count} observers, " + ", ".join(named[:-1]) + " and " + named[-1]


#: The glued value of a part this build leaves out.
NOT_RUN = "not run in this build"


#: The glued value of a method that :func:`kkl_fdi.benchmark.matched_delays` leaves out.
UNMATCHED = ("– (unmatched: no threshold multiplier of the sweep keeps all its fault-free runs free of false "
             "alarms)")


def glue_hybrid(hs, hy, bench, kkl, system=None) -> None:
    """Glue notebook 11's numbers on the hybrid (``hy_*``) from :func:`kkl_fdi.benchmark.hybrid_summary`
    ``hs``, :func:`kkl_fdi.benchmark.matched_delays` ``hy``, the ceiling run's results ``bench``, the best
    KKL method ``kkl`` and the system (its measured coordinates); ``hs`` None: the build leaves the hybrid
    out, and every value says so. The sentences are the page's; only the values are glued."""
    from ..benchmark import HYBRID
    from ..benchmark.report import WITHIN
    keys = ("hy_anchor", "hy_anchor_sd", "hy_start", "hy_monitored", "hy_monitored_all", "hy_ff", "hy_fa_upper",
            "hy_within2", "hy_within12", "hy_kkl", "hy_kkl_within2", "hy_smooth", "hy_smooth_ceiling",
            "hy_smooth_kkl", "hy_abrupt", "hy_abrupt_ceiling", "hy_abrupt_kkl", "hy_healthy", "hy_healthy_kkl",
            "hy_healthy_ceiling", "hy_prior_within2", "hy_prior_off", "hy_off", "hy_restarted", "hy_ff_restarted",
            "hy_restart_kinds", "hy_tight", "hy_settle_p", "hy_settle_max")
    if hs is None:
        for k in keys:
            glue(k, NOT_RUN)
        return
    spec = bench["spec"]
    sd = np.asarray(bench["calibration"]["hybrid-glr"]["anchor"])
    un = [j for j in range(sd.size) if system is None or j not in system.measured]
    fa = hy.drop_duplicates("method")
    h, c, p, k = (hs.get(m, {}) for m in ("hybrid-glr", "ceiling", "hybrid-prior", kkl))

    def rates(e, cls):
        det, iso, n = e.get(cls, (np.nan, np.nan, 0))
        return f"{100 * det:.0f} / {100 * iso:.0f} %" if n else "–"
    unmatched = set(hy.attrs.get("unmatched", ()))
    values = {
        "hy_anchor": f"{HYBRID['t_anchor']:g}", "hy_anchor_sd": f"{sd[un].min():.2f}–{sd[un].max():.2f}",
        "hy_start": f"{HYBRID['start']:g}", "hy_monitored": f"{spec['t_end'] - HYBRID['start']:g}",
        "hy_settle_p": f"{100 * HYBRID['settle_p']:g}", "hy_settle_max": f"{HYBRID['settle_max']:g}",
        "hy_monitored_all": f"{spec['t_end'] - spec['t_start']:g}",
        "hy_ff": int(bench["scenarios"]["kind"].eq("none").sum()),
        "hy_fa_upper": f"{100 * max(ci[1] for ci in fa['fa_95ci']):.0f}",
        "hy_within2": h.get("within2", "–"), "hy_within12": h.get("within12", "–"), "hy_kkl": kkl,
        "hy_kkl_within2": k.get("within2", "–"),
        "hy_smooth": rates(h, "smooth"), "hy_smooth_ceiling": rates(c, "smooth"), "hy_smooth_kkl": rates(k, "smooth"),
        "hy_abrupt": rates(h, "abrupt"), "hy_abrupt_ceiling": rates(c, "abrupt"), "hy_abrupt_kkl": rates(k, "abrupt"),
        "hy_healthy": h.get("healthy", "–"), "hy_healthy_kkl": k.get("healthy", "–"),
        "hy_healthy_ceiling": c.get("healthy", "–"),
        "hy_prior_within2": ("none: it has no operating point without false alarms in the sweep"
                             if "hybrid-prior" in unmatched else p.get("within2", "–")),
        "hy_prior_off": p.get("ff_off_lock", "–"), "hy_off": h.get("ff_off_lock", "–"),
        "hy_restarted": h.get("restarted", "–"), "hy_ff_restarted": h.get("ff_restarted", "–"),
        "hy_restart_kinds": h.get("restart_kinds", "–"), "hy_tight": f"{WITHIN[1]:g}"}
    for m, names in (("hybrid-glr", ("hy_within2", "hy_within12", "hy_smooth", "hy_abrupt", "hy_healthy")),
                     (kkl, ("hy_kkl_within2", "hy_smooth_kkl", "hy_abrupt_kkl", "hy_healthy_kkl"))):
        if m in unmatched:        # say why, rather than a bare dash: the sweep has no point without false alarms
            for key in names:
                values[key] = UNMATCHED
    for key in keys:
        glue(key, values[key])
