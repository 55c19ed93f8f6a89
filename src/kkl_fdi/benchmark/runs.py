"""Running the benchmark: the calibration run, the evaluation of a chunk of records, gathering the
chunks into one result, and the result's artefacts (saved and loaded atomically, checked against the
spec that made them)."""
from __future__ import annotations

import json
import time
from pathlib import Path

import numpy as np
import pandas as pd

from ..artifacts import atomic_write_bytes, atomic_write_json, config_differences, obtain, require
from ..layout import benchmark_results, part_files
from ..utils import default_device
from .grid import BenchmarkSpec, calibration_rows, chunk_rows, scenarios, simulate_records, spec_from_dict
from .rules import METHODS, _model_of, anchor_errors, calibrate, check_models, evaluate_method, sources, statistic


def calibrate_run(system, models: dict, spec: BenchmarkSpec, dt: float, device=None) -> dict:
    """Simulate the ``spec.n_calib`` fault-free calibration records and calibrate every method on them
    (:func:`calibrate`). Returns {'calibration', 'timing'}."""
    need = check_models(system, models, spec)
    dev = default_device(device)
    timing, timing_src = {"simulate": 0.0, "residuals": 0.0, "decide": 0.0}, {}
    t0 = time.perf_counter()
    rows = calibration_rows(spec)
    t, y, x = simulate_records(system, spec, rows, dt, stream=1, n_total=spec.n_calib, device=dev)
    timing["simulate"] += time.perf_counter() - t0
    t0 = time.perf_counter()
    anchor = anchor_errors(models, system, t, y, x, need)     # the hybrid's x0_sd: the KKL's error at its anchor
    if anchor:
        timing_src["anchor"] = time.perf_counter() - t0
    src = _timed_sources(models, system, t, y, spec, need, dev, timing_src, x[:, 0], anchor=anchor, truth=x,
                         onset=np.full(len(rows), np.nan))
    timing["residuals"] = sum(timing_src.values())
    timing["sources"] = timing_src
    timing["n_records"] = int(spec.n_calib)
    cal = calibrate(src, spec.methods, t, spec)
    for m in spec.methods:
        v = METHODS[m][0].split("_", 1)[1]
        if METHODS[m][0].startswith("hy_") and v in anchor:
            cal[m]["anchor"] = anchor[v]
    return {"calibration": cal, "timing": timing, "dt": float(dt)}


def save_hybrid_thresholds(part: dict, spec: BenchmarkSpec, observer_dir) -> Path | None:
    """Write the hybrid's thresholds beside the observer it is anchored on (``thresholds_hybrid.json``,
    :func:`kkl_fdi.thresholds.hybrid_values`) from a calibration run (:func:`calibrate_run`) whose methods
    include ``hybrid-glr``: h_i at multiplier 1 (the largest g^i over the calibration records) and the
    anchor's x0_sd. The front door reads it back (``Detector.from_saved(..., method="hybrid-glr")``).
    None (nothing written) when the run has no ``hybrid-glr``."""
    from ..layout import OBSERVER_CONFIG
    from ..thresholds import hybrid_values, save_thresholds
    from .rules import HYBRID
    c = part["calibration"].get("hybrid-glr")
    if c is None:
        return None
    cfg = json.loads((Path(observer_dir) / OBSERVER_CONFIG).read_text())
    values = hybrid_values(c["D"]["h"], c["anchor"], HYBRID, spec.sigma, spec.n_calib,
                           spec.t_end - max(spec.t_start, HYBRID["start"]))
    return save_thresholds(observer_dir, "hybrid", values, {"observer": cfg, "spec": spec.to_dict()})


def _anchors(cal: dict) -> dict:
    """{variant: x0_sd} of the hybrid methods of a calibration (:func:`calibrate_run`)."""
    return {c["D"]["source"].split("_", 1)[1]: c["anchor"] for c in cal.values() if "anchor" in c}


