"""Physics-informed training of (T_θ, T*_η), after niazi2022.

Loss = ‖z − T_θ(x)‖²_std + ‖x − T*_η(z)‖²_std (variant-specific, see :mod:`kkl_fdi.models`)
     + λ_pde · ‖(∂T_θ/∂x) f(x) − A T_θ(x) − B h(x)‖² / s²,

the KKL PDE residual, computed with one forward-mode JVP (``torch.func.jvp``) per batch, with
gradients flowing through it into θ. s is the scale of ż on the data.
"""
from __future__ import annotations

import time

# text bars (tqdm.auto warns "IProgress not found" in a kernel without ipywidgets)
import numpy as np
import torch
from torch.func import jvp
from tqdm import tqdm

from .models import build_maps, fit_stats
from .utils import default_device, seed_everything

PRECISIONS = ("auto", "fp32", "bf16")


def native_bf16(device) -> bool:
    """Whether ``device`` multiplies bfloat16 matrices natively: a CUDA device that supports it, or a CPU
    with AMX or AVX-512 BF16. Elsewhere bfloat16 is emulated: on an AVX2-only AMD EPYC, a 1024 × 250 by
    250 × 250 product under bfloat16 autocast took 33 ms against 3.6 ms in float32."""
    dev = torch.device(device)
    if dev.type == "cuda":
        return bool(torch.cuda.is_bf16_supported())
    if dev.type != "cpu":
        return False
    return any(bool(getattr(torch.cpu, name, lambda: False)())
               for name in ("_is_amx_tile_supported", "_is_avx512_bf16_supported"))


def resolve_precision(precision: str, device) -> str:
    """The precision a training runs in: ``"auto"`` is ``"bf16"`` where :func:`native_bf16`, else
    ``"fp32"``; the others are kept. ValueError names ``precision``."""
    if precision not in PRECISIONS:
        raise ValueError(f"precision: choose one of {PRECISIONS}, got {precision!r}")
    if precision == "auto":
        return "bf16" if native_bf16(device) else "fp32"
    return precision


def pde_residual(T, f, A_diag: torch.Tensor, B_h):
    """Return a function x ↦ (∂T/∂x)(x) f(x) − A T(x) − B h(x) for a batch x (N, n_x).

    ``A_diag`` is the diagonal of A (A is diagonal); ``B_h(x)`` returns B h(x). One forward-mode pass
    gives T(x) and its directional derivative along f(x) together: the map's own
    ``value_and_tangent`` when it has one (the value and the tangent stacked through the MLP, see
    :func:`kkl_fdi.models.mlp_tangent`), else ``torch.func.jvp``.
    """
    own = getattr(T, "value_and_tangent", None)

    def res(x):
        Tx, dT = own(x, f(x)) if own is not None else jvp(T, (x,), (f(x),))
        return dT - A_diag * Tx - B_h(x)
    return res


def pde_residual_jacobian(T, f, A_diag, B_h, x):
    """The same residual through full per-sample Jacobians (torch.func.vmap(jacrev)): a reference."""
    from torch.func import jacrev, vmap
    J = vmap(jacrev(T))(x)  # (N, n_z, n_x)
    return torch.einsum("nij,nj->ni", J, f(x)) - A_diag * T(x) - B_h(x)


