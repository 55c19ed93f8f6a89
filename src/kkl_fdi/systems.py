"""Dynamical systems ẋ = f(x), y = h(x) (book eq-system (the paper's system), noise and faults excluded).

A system is a small object with the vector field ``f`` (batched torch), the output map ``h``
(a selection of measured coordinates), a box of initial conditions and a JSON-able ``config``.
``make_system(config)`` rebuilds one from its configuration, so artefacts can record it.

The Kuramoto network of Sec. IV-A comes in three forms:

* ``"authors"`` (default): the system the authors' public code simulates,
  θ̇_i = ω_i + (K/N) Σ_j A_ji sin(θ_j − θ_i), with their K = 3, ω and A;
* ``"printed"``: the equation printed in the paper, the paper's eq. kuramoto (notebook 01),
  θ̇_i = ω_i + Σ_j a_ij sin(θ_i − θ_j), with the same ω and a_ij = A_ij;
* ``"random"``: a seeded random network in the authors' convention, of any size.
"""
from __future__ import annotations

import json
from dataclasses import dataclass, field
from importlib import resources
from typing import TYPE_CHECKING

import numpy as np

if TYPE_CHECKING:   # torch loads lazily, on first use
    import torch

KURAMOTO_FORMS = ("authors", "printed", "random")


def authors_parameters() -> dict:
    """The authors' Kuramoto parameters (N, K, ω, A), shipped in the package data."""
    with resources.files("kkl_fdi").joinpath("data/kuramoto_authors.json").open() as fh:
        return json.load(fh)


@dataclass
class System:
    """Base class: subclasses define ``f_torch`` and the fields below."""

    name: str
    n_x: int
    measured: tuple  # 0-based indices of the measured coordinates, h(x) = x[measured]
    box: tuple = (-2.0, 2.0)
    #: True when f is invariant to a common shift of all coordinates and 2π-periodic in each
    #: (phase oscillators); the geometry-aware observer needs it.
    phase_symmetric: bool = False
    config: dict = field(default_factory=dict)

    @property
    def n_y(self) -> int:
        return len(self.measured)

    def f_torch(self, x: torch.Tensor) -> torch.Tensor:  # pragma: no cover - abstract
        raise NotImplementedError

    def f(self, x):
        """Vector field f(x) for a batch ``(..., n_x)``; numpy in, numpy out, torch in, torch out."""
        if isinstance(x, np.ndarray) or not hasattr(x, "detach"):
            return self.f_numpy(np.asarray(x, dtype=np.float64))
        return self.f_torch(x)

    def f_numpy(self, x: np.ndarray) -> np.ndarray:
        import torch
        return self.f_torch(torch.as_tensor(x)).numpy()

    def h(self, x):
        """Output map h(x) = x[measured] (a coordinate selection, so ℓ_h = ℓ_{h_i} = 1)."""
        return x[..., list(self.measured)]

    def output_matrix(self) -> np.ndarray:
        """C with h(x) = C x."""
        C = np.zeros((self.n_y, self.n_x))
        C[np.arange(self.n_y), list(self.measured)] = 1.0
        return C


