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
    from kkl_fdi.book import chain_kind, select_cells
    chains = yaml.safe_load((ROOT / "notebooks" / "systems.yml").read_text())
    assert {chain_kind(c) for c in chains} == {"phase", "general"}   # a Kuramoto network and another system
    for chain in chains:
        art = tmp_path / chain["name"]
        for src, params in chain["notebooks"].items():
            out = tmp_path / f"{chain['name']}_{src}.ipynb"
            source = select_cells(ROOT / "notebooks" / f"{src}.ipynb", tmp_path / f"src_{chain['name']}_{src}.ipynb",
                                  chain_kind(chain))
            pm.execute_notebook(source, out, cwd=str(tmp_path),
                                parameters={**(params or {}), **PROFILE.get(src, {}), "artifacts": str(art)},
                                kernel_name="python3", progress_bar=False)
        setup = json.loads((art / "setup.json").read_text())
        assert setup["system"] == chain_system(chain)
        trained = {p.name for p in (art / "observers").iterdir() if (p / "weights.pt").exists()}
        assert trained == ({"paper", "geometry"} if chain_kind(chain) == "phase" else {"paper"})
        assert (art / "benchmark").is_dir()


def chain_system(chain):
    from kkl_fdi.systems import kuramoto, make_system
    p = chain["notebooks"]["01_model"]
    if p.get("system_config"):
        return make_system(p["system_config"]).config
    return kuramoto(p.get("form", "authors"), n=p.get("n_nodes", 10), measured=p.get("measured"),
                    seed=p.get("random_seed", 0)).config


def test_select_cells_keeps_the_cells_of_one_kind(tmp_path):
    """The kind tags: a phase chain drops the general-system cells and vice versa; untagged cells stay."""
    import nbformat
    from kkl_fdi.book import KIND_TAGS, select_cells
    src = ROOT / "notebooks" / "03_observer.ipynb"
    cells = nbformat.read(str(src), as_version=4).cells
    tags = [set(c.metadata.get("tags", [])) for c in cells]
    for kind, keep in KIND_TAGS.items():
        got = nbformat.read(str(select_cells(src, tmp_path / f"{kind}.ipynb", kind)), as_version=4).cells
        other = set(KIND_TAGS.values()) - {keep}
        assert len(got) == sum(1 for t in tags if not t & other)
        assert all(not other & set(c.metadata.get("tags", [])) for c in got)
        assert any(keep in c.metadata.get("tags", []) for c in got)
    with pytest.raises(ValueError, match="kind"):
        select_cells(src, tmp_path / "x.ipynb", "spherical")


def test_toc_lists_every_executed_page():
    """Every page the book build executes is in _toc.yml, and the toc names no notebook it does not build."""
    import importlib.util
    spec = importlib.util.spec_from_file_location("build_book", ROOT / "tools" / "build_book.py")
    bb = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(bb)
    built = {f"notebooks/{name}" for name, *_ in bb.jobs(bb.PIPELINE)}

    def files(node):
        if isinstance(node, dict):
            if "file" in node:
                yield node["file"]
            for v in node.values():
                yield from files(v)
        elif isinstance(node, list):
            for v in node:
                yield from files(v)
    toc = {f for f in files(yaml.safe_load((ROOT / "_toc.yml").read_text())) if f.startswith("notebooks/")}
    assert toc == built
