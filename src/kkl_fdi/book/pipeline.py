"""How the notebooks' artefacts are made and how later notebooks load them: the recipes of a chain of
notebooks (setup, datasets, observers, the bank), shared by the notebooks and the build's jobs.

The setup, the datasets and the observers' training are the library's (:mod:`kkl_fdi.chain`, which
``kkl-fdi fit`` runs too), re-exported here under the names the notebooks and the jobs use. Where each
artefact lives is :mod:`kkl_fdi.layout`'s business. The recipes' parameters are named once
(:data:`SETUP_KEYS`, :data:`DATA_KEYS`, :data:`OBSERVER_PARAMETERS` in :mod:`kkl_fdi.chain`,
:data:`BANK_KEYS` here); the workflow (``workflow/jobs.py``) takes its jobs' parameters from them.
Importing this module is light (no torch): the workflow reads these names when it plans the build.
"""
from __future__ import annotations

import json
from pathlib import Path
from typing import TYPE_CHECKING

from ..artifacts import artifacts_dir, obtain, require
from ..chain import (  # noqa: F401  (re-exported: the notebooks and the jobs call them here)
    DATA_KEYS,
    DATASETS,
    OBSERVER_PARAMETERS,
    SETUP_KEYS,
    TRAINING_KEYS,
    _saved_observer,
    _training_of,
    dataset_path,
    dataset_recipes,
    load_dataset,
    load_setup,
    make_datasets,
    observer_settings,
    obtain_datasets,
    obtain_observer,
    obtain_setup,
    save_setup,
    setup_from_parameters,
    train_observer,
)
from ..layout import (  # noqa: F401  (the notebooks call default_variant, observer_dir, set_default_variant here)
    bank_dir,
    bank_observer_dir,
    case_path,
    data_dir,
    dataset_files,
    default_variant,
    generation_path,
    is_observer_dir,
    observer_dir,
    observers_dir,
    set_default_variant,
    setup_path,
)

if TYPE_CHECKING:
    from ..observer import KKLObserver


def variants_for(system) -> list:
    """The observer variants that apply to ``system`` (:func:`kkl_fdi.design.variants_for`)."""
    from ..design import variants_for as _variants_for
    return _variants_for(system)


def trained_variants(root=None, default_first: bool = True) -> list:
    """The variants whose observer notebook 03 has saved under ``root``: the default first, or in the
    order of :data:`kkl_fdi.models.VARIANTS` with ``default_first=False``."""
    from ..models import VARIANTS
    have = [v for v in VARIANTS if (observer_dir(v, root) / "weights.pt").exists()]
    if not have:
        raise FileNotFoundError(f"no trained observer under {observers_dir(root)}; run notebook 03")
    if not default_first:
        return have
    default = default_variant(root)
    return [default] + [v for v in have if v != default]


def load_observer(variant: str | None = None, root=None, expect: dict | None = None) -> KKLObserver:
    """The observer of ``variant`` (default: the one notebook 03 chose), checked against ``expect``."""
    from ..observer import KKLObserver
    variant = variant or default_variant(root)
    return KKLObserver.load(observer_dir(variant, root), expect=expect)


def estimation_inputs(root=None) -> dict:
    """What the estimation study (notebook 12, :func:`kkl_fdi.estimation.study`) runs on: the noisy test
    records and their noise levels, the paper and geometry observers notebook 03 trained (and the one with a
    slower z-filter, when notebook 11's job trained it), and the hybrid's
    calibration beside the geometry observer (``thresholds_hybrid.json``, made by the benchmark run that has
    ``hybrid-glr``), with the hashes that decide the study (:func:`kkl_fdi.estimation.inputs_of`)."""
    from ..artifacts import config_hash, sha256_file
    from ..estimation import inputs_of
    from ..thresholds import read_thresholds, thresholds_path
    ds = load_dataset("test_noisy", root)
    have = trained_variants(root, default_first=False)
    observers = trained_observers(root, [v for v in ("paper", "geometry") if v in have])
    if "geometry" not in observers:
        raise ValueError("estimation study: needs the geometry observer (the hybrid is anchored on it)")
    slow = slow_observer(root)
    if slow is not None:
        from ..benchmark import SLOW
        observers[SLOW] = slow
    d = observer_dir("geometry", root)
    hybrid = read_thresholds(d, "hybrid")["values"]
    cfg = ds.config
    return {"system": observers["geometry"].system, "t": ds.t, "x": ds.x, "y": ds.y, "observers": observers,
            "hybrid": hybrid, "sigma_w": float(cfg["sigma_w"]), "sigma_v": float(cfg["sigma_v"]),
            "inputs": inputs_of(observers, sha256_file(thresholds_path(d, "hybrid")), config_hash(cfg))}


def trained_observers(root=None, variants=None) -> dict:
    """{variant: observer} for ``variants`` (None: every one notebook 03 trained, in the order of
    :data:`kkl_fdi.models.VARIANTS`)."""
    variants = list(variants) if variants else trained_variants(root, default_first=False)
    return {v: load_observer(v, root) for v in variants}