class Kuramoto(System):
    """Kuramoto network θ̇ = ω + coupling(θ); see the module docstring for the forms."""

    def __init__(self, omega, A, K=1.0, form="authors", measured=(0, 1, 2, 3, 4), box=(-2.0, 2.0),
                 config=None):
        omega = np.asarray(omega, dtype=np.float64)
        A = np.asarray(A, dtype=np.float64)
        n = omega.shape[0]
        if A.shape != (n, n):
            raise ValueError(f"A: expected shape {(n, n)}, got {A.shape}")
        if form not in ("authors", "printed"):
            raise ValueError(f"form: unknown Kuramoto form {form!r}; choose 'authors' or 'printed'")
        measured = tuple(int(i) for i in measured)
        if len(measured) == 0 or min(measured) < 0 or max(measured) >= n:
            raise ValueError(f"measured: node indices must lie in 1..{n}, got "
                             f"{[i + 1 for i in measured]}")
        if len(set(measured)) != len(measured):
            raise ValueError("measured: node indices must be distinct")
        super().__init__(name=f"kuramoto-{form}", n_x=n, measured=measured, box=tuple(box),
                         phase_symmetric=True, config=config or {})
        self.form = form
        self.omega = omega
        self.A = A
        self.K = float(K)
        self._torch = None   # ω and A as tensors, made on the first torch evaluation (torch loads lazily)

    def f_torch(self, x: torch.Tensor) -> torch.Tensor:
        """authors: ω_i + (K/N) Σ_j A_ji sin(θ_j − θ_i);  printed: ω_i + Σ_j a_ij sin(θ_i − θ_j).

        Evaluated with sin(θ_j − θ_i) = sin θ_j cos θ_i − cos θ_j sin θ_i: two matrix products, no
        N × N matrix of differences per sample.
        """
        import torch
        if self._torch is None:
            self._torch = (torch.as_tensor(self.omega), torch.as_tensor(self.A))
        om, Am = self._torch
        return self._f(x, torch.sin, torch.cos, om.to(x), Am.to(x))

    def f_numpy(self, x: np.ndarray) -> np.ndarray:
        # np.einsum sums each row in one fixed order; the BLAS behind ``@`` may not (OpenBLAS on an AMD EPYC
        # gave rows that differed in the last bit with the batch size), and a record must be the same
        # whichever batch simulates it
        return self._f(x, np.sin, np.cos, self.omega, self.A, lambda a, b: np.einsum("...j,jk->...k", a, b))

    def _f(self, x, sin, cos, om, Am, mm=None):
        mm = mm or (lambda a, b: a @ b)
        s, c = sin(x), cos(x)
        if self.form == "authors":
            return om + (self.K / self.n_x) * (c * mm(s, Am) - s * mm(c, Am))
        return om + s * mm(c, Am.T) - c * mm(s, Am.T)


