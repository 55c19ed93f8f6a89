"""The benchmark's summaries: detection, isolation, delays and false alarms per method and class;
delay versus false-alarm curves; the goals; operating points at matched false-alarm rates with Wilson
intervals; confusion matrices."""
from __future__ import annotations

import numpy as np
import pandas as pd

from .grid import ABRUPT, FIELD, SMOOTH, fault_class
from .rules import METHODS, _model_of


def confusion_matrix(true_sensor, isolated, n_y: int) -> pd.DataFrame:
    """Counts of true sensor (rows 1..n_y) × isolated sensor (columns 1..n_y, then 'none'); an isolated
    value of 0 (or None/NaN) means no sensor was isolated."""
    cols = [str(i) for i in range(1, n_y + 1)] + ["none"]
    M = pd.DataFrame(0, index=[str(i) for i in range(1, n_y + 1)], columns=cols)
    for s, k in zip(true_sensor, isolated):
        s = int(s)
        if not 1 <= s <= n_y:
            raise ValueError(f"true_sensor: must lie in 1..{n_y}, got {s}")
        key = "none" if k is None or (isinstance(k, float) and np.isnan(k)) or int(k) == 0 else str(int(k))
        if key not in cols:
            raise ValueError(f"isolated: must lie in 0..{n_y}, got {k}")
        M.loc[str(s), key] += 1
    M.index.name, M.columns.name = "true sensor", "isolated"
    return M


def summarize(dec: pd.DataFrame, monitored_s: float, by=("method",), multiplier: float = 1.0) -> pd.DataFrame:
    """Detection rate, isolation accuracy, delays and false alarms at one threshold multiplier.

    Rates are fractions of the faulty runs of each group; false alarms come from the fault-free runs
    of each method (the same for every group of that method); ``monitored_s`` is the monitored time of
    one run (t_end − t_start), for the rate per hour."""
    d = dec[dec["multiplier"] == multiplier]
    faulty = d[d["kind"] != "none"].copy()
    free = d[d["kind"] == "none"]
    fa = free.groupby("method").apply(
        lambda g: pd.Series({"fa_runs": g["fa"].mean(), "fa_per_hour": g["episodes"].sum() / (
            len(g) * monitored_s / 3600.0)}), include_groups=False)
    g = faulty.groupby(list(by))
    res = g.apply(lambda x: pd.Series({
        "runs": len(x),
        "detection": x["detected"].mean(),
        "isolation": (x["isolated"] == x["sensor"]).mean(),
        "no_isolation": (x["isolated"] == 0).mean(),
        "delay_median": x["delay"].median(),
        "delay_p90": x["delay"].quantile(0.9),
        "iso_delay_median": x.loc[x["isolated"] == x["sensor"], "iso_delay"].median(),
        "pre_alarm": x["pre_alarm"].mean()}), include_groups=False).reset_index()
    return res.merge(fa.reset_index(), on="method", how="left")


def with_classes(dec: pd.DataFrame) -> pd.DataFrame:
    dec = dec.copy()
    dec["class"] = dec.apply(fault_class, axis=1)
    return dec


def curve(dec: pd.DataFrame, group: str | None = None) -> pd.DataFrame:
    """Delay versus false alarms along the threshold multiplier, per method (and ``group``)."""
    free = dec[dec["kind"] == "none"].groupby(["method", "multiplier"])["fa"].mean().rename("fa_runs")
    faulty = dec[dec["kind"] != "none"]
    keys = ["method", "multiplier"] + ([group] if group else [])
    det = (faulty.assign(ok=faulty["isolated"] == faulty["sensor"]).groupby(keys)
           .agg(detection=("detected", "mean"), delay_median=("delay", "median"), isolation=("ok", "mean")))
    return det.reset_index().merge(free.reset_index(), on=["method", "multiplier"])


#: The goals of the benchmark issue at the paper's noise level (fractions and seconds).
GOALS = {ABRUPT: {"detection": 0.99, "isolation": 0.95, "delay_median": 0.1, "fa_runs": 0.01},
         SMOOTH: {"detection": 0.90, "isolation": 0.80, "delay_median": None, "fa_runs": 0.01}}