def train(system, design, dataset, variant: str = "geometry", epochs: int = 60, batch_size: int = 1024,
          lr: float = 1e-3, lambda_pde: float = 0.1, pde_batch: int = 256, noise_v: float = 0.0,
          hidden: int = 250, layers: int = 3, seed: int = 0,
          val_dataset=None, device=None, progress: bool = True, max_samples: int | None = None,
          precision: str = "fp32"):
    """Train T_θ and T*_η jointly on the post-burn-in (x, z) pairs of ``dataset``.

    Adam with a cosine learning-rate schedule (lr → lr/100). The PDE residual is evaluated on the
    first ``pde_batch`` points of each (shuffled) batch.

    ``noise_v`` > 0 turns on measurement-noise augmentation for T*: at every epoch a fresh draw
    v ~ N(0, noise_v²) is filtered through ż = Az + Bv (the filter is linear, so the z of a noisy
    record is z(y) + z(v)) and added to the inputs of T*, whose targets stay the true states.
    T_θ keeps learning the clean z. ``precision``: ``"fp32"``, ``"bf16"`` (the matrix products under
    bfloat16 autocast) or ``"auto"`` (bfloat16 where the device has it natively, :func:`resolve_precision`);
    ``info["precision"]`` says which ran. Returns (T, T*, history, info).
    """
    if int(epochs) < 1:
        raise ValueError(f"epochs: need at least 1, got {epochs}")
    if int(batch_size) < 1:
        raise ValueError(f"batch_size: need at least 1, got {batch_size}")
    if lambda_pde < 0:
        raise ValueError(f"lambda_pde: must be ≥ 0, got {lambda_pde}")
    if variant == "geometry" and not system.phase_symmetric:
        raise ValueError("variant: 'geometry' needs a phase-symmetric system (phase oscillators)")
    dev = default_device(device)
    precision = resolve_precision(precision, dev)
    seed_everything(seed)
    if noise_v < 0:
        raise ValueError(f"noise_v: must be ≥ 0, got {noise_v}")
    x_np, z_np = dataset.pairs()
    keep = np.arange(len(x_np))
    if max_samples is not None and len(x_np) > max_samples:
        keep = np.sort(np.random.default_rng(seed).choice(len(x_np), max_samples, replace=False))
        x_np, z_np = x_np[keep], z_np[keep]
    noise_rng = np.random.default_rng(seed + 12345)

    def z_noise():
        v = noise_v * noise_rng.standard_normal(dataset.y.shape)
        zv = design.filter(v, dataset.dt)[:, dataset.mask].reshape(-1, design.n_z)[keep]
        return torch.as_tensor(zv, dtype=torch.float32, device=dev)
    measured = list(system.measured)
    stats = fit_stats(variant, x_np, z_np, design, measured)
    T, Ts = build_maps(variant, system.n_x, system.n_y, design.n_z, measured, stats, design, hidden, layers)
    T, Ts = T.to(dev), Ts.to(dev)
    X = torch.as_tensor(x_np, dtype=torch.float32, device=dev)
    Z = torch.as_tensor(z_np, dtype=torch.float32, device=dev)
    A_diag = torch.as_tensor(design.eig_diag, dtype=torch.float32, device=dev)
    Bm = torch.as_tensor(design.B.T, dtype=torch.float32, device=dev)  # (n_y, n_z)
    meas = list(system.measured)
    from .models import exact

    def B_h(x):
        with exact(x):
            return x[..., meas] @ Bm
    f = lambda x: system.f_torch(x)  # noqa: E731
    zdot = (A_diag * Z + B_h(X))
    pde_scale = float(zdot.std()) + 1e-8
    res = pde_residual(T, f, A_diag, B_h)

    params = list(T.parameters()) + list(Ts.parameters())
    opt = torch.optim.Adam(params, lr=lr)
    n = X.shape[0]
    steps_per_epoch = max(1, int(np.ceil(n / batch_size)))
    sched = torch.optim.lr_scheduler.CosineAnnealingLR(opt, T_max=epochs * steps_per_epoch, eta_min=lr / 100)
    gen = torch.Generator(device="cpu").manual_seed(seed)
    hist = {"epoch": [], "loss_T": [], "loss_Tstar": [], "loss_pde": [], "val_Tstar": [], "lr": []}
    val = None
    if val_dataset is not None:
        xv, zv = val_dataset.pairs()
        sel = np.random.default_rng(seed + 1).choice(len(xv), min(len(xv), 20000), replace=False)
        val = (torch.as_tensor(xv[sel], dtype=torch.float32, device=dev),
               torch.as_tensor(zv[sel], dtype=torch.float32, device=dev))
    t0 = time.perf_counter()
    bar = tqdm(range(int(epochs)), desc=f"train {variant}", disable=not progress)
    for ep in bar:
        perm = torch.randperm(n, generator=gen).to(dev)
        Zin = Z + z_noise() if noise_v > 0 else Z
        sums = np.zeros(3)
        for b in range(steps_per_epoch):
            idx = perm[b * batch_size:(b + 1) * batch_size]
            xb, zb = X[idx], Z[idx]
            with torch.autocast(dev.type, dtype=torch.bfloat16, enabled=precision == "bf16"):
                lt, ls = T.loss(xb, zb).float(), Ts.loss(xb, Zin[idx]).float()
                lp = ((res(xb[:pde_batch]).float() / pde_scale).pow(2).mean() if lambda_pde > 0
                      else torch.zeros((), device=dev))
            loss = lt + ls + lambda_pde * lp
            opt.zero_grad(set_to_none=True)
            loss.backward()
            opt.step()
            sched.step()
            sums += [lt.item(), ls.item(), lp.item()]
        sums /= steps_per_epoch
        hist["epoch"].append(ep + 1)
        hist["loss_T"].append(sums[0])
        hist["loss_Tstar"].append(sums[1])
        hist["loss_pde"].append(sums[2])
        hist["lr"].append(sched.get_last_lr()[0])
        if val is not None:
            with torch.no_grad():
                hist["val_Tstar"].append(Ts.loss(*val).item())
        bar.set_postfix(T=f"{sums[0]:.2e}", Ts=f"{sums[1]:.2e}", pde=f"{sums[2]:.2e}")
    info = {"train_seconds": time.perf_counter() - t0, "n_samples": int(n), "pde_scale": pde_scale,
            "device": str(dev), "threads": torch.get_num_threads(), "precision": precision}
    return T.cpu().eval(), Ts.cpu().eval(), hist, info
