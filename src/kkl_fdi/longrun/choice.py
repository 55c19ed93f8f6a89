"""The choice of the method that ``kkl-fdi detect`` uses by default.

Of the methods the CLI offers (:data:`CLI_METHODS`), those whose daily thresholds hold their target on the
validation records qualify; of those, the one with the highest isolation accuracy (then detection) on the
benchmark's records wins (:func:`choose_method`). :func:`setting_label` names each long-run setting in the
cost table.
"""
from __future__ import annotations

#: The methods of ``kkl-fdi detect --method`` and the benchmark methods of the geometry observer they are.
CLI_METHODS = {"paper": "geometry", "cusum-r": "geometry-cusum-r"}


def _rates(dec, names: dict):
    """Isolation accuracy and detection over the faulty records, false alarms per fault-free record, of
    the methods ``names`` ({method in ``dec``: the name to give it}), at multiplier 1."""
    import pandas as pd
    one = dec[(dec["multiplier"] == 1.0) & dec["method"].isin(list(names))]
    d = one[one["kind"] != "none"]
    rates = d.assign(ok=d["isolated"] == d["sensor"]).groupby("method").agg(
        isolation=("ok", "mean"), detection=("detected", "mean"), runs=("run", "size"))
    free = one[one["kind"] == "none"].groupby("method")["fa"].mean()
    rates = rates.join(pd.Series(free, name="fa_runs"))
    rates.index = [names[m] for m in rates.index]
    return rates


def choose_method(dec, label: str, validation: dict | None = None, target: float | None = None,
                  cost=None, cost_labels: dict | None = None) -> dict:
    """The detector that ``kkl-fdi detect`` uses by default, of the methods it offers (:data:`CLI_METHODS`).

    A method qualifies when its default long-run thresholds hold their target on the validation records:
    the 95 % interval of its measured false alarms per day reaches down to ``target`` (``validation``:
    {method: {'per_day', 'per_day_95ci'}}; without it every method qualifies). Of those, the default is
    the one with the highest isolation accuracy over every faulty record (then detection): with ``cost``
    (decisions of :func:`cost_of_thresholds`, ``cost_labels`` {method: its setting there}), at the default
    long-run thresholds, the detector that ``kkl-fdi detect`` runs; else on the benchmark run ``label`` at
    the benchmark's calibrated thresholds. When none qualifies, the one with the fewest false alarms per
    day. The benchmark's rates are reported beside the cost's either way."""
    name = {v: k for k, v in CLI_METHODS.items()}
    bench = _rates(dec, name)
    if bench.empty:
        raise ValueError(f"benchmark {label}: has none of the methods {sorted(CLI_METHODS.values())}")
    if cost is not None:
        rates = _rates(cost, {v: k for k, v in cost_labels.items()})
        missing = sorted(set(cost_labels) - set(rates.index))
        if missing:
            raise ValueError(f"cost: no decisions of the setting(s) {[cost_labels[m] for m in missing]}")
        for c in ("isolation", "detection", "fa_runs"):
            rates[f"benchmark_{c}"] = bench[c].reindex(rates.index)
    else:
        rates = bench
    if validation is not None:
        rates["per_day"] = [validation[m]["per_day"] if m in validation else float("inf") for m in rates.index]
        rates["holds_target"] = [m in validation and validation[m]["per_day_95ci"][0] <= target for m in rates.index]
    else:
        rates["holds_target"] = True
    ok = rates[rates["holds_target"]]
    best = (ok.sort_values(["isolation", "detection"], ascending=False).index[0] if len(ok)
            else rates.sort_values("per_day").index[0])
    where = ("on the benchmark's records at the default long-run thresholds" if cost is not None else
             "on the benchmark at its calibrated thresholds")
    return {"default": str(best), "benchmark": label, "target_per_day": target, "ranked_on": "cost" if cost is not None
            else "benchmark",
            "rule": "of the methods whose long-run thresholds hold their daily target on the validation records, "
                    f"the highest isolation accuracy (then detection) over all faulty records, {where}",
            "rates": {m: {c: (bool(v) if c == "holds_target" else float(v)) for c, v in r.items()}
                      for m, r in rates.iterrows()}}


def setting_label(method: str, per_day: float) -> str:
    """The name of a long-run setting of ``kkl-fdi detect --method`` in the cost table (``longrun/cost.csv.gz``)."""
    return {"paper": "long-run", "cusum-r": "CUSUM on r, long-run"}[method] + f", {float(per_day):g} per day"

