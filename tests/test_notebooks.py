"""Papermill smoke runs of the notebooks on the tiny profile (the book build runs them at paper scale)."""
import importlib.resources
from pathlib import Path

import json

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
    jobs += [("07_fig2", "07_fig2", {}), ("08_bank", "08_bank", {}),
             ("09_benchmark", "09_benchmark", {"label": "smoke"}), ("90_performance", "90_performance", {})]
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
    assert (art / "observers" / "bank" / "without_5" / "weights.pt").exists()
    import pandas as pd
    dec = pd.read_csv(art / "benchmark" / "smoke_decisions.csv.gz")
    from kkl_fdi.benchmark import METHODS
    assert set(dec["method"]) == set(METHODS)          # every method ran, on the same records
    assert dec.groupby("method")["run"].nunique().nunique() == 1


@pytest.mark.notebooks
def test_second_system_chain_on_tiny_profile(tmp_path):
    """The chain of notebooks/systems.yml, as the book build runs it, on the tiny profile."""
    for chain in yaml.safe_load((ROOT / "notebooks" / "systems.yml").read_text()):
        art = tmp_path / chain["name"]
        for src, params in chain["notebooks"].items():
            out = tmp_path / f"{chain['name']}_{src}.ipynb"
            pm.execute_notebook(ROOT / "notebooks" / f"{src}.ipynb", out, cwd=str(tmp_path),
                                parameters={**(params or {}), **PROFILE.get(src, {}), "artifacts": str(art)},
                                kernel_name="python3", progress_bar=False)
        setup = json.loads((art / "setup.json").read_text())
        assert setup["system"] == chain_system(chain)
        assert (art / "benchmark").is_dir()


def chain_system(chain):
    from kkl_fdi.systems import kuramoto
    p = chain["notebooks"]["01_model"]
    return kuramoto(p.get("form", "authors"), n=p.get("n_nodes", 10), measured=p.get("measured"),
                    seed=p.get("random_seed", 0)).config
