"""Artefact paths, configuration hashing, atomic saves and safe loads.

Every artefact is a folder or file that records its configuration (and a hash of it). Writes go to
a temporary name in the same folder and are moved into place with ``os.replace``, so a killed run
never leaves a file that loads as if complete.
"""
from __future__ import annotations

import contextlib
import hashlib
import json
import os
import tempfile
from pathlib import Path

import numpy as np

#: Which notebook (or command) makes each artefact, for the error raised when one is missing.
MAKERS = {
    "setup": "notebooks/01_model.ipynb (make book: its setup job)",
    "dataset": "notebooks/02_data.ipynb (make book: its data job)",
    "observer": "notebooks/03_observer.ipynb (make book: its training jobs)",
    "fault case": "notebooks/06_fault_case.ipynb for that case",
    "benchmark": "notebooks/09_benchmark.ipynb (make book: its benchmark jobs)",
    "benchmark calibration": "the benchmark's calibration job (make book)",
    "long-run part": "notebooks/10_long_horizon.ipynb (make book: its long_main_records job)",
    "limit study": "notebooks/11_limit.ipynb (make book: its limit_main job)",
    "estimation study": "notebooks/12_estimation.ipynb (make book: its estimation_main job)",
}


class MissingArtifactError(FileNotFoundError):
    """An artefact is missing; the message names what makes it."""


def book_dir() -> Path | None:
    """The book's own artefact folder, ``<repo>/_build/artifacts`` of the repository that holds this
    package (found from the package's location); None for a package installed outside a repository.
    Only the book's workflow writes into it (see :func:`guard_write`)."""
    here = Path(__file__).resolve()
    for parent in here.parents:
        if (parent / "_toc.yml").exists() and (parent / "src" / "kkl_fdi").is_dir():
            return parent / "_build" / "artifacts"
    return None


def artifacts_dir(path=None) -> Path:
    """Where artefacts live: ``path`` if given, else $KKL_FDI_ARTIFACTS, else the book's folder
    (:func:`book_dir`), else ~/.kkl-fdi."""
    if path is not None:
        return Path(path).expanduser().resolve()
    env = os.environ.get("KKL_FDI_ARTIFACTS")
    if env:
        return Path(env).expanduser().resolve()
    return book_dir() or Path.home() / ".kkl-fdi"


class BookArtifactError(PermissionError):
    """A run that is not the book's workflow tried to write into the book's artefact folder."""


def guard_write(path) -> None:
    """Refuse a write into the book's artefact folder from anything but the book's workflow: a notebook
    run by hand (papermill, JupyterLab) writes into its own folder (:func:`kkl_fdi.book.pipeline.workspace`),
    so the pages the build renders always come from the build's own results."""
    book = book_dir()
    if book is None or build_mode():
        return
    p = Path(path).resolve()
    if p == book or book in p.parents:
        raise BookArtifactError(f"{p}: the book's artefacts belong to its build (make book); a notebook run by "
                                "hand writes to a folder of its own (leave `artifacts` unset, or name another "
                                "folder)")


def config_hash(config: dict) -> str:
    """A short, stable hash of a JSON-able configuration."""
    blob = json.dumps(config, sort_keys=True, default=float).encode()
    return hashlib.sha256(blob).hexdigest()[:16]


def diff_keys(expected: dict, found: dict, prefix: str = "") -> list[str]:
    """Keys (dotted) whose values differ between two configurations; keys absent on one side count."""
    out = []
    for k in sorted(set(expected) | set(found)):
        a, b = expected.get(k, "<missing>"), found.get(k, "<missing>")
        if isinstance(a, dict) and isinstance(b, dict):
            out += diff_keys(a, b, prefix + k + ".")
        elif _norm(a) != _norm(b):
            out.append(f"{prefix}{k} (expected {a!r}, found {b!r})")
    return out


def _norm(v):
    return json.loads(json.dumps(v, default=float))


def config_differences(expected: dict, found: dict) -> list[str]:
    """The one equality rule of saved artefacts: the keys of ``expected`` whose values differ in ``found``
    (compared as JSON writes them, so a tuple equals its list and 2 equals 2.0; keys that only ``found`` has,
    such as timings, do not count). Empty when the saved copy matches."""
    return diff_keys(expected, {k: found.get(k, "<missing>") for k in expected})


def same_config(expected: dict, found: dict | None) -> bool:
    """True when a saved copy that records ``found`` was made with the settings ``expected``
    (:func:`config_differences`); a copy that records nothing (None) never matches."""
    return found is not None and not config_differences(expected, found)


