"""Build the book: papermill executes every notebook in order, then Jupyter Book renders them.

    python tools/build_book.py [--profile profiles/tiny.yaml] [--only 01_model,02_data]

Executed notebooks go to _build/executed/, the staged book sources to _build/stage/ and the site
to _build/html/. The source tree is left untouched (committed notebooks keep no outputs).
"""
from __future__ import annotations

import argparse
import os
import shutil
import subprocess
import sys
import time
from pathlib import Path

import papermill as pm
import yaml

ROOT = Path(__file__).resolve().parents[1]
BUILD = ROOT / "_build"
#: Notebooks in dependency order (each loads the artefacts of the ones before it).
PIPELINE = ["01_model", "02_data", "03_observer", "04_bounds", "05_isolation", "90_performance"]
MATHJAX = "mathjax@3.2.2"


def execute(names, profile: dict, kernel: str) -> None:
    out = BUILD / "executed" / "notebooks"
    out.mkdir(parents=True, exist_ok=True)
    for name in names:
        t0 = time.perf_counter()
        print(f"[book] papermill {name} ...", flush=True)
        pm.execute_notebook(ROOT / "notebooks" / f"{name}.ipynb", out / f"{name}.ipynb",
                            parameters={**profile.get("all", {}), **profile.get(name, {})},
                            cwd=str(out), kernel_name=kernel, progress_bar=False,
                            request_save_on_cell_execute=False)
        print(f"[book] {name} done in {time.perf_counter() - t0:.0f} s", flush=True)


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
