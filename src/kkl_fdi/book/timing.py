"""Speed measurements for the spine (run by ``perf/spine.py`` and the performance page), and the page's
speed goals with their verdicts.

Each measuring function returns seconds measured in the same process, so ratios compare like with like.
:data:`GOALS` lists the goals (a target, a direction, a unit and the name of the measured value);
:func:`goal_table` judges the measurements against them and :func:`goal_notes` writes a line on each goal
missed, from the breakdowns that :func:`integrators`, :func:`detector_speed` and the benchmark's own
timing measure.
"""
from __future__ import annotations

import math
import time
from dataclasses import dataclass

import numpy as np
import torch
from scipy.integrate import solve_ivp

from ..data import lhs
from ..design import ObserverDesign
from ..models import build_maps, fit_stats
from ..simulate import PAPER_DT, PAPER_N_SAMPLES, PAPER_T_END, rk4, time_grid
from ..systems import kuramoto
from ..training import pde_residual, pde_residual_jacobian


def _best(fn, repeat: int) -> float:
    best = np.inf
    for _ in range(repeat):
        t0 = time.perf_counter()
        fn()
        best = min(best, time.perf_counter() - t0)
    return best


def integrators(n_traj: int = 100, n_samples: int = PAPER_N_SAMPLES, t_end: float = PAPER_T_END, rtol: float = 1e-8,
                n_ivp: int | None = None) -> dict:
    """Batched RK4 for ``n_traj`` trajectories vs ``solve_ivp`` (DOP853, one call per trajectory); also
    RK4 on one trajectory alone (``rk4_one_s``), which tells the per-step overhead from the arithmetic.

    ``n_ivp`` < n_traj times solve_ivp on that many trajectories and scales linearly (stated in the
    result) to keep the benchmark short.
    """
    system = kuramoto()
    t = time_grid(t_end, n_samples)
    x0 = lhs(n_traj, system.box, system.n_x, seed=0)
    t_rk4 = _best(lambda: rk4(system, x0, t), 2)
    t_rk4_one = _best(lambda: rk4(system, x0[:1], t), 2)
    n_ivp = n_traj if n_ivp is None else min(n_ivp, n_traj)
    fn = lambda: [solve_ivp(lambda _t, x: system.f(x), (t[0], t[-1]), x, method="DOP853", t_eval=t,  # noqa
                            rtol=rtol, atol=rtol) for x in x0[:n_ivp]]
    t_ivp = _best(fn, 1) * n_traj / n_ivp
    return {"rk4_s": t_rk4, "rk4_one_s": t_rk4_one, "solve_ivp_s": t_ivp, "ratio": t_ivp / t_rk4,
            "n_traj": n_traj, "n_ivp_timed": n_ivp, "rtol": rtol, "n_samples": int(t.size)}


def pde_step(batch: int = 256, repeat: int = 3) -> dict:
    """One PDE-loss training step (forward + backward) at ``batch``: JVP vs full batch Jacobian.

    The full batch Jacobian ∂T(X)/∂X of the whole batch, built as the authors' code did with
    ``torch.autograd.functional.jacobian`` and detached (so no gradient flows through the PDE term's
    derivative part), has batch² · n_z · n_x entries and needs batch · n_z backward passes.
    """
    system = kuramoto()
    design = ObserverDesign(10, 5)
    rng = np.random.default_rng(0)
    x = rng.uniform(-2, 2, (batch, 10))
    z = rng.normal(size=(batch, design.n_z))
    stats = fit_stats("paper", x, z, design, list(system.measured))
    T, _ = build_maps("paper", 10, 5, design.n_z, list(system.measured), stats, design)
    X = torch.as_tensor(x, dtype=torch.float32)
    A_diag = torch.as_tensor(design.eig_diag, dtype=torch.float32)
    Bm = torch.as_tensor(design.B.T, dtype=torch.float32)
    B_h = lambda s: s[..., list(system.measured)] @ Bm  # noqa: E731
    f = system.f_torch
    res = pde_residual(T, f, A_diag, B_h)

    def jvp_step():
        T.zero_grad()
        res(X).pow(2).mean().backward()

    def full_jac_step():
        T.zero_grad()
        J = torch.autograd.functional.jacobian(T, X)  # (B, n_z, B, n_x), detached
        Jd = torch.einsum("bibj->bij", J)
        r = torch.einsum("bij,bj->bi", Jd, f(X)) - A_diag * T(X) - B_h(X)
        r.pow(2).mean().backward()

    def vmap_step():
        T.zero_grad()
        pde_residual_jacobian(T, f, A_diag, B_h, X).pow(2).mean().backward()

    t_jvp = _best(jvp_step, repeat)
    t_full = _best(full_jac_step, 1)
    t_vmap = _best(vmap_step, repeat)
    return {"batch": batch, "jvp_s": t_jvp, "full_jacobian_s": t_full, "vmap_jacobian_s": t_vmap,
            "ratio_full": t_full / t_jvp, "ratio_vmap": t_vmap / t_jvp}


