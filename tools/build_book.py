"""Build the book: papermill executes every notebook in order, then Jupyter Book renders them.

    python tools/build_book.py [--profile profiles/tiny.yaml] [--only 01_model,02_data]

Executed notebooks go to _build/executed/, the staged book sources to _build/stage/ and the site
to _build/html/. The source tree is left untouched (committed notebooks keep no outputs).
"""
from __future__ import annotations

import argparse
import shutil
import subprocess
import sys
import time
from pathlib import Path

import papermill as pm
import yaml

ROOT = Path(__file__).resolve().parents[1]
BUILD = ROOT / "_build"
#: Notebooks in dependency order (each loads the artefacts of the ones before it). The fault-case
#: template is expanded from notebooks/fig2_cases.yml where "06_fault_case" stands.
PIPELINE = ["01_model", "02_data", "03_observer", "04_bounds", "05_isolation", "06_fault_case",
            "07_fig2", "08_bank", "09_benchmark", "systems", "90_performance"]
#: Where a pipeline entry is expanded from a list of runs: the benchmark once per noise level, and
#: "systems" into the whole chain of notebooks once per further system (notebooks/systems.yml).
RUNS = {"06_fault_case": "fig2_cases.yml", "09_benchmark": "benchmark_runs.yml"}


def jobs(names):
    """(output name, source notebook, parameters, chain) for each notebook to execute, in order;
    ``chain`` is None for the main system, else the entry of notebooks/systems.yml."""
    out = []
    for name in names:
        if name in RUNS:
            for run in yaml.safe_load((ROOT / "notebooks" / RUNS[name]).read_text()):
                out.append((run["name"], name, run.get("parameters", {}), None))
        elif name == "systems":
            for chain in yaml.safe_load((ROOT / "notebooks" / "systems.yml").read_text()):
                for src, params in chain["notebooks"].items():
                    out.append((f"sys_{chain['name']}_{src}", src, dict(params or {}), chain))
        else:
            out.append((name, name, {}, None))
    return out
MATHJAX = "mathjax@3.2.2"


def execute(names, profile: dict, kernel: str) -> None:
    out = BUILD / "executed" / "notebooks"
    out.mkdir(parents=True, exist_ok=True)
    src_dir = BUILD / "sources"      # each notebook without the cells meant for another kind of system
    src_dir.mkdir(parents=True, exist_ok=True)
    from kkl_fdi.artifacts import artifacts_dir
    from kkl_fdi.book import chain_kind, select_cells
    for name, src, params, chain in jobs(names):
        t0 = time.perf_counter()
        print(f"[book] papermill {name} ...", flush=True)
        if chain is None:
            parameters = {**profile.get("all", {}), **params, **profile.get(src, {})}
        else:  # a further system: its own artefact folder; the profile still shrinks the sizes
            parameters = {**profile.get("all", {}), **params, **profile.get(src, {}),
                          "artifacts": str(artifacts_dir() / "systems" / chain["name"])}
        source = select_cells(ROOT / "notebooks" / f"{src}.ipynb", src_dir / f"{name}.ipynb", chain_kind(chain))
        pm.execute_notebook(source, out / f"{name}.ipynb",
                            parameters=parameters, cwd=str(out), kernel_name=kernel, progress_bar=False,
                            request_save_on_cell_execute=False)
        if src == "06_fault_case":
            retitle(out / f"{name}.ipynb", params)
        if src == "09_benchmark" and chain is None:
            title_benchmark(out / f"{name}.ipynb", params)
        if chain is not None:
            prefix_page(out / f"{name}.ipynb", chain)
        print(f"[book] {name} done in {time.perf_counter() - t0:.0f} s", flush=True)


def retitle(path: Path, params: dict) -> None:
    """Give an executed fault-case page the title of its case instead of the template's: the Fig. 2
    case's title, or for a custom list of faults a description of them."""
    import nbformat
    from kkl_fdi.faults import FIG2_CASES
    nb = nbformat.read(path, as_version=4)
    case = params.get("case", "a")
    if params.get("title"):
        title = f"# {params['title']}"
    elif params.get("faults") is None and case in FIG2_CASES:
        title = f"# Fig. 2 ({case}): {FIG2_CASES[case]['title']}"
    else:
        title = "# Fault case: " + "; ".join(
            f"{f['kind']} on sensor {f['sensor']}" + (f" of {f['magnitude']:g}" if "magnitude" in f else "")
            + f" at {f.get('onset', 5.0):g} s" for f in params.get("faults") or [])
    set_title(nb, title)
    nbformat.write(nb, path)


