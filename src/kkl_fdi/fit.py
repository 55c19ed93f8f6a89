"""``kkl-fdi fit``: from a system to an observer folder that ``kkl-fdi detect --model`` reads (issue 27).

:func:`fit` runs the book's chain for one system, with the book's code and the notebooks' parameter names:

1. ``01_model``: the system and the observer design (:func:`kkl_fdi.book.chain.obtain_setup`);
2. ``02_data``: the training, validation, test and noisy test sets (:func:`~kkl_fdi.book.chain.obtain_datasets`);
3. ``03_observer``: the observer's training (:func:`~kkl_fdi.book.chain.obtain_observer`): the
   geometry-aware variant for a phase network, the paper's otherwise (:func:`kkl_fdi.design.variants_for`);
4. the numerical checks of the paper's Assumptions 1 and 2 (:func:`check_assumptions`): warnings, not
   refusals;
5. ``04_bounds`` and ``05_isolation``: τ_i (book eq-tau) and r_Δ (book eq-rdelta), saved beside the observer
   (:func:`kkl_fdi.calibration.calibrate_observer`);
6. ``10_long_horizon``: the daily calibration for stated false alarms per day (:func:`kkl_fdi.calibration.daily`).

Everything is made in ``<out>.partial``, an artefact folder of the book's layout (:mod:`kkl_fdi.layout`). A
stage whose artefacts are saved there for the same settings is loaded instead of rerun, so a fit that was
interrupted resumes where it stopped. Only at the end is the observer's folder, with its thresholds and
``fit.json`` (the settings, the checks, the time of each stage), renamed to ``<out>``: a folder that
``detect`` can take for complete exists only once it is.

The defaults (:func:`settings`) are the notebooks' paper-scale parameters, with the dataset sizes and the
networks' width scaled by the state's dimension (:data:`PER_STATE`: the paper's 10-node network gets exactly
the paper's values); ``profile="quick"`` (:data:`QUICK`) is a small run of a few minutes for trying things out.
"""
from __future__ import annotations

import json
import math
import os
import shutil
import time
from pathlib import Path

import numpy as np

from .layout import FIT_RECORD  # the name of the fit's record in the observer's folder

#: The stages of a fit, by the notebook whose parameters they take.
STAGES = ("01_model", "02_data", "03_observer", "04_bounds", "05_isolation", "10_long_horizon")

#: The paper-scale parameters of each stage: the notebooks' defaults (tests/test_fit.py checks them against
#: the notebooks' parameters cells). Those of :data:`PER_STATE` are scaled by the state's dimension.
PAPER = {
    "01_model": {"lambda_range": [-15.0, -21.0]},
    "02_data": {"n_train": 50, "n_val": 10, "n_test": 100, "seed_train": 1, "seed_val": 3, "seed_test": 2,
                "t_end": 30.0, "n_samples": 4000, "burn_in": 1.0, "sigma": 0.02, "noise_seed": 100},
    "03_observer": {"epochs": 40, "batch_size": 1024, "lr": 1e-3, "lambda_pde": 0.1, "pde_batch": 256,
                    "noise_v_geometry": 0.02, "hidden": 250, "layers": 3, "seed": 0, "precision": "auto"},
    "04_bounds": {"n_lip": 2000, "eval_seeds": [11, 12, 13], "calib_seeds": [5, 6], "sigma": 0.02,
                  "t_transient": 1.0, "lip_seed": 0},
    "05_isolation": {"t_c": 1.0, "sigma": 0.02, "calib_seeds": [21, 22], "eval_seeds": [31, 32, 33], "tau_f": 0.05,
                     "default_rule": "noisy"},
    "10_long_horizon": {"sigma": 0.02, "hours_calib": 6.0, "hours_eval": 24.0, "record_hours": 2.0,
                        "calib_record_hours": 2.0, "block_s": 60.0, "max_s": 1.0, "gumbel_s": 10.0, "t_start": 1.0,
                        "targets_per_day": [10.0, 1.0, 0.1], "default_per_day": 1.0,
                        "cusum_drifts": [1.0, 1.5, 2.0, 3.0], "tail_s": 60.0, "seed": 0},
}

#: (stage, parameter): (per state coordinate, at least): the paper's values for its 10 states, scaled.
PER_STATE = {("02_data", "n_train"): (5, 10), ("02_data", "n_val"): (1, 2), ("03_observer", "hidden"): (25, 64)}

