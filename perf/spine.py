"""Benchmark of the spine, every figure measured in this one run:

* batched RK4 (100 trajectories × 4000 steps) vs scipy solve_ivp (DOP853), goal ≥ 5×;
* one PDE-loss training step at batch 256, JVP vs the full batch Jacobian, goal ≥ 100×;
* seconds per training epoch at paper scale are read from the trained observers (notebook 03).

    python perf/spine.py [--n-ivp 20]
"""
import argparse
import json

from kkl_fdi.book import timing

ap = argparse.ArgumentParser()
ap.add_argument("--n-ivp", type=int, default=20, help="trajectories timed with solve_ivp (scaled to 100)")
ap.add_argument("--batch", type=int, default=256)
a = ap.parse_args()
integ = timing.integrators(n_ivp=a.n_ivp)
pde = timing.pde_step(batch=a.batch)
print(f"RK4, 100 traj x 4000 steps: {integ['rk4_s']:.2f} s; solve_ivp (DOP853, rtol {integ['rtol']:g}): "
      f"{integ['solve_ivp_s']:.1f} s -> ratio {integ['ratio']:.1f}x (goal >= 5x)")
print(f"PDE step, batch {pde['batch']}: JVP {1e3 * pde['jvp_s']:.1f} ms; full batch Jacobian "
      f"{1e3 * pde['full_jacobian_s']:.0f} ms -> ratio {pde['ratio_full']:.0f}x (goal >= 100x); "
      f"per-sample vmap Jacobian {1e3 * pde['vmap_jacobian_s']:.1f} ms -> {pde['ratio_vmap']:.1f}x")
print(json.dumps({"integrators": integ, "pde_step": pde}))