def check_config(expected: dict | None, found: dict, what: str) -> None:
    """Raise ``ValueError`` naming the differing keys when ``expected`` is not a sub-config of ``found``."""
    if not expected:
        return
    bad = config_differences(expected, found)
    if bad:
        raise ValueError(f"{what}: configuration differs from the one asked for in: " + "; ".join(bad))


def obtain(what: str, expected: dict, found, load, compute, maker: str | None = None):
    """Load if the saved copy matches, else compute, unless the build forbids it: the one form of that
    pattern in the library and the book.

    ``found`` is the configuration the saved copy records (a dict, a callable that reads it, or None when
    there is no copy); ``load()`` returns the saved copy, ``compute()`` makes, saves and returns a new one.
    The copy matches when :func:`same_config` (``expected``, found) holds. Inside the book's workflow
    (:func:`build_mode`) a notebook never computes: a missing or mismatched copy raises
    :class:`MissingArtifactError`, naming ``what``, the differing keys and the job that makes it
    (``maker``, or :data:`MAKERS` [what])."""
    if callable(found):
        found = found()
    if same_config(expected, found):
        return load()
    if build_mode() and not _JOB_COMPUTES:
        why = "missing" if found is None else "made with other settings: " + "; ".join(
            config_differences(expected, found))
        raise MissingArtifactError(f"{what}: {why}; in the book's workflow {maker or MAKERS.get(what, what)} makes it")
    return compute()


_JOB_COMPUTES = False


@contextlib.contextmanager
def job_computes():
    """Within this block, :func:`obtain` computes what is missing even inside the book's workflow: for a job
    that runs a whole chain itself (the ``fit`` job of the page "Your own system", :func:`kkl_fdi.fit.fit`),
    where nothing upstream makes the chain's artefacts."""
    global _JOB_COMPUTES
    old, _JOB_COMPUTES = _JOB_COMPUTES, True
    try:
        yield
    finally:
        _JOB_COMPUTES = old


@contextlib.contextmanager
def atomic_open(path, mode: str = "w", guard: bool = True):
    """Open a file to write under a temporary name in the same folder, and move it into place only when
    the block ends without an error: a reader sees the old file or the new one, never half of one, and an
    error or an interruption leaves nothing behind (every artefact, and ``kkl-fdi detect``'s output, is
    written so). ``guard``: refuse the book's artefact folder outside its build (:func:`guard_write`)."""
    path = Path(path)
    if guard:
        guard_write(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(dir=path.parent, prefix="." + path.name + ".", suffix=".tmp")
    try:
        with os.fdopen(fd, mode) as fh:
            yield fh
            fh.flush()
            os.fsync(fh.fileno())
        os.chmod(tmp, 0o666 & ~_umask())   # mkstemp makes 0600; a saved file gets the usual mode
        os.replace(tmp, path)
    except BaseException:
        if os.path.exists(tmp):
            os.unlink(tmp)
        raise


def atomic_write_bytes(path: Path, data: bytes) -> None:
    """Write ``data`` to ``path`` atomically (:func:`atomic_open`)."""
    with atomic_open(path, "wb") as fh:
        fh.write(data)


def sha256_file(path) -> str:
    """SHA-256 of a file's bytes (hex)."""
    h = hashlib.sha256()
    with open(path, "rb") as fh:
        for block in iter(lambda: fh.read(1 << 20), b""):
            h.update(block)
    return h.hexdigest()


def _umask() -> int:
    old = os.umask(0o022)
    os.umask(old)
    return old


def build_mode() -> bool:
    """True inside a job of the book's workflow (workflow/scripts/run_job.py sets KKL_FDI_BUILD=1):
    notebooks then only read what the workflow's jobs made, and never compute it themselves."""
    return os.environ.get("KKL_FDI_BUILD") == "1"


def atomic_write_json(path: Path, obj) -> None:
    atomic_write_bytes(path, (json.dumps(obj, indent=1, sort_keys=True, default=float) + "\n").encode())


def atomic_save_npz(path: Path, **arrays) -> None:
    import io
    buf = io.BytesIO()
    np.savez(buf, **arrays)
    atomic_write_bytes(path, buf.getvalue())


def require(path: Path, kind: str) -> Path:
    """Return ``path`` if it exists, else raise :class:`MissingArtifactError` naming its maker."""
    path = Path(path)
    if not path.exists():
        raise MissingArtifactError(f"{kind} artefact not found at {path}; run {MAKERS.get(kind, kind)} first")
    return path