def wilson(k: float, n: float, z: float = 1.96) -> tuple[float, float]:
    """Wilson score interval (95 % by default) for k successes in n trials."""
    if n <= 0:
        return (np.nan, np.nan)
    p = k / n
    den = 1 + z * z / n
    mid = (p + z * z / (2 * n)) / den
    half = z * np.sqrt(p * (1 - p) / n + z * z / (4 * n * n)) / den
    return (max(0.0, mid - half), min(1.0, mid + half))


def goal_table(dec: pd.DataFrame, monitored_s: float, multiplier: float = 1.0) -> pd.DataFrame:
    """Per method and fault class: the measured detection, isolation, median delay and false-alarm
    rate, the goals missed, and a 95 % (Wilson) interval for the false-alarm rate, which rests on
    the fault-free runs only."""
    n_free = dec[(dec["kind"] == "none") & (dec["multiplier"] == multiplier)].groupby("method").size()
    s = summarize(dec, monitored_s, by=("method", "class"), multiplier=multiplier)
    s = s[s["class"].isin(list(GOALS))]
    rows = []
    for _, r in s.iterrows():
        g = GOALS[r["class"]]
        met = {"detection": r["detection"] >= g["detection"], "isolation": r["isolation"] >= g["isolation"],
               "fa_runs": r["fa_runs"] <= g["fa_runs"]}
        if g["delay_median"] is not None:
            met["delay_median"] = bool(r["delay_median"] <= g["delay_median"])
        rows.append({"method": r["method"], "class": r["class"], "runs": int(r["runs"]),
                     "detection": r["detection"], "isolation": r["isolation"],
                     "delay_median": r["delay_median"], "delay_p90": r["delay_p90"],
                     "fa_runs": r["fa_runs"],
                     "fa_runs_95ci": "[{:.1f}, {:.1f}] %".format(*(100 * v for v in wilson(
                         r["fa_runs"] * n_free.get(r["method"], 0), n_free.get(r["method"], 0)))),
                     "fa_per_hour": r["fa_per_hour"],
                     "goals_met": all(met.values()),
                     "missed": ", ".join(k for k, v in met.items() if not v) or "—"})
    return pd.DataFrame(rows)


def operating_points(dec: pd.DataFrame, targets=(0.01, 0.001), classes=None) -> pd.DataFrame:
    """Each method at matched false-alarm rates, the way diagnosis competitions report (DXC; Kurtoglu
    et al. 2009): for every target rate, the smallest threshold multiplier of the sweep whose
    false-alarm rate on the fault-free evaluation runs is at most the target, and there the detection
    rate, isolation accuracy and median delay per fault class, with 95 % Wilson intervals.

    The operating point is chosen on the evaluation runs themselves (a point of the operating
    characteristic, not a calibration). A target below 1/n of the n fault-free runs cannot be told apart
    from zero: ``resolved`` is False there, and the point is the one with no false alarm at all, whose
    rate the Wilson interval only bounds."""
    classes = list(classes) if classes is not None else [c for c in (ABRUPT, SMOOTH, FIELD)
                                                         if (dec.get("class") == c).any()]
    free = dec[dec["kind"] == "none"].groupby(["method", "multiplier"])["fa"].agg(["sum", "count"])
    rows = []
    for m in dict.fromkeys(dec["method"]):
        f = free.loc[m].sort_index()
        n_ff = int(f["count"].iloc[0])
        for target in targets:
            ok = f[f["sum"] / f["count"] <= target + 1e-12]
            if ok.empty:
                rows.append({"method": m, "target_fa": target, "multiplier": np.nan, "resolved": False})
                continue
            mult = float(ok.index.min())
            k_fa = int(ok.loc[mult, "sum"])
            d = dec[(dec["method"] == m) & (dec["multiplier"] == mult) & (dec["kind"] != "none")]
            for cls in classes:
                g = d[d["class"] == cls]
                n, k_d, k_i = len(g), int(g["detected"].sum()), int((g["isolated"] == g["sensor"]).sum())
                rows.append({"method": m, "target_fa": target, "multiplier": mult, "resolved": target * n_ff >= 1,
                             "fa_runs": k_fa / n_ff, "fa_95ci": wilson(k_fa, n_ff), "class": cls, "runs": n,
                             "detection": k_d / n if n else np.nan, "detection_95ci": wilson(k_d, n),
                             "isolation": k_i / n if n else np.nan, "isolation_95ci": wilson(k_i, n),
                             "delay_median": g["delay"].median()})
    return pd.DataFrame(rows)


