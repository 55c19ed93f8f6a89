"""The hybrid detector: a KKL-anchored, bias-augmented filter bank with a multi-hypothesis GLR.

The learned observer (book eq-observer) converges from any initial condition, without a prior; a
filter with the true model weights the evidence optimally once it is near the truth. The bank below
takes its start, and its restarts, from the KKL estimate x̂ and its evidence from the model f:

* **the bank**: on each record, filter 0 is the nominal filter and filter i (1..n_y) carries the bias
  b_i of sensor i in its state, y_k = h(x_k) + b_i e_i + v_k, with b_i a random walk of ``bias_rate``
  (units of y per √s, b_i ~ N(0, bias_rate² · 1 s) at each anchor), as in the ceiling
  (:func:`kkl_fdi.ukf.bias_bank`). Every filter has the true model of book eq-system:
  x_{k+1} = RK4_δ(x_k) + δ w_k, w_k ~ N(0, σ_w² I) (so Q_k = q_inflation (σ_w δ_k)² I), v_k ~ N(0, σ_v² I);
* **the anchor**: every filter starts at the sample of ``t_anchor`` (the observer's settling time;
  nothing before it is read) from the KKL estimate x̂(t_anchor), with the covariance P_KKL of the
  KKL's measured error (``x0_sd`` or ``P0``), and the bias at 0. The bank never receives a record's
  true initial state: its only inputs are the readings, the time grid, x̂ and settings;
* **the circle**: innovations and the differences of estimates are wrapped to (−π, π] in the
  coordinates the system declares periodic (:func:`periodic_coordinates`); nothing else is specific
  to an oscillator network, so the bank runs on every system of the book;
* **re-anchoring**: the bank has lost lock when the filter of the hypothesis the test favours is
  inconsistent with its own readings *and* the KKL disagrees with it. The KKL is the place to go back
  to, not the detector of lock loss: its error is heavy-tailed (on the trained Kuramoto observer,
  excursions of more than 1 rad after the settling time on 18 of 60 records), so a disagreement alone
  pulls a locked filter onto a wandering KKL. The rule, tested at each sample k once the filter has W
  updates since the anchor or its last restart:

  - the tested filter j*: the nominal filter (j* = 0) while every g^i ≤ ``lead_glr``, else the filter of
    the leading hypothesis, j* = argmax_i g^i. Once a sensor is faulty the nominal filter is the wrong
    model and is *expected* to be inconsistent, so testing it would restart the bank at every fault
    and erase the fault's evidence (g and the bias states are reset at a restart); the biased filter
    of the winning hypothesis explains a fault of its sensor, and a lock loss that no hypothesis
    explains still shows in its innovations. (We test the most likely filter rather than suspend the
    test while a g^i leads, because a lost lock can make some g^i grow too: suspension would then
    never re-anchor.) ``lead_glr`` = 5 lies below every threshold measured (the ceiling's is 10.7 on 30
    fault-free 30-s records, 8.8 on 10 of them; perf/hybrid_anchor.py), so a hypothesis leads before it
    is detected;
  - inconsistent: the windowed NIS of filter j*, N_k = Σ_{m=k−W}^{k−1} min(ν_mᵀ S_m⁻¹ ν_m, c n_m) over
    its last W updates (``lock_window`` s, W = round(lock_window / median δ) samples; n_m its valid
    readings at sample m, c = :data:`NIS_CLIP`), exceeds the (1 − ``lock_p``)
    quantile of χ² with ν = the number of valid readings in the window (Wilson–Hilferty's
    approximation, ν(1 − 2/(9ν) + z√(2/(9ν)))³ with z = Φ⁻¹(1 − lock_p), relative error < 10⁻³ for
    ν ≥ 50). For a consistent filter each test fires with probability at most about ``lock_p``
    (clipping only lowers N_k; c = 2, so a sample counts at most twice its expectation). The clip is
    there because a lost lock shows as a persistent excess, while a step fault's first innovations,
    before its own filter has absorbed the bias, are a few large samples (about 10 for 0.5 rad on the
    Kuramoto network, tests/test_hybrid.py): clipped, they cannot make that filter look inconsistent;
  - the KKL disagrees: d_k² = δ_kᵀ (P_k + P_KKL)⁻¹ δ_k > k² (``reanchor_k``), with δ_k the wrapped
    difference x̂⁻_k − x̂_KKL(t_k) of filter j*'s unmeasured coordinates. (The measured coordinates are
    pinned by the readings in both estimates; a disagreement there is the signature of a sensor fault,
    which is the GLR's business.)

  Then the record's whole bank restarts from the KKL estimate of that sample, and the window starts
  again, so two lock restarts are at least W samples apart. A record whose filters' state or
  covariance stops being finite or positive definite restarts the same way at once, so the bank never
  returns NaN (a NaN statistic never crosses a threshold, so it would answer "no fault"). Each restart
  is reported (:class:`Reanchor`);
* **the settling gate** (``settle_p``; off when None): a bank that is still converging is not yet a test.
  The anchor's KKL estimate can be far off (1.9 rad on an unmeasured phase at 2 s on one fault-free
  record of the ceiling's benchmark, against an error standard deviation of 0.3–0.7 rad), and a filter
  that starts there converges over seconds, during which a bias hypothesis explains part of the mismatch
  and its g^i grows without bound (432× its threshold on that record). So each record's CUSUM runs only
  once the bank has *settled*: its nominal filter's windowed NIS over a full window is at most the
  (1 − ``settle_p``) quantile of χ²_ν (the lock test's statistic and approximation), or ``settle_max`` s
  have passed since the start or since the restart that held it, whichever comes first. So a fault
  present from the start, which keeps the nominal filter inconsistent, is tested at most ``settle_max``
  later, never skipped (restarts while held keep the deadline). While a record is held, g stays 0, the
  tested filter is the nominal one, and the lock test may re-anchor it once on inconsistency alone,
  without the KKL's disagreement: there is no locked filter yet to protect from a wandering KKL, and an
  inconsistent one restarts from the KKL's newer estimate with the anchor's wider covariance (on the
  record above the KKL agreed with the wrong filter, so the usual rule never fired). Only once per hold:
  on a poor observer, a restart at every full window would start each new filter before the last had
  converged, and it would never settle. A restart of a running test holds it again. The
  bank returns where its test ran (``armed``), and :meth:`HybridDecisions.summary` reports the held spans;
* **the test**: with ℓ^j_k the Gaussian log-likelihood of filter j's innovation, the log-likelihood
  ratio of "sensor i is biased" against "no fault" is λ^i_k = ℓ^i_k − ℓ^0_k, and its CUSUM
  g^i_k = max(0, g^i_{k−1} + λ^i_k) is the multiple-model GLR of Willsky & Jones (1976) with the onset
  left to Page's recursion (Page 1954). A fault is detected when some g^i crosses its threshold and the
  largest g^i isolates (the caller takes the argmax). At a restart, every filter of the record starts
  from the same anchor, so no hypothesis carries evidence over the others: the sample's λ is 0 (its
  innovation is measured against the anchor's prior, not a residual) and g is reset to 0. What g held
  before the restart stays in the returned history, so a crossing before a lock loss still counts.
  Since a lock restart needs the leading hypothesis's own filter to be inconsistent, a fault that a
  hypothesis explains is not erased by one. The CUSUM starts at ``start`` (default: the anchor); λ is
  computed, and the lock test runs, from the anchor on, so the decisions can begin once the anchor's
  transient has settled (a too-confident anchor otherwise leaves a g that never settles out).

The measurement map is the system's h(x) = x[measured] (:meth:`kkl_fdi.systems.System.h`), so the
update is the exact linear Kalman update for either prediction; readings that are missing or invalid
(NaN, ±inf, beyond :data:`kkl_fdi.observer.INVALID_ABS`) never enter it: that sensor's row is left out
of the update and of the likelihood at that sample (the likelihood is the marginal one of the valid
readings, for every hypothesis alike).

Two predictions (``filter``): ``"ukf"``, the unscented transform of :mod:`kkl_fdi.ukf` (scaled sigma
points, α = 1, β = 2, κ = 0; Julier & Uhlmann 2004), and ``"ekf"``, the extended Kalman filter of the
bias-augmented state (F the exact Jacobian of the RK4 step by forward-mode differentiation; for a bias
that enters the output only, Friedland's (1969) two-stage filter is an algebraically equivalent
factorisation of it). Both are exact on a linear system. The UKF is the default: its prediction is
one batched model call on 2n + 1 points, while the Jacobian of a model given only as a torch function
costs several times that. Measured with ``perf/hybrid.py`` (one CPU thread, 8 records of 10 s, in one
run): the UKF bank runs at 0.9–1.1× the speed of the ceiling's :func:`kkl_fdi.ukf.bias_bank`, the EKF
bank at 0.12–0.23×, on the Kuramoto network and the Rössler system alike, and the two give the same
GLR maxima, delays and isolations to the digits printed on those records, whose anchor is 0.05 rad off.
From a real observer's anchor they differ. On the ceiling benchmark's records, anchored on the geometry
observer (0.3–0.7 rad of error per unmeasured phase at 2 s), with each row calibrated and evaluated on that
run's records (``perf/hybrid_settle.py --filter``, settling gate on; one build's records, two runs): the UKF
hybrid has its matched operating point at ×1.75, 17 of 18 cells within 2× of the ceiling's delay, 100 / 100 %
of smooth faults and 1 of 270 faulty records with a healthy sensor isolated; the EKF hybrid ×5, 4 of 18,
93 / 84 % and 23 of 248. A filter linearised 1–2 rad from the truth is not the unscented one. So the benchmark
and the front door keep the UKF.

All filters of all records run in lock-step, batched with torch in float64 on the CPU or a CUDA device
(:func:`kkl_fdi.utils.default_device`). For one record that is torch's dispatch of some hundred small operations
per sample, whatever the arithmetic. So the EKF also has a compiled engine (``engine``; :mod:`kkl_fdi._bank_numba`,
numba, the book's Kuramoto and Rössler models), the same algorithm per record and per sample, equal to the torch
EKF bank to rounding (tests/test_hybrid_numba.py). Measured with ``perf/hybrid_speed.py`` (one thread, one
fault-free record of 5 min, the shipped observer, in one run, on a Zen 5 EPYC): the compiled EKF bank at
2.6·10⁴ samples/s (39 µs per sample), the torch UKF bank at 1.3·10³ and the torch EKF bank at 2.9·10²; with the
KKL estimate, the hybrid end to end at 0.21× the speed of ``cusum-r`` (1.1·10⁵ samples/s in that run). The
arithmetic of six 11-state EKFs with the RK4 step's exact Jacobian is most of the 39 µs, so the issue's goal of
10⁵ samples/s offline is missed about 4.5×, while a compiled online step would fit its 50 µs. The EKF's
detection falls short of the UKF's (above), so this engine is a measured step, not yet the detector's.

Where it is used: the benchmark's ``hybrid-glr`` (anchored on the geometry observer) and ``hybrid-prior``
(the same bank from the prior, :func:`prior_start`) rows, with the settings
:data:`kkl_fdi.benchmark.HYBRID`, the anchor's x0_sd measured on the calibration records
(:func:`anchor_sd`) and the lock scored against the truth (:func:`off_lock`); and the front door,
``Detector.from_saved(model_dir, method="hybrid-glr")``, which returns a :class:`HybridDetector` with the
thresholds the benchmark's calibration job saved beside the observer (``thresholds_hybrid.json``).
"""
from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from .observer import INVALID_ABS
from .simulate import rk4_step
from .utils import default_device, time_steps

