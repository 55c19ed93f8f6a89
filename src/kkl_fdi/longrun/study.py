"""The study's files: the saved long records, the summary, the cost table and the daily thresholds.

Under ``longrun/`` of an artefact folder (:mod:`kkl_fdi.layout`): ``<part>.npz|.json``, the records of the
calibration and the validation part (:func:`save_part`, :func:`load_part`); ``summary.json`` and
``cost.csv.gz``, written with ``thresholds_daily.json`` beside the observer by :func:`gather`
(:func:`summarize` of the parts, the cost on the benchmark's records, the default method). :func:`obtain`
loads the study when it was saved for these settings and this observer, else computes it.
"""
from __future__ import annotations

import gzip
import hashlib
import io
import json
import time
from pathlib import Path

import numpy as np

from ..artifacts import atomic_write_bytes, atomic_write_json, require, sha256_file
from ..artifacts import obtain as obtain_artifact
from ..layout import benchmark_dir, longrun_cost_path, longrun_dir, longrun_part_stem, longrun_summary_path
from ..thresholds import daily_values, save_thresholds, short_thresholds, target_key
from .alarms import count_cusum_events, count_events
from .choice import choose_method, setting_label
from .cost import cost_of_thresholds, start_maxima, with_start
from .extremes import calibrate, calibrate_cusum, choose_drift, chosen_g
from .records import LongRunSpec, run_parts

ARRAYS = ("r_max", "dr_max", "t_bin", "t_block", "err_rmse", "err_max", "drift")


def part_stem(root, part: str) -> Path:
    """``longrun/<part>`` under ``root`` (:func:`kkl_fdi.layout.longrun_part_stem`), the stem of a saved part."""
    return longrun_part_stem(part, root)


def save_part(part: dict, stem, spec: LongRunSpec, observer: dict) -> None:
    """``<stem>.npz`` (the arrays) and then ``<stem>.json`` (spec, observer, grid, timing), each written
    atomically; :func:`load_part` refuses a pair that does not belong together."""
    stem = Path(stem)
    buf = io.BytesIO()
    np.savez_compressed(buf, **{k: part[k] for k in ARRAYS + ("g_max", "g_nu_max") if k in part})
    blob = buf.getvalue()
    atomic_write_bytes(stem.with_suffix(".npz"), blob)
    meta = {k: part.get(k) for k in ("part", "timing", "grid", "dt", "cusum")}
    atomic_write_json(stem.with_suffix(".json"), {**meta, "spec": spec.to_dict(), "observer": observer,
                                                  "npz_sha256": hashlib.sha256(blob).hexdigest()})


def load_part(stem, spec: LongRunSpec | None = None, observer: dict | None = None) -> dict:
    """The saved part ``<stem>`` (:func:`save_part`): its metadata and arrays; refused when the arrays are not
    the ones its metadata was saved with, or (``spec``, ``observer``) when made with other settings or weights."""
    stem = Path(stem)
    meta = json.loads(require(stem.with_suffix(".json"), "long-run part").read_text())
    npz = require(stem.with_suffix(".npz"), "long-run part")
    if sha256_file(npz) != meta["npz_sha256"]:
        raise ValueError(f"long-run part {npz}: not the file {stem.with_suffix('.json').name} was saved with")
    if spec is not None and meta["spec"] != spec.to_dict():
        raise ValueError(f"long-run part {stem}: made with other settings; rerun it")
    if observer is not None and meta["observer"].get("weights_sha256") != observer.get("weights_sha256"):
        raise ValueError(f"long-run part {stem}: made with another observer; rerun it")
    with np.load(npz) as z:
        arrays = {k: z[k] for k in ARRAYS + ("g_max", "g_nu_max") if k in z.files}
    return {**meta, **arrays}


def summarize(calib: dict, evalp: dict, spec: LongRunSpec, short: dict) -> dict:
    """Calibration and validation in one dictionary: per target, the thresholds and the false alarms
    measured on the validation records; the same for the 30-s thresholds ``short`` ({'tau', 'r_delta'})."""
    cal = calibrate(calib, spec)
    val = {k: count_events(evalp, c["tau"], c["r_delta"]) for k, c in cal["calibrations"].items()}
    out = {"calibration": cal, "validation": val,
           "short": {**short, "validation": count_events(evalp, short["tau"], short["r_delta"])},
           "eval_hours": val[target_key(spec.default_per_day)]["hours"], "default": target_key(spec.default_per_day),
           "timing": {"calib": calib["timing"], "eval": evalp["timing"]}}
    if "g_max" in calib and "g_max" in evalp:
        if calib.get("cusum") != evalp.get("cusum"):
            raise ValueError("cusum: the calibration and validation parts used other CUSUM settings; rerun them")
        cb = calibrate_cusum(calib, spec)
        bench = {"drift": calib["cusum"]["drift"], "calibration": cb,
                 "validation": {k: count_cusum_events(evalp, c["h"]) for k, c in cb.items()}}
        if "g_nu_max" in calib and "g_nu_max" in evalp:
            ch = choose_drift(calib, spec)
            cc = calibrate_cusum(calib, spec, chosen_g(calib, ch["index"]))
            ge = chosen_g(evalp, ch["index"])
            val = {k: count_cusum_events(evalp, c["h"], ge) for k, c in cc.items()}
            settings = {**calib["cusum"], "drift": ch["drift"]}
            del settings["drifts"]
        else:                               # records of an older build: the benchmark's drift
            ch, cc, val, settings = None, cb, bench["validation"], calib["cusum"]
        out["cusum"] = {"settings": settings, "drift_choice": ch, "calibration": cc, "validation": val,
                        "benchmark_drift": bench}
    return out