def best_method(goals: pd.DataFrame, cls: str) -> str:
    """The method of class ``cls`` that meets the false-alarm goal and has the highest isolation
    accuracy (then detection); if none meets it, the one with the fewest false alarms."""
    g = goals[goals["class"] == cls]
    ok = g[g["fa_runs"] <= GOALS[cls]["fa_runs"]]
    pool = ok if len(ok) else g.nsmallest(1, "fa_runs")
    return str(pool.sort_values(["isolation", "detection"], ascending=False).iloc[0]["method"])


def drop_smallest(dec: pd.DataFrame) -> pd.DataFrame:
    """The decisions without the smallest magnitude of each fault kind that has several (failures and
    fault-free runs are kept): how the classes fare once the faults are not at the noise floor."""
    mags = dec[dec["kind"] != "none"].groupby("kind")["magnitude"].agg(["min", "nunique"])
    small = dec["kind"].map(lambda k: mags.loc[k, "min"] if k in mags.index and mags.loc[k, "nunique"] > 1
                            else -np.inf)
    return dec[(dec["kind"] == "none") | (dec["magnitude"].abs() > small)]


def shortfalls(dec: pd.DataFrame, monitored_s: float, method: str, cls: str) -> pd.DataFrame:
    """For one method and fault class: the (kind, magnitude) cells below the class's detection or
    isolation goal, with their rates (the "why" behind a missed goal)."""
    g = GOALS[cls]
    by = summarize(dec[dec["class"].eq(cls) | dec["kind"].eq("none")], monitored_s,
                   by=("method", "kind", "magnitude"))
    by = by[by["method"] == method]
    bad = by[(by["detection"] < g["detection"]) | (by["isolation"] < g["isolation"])]
    return bad[["kind", "magnitude", "runs", "detection", "isolation", "delay_median"]].reset_index(drop=True)


def confusion_grid(dec: pd.DataFrame, methods, n_y: int, plot, ncol: int = 4):
    """One confusion matrix (true sensor × isolated sensor, :func:`confusion_matrix`) per method of the
    faulty decisions ``dec``, each drawn by ``plot(ax, matrix, method)`` (the book passes
    :func:`kkl_fdi.book.plotting.confusion`; this module does not import the plotting module, so that an edit of
    it does not rerun the benchmark) on a grid of ``ncol`` columns; the unused axes are switched off.
    Returns the figure."""
    import matplotlib.pyplot as plt
    methods = list(methods)
    nrow = int(np.ceil(len(methods) / ncol))
    fig, axes = plt.subplots(nrow, ncol, figsize=(3.2 * ncol, 2.9 * nrow), squeeze=False)
    for ax, m in zip(axes.flat, methods):
        g = dec[dec["method"] == m]
        plot(ax, confusion_matrix(g["sensor"], g["isolated"], n_y), m)
    for ax in list(axes.flat)[len(methods):]:
        ax.axis("off")
    fig.tight_layout()
    return fig


#: The methods that know the true model (the UKFs: their sources need no trained model); the others learn it.
#: The bank started from the prior (``hybrid-prior``) knows the model too, but it is the hybrid's
#: comparison row, not a candidate for the ceiling of :func:`against_ceiling`.
MODEL_BASED = tuple(m for m in METHODS if all(_model_of(s) is None for s in METHODS[m][:2])
                    and m != "hybrid-prior")


def time_to_detection(delays, detected) -> float:
    """The median time to detection with a missed fault counted as never detected (+∞): finite only when
    at least half of the faults are detected, so a method that catches a few faults quickly is not
    credited with a short delay."""
    d = np.where(np.asarray(detected, bool), np.asarray(delays, dtype=np.float64), np.inf)
    return float(np.median(d)) if d.size else np.nan