#: The method's name, in the benchmark's tables and the CLI's ``--method``.
METHOD = "hybrid-glr"
#: The predictions the bank offers (see the module docstring).
FILTERS = ("ukf", "ekf")
#: The engines that run the bank (:func:`hybrid_bank`'s ``engine``).
ENGINES = ("auto", "torch", "numba")
#: Restart causes, in :class:`Reanchor` and :attr:`HybridResult.cause`'s codes 1 and 2.
CAUSES = ("lock", "covariance")
#: The settings of :func:`hybrid_bank` that a saved calibration or :data:`kkl_fdi.benchmark.HYBRID` carries
#: besides the anchor's time (:func:`bank_kwargs`).
BANK_SETTINGS = ("start", "reanchor_k", "bias_rate", "q_inflation", "settle_p", "settle_max", "filter")
#: The lock test's cap on one sample's NIS, in units of its number of valid readings (module docstring).
NIS_CLIP = 2.0


@dataclass(frozen=True)
class Reanchor:
    """One restart of a record's bank: record index (0-based), sample, time (s) and cause
    (``"lock"``: the nominal filter lost lock on the KKL estimate; ``"covariance"``: a filter's state or
    covariance stopped being finite or positive definite)."""

    record: int
    sample: int
    time: float
    cause: str


@dataclass
class HybridResult:
    """The bank's output on B records of T samples (numpy arrays; 0 before the anchor).

    ``glr`` (B, T, n_y): g^i, the CUSUM of λ^i; ``llr`` (B, T, n_y): λ^i; ``loglik`` (B, T, n_y + 1): ℓ^j
    (j = 0 nominal); ``nis`` (B, T): the nominal filter's normalised innovation squared divided by the
    number of valid readings (about 1 when the filter is consistent); ``distance`` (B, T): d_k, the
    Mahalanobis distance of the lock test; ``window_nis`` (B, T): N_k / ν of the lock test's filter
    (0 until its window is full; about 1 when that filter is consistent); ``tested`` (B, T) int8: the
    lock test's filter j* (0 nominal, i the bias on sensor i); ``start``: the sample the CUSUM starts
    at (g is 0 before it); ``x_nominal`` (B, T, n_x): the nominal filter's estimate (NaN
    before the anchor); ``cause`` (B, T) int8: 0, or 1 + the index of the restart's cause in
    :data:`CAUSES`; ``reanchors``: those restarts in time order (the anchor itself is not one); ``armed``
    (B, T) bool: the record's CUSUM runs at that sample (from ``start`` on, except where the settling gate
    holds it).
    """

    t: np.ndarray
    anchor: int
    glr: np.ndarray
    llr: np.ndarray
    loglik: np.ndarray
    nis: np.ndarray
    distance: np.ndarray
    x_nominal: np.ndarray
    cause: np.ndarray
    window_nis: np.ndarray = None
    tested: np.ndarray = None
    start: int = 0
    armed: np.ndarray = None
    reanchors: list = field(default_factory=list)
    method: str = METHOD

    @property
    def n_reanchors(self) -> np.ndarray:
        """Restarts per record (B,)."""
        return (self.cause > 0).sum(axis=-1)

    def isolate(self) -> np.ndarray:
        """The most likely hypothesis at each sample (B, T): the 1-based sensor of the largest g^i."""
        return np.argmax(self.glr, axis=-1) + 1


def bank_kwargs(settings: dict) -> dict:
    """The keyword arguments of :func:`hybrid_bank` among ``settings`` (those of :data:`BANK_SETTINGS` that it
    holds; a calibration saved before a setting existed leaves that setting at its default)."""
    return {k: settings[k] for k in BANK_SETTINGS if k in settings}


def periodic_coordinates(system) -> np.ndarray:
    """Boolean mask (n_x,) of the coordinates the system declares 2π-periodic: its ``periodic``
    attribute when it has one (a bool, or the 0-based indices of the angles), else every coordinate of
    a ``phase_symmetric`` system (:class:`kkl_fdi.systems.System`: 2π-periodic in each) and none
    otherwise."""
    mask = np.zeros(system.n_x, dtype=bool)
    p = getattr(system, "periodic", None)
    if p is None:
        mask[:] = bool(getattr(system, "phase_symmetric", False))
    elif isinstance(p, (bool, np.bool_)):
        mask[:] = bool(p)
    else:
        mask[np.asarray(list(p), dtype=int)] = True
    return mask


