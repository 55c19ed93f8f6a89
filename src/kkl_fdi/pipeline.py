"""Where the notebooks' artefacts live and how later notebooks load them.

Layout under :func:`kkl_fdi.artifacts.artifacts_dir`::

    setup.json                  system + observer design   (notebook 01)
    data/{train,val,test,test_noisy}.npz/.json   datasets  (notebook 02)
    observers/{paper,geometry}/ weights + config           (notebook 03)
    observers/default.json      which variant the later notebooks use (notebook 03)
"""
from __future__ import annotations

import json
from pathlib import Path

from .artifacts import artifacts_dir, atomic_write_json, config_hash, require
from .data import Dataset, system_and_design
from .design import ObserverDesign
from .observer import KKLObserver

DATASETS = ("train", "val", "test", "test_noisy")


def save_setup(system, design: ObserverDesign, root=None) -> Path:
    cfg = {"system": system.config, "design": design.config()}
    p = artifacts_dir(root) / "setup.json"
    atomic_write_json(p, dict(cfg, hash=config_hash(cfg)))
    return p


def load_setup(root=None):
    """(system, design, config) saved by notebook 01."""
    p = require(artifacts_dir(root) / "setup.json", "setup")
    cfg = json.loads(p.read_text())
    cfg.pop("hash", None)
    system, design = system_and_design(cfg)
    return system, design, cfg


def dataset_path(name: str, root=None) -> Path:
    if name not in DATASETS:
        raise ValueError(f"name: unknown dataset {name!r}; choose one of {DATASETS}")
    return artifacts_dir(root) / "data" / f"{name}.npz"


def load_dataset(name: str, root=None, expect: dict | None = None) -> Dataset:
    return Dataset.load(dataset_path(name, root), expect=expect)


def observer_dir(variant: str, root=None) -> Path:
    return artifacts_dir(root) / "observers" / variant


def set_default_variant(variant: str, reason: str, root=None) -> Path:
    p = artifacts_dir(root) / "observers" / "default.json"
    atomic_write_json(p, {"variant": variant, "reason": reason})
    return p


def default_variant(root=None) -> str:
    p = require(artifacts_dir(root) / "observers" / "default.json", "observer")
    return json.loads(p.read_text())["variant"]


def variants_for(system) -> list:
    """The observer variants that apply to ``system``: both for a phase network, only ``paper``
    otherwise (the geometry-aware maps need the shift symmetry of a phase network)."""
    from .models import VARIANTS
    return [v for v in VARIANTS if v != "geometry" or system.phase_symmetric]


def trained_variants(root=None, default_first: bool = True) -> list:
    """The variants whose observer notebook 03 has saved under ``root``: the default first, or in the
    order of :data:`kkl_fdi.models.VARIANTS` with ``default_first=False``."""
    from .models import VARIANTS
    have = [v for v in VARIANTS if (observer_dir(v, root) / "weights.pt").exists()]
    if not have:
        raise FileNotFoundError(f"no trained observer under {artifacts_dir(root) / 'observers'}; run notebook 03")
    if not default_first:
        return have
    default = default_variant(root)
    return [default] + [v for v in have if v != default]


def load_observer(variant: str | None = None, root=None, expect: dict | None = None) -> KKLObserver:
    """The observer of ``variant`` (default: the one notebook 03 chose), checked against ``expect``."""
    variant = variant or default_variant(root)
    return KKLObserver.load(observer_dir(variant, root), expect=expect)