#: The quick profile: what it changes from the paper's parameters. The training keeps the paper's epochs on
#: fewer records (fewer steps: on the Van der Pol oscillator 10 epochs left the unmeasured state's RMSE at about
#: 1.3 against 0.1 with 40); fewer test records, calibration seeds and long-run hours.
QUICK = {
    "02_data": {"n_train": 6, "n_val": 2, "n_test": 20},
    "04_bounds": {"n_lip": 300, "eval_seeds": [11], "calib_seeds": [5, 6]},
    "05_isolation": {"calib_seeds": [21, 22], "eval_seeds": [31]},
    "10_long_horizon": {"hours_calib": 0.25, "hours_eval": 0.5, "record_hours": 0.25, "calib_record_hours": 0.25},
}
PROFILES = {"paper": {}, "quick": QUICK}

#: The noise level σ: one value for the data, the calibrations and the long records (``fit(sigma=…)``).
SIGMA_KEYS = (("02_data", "sigma"), ("04_bounds", "sigma"), ("05_isolation", "sigma"), ("10_long_horizon", "sigma"))

#: The checks of Assumptions 1–2: a window of this many seconds for the observability Gramian, on at most
#: this many noise-free test records, a window every CHECK_EVERY_S seconds.
CHECK_WINDOW_S, CHECK_RECORDS, CHECK_EVERY_S = 1.0, 8, 0.25
#: A window is unobservable when its Gramian's condition number exceeds this.
UNOBSERVABLE_COND = 1e12
#: The injectivity check: sampled points of the test set, and the neighbours in z of each from other
#: records or more than INJ_APART_S away on its own record. Distances are relative to the typical distance
#: between two states (phases on the circle) and between two z's; a pair folds when its states lie more than
#: INJ_X apart and its ratio of state to z distance exceeds INJ_FOLD times the 99th percentile of that ratio
#: between nearby states (T's local inverse Lipschitz constant): the neighbours less than INJ_NEAR apart when
#: there are INJ_MIN_NEAR of them (every direction), else the largest over them and consecutive samples of one
#: record (along the flow).
INJ_POINTS, INJ_NEIGHBOURS, INJ_APART_S, INJ_FOLD, INJ_X, INJ_NEAR, INJ_MIN_NEAR = 2000, 16, 0.5, 20.0, 0.2, 0.05, 50



class FitError(ValueError):
    """A fit that cannot start (its message names the parameter or the folder), raised before any compute."""


def _scaled(n_x: int, stage: str, name: str, value):
    if (stage, name) not in PER_STATE:
        return value
    per, least = PER_STATE[(stage, name)]
    return max(least, int(round(per * n_x)))


def settings(system, profile: str = "paper", overrides: dict | None = None, sigma: float | None = None) -> dict:
    """{stage: {parameter: value}} of a fit of ``system``: the paper's parameters (:data:`PAPER`), scaled by
    the state's dimension (:data:`PER_STATE`), then the profile's (:data:`PROFILES`), then ``sigma`` for every
    noise level (:data:`SIGMA_KEYS`), then ``overrides`` ({stage: {parameter: value}}, the notebooks' names).
    An unknown profile, stage or parameter is a :class:`FitError` naming it."""
    if profile not in PROFILES:
        raise FitError(f"profile: unknown profile {profile!r}; choose one of {', '.join(PROFILES)}")
    out = {st: {k: _scaled(system.n_x, st, k, v) for k, v in ps.items()} for st, ps in PAPER.items()}
    for st, ps in PROFILES[profile].items():
        out[st].update(ps)
    if sigma is not None:
        if not (isinstance(sigma, (int, float)) and math.isfinite(sigma) and sigma > 0):
            raise FitError(f"sigma: must be a noise level > 0, got {sigma!r}")
        for st, k in SIGMA_KEYS:
            out[st][k] = float(sigma)
    for st, ps in (overrides or {}).items():
        if st not in out:
            raise FitError(f"set: unknown stage {st!r}; choose one of {', '.join(STAGES)}")
        for k, v in ps.items():
            if k not in out[st]:
                raise FitError(f"set: {st} has no parameter {k!r}; it has {', '.join(out[st])}")
            out[st][k] = v
    _validate(out)
    return out


