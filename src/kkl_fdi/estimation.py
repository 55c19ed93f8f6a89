"""How good can an estimate be: the book's estimators against a true-model reference, on the same records
(issue 28; the page ``12_estimation``).

On the first ``records`` of the noisy test records (book eq-system with process noise σ_w and readings
y = h(x) + v, σ_v, as the dataset records them), :func:`study` runs

* the learned observers (``paper``, ``geometry``; book eq-observer, :meth:`kkl_fdi.observer.KKLObserver.estimate`),
  which know nothing but the readings, and the geometry observer with a slower z-filter (``geometry-slow``,
  notebook 11's), which remembers more of them: one measured attempt at a learned map that does better;
* ``ukf``: a UKF with the true model started from the prior (:func:`kkl_fdi.ukf.ukf`);
* ``hybrid``: the nominal filter of the hybrid bank (:func:`kkl_fdi.hybrid.hybrid_bank`), a UKF with the true
  model anchored on the geometry observer's estimate at the bank's anchor and re-anchored on it when it loses
  lock, with the settings and the anchor's covariance that the detector uses (``thresholds_hybrid.json``);
* ``pf``: the particle filter on the torus with the true model (:func:`kkl_fdi.pf.particle_filter`), started
  from each record's true initial state, with N and 2N particles. Given the start, the filter with 2N
  particles is the reference: no estimator that starts from the prior can do better on average, and the
  change from N to 2N particles measures its own convergence;

the posterior Cramér–Rao bound along each true trajectory, from the true start and from the prior
(:func:`kkl_fdi.observability.pcrb`), an analytical second reference; and the local observability along
each true trajectory (:func:`kkl_fdi.observability.window_gramian`): the
window's Cramér–Rao bound b_k,j on each unmeasured coordinate of the state at the window's end, from the
readings of the window (the readings a filter has seen). Every error is the wrapped error
(x̂ − x mod 2π, in (−π, π]) of the unmeasured phases, from ``t_eval`` (the hybrid's anchor, where all
estimators have an estimate) to the end. :func:`summarize` gives each estimator's median, RMSE with a
bootstrap interval over records, p95, share of samples over 1 rad and its ratio to the reference, and
relates the large errors to the bound (:func:`alignment`).
"""
from __future__ import annotations

import hashlib
import io
import json
import time
from dataclasses import asdict, dataclass

import numpy as np

from .artifacts import config_differences, sha256_file
from .artifacts import obtain as obtain_artifact
from .benchmark.rules import SLOW
from .layout import estimation_paths as paths

#: The job's settings, the notebook's parameters of these names.
SETTINGS = ("records", "particles", "window", "every", "seed")
#: Bootstrap resamples of the intervals.
BOOT = 2000
#: An error this large (rad) is a large error of the alignment study.
LARGE = 0.5
#: The share of windows with the largest bounds that counts as weakly observable.
WEAK_SHARE = 0.1
#: The estimators of the study, in the order of the page's table, and their labels.
LABELS = {
    "paper": "paper observer",
    "geometry": "geometry observer",
    SLOW: "geometry, slower z-filter",
    "ukf": "UKF from the prior",
    "hybrid": "hybrid (UKF on the KKL)",
    "pf_n": "PF from the truth, N",
    "pf_2n": "reference: PF from the truth, 2N",
}
REFERENCE = "pf_2n"
#: The analytical bounds of the study (:func:`kkl_fdi.observability.pcrb`) and their labels.
BOUND_LABELS = {"pcrb_truth": "PCRB from the truth", "pcrb_prior": "PCRB from the prior"}
#: The goals of issue 28: the learned observer's and the hybrid's RMSE against the reference's, and the
#: largest change of the reference's RMSE when its particles double.
GOAL_LEARNED, GOAL_HYBRID, DOUBLING_TOL = 1.5, 1.2, 0.05


@dataclass
class EstimationSpec:
    """The study's sizes: ``records`` of the noisy test records, ``particles`` N of the particle filter (the
    reference has 2N), the observability ``window`` (s) and a window start at every ``every``-th sample,
    the particle filter's ``seed``."""

    records: int = 4
    particles: int = 1000
    window: float = 2.0
    every: int = 10
    seed: int = 0

    def validate(self) -> EstimationSpec:
        for name in ("records", "particles", "every"):
            v = getattr(self, name)
            if not (isinstance(v, (int, np.integer)) and not isinstance(v, bool) and v >= 1):
                raise ValueError(f"{name}: must be an integer >= 1, got {v!r}")
        if not (isinstance(self.window, (int, float)) and np.isfinite(self.window) and self.window > 0):
            raise ValueError(f"window: must be a positive duration in s, got {self.window!r}")
        return self

    @classmethod
    def from_parameters(cls, params: dict) -> EstimationSpec:
        return cls(**{k: params[k] for k in SETTINGS if k in params}).validate()


