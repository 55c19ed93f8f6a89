"""Training cost and accuracy, every figure measured in this one run, on the book's own data:

* one training step at paper scale (batch 1024, PDE term on 256 points), float32 vs bfloat16 matrix
  products, and the PDE term's tangent pass (kkl_fdi.models.mlp_tangent) vs torch.func.jvp;
* with ``--full``: whole trainings of the default observer recipe (notebook 3) in float32 with two seeds
  and in bfloat16, and their errors on the noisy test set, so the precision's effect can be read against
  the seed-to-seed spread. A whole training takes minutes per run on a CPU.

    python perf/training.py [--artifacts DIR] [--variant geometry] [--full] [--epochs 40]

Needs the setup and datasets of a built book (``make book``), or of ``--artifacts DIR``.
"""
import argparse
import json
import time

import torch


def best(fn, repeat=20):
    fn()
    t = []
    for _ in range(repeat):
        t0 = time.perf_counter()
        fn()
        t.append(time.perf_counter() - t0)
    return min(t)


def step_costs(system, design, ds, variant):
    from torch.func import jvp

    from kkl_fdi.models import build_maps, fit_stats
    from kkl_fdi.training import pde_residual
    x_np, z_np = ds.pairs()
    stats = fit_stats(variant, x_np, z_np, design, list(system.measured))
    T, Ts = build_maps(variant, system.n_x, system.n_y, design.n_z, list(system.measured), stats, design)
    opt = torch.optim.Adam(list(T.parameters()) + list(Ts.parameters()), lr=1e-3)
    idx = torch.randperm(len(x_np), generator=torch.Generator().manual_seed(0))[:1024]
    X = torch.as_tensor(x_np[idx.numpy()], dtype=torch.float32)
    Z = torch.as_tensor(z_np[idx.numpy()], dtype=torch.float32)
    A = torch.as_tensor(design.eig_diag, dtype=torch.float32)
    Bm = torch.as_tensor(design.B.T, dtype=torch.float32)
    meas = list(system.measured)
    res = pde_residual(T, system.f_torch, A, lambda x: x[..., meas] @ Bm)

    def step(bf16):
        with torch.autocast("cpu", dtype=torch.bfloat16, enabled=bf16):
            loss = T.loss(X, Z).float() + Ts.loss(X, Z).float() + 0.1 * res(X[:256]).float().pow(2).mean()
        opt.zero_grad()
        loss.backward()
        opt.step()

    def tangent(own):
        x = X[:256]
        v = system.f_torch(x)
        out = T.value_and_tangent(x, v)[1] if own else jvp(T, (x,), (v,))[1]
        out.pow(2).mean().backward()
    return {"step_fp32_ms": 1e3 * best(lambda: step(False)), "step_bf16_ms": 1e3 * best(lambda: step(True)),
            "pde_tangent_own_ms": 1e3 * best(lambda: tangent(True)),
            "pde_tangent_func_jvp_ms": 1e3 * best(lambda: tangent(False))}


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--artifacts", default=None)
    ap.add_argument("--variant", default="geometry")
    ap.add_argument("--full", action="store_true", help="also train whole observers (minutes each)")
    ap.add_argument("--epochs", type=int, default=40)
    a = ap.parse_args()
    from kkl_fdi.book import pipeline
    from kkl_fdi.observer import KKLObserver, estimation_errors
    from kkl_fdi.training import train
    system, design, _ = pipeline.load_setup(a.artifacts)
    tr = pipeline.load_dataset("train", a.artifacts)
    out = {"threads": torch.get_num_threads(), "variant": a.variant, **step_costs(system, design, tr, a.variant)}
    print(f"one step (batch 1024, PDE on 256): float32 {out['step_fp32_ms']:.1f} ms, bfloat16 "
          f"{out['step_bf16_ms']:.1f} ms -> {out['step_fp32_ms'] / out['step_bf16_ms']:.2f}x")
    print(f"PDE tangent pass (256 points, forward + backward): own {out['pde_tangent_own_ms']:.1f} ms, "
          f"torch.func.jvp {out['pde_tangent_func_jvp_ms']:.1f} ms -> "
          f"{out['pde_tangent_func_jvp_ms'] / out['pde_tangent_own_ms']:.2f}x")
    if a.full:
        va, noisy = pipeline.load_dataset("val", a.artifacts), pipeline.load_dataset("test_noisy", a.artifacts)
        runs = {}
        for name, prec, seed in (("fp32 seed 0", "fp32", 0), ("fp32 seed 1", "fp32", 1), ("bf16 seed 0", "bf16", 0)):
            t0 = time.perf_counter()
            T, Ts, _, _ = train(system, design, tr, a.variant, epochs=a.epochs, val_dataset=va, progress=False,
                                noise_v=0.02 if a.variant == "geometry" else 0.0, seed=seed, precision=prec)
            e = estimation_errors(KKLObserver(system, design, a.variant, T, Ts, {"dt": tr.dt}), noisy)
            runs[name] = {"seconds": time.perf_counter() - t0, **{k: e[k] for k in ("median", "rmse", "p95", "y_rmse")}}
            print(f"{name}: {runs[name]['seconds']:.0f} s, noisy median {e['median']:.4f}, RMSE {e['rmse']:.4f}, "
                  f"p95 {e['p95']:.4f}, y RMSE {e['y_rmse']:.5f}", flush=True)
        out["trainings"] = runs
    print(json.dumps(out))


if __name__ == "__main__":
    main()
