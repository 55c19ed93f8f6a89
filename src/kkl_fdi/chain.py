"""The recipes of the chain that makes an observer: the setup (system and design), the four datasets and
the trained observers, each saved under an artefact folder (:mod:`kkl_fdi.layout`) and loaded again when it
was saved with the same settings (:func:`kkl_fdi.artifacts.obtain`), else made now.

The book's notebooks 01–03 and their jobs (through :mod:`kkl_fdi.book.pipeline`, which re-exports these
names) and ``kkl-fdi fit`` (:mod:`kkl_fdi.fit`) run the same functions with the same parameter names
(:data:`SETUP_KEYS`, :data:`DATA_KEYS`, :data:`OBSERVER_PARAMETERS`). Importing this module is light (no
torch): the workflow reads these names when it plans the build.
"""
from __future__ import annotations

import json
from pathlib import Path
from typing import TYPE_CHECKING

from .artifacts import atomic_write_json, config_hash, obtain, require
from .layout import data_dir, dataset_files, generation_path, is_observer_dir, observer_dir, setup_path

if TYPE_CHECKING:
    from .data import Dataset
    from .design import ObserverDesign
    from .observer import KKLObserver


#: The datasets of notebook 2 (:func:`dataset_recipes`).
DATASETS = ("train", "val", "test", "test_noisy")


def save_setup(system, design: ObserverDesign, root=None) -> Path:
    cfg = {"system": system.config, "design": design.config()}
    p = setup_path(root)
    atomic_write_json(p, dict(cfg, hash=config_hash(cfg)))
    return p


def load_setup(root=None):
    """(system, design, config) saved by notebook 01."""
    from .data import system_and_design
    p = require(setup_path(root), "setup")
    cfg = json.loads(p.read_text())
    cfg.pop("hash", None)
    system, design = system_and_design(cfg)
    return system, design, cfg


def dataset_path(name: str, root=None) -> Path:
    if name not in DATASETS:
        raise ValueError(f"name: unknown dataset {name!r}; choose one of {DATASETS}")
    return dataset_files(name, root)[0]


def load_dataset(name: str, root=None, expect: dict | None = None) -> Dataset:
    from .data import Dataset
    return Dataset.load(dataset_path(name, root), expect=expect)


#: The settings that decide a trained observer, besides its variant and its training data.
TRAINING_KEYS = ("epochs", "batch_size", "lr", "lambda_pde", "pde_batch", "noise_v", "hidden", "layers", "seed",
                 "precision")


#: The parameters of notebook 3 that decide a trained observer (:func:`observer_settings`): the training
#: settings, with ``noise_v_geometry`` in place of ``noise_v`` (the augmentation applies to the geometry-aware
#: observer only).
OBSERVER_PARAMETERS = tuple("noise_v_geometry" if k == "noise_v" else k for k in TRAINING_KEYS)


def observer_settings(variant: str, params: dict) -> dict:
    """Training settings of ``variant`` from notebook 3's parameters (:data:`OBSERVER_PARAMETERS`)."""
    out = {k: params[k] for k in TRAINING_KEYS if k != "noise_v"}
    out["noise_v"] = float(params["noise_v_geometry"]) if variant == "geometry" else 0.0
    return out


def _saved_observer(d):
    """The observer saved in ``d``, or None when there is none or it does not load."""
    from .observer import KKLObserver
    if not is_observer_dir(d):
        return None
    try:
        return KKLObserver.load(d)
    except ValueError:
        return None


def _training_of(obs, network: bool = False) -> dict | None:
    """What a saved observer was trained with (its training settings and data), compared by
    :func:`kkl_fdi.artifacts.obtain`; with ``network``, its networks' width as built (``hidden``)."""
    if obs is None:
        return None
    return {**obs.meta.get("training", {}), **({"hidden": obs.Tstar.hidden} if network else {})}


