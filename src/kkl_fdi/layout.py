"""Where each artefact lives: the one module that spells the paths under an artefact folder.

Layout under :func:`kkl_fdi.artifacts.artifacts_dir` (``root``)::

    setup.json                        system + observer design               (notebook 01)
    data/<name>.npz|.json             datasets (train, val, test, test_noisy) (notebook 02)
    data/generation.json              how long the data generation took
    observers/<variant>/              a saved observer: weights.pt, config.json, meta.json, and beside them
                                      its thresholds (thresholds_<section>.json, :mod:`kkl_fdi.thresholds`)
    observers/default.json            which variant the later pages and ``kkl-fdi detect`` use (notebook 03)
    observers/bank/without_<i>/       the bank's observer trained without sensor i (notebook 08)
    fdi/case_<c>.json, _<variant>.npz a Fig. 2 case's results and its records (notebook 06)
    benchmark/<label>.json            a benchmark run: its summary, beside <label>_decisions.csv.gz (notebook 09)
    benchmark/<label>/                its calibration.json and its chunks chunk_<k>_of_<n>.csv.gz|.json
    longrun/<part>.npz|.json          the long fault-free records (calib, eval) (notebook 10)
    longrun/summary.json, cost.csv.gz the long-run study's summary and its cost on benchmark records
    limit/limit.npz|.json             the limit study                         (notebook 11)
    estimation/estimation.npz|.json   the estimation study                    (notebook 12)
    own/<name>/                       an observer folder made by ``kkl-fdi fit`` (fit.json beside its
                                      thresholds), the page "Your own system"  (notebook 13)

A saved observer is a folder that the library reads on its own (``kkl-fdi detect --model DIR``): nothing
here depends on the book.

Every function takes the artefact folder ``root`` last. An absolute ``root`` (or None: the default folder) goes
through :func:`kkl_fdi.artifacts.artifacts_dir`; a relative one stays relative, so the book's workflow names its
jobs' inputs and outputs relative to the repository with the same functions (``layout.setup_path(Path(
"_build/artifacts"))``).
"""
from __future__ import annotations

import json
from pathlib import Path

from .artifacts import artifacts_dir, atomic_write_json, require

#: The file that marks a folder as a saved observer.
OBSERVER_CONFIG = "config.json"
#: The files of a saved observer (:meth:`kkl_fdi.observer.KKLObserver.save`).
OBSERVER_FILES = ("weights.pt", OBSERVER_CONFIG, "meta.json")


def _base(root) -> Path:
    """The artefact folder ``root`` names: a relative path as given, else :func:`artifacts_dir` (root)."""
    if root is not None and not Path(root).expanduser().is_absolute():
        return Path(root)
    return artifacts_dir(root)


def setup_path(root=None) -> Path:
    return _base(root) / "setup.json"


def data_dir(root=None) -> Path:
    return _base(root) / "data"


def dataset_files(name: str, root=None) -> tuple[Path, Path]:
    """``data/<name>.npz`` and the ``.json`` beside it (:meth:`kkl_fdi.data.Dataset.save`)."""
    p = data_dir(root) / f"{name}.npz"
    return p, p.with_suffix(".json")


def generation_path(root=None) -> Path:
    """``data/generation.json``: how long the datasets' simulation took."""
    return data_dir(root) / "generation.json"


def observers_dir(root=None) -> Path:
    return _base(root) / "observers"


def observer_dir(variant: str, root=None) -> Path:
    """The folder of the saved observer ``variant`` (weights, configuration, thresholds)."""
    return observers_dir(root) / variant


def observer_files(directory) -> list[Path]:
    """The files of the saved observer in ``directory`` (:data:`OBSERVER_FILES`)."""
    return [Path(directory) / f for f in OBSERVER_FILES]


def is_observer_dir(d) -> bool:
    """True when ``d`` holds a saved observer (its ``config.json``)."""
    return (Path(d) / OBSERVER_CONFIG).exists()


def bank_member(sensor: int) -> str:
    """The folder name, inside a bank's folder, of its observer trained without ``sensor`` (1-based)."""
    return f"without_{int(sensor)}"


def bank_dir(root=None) -> Path:
    """``observers/bank``: the bank of observers, one per left-out sensor (:mod:`kkl_fdi.bank`)."""
    return observer_dir("bank", root)


def bank_observer_dir(sensor: int, root=None) -> Path:
    return bank_dir(root) / bank_member(sensor)


def default_path(root=None) -> Path:
    """``observers/default.json``: which variant is the default observer."""
    return observers_dir(root) / "default.json"


