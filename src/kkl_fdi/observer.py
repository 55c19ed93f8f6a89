"""The NN-KKL observer of book eq-observer (the paper's observer): ż = Az + By, x̂ = T*_η(ẑ), ŷ = h(x̂).

:class:`KKLObserver` runs on a whole record (vectorised: the filter by ``scipy.signal.lfilter``,
T* on all samples at once) or step by step (:meth:`KKLObserver.online`); both use the same exact
first-order-hold discretisation and give the same numbers. ``save``/``load`` store the weights
with ``torch.save`` (loaded with ``weights_only=True``) and a JSON configuration.
"""
from __future__ import annotations

import json
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import torch

from .artifacts import atomic_write_bytes, atomic_write_json, check_config, config_hash, require, sha256_file
from .data import system_and_design
from .models import VARIANTS, build_maps
from .utils import time_steps, wrap

NAN_POLICIES = ("hold", "skip")
#: A reading of larger magnitude than this, or ±inf, is *invalid*: a sentinel value, a bit flip, an
#: overflow, never a measurement of this book's systems (a phase drifting at 1 rad/s reaches it after
#: 30 000 years; float64 still resolves 0.1 mrad there). It never enters the filter.
INVALID_ABS = 1e12


def screen(y, last=None):
    """(y_used, missing, invalid) for a record y (T, n_y) of raw readings.

    ``missing`` marks NaN (an empty field, a dropped sample), ``invalid`` marks ±inf and readings beyond
    :data:`INVALID_ABS`. Both are replaced in ``y_used`` by the last valid reading of the same sensor
    (zero-order hold), so neither ever reaches the filter state. ``last`` is the reading used just
    before this block (a stream goes on from it); without it, a sensor whose first reading is bad has
    nothing to hold and ``ValueError`` names it.
    """
    y = np.array(y, dtype=np.float64)
    if y.ndim != 2:
        raise ValueError(f"y: expected (T, n_y) readings, got shape {y.shape}")
    missing = np.isnan(y)
    invalid = ~missing & ~(np.abs(y) <= INVALID_ABS)
    bad = missing | invalid
    if not bad.any():
        return y, missing, invalid
    T = y.shape[0]
    idx = np.where(bad, -1, np.arange(T)[:, None])
    idx = np.maximum.accumulate(idx, axis=0)
    held = np.take_along_axis(y, np.maximum(idx, 0), axis=0)
    none = idx < 0
    if none.any():
        if last is None:
            k, i = np.argwhere(none)[0]
            raise ValueError(f"y: sensor {i + 1} has no valid reading to hold at sample {k + 1} (the first "
                             "reading of every sensor must be a valid number)")
        held = np.where(none, np.broadcast_to(np.asarray(last, dtype=np.float64), y.shape), held)
    return held, missing, invalid


def uniform_dt(t, rtol: float = 1e-4) -> float:
    """The sample spacing of a uniform grid ``t`` (dt comes from the data)."""
    d = time_steps(t)
    dt = float(np.mean(d))
    if np.max(np.abs(d - dt)) > rtol * max(dt, 1e-300) + 1e-12:
        raise ValueError(f"t: samples must be equally spaced (spacing varies by {np.ptp(d):.3g} s)")
    return dt


@dataclass
class Estimate:
    t: np.ndarray
    z: np.ndarray | None      # the filter state, with ``keep_z=True``
    x_hat: np.ndarray
    y_hat: np.ndarray
    off_manifold: np.ndarray | None = None   # with ``directions``: (..., T, k), see :meth:`KKLObserver.estimate`


