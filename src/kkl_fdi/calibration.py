"""The thresholds of one observer, computed in one place for the book and for ``kkl-fdi fit``.

* **Detection** (book eq-tau, notebook 04): the constants of τ_i from the Lipschitz bounds
  (:func:`lipschitz_constants`, :func:`kkl_fdi.bounds.detection_constants`), then τ^emp_i from noisy
  fault-free calibration runs and the false alarms of each form of τ on separate runs
  (:func:`empirical_detection`); :func:`detection_values` and :func:`detection_config` are what
  ``thresholds_detection.json`` keeps.
* **Isolation** (book eq-rdelta, notebook 05): r_Δ by each rule of :data:`kkl_fdi.bounds.R_DELTA_RULES` and
  its false isolations (:func:`isolation_study`); :func:`isolation_values`, :func:`isolation_config`.
* **Daily** (the long-horizon page's calibration, for an observer outside the book's build):
  :func:`cusum_standardisation` of r_i on the first minutes of the long calibration records (the benchmark's
  rule, :func:`kkl_fdi.benchmark.rules.calibrate`) and :func:`daily` (the long fault-free records of
  :mod:`kkl_fdi.longrun`, calibrated and validated the same way as in the book).

:func:`calibrate_observer` runs detection and isolation in the notebooks' order and saves both sections; the
notebooks call the same functions one step at a time, with their figures in between.
"""
from __future__ import annotations

import numpy as np

from . import bounds
from .fdi import false_alarm_fractions, noisy_twins, residuals
from .thresholds import save_thresholds

#: The forms of the detection threshold whose false alarms notebook 04 counts.
TAU_FORMS = ("tau", "tau_printed", "tau_empirical")
#: What ``thresholds_detection.json`` keeps of the detection constants.
DETECTION_KEYS = ("tau", "tau_printed", "tau_empirical", "v_bar", "w_bar", "psi", "eps", "eps_star", "eps_star_y",
                  "l_theta", "l_eta", "l_yhat", "kappa_V", "c", "norm_B")
#: The key of the conservatism ratio τ / max observed r in a false-alarm entry.
CONSERVATISM = "τ / max observed r (conservatism)"


# ----------------------------------------------------------------------------------------- detection
def lipschitz_pairs(test, n_lip: int, seed: int = 0):
    """The ``n_lip`` (x, z) pairs of the test set (after its burn-in) at which notebook 04 samples the
    Lipschitz lower bounds: drawn without replacement with ``seed``."""
    x_all, z_all = test.pairs()
    if not 1 <= n_lip <= len(x_all):
        raise ValueError(f"n_lip: need 1 … {len(x_all)} test pairs, got {n_lip}")
    idx = np.random.default_rng(seed).choice(len(x_all), n_lip, replace=False)
    return x_all[idx], z_all[idx]


def lipschitz_constants(lip: dict) -> dict:
    """The certified (averaged) Lipschitz bounds of :func:`kkl_fdi.lipschitz.lipschitz_table` that τ_i uses:
    {'l_theta', 'l_eta', 'l_yhat'}."""
    return {"l_theta": lip["T_theta"]["averaged"], "l_eta": lip["T_eta_star"]["averaged"],
            "l_yhat": lip["z_to_yhat"]["averaged"]}


def empirical_detection(obs, consts: dict, runs, calib, t, t_transient: float):
    """τ^emp_i (:func:`kkl_fdi.bounds.tau_empirical`) from the residuals of the noisy fault-free ``calib``
    runs after ``t_transient``, added to ``consts`` (the constants of
    :func:`kkl_fdi.bounds.detection_constants`, changed in place), and the false alarms of each form of τ
    (:data:`TAU_FORMS`) on the separate ``runs``: {form: {'runs with a false alarm', 'samples over τ',
    CONSERVATISM}}. Returns (false alarms, the residuals of ``runs`` (runs, T, n_y))."""
    t = np.asarray(t)
    m = t >= t_transient
    r = np.concatenate([residuals(obs, ds.t, ds.y) for ds in runs])
    r_cal = np.concatenate([residuals(obs, ds.t, ds.y) for ds in calib])
    consts["tau_empirical"] = bounds.tau_empirical(r_cal, t, t_transient)
    r_max = r[:, m].max(axis=(0, 1))
    fa = {}
    for form in TAU_FORMS:
        tau = np.asarray(consts[form])
        runs_fa, samples_fa = false_alarm_fractions(r, tau, m)
        fa[form] = {"runs with a false alarm": runs_fa, "samples over τ": samples_fa,
                    CONSERVATISM: float((tau / r_max).min())}
    return fa, r


