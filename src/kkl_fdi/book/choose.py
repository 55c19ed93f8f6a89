"""The CLI page's "Which detector should I use?" table: each method ``kkl-fdi detect`` runs from its daily
calibration, with its measured false alarms per day, its detection, isolation and delay at those
thresholds, and its cost per sample. Notebook 10 (``10_long_horizon``) computes and glues it; the chapter
``book/cli.md`` pastes it.

Every figure comes from the long-run study of that page (``kkl_fdi.longrun.study``) or is timed here, in
this run, on this machine's CPU."""
from __future__ import annotations

import numpy as np

from ..benchmark import ABRUPT, SMOOTH, goal_table
from ..longrun.choice import setting_label
from .timing import _best

WHAT = {"paper": "the paper's τ_i and r_Δ", "cusum-r": "a CUSUM on each r_i"}


def speeds(model_dir, obs, methods, n_online: int = 2000, n_record: int = 4000, repeat: int = 3,
           seed: int = 0) -> dict:
    """For each method of ``methods`` ('paper', 'cusum-r'), the detector that ``kkl-fdi detect --model
    model_dir --method M`` builds (:meth:`kkl_fdi.fdi.Detector.from_saved`), timed on one fault-free record
    of ``n_record`` samples: the online step per sample (``online_us``, the first ``n_online`` samples
    one at a time) and the samples per second of the whole record decided at once (``offline_per_s``).
    Best of ``repeat`` for the record, one pass for the online loop."""
    from ..fdi import Detector
    from ..scenario import simulate_case
    if n_online < 1 or n_record < n_online:
        raise ValueError(f"n_online: must be between 1 and n_record = {n_record}, got {n_online}")
    dt = obs.meta["dt"]
    sim = simulate_case(obs.system, [], sigma=0.02, seed=seed, t_end=dt * (n_record - 1), dt=dt)

    def online(det):
        on = det.online(dt)
        for k in range(n_online):
            on.step(sim["t"][k], sim["y"][k])
    out = {}
    for m in methods:
        det = Detector.from_saved(model_dir, method=m, obs=obs)
        out[m] = {"online_us": 1e6 * _best(lambda d=det: online(d), 1) / n_online,
                  "offline_per_s": sim["t"].size / _best(lambda d=det: d.run(sim["t"], sim["y"]), repeat)}
    return out


def _target(summ: dict) -> float:
    """The false alarms per day of the default daily calibration (the one ``detect`` runs)."""
    return summ["calibration"]["calibrations"][summ["default"]]["false_alarms_per_day"]


def validation(summ: dict) -> dict:
    """The measured false alarms per day of each method's default daily calibration, on the validation
    records (``summ``: the long-run summary): {method: {'alarms', 'per_day', 'per_day_95ci'}}."""
    k = summ["default"]
    val = {"paper": summ["validation"][k]["any"]}
    if "cusum" in summ:
        val["cusum-r"] = summ["cusum"]["validation"][k]
    return val


def which_detector(summ: dict, cost, speed: dict) -> list[dict]:
    """The table's rows, one per method with a daily calibration (``summ``: the long-run summary;
    ``cost``: the decisions of the cost table, ``longrun/cost.csv.gz``; ``speed``: :func:`speeds`).

    Detection and isolation are over every faulty record of the cost table, and the median delays per
    fault class (abrupt; smooth and growing) over the detected ones, all at the method's default daily
    thresholds: what ``kkl-fdi detect`` runs. A delay is None where no record of the class was detected."""
    val = validation(summ)
    target = _target(summ)
    goals = goal_table(cost, summ["cost"]["monitored_s"]).set_index(["method", "class"])
    rates = summ.get("method", {}).get("rates", {})
    default = summ.get("method", {}).get("default")
    def delay(label, cls):
        return float(goals.loc[(label, cls), "delay_median"]) if (label, cls) in goals.index else None
    rows = []
    for m, v in val.items():
        label = setting_label(m, target)
        r = rates.get(m, {})
        rows.append({"--method": m + (" (default)" if m == default else ""), "what it is": WHAT[m],
                     "false alarms per day": v["per_day"],
                     "95 % CI per day": "[{:.2f}, {:.2f}]".format(*v["per_day_95ci"]),
                     "detection %": 100 * r["detection"] if "detection" in r else None,
                     "isolation %": 100 * r["isolation"] if "isolation" in r else None,
                     "delay, abrupt": delay(label, ABRUPT), "delay, smooth": delay(label, SMOOTH),
                     "online µs per sample": speed[m]["online_us"] if m in speed else None,
                     "offline samples per s": speed[m]["offline_per_s"] if m in speed else None})
    return rows


#: The rows of the page's table (:func:`transposed`): a quantity each, with its unit.
LABELS = {"what it is": "what it is", "false alarms per day": "false alarms per day, measured",
          "95 % CI per day": "… its 95 % interval", "detection %": "faulty records detected [%]",
          "isolation %": "faulty records isolated [%]", "delay, abrupt": "median delay, abrupt faults [s]",
          "delay, smooth": "median delay, smooth and growing faults [s]",
          "online µs per sample": "online, per sample [µs]", "offline samples per s": "offline [samples/s]"}


def transposed(rows: list[dict], fmt) -> dict:
    """The table as the page shows it: one row per quantity (:data:`LABELS`), one column per method, so it
    fits the page's width however many quantities it has. ``fmt`` formats a number (the book's table
    formatter, :func:`kkl_fdi.book.tables.fmt_value`); None reads "never" (no record of the class was
    detected)."""
    cell = lambda v: "never" if v is None else v if isinstance(v, str) else fmt(v)   # noqa: E731
    return {"quantity": list(LABELS.values()), **{r["--method"]: [cell(r[k]) for k in LABELS] for r in rows}}


def finite(rows) -> bool:
    """Whether every number of the table is finite: a NaN rate would read as a method with no alarms."""
    return all(np.isfinite(v) for r in rows for v in r.values() if isinstance(v, float))


def n_faulty(summ: dict, cost) -> int:
    """The faulty records of the cost table that each row of :func:`which_detector` rests on (the same
    records for every method)."""
    label = setting_label("paper", _target(summ))
    return int(((cost["method"] == label) & (cost["kind"] != "none")).sum())