def unmeasured(system) -> list:
    """The indices of the coordinates no sensor reads."""
    return [j for j in range(system.n_x) if j not in system.measured]


def wrapped_errors(system, x_hat, x, mask) -> np.ndarray:
    """x̂ − x on the unmeasured coordinates (B, T', n_un) at the samples ``mask``, wrapped to (−π, π] where
    the system declares the coordinate periodic."""
    from .hybrid import periodic_coordinates
    from .utils import wrap
    un = unmeasured(system)
    e = np.asarray(x_hat, dtype=np.float64)[:, mask][..., un] - np.asarray(x, dtype=np.float64)[:, mask][..., un]
    per = periodic_coordinates(system)[un]
    e[..., per] = wrap(e[..., per])
    return e


def study(system, t, x, y, observers: dict, hybrid: dict, sigma_w: float, sigma_v: float,
          spec: EstimationSpec, device=None, progress=None) -> dict:
    """Run every estimator of the module docstring on the records ``y`` (B, T, n_y) with truth ``x``
    (B, T, n_x) (the first ``spec.records`` of them). ``observers``: {"paper": …, "geometry": …} (either may be
    missing; the hybrid needs ``geometry``); ``hybrid``: the hybrid's saved values
    (:func:`kkl_fdi.thresholds.hybrid_values`: ``x0_sd`` and ``settings``). Returns the errors
    {name: (B, T', n_un) float32} from ``t_eval`` on, the local bound (B, K, n_un) at the window ends
    ``t_bound`` (K,), the posterior Cramér–Rao bound's variances {``pcrb_truth``, ``pcrb_prior``: (B, T', n_un)},
    the seconds per sample and record of each estimator, the filters' diagnostics, and ``every_record``: the
    summaries (:func:`error_summary`, the RMSE from ``t_late`` on, and the records still more than 1 rad off
    from ``t_late`` on) of the estimators that cost little (the learned observers, the UKF and the hybrid) on
    every record of ``y``; they run on every record at once, and the table's rows are their first records."""
    from .hybrid import bank_kwargs, hybrid_bank
    from .observability import local_bound, pcrb, window_gramian
    from .pf import particle_filter
    from .ukf import ukf
    spec = spec.validate()
    say = progress or (lambda s: None)
    t = np.asarray(t, dtype=np.float64)
    x_all, y_all = np.asarray(x, dtype=np.float64), np.asarray(y, dtype=np.float64)
    n_all = y_all.shape[0]
    B = min(int(spec.records), n_all)
    x, y = x_all[:B], y_all[:B]
    settings = dict(hybrid["settings"])
    t_eval = float(settings["t_anchor"])
    mask = t >= t_eval - 1e-9
    est, cost, diag, est_all = {}, {}, {}, {}

    def timed(name, fn, n):
        t0 = time.perf_counter()
        out = fn()
        cost[name] = (time.perf_counter() - t0) / (n * t.size)
        say(f"{name}: {cost[name] * 1e6:.1f} µs per sample and record ({n} records at once)")
        return out

    # the estimators that cost little run on every record the dataset has (the page's claims on how often
    # one stays lost rest on these, not on the particle filter's few records); the first B are the table's
    for v in ("paper", "geometry", SLOW):
        if v in observers:
            est_all[v] = timed(v, lambda o=observers[v]: o.estimate(t, y_all).x_hat, n_all)
    est_all["ukf"] = timed("ukf", lambda: ukf(system, t, y_all, sigma_w=sigma_w, sigma_v=sigma_v,
                                              device=device)["x_hat"], n_all)
    if "geometry" in est_all:
        res = timed("hybrid", lambda: hybrid_bank(
            system, t, y_all, est_all["geometry"], t_anchor=t_eval,
            x0_sd=np.asarray(hybrid["x0_sd"], dtype=np.float64), sigma_w=sigma_w, sigma_v=sigma_v,
            device=device, **bank_kwargs(settings)), n_all)
        est_all["hybrid"] = res.x_nominal
        diag["hybrid_restarts"] = res.n_reanchors[:B].tolist()
        diag["hybrid_restarts_all"] = int(res.n_reanchors.sum())
        diag["hybrid_restarted_all"] = int((res.n_reanchors > 0).sum())
    est = {k: v[:B] for k, v in est_all.items()}
    for name, n in (("pf_n", spec.particles), ("pf_2n", 2 * spec.particles)):
        r = timed(name, lambda n=n: particle_filter(system, t, y, sigma_w, sigma_v, n_particles=n, seed=spec.seed,
                                                    x0=x[:, 0], device=device), B)
        est[name] = r.x_hat
        diag[f"{name}_collapses"] = r.collapses.tolist()
        diag[f"{name}_ess_min"] = r.ess_min.tolist()
    late_all = t[mask] >= float(settings.get("start") or t_eval) - 1e-9
    rng = np.random.default_rng(spec.seed)
    every_record = {}
    for k, v in est_all.items():
        e = wrapped_errors(system, v, x_all, mask)
        s = error_summary(e, rng)
        s2 = error_summary(e[:, late_all], rng)
        every_record[k] = {**s, "rmse_late": s2["rmse"], "rmse_late_ci": s2["rmse_ci"], "records": int(e.shape[0]),
                           "records_off_late": int((np.abs(e[:, late_all]).max(axis=(1, 2)) > 1.0).sum())}
    say(f"every record ({x_all.shape[0]}): " + ", ".join(f"{k} RMSE {v['rmse']:.3f}" for k, v in every_record.items()))
    t0 = time.perf_counter()
    obs = window_gramian(system, t, x, spec.window, spec.every, device=device)
    keep = obs.t_end >= t_eval - 1e-9          # the bound on the state at each window's end (a filter's view)
    un = unmeasured(system)
    bound = local_bound(obs, sigma_v, un, at="end")[:, keep]
    diag["gramian_seconds"] = time.perf_counter() - t0
    say(f"observability Gramian: {diag['gramian_seconds']:.1f} s, {obs.samples} samples per window")
    lo, hi = (float(v) for v in system.box)
    p0 = np.full(system.n_x, (hi - lo) ** 2 / 12.0)
    p0[list(system.measured)] = 1e6            # measured coordinates: a flat prior, the first reading sets them
    t0 = time.perf_counter()
    bounds = {"pcrb_truth": pcrb(system, t, x, sigma_w, sigma_v, device=device),
              "pcrb_prior": pcrb(system, t, x, sigma_w, sigma_v, P0=np.diag(p0), device=device)}
    diag["pcrb_seconds"] = time.perf_counter() - t0
    errors = {k: wrapped_errors(system, v, x, mask).astype(np.float32) for k, v in est.items()}
    return {"t": t[mask], "t_eval": t_eval, "t_late": float(settings.get("start") or t_eval), "errors": errors,
            "bound": bound.astype(np.float32),
            "pcrb": {k: v[:, mask][..., un].astype(np.float32) for k, v in bounds.items()},
            "t_bound": obs.t_end[keep], "bound_index": (obs.end_index[keep] - int(np.argmax(mask))),
            "window_samples": int(obs.samples), "cost": cost, "diagnostics": diag, "records": B,
            "every_record": every_record,
            "sigma_w": float(sigma_w), "sigma_v": float(sigma_v)}


