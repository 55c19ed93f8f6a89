import numpy as np
import pytest

# the small trained observers shared by several test files (session fixtures)
from _models import cusum_model, daily_model, model  # noqa: F401

from kkl_fdi import ObserverDesign, kuramoto


@pytest.fixture(autouse=True)
def _isolated_artifacts(tmp_path, monkeypatch):
    """Tests never touch the book's artefacts."""
    monkeypatch.setenv("KKL_FDI_ARTIFACTS", str(tmp_path / "artifacts"))


@pytest.fixture
def system():
    return kuramoto()


@pytest.fixture
def design():
    return ObserverDesign(10, 5)


@pytest.fixture
def rng():
    return np.random.default_rng(0)


@pytest.fixture(scope="session")
def tiny_book(tmp_path_factory):
    """A copy of the repository with the tiny book built in it (tests/test_workflow.py builds one the same way):
    $KKL_FDI_TEST_REPO names a copy to reuse between runs, as for test_workflow."""
    import os
    import time
    from pathlib import Path

    from test_workflow import build, copy_repo
    keep = os.environ.get("KKL_FDI_TEST_REPO")
    if keep and (Path(keep) / "_build/html/index.html").exists():
        return Path(keep)
    repo = copy_repo(Path(keep) if keep else tmp_path_factory.mktemp("book"))
    t0 = time.perf_counter()
    build(repo)
    print(f"tiny build: {time.perf_counter() - t0:.0f} s")
    return repo