def evaluate_rows(system, models: dict, spec: BenchmarkSpec, dt: float, cal: dict, rows: pd.DataFrame,
                  n_total: int, device=None, progress: bool = False) -> dict:
    """Decisions of every method on the evaluation records ``rows`` (a subset of :func:`scenarios`,
    of ``n_total`` records in all), in batches of ``spec.chunk``. Returns {'decisions', 'timing'}."""
    need = check_models(system, models, spec)
    dev = default_device(device)
    timing, timing_src = {"simulate": 0.0, "residuals": 0.0, "decide": 0.0}, {}
    decisions = []
    batches = [rows.iloc[i:i + spec.chunk] for i in range(0, len(rows), spec.chunk)]
    if progress:
        from tqdm import tqdm
        batches = tqdm(batches, desc="benchmark")
    n_t = 0
    for part in batches:
        t0 = time.perf_counter()
        t, y, x = simulate_records(system, spec, part, dt, stream=2, n_total=n_total, device=dev)
        timing["simulate"] += time.perf_counter() - t0
        src = _timed_sources(models, system, t, y, spec, need, dev, timing_src, x[:, 0], anchor=_anchors(cal),
                             truth=x, onset=part["onset"].to_numpy(dtype=np.float64))
        start = int(np.argmax(t >= spec.t_start - 1e-12))
        n_t = len(t)
        t0 = time.perf_counter()
        for m in spec.methods:
            D = statistic(src, cal[m], "D", spec, start)
            Iso = D if cal[m]["I"]["source"] == cal[m]["D"]["source"] else statistic(src, cal[m], "I", spec, start)
            dec = evaluate_method(D, Iso, cal[m]["D"]["h"], cal[m]["I"]["h"], t, part, spec)
            dec.insert(0, "method", m)
            for diag in ("restarts", "off_lock"):       # the hybrid banks' per-record diagnostics
                key = f"{cal[m]['D']['source']}:{diag}"
                if key in src:
                    dec[diag] = np.tile(src[key], len(spec.multipliers))
            decisions.append(dec)
        timing["decide"] += time.perf_counter() - t0
    timing["residuals"] = sum(timing_src.values())
    timing["sources"] = timing_src
    timing["n_records"] = int(len(rows))
    timing["samples_per_record"] = int(n_t)
    return {"decisions": pd.concat(decisions, ignore_index=True), "timing": timing}


def gather(spec: BenchmarkSpec, n_y: int, cal_part: dict, parts: list, dt: float) -> dict:
    """One benchmark result from its calibration and its chunks (in any order): the decisions of all
    records, sorted by method, multiplier and run, and the timings summed."""
    rows_all = scenarios(spec, n_y)
    dec = pd.concat([p["decisions"] for p in parts], ignore_index=True)
    order = {m: k for k, m in enumerate(spec.methods)}
    dec = (dec.assign(_m=dec["method"].map(order)).sort_values(["_m", "multiplier", "run"], kind="stable")
           .drop(columns="_m").reset_index(drop=True))
    if sorted(dec["run"].unique()) != sorted(rows_all["run"]):
        raise ValueError("parts: the chunks do not cover the scenario grid exactly once")
    timing = {"simulate": 0.0, "residuals": 0.0, "decide": 0.0, "sources": {}}
    for p in [cal_part] + list(parts):
        for k in ("simulate", "residuals", "decide"):
            timing[k] += p["timing"][k]
        for k, v in p["timing"]["sources"].items():
            timing["sources"][k] = timing["sources"].get(k, 0.0) + v
    timing["n_records"] = int(len(rows_all) + spec.n_calib)
    timing["samples_per_record"] = max(p["timing"].get("samples_per_record", 0) for p in parts)
    timing["jobs"] = len(parts)
    return {"scenarios": rows_all, "decisions": dec.merge(rows_all, on="run"),
            "calibration": cal_part["calibration"], "timing": timing,
            "monitored_s": spec.t_end - spec.t_start, "t_end": spec.t_end, "dt": dt, "spec": spec.to_dict()}


