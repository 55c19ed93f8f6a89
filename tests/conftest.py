import numpy as np
import pytest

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
