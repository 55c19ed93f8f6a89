"""The thresholds saved beside an observer: their files, their writer and their reader.

A saved observer's folder (:func:`kkl_fdi.layout.observer_dir`) holds one file per section,
``thresholds_<section>.json``, each with the configuration it was computed for (which names the observer,
weights hash included):

* ``detection``: τ_i of book eq-tau as printed, corrected, and the empirical τ (notebook 04);
* ``isolation``: r_Δ of book eq-rdelta (the paper's empirical_threshold) and its variants, and t_c (notebook 05);
* ``daily``: the long-run calibration for stated false alarms per day (notebook 10): for the paper's rule
  (τ_i, r_Δ) and for the CUSUM on r_i, each for several targets, with the rate measured on independent
  records, the time the decisions start from (the long-run spec's ``t_start``) and the method
  ``kkl-fdi detect`` uses by default.
* ``hybrid``: the hybrid's thresholds h_i and its anchor's x0_sd (:mod:`kkl_fdi.hybrid`), from the
  calibration records of the benchmark run that names ``hybrid-glr`` (the ceiling's run), with the false
  alarms measured on that run's fault-free evaluation records. It is a short calibration (minutes of
  fault-free records), not a rate per day: :func:`hybrid_calibration` says so in its text.

:func:`daily_values` writes the daily file's values, and :func:`daily_calibration` reads one calibration
back as a :class:`Calibration`: everything a detector needs, with the words its summary prints. Both live
here, so that the file's schema is known in one place (the CLI knows none of it).
"""
from __future__ import annotations

import json
import math
from dataclasses import dataclass
from pathlib import Path

from .artifacts import atomic_write_json, check_config, config_hash
from .layout import FIT_RECORD, OBSERVER_CONFIG

#: The sections of an observer's thresholds, and the notebook that computes each (book eqs. eq-tau and
#: eq-rdelta and the long-horizon page's daily calibration).
THRESHOLD_SECTIONS = {"detection": "notebooks/04_bounds.ipynb", "isolation": "notebooks/05_isolation.ipynb",
                      "daily": "notebooks/10_long_horizon.ipynb",
                      "hybrid": "the calibration job of the benchmark run that names hybrid-glr "
                                "(notebooks/benchmark_runs.yml)"}

#: The decision rules a saved observer can be calibrated for: the paper's (τ_i and r_Δ), the CUSUM on r_i
#: and the hybrid bank's GLR (:mod:`kkl_fdi.hybrid`).
METHODS = ("paper", "cusum-r", "hybrid-glr")


def thresholds_path(directory, section: str) -> Path:
    """``thresholds_<section>.json`` beside an observer's weights: one file per section, so the job
    that computes the detection thresholds (notebook 04) and the one that computes the isolation
    threshold (notebook 05) each own their file."""
    if section not in THRESHOLD_SECTIONS:
        raise ValueError(f"section: unknown thresholds section {section!r}; choose one of {sorted(THRESHOLD_SECTIONS)}")
    return Path(directory) / f"thresholds_{section}.json"


def save_thresholds(directory, section: str, values: dict, config: dict) -> Path:
    """Write one section of the thresholds beside the observer's weights, with the configuration it was
    computed for (which names the observer, weights hash included)."""
    p = thresholds_path(directory, section)
    if not (Path(directory) / OBSERVER_CONFIG).exists():
        raise ValueError(f"directory: {directory} holds no observer ({OBSERVER_CONFIG} missing)")
    atomic_write_json(p, {"section": section, "config": config, "hash": config_hash(config), "values": values})
    return p


def read_thresholds(directory, section: str, expect: dict | None = None) -> dict:
    """The whole saved section ``{'section', 'config', 'hash', 'values'}``; refused (ValueError) when
    ``expect`` differs from the configuration it was made for, or when it was computed for other weights than
    the observer now in ``directory``; FileNotFoundError names the notebook that makes it."""
    p = thresholds_path(directory, section)
    if not p.exists():
        raise FileNotFoundError(f"thresholds: {p} not found; run {THRESHOLD_SECTIONS[section]} for the observer in "
                                f"{Path(directory)}")
    try:
        d = json.loads(p.read_text())
        d["config"], d["values"]
    except (ValueError, KeyError, TypeError) as e:
        raise ValueError(f"thresholds: {p} is not a thresholds file ({type(e).__name__}: {e}); rerun "
                         f"{THRESHOLD_SECTIONS[section]}") from None
    cfg_file = Path(directory) / OBSERVER_CONFIG
    if cfg_file.exists() and "observer" in d["config"]:
        now = json.loads(cfg_file.read_text())
        saved = d["config"]["observer"]
        if saved.get("weights_sha256") and saved.get("weights_sha256") != now.get("weights_sha256"):
            raise ValueError(f"thresholds: {p} was computed for other weights than the observer now in "
                             f"{Path(directory)}; rerun {THRESHOLD_SECTIONS[section]}")
    check_config(expect, d["config"], f"thresholds {p}")
    return d


