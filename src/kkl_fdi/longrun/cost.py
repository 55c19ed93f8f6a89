"""What the long-run thresholds cost on the benchmark's records, and what a start of the observer asks of them.

:func:`cost_of_thresholds` decides the benchmark's records (:mod:`kkl_fdi.benchmark`) with each threshold
setting (the 30-s calibration, the daily ones, the CUSUM on r_i) and keeps each record's first alarm. Each
of the benchmark's fault-free calibration records is a start of the observer, a regime that long operation
visits only once: :func:`start_maxima` measures the CUSUM statistics there, and :func:`with_start` raises
the daily h_i to them (the benchmark's own rule for its thresholds).
"""
from __future__ import annotations

import numpy as np

from .alarms import count_cusum_events
from .extremes import chosen_g


def cost_of_thresholds(obs, settings: dict, sigma: float = 0.02, n_seeds: int = 8, n_fault_free: int = 300,
                       seed: int = 0, cusum_settings: dict | None = None) -> tuple:
    """Decisions of the paper rule with each threshold setting ``{label: (tau, r_delta)}`` on records of the
    benchmark's scenario grid at noise ``sigma`` (:mod:`kkl_fdi.benchmark`, its default grid and seeds:
    the first ``n_seeds`` seeds of every cell and the first ``n_fault_free`` fault-free records are the
    benchmark page's own records). ``cusum_settings`` ({label: {'mu', 'sd', 'drift', 'h'}}) adds CUSUM
    detectors on r_i (a per-sensor ``drift`` allowed). Returns (decisions, monitored seconds per record); the
    decisions carry ``first_alarm``, the time of each record's first detection alarm (NaN for none), which
    shows when a fault-free record's false alarm came: a record is a start of the observer."""
    import pandas as pd

    from .. import benchmark as bm
    spec = bm.BenchmarkSpec(sigma=sigma, methods=["geometry"], multipliers=[1.0], seed=seed).validate(obs.system.n_y)
    rows_all = bm.scenarios(spec, obs.system.n_y)
    keep = np.where(rows_all["kind"] == "none", rows_all["rep"] < n_fault_free, rows_all["rep"] < n_seeds)
    rows = rows_all[keep]
    out = []
    for part, t, src in _geometry_records(obs, spec, rows, 2, len(rows_all), {"r_geometry", "dr_geometry"}):
        for label, (tau, r_delta) in settings.items():
            hI = np.full(obs.system.n_y, float(r_delta))
            dec = bm.evaluate_method(src["r_geometry"], src["dr_geometry"], np.asarray(tau, float), hI, t, part, spec)
            dec.insert(0, "method", label)
            out.append(dec.assign(first_alarm=_first_alarm(src["r_geometry"], np.asarray(tau, float), t, spec.t_start)))
        start = int(np.argmax(t >= spec.t_start - 1e-12))
        for label, c in (cusum_settings or {}).items():
            g = bm.cusum(src["r_geometry"], c["mu"], c["sd"], np.asarray(c["drift"], float), start)
            h = np.asarray(c["h"], float)
            dec = bm.evaluate_method(g, g, h, h, t, part, spec)
            dec.insert(0, "method", label)
            out.append(dec.assign(first_alarm=_first_alarm(g, h, t, spec.t_start)))
    dec = pd.concat(out, ignore_index=True).merge(rows_all, on="run")
    return bm.with_classes(dec), spec.t_end - spec.t_start


def _geometry_records(obs, spec, rows, stream: int, n_total: int, need: set):
    """The benchmark's records ``rows`` (of ``n_total`` in its ``stream``), in batches of ``spec.chunk``,
    with the geometry observer's residual sources ``need``: yields (rows of the batch, t, sources)."""
    from .. import benchmark as bm
    dt = float(obs.meta["dt"])
    for i in range(0, len(rows), spec.chunk):
        part = rows.iloc[i:i + spec.chunk]
        t, y, _ = bm.simulate_records(obs.system, spec, part, dt, stream=stream, n_total=n_total)
        yield part, t, bm.sources({"geometry": obs}, obs.system, t, y, spec, need)


def start_maxima(obs, cusum: dict, bench_spec: dict) -> np.ndarray:
    """The largest CUSUM statistic g_i from t_start on, per fault-free calibration record of a benchmark run
    (its ``spec``, the records its own thresholds are calibrated on, seeds apart from its evaluation
    records and from the long records): (n_calib, n_y). Each record is a start of the observer, from a
    point of the initial-condition box, a regime that long operation visits only once."""
    from .. import benchmark as bm
    spec = bm.BenchmarkSpec.from_parameters(bench_spec).validate(obs.system.n_y)
    out = []
    for _, t, src in _geometry_records(obs, spec, bm.calibration_rows(spec), 1, spec.n_calib, {"r_geometry"}):
        start = int(np.argmax(t >= spec.t_start - 1e-12))
        g = bm.cusum(src["r_geometry"], cusum["mu"], cusum["sd"], np.asarray(cusum["drift"], float), start)
        out.append(g[:, start:].max(axis=1))
    return np.concatenate(out)


def with_start(cu: dict, maxima: np.ndarray, evalp: dict) -> dict:
    """The CUSUM calibration ``cu`` (of :func:`summarize`) with each h_i raised to at least the largest g_i
    over the starts ``maxima`` (:func:`start_maxima`; the benchmark's own rule for its thresholds), so that
    a start raises no more false alarms than the benchmark's calibrated rate; the daily fit's h_i and the
    starts' are kept beside, and the validation is counted again with the raised h_i."""
    m = np.asarray(maxima, dtype=np.float64).max(axis=0)
    ch = cu.get("drift_choice")
    ge = chosen_g(evalp, ch["index"]) if ch is not None else None
    cal, val = {}, {}
    for k, c in cu["calibration"].items():
        h = np.maximum(np.asarray(c["h"], dtype=np.float64), m)
        cal[k] = {**c, "h": h.tolist(), "h_daily": list(c["h"]), "h_start": m.tolist()}
        val[k] = count_cusum_events(evalp, h, ge)
    return {**cu, "calibration": cal, "validation": val, "starts": {"records": int(len(maxima)),
                                                                      "largest": m.tolist()}}


def _first_alarm(D: np.ndarray, h: np.ndarray, t: np.ndarray, t_start: float) -> np.ndarray:
    """Per record of (B, T, n_y) statistics: the time of the first sample from t_start on where some
    D_i > h_i (the benchmark's detection rule), NaN where there is none."""
    hit = ((D / h).max(-1) > 1.0) & (t >= t_start - 1e-12)[None]
    return np.where(hit.any(axis=1), t[np.argmax(hit, axis=1)], np.nan)