def run_benchmark(system, models: dict, spec: BenchmarkSpec, dt: float, device=None,
                  progress: bool = True, n_jobs: int = 1) -> dict:
    """Calibrate every method on ``spec.n_calib`` fault-free records, then evaluate them on the
    scenario grid, in one process: the same records and decisions as the book's workflow, which runs
    the calibration and each of the ``n_jobs`` chunks (:func:`chunk_rows`) as jobs of their own.
    ``models``: {'paper': KKLObserver, 'geometry': KKLObserver, 'bank': {i: KKLObserver}} as needed by
    ``spec.methods``. Returns {'scenarios', 'decisions', 'calibration', 'timing', ...}."""
    cal = calibrate_run(system, models, spec, dt, device)
    rows_all = scenarios(spec, system.n_y)
    parts = [evaluate_rows(system, models, spec, dt, cal["calibration"], chunk_rows(rows_all, k, n_jobs),
                           len(rows_all), device, progress) for k in range(n_jobs)]
    return gather(spec, system.n_y, cal, parts, dt)


def _timed_sources(models, system, t, y, spec, need, dev, timing_src, x0=None, **extra):
    out = {}
    groups = {}
    for s in sorted(need):     # the sources of one KKL observer come from one pass of it, timed together
        model = _model_of(s)
        own = model in (None, "bank") or s.startswith("hy_")   # a hybrid bank is timed apart from its observer
        groups.setdefault(s if own else model, set()).add(s)
    for key, group in groups.items():
        t0 = time.perf_counter()
        got = sources(models, system, t, y, spec, group, device=dev, x0=x0, **extra)
        timing_src[key] = timing_src.get(key, 0.0) + time.perf_counter() - t0
        for name, a in got.items():     # a NaN statistic never crosses a threshold: a silent "no fault"
            if not np.all(np.isfinite(a)):
                bad = np.argwhere(~np.isfinite(a))[0]
                raise ValueError(f"residual source {name!r}: not finite (record {bad[0]} of the batch, sample "
                                 f"{bad[1]}, sensor {bad[2] + 1}); no method is decided on it")
        out.update(got)
    return out


def _cal_to_json(cal: dict) -> dict:
    return {m: {"rule": c["rule"], **{role: {k: np.asarray(v).tolist() if k != "source" else v
                                             for k, v in c[role].items()} for role in ("D", "I")},
                **({"anchor": list(map(float, c["anchor"]))} if "anchor" in c else {})}
            for m, c in cal.items()}


def _cal_from_json(cal: dict) -> dict:
    return {m: {"rule": c["rule"], **{role: {k: (np.asarray(v, dtype=np.float64) if k != "source" else v)
                                             for k, v in c[role].items()} for role in ("D", "I")},
                **({"anchor": list(c["anchor"])} if "anchor" in c else {})}
            for m, c in cal.items()}


def save_calibration(part: dict, path, spec: BenchmarkSpec) -> None:
    atomic_write_json(path, {"spec": spec.to_dict(), "calibration": _cal_to_json(part["calibration"]),
                             "timing": part["timing"], "dt": part["dt"]})


def load_calibration(path, spec: BenchmarkSpec | None = None) -> dict:
    """The saved calibration; refused when ``spec`` differs from the one it was made for."""
    d = json.loads(require(Path(path), "benchmark calibration").read_text())
    _check_spec(d["spec"], spec, path)
    return {"calibration": _cal_from_json(d["calibration"]), "timing": d["timing"], "dt": d["dt"],
            "spec": spec_from_dict(d["spec"])}


def _check_spec(saved: dict, spec, path) -> None:
    if spec is None:
        return
    bad = config_differences(spec.to_dict(), saved)
    if bad:
        raise ValueError(f"{path}: made for another benchmark specification: " + "; ".join(bad))