def gather(root, obs, obs_dir, spec: LongRunSpec, cost_seeds: int, cost_fault_free: int,
           bench: str | None = None) -> dict:
    """Calibrate on the saved calibration part, count false alarms on the validation part, and measure
    the cost of each setting on the benchmark's records; writes ``thresholds_daily.json`` beside the
    observer, ``longrun/summary.json`` and ``longrun/cost.csv.gz``. ``bench``: the label of the benchmark
    run (under ``root/benchmark``) whose results choose the default method
    (:func:`kkl_fdi.longrun.choice.choose_method`)."""
    cfg = obs.config()
    calib = load_part(part_stem(root, "calib"), spec, cfg)
    evalp = load_part(part_stem(root, "eval"), spec, cfg)
    short = short_thresholds(obs_dir)
    summ = summarize(calib, evalp, spec, short)
    t0 = time.perf_counter()
    if "cusum" in summ and bench is not None:
        b = bench_calibration(root, bench)["spec"]
        summ["cusum"] = with_start(summ["cusum"], start_maxima(obs, summ["cusum"]["settings"], b), evalp)
    settings = {"30-s calibration (τ_emp, r_Δ)": (short["tau"], short["r_delta"])}
    for c in summ["calibration"]["calibrations"].values():
        settings[setting_label("paper", c["false_alarms_per_day"])] = (c["tau"], c["r_delta"])
    cus = {}
    if "cusum" in summ:
        st = summ["cusum"]["settings"]
        for c in summ["cusum"]["calibration"].values():
            cus[setting_label("cusum-r", c["false_alarms_per_day"])] = {**st, "h": c["h"]}
    dec, monitored = cost_of_thresholds(obs, settings, spec.sigma, cost_seeds, cost_fault_free, spec.seed, cus)
    settings = {**settings, **cus}
    if bench is not None:
        from ..benchmark import load_results
        k = summ["default"]
        val = {"paper": summ["validation"][k]["any"]}
        if "cusum" in summ:
            val["cusum-r"] = summ["cusum"]["validation"][k]
        labels = {m: setting_label(m, spec.default_per_day) for m in val}
        summ["method"] = choose_method(load_results(benchmark_dir(root), bench)["decisions"], bench, val,
                                       spec.default_per_day, cost=dec, cost_labels=labels)
    summ["cost"] = {"seconds": time.perf_counter() - t0, "monitored_s": monitored, "seeds": int(cost_seeds),
                    "fault_free": int(cost_fault_free), "settings": list(settings)}
    summ["spec"] = spec.to_dict()
    summ["observer"] = cfg
    atomic_write_bytes(longrun_cost_path(root), gzip.compress(dec.to_csv(index=False).encode(), mtime=0))
    save_thresholds(obs_dir, "daily", daily_values(summ), {"observer": cfg, "spec": spec.to_dict()})
    atomic_write_json(longrun_summary_path(root), summ)
    return summ


def bench_calibration(root, label: str) -> dict:
    """The saved calibration of benchmark run ``label`` (``root/benchmark/<label>/calibration.json``)."""
    path = benchmark_dir(root) / label / "calibration.json"
    return json.loads(require(path, "benchmark calibration").read_text())


def cusum_from_benchmark(root, label: str, method: str = "geometry-cusum-r") -> dict:
    """{'mu', 'sd', 'drift'} of the benchmark's CUSUM on r_i: its standardisation on the fault-free
    calibration records of run ``label`` (:func:`bench_calibration`)."""
    d = bench_calibration(root, label)
    if method not in d["calibration"]:
        raise ValueError(f"benchmark {label}: its calibration has no method {method!r}")
    c = d["calibration"][method]["D"]
    return {"mu": list(c["mu"]), "sd": list(c["sd"]), "drift": float(d["spec"]["cusum_drift"])}


def obtain(root, obs, obs_dir, spec: LongRunSpec, cost_seeds: int, cost_fault_free: int,
           bench: str | None = None) -> tuple:
    """The study's summary, its validation records and its cost decisions: loaded when saved for these
    settings and this observer (:func:`kkl_fdi.artifacts.obtain`: the summary's spec, observer weights and cost
    sizes), else (outside the book's workflow) computed now and saved (with the CUSUM on r_i and the choice of
    the default method when the benchmark run ``bench`` is saved)."""
    import pandas as pd
    path = longrun_summary_path(root)
    saved = json.loads(path.read_text()) if path.exists() else None
    expected = {"spec": spec.to_dict(), "observer": {"weights_sha256": obs.config().get("weights_sha256")},
                "cost": {"seeds": cost_seeds, "fault_free": cost_fault_free}}
    found = None if saved is None else {
        "spec": saved.get("spec"), "observer": {"weights_sha256": saved.get("observer", {}).get("weights_sha256")},
        "cost": {f: saved.get("cost", {}).get(f) for f in ("seeds", "fault_free")}}

    def compute() -> dict:
        cus = None
        if bench is not None and (benchmark_dir(root) / f"{bench}.json").exists():
            cus = cusum_from_benchmark(root, bench)
        for part, res in run_parts(obs, spec, ("calib", "eval"), obs.meta["dt"], cusum=cus).items():
            save_part(res, part_stem(root, part), spec, obs.config())
        gather(root, obs, obs_dir, spec, cost_seeds, cost_fault_free, bench if cus is not None else None)
        return json.loads(path.read_text())

    summ = obtain_artifact(f"long-run study under {longrun_dir(root)}", expected, found, lambda: saved, compute,
                           maker="the long_main_gather job (after long_main_records)")
    evalp = load_part(part_stem(root, "eval"), spec, obs.config())
    dec = pd.read_csv(longrun_cost_path(root))
    return summ, evalp, dec