def against_ceiling(dec: pd.DataFrame, kkl: str, multiplier: float = 1.0, factor: float = 2.0,
                    resolution: float = 0.0) -> pd.DataFrame:
    """Per fault kind: the KKL method ``kkl`` against the ceiling, the best method that knows the true model
    (:data:`MODEL_BASED`: the one with the shortest :func:`time_to_detection` of that kind), on the same
    records at one threshold multiplier. Columns: detection rates, median delays of the detected faults,
    times to detection (misses as never), their ratio, and ``within`` (the KKL method's time is at most
    ``factor`` × the ceiling's, the ceiling's taken as at least ``resolution``, one sample spacing: a delay
    is counted in samples, so an alarm at the onset's own sample would make any factor of 0 unreachable;
    False when the KKL method's time is infinite and the ceiling's is not; None when both are)."""
    d = dec[(dec["multiplier"] == multiplier) & (dec["kind"] != "none")]
    methods = set(d["method"])
    if kkl not in methods:
        raise ValueError(f"kkl: method {kkl!r} is not in the decisions ({sorted(methods)})")
    ref = [m for m in MODEL_BASED if m in methods]
    if not ref:
        raise ValueError(f"dec: no method that knows the true model ({MODEL_BASED}) is in the decisions")
    rows = []
    for kind, g in d.groupby("kind", sort=False):
        ttd = {m: time_to_detection(x["delay"], x["detected"]) for m, x in g.groupby("method")}
        best = min(ref, key=lambda m: (ttd[m], m))
        k, c = g[g["method"] == kkl], g[g["method"] == best]
        tk, tc = ttd[kkl], ttd[best]
        ratio = tk / tc if np.isfinite(tk) and np.isfinite(tc) and tc > 0 else (
            np.inf if np.isfinite(tc) else np.nan)
        rows.append({"kind": kind, "runs": len(k), "ceiling method": best,
                     "kkl detection": k["detected"].mean(), "ceiling detection": c["detected"].mean(),
                     "kkl delay (detected)": k["delay"].median(), "ceiling delay (detected)": c["delay"].median(),
                     "kkl time to detection": tk, "ceiling time to detection": tc, "ratio": ratio,
                     "within": bool(tk <= factor * max(tc, resolution)) if np.isfinite(tc) else None})
    return pd.DataFrame(rows)


def median_interval(x, level: float = 0.95, n_boot: int = 2000, seed: int = 0) -> tuple[float, float]:
    """A percentile-bootstrap interval (``level``) for the median of ``x`` (NaN dropped; (NaN, NaN) when
    fewer than 2 values remain). Seeded: the same data give the same interval."""
    x = np.asarray(x, dtype=np.float64)
    x = x[np.isfinite(x)]
    if x.size < 2:
        return (np.nan, np.nan)
    rng = np.random.default_rng(seed)
    med = np.median(x[rng.integers(0, x.size, (n_boot, x.size))], axis=1)
    a = (1.0 - level) / 2.0
    return (float(np.quantile(med, a)), float(np.quantile(med, 1.0 - a)))