def obtain_observer(variant: str, root=None, progress: bool = False, **settings):
    """The observer of ``variant`` trained with ``settings`` (see :data:`TRAINING_KEYS`) on the saved
    training set, and whether it was ``"loaded"`` or ``"trained"``.

    A saved observer is reused only when it was trained with exactly these settings on exactly this
    training set; otherwise it is trained now (notebook 3's recipe, :func:`kkl_fdi.training.train`)
    and saved (:func:`kkl_fdi.artifacts.obtain`). Inside the book's workflow the training job has already
    made it, and a mismatch raises instead of training inside a notebook."""
    missing = [k for k in TRAINING_KEYS if k not in settings]
    if missing:
        raise ValueError(f"settings: missing training setting(s) {missing}")
    load_setup(root)            # a missing setup names notebook 01 first
    train_ds = load_dataset("train", root)
    want = {**{k: settings[k] for k in TRAINING_KEYS}, "train_data": train_ds.config}
    d = observer_dir(variant, root)
    saved = _saved_observer(d)
    return obtain(f"observer {variant!r} under {d}", want, _training_of(saved, network=True),
                  lambda: (saved, "loaded"),
                  lambda: (train_observer(variant, root, progress=progress, **settings), "trained"),
                  maker="the training job")


def train_observer(variant: str, root=None, progress: bool = False, name: str | None = None,
                   lambda_range=None, **settings) -> KKLObserver:
    """Train the observer of ``variant`` on the saved training set (validation set for the loss
    curve) and save it with its training settings, data configuration and loss history, under
    ``observers/<name>`` (default: the variant).

    ``lambda_range``: train it for another z-filter (Λ's entries spread over this range, n_z kept), on the
    same trajectories filtered through it (:func:`kkl_fdi.data.refiltered`): the slower filter of the
    limit page (notebook 11, :func:`obtain_slow`)."""
    from .observer import KKLObserver
    from .training import train
    system, design, _ = load_setup(root)
    train_ds, val_ds = load_dataset("train", root), load_dataset("val", root)
    if lambda_range is not None:
        from .data import refiltered
        from .design import slow_design
        design = slow_design(system.n_x, system.n_y, design.n_z, lambda_range, settings["epochs"])
        train_ds, val_ds = refiltered(train_ds, design), refiltered(val_ds, design)
    kw = {k: settings[k] for k in TRAINING_KEYS}
    T, Ts, hist, info = train(system, design, train_ds, variant, val_dataset=val_ds, progress=progress,
                              epochs=kw["epochs"], batch_size=kw["batch_size"], lr=kw["lr"],
                              lambda_pde=kw["lambda_pde"], pde_batch=kw["pde_batch"], noise_v=kw["noise_v"],
                              hidden=kw["hidden"], layers=kw["layers"], seed=kw["seed"], precision=kw["precision"])
    meta = {"dt": train_ds.dt, "training": {**kw, "train_data": train_ds.config, "seconds": info["train_seconds"],
                                            "threads": info.get("threads"), "precision_used": info["precision"]},
            "history": hist}
    obs = KKLObserver(system, design, variant, T, Ts, meta)
    obs.save(observer_dir(name or variant, root))
    return obs


#: Parameters of notebook 1 that decide the system and the observer design (setup.json).
SETUP_KEYS = ("system_config", "form", "n_nodes", "measured", "random_seed", "lambda_range")


#: Parameters of notebook 2 that decide the datasets.
DATA_KEYS = ("n_train", "n_val", "n_test", "seed_train", "seed_val", "seed_test", "t_end", "n_samples", "burn_in",
             "sigma", "noise_seed")


def setup_from_parameters(params: dict):
    """(system, design) of notebook 1's parameters (see :data:`SETUP_KEYS`)."""
    from .design import ObserverDesign
    from .systems import from_parameters
    system = from_parameters(params["system_config"], params["form"], params["n_nodes"], params["measured"],
                             params["random_seed"])
    return system, ObserverDesign(system.n_x, system.n_y, tuple(params["lambda_range"]))