def detector_speed(obs, n_online: int = 2000, n_record: int = PAPER_N_SAMPLES, repeat: int = 3) -> dict:
    """Online detector cost per sample and offline detection of one record, for a trained observer, each
    with its breakdown: online, the observer's step alone (``online_observer_s``, the filter and T* on
    one sample) against the whole step; offline, the filter ż = Az + By over the record
    (``offline_filter_s``) and the inverse map T* on every sample (``offline_tstar_s``), the rest being
    the residuals and decisions."""
    from ..fdi import Detector
    from ..scenario import simulate_case
    dt = obs.meta.get("dt", PAPER_DT)
    sim = simulate_case(obs.system, [], sigma=0.02, seed=0, t_end=dt * (n_record - 1), dt=dt)
    det = Detector(obs, np.ones(obs.system.n_y), 10.0)
    t_off = _best(lambda: det.run(sim["t"], sim["y"]), repeat)

    def online():
        on = det.online(dt)
        for k in range(n_online):
            on.step(sim["t"][k], sim["y"][k])
    t_on = _best(online, 1) / n_online

    def observer_only():
        o = obs.online(dt)
        for k in range(n_online):
            o.step(sim["y"][k])
    t_on_obs = _best(observer_only, 1) / n_online
    z = obs.design.filter(sim["y"], dt, z0="steady")
    t_filter = _best(lambda: obs.design.filter(sim["y"], dt, z0="steady"), repeat)
    t_tstar = _best(lambda: obs.system.h(obs.tstar(z)), repeat)
    return {"offline_record_s": t_off, "n_record": int(sim["t"].size), "online_per_sample_s": t_on,
            "realtime_factor": dt / t_on, "dt": dt, "online_observer_s": t_on_obs,
            "offline_filter_s": t_filter, "offline_tstar_s": t_tstar}


def ukf_speed(system, n_samples: int = 400, batch: int = 100, sigma: float = 0.02, dt: float = PAPER_DT) -> dict:
    """The UKF baseline's cost per sample: one record (as an online filter would run) and a batch of
    ``batch`` records in lock-step (as the benchmark runs it)."""
    from ..scenario import simulate_case
    from ..ukf import ukf
    sims = [simulate_case(system, [], sigma=sigma, seed=k, t_end=dt * (n_samples - 1), dt=dt)
            for k in range(2)]
    t = sims[0]["t"]
    one = _best(lambda: ukf(system, t, sims[0]["y"], sigma_w=sigma, sigma_v=sigma), 2) / t.size
    Y = np.stack([sims[k % 2]["y"] for k in range(batch)])
    many = _best(lambda: ukf(system, t, Y, sigma_w=sigma, sigma_v=sigma), 1) / (t.size * batch)
    return {"single_per_sample_s": one, "batched_per_sample_s": many, "batch": batch, "n_samples": int(t.size)}