def _validate(s: dict) -> None:
    """The settings' refusals that would otherwise come after minutes of compute."""
    from .longrun import LongRunSpec
    d = s["02_data"]
    for k in ("n_train", "n_val", "n_test", "n_samples"):
        if not (isinstance(d[k], int) and d[k] >= 1):
            raise FitError(f"set: 02_data.{k} must be an integer ≥ 1, got {d[k]!r}")
    if not (d["t_end"] > max(d["burn_in"], s["04_bounds"]["t_transient"], s["05_isolation"]["t_c"]) + 1.0):
        raise FitError(f"set: 02_data.t_end = {d['t_end']} s leaves no second after the burn-in and the transient")
    if not (isinstance(s["03_observer"]["epochs"], int) and s["03_observer"]["epochs"] >= 1):
        raise FitError(f"set: 03_observer.epochs must be an integer ≥ 1, got {s['03_observer']['epochs']!r}")
    from .bounds import R_DELTA_RULES
    if s["05_isolation"]["default_rule"] not in R_DELTA_RULES:
        raise FitError(f"set: 05_isolation.default_rule must be one of {R_DELTA_RULES}")
    try:
        LongRunSpec.from_parameters(s["10_long_horizon"])
    except (TypeError, ValueError) as e:
        raise FitError(f"set: 10_long_horizon.{e}") from None


# ----------------------------------------------------------------------------------------- checks
def _distances(a: np.ndarray, b: np.ndarray, periodic: bool) -> np.ndarray:
    from .utils import wrap
    d = a - b
    return np.linalg.norm(wrap(d) if periodic else d, axis=-1)