class KKLObserver:
    """An NN-KKL observer: a design (A, B), a system (for h) and the learned maps (T_θ, T*_η)."""

    def __init__(self, system, design, variant: str, T, Tstar, meta: dict | None = None):
        if variant not in VARIANTS:
            raise ValueError(f"variant: unknown observer variant {variant!r}; choose one of {VARIANTS}")
        self.system, self.design, self.variant = system, design, variant
        self.T, self.Tstar = T.eval(), Tstar.eval()
        self.meta = dict(meta or {})
        self.weights_sha256 = None   # set by save and load: the weights this observer was saved with

    # --------------------------------------------------------------------------- config
    def config(self) -> dict:
        cfg = {"system": self.system.config, "design": self.design.config(), "variant": self.variant,
               "hidden": self.Tstar.hidden, "layers": self.Tstar.layers,
               "dt": self.meta.get("dt"), "training": self.meta.get("training", {})}
        if self.weights_sha256:
            cfg["weights_sha256"] = self.weights_sha256
        return cfg

    # --------------------------------------------------------------------------- maps
    @torch.no_grad()
    def tstar(self, z: np.ndarray) -> np.ndarray:
        """x̂ = T*_η(z) for an array (..., n_z), in chunks of samples.

        z enters in float64: the read-outs of the geometry-aware T* subtract large, nearly equal numbers
        (the phases drift to tens of rad), which float32 would round before the steep network sees them.
        Chunks of 4096 samples keep each layer's activations in the CPU's cache: measured here, twice
        as fast as chunks of 200 000, with the same numbers to the last bit (each sample is computed
        on its own).
        """
        z = np.asarray(z, dtype=np.float64)
        flat = z.reshape(-1, z.shape[-1])
        out = np.empty((flat.shape[0], self.system.n_x))
        step = 4096
        for i in range(0, flat.shape[0], step):
            out[i:i + step] = self.Tstar(torch.as_tensor(flat[i:i + step])).double().numpy()
        return out.reshape(z.shape[:-1] + (self.system.n_x,))

    @torch.no_grad()
    def t_map(self, x: np.ndarray) -> np.ndarray:
        """ẑ = T_θ(x) for an array (..., n_x)."""
        return self.T(torch.as_tensor(np.asarray(x), dtype=torch.float32)).double().numpy()

    # --------------------------------------------------------------------------- whole record
    def estimate(self, t, y, z0="steady", keep_z: bool = False, directions=None) -> Estimate:
        """Run the observer on a record y (..., T, n_y) sampled on t; returns x̂ and ŷ (and z with
        ``keep_z=True``).

        ``directions`` (k, n_z): also return the *manifold-consistency residual* z − T_θ(T*_η(z)) projected
        on each direction (``off_manifold``, (..., T, k)). Without noise or fault, z converges to T(x) on
        the manifold {T(x)} of the KKL PDE ∂T/∂x·f = A·T + B·h (book eq-kkl-pde), and
        T_θ(T*_η(z)) returns it there; a bias on sensor i moves z along (−A)⁻¹B·e_i in the
        steady state (:meth:`kkl_fdi.design.ObserverDesign.shift_vectors`), and what of that step
        leaves the learned manifold stays in this residual, however T* reads it.

        Several records are run a few at a time (about 32 000 samples per group), so each group's filter
        state and T*'s activations stay in the CPU's cache: measured here a third faster than all records
        at once, with the same numbers to the last bit (each record is computed on its own)."""
        y = np.asarray(y, dtype=np.float64)
        if y.ndim < 2 or y.shape[-1] != self.system.n_y:
            raise ValueError(f"y: expected shape (..., T, {self.system.n_y}), got {y.shape}")
        if y.shape[-2] != np.asarray(t).size:
            raise ValueError(f"y: has {y.shape[-2]} samples but t has {np.asarray(t).size}")
        if not np.all(np.isfinite(y)):
            raise ValueError("y: contains NaN or inf; use the online form, which handles missing samples")
        dt = uniform_dt(t)
        lead, T = y.shape[:-2], y.shape[-2]
        flat = y.reshape((-1, T, self.system.n_y))
        x_hat = np.empty((flat.shape[0], T, self.system.n_x))
        zs = [] if keep_z else None
        if not isinstance(z0, str):
            z0 = np.broadcast_to(np.asarray(z0, dtype=np.float64), lead + (self.design.n_z,)).reshape(
                (-1, self.design.n_z))
        if directions is not None:
            directions = np.atleast_2d(np.asarray(directions, dtype=np.float64))
            if directions.shape[-1] != self.design.n_z:
                raise ValueError(f"directions: expected shape (k, {self.design.n_z}), got {directions.shape}")
            off = np.empty((flat.shape[0], T, directions.shape[0]))
        g = max(1, 32768 // T)
        for i in range(0, flat.shape[0], g):
            z = self.design.filter(flat[i:i + g], dt, z0=z0 if isinstance(z0, str) else z0[i:i + g])
            x_hat[i:i + g] = self.tstar(z)
            if directions is not None:
                off[i:i + g] = (z - self.t_map(x_hat[i:i + g])) @ directions.T
            if keep_z:
                zs.append(z)
        x_hat = x_hat.reshape(lead + (T, self.system.n_x))
        z = np.concatenate(zs).reshape(lead + (T, self.design.n_z)) if keep_z else None
        off = off.reshape(lead + off.shape[1:]) if directions is not None else None
        return Estimate(t=np.asarray(t, dtype=np.float64), z=z, x_hat=x_hat, y_hat=self.system.h(x_hat),
                        off_manifold=off)

    # --------------------------------------------------------------------------- online
    def online(self, dt: float, z0="steady", nan_policy: str = "hold") -> OnlineObserver:
        """A step-by-step observer for samples spaced by ``dt``."""
        return OnlineObserver(self, dt, z0=z0, nan_policy=nan_policy)

    # --------------------------------------------------------------------------- persistence
    def save(self, directory) -> Path:
        """Write ``weights.pt``, ``meta.json`` and ``config.json`` into ``directory``, each atomically,
        the configuration last: it records the SHA-256 of the weights, so a folder whose files do not
        belong together (a save cut short, a file replaced by hand) is refused by :meth:`load`. Other
        files in the folder (the thresholds of notebooks 04 and 05) are left alone; they record the
        weights they were computed for."""
        import io
        directory = Path(directory)
        buf = io.BytesIO()
        torch.save({"T": self.T.state_dict(), "Tstar": self.Tstar.state_dict()}, buf)
        blob = buf.getvalue()
        atomic_write_bytes(directory / "weights.pt", blob)
        import hashlib
        self.weights_sha256 = hashlib.sha256(blob).hexdigest()
        atomic_write_json(directory / "meta.json", self.meta)
        cfg = self.config()
        atomic_write_json(directory / "config.json", dict(cfg, hash=config_hash(cfg)))
        return directory

    @classmethod
    def load(cls, directory, expect: dict | None = None, device=None) -> KKLObserver:
        """Load an observer; ``expect`` (a partial configuration) must match, else ``ValueError``. The
        weights must be the ones ``config.json`` records, else ``ValueError``."""
        directory = Path(directory)
        require(directory / "config.json", "observer")
        require(directory / "weights.pt", "observer")
        cfg = json.loads((directory / "config.json").read_text())
        cfg.pop("hash", None)
        check_config(expect, cfg, f"observer {directory}")
        digest = sha256_file(directory / "weights.pt")
        if cfg.get("weights_sha256") and digest != cfg["weights_sha256"]:
            raise ValueError(f"observer {directory}: weights.pt is not the file config.json was saved with "
                             "(edited, replaced or half-written); train the observer again")
        system, design = system_and_design(cfg)
        state = torch.load(directory / "weights.pt", map_location="cpu", weights_only=True)
        stats = {k: v.numpy() for sd in (state["T"], state["Tstar"]) for k, v in sd.items()
                 if not k.startswith("net.")}
        T, Ts = build_maps(cfg["variant"], system.n_x, system.n_y, design.n_z, list(system.measured),
                           stats, design, cfg["hidden"], cfg["layers"])
        T.load_state_dict(state["T"])
        Ts.load_state_dict(state["Tstar"])
        meta = {}
        if (directory / "meta.json").exists():
            meta = json.loads((directory / "meta.json").read_text())
        obs = cls(system, design, cfg["variant"], T, Ts, meta)
        obs.weights_sha256 = digest
        return obs


class OnlineObserver:
    """Step-by-step form of :meth:`KKLObserver.estimate`.

    ``step(y_k)`` takes one sample and returns (x̂_k, ŷ_k). A sample with NaN entries never enters
    the filter state: with ``nan_policy='hold'`` the missing entries are replaced by the last valid
    value of that sensor (zero-order hold); with ``'skip'`` the filter is propagated with the previous
    sample held for every sensor. Either way the returned estimate is finite.
    """

    def __init__(self, obs: KKLObserver, dt: float, z0="steady", nan_policy="hold"):
        if nan_policy not in NAN_POLICIES:
            raise ValueError(f"nan_policy: unknown policy {nan_policy!r}; choose one of {NAN_POLICIES}")
        if not dt > 0:
            raise ValueError(f"dt: must be > 0, got {dt}")
        self.obs, self.dt, self.z0, self.nan_policy = obs, float(dt), z0, nan_policy
        self.coeffs = obs.design.foh_coefficients(self.dt)
        from .models import numpy_tstar
        self._tstar = numpy_tstar(obs.Tstar)  # one sample at a time: numpy, no torch call overhead
        self._meas = np.array(obs.system.measured)
        self.z = None
        self.y_prev = None
        self.n_nan = 0
        self.last_flags = (None, None)

    def _clean(self, y):
        """The sample as it enters the filter, and (missing, invalid) flags per sensor (see :func:`screen`);
        with ``nan_policy='skip'`` a sample with any bad entry is replaced whole by the previous one."""
        y = np.array(y, dtype=np.float64).reshape(1, -1)
        used, missing, invalid = screen(y, self.y_prev)
        bad = missing[0] | invalid[0]
        if bad.any():
            self.n_nan += 1
            if self.nan_policy == "skip":
                used = self.y_prev[None].copy()
        self.last_flags = (missing[0], invalid[0])
        return used[0]

    def step(self, y):
        y = self._clean(y)
        d = self.obs.design
        if self.z is None:
            self.z = d._initial(y, self.z0)
        else:
            self.z = d.step(self.z, self.y_prev, y, self.coeffs)
        self.y_prev = y
        x_hat = self._tstar(self.z)
        return x_hat, x_hat[..., self._meas]   # h(x̂): the measured coordinates


# ------------------------------------------------------------------------------- metrics
def estimation_errors(obs: KKLObserver, ds, y=None, t_min: float | None = None) -> dict:
    """Errors of the observer on a dataset, for t ≥ t_min (default: the dataset's burn-in).

    Unmeasured states (median of |e|, RMSE, 95th percentile of |e|); phases of an oscillator network
    are wrapped to (−π, π] first.
    Measured outputs: ŷ − h(x) (clean), unwrapped, as the residuals use it.
    """
    y = ds.y if y is None else y
    est = obs.estimate(ds.t, y)
    t_min = ds.config["burn_in"] if t_min is None else t_min
    m = ds.t >= t_min - 1e-12
    un = [j for j in range(obs.system.n_x) if j not in obs.system.measured]
    e = est.x_hat[:, m][..., un] - ds.x[:, m][..., un]
    if obs.system.phase_symmetric:   # phases: on the circle; other systems: as they are
        e = wrap(e)
    ey = est.y_hat[:, m] - ds.y_clean[:, m]
    ae = np.abs(e)
    return {"median": float(np.median(ae)), "rmse": float(np.sqrt(np.mean(e ** 2))),
            "p95": float(np.percentile(ae, 95)), "y_rmse": float(np.sqrt(np.mean(ey ** 2))),
            "y_p95": float(np.percentile(np.abs(ey), 95)),
            "per_state_rmse": np.sqrt(np.mean(e ** 2, axis=(0, 1))).tolist()}