def detection_values(consts: dict, fa: dict) -> dict:
    """The values of ``thresholds_detection.json``: :data:`DETECTION_KEYS` of ``consts`` and the share of
    runs with a false alarm of each form of τ (``fa`` of :func:`empirical_detection`)."""
    vals = {k: consts[k] for k in DETECTION_KEYS}
    vals["false_alarm_runs"] = {f: fa[f]["runs with a false alarm"] for f in TAU_FORMS}
    return vals


def detection_config(obs, test, test_noisy, calib_seeds) -> dict:
    """The configuration ``thresholds_detection.json`` was computed for (the observer, weights hash included)."""
    return {"observer": obs.config(), "sigma_w": test_noisy.config["sigma_w"], "sigma_v": test_noisy.config["sigma_v"],
            "test_seed": test.config["seed"], "calib_seeds": list(calib_seeds)}


# ----------------------------------------------------------------------------------------- isolation
def isolation_study(obs, t, y_clean, calib, evalr, t_c: float, tau_f: float) -> dict:
    """r_Δ of each rule (:func:`kkl_fdi.bounds.r_delta_rules`: the noise-free residuals of ``y_clean``, the
    noisy ``calib`` runs) after ``t_c``, and under 'fa' the false isolations of each rule on the separate noisy
    runs ``evalr`` ({rule: (runs, samples)}); with the residuals 'r_clean' and 'r_ev'."""
    t = np.asarray(t)
    dt = float(t[1] - t[0])
    m = t >= t_c
    r_clean = residuals(obs, t, y_clean)
    r_cal = np.concatenate([residuals(obs, t, d.y) for d in calib])
    r_ev = np.concatenate([residuals(obs, t, d.y) for d in evalr])
    res = bounds.r_delta_rules(r_clean, r_cal, t, t_c, tau_f)
    res["fa"] = {rule: false_alarm_fractions(bounds.isolation_statistic(r_ev, dt, rule, tau_f), res[rule]["r_delta"], m)
                 for rule in bounds.R_DELTA_RULES}
    res.update(r_clean=r_clean, r_ev=r_ev)
    return res


def isolation_values(res: dict, default_rule: str, tau_f: float, t_c: float) -> dict:
    """The values of ``thresholds_isolation.json``: r_Δ of ``default_rule`` (the one ``kkl-fdi detect`` uses),
    every rule's, and their false isolations (``res`` of :func:`isolation_study`)."""
    if default_rule not in bounds.R_DELTA_RULES:
        raise ValueError(f"default_rule: unknown rule {default_rule!r}; choose one of {bounds.R_DELTA_RULES}")
    return {"r_delta": res[default_rule]["r_delta"], "rule": default_rule, "r_delta_paper": res["paper"]["r_delta"],
            "r_delta_noisy": res["noisy"]["r_delta"], "r_delta_filtered": res["filtered"]["r_delta"], "tau_f": tau_f,
            "t_c": t_c, "false_isolation_runs": {k: res["fa"][k][0] for k in bounds.R_DELTA_RULES}}


def isolation_config(obs, t_c: float, sigma: float, calib_seeds, tau_f: float, dt: float) -> dict:
    """The configuration ``thresholds_isolation.json`` was computed for."""
    return {"observer": obs.config(), "t_c": t_c, "sigma": sigma, "calib_seeds": list(calib_seeds), "tau_f": tau_f,
            "dt": dt}


