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