def invalid_readings(y) -> np.ndarray:
    """Readings that never enter a filter: NaN, ±inf and magnitudes beyond
    :data:`kkl_fdi.observer.INVALID_ABS` (the observer's :func:`kkl_fdi.observer.screen` rule)."""
    y = np.asarray(y, dtype=np.float64)
    return ~(np.abs(y) <= INVALID_ABS)


def _positive(name: str, value) -> float:
    try:
        v = float(value)
    except (TypeError, ValueError):
        raise ValueError(f"{name}: must be a number > 0, got {value!r}") from None
    if not v > 0 or not np.isfinite(v):
        raise ValueError(f"{name}: must be a finite number > 0, got {value!r}")
    return v


def _kkl_covariance(n_x: int, x0_sd, P0) -> np.ndarray:
    """P_KKL (n_x, n_x) from exactly one of ``x0_sd`` (scalar or (n_x,), > 0) and ``P0`` (positive
    definite)."""
    if (x0_sd is None) == (P0 is None):
        raise ValueError("x0_sd: give exactly one of x0_sd (the KKL's error standard deviations) and P0 "
                         "(its error covariance)")
    if P0 is None:
        sd = np.asarray(x0_sd, dtype=np.float64)
        if sd.ndim > 1 or (sd.ndim == 1 and sd.shape != (n_x,)):
            raise ValueError(f"x0_sd: expected a number or shape ({n_x},), got shape {sd.shape}")
        if not np.all(sd > 0) or not np.all(np.isfinite(sd)):
            raise ValueError(f"x0_sd: standard deviations must be finite and > 0, got {x0_sd}")
        return np.diag(np.broadcast_to(sd, (n_x,)) ** 2)
    P = np.asarray(P0, dtype=np.float64)
    if P.shape != (n_x, n_x):
        raise ValueError(f"P0: expected shape ({n_x}, {n_x}), got {P.shape}")
    if not np.all(np.isfinite(P)) or not np.allclose(P, P.T, rtol=1e-12, atol=0.0):
        raise ValueError("P0: must be a finite symmetric matrix")
    try:
        np.linalg.cholesky(P)
    except np.linalg.LinAlgError:
        raise ValueError("P0: not positive definite") from None
    return P


def _kkl_estimate(system, t, y, x_hat, observer):
    if (x_hat is None) == (observer is None):
        raise ValueError("x_hat: give exactly one of x_hat (the KKL estimate) and observer")
    if x_hat is not None:
        return np.asarray(x_hat, dtype=np.float64)
    from .observer import screen
    held = np.stack([screen(r)[0] for r in y])
    return observer.estimate(t, held).x_hat


#: A bank of at most this many records runs its torch loop on one CPU thread (:func:`_small_batches_one_thread`).
ONE_THREAD_RECORDS = 32


def _small_batches_one_thread(fn):
    """Run ``fn`` (:func:`hybrid_bank`) with one torch thread on the CPU when its batch has at most
    :data:`ONE_THREAD_RECORDS` records, restoring the caller's setting after. Each sample's tensors are then a few
    thousand numbers, which a second thread cannot share out: it spins. On the 2-core machine with a book build
    beside it, one 12-s record through the shipped observer's hybrid took 51 s of CPU (64 s with a gap of
    missing readings) with torch's default of 2 threads, and 1.5 s with one; ``kkl-fdi detect --method
    hybrid-glr`` took about 18 min on a 30-s record that way. The benchmark's jobs set their threads themselves,
    and a large batch keeps the caller's."""
    import functools

    @functools.wraps(fn)
    def run(system, t, y, *args, **kw):
        import torch
        B = np.shape(y)[0] if np.ndim(y) == 3 else 1
        try:
            cpu = default_device(kw.get("device")).type == "cpu"
        except Exception:          # a bad device: fn names it
            cpu = False
        n = torch.get_num_threads()
        if not (cpu and B <= ONE_THREAD_RECORDS and n > 1):
            return fn(system, t, y, *args, **kw)
        torch.set_num_threads(1)
        try:
            return fn(system, t, y, *args, **kw)
        finally:
            torch.set_num_threads(n)
    return run