# ----------------------------------------------------------------------------- the goals and their verdicts
@dataclass(frozen=True)
class Goal:
    """One speed goal: ``name`` (what is timed), ``target`` in ``unit``, ``direction`` "≤" (at most the
    target) or "≥" (at least the target), and ``key``, the name of the measured value in the dict of
    measurements that the page collects (:func:`measured_values`)."""

    key: str
    name: str
    target: float
    direction: str
    unit: str


#: The performance page's goals (issue 29 and the spine's issue: perf/spine.py prints the first two).
GOALS: tuple[Goal, ...] = (
    Goal("rk4_ratio", "batched RK4 against solve_ivp (DOP853), speed-up", 5.0, "≥", "×"),
    Goal("pde_ratio", "PDE-loss step, JVP against the full batch Jacobian, speed-up", 100.0, "≥", "×"),
    Goal("online_us", "online detector, per sample", 100.0, "≤", "µs"),
    Goal("offline_ms", "offline detection of one record", 20.0, "≤", "ms"),
    Goal("benchmark_min", "FDI benchmark at the paper's noise level, every method, summed over its jobs", 10.0,
         "≤", "min"),
)

MET, MISSED, NOT_MEASURED = "met", "missed", "not measured"


def _number(x) -> float | None:
    """``x`` as a finite float, or None (missing, NaN, infinite, not a number)."""
    try:
        x = float(x)
    except (TypeError, ValueError):
        return None
    return x if math.isfinite(x) else None


def verdict(measured, target: float, direction: str) -> str:
    """The verdict, "met" or "missed", on a measured value against ``target`` (``direction`` "≤": at most, "≥": at
    least; the bound itself meets the goal), "not measured" when there is no finite measurement."""
    if direction not in ("≤", "≥"):
        raise ValueError(f"direction: {direction!r}; choose '≤' or '≥'")
    m = _number(measured)
    if m is None:
        return NOT_MEASURED
    ok = m <= target if direction == "≤" else m >= target
    return MET if ok else MISSED


def shortfall(measured, target: float, direction: str) -> float:
    """The factor by which a measurement misses (> 1) or meets (≤ 1) its goal: measured / target for
    "≤", target / measured for "≥"; NaN when not measured (or a "≥" measurement of 0 or less)."""
    m = _number(measured)
    if m is None or (direction == "≥" and m <= 0):
        return float("nan")
    return m / target if direction == "≤" else target / m


def _with_unit(x, unit: str, exact: bool = False) -> str:
    """``x`` and its unit, joined by a no-break space (a table cell does not wrap between them): three
    significant figures (a measurement) or as written (``exact``, a target)."""
    from .tables import fmt_value
    v = f"{x:g}" if exact else fmt_value(x, 3)
    return f"{v}{unit}" if unit == "×" else f"{v}\u00a0{unit}"


def goal_table(measured: dict, goals=GOALS):
    """The goals judged: one row per goal with ``goal``, ``target`` ("≤ 100 µs"), ``measured`` (with its
    unit, "–" when missing), ``met?`` (:func:`verdict`) and ``factor`` (:func:`shortfall`); ``key``
    names the measurement. ``measured`` maps each goal's key to its value (a missing key: not measured)."""
    import pandas as pd
    rows = []
    for g in goals:
        m = _number(measured.get(g.key))
        target = f"{g.direction}\u00a0{_with_unit(g.target, g.unit, exact=True)}"
        rows.append({"key": g.key, "goal": g.name, "target": target,
                     "measured": "–" if m is None else _with_unit(m, g.unit),
                     "met?": verdict(m, g.target, g.direction), "factor": shortfall(m, g.target, g.direction)})
    return pd.DataFrame(rows, columns=["key", "goal", "target", "measured", "met?", "factor"])


def goal_counts(goals_table) -> dict:
    """``met``, ``missed``, ``not_measured`` and ``n`` (all goals) of a :func:`goal_table`."""
    v = list(goals_table["met?"])
    return {"met": v.count(MET), "missed": v.count(MISSED), "not_measured": v.count(NOT_MEASURED), "n": len(v)}