def matched_delays(dec: pd.DataFrame, methods, target_fa: float = 0.0, reference: str = "ceiling",
                   level: float = 0.95, resolution: float = 0.0) -> pd.DataFrame:
    """The methods at a matched false-alarm rate, per fault kind and magnitude, with intervals (the
    comparison of issue 24, item 5).

    Each method is taken at its operating point for ``target_fa`` (:func:`operating_points`: the
    smallest threshold multiplier of the sweep with at most that fraction of the fault-free evaluation
    runs alarming). There, per cell: the runs, detection rate with its Wilson interval, the median delay
    of the detected faults with a bootstrap interval (:func:`median_interval`), the isolation accuracy,
    the records in which a healthy sensor is isolated, the time to detection (:func:`time_to_detection`:
    misses count as never), and ``ratio``, that time over ``reference``'s in the same cell (both at their
    own operating points, both taken as at least ``resolution``, one sample spacing, as in
    :func:`against_ceiling`; +∞ when only the reference's is finite, NaN when neither is). A method with
    no multiplier that meets the target is left out, and listed in the frame's ``attrs['unmatched']``."""
    d = dec.copy()
    if "class" not in d:
        d = with_classes(d)
    methods = [m for m in methods if m in set(d["method"])]
    pts = operating_points(d[d["method"].isin(methods)], targets=(target_fa,))
    mult, unmatched = {}, []
    for m in methods:
        p = pts[pts["method"] == m]
        if p.empty or not np.isfinite(p["multiplier"].iloc[0]):
            unmatched.append(m)
        else:
            mult[m] = float(p["multiplier"].iloc[0])
    rows = []
    for m, k in mult.items():
        x = d[(d["method"] == m) & (d["multiplier"] == k)]
        free = x[x["kind"] == "none"]
        for (kind, mag), g in x[x["kind"] != "none"].groupby(["kind", "magnitude"], sort=False):
            det = g[g["detected"]]
            n, k_d = len(g), len(det)
            rows.append({"method": m, "multiplier": k, "fa_runs": free["fa"].mean(),
                         "fa_95ci": wilson(int(free["fa"].sum()), len(free)), "kind": kind, "magnitude": mag,
                         "runs": n, "detection": k_d / n, "detection_95ci": wilson(k_d, n),
                         "delay_median": det["delay"].median() if k_d else np.nan,
                         "delay_95ci": median_interval(det["delay"], level),
                         "isolation": float((g["isolated"] == g["sensor"]).mean()),
                         "healthy_isolated": int(((g["isolated"] != g["sensor"]) & (g["isolated"] > 0)).sum()),
                         "time_to_detection": time_to_detection(g["delay"], g["detected"])})
    out = pd.DataFrame(rows)
    if len(out) and reference in mult:
        ref = out[out["method"] == reference].set_index(["kind", "magnitude"])["time_to_detection"]

        def ratio(r):
            tr = ref.get((r["kind"], r["magnitude"]), np.nan)
            tm = r["time_to_detection"]
            if not np.isfinite(tr):
                return np.nan
            return max(tm, resolution) / max(tr, resolution, 1e-12) if np.isfinite(tm) else np.inf
        out["ratio"] = [ratio(r) for _, r in out.iterrows()]
    out.attrs["unmatched"] = unmatched
    return out


def lock_table(dec: pd.DataFrame) -> pd.DataFrame:
    """Per method with the hybrid banks' diagnostics (``restarts``, ``off_lock`` columns of the decisions):
    on the fault-free runs and on the faulty runs before their onset, the records whose bank restarted,
    the restarts in all, and the records whose nominal filter was off lock (more than
    :data:`kkl_fdi.hybrid.OFF_LOCK` off the truth on an unmeasured coordinate after the CUSUM's start)."""
    if "restarts" not in dec:
        return pd.DataFrame()
    d = dec[(dec["multiplier"] == dec["multiplier"].iloc[0]) & dec["restarts"].notna()]
    rows = []
    for m, g in d.groupby("method", sort=False):
        free = g[g["kind"] == "none"]
        rows.append({"method": m, "records": len(g), "fault-free records": len(free),
                     "records restarted": int((g["restarts"] > 0).sum()), "restarts": int(g["restarts"].sum()),
                     "fault-free records restarted": int((free["restarts"] > 0).sum()),
                     "fault-free off lock": int(free["off_lock"].sum()),
                     "off lock (all, before onset)": int(g["off_lock"].sum())})
    return pd.DataFrame(rows)