@_small_batches_one_thread
def hybrid_bank(system, t, y, x_hat=None, *, t_anchor: float, x0_sd=None, P0=None, observer=None,
                sigma_w: float = 0.02, sigma_v: float = 0.02, bias_rate: float = 0.05,
                reanchor_k: float = 8.0, lock_window: float = 1.0, lock_p: float = 1e-4,
                lead_glr: float = 5.0, start: float | None = None, q_inflation: float = 1.0,
                settle_p: float | None = None, settle_max: float = 3.0, bias_sd: float | None = None,
                filter: str = "ukf", engine: str = "auto", device=None, jitter: float = 1e-10) -> HybridResult:
    """Run the hybrid bank (module docstring) on records ``y`` (B, T, n_y) or (T, n_y) sampled on ``t``.

    ``x_hat`` (B, T, n_x): the KKL estimate (:meth:`kkl_fdi.observer.KKLObserver.estimate`), or
    ``observer`` to compute it (invalid readings held, :func:`kkl_fdi.observer.screen`); only its
    samples from ``t_anchor`` on are read. ``x0_sd`` (a number or (n_x,)): the KKL's error standard
    deviation per state (its measured RMSE), or ``P0`` (n_x, n_x) its error covariance: the anchor's
    covariance and P_KKL of the lock test. ``reanchor_k``: the lock test's k, in standard deviations;
    ``lock_window`` (s), ``lock_p`` (in (0, 1)) and ``lead_glr`` (≥ 0): its window W, false-restart
    probability per test and the level above which the leading hypothesis's filter is tested (module
    docstring). ``start`` (s, in [t_anchor, t[-1]]; default ``t_anchor``): the CUSUM starts at its
    sample. ``settle_p`` (in (0, 1); None: off) and ``settle_max`` (s, > 0): the settling gate (module
    docstring): the CUSUM of a record runs only once its nominal filter is consistent, at most
    ``settle_max`` after the start or a restart.
    ``sigma_w``, ``sigma_v``: the process and measurement noise levels; ``bias_rate``: the bias
    random walk, and ``bias_sd`` (> 0; default ``bias_rate`` · √(1 s)) the bias's standard deviation at each
    anchor; ``filter``: ``"ukf"`` or ``"ekf"``. ``engine``: ``"torch"`` (batched, CPU or CUDA), ``"numba"``
    (the EKF compiled per record, :mod:`kkl_fdi._bank_numba`; the book's own models only) or ``"auto"``: numba
    for the EKF on the CPU where it can run, else torch.

    Everything is checked before any computation: a ``ValueError`` names the parameter.
    """
    import torch

    sigma_w, sigma_v = _positive("sigma_w", sigma_w), _positive("sigma_v", sigma_v)
    bias_rate, q_inflation = _positive("bias_rate", bias_rate), _positive("q_inflation", q_inflation)
    reanchor_k = _positive("reanchor_k", reanchor_k)
    lock_window = _positive("lock_window", lock_window)
    lock_p = _positive("lock_p", lock_p)
    if not lock_p < 1:
        raise ValueError(f"lock_p: must lie in (0, 1), got {lock_p!r}")
    try:
        lead_glr = float(lead_glr)
    except (TypeError, ValueError):
        raise ValueError(f"lead_glr: must be a number >= 0, got {lead_glr!r}") from None
    if not (lead_glr >= 0 and np.isfinite(lead_glr)):
        raise ValueError(f"lead_glr: must be a finite number >= 0, got {lead_glr!r}")
    if settle_p is not None:
        settle_p = _positive("settle_p", settle_p)
        if not settle_p < 1:
            raise ValueError(f"settle_p: must lie in (0, 1), got {settle_p!r}")
    settle_max = _positive("settle_max", settle_max)
    bias_var0 = bias_rate ** 2 * 1.0 if bias_sd is None else _positive("bias_sd", bias_sd) ** 2
    if filter not in FILTERS:
        raise ValueError(f"filter: unknown filter {filter!r}; choose one of {FILTERS}")
    if engine not in ENGINES:
        raise ValueError(f"engine: unknown engine {engine!r}; choose one of {ENGINES}")
    if engine == "numba" and filter != "ekf":
        raise ValueError(f"engine: the numba engine runs the EKF only, got filter={filter!r}")
    compiled = False
    if filter == "ekf" and engine != "torch":      # numba is imported only where it may run (0.5–1 s)
        from . import _bank_numba
        compiled = _bank_numba.available(system)
        if engine == "numba" and not compiled:
            raise ValueError(f"engine: the numba engine has no compiled model of the system {system.name!r} "
                             "(or numba is not installed); use engine='torch'")
    jitter = _positive("jitter", jitter)   # > 0: the nominal filter's bias has variance jitter only
    n_x, n_y = system.n_x, system.n_y
    P_kkl = _kkl_covariance(n_x, x0_sd, P0)
    t = np.asarray(t, dtype=np.float64)
    dts = time_steps(t)
    y = np.asarray(y, dtype=np.float64)
    squeeze = y.ndim == 2
    if squeeze:
        y = y[None]
    if y.ndim != 3 or y.shape[1:] != (t.size, n_y):
        raise ValueError(f"y: expected shape (B, {t.size}, {n_y}), got {y.shape}")
    try:
        t_anchor = float(t_anchor)
    except (TypeError, ValueError):
        raise ValueError(f"t_anchor: must be a time in s, got {t_anchor!r}") from None
    if not t[0] - 1e-12 <= t_anchor < t[-1]:
        raise ValueError(f"t_anchor: must lie in [{t[0]}, {t[-1]}) s, the record's span, got {t_anchor}")
    k_a = int(np.argmax(t >= t_anchor - 1e-9 * max(1.0, abs(t_anchor))))
    if start is None:
        k_s = k_a
    else:
        try:
            start = float(start)
        except (TypeError, ValueError):
            raise ValueError(f"start: must be a time in s, got {start!r}") from None
        if not t[k_a] - 1e-9 * max(1.0, abs(t[k_a])) <= start <= t[-1] + 1e-12:
            raise ValueError(f"start: must lie in [t_anchor, {t[-1]}] s = [{t[k_a]}, {t[-1]}], the record "
                             f"from the anchor on, got {start}")
        k_s = int(np.argmax(t >= start - 1e-9 * max(1.0, abs(start))))
    W = max(1, int(round(lock_window / float(np.median(dts))))) if dts.size else 1
    from statistics import NormalDist
    z_lock = NormalDist().inv_cdf(1.0 - lock_p)
    z_settle = None if settle_p is None else NormalDist().inv_cdf(1.0 - settle_p)
    S_max = max(1, int(round(settle_max / float(np.median(dts))))) if dts.size else 1
    x_hat = _kkl_estimate(system, t, y, x_hat, observer)
    if x_hat.ndim == 2:
        x_hat = x_hat[None]
    if x_hat.shape != (y.shape[0], t.size, n_x):
        raise ValueError(f"x_hat: expected shape ({y.shape[0]}, {t.size}, {n_x}), got {x_hat.shape}")
    if not np.all(np.isfinite(x_hat[:, k_a:])):
        raise ValueError("x_hat: the KKL estimate must be finite from t_anchor on")

    dev = default_device(device)
    if compiled and (engine == "numba" or dev.type == "cpu"):
        return _bank_compiled(system, t, y, x_hat, dts, k_a, k_s, W, S_max, z_lock, z_settle, P_kkl, sigma_v,
                              sigma_w, bias_rate, bias_var0, q_inflation, reanchor_k, lead_glr, jitter, squeeze)
    dd = dict(dtype=torch.float64, device=dev)
    B, T, H, n = y.shape[0], t.size, n_y + 1, n_x + 1
    BH = B * H
    meas = list(system.measured)
    per = periodic_coordinates(system)
    per_y = torch.as_tensor(per[meas], device=dev)
    unmeasured = unmeasured_coordinates(system)
    per_u = torch.as_tensor(per[unmeasured], device=dev)

    bad = invalid_readings(y)
    some_bad = bad.any(axis=(0, 2))                                                  # (T,): any record
    Y = torch.as_tensor(np.where(bad, 0.0, y), **dd).repeat_interleave(H, dim=0)     # filter b·H + j
    valid = torch.as_tensor(~bad, device=dev).repeat_interleave(H, dim=0)           # (BH, T, n_y)
    Xk = torch.as_tensor(x_hat, **dd)                                                # (B, T, n_x)
    Pk = torch.as_tensor(P_kkl, **dd)
    u_idx = torch.as_tensor(unmeasured, device=dev)
    Pk_u = Pk[u_idx[:, None], u_idx]

    def choose(mask, a: float, b: float):      # torch.where on two float64 numbers
        return torch.where(mask, torch.tensor(a, **dd), torch.tensor(b, **dd))

    # H = [C | e_i]: the measured coordinates, plus the bias of the filter's sensor
    Hm = torch.zeros((H, n_y, n), **dd)
    Hm[:, torch.arange(n_y), torch.as_tensor(meas)] = 1.0
    Hm[torch.arange(1, H), torch.arange(n_y), n_x] = 1.0
    Hm = Hm.repeat(B, 1, 1)                                                           # (BH, n_y, n)
    biased = torch.arange(BH, device=dev) % H > 0
    P_anchor = torch.zeros((BH, n, n), **dd)
    P_anchor[:, :n_x, :n_x] = Pk
    P_anchor[:, n_x, n_x] = choose(biased, bias_var0, 0.0) + jitter
    L_anchor = torch.linalg.cholesky(P_anchor)
    q_bias = choose(biased, bias_rate ** 2, 0.0)
    R_all = sigma_v ** 2 * torch.eye(n_y, **dd).expand(BH, n_y, n_y)
    eye_n = torch.eye(n, **dd)
    log2pi = float(np.log(2 * np.pi))
    f = system.f_torch
    predict = _ukf_predict if filter == "ukf" else _ekf_predict

    def wrap_where(d, periodic, every, some):   # wrap to (−π, π] the periodic columns of d
        if every:
            return torch.remainder(d + np.pi, 2 * np.pi) - np.pi
        return torch.where(periodic, torch.remainder(d + np.pi, 2 * np.pi) - np.pi, d) if some else d

    wrap_y = (per_y, bool(per[meas].all()), bool(per[meas].any()))
    wrap_u = (per_u, bool(per[unmeasured].all()), bool(per[unmeasured].any()))

    def update(x, P, k):
        """The linear update with the valid readings of sample k: (x, P, Cholesky factor of P, ℓ, NIS per
        valid reading, ok), ok False where something stopped being finite or positive definite."""
        if some_bad[k]:
            m = valid[:, k]                                                          # (BH, n_y)
            Hk, R = Hm * m[..., None], torch.diag_embed(choose(m, sigma_v ** 2, 1.0))
            nu = torch.where(m, Y[:, k] - torch.einsum("bij,bj->bi", Hm, x), 0.0)
            n_valid = m.sum(-1).to(x.dtype)
        else:
            Hk, R, n_valid = Hm, R_all, float(n_y)
            nu = Y[:, k] - torch.einsum("bij,bj->bi", Hm, x)
        nu = wrap_where(nu, *wrap_y)         # a masked innovation is 0, and stays 0
        PHt = P @ Hk.transpose(1, 2)
        S = Hk @ PHt + R
        Ls, info_s = torch.linalg.cholesky_ex(S)
        K = torch.cholesky_solve(PHt.transpose(1, 2), Ls).transpose(1, 2)           # P Hᵀ S⁻¹
        x = x + torch.einsum("bij,bj->bi", K, nu)
        A = eye_n - K @ Hk
        P = A @ P @ A.transpose(1, 2) + K @ R @ K.transpose(1, 2)                     # Joseph form
        P = 0.5 * (P + P.transpose(1, 2))
        Lp, info_p = torch.linalg.cholesky_ex(P)
        w = torch.linalg.solve_triangular(Ls, nu[..., None], upper=False)[..., 0]
        nis = (w * w).sum(-1)
        ll = -0.5 * (nis + 2 * torch.log(torch.diagonal(Ls, dim1=1, dim2=2)).sum(-1) + n_valid * log2pi)
        ok = (info_s == 0) & (info_p == 0) & torch.isfinite(ll + x.sum(-1) + P.sum((-2, -1)))
        n_valid = n_valid if some_bad[k] else torch.full((BH,), n_valid, **dd)
        return x, P, Lp, ll, nis, n_valid, ok

    def per_record(flag):               # (BH,) → (B,): any filter of the record
        return flag.reshape(B, H).any(-1)

    def restart(x, P, Lp, k, which):    # the records ``which`` (B,) restart from the KKL estimate at k
        rf = which.repeat_interleave(H)
        xa = torch.zeros((BH, n), **dd)
        xa[:, :n_x] = Xk[:, k].repeat_interleave(H, dim=0)
        return (torch.where(rf[:, None], xa, x), torch.where(rf[:, None, None], P_anchor, P),
                torch.where(rf[:, None, None], L_anchor, Lp))

    glr = torch.zeros((B, T, n_y), **dd)
    llr = torch.zeros((B, T, n_y), **dd)
    loglik = torch.zeros((B, T, H), **dd)
    nis_out = torch.zeros((B, T), **dd)
    dist = torch.zeros((B, T), **dd)
    x_nom = torch.full((B, T, n_x), float("nan"), **dd)
    wnis_out = torch.zeros((B, T), **dd)
    tested_out = torch.zeros((B, T), dtype=torch.int8, device=dev)
    ring = torch.zeros((BH, W), **dd)          # each filter's NIS of its last W updates
    ring_n = torch.zeros((BH, W), **dd)        # and its numbers of valid readings
    n_upd = torch.zeros(B, dtype=torch.long, device=dev)    # updates since the anchor or last restart
    rec0 = torch.arange(B, device=dev) * H
    cause = torch.zeros((B, T), dtype=torch.int8, device=dev)
    g = torch.zeros((B, n_y), **dd)
    none = torch.zeros(B, dtype=torch.bool, device=dev)
    armed = torch.zeros(B, dtype=torch.bool, device=dev)        # the record's CUSUM runs (settling gate)
    retried = torch.zeros(B, dtype=torch.bool, device=dev)      # its hold has had its restart
    since = torch.full((B,), k_s, dtype=torch.long, device=dev)  # its gate's deadline counts from here
    armed_out = torch.zeros((B, T), dtype=torch.bool, device=dev)
    x, P, Lp = restart(torch.zeros((BH, n), **dd), P_anchor, L_anchor, k_a, ~none)
    for k in range(k_a, T):
        fresh = ~none if k == k_a else none
        if k > k_a:
            dt = float(dts[k - 1])
            x, P = predict(f, x, P, Lp, dt, n_x, q_inflation * (sigma_w * dt) ** 2 + jitter,
                           q_bias * dt + jitter)
            broken = per_record(~torch.isfinite(x.sum(-1) + P.sum((-2, -1))))
            gmax, lead = g.max(-1)
            j_star = torch.where(gmax > lead_glr, lead + 1, 0)                      # (B,)
            idx = rec0 + j_star
            d = wrap_where(x[idx][:, u_idx] - Xk[:, k, u_idx], *wrap_u)
            Lm, info_m = torch.linalg.cholesky_ex(P[idx][:, u_idx[:, None], u_idx] + Pk_u)
            v = torch.linalg.solve_triangular(Lm, d[..., None], upper=False)[..., 0]
            d2 = (v * v).sum(-1)
            broken = broken | (info_m != 0) | ~torch.isfinite(d2)
            N_w, nu_w = ring.sum(-1)[idx], ring_n.sum(-1)[idx]
            full = n_upd >= W
            q_w = _chi2_quantile(nu_w, z_lock)
            incons = full & (N_w > q_w)
            far = d2 > reanchor_k ** 2
            if z_settle is not None:    # a held bank is re-anchored on inconsistency alone, once per hold
                far = far | (~armed & ~retried)
            lock = ~broken & incons & far
            if z_settle is not None:
                retried = retried | (lock & ~armed)
            dist[:, k] = torch.where(broken, 0.0, d2).sqrt()
            wnis_out[:, k] = torch.where(full, N_w / nu_w.clamp(min=1.0), 0.0)
            tested_out[:, k] = j_star.to(torch.int8)
            fresh = broken | lock
            if bool(fresh.any()):
                cause[:, k] = torch.where(broken, 2, torch.where(lock, 1, 0)).to(torch.int8)
                x, P, Lp = restart(x, P, Lp, k, fresh)
        x, P, Lp, ll, nis, n_valid, ok = update(x, P, k)
        failed = per_record(~ok)        # the update broke: restart from the anchor, without this sample
        if bool(failed.any()):
            x, P, Lp = restart(x, P, Lp, k, failed)
            if k > k_a:
                cause[:, k] = torch.where(failed & (cause[:, k] == 0), 2, cause[:, k]).to(torch.int8)
            fresh = fresh | failed
            ll, nis = torch.nan_to_num(ll), torch.nan_to_num(nis)
        slot = (k - k_a) % W
        ring[:, slot], ring_n[:, slot] = torch.minimum(nis, NIS_CLIP * n_valid), n_valid
        n_upd = n_upd + 1
        ll = ll.reshape(B, H)
        lam = ll[:, 1:] - ll[:, :1]
        if k >= k_s:
            if z_settle is None:
                armed = ~none
            else:       # the nominal filter consistent over a full window, or the deadline passed
                N0, n0 = ring.sum(-1)[rec0], ring_n.sum(-1)[rec0]
                settled = (n_upd >= W) & (N0 <= _chi2_quantile(n0, z_settle))
                armed = armed | settled | (k - since >= S_max)
                retried = retried & ~armed
            g = torch.where(armed[:, None], torch.clamp(g + lam, min=0.0), g)
        nis = nis[::H] / n_valid[::H].clamp(min=1.0)
        if bool(fresh.any()):
            ll = torch.where(fresh[:, None], 0.0, ll)
            lam = torch.where(fresh[:, None], 0.0, lam)
            g = torch.where(fresh[:, None], 0.0, g)
            nis = torch.where(fresh, 0.0, nis)
            rf = fresh.repeat_interleave(H)
            ring = torch.where(rf[:, None], 0.0, ring)
            ring_n = torch.where(rf[:, None], 0.0, ring_n)
            n_upd = torch.where(fresh, 0, n_upd)
            if z_settle is not None:    # a restart of a running test holds it again, with a new deadline;
                since = torch.where(fresh & armed, max(k, k_s), since)   # one while held keeps the deadline
                armed = armed & ~fresh
        glr[:, k], llr[:, k], loglik[:, k], nis_out[:, k] = g, lam, ll, nis
        armed_out[:, k] = armed if k >= k_s else none
        x_nom[:, k] = x[::H, :n_x]

    cause_np = cause.cpu().numpy()
    events = _reanchors(cause_np, t)
    out = HybridResult(t=t, anchor=k_a, glr=glr.cpu().numpy(), llr=llr.cpu().numpy(),
                       loglik=loglik.cpu().numpy(), nis=nis_out.cpu().numpy(), distance=dist.cpu().numpy(),
                       x_nominal=x_nom.cpu().numpy(), cause=cause_np, reanchors=events,
                       window_nis=wnis_out.cpu().numpy(), tested=tested_out.cpu().numpy(), start=k_s,
                       armed=armed_out.cpu().numpy())
    return _squeezed(out) if squeeze else out