# ------------------------------------------------------------------------------- trained observers


def bank_settings(variant: str, params: dict) -> dict:
    """Settings of the bank's observers from notebook 8's parameters (noise augmentation for the
    geometry-aware variant only)."""
    out = {k: params[k] for k in BANK_KEYS}
    out["noise_v"] = float(params["noise_v"]) if variant == "geometry" else 0.0
    return out


def slow_observer(root=None) -> KKLObserver | None:
    """The observer with a slower z-filter (``observers/geometry-slow``, :data:`kkl_fdi.benchmark.SLOW`) when
    one was trained, else None."""
    from ..benchmark import SLOW
    from ..observer import KKLObserver
    d = observer_dir(SLOW, root)
    return KKLObserver.load(d) if is_observer_dir(d) else None


def obtain_slow(root, lambda_range, epochs: int) -> KKLObserver:
    """The geometry-aware observer with a slower z-filter (Λ over ``lambda_range``) that notebook 11 sets
    beside the fast one: trained like the fast geometry observer (its saved settings) but for ``epochs``
    epochs, on the training set filtered through the slower filter. Loaded when saved so, else trained now
    and saved, outside the workflow; inside it the training job ``train_main_geometry_slow`` makes it."""
    from ..benchmark import SLOW
    from ..design import slow_design
    system, design, _ = load_setup(root)
    lam = slow_design(system.n_x, system.n_y, design.n_z, lambda_range, epochs).lambda_range
    base = {k: v for k, v in load_observer("geometry", root).meta["training"].items() if k in TRAINING_KEYS}
    want = {**base, "epochs": int(epochs)}
    saved = slow_observer(root)
    found = None if saved is None else {**saved.meta["training"], "lambda_range": saved.design.lambda_range}
    return obtain(f"slow observer under {observer_dir(SLOW, root)}", {**want, "lambda_range": lam}, found,
                  lambda: saved, lambda: train_observer("geometry", root, name=SLOW, lambda_range=lam, **want),
                  maker="its training job train_main_geometry_slow")


def benchmark_models(root=None) -> dict:
    """The models a benchmark run can use: every observer notebook 03 trained, the slower-filter one and
    the bank where they were trained (:func:`kkl_fdi.benchmark.available_methods` picks the methods)."""
    from ..bank import load_bank
    from ..benchmark import SLOW
    models = trained_observers(root)
    slow = slow_observer(root)
    if slow is not None:
        models[SLOW] = slow
    n_y = next(iter(models.values())).system.n_y
    # the bank only when every member is saved: a run that uses none of its methods (the ceiling's) does not
    # wait for the bank's training jobs, and must not read a bank that is still being trained beside it
    if all(is_observer_dir(bank_observer_dir(s, root)) for s in range(1, n_y + 1)):
        models["bank"] = load_bank(bank_dir(root), n_y)
    return models


#: The parameters of notebook 11 that decide the slower filter's observer (:func:`limit_models`, :func:`obtain_slow`).
SLOW_KEYS = ("slow_lambda_range", "slow_epochs")


def limit_models(root=None, slow_lambda_range=None, slow_epochs: int | None = None) -> dict:
    """The residual generators of the limit study (notebook 11): the observers notebook 03 trained and,
    with ``slow_lambda_range``, the slower-filter one (:func:`obtain_slow`)."""
    from ..benchmark import SLOW
    models = trained_observers(root)
    if slow_lambda_range:
        models[SLOW] = obtain_slow(root, slow_lambda_range, slow_epochs)
    return models


def bank_variant(system, variant: str | None = None) -> str:
    """The variant of the bank's observers: ``variant`` if given (``geometry`` falls back to ``paper`` on
    a system that is not a phase network), else the last of :func:`variants_for` (the geometry-aware one
    for a phase network, the paper's otherwise)."""
    if variant == "geometry" and not system.phase_symmetric:
        return "paper"
    return variant or variants_for(system)[-1]


#: The settings that decide one observer of the bank.
BANK_KEYS = ("epochs", "max_samples", "batch_size", "lr", "lambda_pde", "pde_batch", "noise_v", "hidden", "layers",
             "seed", "precision")


def obtain_bank(variant: str, sensors=None, root=None, **settings) -> dict:
    """{i: (KKLObserver, how)} for the bank's observers without sensor i: loaded when saved with exactly
    these settings and training set, else trained now (outside the workflow) and saved."""
    system, design, _ = load_setup(root)
    sensors = list(range(1, system.n_y + 1)) if sensors is None else [int(s) for s in sensors]
    train_ds = load_dataset("train", root)
    want = {**{k: settings[k] for k in BANK_KEYS}, "variant": variant, "train_data": train_ds.config}
    out = {}
    for s in sensors:
        d = bank_observer_dir(s, root)
        saved = _saved_observer(d)
        out[s] = obtain(f"bank observer without sensor {s} under {d}", want, _training_of(saved),
                        lambda saved=saved: (saved, "loaded"),
                        lambda s=s: (train_bank_observer(variant, s, root, **settings), "trained"),
                        maker="its training job")
    return out