# ------------------------------------------------------------------------------------------------ summaries
def error_summary(e: np.ndarray, rng, boot: int = BOOT) -> dict:
    """Median |e|, RMSE with a 95 % bootstrap interval over records, p95 of |e|, share of |e| > 1 rad, for
    errors ``e`` (B, T, n)."""
    e = np.asarray(e, dtype=np.float64)
    a = np.abs(e)
    per = np.mean(e ** 2, axis=(1, 2))
    bs = np.sqrt(per[rng.integers(0, per.size, (boot, per.size))].mean(1))
    return {"median": float(np.median(a)), "rmse": float(np.sqrt(per.mean())),
            "rmse_ci": [float(np.percentile(bs, 2.5)), float(np.percentile(bs, 97.5))],
            "p95": float(np.percentile(a, 95)), "over_1rad": float(np.mean(a > 1.0))}


def ratio_ci(e_num, e_den, rng, boot: int = BOOT) -> list:
    """95 % bootstrap interval of RMSE(num) / RMSE(den), the records resampled together."""
    pn = np.mean(np.asarray(e_num, dtype=np.float64) ** 2, axis=(1, 2))
    pd = np.mean(np.asarray(e_den, dtype=np.float64) ** 2, axis=(1, 2))
    idx = rng.integers(0, pn.size, (boot, pn.size))
    r = np.sqrt(pn[idx].mean(1) / pd[idx].mean(1))
    return [float(np.percentile(r, 2.5)), float(np.percentile(r, 97.5))]