def check_assumptions(system, test, sigma: float, seed: int = 0) -> dict:
    """The paper's Assumptions 1 and 2, checked numerically on the noise-free test records (warnings, not
    refusals: the user may know better).

    * **Observability** (what a KKL observer needs for T to be injective, Andrieu and Praly 2006): the
      Gramian of windows of :data:`CHECK_WINDOW_S` s along the records (:func:`kkl_fdi.observability.window_gramian`);
      a window is unobservable when its condition number exceeds :data:`UNOBSERVABLE_COND`. Reported: that share,
      and the median and 95th percentile of the local Cramér–Rao bound at σ_v = ``sigma`` on the unmeasured
      coordinates at the window's end (:func:`~kkl_fdi.observability.local_bound`).
    * **Injectivity of T on the box** (Assumption 2 asks for the inverse T*): among the nearest neighbours in z
      of :data:`INJ_POINTS` sampled states (from other records, or more than :data:`INJ_APART_S` s away on the
      same one), pairs more than :data:`INJ_X` typical state distances apart whose ratio of state distance to z
      distance is more than :data:`INJ_FOLD` times T's local one (between nearby states): distinct states that T
      maps nearly onto each other, more than its derivative explains, a fold. Reported: their number, the
      largest ratio and the local one. A screen, not a proof: it sees only the states the test records visit.

    Returns {'observability': …, 'injectivity': …, 'warnings': [one line each]}."""
    from scipy.spatial import cKDTree

    from .observability import local_bound, window_gramian
    t = np.asarray(test.t)
    dt = float(t[1] - t[0])
    x = np.asarray(test.x[:CHECK_RECORDS], dtype=np.float64)
    ob = window_gramian(system, t, x, window=CHECK_WINDOW_S, every=max(1, int(round(CHECK_EVERY_S / dt))))
    un = [j for j in range(system.n_x) if j not in system.measured]
    bad = ob.cond > UNOBSERVABLE_COND
    obs_rep = {"window_s": CHECK_WINDOW_S, "records": int(x.shape[0]), "windows": int(bad.size),
               "unobservable_share": float(bad.mean()), "cond_median": float(np.median(ob.cond))}
    if un:
        b = local_bound(ob, sigma, coords=un, at="end")
        fin = b[np.isfinite(b)]
        obs_rep.update(bound_median=float(np.median(fin)) if fin.size else math.inf,
                       bound_p95=float(np.percentile(fin, 95)) if fin.size else math.inf, sigma_v=float(sigma))
    warnings = []
    if bad.mean() > 0.05:
        warnings.append(f"observability: the Gramian of {CHECK_WINDOW_S:g}-s windows is singular (condition number "
                        f"> {UNOBSERVABLE_COND:.0e}) on {100 * bad.mean():.0f} % of {bad.size} windows: the readings "
                        "do not determine the state there, and no observer can estimate it")
    # injectivity of T: nearest neighbours in z
    m = test.mask
    xs, zs = np.asarray(test.x)[:, m], np.asarray(test.z)[:, m]
    R, S = xs.shape[:2]
    X, Z = xs.reshape(R * S, -1), zs.reshape(R * S, -1)
    rec, pos = np.repeat(np.arange(R), S), np.tile(np.arange(S), R)
    rng = np.random.default_rng(seed)
    pick = rng.choice(R * S, min(INJ_POINTS, R * S), replace=False)
    ref = rng.choice(R * S, (2, min(INJ_POINTS, R * S)))
    periodic = bool(system.phase_symmetric)
    sz = float(np.median(np.linalg.norm(Z[ref[0]] - Z[ref[1]], axis=-1)))
    sx = float(np.median(_distances(X[ref[0]], X[ref[1]], periodic)))
    k = min(INJ_NEIGHBOURS + 1, R * S)
    dz, nb = cKDTree(Z).query(Z[pick], k=k)
    apart = (rec[nb] != rec[pick][:, None]) | (np.abs(pos[nb] - pos[pick][:, None]) * dt > INJ_APART_S)
    dx = _distances(X[nb], X[pick][:, None], periodic)
    rel_z, rel_x = dz / max(sz, 1e-300), dx / max(sx, 1e-300)
    ratio = np.where(apart, rel_x / np.maximum(rel_z, 1e-12), 0.0)
    # the local inverse Lipschitz constant: the next sample on the same record (T's derivative)
    nxt = pick[pos[pick] < S - 1]
    local = (_distances(X[nxt + 1], X[nxt], periodic) / max(sx, 1e-300)
             / np.maximum(np.linalg.norm(Z[nxt + 1] - Z[nxt], axis=-1) / max(sz, 1e-300), 1e-12))
    # and between states close to each other (other records, or far along this one), which sees every direction
    near = ratio[apart & (rel_x < INJ_NEAR)]
    if near.size >= INJ_MIN_NEAR:
        loc = float(np.percentile(near, 99))
    else:
        local = np.concatenate([local, near])
        loc = float(local.max()) if local.size else math.inf
    coll = (ratio > INJ_FOLD * loc) & (rel_x > INJ_X)
    inj = {"points": int(pick.size), "collisions": int(coll.any(axis=1).sum()), "worst_ratio": float(ratio.max()),
           "local_ratio_p99": loc, "z_scale": sz, "x_scale": sx}
    if inj["collisions"]:
        i = int(np.argmax(coll.any(axis=1)))
        j = int(np.argmax(coll[i]))
        warnings.append(f"injectivity: T folds the box numerically: {inj['collisions']} of {pick.size} sampled states "
                        f"have another state {rel_x[i, j]:.2f} typical state distances away whose z is only "
                        f"{rel_z[i, j]:.2g} typical z distances away, a ratio {ratio[i, j]:.3g} that is more than "
                        f"{INJ_FOLD:g}× T's local one ({loc:.3g}); the observer cannot tell them apart")
    return {"observability": obs_rep, "injectivity": inj, "warnings": warnings}


# ----------------------------------------------------------------------------------------- the fit
def _resolve(system):
    from .systems import System, load_system, make_system
    if isinstance(system, System):
        try:            # the saved observer rebuilds its system from this record: it must work now
            make_system(system.config)
        except (KeyError, TypeError, ValueError) as e:
            raise FitError(f"system: {system.name} cannot be rebuilt from its record ({type(e).__name__}: {e}); "
                           "declare it in a file and give its reference (path/to/file.py:Name), or load it with "
                           "kkl_fdi.systems.load_system") from None
        return system
    if isinstance(system, str):
        from .systems import BUILTIN
        return load_system(BUILTIN.get(system, system))
    raise FitError(f"system: expected a reference (path/to/file.py:Name, module:Name) or a System, got "
                   f"{type(system).__name__}")


def partial_dir(out) -> Path:
    """The work folder of a fit into ``out``: ``<out>.partial`` beside it."""
    out = Path(out)
    return out.with_name(out.name + ".partial")