def save_part(part: dict, stem, spec: BenchmarkSpec) -> None:
    """One chunk's decisions (``<stem>.csv.gz``) and timing (``<stem>.json``, :func:`kkl_fdi.layout.part_files`),
    each written atomically."""
    csv, js = part_files(stem)
    atomic_write_bytes(csv, _csv_gz(part["decisions"]))
    atomic_write_json(js, {"spec": spec.to_dict(), "timing": part["timing"]})


def _csv_gz(df: pd.DataFrame) -> bytes:
    """A table as gzip-compressed CSV, the same bytes on every run (no time stamp in the gzip header)."""
    import io
    buf = io.BytesIO()
    df.to_csv(buf, index=False, compression={"method": "gzip", "mtime": 0})
    return buf.getvalue()


def load_part(stem, spec: BenchmarkSpec | None = None) -> dict:
    csv, js = part_files(stem)
    meta = json.loads(js.read_text())
    _check_spec(meta["spec"], spec, Path(stem))
    return {"decisions": pd.read_csv(csv), "timing": meta["timing"]}


def save_results(res: dict, directory, label: str) -> dict:
    """Write the decisions (CSV, gzip) and a JSON summary atomically under ``directory`` (a benchmark folder,
    :func:`kkl_fdi.layout.benchmark_results`)."""
    summary, decisions = benchmark_results(label, folder=directory)
    atomic_write_bytes(decisions, _csv_gz(res["decisions"]))
    meta = {"label": label, "timing": res["timing"], "calibration": _cal_to_json(res["calibration"]),
            "monitored_s": res["monitored_s"], "dt": res["dt"], "t_end": res["t_end"], "spec": res.get("spec")}
    atomic_write_json(summary, meta)
    return meta


def load_results(directory, label: str, spec: BenchmarkSpec | None = None) -> dict:
    """The saved result of :func:`save_results` (refused when ``spec`` differs from the saved one)."""
    summary, decisions = benchmark_results(label, folder=directory)
    meta = json.loads(require(summary, "benchmark").read_text())
    _check_spec(meta.get("spec") or {}, spec, summary)
    dec = pd.read_csv(require(decisions, "benchmark"))
    sp = spec_from_dict(meta["spec"])
    return {"decisions": dec, "calibration": _cal_from_json(meta["calibration"]), "timing": meta["timing"],
            "monitored_s": meta["monitored_s"], "dt": meta["dt"], "t_end": meta["t_end"], "spec": meta["spec"],
            "scenarios": dec[dec["multiplier"] == dec["multiplier"].iloc[0]].drop_duplicates("run")[
                ["kind", "sensor", "magnitude", "rep", "onset", "run"]].reset_index(drop=True),
            "spec_obj": sp}


def obtain_results(system, models: dict, spec: BenchmarkSpec, dt: float, directory, label: str,
                   progress: bool = False):
    """(result, how): the saved result of ``label`` under ``directory`` when it was made for exactly
    ``spec`` (``how = "loaded"``), else the benchmark run now and saved (``"ran"``). Inside the book's
    workflow the benchmark's own jobs make it, and a missing or mismatched result raises instead
    (:func:`kkl_fdi.artifacts.obtain`)."""
    summary, decisions = benchmark_results(label, folder=directory)

    def saved_spec():
        if not (summary.exists() and decisions.exists()):
            return None
        return json.loads(summary.read_text()).get("spec") or {}

    def run():
        res = run_benchmark(system, models, spec, dt, progress=progress)
        save_results(res, directory, label)
        return res, "ran"
    return obtain(f"benchmark {label!r}", spec.to_dict(), saved_spec, lambda: (load_results(directory, label, spec),
                  "loaded"), run, maker=f"the job that gathers its chunks (bench_<chain>_{label}_gather)")