def alignment(e: np.ndarray, bound: np.ndarray, index: np.ndarray, large: float = LARGE,
              weak_share: float = WEAK_SHARE) -> dict:
    """Do an estimator's large errors sit where the system is weakly observable? At each window start
    (``index`` into the errors' samples), per record and unmeasured coordinate: |e| against the bound b.
    ``weak``: b in the top ``weak_share`` of all windows. Returns the number of large errors (|e| > ``large``),
    the share of them that fall on weak windows (``weak_share`` if they ignore the bound), their lift (that
    share over ``weak_share``) and Spearman's rank correlation of |e| with b."""
    a = np.abs(np.asarray(e, dtype=np.float64)[:, index])                 # (B, K, n)
    b = np.asarray(bound, dtype=np.float64)
    weak = b >= np.quantile(b, 1.0 - weak_share)
    big = a > large
    n_big = int(big.sum())
    share = float(weak[big].mean()) if n_big else float("nan")
    return {"large": n_big, "windows": int(a.size), "share_weak": share, "lift": share / weak_share,
            "spearman": _spearman(a.ravel(), b.ravel())}


def _spearman(a, b) -> float:
    ra = np.argsort(np.argsort(a)).astype(float)
    rb = np.argsort(np.argsort(b)).astype(float)
    return float(np.corrcoef(ra, rb)[0, 1])


def _rmse(e) -> float:
    return float(np.sqrt(np.mean(np.asarray(e, dtype=np.float64) ** 2)))


def summarize(res: dict, seed: int = 0) -> dict:
    """{name: error_summary + ratio to the reference with its interval + alignment} for every estimator in
    ``res`` (:func:`study` or :func:`load`), and the doubling check of the reference. The ``late`` figures
    (RMSE, its interval, the ratio and its interval) count only the samples from ``t_late`` on (the
    hybrid's CUSUM start, past its anchor's transient)."""
    rng = np.random.default_rng(seed)
    E = res["errors"]
    ref = E[REFERENCE]
    late = np.asarray(res["t"]) >= float(res.get("t_late", res["t_eval"])) - 1e-9
    out = {}
    for name in (n for n in LABELS if n in E):
        s = error_summary(E[name], rng)
        s["over_ref"] = s["rmse"] / _rmse(ref)
        s["over_ref_ci"] = ratio_ci(E[name], ref, rng)
        s2 = error_summary(E[name][:, late], rng)
        s["rmse_late"], s["rmse_late_ci"] = s2["rmse"], s2["rmse_ci"]
        s["over_ref_late"] = s2["rmse"] / _rmse(ref[:, late])
        s["over_ref_late_ci"] = ratio_ci(E[name][:, late], ref[:, late], rng)
        s["alignment"] = alignment(E[name], res["bound"], res["bound_index"])
        s["us_per_sample"] = 1e6 * res["cost"][name]
        out[name] = s
    out["doubling_change"] = out["pf_2n"]["rmse"] / out["pf_n"]["rmse"] - 1.0
    for k, var in (res.get("pcrb") or {}).items():
        v = np.asarray(var, dtype=np.float64)
        out[k] = {"rmse": float(np.sqrt(v.mean())), "rmse_late": float(np.sqrt(v[:, late].mean())),
                  "ref_over": out[REFERENCE]["rmse"] / float(np.sqrt(v.mean()))}
    return out


def tables(summ: dict, t_late: float) -> tuple[list, list]:
    """The page's two tables as rows (dicts) from :func:`summarize`: the errors from ``t_eval`` on (median,
    RMSE with its interval, p95, share over 1 rad, the ratio to the reference with its interval), then the
    RMSE from ``t_late`` on, its ratio, and the cost per sample (the bounds have no cost and no per-sample
    error, so they fill only the RMSE columns)."""
    def ci(v, lo, hi):
        return f"{v:.3g} [{lo:.3g}, {hi:.3g}]"
    first, late = [], []
    for name, label in LABELS.items():
        s = summ.get(name)
        if s is None:
            continue
        first.append({"estimator": label, "median": s["median"], "RMSE [95 % CI]": ci(s["rmse"], *s["rmse_ci"]),
                      "p95": s["p95"], "> 1 rad %": 100 * s["over_1rad"],
                      "× reference [95 % CI]": ci(s["over_ref"], *s["over_ref_ci"])})
        late.append({"estimator": label, "RMSE": s["rmse_late"],
                     "× reference [95 % CI]": ci(s["over_ref_late"], *s["over_ref_late_ci"]),
                     "µs per sample": s["us_per_sample"]})
    for name, label in BOUND_LABELS.items():
        s = summ.get(name)
        if s is None:
            continue
        first.append({"estimator": label, "RMSE [95 % CI]": f"{s['rmse']:.3g}",
                      "× reference [95 % CI]": f"{s['rmse'] / summ[REFERENCE]['rmse']:.3g}"})
        late.append({"estimator": label, "RMSE": s["rmse_late"],
                     "× reference [95 % CI]": f"{s['rmse_late'] / summ[REFERENCE]['rmse_late']:.3g}"})
    return first, late