def set_default_variant(variant: str, reason: str, root=None) -> Path:
    """Record ``variant`` as the default observer (the later pages' and ``kkl-fdi detect``'s)."""
    p = default_path(root)
    atomic_write_json(p, {"variant": variant, "reason": reason})
    return p


def default_variant(root=None) -> str:
    """The default observer's variant; :class:`kkl_fdi.artifacts.MissingArtifactError` when none is saved."""
    p = require(default_path(root), "observer")
    return json.loads(p.read_text())["variant"]


def default_observer_dir(root=None) -> Path:
    """The folder of the default observer (:func:`default_variant`)."""
    return observer_dir(default_variant(root), root)


def cases_dir(root=None) -> Path:
    return _base(root) / "fdi"


def case_path(case: str, root=None) -> Path:
    return cases_dir(root) / f"case_{case}.json"


def case_record_path(case: str, variant: str, root=None) -> Path:
    """``fdi/case_<case>_<variant>.npz``: the records of a Fig. 2 case with the observer ``variant``."""
    return cases_dir(root) / f"case_{case}_{variant}.npz"


def benchmark_dir(root=None) -> Path:
    return _base(root) / "benchmark"


def benchmark_results(label: str, root=None, *, folder=None) -> tuple[Path, Path]:
    """(``benchmark/<label>.json``, ``benchmark/<label>_decisions.csv.gz``): a gathered run's summary and its
    decisions. ``folder``: the benchmark folder itself, in place of ``root``'s (the library's benchmark
    functions take one)."""
    b = Path(folder) if folder is not None else benchmark_dir(root)
    return b / f"{label}.json", b / f"{label}_decisions.csv.gz"


def benchmark_run_dir(label: str, root=None) -> Path:
    """``benchmark/<label>/``: the run's calibration and its chunks, before they are gathered."""
    return benchmark_dir(root) / label


def benchmark_calibration_path(label: str, root=None) -> Path:
    return benchmark_run_dir(label, root) / "calibration.json"


def benchmark_chunk_stem(label: str, job: int, n_jobs: int, root=None) -> Path:
    """``benchmark/<label>/chunk_<job>_of_<n_jobs>``: the stem of a chunk's files (:func:`part_files`)."""
    return benchmark_run_dir(label, root) / f"chunk_{int(job)}_of_{int(n_jobs)}"


def part_files(stem) -> tuple[Path, Path]:
    """(``<stem>.csv.gz``, ``<stem>.json``): a table of decisions and the record beside it."""
    stem = Path(stem)
    return stem.with_name(stem.name + ".csv.gz"), stem.with_name(stem.name + ".json")


def longrun_dir(root=None) -> Path:
    return _base(root) / "longrun"


def longrun_part_stem(part: str, root=None) -> Path:
    """``longrun/<part>`` (``.npz`` and ``.json`` beside each other) of the long-run study."""
    return longrun_dir(root) / part


def longrun_part_files(part: str, root=None) -> tuple[Path, Path]:
    """``longrun/<part>.npz`` and ``longrun/<part>.json``."""
    stem = longrun_part_stem(part, root)
    return stem.with_name(stem.name + ".npz"), stem.with_name(stem.name + ".json")


def longrun_summary_path(root=None) -> Path:
    return longrun_dir(root) / "summary.json"


def longrun_cost_path(root=None) -> Path:
    return longrun_dir(root) / "cost.csv.gz"


def limit_dir(root=None) -> Path:
    return _base(root) / "limit"


def limit_paths(root=None) -> tuple[Path, Path]:
    """``limit/limit.npz`` (the signatures) and ``limit/limit.json`` (the rest, settings and hashes)."""
    return limit_dir(root) / "limit.npz", limit_dir(root) / "limit.json"


def estimation_paths(root=None) -> tuple[Path, Path]:
    """``estimation/estimation.npz`` (errors, local bound) and ``estimation/estimation.json`` (the rest):
    the estimation study of notebook 12 (:mod:`kkl_fdi.estimation`)."""
    d = _base(root) / "estimation"
    return d / "estimation.npz", d / "estimation.json"


def own_dir(name: str, root=None) -> Path:
    """``own/<name>``: the observer folder that :func:`kkl_fdi.fit.fit` makes for the page "Your own system"
    (notebook 13), a saved observer with its thresholds and ``fit.json``."""
    return _base(root) / "own" / name


#: The record that :func:`kkl_fdi.fit.fit` leaves in the observer folder it makes.
FIT_RECORD = "fit.json"
#: The files of an observer folder that :func:`kkl_fdi.fit.fit` makes (besides the observer's own).
FIT_FILES = (FIT_RECORD, "thresholds_detection.json", "thresholds_isolation.json", "thresholds_daily.json")