def matched_view(hy: pd.DataFrame) -> pd.DataFrame:
    """:func:`matched_delays` as a page shows it: one row per fault kind and magnitude, per method the
    detection rate and the median delay with their 95 % intervals and the ratio to the reference (left out
    for the reference itself), as text ("never" where nothing was detected)."""
    def pct(p, ci):
        return f"{100 * p:.0f} % [{100 * ci[0]:.0f}–{100 * ci[1]:.0f}]"

    def sec(d, ci):
        if not np.isfinite(d):
            return "never"
        return f"{d:.2f} s" + (f" [{ci[0]:.2f}–{ci[1]:.2f}]" if np.all(np.isfinite(ci)) else "")

    def rat(x):
        return "–" if not np.isfinite(x) and not np.isinf(x) else ("∞" if np.isinf(x) else f"{x:.1f}×")
    cols = {}
    for m, g in hy.groupby("method", sort=False):
        g = g.set_index(["kind", "magnitude"])
        cols[(m, "detected")] = [pct(r["detection"], r["detection_95ci"]) for _, r in g.iterrows()]
        cols[(m, "delay")] = [sec(r["delay_median"], r["delay_95ci"]) for _, r in g.iterrows()]
        if "ratio" in g and not np.allclose(g["ratio"].fillna(1.0), 1.0):   # the reference's own is 1 throughout
            cols[(m, "× ref.")] = [rat(x) for x in g["ratio"]]
        index = g.index
    out = pd.DataFrame(cols, index=index)
    out.columns = pd.MultiIndex.from_tuples(out.columns)
    return out


#: The factors of the ceiling's time to detection that issue 24's goals name (≤ 2× on every kind, ≤ 1.2× on most).
WITHIN = (2.0, 1.2)


def hybrid_summary(hy: pd.DataFrame, dec: pd.DataFrame, hybrid: str = "hybrid-glr", kkl: str | None = None,
                   prior: str = "hybrid-prior") -> dict:
    """The numbers a page states about the hybrid (issue 24's goals), from :func:`matched_delays` ``hy``
    (reference: the ceiling) and the decisions ``dec``: per method of ``hy``, ``within2``/``within12``
    ("k of n": the cells where the ceiling's time to detection is finite and the method's is at most 2× or
    1.2× it); ``smooth``/``abrupt``: detection and isolation of those classes at the matched operating
    point; ``healthy``: faulty records in which a healthy sensor is isolated, of the detected ones; and
    for the banks (:func:`lock_table`): records restarted (all, fault-free), fault-free records off lock, and
    ``restart_kinds``, the fault kinds on more than half of whose records the bank restarted."""
    d = dec if "class" in dec else with_classes(dec)
    out = {}
    for m, g in hy.groupby("method", sort=False):
        r = g["ratio"] if "ratio" in g else pd.Series(dtype=float)
        ok = r.notna()
        k = float(g["multiplier"].iloc[0])
        x = d[(d["method"] == m) & (d["multiplier"] == k) & (d["kind"] != "none")]
        det = x[x["detected"]]
        e = {"within2": f"{int((r[ok] <= WITHIN[0] + 1e-9).sum())} of {int(ok.sum())}",
             "within12": f"{int((r[ok] <= WITHIN[1] + 1e-9).sum())} of {int(ok.sum())}",
             "healthy": f"{int(((det['isolated'] != det['sensor']) & (det['isolated'] > 0)).sum())} of {len(det)}",
             "multiplier": k}
        for cls, name in ((SMOOTH, "smooth"), (ABRUPT, "abrupt")):
            c = x[x["class"] == cls]
            e[name] = (float(c["detected"].mean()) if len(c) else np.nan,
                       float((c["isolated"] == c["sensor"]).mean()) if len(c) else np.nan, len(c))
        out[m] = e
    lt = lock_table(d)
    if "restarts" in d:
        x = d[(d["multiplier"] == d["multiplier"].iloc[0]) & d["restarts"].notna()]
        for m, g in x.groupby("method"):
            share = g.groupby("kind", sort=False)["restarts"].apply(lambda r: (r > 0).mean())
            out.setdefault(m, {})["restart_kinds"] = ", ".join(share.index[share > 0.5]) or "none"
    for _, r in lt.iterrows():
        out.setdefault(r["method"], {}).update(
            restarted=f"{r['records restarted']} of {r['records']}",
            ff_restarted=f"{r['fault-free records restarted']} of {r['fault-free records']}",
            ff_off_lock=f"{r['fault-free off lock']} of {r['fault-free records']}")
    return out