def fit(system, out, profile: str = "paper", overrides: dict | None = None, sigma: float | None = None,
        log=print, progress: bool = False, keep_work: bool = False) -> dict:
    """Fit an observer, its thresholds and its daily calibration for ``system`` into the folder ``out``
    (module docstring), and return its record (``fit.json``: the settings, the checks and the seconds of each
    stage).

    ``system``: a :class:`kkl_fdi.systems.System`, a reference ``path/to/file.py:Name`` or ``module:Name``
    (:func:`kkl_fdi.systems.load_system`), or the name of one of the package's systems. ``profile``, ``sigma``,
    ``overrides``: :func:`settings`. ``log``: called with one line per stage; ``progress``: the training's
    progress bar. ``keep_work``: keep ``<out>.partial`` (the datasets and the long records) after success.
    ``out`` must not exist yet; an interrupted fit resumes from ``<out>.partial`` when called again. Every
    refusal (:class:`FitError`, :class:`kkl_fdi.systems.SystemFileError`) comes before any compute."""
    from . import chain
    from .artifacts import atomic_write_json
    from .calibration import calibrate_observer, cusum_standardisation, daily
    from .design import ObserverDesign, variants_for
    from .fdi import noisy_twins
    from .layout import observer_dir
    from .longrun import LongRunSpec
    from .utils import cpu_name
    out = Path(out)
    if out.exists():
        raise FitError(f"out: {out} exists; fit writes a new folder (remove it, or name another)")
    if not out.parent.is_dir():
        raise FitError(f"out: the folder {out.parent} does not exist")
    system = _resolve(system)
    s = settings(system, profile, overrides, sigma)
    work = partial_dir(out)
    work.mkdir(exist_ok=True)
    seconds, t_all = {}, time.perf_counter()
    resumed = (work / "setup.json").exists()
    log(f"fit: {system.name} (n_x = {system.n_x}, {system.n_y} sensor(s)), profile {profile}; working in {work}"
        + (" (resuming)" if resumed else ""))

    def stage(k: int, name: str, what: str):
        log(f"[{k}/6] {name}: {what}")
        return time.perf_counter()

    t0 = stage(1, "01_model", "system and observer design")
    design = ObserverDesign(system.n_x, system.n_y, tuple(s["01_model"]["lambda_range"]))
    chain.obtain_setup(system, design, work)
    seconds["01_model"] = time.perf_counter() - t0

    t0 = stage(2, "02_data", f"{s['02_data']['n_train']} training, {s['02_data']['n_val']} validation and "
               f"{s['02_data']['n_test']} test records of {s['02_data']['t_end']:g} s")
    sets, _, how = chain.obtain_datasets(work, **s["02_data"])
    seconds["02_data"] = time.perf_counter() - t0
    log(f"      {how} in {seconds['02_data']:.1f} s")

    variant = variants_for(system)[-1]
    t0 = stage(3, "03_observer", f"training the {variant} observer ({s['03_observer']['epochs']} epochs)")
    obs, how = chain.obtain_observer(variant, work, progress=progress,
                                        **chain.observer_settings(variant, s["03_observer"]))
    seconds["03_observer"] = time.perf_counter() - t0
    log(f"      {how} in {seconds['03_observer']:.1f} s")
    obs_dir = observer_dir(variant, work)

    t0 = stage(4, "checks", "Assumptions 1 and 2 (observability, injectivity of T)")
    checks = check_assumptions(system, sets["test"], s["02_data"]["sigma"])
    seconds["checks"] = time.perf_counter() - t0
    for w in checks["warnings"]:
        log(f"      warning: {w}")

    t0 = stage(5, "04_bounds, 05_isolation", "detection thresholds τ_i and isolation threshold r_Δ")
    b, i = s["04_bounds"], s["05_isolation"]
    th = calibrate_observer(obs, obs_dir, sets["test"], sets["test_noisy"], sigma=b["sigma"],
                            detection_calib_seeds=b["calib_seeds"], detection_eval_seeds=b["eval_seeds"],
                            isolation_calib_seeds=i["calib_seeds"], isolation_eval_seeds=i["eval_seeds"],
                            t_transient=b["t_transient"], t_c=i["t_c"], tau_f=i["tau_f"], n_lip=b["n_lip"],
                            lip_seed=b["lip_seed"], default_rule=i["default_rule"])
    seconds["04_05_thresholds"] = time.perf_counter() - t0

    spec = LongRunSpec.from_parameters(s["10_long_horizon"])
    t0 = stage(6, "10_long_horizon", f"daily calibration on {spec.hours_calib:g} h, validated on {spec.hours_eval:g} h "
               "of fault-free records")
    cus = cusum_standardisation(obs, spec)
    starts = noisy_twins(system, design, sets["test"], i["calib_seeds"], spec.sigma)   # starts from the box
    shown = set()

    def blocks(done: int, total: int):           # a line at each quarter of the long records
        q = 4 * done // total
        if q not in shown and q > 0:
            shown.add(q)
            log(f"      long records: {25 * q} % ({time.perf_counter() - t0:.0f} s)")
    summ = daily(obs, obs_dir, work, spec, cus, progress=blocks, starts=starts)
    seconds["10_long_horizon"] = time.perf_counter() - t0
    key = summ["default"]
    val = summ["validation"][key]["any"]
    log(f"      {spec.default_per_day:g} false alarm(s)/day target: measured {val['per_day']:.3g} per day "
        f"over {summ['validation'][key]['hours']:.3g} h")

    record = {"system": system.config, "name": system.name, "profile": profile, "variant": variant,
              "settings": s, "checks": checks, "warnings": checks["warnings"],
              "thresholds": {"tau_empirical": th["detection"]["tau_empirical"], "r_delta": th["isolation"]["r_delta"],
                             "daily_default": key, "daily_measured_per_day": val["per_day"],
                             "daily_measured_per_day_95ci": val["per_day_95ci"]},
              "seconds": {**seconds, "total": time.perf_counter() - t_all}, "resumed": resumed,
              "cpu": cpu_name(), "date": time.strftime("%Y-%m-%d")}
    atomic_write_json(obs_dir / FIT_RECORD, record)
    os.replace(obs_dir, out)                      # the complete folder appears at once
    if not keep_work:
        shutil.rmtree(work, ignore_errors=True)
    log(f"fit: done in {record['seconds']['total']:.0f} s: {out} (kkl-fdi detect FILE.csv --model {out})")
    return record


