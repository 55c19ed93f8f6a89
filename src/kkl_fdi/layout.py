"""Where each artefact lives: the one module that spells the paths under an artefact folder.

Layout under :func:`kkl_fdi.artifacts.artifacts_dir` (``root``)::

    setup.json                        system + observer design               (notebook 01)
    data/<name>.npz|.json             datasets (train, val, test, test_noisy) (notebook 02)
    data/generation.json              how long the data generation took
    observers/<variant>/              a saved observer: weights.pt, config.json, and beside them its
                                      thresholds (thresholds_<section>.json, :mod:`kkl_fdi.thresholds`)
    observers/default.json            which variant the later pages and ``kkl-fdi detect`` use (notebook 03)
    fdi/case_<c>.json                 a Fig. 2 case's results                 (notebook 06)
    benchmark/<label>.json, <label>/  a benchmark run                         (notebook 09)
    longrun/<part>.npz|.json          the long fault-free records (calib, eval) (notebook 10)
    longrun/summary.json, cost.csv.gz the long-run study's summary and its cost on benchmark records
    limit/                            the limit study                         (notebook 11)

A saved observer is a folder that the library reads on its own (``kkl-fdi detect --model DIR``): nothing
here depends on the book.
"""
from __future__ import annotations

import json
from pathlib import Path

from .artifacts import artifacts_dir, atomic_write_json, require

#: The file that marks a folder as a saved observer.
OBSERVER_CONFIG = "config.json"


def setup_path(root=None) -> Path:
    return artifacts_dir(root) / "setup.json"


def data_dir(root=None) -> Path:
    return artifacts_dir(root) / "data"


def observers_dir(root=None) -> Path:
    return artifacts_dir(root) / "observers"


def observer_dir(variant: str, root=None) -> Path:
    """The folder of the saved observer ``variant`` (weights, configuration, thresholds)."""
    return observers_dir(root) / variant


def is_observer_dir(d) -> bool:
    """True when ``d`` holds a saved observer (its ``config.json``)."""
    return (Path(d) / OBSERVER_CONFIG).exists()


def _default_file(root=None) -> Path:
    return observers_dir(root) / "default.json"


def set_default_variant(variant: str, reason: str, root=None) -> Path:
    """Record ``variant`` as the default observer (the later pages' and ``kkl-fdi detect``'s)."""
    p = _default_file(root)
    atomic_write_json(p, {"variant": variant, "reason": reason})
    return p


def default_variant(root=None) -> str:
    """The default observer's variant; :class:`kkl_fdi.artifacts.MissingArtifactError` when none is saved."""
    p = require(_default_file(root), "observer")
    return json.loads(p.read_text())["variant"]


def default_observer_dir(root=None) -> Path:
    """The folder of the default observer (:func:`default_variant`)."""
    return observer_dir(default_variant(root), root)


def case_path(case: str, root=None) -> Path:
    return artifacts_dir(root) / "fdi" / f"case_{case}.json"


def benchmark_dir(root=None) -> Path:
    return artifacts_dir(root) / "benchmark"


def longrun_dir(root=None) -> Path:
    return artifacts_dir(root) / "longrun"


def longrun_part_stem(part: str, root=None) -> Path:
    """``longrun/<part>`` (``.npz`` and ``.json`` beside each other) of the long-run study."""
    return longrun_dir(root) / part


def longrun_summary_path(root=None) -> Path:
    return longrun_dir(root) / "summary.json"


def longrun_cost_path(root=None) -> Path:
    return longrun_dir(root) / "cost.csv.gz"


def limit_dir(root=None) -> Path:
    return artifacts_dir(root) / "limit"
