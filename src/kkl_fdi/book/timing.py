"""Speed measurements for the spine (run by ``perf/spine.py`` and the performance page).

Each function returns seconds measured in the same process, so ratios compare like with like.
"""
from __future__ import annotations

import time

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
    """Batched RK4 for ``n_traj`` trajectories vs ``solve_ivp`` (DOP853, one call per trajectory).

    ``n_ivp`` < n_traj times solve_ivp on that many trajectories and scales linearly (stated in the
    result) to keep the benchmark short.
    """
    system = kuramoto()
    t = time_grid(t_end, n_samples)
    x0 = lhs(n_traj, system.box, system.n_x, seed=0)
    t_rk4 = _best(lambda: rk4(system, x0, t), 2)
    n_ivp = n_traj if n_ivp is None else min(n_ivp, n_traj)
    fn = lambda: [solve_ivp(lambda _t, x: system.f(x), (t[0], t[-1]), x, method="DOP853", t_eval=t,  # noqa
                            rtol=rtol, atol=rtol) for x in x0[:n_ivp]]
    t_ivp = _best(fn, 1) * n_traj / n_ivp
    return {"rk4_s": t_rk4, "solve_ivp_s": t_ivp, "ratio": t_ivp / t_rk4, "n_traj": n_traj,
            "n_ivp_timed": n_ivp, "rtol": rtol}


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
    """Online detector cost per sample and offline detection of one record, for a trained observer."""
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
    return {"offline_record_s": t_off, "n_record": int(sim["t"].size), "online_per_sample_s": t_on,
            "realtime_factor": dt / t_on, "dt": dt}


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