#: The page "Your own system" and :func:`assess`: fault records start from Latin-hypercube points of seeds
#: offset by this (away from the fit's datasets, seeds 1–3, and the long records), and fault-free ones by
#: this plus 500.
ASSESS_SEED_OFFSET = 90_000


def assess(model_dir, records: int = 20, seeds: int = 10, kinds=("bias", "sigmoid", "failure"),
           magnitude: float = 0.5, onset=(10.0, 20.0), t_end: float = 30.0, t_eval: float = 2.0,
           methods=("paper", "cusum-r"), sigma: float | None = None, sigmoid_rate: float = 2.0) -> dict:
    """What a fitted observer (:func:`fit`) gives on records it has never seen, at its noise level ``sigma``
    (default: the fit's):

    * ``estimation``: the error of the unmeasured coordinates (on the circle for a phase network) over
      ``records`` fault-free noisy records of ``t_end`` s, from ``t_eval`` s on: median, RMSE and 95th
      percentile of |x̂_j − x_j|, and the share of samples more than 1 unit off; ``example``: the first record's
      t, x and x̂, for a figure;
    * ``benchmark``: for each fault kind of ``kinds`` on each sensor, ``seeds`` records with the fault of
      ``magnitude`` starting at a time drawn in ``onset`` (a sigmoid of steepness ``sigmoid_rate``, the book's
      benchmark's), and 2·``seeds`` fault-free records, decided by
      ``kkl-fdi detect``'s detector (:meth:`kkl_fdi.fdi.Detector.from_saved`) with each method of
      ``methods`` at its default daily calibration: per kind and method, the share detected after the onset,
      the share whose first isolated sensor is the faulty one, the median delay, and the share of fault-free
      records with an alarm (rows of dictionaries);
    * ``case``: the first bias record (sensor 1) as the default method decides it, for a figure.
    """
    from .data import lhs
    from .fdi import Detector
    from .observer import KKLObserver
    from .scenario import simulate_batch
    from .utils import wrap
    rec = load_record(model_dir)
    if rec is None:
        raise FitError(f"model_dir: {model_dir} holds no fit.json; assess reads what kkl-fdi fit made")
    obs = KKLObserver.load(model_dir)
    system = obs.system
    sigma = float(rec["settings"]["02_data"]["sigma"] if sigma is None else sigma)
    dt = float(obs.meta["dt"])
    t = dt * np.arange(int(round(t_end / dt)) + 1)
    n_y, n_x = system.n_y, system.n_x

    def batch(n, base, faults=None):
        x0 = lhs(n, system.box, n_x, base)
        rng = np.random.default_rng(base)
        w, v = rng.standard_normal((n, t.size - 1, n_x)), rng.standard_normal((n, t.size, n_y))
        return simulate_batch(system, x0, t, sigma, w, v, faults)

    # the estimation error on fault-free records
    free = batch(records, ASSESS_SEED_OFFSET + 500)
    est = obs.estimate(t, free["y"])
    un = [j for j in range(n_x) if j not in system.measured]
    m = t >= t_eval
    e = est.x_hat[:, m][..., un] - free["x"][:, m][..., un]
    e = np.abs(wrap(e) if system.phase_symmetric else e)
    estimation = {"records": int(records), "t_eval": float(t_eval), "coordinates": [j + 1 for j in un],
                  "median": float(np.median(e)), "rmse": float(np.sqrt(np.mean(e ** 2))),
                  "p95": float(np.percentile(e, 95)), "over_1": float(np.mean(e > 1.0)),
                  "per_coordinate_rmse": np.sqrt(np.mean(e ** 2, axis=(0, 1))).tolist(),
                  "example": {"t": t, "x": free["x"][0], "x_hat": est.x_hat[0]}}
    # the benchmark: faulty records of each kind and sensor, and fault-free ones
    rng = np.random.default_rng(ASSESS_SEED_OFFSET)
    cells = [(k, i) for k in kinds for i in range(1, n_y + 1)]
    faults = [[{"kind": k, "sensor": i, "onset": float(rng.uniform(*onset)),
                "magnitude": 0.0 if k == "failure" else float(magnitude),
                **({"rate": float(sigmoid_rate)} if k == "sigmoid" else {})}] for k, i in cells for _ in range(seeds)]
    faulty = batch(len(faults), ASSESS_SEED_OFFSET + 1, faults)
    clean = batch(2 * seeds, ASSESS_SEED_OFFSET + 2)
    rows, case = [], None
    for method in methods:
        det = Detector.from_saved(model_dir, method=method, obs=obs)
        fa = [det.run(t, clean["y"][b]).detection_time is not None for b in range(2 * seeds)]
        by_kind = {}
        for b, fl in enumerate(faults):
            f = fl[0]
            res = det.run(t, faulty["y"][b])
            d = res.detection_time
            hit = d is not None and d >= f["onset"]
            iso = res.isolation_times
            first = min(iso, key=iso.get) if iso else None
            by_kind.setdefault(f["kind"], []).append((hit, hit and first == f["sensor"],
                                                      d - f["onset"] if hit else None))
            if case is None and method == methods[0] and f["kind"] == "bias":
                case = {"t": t, "y": faulty["y"][b], "y_hat": res.y_hat, "r": res.r, "tau": np.asarray(res.tau),
                        "fault": f, "detected_at": d, "isolated": {int(k): float(v) for k, v in iso.items()},
                        "method": method}
        for kind, v in by_kind.items():
            delays = [x[2] for x in v if x[2] is not None]
            rows.append({"method": method, "kind": kind, "records": len(v),
                         "detected": float(np.mean([x[0] for x in v])),
                         "isolated": float(np.mean([x[1] for x in v])),
                         "median_delay_s": float(np.median(delays)) if delays else float("nan"),
                         "false_alarms": float(np.mean(fa)), "fault_free_records": len(fa)})
    return {"estimation": estimation, "benchmark": rows, "case": case, "sigma": sigma,
            "magnitude": float(magnitude), "seeds": int(seeds), "kinds": list(kinds), "onset": list(onset),
            "t_end": float(t_end)}


def system_source(ref: str) -> str:
    """The text of the file that declares the system ``ref`` (``path/to/file.py:Name`` or ``module:Name``)."""
    import importlib.util

    from .systems import BUILTIN, SystemFileError, _split_ref
    where, _ = _split_ref(BUILTIN.get(ref, ref))
    if where.endswith(".py") or "/" in where:
        return Path(where).expanduser().read_text()
    spec = importlib.util.find_spec(where)
    if spec is None or not spec.origin:
        raise SystemFileError(f"system module {where}: cannot be found")
    return Path(spec.origin).read_text()


def load_record(model_dir) -> dict | None:
    """The ``fit.json`` of an observer folder that :func:`fit` made, None for one the book's build made."""
    p = Path(model_dir) / FIT_RECORD
    return json.loads(p.read_text()) if p.exists() else None