def load_thresholds(directory, section: str, expect: dict | None = None) -> dict:
    """The values of one section (:func:`read_thresholds`)."""
    return read_thresholds(directory, section, expect)["values"]


# ----------------------------------------------------------------------------------- the daily calibration
def target_key(per_day: float) -> str:
    """The key of the calibration for ``per_day`` false alarms per day in the daily file."""
    return f"{float(per_day):g}"


def daily_values(summary: dict) -> dict:
    """What ``thresholds_daily.json`` keeps, from the long-run study's summary
    (:func:`kkl_fdi.longrun.summarize`): each calibration's τ_i, r_Δ, target and measured rate, the CUSUM's
    settings and thresholds h_i (with the daily fit's and the starts' beside them, when the starts raised
    them: :func:`kkl_fdi.longrun.with_start`), and the default method."""
    out = {}
    for k, c in summary["calibration"]["calibrations"].items():
        v = summary["validation"][k]["any"]
        out[k] = {"false_alarms_per_day": c["false_alarms_per_day"], "tau": c["tau"], "r_delta": c["r_delta"],
                  "measured_per_day": v["per_day"], "measured_per_day_95ci": v["per_day_95ci"],
                  "validation_hours": summary["validation"][k]["hours"]}
    res = {"calibrations": out, "default": summary["default"]}
    if "cusum" in summary:
        cu = summary["cusum"]
        res["cusum"] = {**{k: cu["settings"][k] for k in ("mu", "sd", "drift")},
                        "variant": summary.get("observer", {}).get("variant"),
                        "t_start": summary.get("spec", {}).get("t_start", 1.0), "calibrations": {
            k: {"false_alarms_per_day": c["false_alarms_per_day"], "h": c["h"],
                **{e: c[e] for e in ("h_daily", "h_start") if e in c},
                "measured_per_day": cu["validation"][k]["per_day"],
                "measured_per_day_95ci": cu["validation"][k]["per_day_95ci"],
                "validation_hours": cu["validation"][k]["hours"]} for k, c in cu["calibration"].items()}}
    if "method" in summary:
        res["method"] = summary["method"]
    return res


def pick(values: dict, per_day: float | None) -> tuple[str, dict]:
    """The saved calibration for ``per_day`` false alarms per day (the default one for ``None``) of a daily
    file's ``values`` (or of its ``cusum`` entry with the file's ``default``); ``ValueError`` naming
    ``false_alarms_per_day`` lists the saved targets when there is none for it."""
    cals = values["calibrations"]
    if per_day is None:
        return values["default"], cals[values["default"]]
    for k, c in cals.items():
        if math.isclose(c["false_alarms_per_day"], float(per_day), rel_tol=1e-9):
            return k, c
    have = sorted(c["false_alarms_per_day"] for c in cals.values())
    raise ValueError(f"false_alarms_per_day: no calibration for {per_day:g} false alarms per day; saved: "
                     f"{', '.join(f'{x:g}' for x in have)} (rerun notebooks/10_long_horizon.ipynb with "
                     "targets_per_day to add one)")


@dataclass(frozen=True)
class Calibration:
    """One saved calibration of a decision rule, as a detector carries it.

    ``method``: 'paper' (τ_i and r_Δ) or 'cusum-r' (the CUSUM on r_i); ``values``: the thresholds (τ and r_Δ, or
    μ, s, ν and h); ``t_start``: the time the decisions start from, the one the thresholds were fitted from;
    ``text``: how they were calibrated, in the words ``kkl-fdi detect`` prints."""

    method: str
    values: dict
    t_start: float
    text: str
    per_day: float | None = None
    source: str = ""            # the file the calibration was read from ("" for thresholds given in code)


