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
    jobs = [(n, n, {}) for n in ("01_model", "02_data", "03_observer", "04_bounds", "05_isolation")]
    jobs += [(f"06_case_{c}", "06_fault_case", {"case": c}) for c in "abcde"]
    jobs += [("07_fig2", "07_fig2", {}), ("90_performance", "90_performance", {})]
    for name, src, params in jobs:
        out = tmp_path / f"{name}.ipynb"
        # run from an unrelated working directory: notebooks must not depend on it
        pm.execute_notebook(ROOT / "notebooks" / f"{src}.ipynb", out, cwd=str(tmp_path),
                            parameters={**PROFILE.get(src, {}), **params, "artifacts": str(art)},
                            kernel_name="python3", progress_bar=False)
        assert out.exists()
    assert (art / "observers" / "default.json").exists()
    assert (art / "observers" / "paper" / "weights.pt").exists()
    import json
    th = json.loads((art / "observers" / "geometry" / "thresholds.json").read_text())
    assert set(th) == {"detection", "isolation"}
    assert (art / "fdi" / "case_e.json").exists()
