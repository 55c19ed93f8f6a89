"""The observer shipped with the package against the one this build trained (issue #29, item 6).

``pip install .`` ships the book's default observer (``kkl_fdi/data/observer``, written by
``tools/ship_observer.py``), so that ``kkl-fdi detect`` runs without a build. A build on another machine
trains its own: the weights differ with the CPU kind (the order of floating-point sums, bfloat16 where
it is native), so they are not compared. What is compared is what a user gets: the estimation error on
this build's noisy test records (median, RMSE and p95 of the wrapped error of the unmeasured phases,
as the observer page reports them). They agree when each ratio, shipped over built, lies within a factor
:data:`TOLERANCE`.
"""
from __future__ import annotations

import json

import numpy as np

#: Shipped over built: a ratio within [1/TOLERANCE, TOLERANCE] agrees. The factor is a choice, not a
#: measurement: this project's builds have run on one CPU kind, so how far two trainings of the recipe on
#: two kinds drift apart is not known here. It is small beside the factor between the paper's recipe and
#: the geometry observer on the observer page.
TOLERANCE = 1.5


def compare(built, shipped_dir, dataset, variant: str) -> dict:
    """Errors of the built observer ``built`` and of the shipped one (``shipped_dir``) on ``dataset``
    (median, RMSE, p95 of the wrapped error of the unmeasured states), the ratio of each, shipped over
    built, and a verdict. A shipped observer of another variant or system is reported, not compared."""
    from ..observer import KKLObserver, estimation_errors
    info = json.loads((shipped_dir / "shipped.json").read_text())
    out = {"shipped": info, "tolerance": TOLERANCE}
    ship = KKLObserver.load(shipped_dir)
    if info["variant"] != variant or ship.system.n_x != built.system.n_x:
        out.update(agrees=None, verdict=f"not compared: the shipped observer is the {info['variant']} observer "
                                        f"of another system or variant than this build's {variant}")
        return out
    eb, es = estimation_errors(built, dataset), estimation_errors(ship, dataset)
    ratios = {k: es[k] / eb[k] for k in ("median", "rmse", "p95")}
    ok = all(1 / TOLERANCE <= r <= TOLERANCE for r in ratios.values())
    out.update(built=eb, shipped_errors=es, ratios=ratios, agrees=ok)
    worst = max(ratios, key=lambda k: abs(np.log(ratios[k])))
    out["verdict"] = (f"{'agrees' if ok else 'does not agree'} with this build's: the errors' ratios, shipped "
                      f"over built, are {', '.join(f'{v:.2f} ({k})' for k, v in ratios.items())}, "
                      f"{'all' if ok else f'the {worst} ratio not'} within a factor {TOLERANCE:g}")
    return out
