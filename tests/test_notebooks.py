"""Papermill smoke runs of the notebooks on the tiny profile (the book build runs them at paper scale)."""
import importlib.resources
from pathlib import Path

import papermill as pm
import pytest
import yaml

ROOT = Path(__file__).resolve().parents[1]
PROFILE = yaml.safe_load(importlib.resources.files("kkl_fdi").joinpath("profiles/tiny.yaml").read_text())


@pytest.mark.notebooks
def test_all_notebooks_on_tiny_profile(tmp_path, monkeypatch):
    art = tmp_path / "art"
    for name in ("01_model", "02_data", "03_observer", "04_bounds", "05_isolation", "90_performance"):
        out = tmp_path / f"{name}.ipynb"
        # run from an unrelated working directory: notebooks must not depend on it
        pm.execute_notebook(ROOT / "notebooks" / f"{name}.ipynb", out, cwd=str(tmp_path),
                            parameters={**PROFILE.get(name, {}), "artifacts": str(art)},
                            kernel_name="python3", progress_bar=False)
        assert out.exists()
    assert (art / "observers" / "default.json").exists()
    assert (art / "observers" / "paper" / "weights.pt").exists()
    import json
    th = json.loads((art / "observers" / "geometry" / "thresholds.json").read_text())
    assert set(th) == {"detection", "isolation"}