def _daily_text(cal: dict) -> str:
    lo, hi = cal["measured_per_day_95ci"]
    return (f"long-run: {cal['false_alarms_per_day']:g} false alarm(s) per day (measured "
            f"{cal['measured_per_day']:.3g}, 95 % CI [{lo:.3g}, {hi:.3g}], over {cal['validation_hours']:.3g} h)")


def has_daily(directory) -> bool:
    return thresholds_path(directory, "daily").exists()


def daily_default_method(directory) -> str | None:
    """The method the build chose for ``kkl-fdi detect`` (the daily file's ``method.default``), None when the
    folder has no daily calibration or it names none."""
    if not has_daily(directory):
        return None
    return (load_thresholds(directory, "daily").get("method") or {}).get("default")


def daily_calibration(directory, method: str, per_day: float | None = None, variant: str | None = None) -> Calibration:
    """The long-run calibration of ``method`` for ``per_day`` false alarms per day (the default target for
    None) saved beside the observer in ``directory``.

    The decisions start from the time the calibration was fitted from: the long-run spec's ``t_start``
    (recorded in the file's configuration, and in the CUSUM's entry). ``variant``: the observer's, checked
    against the one the CUSUM was made for. Every refusal is a ValueError that names the parameter
    (``false_alarms_per_day``, ``method``) and the file."""
    if method not in METHODS:
        raise ValueError(f"method: unknown method {method!r}; choose one of {', '.join(METHODS)}")
    if method == "hybrid-glr":
        raise ValueError("method: hybrid-glr has no long-run calibration in this version (its bank is far too slow "
                         "for a day of records in the build, perf/hybrid_detect.py); hybrid_calibration reads its "
                         "benchmark calibration")
    p = thresholds_path(directory, "daily")
    if not p.exists() and method == "cusum-r":
        raise ValueError(f"method: cusum-r: {directory} has no long-run CUSUM calibration ({p.name} missing); run "
                         "notebooks/10_long_horizon.ipynb for this observer")
    if not p.exists():
        raise ValueError(f"false_alarms_per_day: {directory} has no long-run calibration ({p.name}; saved: none); "
                         "run notebooks/10_long_horizon.ipynb for this observer")
    doc = read_thresholds(directory, "daily")
    vals = doc["values"]
    spec_start = (doc["config"].get("spec") or {}).get("t_start")
    if method == "paper":
        try:
            key, cal = pick(vals, per_day)
            t_start = float(spec_start if spec_start is not None else 1.0)
            return Calibration("paper", {"tau": list(cal["tau"]), "r_delta": cal["r_delta"]}, t_start,
                               _daily_text(cal), cal["false_alarms_per_day"], str(p))
        except (KeyError, TypeError) as e:
            raise ValueError(f"method: the long-run calibration in {p} is unusable ({type(e).__name__}: {e}); rerun "
                             "notebooks/10_long_horizon.ipynb") from None
    cu = vals.get("cusum")
    if cu is None:
        raise ValueError(f"method: cusum-r: {directory} has no long-run CUSUM calibration (the 'cusum' entry of "
                         f"{p.name}); run notebooks/10_long_horizon.ipynb for this observer")
    if variant is not None and cu.get("variant") not in (None, variant):
        raise ValueError(f"method: cusum-r: the CUSUM thresholds in {directory} were made for the {cu['variant']} "
                         f"observer, not this {variant} one; rerun notebooks/10_long_horizon.ipynb")
    try:
        key, cal = pick({"calibrations": cu["calibrations"], "default": vals["default"]}, per_day)
        t_start = float(cu.get("t_start", spec_start if spec_start is not None else 1.0))
        values = {"mu": list(cu["mu"]), "sd": list(cu["sd"]), "drift": cu["drift"], "h": list(cal["h"])}
        return Calibration("cusum-r", values, t_start, _daily_text(cal), cal["false_alarms_per_day"], str(p))
    except (KeyError, TypeError) as e:
        raise ValueError(f"method: cusum-r: the CUSUM calibration in {p} is unusable ({type(e).__name__}: {e}); "
                         "rerun notebooks/10_long_horizon.ipynb") from None