def _pct(a: float, b: float) -> str:
    return f"{100 * a / b:.0f} %" if b > 0 else "–"


def why_rk4(integ: dict) -> str:
    """What the RK4 timing shows about its own cost: RK4 on one trajectory against all of them."""
    one, all_ = integ.get("rk4_one_s"), integ["rk4_s"]
    if _number(one) is None:
        return "The page did not time RK4 on one trajectory, so it cannot tell overhead from arithmetic."
    share = one / all_
    head = (f"RK4 on one trajectory takes {1e3 * one:.0f} ms, {_pct(one, all_)} of the {1e3 * all_:.0f} ms "
            f"for all {integ['n_traj']}")
    if share > 0.5:
        return (head + ": the batched step's time is mostly its fixed cost per step (four calls of f on "
                "the whole batch at each of the " f"{integ.get('n_samples', 'record')} steps), not arithmetic "
                "per trajectory. A larger batch spreads that cost (solve_ivp makes one call per trajectory), "
                "and a compiled stepper (numba, or f and the stages fused) would cut it.")
    return (head + ": the time grows with the batch, so the arithmetic of f dominates; a cheaper f (fewer "
            "temporaries, the coupling as one matrix product) is where the ratio can grow.")


def why_pde(pde: dict) -> str:
    """The PDE-step timing: the two steps' times."""
    return (f"The JVP step takes {1e3 * pde['jvp_s']:.1f} ms and the full batch Jacobian "
            f"{1e3 * pde['full_jacobian_s']:.0f} ms at batch {pde['batch']}; the ratio grows with the batch "
            "(the Jacobian needs one backward pass per output of the batch), so a larger batch meets it.")


def why_online(spd: dict) -> str:
    """The online step split into the observer's step and the residuals and decisions."""
    tot, obs = spd["online_per_sample_s"], spd.get("online_observer_s")
    if _number(obs) is None:
        return "The page did not time the observer's step alone, so it cannot say which part dominates."
    rest = max(tot - obs, 0.0)
    head = (f"Of the {1e6 * tot:.0f} µs per sample, the observer's step (the filter and T* on one sample) "
            f"takes {1e6 * obs:.0f} µs ({_pct(obs, tot)}) and the residuals and decisions {1e6 * rest:.0f} µs "
            f"({_pct(rest, tot)}). ")
    if obs >= rest:
        return head + ("The observer's step dominates: a cheaper evaluation of T* on one sample (a smaller "
                       "network, or its layers compiled) is where the time is.")
    return head + ("The residuals and decisions dominate: they run the whole-record code on blocks of one "
                   "sample, so a per-sample path for them (scalars, no block arrays) is where the time is.")


def why_offline(spd: dict) -> str:
    """The offline detection split into the filter, the inverse map T* and the rest."""
    tot = spd["offline_record_s"]
    f, ts = spd.get("offline_filter_s"), spd.get("offline_tstar_s")
    if _number(f) is None or _number(ts) is None:
        return "The page did not time the stages of the offline detection, so it cannot say which dominates."
    rest = max(tot - f - ts, 0.0)
    parts = {"the filter ż = Az + By": f, "the inverse map T* on every sample": ts,
             "the residuals and decisions": rest}
    top = max(parts, key=parts.get)
    fix = {"the filter ż = Az + By": "the filter's recursion (one lfilter call per eigenvalue block) is where "
                                     "the time is",
           "the inverse map T* on every sample": "a cheaper T* (a smaller network, or fewer samples evaluated) "
                                                 "is where the time is",
           "the residuals and decisions": "the statistics and decision rule on the whole record are where "
                                          "the time is"}[top]
    listed = "; ".join(f"{k} {1e3 * v:.1f} ms ({_pct(v, tot)})" for k, v in parts.items())
    verb = "dominate" if top.startswith("the residuals") else "dominates"
    return (f"Of the {1e3 * tot:.1f} ms for {spd['n_record']} samples: {listed}. "
            f"{top[0].upper() + top[1:]} {verb}: {fix}.")