def kuramoto(form: str = "authors", n: int = 10, measured=None, seed: int = 0, K: float | None = None,
             box=(-2.0, 2.0)) -> Kuramoto:
    """Build a Kuramoto network.

    ``measured`` holds 1-based node numbers, as in the paper (default: the first half of the nodes,
    y = (θ1, …, θ5) for n = 10). ``form='random'`` draws ω ~ N(0, 1) and A ~ U(0, 1) from ``seed``
    and uses the authors' convention with K = 3 unless given.
    """
    if form not in KURAMOTO_FORMS:
        raise ValueError(f"form: unknown Kuramoto form {form!r}; choose one of {KURAMOTO_FORMS}")
    if form in ("authors", "printed"):
        p = authors_parameters()
        if n != p["N"]:
            raise ValueError(f"n: the {form!r} network has {p['N']} nodes, got n={n}")
        omega, A = p["omega"], p["A"]
        K = p["K"] if K is None else K
        dyn_form = form
    else:
        if int(n) < 2:
            raise ValueError(f"n: a random network needs at least 2 nodes, got {n}")
        rng = np.random.default_rng(seed)
        omega = rng.normal(0.0, 1.0, size=n)
        A = rng.uniform(0.0, 1.0, size=(n, n))
        K = 3.0 if K is None else K
        dyn_form = "authors"
    if measured is None:
        measured = list(range(1, n // 2 + 1))
    measured = [int(m) for m in measured]
    if any(m < 1 or m > n for m in measured):
        raise ValueError(f"measured: node numbers are 1-based and must lie in 1..{n}, got {measured}")
    cfg = {"system": "kuramoto", "form": form, "n": int(n), "measured": measured, "seed": int(seed),
           "K": float(K), "box": [float(box[0]), float(box[1])]}
    return Kuramoto(omega, A, K=K, form=dyn_form, measured=[m - 1 for m in measured], box=box,
                    config=cfg)


class Rossler(System):
    """The Rössler system (Rössler 1976), a chaotic non-oscillator-network example:

    ẋ₁ = −x₂ − x₃,  ẋ₂ = x₁ + a x₂,  ẋ₃ = b + x₃ (x₁ − c),  with (a, b, c) = (0.2, 0.2, 5.7) by default.
    """

    def __init__(self, a=0.2, b=0.2, c=5.7, measured=(0, 1), box=(-3.0, 3.0), config=None):
        super().__init__(name="rossler", n_x=3, measured=tuple(int(i) for i in measured), box=tuple(box),
                         phase_symmetric=False, config=config or {})
        self.a, self.b, self.c = float(a), float(b), float(c)

    def f_torch(self, x):
        import torch
        return self._f(x, torch.stack)

    def f_numpy(self, x):
        return self._f(x, np.stack)

    def _f(self, x, stack):
        x1, x2, x3 = x[..., 0], x[..., 1], x[..., 2]
        return stack([-x2 - x3, x1 + self.a * x2, self.b + x3 * (x1 - self.c)], -1)


def rossler(a: float = 0.2, b: float = 0.2, c: float = 5.7, measured=(1, 2), box=(-3.0, 3.0)) -> Rossler:
    """Build a Rössler system; ``measured`` holds 1-based state numbers (default y = (x₁, x₂)).

    The default box [−3, 3]³ keeps the initial conditions in the attractor's basin: from [−5, 5]³ a
    few trajectories escape to infinity (x₃ grows when x₁ > c).
    """
    measured = [int(m) for m in measured]
    if not measured or any(m < 1 or m > 3 for m in measured) or len(set(measured)) != len(measured):
        raise ValueError(f"measured: distinct state numbers in 1..3, got {measured}")
    if not float(box[1]) > float(box[0]):
        raise ValueError(f"box: upper bound must exceed lower bound, got {box}")
    cfg = {"system": "rossler", "a": float(a), "b": float(b), "c": float(c), "measured": measured,
           "box": [float(box[0]), float(box[1])]}
    return Rossler(a, b, c, measured=[m - 1 for m in measured], box=box, config=cfg)


# ------------------------------------------------------------------------------------- declared systems
#: The package's own systems, by name, as the references :func:`load_system` resolves: a system of the
#: package and a user's own are found the same way.
BUILTIN = {"kuramoto": "kkl_fdi.systems:kuramoto", "rossler": "kkl_fdi.systems:rossler"}
#: Points of the box at which a declared f is checked before it is used (seeded; the corners too).
CHECK_POINTS = 64


class SystemFileError(ValueError):
    """A system reference (``path/to/file.py:Name`` or ``module:Name``) that cannot be used: the message
    names the file or module and the problem, in one line."""


@dataclass
class Declaration:
    """A system declared outside the package (issue 27), the object a ``file.py:Name`` reference names.

    ``f``: the vector field of book eq-system, ẋ = f(x), on a batch (..., n_x); one function for numpy
    arrays and torch tensors (use operations both have, or take the array namespace as a second argument:
    ``f(x, xp)`` gets ``numpy`` or ``torch``). ``n_x``: the state dimension. ``measured``: the 1-based
    coordinates the sensors read, y = h(x) = x[measured]. ``box``: (lo, hi), the box [lo, hi]^n_x of
    initial conditions. ``periodic``: True when every coordinate is a 2π-periodic angle and f is invariant
    to a common shift of all of them (a phase network; the geometry-aware observer needs it), else False.
    ``name``: a label for pages and files."""

    f: object
    n_x: int
    measured: list
    box: tuple = (-2.0, 2.0)
    periodic: bool = False
    name: str = "declared"


class Declared(System):
    """A :class:`System` from a :class:`Declaration`."""

    def __init__(self, decl: Declaration, config: dict):
        super().__init__(name=str(decl.name), n_x=int(decl.n_x), measured=tuple(int(m) - 1 for m in decl.measured),
                         box=(float(decl.box[0]), float(decl.box[1])), phase_symmetric=bool(decl.periodic),
                         config=config)
        self._fn = decl.f
        import inspect
        try:
            self._xp = len(inspect.signature(decl.f).parameters) >= 2
        except (TypeError, ValueError):
            self._xp = False

    def f_torch(self, x):
        import torch
        return self._fn(x, torch) if self._xp else self._fn(x)

    def f_numpy(self, x):
        return self._fn(x, np) if self._xp else np.asarray(self._fn(x))


def _split_ref(ref: str) -> tuple[str, str]:
    ref = str(ref)
    where, sep, name = ref.rpartition(":")
    if not sep or not where or not name or not name.isidentifier():
        raise SystemFileError(f"system {ref!r}: expected path/to/file.py:Name or module:Name")
    return where, name


def _source(ref: str):
    """(the object ``ref`` names, the file it came from or None, the file's sha256 or None)."""
    import hashlib
    import importlib
    import importlib.util
    from pathlib import Path
    where, name = _split_ref(ref)
    if where.endswith(".py") or "/" in where or "\\" in where:
        path = Path(where).expanduser()
        if not path.is_file():
            raise SystemFileError(f"system file {where}: " + ("is a folder, not a Python file" if path.is_dir()
                                                               else "does not exist"))
        digest = hashlib.sha256(path.read_bytes()).hexdigest()
        spec = importlib.util.spec_from_file_location(f"kkl_fdi_declared_{digest[:12]}", path)
        mod = importlib.util.module_from_spec(spec)
        try:
            spec.loader.exec_module(mod)
        except Exception as e:          # the user's file: any error it raises is reported in one line
            raise SystemFileError(f"system file {where}: importing it failed: {type(e).__name__}: {e}") from None
        label, file = f"system file {where}", str(path.resolve())
    else:
        try:
            mod = importlib.import_module(where)
        except ImportError as e:
            raise SystemFileError(f"system module {where}: cannot be imported: {e}") from None
        label, file, digest = f"system module {where}", None, None
    if not hasattr(mod, name):
        have = sorted(k for k, v in vars(mod).items() if isinstance(v, (Declaration, System)) or
                      (callable(v) and not k.startswith("_") and getattr(v, "__module__", None) == mod.__name__))
        raise SystemFileError(f"{label}: has no {name!r}" + (f"; it has {', '.join(have)}" if have else ""))
    return getattr(mod, name), label, file, digest


def check_declaration(decl: Declaration, label: str) -> None:
    """Refuse, naming ``label`` and the problem, a declaration that cannot be used: bad sizes, measured
    coordinates out of range, an empty box, or an f that does not return finite float arrays of the state's
    shape on the box (checked at :data:`CHECK_POINTS` points and the corners, in numpy and in torch)."""
    try:
        n = int(decl.n_x)
    except (TypeError, ValueError):
        raise SystemFileError(f"{label}: n_x must be an integer, got {decl.n_x!r}") from None
    if n < 1:
        raise SystemFileError(f"{label}: n_x must be at least 1, got {n}")
    try:
        meas = [int(m) for m in decl.measured]
    except (TypeError, ValueError):
        raise SystemFileError(f"{label}: measured must list 1-based coordinates, got {decl.measured!r}") from None
    if not meas or any(m < 1 or m > n for m in meas) or len(set(meas)) != len(meas):
        raise SystemFileError(f"{label}: measured must list distinct coordinates in 1..{n}, got {meas}")
    try:
        lo, hi = (float(v) for v in decl.box)
    except (TypeError, ValueError):
        raise SystemFileError(f"{label}: box must be (lo, hi), got {decl.box!r}") from None
    if not (np.isfinite(lo) and np.isfinite(hi) and hi > lo):
        raise SystemFileError(f"{label}: the box [{lo}, {hi}] is empty")
    if not callable(decl.f):
        raise SystemFileError(f"{label}: f must be a function of the state, got {type(decl.f).__name__}")
    rng = np.random.default_rng(0)
    pts = np.concatenate([rng.uniform(lo, hi, (CHECK_POINTS, n)), np.full((1, n), lo), np.full((1, n), hi)])
    probe = Declared(decl, {})
    import torch
    for kind, call in (("numpy", lambda: probe.f_numpy(pts)),
                       ("torch", lambda: probe.f_torch(torch.as_tensor(pts)).detach().cpu().numpy())):
        try:
            with np.errstate(all="ignore"):   # a non-finite value is reported below, not warned about
                out = call()
        except Exception as e:            # the user's f: report what it raised, in one line
            raise SystemFileError(f"{label}: f fails on a {kind} batch of shape {pts.shape}: "
                                  f"{type(e).__name__}: {e}") from None
        out = np.asarray(out)
        if out.shape != pts.shape:
            raise SystemFileError(f"{label}: f returns shape {out.shape} on a {kind} batch of shape {pts.shape}; "
                                  f"it must return the state's shape")
        if not np.issubdtype(out.dtype, np.floating):
            raise SystemFileError(f"{label}: f returns {out.dtype} on a {kind} batch; it must return floats")
        if not np.isfinite(out).all():
            bad = pts[~np.isfinite(out).all(-1)][0]
            raise SystemFileError(f"{label}: f is not finite on the box, for example at "
                                  f"x = {np.round(bad, 4).tolist()}")


def load_system(ref: str, expect_sha256: str | None = None, **params) -> System:
    """The system a reference names: ``path/to/file.py:Name`` or ``module:Name``, where ``Name`` is a
    :class:`Declaration`, a :class:`System`, or a function that returns either (called with ``params``).
    The package's own systems are found the same way (:data:`BUILTIN`). The system's ``config`` records
    the reference, the parameters and, for a file, its sha256, so that :func:`make_system` rebuilds it
    and refuses a file that has changed since (``expect_sha256``). Every problem is a
    :class:`SystemFileError` naming the file and the problem, before any computation with the system."""
    obj, label, file, digest = _source(ref)
    if expect_sha256 and digest and digest != expect_sha256:
        raise SystemFileError(f"{label}: has changed since this system was recorded (sha256 {digest[:12]}…, "
                              f"recorded {expect_sha256[:12]}…); refit, or restore the file")
    if callable(obj) and not isinstance(obj, (Declaration, System)):
        try:
            obj = obj(**params)
        except (TypeError, ValueError) as e:
            raise SystemFileError(f"{label}: {ref.rpartition(':')[2]}({', '.join(params)}) failed: {e}") from None
    elif params:
        raise SystemFileError(f"{label}: {ref.rpartition(':')[2]} takes no parameters, got {sorted(params)}")
    if isinstance(obj, System):
        if file and not obj.config.get("system"):    # a user's System object: recorded by its reference
            obj.config = {"system": "declared", "ref": str(ref), "file": file, "sha256": digest}
        return obj
    if not isinstance(obj, Declaration):
        raise SystemFileError(f"{label}: {ref.rpartition(':')[2]} is a {type(obj).__name__}, not a "
                              "kkl_fdi.systems.Declaration, a System or a function that returns one")
    check_declaration(obj, label)
    cfg = {"system": "declared", "ref": str(ref), **({"params": params} if params else {})}
    if file:
        cfg.update(file=file, sha256=digest)
    return Declared(obj, cfg)


def make_system(config: dict) -> System:
    """Rebuild a system from its recorded configuration (``system.config``): a system of the package by
    name (:data:`BUILTIN`, through :func:`load_system`), or a declared one by its reference, refused when its
    file has changed since it was recorded."""
    cfg = dict(config)
    kind = cfg.pop("system", None)
    if kind in BUILTIN:
        return load_system(BUILTIN[kind], **cfg)
    if kind == "declared":
        ref = f"{cfg['file']}:{cfg['ref'].rpartition(':')[2]}" if cfg.get("file") else cfg["ref"]
        return load_system(ref, expect_sha256=cfg.get("sha256"), **cfg.get("params", {}))
    raise ValueError(f"system: unknown system {kind!r}; known: {sorted(BUILTIN)} or a declared one "
                     "(kkl_fdi.systems.load_system)")


def from_parameters(system_config=None, form: str = "authors", n_nodes: int = 10, measured=None,
                    random_seed: int = 0) -> System:
    """The system of notebook 01's parameters: ``system_config`` when given (any system), else a
    Kuramoto network of the given form, size, measured nodes (1-based) and network seed."""
    if system_config:
        return make_system(system_config)
    return kuramoto(form, n=n_nodes, measured=measured, seed=random_seed)