def train_bank_observer(variant: str, sensor: int, root=None, **settings) -> KKLObserver:
    """Train and save the bank's observer without ``sensor`` (1-based), see :mod:`kkl_fdi.bank`."""
    from ..bank import train_bank
    system, design, _ = load_setup(root)
    train_ds, val_ds = load_dataset("train", root), load_dataset("val", root)
    kw = {k: settings[k] for k in BANK_KEYS}
    obs, _info = train_bank(system, design, train_ds, val_ds, variant=variant, sensors=[sensor], **kw)[sensor]
    obs.meta["training"]["train_data"] = train_ds.config
    obs.save(bank_observer_dir(sensor, root))
    return obs


# ------------------------------------------------------------------------------- runs by hand
def workspace(artifacts=None, run: str = "run", quiet: bool = False) -> Path:
    """The folder a notebook reads and writes its artefacts in, printed when it is not the build's.

    * Inside the book's workflow: the chain's folder (the book's own, ``artifacts_dir(artifacts)``).
    * Run any other way (papermill by hand, JupyterLab, nbconvert) with ``artifacts`` unset: a new folder
      ``<repo>/_build/runs/<run>-<date>T<time>``, named after the run. It starts as a view of the book's
      artefacts (hard links, no copies), so the run reads the book's upstream results as usual; every
      write replaces a file of its own folder (all writes are atomic renames), never the book's.
    * With ``artifacts`` (or $KKL_FDI_ARTIFACTS) naming a folder: that folder, filled in the same way with
      the book's artefacts it lacks. Give the same folder to a chain of reruns (03, then 04–07) to get a
      consistent set.

    The book's own folder is refused outside the build (:class:`kkl_fdi.artifacts.BookArtifactError`).
    """
    import datetime
    import os

    from ..artifacts import BookArtifactError, book_dir, build_mode
    if build_mode():
        return artifacts_dir(artifacts)
    book = book_dir()
    explicit = artifacts is not None or bool(os.environ.get("KKL_FDI_ARTIFACTS"))
    if explicit:
        target = artifacts_dir(artifacts)
        if book is not None and target == book:
            raise BookArtifactError(f"artifacts: {target} is the book's artefact folder, which only its build "
                                    "writes; name another folder, or leave `artifacts` unset for a new one")
    elif book is None:
        target = artifacts_dir()
    else:
        stamp = datetime.datetime.now().strftime("%Y%m%dT%H%M%S")
        target = book.parent / "runs" / f"{run}-{stamp}"
        k = 1
        while target.exists():
            k += 1
            target = book.parent / "runs" / f"{run}-{stamp}-{k}"
    n = _seed(target, book) if book is not None and book.is_dir() and target != book else 0
    if not quiet:
        print(f"This run writes its artefacts to {target}" + (f" (it reads the book's {n} artefact file(s) "
              f"from {book} through links, and never writes there)" if n else ""))
    return target


def open_chain(artifacts=None, run: str = "run", variants=None):
    """What a page of the chain opens first: its folder (:func:`workspace`), the system, the design and the
    setup (:func:`load_setup`), and the observers of ``variants`` (None: every one notebook 03 trained, in
    the order of :data:`kkl_fdi.models.VARIANTS`). Returns (folder, system, design, setup, {variant:
    observer})."""
    root = workspace(artifacts, run)
    system, design, setup = load_setup(root)
    return root, system, design, setup, trained_observers(root, variants)


def _seed(target: Path, book: Path) -> int:
    """Hard-link (else copy) into ``target`` every file of ``book`` that ``target`` lacks; returns the count."""
    import os
    import shutil
    n = 0
    for src in book.rglob("*"):
        if not src.is_file() or src.name.startswith("."):
            continue
        dst = target / src.relative_to(book)
        if dst.exists():
            continue
        dst.parent.mkdir(parents=True, exist_ok=True)
        try:
            os.link(src, dst)
        except OSError:
            shutil.copy2(src, dst)
        n += 1
    return n


def load_cases(cases, root=None) -> dict:
    """{case: the saved result of notebook 6} for the given cases, each checked against the observers
    now under ``root``: a case computed with other weights (an older observer, or a case left over in a
    rerun's folder) raises ``ValueError`` naming its file, so a page never mixes results of two runs."""
    out = {}
    for c in cases:
        p = require(case_path(c, root), "fault case")
        meta = json.loads(p.read_text())
        for v, digest in (meta.get("observers") or {}).items():
            now = load_observer(v, root).weights_sha256
            if digest != now:
                raise ValueError(f"{p}: computed with other {v!r} observer weights than the ones in "
                                 f"{observer_dir(v, root)}; rerun notebooks/06_fault_case.ipynb for case {c}")
        out[c] = meta
    return out