def why_benchmark(bmt: dict, cores: int | None = None) -> str:
    """The benchmark's own timing: simulation, residuals per source, decisions, and its jobs."""
    stages = {"simulation": bmt.get("simulate", 0.0), "residuals": bmt.get("residuals", 0.0),
              "decisions": bmt.get("decide", 0.0)}
    wall = sum(stages.values())
    if not wall > 0:
        return "The benchmark did not run in this build, so its time is not known."
    top = max(stages, key=stages.get)
    text = (f"Of the {wall / 60:.1f} min, summed over the benchmark's {bmt.get('jobs', 1)} jobs, the {top} "
            f"take {_pct(stages[top], wall)}")
    src = bmt.get("sources") or {}
    if top == "residuals" and src:
        s = max(src, key=src.get)
        text += (f", most of them those of {s} ({src[s] / 60:.1f} min, {_pct(src[s], stages['residuals'])} "
                 "of the residuals)")
    slow = max(src, key=src.get) if top == "residuals" and src else None
    text += (". The jobs are independent chunks of records, so side by side on more cores the benchmark's "
             "wall time falls below this summed time")
    text += f" (this machine has {cores} cores)" if cores else ""
    return text + (f"; a faster {slow} residual would cut the summed time itself." if slow else
                   f"; faster {top} would cut the summed time itself.")


def measured_values(integ: dict, pde: dict, spd: dict, bmt: dict | None) -> dict:
    """The measured value of each goal of :data:`GOALS`, by key, in the goal's unit: from
    :func:`integrators` ``integ``, :func:`pde_step` ``pde``, :func:`detector_speed` ``spd`` and the
    benchmark's timing ``bmt`` (its simulation, residuals and decisions summed over its jobs; None or
    no records: the benchmark did not run, not measured)."""
    bench = float("nan")
    if bmt and bmt.get("n_records"):
        bench = (bmt["simulate"] + bmt["residuals"] + bmt["decide"]) / 60
    return {"rk4_ratio": integ["ratio"], "pde_ratio": pde["ratio_full"],
            "online_us": 1e6 * spd["online_per_sample_s"], "offline_ms": 1e3 * spd["offline_record_s"],
            "benchmark_min": bench}


def goal_notes(goals_table, why: dict) -> str:
    """A Markdown list with a line on each goal missed or not measured: the measurement, the target, the
    factor it misses by and ``why[key]`` (the cause the page measured and what would fix it); one
    sentence when every goal is met."""
    lines = []
    for _, r in goals_table.iterrows():
        if r["met?"] == MISSED:
            lines.append(f"- **{r['goal']}**: {r['measured']} against {r['target']}, missed by a factor of "
                         f"{r['factor']:.2g}. {why.get(r['key'], '')}".rstrip())
        elif r["met?"] == NOT_MEASURED:
            lines.append(f"- **{r['goal']}**: not measured in this build (its part did not run).")
    return "\n".join(lines) if lines else "Every goal is met in this build."


def benchmark_parts(bmt: dict | None):
    """Where the benchmark's time goes, from its timing ``bmt``: one row per part (the simulation, the
    residuals of each source, the decisions) with ``time_s`` summed over its jobs, ``per_record_ms``
    and ``share`` (% of the whole); empty when the benchmark did not run."""
    import pandas as pd
    cols = ["part", "time_s", "per_record_ms", "share"]
    if not bmt or not bmt.get("n_records"):
        return pd.DataFrame(columns=cols)
    parts = {"simulation": bmt["simulate"]}
    parts.update({f"residuals: {k}": v for k, v in sorted((bmt.get("sources") or {}).items(),
                                                           key=lambda kv: -kv[1])})
    parts["decisions"] = bmt["decide"]
    whole = bmt["simulate"] + bmt["residuals"] + bmt["decide"]
    n = bmt["n_records"]
    return pd.DataFrame([{"part": k, "time_s": v, "per_record_ms": 1e3 * v / n, "share": 100 * v / whole}
                         for k, v in parts.items()], columns=cols)