# ----------------------------------------------------------------------------------------- both
def calibrate_observer(obs, obs_dir, test, test_noisy, *, sigma: float = 0.02, detection_calib_seeds=(5, 6),
                       detection_eval_seeds=(11, 12, 13), isolation_calib_seeds=(21, 22),
                       isolation_eval_seeds=(31, 32, 33), t_transient: float = 1.0, t_c: float = 1.0,
                       tau_f: float = 0.05, n_lip: int = 2000, lip_seed: int = 0, default_rule: str = "noisy") -> dict:
    """Notebooks 04 and 05 for one observer, without their figures: the detection constants and τ^emp_i, r_Δ
    by each rule, their false alarms, both saved beside the observer in ``obs_dir``. The parameters are the
    notebooks' (04: ``calib_seeds``, ``eval_seeds``, ``t_transient``, ``n_lip``, ``lip_seed``; 05: ``calib_seeds``,
    ``eval_seeds``, ``t_c``, ``tau_f``, ``default_rule``), with their defaults. Returns {'detection': values,
    'isolation': values, 'fa': the detection false alarms}."""
    from .lipschitz import lipschitz_table
    if default_rule not in bounds.R_DELTA_RULES:   # before any compute
        raise ValueError(f"default_rule: unknown rule {default_rule!r}; choose one of {bounds.R_DELTA_RULES}")
    system, design = obs.system, obs.design
    x, z = lipschitz_pairs(test, n_lip, lip_seed)
    lip = lipschitz_table(obs, x, z)
    consts = bounds.detection_constants(obs, test, test_noisy, lipschitz_constants(lip),
                                        test_noisy.config["v_abs_max"], test_noisy.config["w_abs_max"])
    runs = noisy_twins(system, design, test, list(detection_eval_seeds), sigma)
    calib = noisy_twins(system, design, test, list(detection_calib_seeds), sigma)
    fa, _ = empirical_detection(obs, consts, runs, calib, test.t, t_transient)
    det = detection_values(consts, fa)
    save_thresholds(obs_dir, "detection", det, detection_config(obs, test, test_noisy, detection_calib_seeds))
    icalib = noisy_twins(system, design, test, list(isolation_calib_seeds), sigma)
    ievalr = noisy_twins(system, design, test, list(isolation_eval_seeds), sigma)
    res = isolation_study(obs, test.t, test.y, icalib, ievalr, t_c, tau_f)
    iso = isolation_values(res, default_rule, tau_f, t_c)
    save_thresholds(obs_dir, "isolation", iso, isolation_config(obs, t_c, sigma, isolation_calib_seeds, tau_f,
                                                                 test.dt))
    return {"detection": det, "isolation": iso, "fa": fa, "lipschitz": lip}


# ----------------------------------------------------------------------------------------- daily
def cusum_standardisation(obs, spec, minutes: float = 10.0, drift: float = 1.0) -> dict:
    """{'mu', 'sd', 'drift'} of the CUSUM on r_i for the long run of ``spec``: the mean and standard deviation of
    each sensor's residual from ``spec.t_start`` on, over the first ``minutes`` of the long calibration records
    themselves (:func:`kkl_fdi.longrun.simulate_blocks`, the same seeds), as the benchmark standardises it on its
    fault-free calibration records (:func:`kkl_fdi.benchmark.rules.calibrate`); ``drift`` ν in units of s_i.

    Not the 30-s test records: those start anywhere in the box, and a system that settles on an attractor (a
    limit cycle) has larger residuals in that transient than in hours of operation, so that a CUSUM
    standardised on them would never rise, and its maxima could not be fitted."""
    from .longrun import grid, simulate_blocks
    dt = obs.meta["dt"]
    g = grid(spec, dt, "calib")
    want = max(1, min(g["n_blocks"], int(np.ceil(60.0 * minutes / g["block_s"] - 1e-9))))
    ts, ys = [], []
    for k, (t, _x, y) in enumerate(simulate_blocks(obs.system, spec, ("calib",), dt)):
        ts.append(t), ys.append(y)
        if k + 1 == want:
            break
    t, y = np.concatenate(ts), np.concatenate(ys, axis=1)
    r = residuals(obs, t, y)
    u = r[:, t >= spec.t_start - 1e-12]
    return {"mu": u.mean(axis=(0, 1)).astype(np.float64).tolist(),
            "sd": (u.std(axis=(0, 1)).astype(np.float64) + 1e-12).tolist(), "drift": float(drift)}