def set_title(nb, title: str) -> None:
    """Replace the first line (the page title) of a notebook's first markdown cell."""
    cell = next(c for c in nb.cells if c.cell_type == "markdown")
    lines = cell.source.splitlines()
    lines[0] = title
    cell.source = "\n".join(lines)


def title_benchmark(path: Path, params: dict) -> None:
    """Name the noise level in the title of a benchmark page of the main system (one page per level)."""
    import nbformat
    nb = nbformat.read(path, as_version=4)
    set_title(nb, f"# FDI benchmark, σ = {params['sigma']:g}" if "sigma" in params else "# FDI benchmark")
    nbformat.write(nb, path)


def prefix_page(path: Path, chain: dict) -> None:
    """Mark an executed page of a further system: its title names the system, and its figure labels
    are prefixed so they do not collide with the main system's pages."""
    import re

    import nbformat
    nb = nbformat.read(path, as_version=4)
    first = next(c for c in nb.cells if c.cell_type == "markdown").source.splitlines()[0]
    set_title(nb, re.sub(r"^#\s*", f"# {chain['title']}: ", first))
    for c in nb.cells:
        if c.cell_type == "markdown":
            c.source = re.sub(r"(:name: )([\w-]+)", rf"\1{chain['name']}-\2", c.source)
    nbformat.write(nb, path)


def mathjax(static: Path) -> None:
    """Copy npm's MathJax 3 into the site's _static, so math typesets offline."""
    cache = BUILD / "npm"
    src = cache / "node_modules" / "mathjax" / "es5"
    if not (src / "tex-chtml.js").exists():
        cache.mkdir(parents=True, exist_ok=True)
        subprocess.run(["npm", "install", "--no-audit", "--no-fund", "--prefix", str(cache), MATHJAX],
                       check=True)
    dst = static / "mathjax"
    shutil.rmtree(dst, ignore_errors=True)
    shutil.copytree(src, dst)


def stage() -> Path:
    st = BUILD / "stage"
    shutil.rmtree(st, ignore_errors=True)
    (st / "notebooks").mkdir(parents=True)
    for f in ("_config.yml", "_toc.yml", "references.bib"):
        shutil.copy2(ROOT / f, st / f)
    shutil.copytree(ROOT / "book", st / "book")
    for nb in (BUILD / "executed" / "notebooks").glob("*.ipynb"):
        shutil.copy2(nb, st / "notebooks" / nb.name)
    mathjax(st / "_static")
    return st


def render(st: Path) -> None:
    jb = Path(sys.executable).with_name("jupyter-book")
    subprocess.run([str(jb), "build", str(st), "-W", "-n", "--keep-going"], check=True)
    html = BUILD / "html"
    shutil.rmtree(html, ignore_errors=True)
    shutil.move(str(st / "_build" / "html"), str(html))
    print(f"[book] site: {html / 'index.html'}")


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--profile", help="YAML of papermill parameters: {all: {...}, <notebook>: {...}}")
    ap.add_argument("--only", help="comma-separated notebooks to execute (default: all, in order)")
    ap.add_argument("--no-render", action="store_true", help="execute only, do not render the site")
    ap.add_argument("--render-only", action="store_true", help="render the already executed notebooks")
    ap.add_argument("--kernel", default="python3")
    a = ap.parse_args(argv)
    profile = {}
    if a.profile:
        profile = yaml.safe_load(Path(a.profile).read_text()) or {}
    names = PIPELINE if not a.only else [n.strip() for n in a.only.split(",")]
    unknown = [n for n in names if n not in PIPELINE]
    if unknown:
        ap.error(f"--only: unknown notebooks {unknown}; known: {PIPELINE}")
    t0 = time.perf_counter()
    if not a.render_only:
        execute(names, profile, a.kernel)
    if not a.no_render:
        render(stage())
    print(f"[book] total {time.perf_counter() - t0:.0f} s")
    return 0


if __name__ == "__main__":
    sys.exit(main())