def _bank_compiled(system, t, y, x_hat, dts, k_a, k_s, W, S_max, z_lock, z_settle, P_kkl, sigma_v, sigma_w,
                   bias_rate, bias_var0, q_inflation, reanchor_k, lead_glr, jitter, squeeze) -> HybridResult:
    """:func:`hybrid_bank`'s EKF bank in compiled code (:mod:`kkl_fdi._bank_numba`), on checked inputs."""
    from . import _bank_numba as nb
    code, om, A, kap, pr = nb.model_spec(system)
    n_x, n_y = system.n_x, system.n_y
    B, T, H, n = y.shape[0], t.size, n_y + 1, n_x + 1
    meas = np.asarray(system.measured, dtype=np.int64)
    per = periodic_coordinates(system)
    unmeasured = unmeasured_coordinates(system)
    un = np.asarray(unmeasured, dtype=np.int64)
    bad = invalid_readings(y)
    P_anchor = np.zeros((H, n, n))
    P_anchor[:, :n_x, :n_x] = P_kkl
    P_anchor[:, n_x, n_x] = jitter
    P_anchor[1:, n_x, n_x] += bias_var0
    out = {"glr": np.zeros((B, T, n_y)), "llr": np.zeros((B, T, n_y)), "loglik": np.zeros((B, T, H)),
           "nis": np.zeros((B, T)), "distance": np.zeros((B, T)), "window_nis": np.zeros((B, T)),
           "tested": np.zeros((B, T), dtype=np.int8), "cause": np.zeros((B, T), dtype=np.int8),
           "armed": np.zeros((B, T), dtype=np.bool_), "x_nominal": np.full((B, T, n_x), np.nan)}
    nb._records(code, om, A, kap, pr, np.ascontiguousarray(np.where(bad, 0.0, y)), np.ascontiguousarray(~bad),
                np.ascontiguousarray(x_hat, dtype=np.float64), np.asarray(dts, dtype=np.float64), meas,
                np.ascontiguousarray(per[meas]), un, np.ascontiguousarray(per[un]),
                np.ascontiguousarray(P_kkl[np.ix_(un, un)]), P_anchor, sigma_v ** 2, q_inflation * sigma_w ** 2,
                jitter, bias_rate ** 2, W, k_a, k_s, z_lock, np.nan if z_settle is None else z_settle, S_max,
                reanchor_k ** 2, lead_glr, out["glr"], out["llr"], out["loglik"], out["nis"], out["distance"],
                out["window_nis"], out["tested"], out["cause"], out["armed"], out["x_nominal"])
    cause = out.pop("cause")
    events = _reanchors(cause, t)
    res = HybridResult(t=t, anchor=k_a, cause=cause, reanchors=events, start=k_s, **out)
    return _squeezed(res) if squeeze else res