# --------------------------------------------------------------------------------------------- the artefact
def _made_with(spec: EstimationSpec, inputs: dict) -> dict:
    return {"settings": asdict(spec), "inputs": sorted(inputs.items())}


def save(res: dict, root, spec: EstimationSpec, inputs: dict) -> None:
    """The npz first, then the JSON that names its hash (a reader never pairs a new npz with an old JSON)."""
    from .artifacts import atomic_write_bytes, atomic_write_json
    npz, js = paths(root)
    buf = io.BytesIO()
    np.savez_compressed(buf, t=res["t"], bound=res["bound"], t_bound=res["t_bound"], bound_index=res["bound_index"],
                        **{f"e__{k}": v for k, v in res["errors"].items()},
                        **{f"p__{k}": v for k, v in res["pcrb"].items()})
    blob = buf.getvalue()
    atomic_write_bytes(npz, blob)
    meta = {k: res[k] for k in ("t_eval", "t_late", "window_samples", "cost", "diagnostics", "records", "sigma_w",
                                "sigma_v", "every_record")}
    atomic_write_json(js, {**meta, **_made_with(spec, inputs), "npz_sha256": hashlib.sha256(blob).hexdigest()})


def _saved_with(root):
    npz, js = paths(root)
    if not (npz.exists() and js.exists()):
        return None
    meta = json.loads(js.read_text())
    if sha256_file(npz) != meta.get("npz_sha256"):
        return None
    return {"settings": meta["settings"], "inputs": [tuple(p) for p in meta["inputs"]]}


def load(root, spec: EstimationSpec | None = None, inputs: dict | None = None) -> dict:
    """The study saved under ``root``; refused (ValueError) when made with other settings or inputs, or when
    its files do not belong together."""
    from .artifacts import require
    npz, js = paths(root)
    meta = json.loads(require(js, "estimation study").read_text())
    if sha256_file(require(npz, "estimation study")) != meta["npz_sha256"]:
        raise ValueError(f"estimation study {npz.parent}: estimation.npz is not the file estimation.json was "
                         "saved with")
    if spec is not None and inputs is not None:
        bad = config_differences(_made_with(spec, inputs), {"settings": meta["settings"],
                                                            "inputs": [tuple(p) for p in meta["inputs"]]})
        if bad:
            raise ValueError(f"estimation study {npz.parent}: made with other settings: " + "; ".join(bad))
    with np.load(npz) as z:
        errors = {k[3:]: z[k] for k in z.files if k.startswith("e__")}
        bounds = {k[3:]: z[k] for k in z.files if k.startswith("p__")}
        arrays = {k: z[k] for k in ("t", "bound", "t_bound", "bound_index")}
    return {**meta, **arrays, "errors": errors, "pcrb": bounds}


def inputs_of(observers: dict, hybrid_sha: str, data_hash: str) -> dict:
    """What decides the study besides its settings: the observers' weights, the hybrid's calibration, the
    dataset."""
    return {**{f"observer_{k}": o.weights_sha256 for k, o in sorted(observers.items())},
            "hybrid": hybrid_sha, "data": data_hash}


def run_and_save(root, spec: EstimationSpec, progress=None, **d) -> None:
    """:func:`study` on the inputs ``d`` (:func:`kkl_fdi.book.pipeline.estimation_inputs`), saved under
    ``root`` (the estimation_main job of the book's workflow)."""
    res = study(d["system"], d["t"], d["x"], d["y"], d["observers"], d["hybrid"], d["sigma_w"], d["sigma_v"], spec,
                progress=progress)
    save(res, root, spec, d["inputs"])


def obtain(root, spec: EstimationSpec, progress=None, **d) -> dict:
    """The saved study for these settings and inputs ``d`` (:func:`kkl_fdi.book.pipeline.estimation_inputs`),
    or (outside the book's workflow) a new one."""
    inputs = d["inputs"]

    def compute():
        run_and_save(root, spec, progress, **d)
        return load(root, spec, inputs)
    return obtain_artifact(f"estimation study under {paths(root)[0].parent}", _made_with(spec, inputs),
                           lambda: _saved_with(root), lambda: load(root, spec, inputs), compute,
                           maker="the estimation_main job")