def obtain_setup(system, design, root=None):
    """(path, how): ``setup.json`` for this system and design: kept when it already holds exactly them
    (``"kept"``), else written (``"saved"``; inside the book's workflow the setup job writes it, and a
    mismatch raises instead)."""
    p = setup_path(root)
    want = {"system": system.config, "design": design.config()}
    have = json.loads(p.read_text()) if p.exists() else None
    return obtain(f"setup {p}", want, have, lambda: (p, "kept"), lambda: (save_setup(system, design, root), "saved"),
                  maker="the setup job")


def dataset_recipes(params: dict) -> dict:
    """{name: keyword arguments of :func:`kkl_fdi.data.generate`} of notebook 2's parameters: the
    training, validation and test sets, and the test set again with process and measurement noise."""
    common = dict(t_end=params["t_end"], n_samples=params["n_samples"], burn_in=params["burn_in"])
    return {"train": dict(n_traj=params["n_train"], seed=params["seed_train"], **common),
            "val": dict(n_traj=params["n_val"], seed=params["seed_val"], **common),
            "test": dict(n_traj=params["n_test"], seed=params["seed_test"], **common),
            "test_noisy": dict(n_traj=params["n_test"], seed=params["seed_test"], sigma_w=params["sigma"],
                               sigma_v=params["sigma"], noise_seed=params["noise_seed"], **common)}


def _recipe_config(system, design, kw: dict) -> dict:
    """The part of a dataset's saved configuration that its recipe decides."""
    seed = int(kw["seed"])
    return {"system": system.config, "design": design.config(), "n_traj": int(kw["n_traj"]), "seed": seed,
            "t_end": float(kw["t_end"]), "n_samples": int(kw["n_samples"]), "burn_in": float(kw["burn_in"]),
            "sigma_w": float(kw.get("sigma_w", 0.0)), "sigma_v": float(kw.get("sigma_v", 0.0)),
            "noise_seed": int(kw.get("noise_seed", seed + 1)), "ic": "lhs"}


def make_datasets(root=None, **params) -> float:
    """Simulate and save the four datasets of notebook 2's parameters; returns the seconds it took (also
    saved, as ``data/generation.json``)."""
    import time

    from .data import generate
    system, design, _ = load_setup(root)
    t0 = time.perf_counter()
    sets = {name: generate(system, design, **kw) for name, kw in dataset_recipes(params).items()}
    seconds = time.perf_counter() - t0
    for name, ds in sets.items():
        ds.save(dataset_path(name, root))
    atomic_write_json(generation_path(root), {"seconds": seconds})
    return seconds


def obtain_datasets(root=None, **params):
    """(datasets, seconds, how): the four datasets of notebook 2's parameters, loaded when the saved ones
    were made by exactly these recipes (``"loaded"``), else simulated now and saved (``"made"``; inside
    the book's workflow the data job makes them, and a mismatch raises instead). ``seconds`` is the time
    their simulation took."""
    system, design, _ = load_setup(root)
    recipes = dataset_recipes(params)
    # each dataset's recipe against what its saved file records, as keys "<name>.<key>"
    want = {f"{name}.{k}": v for name, kw in recipes.items() for k, v in _recipe_config(system, design, kw).items()}
    saved = {name: dataset_files(name, root)[1] for name in recipes}
    have = ({f"{name}.{k}": v for name, p in saved.items() for k, v in json.loads(p.read_text()).items()}
            if all(p.exists() for p in saved.values()) else None)

    def make():
        make_datasets(root, **params)
        return "made"
    how = obtain(f"datasets under {data_dir(root)}", want, have, lambda: "loaded", make, maker="the data job")
    gen = generation_path(root)
    seconds = json.loads(gen.read_text())["seconds"] if gen.exists() else float("nan")
    return {name: load_dataset(name, root) for name in recipes}, seconds, how