def _reanchors(cause: np.ndarray, t) -> list:
    """The restarts of ``cause`` (B, T; 0, or 1 + the index in :data:`CAUSES`) as :class:`Reanchor` events in time
    order."""
    return [Reanchor(int(b), int(k), float(t[k]), CAUSES[int(cause[b, k]) - 1])
            for k, b in sorted((k, b) for b, k in zip(*np.nonzero(cause)))]


def _squeezed(res: HybridResult) -> HybridResult:
    """The result of one record given as (T, n_y): its per-record arrays without the batch axis."""
    for name in ("glr", "llr", "loglik", "nis", "distance", "x_nominal", "cause", "window_nis", "tested", "armed"):
        setattr(res, name, getattr(res, name)[0])
    return res


def unmeasured_coordinates(system) -> list:
    """The 0-based coordinates the system does not measure (every one when it measures them all): where the lock
    test compares the filter with the KKL, and where :func:`off_lock` scores the filter."""
    return [j for j in range(system.n_x) if j not in system.measured] or list(range(system.n_x))


def _chi2_quantile(nu, z: float):
    """The χ²_ν quantile at the standard normal quantile ``z`` (tensor ν ≥ 0; ν < 1 counts as 1), by
    Wilson–Hilferty's approximation ν(1 − a + z√a)³ with a = 2/(9ν): the lock test's and the settling gate's."""
    a = 2.0 / (9.0 * nu.clamp(min=1.0))
    return nu * (1.0 - a + z * a.sqrt()) ** 3


def _process_noise(N, n, q_state, q_bias, like):
    import torch
    q = torch.full((N, n), q_state, dtype=like.dtype, device=like.device)
    q[:, n - 1] = q_bias
    return torch.diag_embed(q)


def _ukf_predict(f, x, P, L, dt, n_x, q_state, q_bias):
    """The unscented prediction of (x, P) over one RK4 step, from L with P = L Lᵀ (scaled sigma points,
    α = 1, β = 2, κ = 0: weight 1/(2n) on each of the 2n outer points, 0 on the centre's mean term and 2
    on its covariance term); the biases (the last coordinate) are constant over the step, their random
    walk is ``q_bias``."""
    import torch
    N, n = x.shape
    D = float(np.sqrt(n)) * L.transpose(1, 2)
    Xs = torch.cat([x[:, None], x[:, None] + D, x[:, None] - D], 1)                       # (N, 2n + 1, n)
    Xp = Xs.clone()
    Xp[..., :n_x] = rk4_step(f, Xs[..., :n_x].reshape(-1, n_x), dt).reshape(N, 2 * n + 1, n_x)
    xm = Xp[:, 1:].mean(1)
    dX = Xp - xm[:, None]
    Pp = (dX[:, 1:].transpose(1, 2) @ dX[:, 1:]) / (2 * n) + 2.0 * dX[:, 0, :, None] * dX[:, 0, None, :]
    Pp = Pp + _process_noise(N, n, q_state, q_bias, x)
    return xm, 0.5 * (Pp + Pp.transpose(1, 2))


def _ekf_predict(f, x, P, L, dt, n_x, q_state, q_bias):
    """The extended prediction: x⁻ = RK4_δ(x), P⁻ = F P Fᵀ + Q with F the exact Jacobian of the RK4
    step (forward-mode differentiation, one pass on n_x copies of the batch) and 1 for the bias."""
    import torch
    import torch.autograd.forward_ad as fwad
    N, n = x.shape
    rep = x[:, None, :n_x].expand(N, n_x, n_x).reshape(-1, n_x)
    tangents = torch.eye(n_x, dtype=x.dtype, device=x.device).expand(N, n_x, n_x).reshape(-1, n_x)
    with fwad.dual_level():
        out = fwad.unpack_dual(rk4_step(f, fwad.make_dual(rep, tangents), dt))
    F = torch.eye(n, dtype=x.dtype, device=x.device).expand(N, n, n).clone()
    F[:, :n_x, :n_x] = out.tangent.reshape(N, n_x, n_x).transpose(1, 2)
    Pp = F @ P @ F.transpose(1, 2) + _process_noise(N, n, q_state, q_bias, x)
    xp = out.primal.reshape(N, n_x, n_x)[:, 0]
    return torch.cat([xp, x[:, n_x:]], 1), 0.5 * (Pp + Pp.transpose(1, 2))


def anchor_sd(system, t, x_hat, x, t_anchor: float, floor: float = 1e-3) -> np.ndarray:
    """The KKL's error standard deviation per state at ``t_anchor`` (n_x,): the root mean square over
    records of x̂(t_anchor) − x(t_anchor), wrapped to (−π, π] in the periodic coordinates, at least
    ``floor``. ``x_hat``, ``x`` (B, T, n_x): the KKL estimate and the truth of *fault-free calibration*
    records (simulations, whose truth is known); this is how the bank's ``x0_sd`` is measured once, like a
    threshold, and it never comes from the records the bank is run on."""
    from .utils import wrap
    t = np.asarray(t, dtype=np.float64)
    x_hat, x = np.asarray(x_hat, dtype=np.float64), np.asarray(x, dtype=np.float64)
    if x_hat.shape != x.shape or x.ndim != 3 or x.shape[1:] != (t.size, system.n_x):
        raise ValueError(f"x_hat: expected the shape of x, (B, {t.size}, {system.n_x}), got {x_hat.shape} "
                         f"and {x.shape}")
    if not t[0] - 1e-12 <= float(t_anchor) <= t[-1]:
        raise ValueError(f"t_anchor: must lie in [{t[0]}, {t[-1]}] s, got {t_anchor}")
    k = int(np.argmax(t >= float(t_anchor) - 1e-9 * max(1.0, abs(float(t_anchor)))))
    e = x_hat[:, k] - x[:, k]
    per = periodic_coordinates(system)
    e[:, per] = wrap(e[:, per])
    return np.maximum(np.sqrt((e ** 2).mean(0)), floor)