def short_calibration(directory, detection: str = "tau_empirical", isolation: str = "r_delta") -> Calibration:
    """The 30-s calibration of the paper's rule (notebooks 04 and 05): τ from the detection file's key
    ``detection`` ('tau', 'tau_printed', 'tau_empirical'), r_Δ from the isolation file's key ``isolation``
    ('r_delta' = the default rule, 'r_delta_paper', …), and the decisions from the isolation file's t_c,
    the steady-state time r_Δ was computed from (book eq-rdelta). ValueError names the key."""
    for section in ("detection", "isolation"):
        if not thresholds_path(directory, section).exists():
            raise ValueError(f"model_dir: {directory} has no {thresholds_path(directory, section).name}; run "
                             f"{THRESHOLD_SECTIONS[section]} for it")
    det = load_thresholds(directory, "detection")
    iso = load_thresholds(directory, "isolation")
    if detection not in det:
        have = sorted(k for k in det if k.startswith("tau"))
        raise ValueError(f"detection: unknown threshold {detection!r}; have {have}")
    if isolation not in iso:
        have = sorted(k for k in iso if k.startswith("r_delta"))
        raise ValueError(f"isolation: unknown threshold {isolation!r}; have {have}")
    return Calibration("paper", {"tau": list(det[detection]), "r_delta": iso[isolation]}, float(iso.get("t_c", 1.0)),
                       f"30-s runs: {detection}, {isolation}", None,
                       f"{thresholds_path(directory, 'detection')}, {thresholds_path(directory, 'isolation')}")


def short_thresholds(directory) -> dict:
    """The 30-s calibration that ``kkl-fdi detect`` used before the long-run study (τ_emp of notebook 04,
    r_Δ of notebook 05), as {'tau', 'r_delta'}."""
    return {"tau": list(load_thresholds(directory, "detection")["tau_empirical"]),
            "r_delta": float(load_thresholds(directory, "isolation")["r_delta"])}


# ----------------------------------------------------------------------------------- the hybrid's calibration
def hybrid_values(h, x0_sd, settings: dict, sigma: float, records: int, record_s: float) -> dict:
    """The ``hybrid`` section's values: thresholds ``h`` (n_y,) of g^i, the anchor's ``x0_sd`` (n_x,), the
    bank's ``settings`` (:data:`kkl_fdi.benchmark.HYBRID`: t_anchor, start, reanchor_k, bias_rate), the noise
    level ``sigma`` it was run with, and the calibration's size (``records`` fault-free records of
    ``record_s`` monitored seconds each)."""
    return {"h": [float(v) for v in h], "x0_sd": [float(v) for v in x0_sd], "settings": dict(settings),
            "sigma": float(sigma), "records": int(records), "record_s": float(record_s)}


def hybrid_calibration(directory, variant: str | None = None) -> Calibration:
    """The hybrid's saved calibration (:func:`hybrid_values`) beside the observer in ``directory``, as a
    :class:`Calibration` of method ``hybrid-glr`` whose decisions start at the bank's ``start``. Its text
    says how short it is. ValueError (``method: hybrid-glr: …``) when the folder has none, or it is unusable."""
    p = thresholds_path(directory, "hybrid")
    if not p.exists():
        fitted = (Path(directory) / FIT_RECORD).exists()
        raise ValueError(f"method: hybrid-glr: {directory} has no hybrid calibration ({p.name} missing); "
                         + ("kkl-fdi fit does not calibrate the hybrid yet: use --method paper or cusum-r" if fitted
                            else f"the book's build makes it with {THRESHOLD_SECTIONS['hybrid']}"))
    doc = read_thresholds(directory, "hybrid")
    v = doc["values"]
    saved = (doc["config"].get("observer") or {}).get("variant")
    if variant is not None and saved not in (None, variant):
        raise ValueError(f"method: hybrid-glr: the hybrid calibration in {directory} was made for the {saved} "
                         f"observer, not this {variant} one")
    try:
        text = (f"benchmark calibration: max over {v['records']} fault-free {v['record_s']:g}-s records "
                "(not a rate per day)")
        return Calibration("hybrid-glr", dict(v), float(v["settings"]["start"]), text, None, str(p))
    except (KeyError, TypeError) as e:
        raise ValueError(f"method: hybrid-glr: the hybrid calibration in {p} is unusable ({type(e).__name__}: "
                         f"{e})") from None