#: Why an observer fitted outside the book defaults to the paper's rule: the book ranks the methods on its
#: fault benchmark (:func:`kkl_fdi.longrun.choice.choose_method`), which ``kkl-fdi fit`` does not run.
FIT_METHOD_RULE = ("kkl-fdi fit runs no fault benchmark to rank the methods, so `kkl-fdi detect` defaults to the "
                   "paper's rule (τ_i, r_Δ) at its daily calibration; --method cusum-r takes the CUSUM's")


def start_maxima(obs, cusum: dict, starts, t_start: float) -> np.ndarray:
    """The largest CUSUM statistic g_i from ``t_start`` on, per record of ``starts`` (datasets of fault-free
    noisy records, each a start of the observer from a point of the box): (records, n_y), as
    :func:`kkl_fdi.longrun.start_maxima` measures it on the benchmark's calibration records in the book."""
    from .benchmark.rules import cusum as cusum_statistic
    out = []
    for ds in starts:
        t = np.asarray(ds.t)
        k = int(np.argmax(t >= t_start - 1e-12))
        g = cusum_statistic(residuals(obs, t, ds.y), cusum["mu"], cusum["sd"], np.asarray(cusum["drift"], float), k)
        out.append(g[:, k:].max(axis=1))
    return np.concatenate(out)


def daily(obs, obs_dir, root, spec, cusum: dict, progress=None, starts=None) -> dict:
    """The long-run calibration of an observer outside the book's build (``kkl-fdi fit``): the fault-free
    records of ``spec`` (:class:`kkl_fdi.longrun.LongRunSpec`) run through the observer with the CUSUM
    standardisation ``cusum`` (:func:`cusum_standardisation`), saved under ``root/longrun`` (a part saved for
    these settings and weights is reused, so an interrupted fit resumes), calibrated per target and validated
    on the independent records (:func:`kkl_fdi.longrun.summarize`), and saved as ``thresholds_daily.json``
    beside the observer. The 30-s thresholds must be saved first. With ``starts`` (datasets of fault-free
    records from the box), each h_i of the CUSUM is raised to at least its largest g_i over them
    (:func:`start_maxima`, :func:`kkl_fdi.longrun.with_start`): a start of the observer is a transient that
    hours of operation visit once, and the book's build corrects for it the same way. Returns the summary."""
    from .longrun import PARTS, load_part, part_stem, run_parts, save_part, summarize
    from .thresholds import daily_values, short_thresholds
    cfg = obs.config()
    parts = {}
    for name in PARTS:
        try:
            parts[name] = load_part(part_stem(root, name), spec, cfg)
            saved = parts[name].get("cusum") or {}
            if {k: saved.get(k) for k in cusum} != {k: np.asarray(v, dtype=np.float64).tolist()
                                                     for k, v in cusum.items()}:
                del parts[name]
        except (FileNotFoundError, ValueError):
            pass
    if len(parts) < len(PARTS):
        for name, part in run_parts(obs, spec, tuple(PARTS), obs.meta["dt"], progress=progress,
                                    cusum=cusum).items():
            save_part(part, part_stem(root, name), spec, cfg)
            parts[name] = load_part(part_stem(root, name), spec, cfg)
    summ = summarize(parts["calib"], parts["eval"], spec, short_thresholds(obs_dir))
    if starts is not None and "cusum" in summ:
        from .longrun import with_start
        summ["cusum"] = with_start(summ["cusum"], start_maxima(obs, summ["cusum"]["settings"], starts, spec.t_start),
                                   parts["eval"])
    summ["method"] = {"default": "paper", "rule": FIT_METHOD_RULE}
    summ["spec"], summ["observer"] = spec.to_dict(), cfg
    save_thresholds(obs_dir, "daily", daily_values(summ), {"observer": cfg, "spec": spec.to_dict()})
    return summ