def prior_start(system, t, y, sigma_v: float = 0.02):
    """The bank's start without a KKL observer (the benchmark's ``hybrid-prior`` row): (x_hat, P0) with
    x_hat (B, T, n_x) constant in time, the measured coordinates at the first readings and the others at
    the centre of the system's box, and P0 their variances σ_v² and (hi − lo)²/12 (the box's uniform
    variance), as :func:`kkl_fdi.ukf.ukf` starts from the prior. Re-anchoring on it goes back to the
    prior, whose covariance is so wide that the lock test's distance hardly ever exceeds k: this row
    shows what the bank does with nothing to go back to."""
    y = np.asarray(y, dtype=np.float64)
    if y.ndim == 2:
        y = y[None]
    lo, hi = system.box
    meas = list(system.measured)
    x0 = np.full((y.shape[0], system.n_x), 0.5 * (lo + hi))
    first = np.where(invalid_readings(y[:, 0]), 0.5 * (lo + hi), y[:, 0])
    x0[:, meas] = first
    p = np.full(system.n_x, (hi - lo) ** 2 / 12.0)
    p[meas] = float(sigma_v) ** 2
    return np.repeat(x0[:, None], np.asarray(t).size, axis=1), np.diag(p)


#: The nominal filter is off lock when it is this far (rad on a phase, the state's units otherwise) off
#: the truth on an unmeasured coordinate (:func:`off_lock`).
OFF_LOCK = 1.0


def off_lock(system, x_nominal, x, t, t_from: float, t_until=None) -> np.ndarray:
    """Per record (B,): whether the nominal filter's estimate is more than :data:`OFF_LOCK` off the truth
    on an unmeasured coordinate (wrapped where periodic) at some sample in [``t_from``, ``t_until``)
    (``t_until`` (B,), NaN or None: to the end; the benchmark passes the fault's onset, after which the
    nominal filter is the wrong model). The truth only scores here; it never enters a bank."""
    from .utils import wrap
    t = np.asarray(t, dtype=np.float64)
    un = unmeasured_coordinates(system)
    per = periodic_coordinates(system)[un]
    e = np.asarray(x_nominal, dtype=np.float64)[..., un] - np.asarray(x, dtype=np.float64)[..., un]
    e[..., per] = wrap(e[..., per])
    err = np.nan_to_num(np.abs(e), nan=0.0).max(-1)                               # (B, T)
    until = np.full(err.shape[0], np.inf) if t_until is None else np.where(
        np.isnan(np.asarray(t_until, dtype=np.float64)), np.inf, np.asarray(t_until, dtype=np.float64))
    inside = (t[None] >= t_from - 1e-9) & (t[None] < until[:, None] - 1e-12)
    return (np.where(inside, err, 0.0) > OFF_LOCK).any(-1)


# ------------------------------------------------------------------------------- isolation after an alarm
#: :func:`window_isolation`'s window: from this many seconds before the alarm ...
WINDOW_LOOK = 5.0
#: ... to this many after it (``kkl-fdi detect --isolate-by-model`` uses both).
WINDOW_HORIZON = 2.0


def window_isolation(detector, t, y, x_hat, alarms, look: float = WINDOW_LOOK, horizon: float = WINDOW_HORIZON,
                     skip: float = 1.0, bias_sd: float = 1.0, device=None) -> list:
    """Name the faulty sensor after another detector's alarm with the hybrid's bank on a window around it: the
    model decides *which* sensor, the fast detector decides *when* (a single-fault hypothesis test, Willsky &
    Jones 1976, on evidence the KKL residual has lost; issue 24's isolation spread).

    For each record b with an alarm at ``alarms[b]`` (s; None: no alarm), the bank of :func:`hybrid_bank` runs
    on the window from ``look`` s before the alarm (no earlier than the saved anchor time, the observer's
    settling) to ``horizon`` s after it, anchored on the KKL estimate ``x_hat[b]`` at the window's start with the
    saved calibration's anchor covariance, noise level and bank settings (``detector``: a
    :class:`HybridDetector`), and a wide prior on each bias (``bias_sd``), so that a fault already present at the
    anchor is a bias its filter can take up. The evidence for "sensor i is biased" against "no fault" is the
    log-likelihood ratio summed from ``skip`` s after the anchor to the window's end, E_i = Σ_k λ^i_k, the log
    Bayes factor of the two hypotheses on that span; the sensor of the largest E_i is named at the window's
    end, or none when every E_i ≤ 0 (no single biased sensor explains the readings better than no fault: the
    alarm is not a sensor bias the model can see). The evidence of the whole window counts, restarts or not:
    counting it only after the bank's last restart named no sensor on 69 of the 218 faulty windows of
    perf/isolation_spread.py (against 1), since a fault present at the anchor often restarts the bank, and its
    evidence before the restart is the fault's. One blind spot, measured on 100 fault-free windows of the
    shipped observer: a bank that has not converged, without the lock test noticing (its KKL anchor 2.4 rad off
    on an unmeasured phase), gave sensors 1, 2 and 3 the evidence 1552, 1533 and 1282, and sensor 1 was named;
    the other 99 named none. (Naming none when the runner-up is within 2× of the leader removes that one, but
    names none on 71 of the 218 faulty windows, so it is not done.)

    ``t`` (T,) uniform; ``y`` (B, T, n_y) or (T, n_y); ``x_hat`` (B, T, n_x) or (T, n_x), the detector's KKL
    estimate. Returns, per record, None (no alarm) or a dict: ``sensor`` (1-based, or None), ``time`` (the
    window's end), ``anchor`` (its start), ``evidence`` (E, list of n_y), ``reanchors`` (restarts in the window).
    Every problem is refused before any computation, naming the parameter. All windows have the same length,
    so they run as one batch.
    """
    t = np.asarray(t, dtype=np.float64)
    y = np.asarray(y, dtype=np.float64)
    x_hat = np.asarray(x_hat, dtype=np.float64)
    if y.ndim == 2:
        y, x_hat = y[None], x_hat[None]
    obs = detector.obs
    n_x, n_y = obs.system.n_x, obs.system.n_y
    if t.ndim != 1 or t.size < 2:
        raise ValueError(f"t: expected a 1-d time grid, got shape {t.shape}")
    dts = np.diff(t)
    dt = float(np.median(dts))
    if not np.allclose(dts, dt, rtol=1e-6, atol=0.0):
        raise ValueError("t: the windows need a uniform time grid (put the record on its nominal grid first)")
    if y.ndim != 3 or y.shape[1:] != (t.size, n_y):
        raise ValueError(f"y: expected shape (B, {t.size}, {n_y}), got {y.shape}")
    if x_hat.shape != (y.shape[0], t.size, n_x):
        raise ValueError(f"x_hat: expected shape ({y.shape[0]}, {t.size}, {n_x}), got {x_hat.shape}")
    alarms = list(alarms)
    if len(alarms) != y.shape[0]:
        raise ValueError(f"alarms: expected one alarm time (or None) per record, {y.shape[0]}, got {len(alarms)}")
    look, bias_sd = _positive("look", look), _positive("bias_sd", bias_sd)
    for name, v in (("horizon", horizon), ("skip", skip)):
        if not (np.isfinite(v) and v >= 0):
            raise ValueError(f"{name}: must be a finite number >= 0, got {v!r}")
    if not skip < look + horizon:
        raise ValueError(f"skip: must be shorter than the window, look + horizon = {look + horizon} s, got {skip}")
    n = int(round((look + horizon) / dt)) + 1
    k_first = int(np.searchsorted(t - t[0], float(detector.settings["t_anchor"]) - 1e-6 * dt))
    if t.size - k_first < n:
        raise ValueError(f"t: the record has {t.size - k_first} samples from its anchor time (the observer's "
                         f"settling, {detector.settings['t_anchor']:g} s after its start) on, fewer than one "
                         f"window of {n}")
    starts = []
    for b, ta in enumerate(alarms):
        if ta is None:
            starts.append(None)
            continue
        ta = float(ta)
        if not t[0] <= ta <= t[-1]:
            raise ValueError(f"alarms: record {b}'s alarm at {ta} s lies outside the record [{t[0]}, {t[-1]}] s")
        k_end = min(int(np.searchsorted(t, ta + horizon - 1e-9 * dt)), t.size - 1)
        starts.append(min(max(k_end - n + 1, k_first), t.size - n))
    rows = [b for b, k0 in enumerate(starts) if k0 is not None]
    out = [None] * len(alarms)
    if not rows:
        return out
    xs = np.stack([x_hat[b, starts[b]:starts[b] + n] for b in rows])
    if not np.all(np.isfinite(xs[:, 0])):
        raise ValueError("x_hat: the KKL estimate must be finite at each window's start")
    ys = np.stack([y[b, starts[b]:starts[b] + n] for b in rows])
    tw = t[:n] - t[0]
    st = detector.settings
    res = hybrid_bank(obs.system, tw, ys, xs, t_anchor=0.0, x0_sd=detector.x0_sd, sigma_w=detector.sigma,
                      sigma_v=detector.sigma, bias_rate=st["bias_rate"], q_inflation=st.get("q_inflation", 1.0),
                      reanchor_k=st["reanchor_k"], bias_sd=bias_sd, filter=st.get("filter", "ukf"), device=device)
    evidence = res.llr[:, int(np.searchsorted(tw, skip - 1e-9 * dt)):].sum(1)
    for j, b in enumerate(rows):
        e = evidence[j]
        out[b] = {"sensor": int(np.argmax(e)) + 1 if e.max() > 0 else None,
                  "time": float(t[starts[b] + n - 1]), "anchor": float(t[starts[b]]),
                  "evidence": [float(v) for v in e], "reanchors": int(res.n_reanchors[j])}
    return out


# ------------------------------------------------------------------------------------------ the front door
@dataclass
class HybridDecisions:
    """The hybrid detector's decisions on one record (:meth:`HybridDetector.run`).

    ``t`` (T,); ``glr`` (T, n_y): g^i; ``detected`` (T,): some g^i > h_i at or after the start;
    ``isolated`` (T, n_y): at an alarm sample, the one sensor whose g^i / h_i is largest (the most likely
    hypothesis; a single-fault test names one sensor at a time); ``restart`` (T,): the bank restarted
    there (re-anchored on the KKL estimate); ``invalid`` (T, n_y): readings that never entered a filter.
    ``detection_time``, ``isolation_times`` ({sensor: first time it was isolated}), ``reanchors``."""

    t: np.ndarray
    glr: np.ndarray
    detected: np.ndarray
    isolated: np.ndarray
    restart: np.ndarray
    invalid: np.ndarray
    detection_time: float | None
    isolation_times: dict
    reanchors: list
    held: list = field(default_factory=list)

    def summary(self) -> dict:
        """What ``kkl-fdi detect`` prints: first alarm, first isolation per sensor, the restarts (an operator
        wants to see a re-anchor), the spans from the start on in which the test was held while the bank
        settled (``until`` None: to the end of the record, which then went undecided there), the samples and
        those with an invalid reading."""
        return {"detected_at": self.detection_time,
                "isolated": {str(k): v for k, v in sorted(self.isolation_times.items())},
                "reanchors": [{"t": r.time, "cause": r.cause} for r in self.reanchors],
                "held": [{"from": a, "until": b} for a, b in self.held],
                "samples_with_invalid_readings": int(self.invalid.any(-1).sum()), "samples": int(self.t.size)}


def held_spans(t, armed, start: int) -> list:
    """The spans [from, until) from sample ``start`` on where ``armed`` (T,) is False: (time, time or None
    when the span runs to the end of the record)."""
    off = ~np.asarray(armed, dtype=bool)
    off[:start] = False
    edges = np.flatnonzero(np.diff(np.concatenate([[0], off.astype(np.int8), [0]])))
    return [(float(t[a]), float(t[b]) if b < t.size else None) for a, b in zip(edges[::2], edges[1::2])]


class HybridDetector:
    """``hybrid-glr`` as a detector: the bank of :func:`hybrid_bank` on the KKL observer ``obs``'s estimate,
    with a saved :class:`kkl_fdi.thresholds.Calibration` (:func:`kkl_fdi.thresholds.hybrid_calibration`:
    thresholds h_i, the anchor's x0_sd, the bank's settings and noise level). Built by
    :meth:`kkl_fdi.fdi.Detector.from_saved` with ``method="hybrid-glr"``. It decides a whole record at once
    (the bank runs over the record; there is no online step in this version)."""

    def __init__(self, obs, calibration):
        v = calibration.values
        n_x, n_y = obs.system.n_x, obs.system.n_y
        try:
            h = np.asarray(v["h"], dtype=np.float64)
            sd = np.asarray(v["x0_sd"], dtype=np.float64)
            st = dict(v["settings"])
            sigma = float(v["sigma"])
            st["t_anchor"], st["start"], st["reanchor_k"], st["bias_rate"]
        except (KeyError, TypeError, ValueError) as e:
            raise ValueError(f"method: hybrid-glr: the calibration in {calibration.source} is unusable "
                             f"({type(e).__name__}: {e})") from None
        if h.shape != (n_y,) or not np.all(h > 0) or not np.all(np.isfinite(h)):
            raise ValueError(f"method: hybrid-glr: thresholds h must be {n_y} finite numbers > 0, got {h.tolist()}")
        if sd.shape != (n_x,) or not np.all(sd > 0):
            raise ValueError(f"method: hybrid-glr: x0_sd must be {n_x} numbers > 0, got {sd.tolist()}")
        self.obs, self.h, self.x0_sd, self.settings, self.sigma = obs, h, sd, st, sigma
        self.calibration = calibration

    @property
    def method(self) -> str:
        return METHOD

    @property
    def values(self) -> dict:
        return {"h": self.h.tolist(), "x0_sd": self.x0_sd.tolist(), **self.settings, "sigma": self.sigma}

    def describe(self) -> dict:
        """The method, how its thresholds were calibrated, their values (as :meth:`kkl_fdi.fdi.Detector.describe`)."""
        return {"method": self.method, "thresholds": self.calibration.text, "threshold_values": self.values}

    def run(self, t, y, device=None) -> HybridDecisions:
        """Decide the record y (T, n_y) on t: the bank from ``t_anchor`` on the observer's estimate (invalid
        readings held for the observer, left out of every filter), alarms from ``start``. A record that
        ends before the start can decide nothing: refused (``t:``), never a silent "no fault"."""
        t = np.asarray(t, dtype=np.float64)
        y = np.asarray(y, dtype=np.float64)
        st = self.settings
        if t.ndim != 1 or t.size < 2 or t[-1] < st["start"]:
            raise ValueError(f"t: the hybrid decides from t = {st['start']:g} s on (its bank starts at "
                             f"{st['t_anchor']:g} s), but the record ends at {t[-1] if t.size else 'its start'} s")
        res = hybrid_bank(self.obs.system, t, y, observer=self.obs, t_anchor=st["t_anchor"], x0_sd=self.x0_sd,
                          sigma_w=self.sigma, sigma_v=self.sigma, device=device, **bank_kwargs(st))
        ratio = res.glr / self.h
        live = t >= t[res.start] - 1e-12
        detected = live & (ratio.max(-1) > 1.0)
        isolated = np.zeros_like(ratio, dtype=bool)
        k = np.flatnonzero(detected)
        isolated[k, np.argmax(ratio[k], axis=-1)] = True
        bad = invalid_readings(y)          # an invalid reading is a fault of its sensor, as in the other rules:
        isolated |= bad                    # it never enters a filter, so it must not pass as "no fault"
        detected |= bad.any(-1)
        k = np.flatnonzero(detected)
        iso_times = {int(i) + 1: float(t[np.argmax(isolated[:, i])]) for i in range(ratio.shape[1])
                     if isolated[:, i].any()}
        return HybridDecisions(t=t, glr=res.glr, detected=detected, isolated=isolated, restart=res.cause > 0,
                               invalid=bad, detection_time=float(t[k[0]]) if k.size else None,
                               isolation_times=iso_times, reanchors=res.reanchors,
                               held=held_spans(t, res.armed, res.start))
