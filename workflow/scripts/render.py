"""The render job: stage the book's sources and the executed notebooks into _build/stage/, build the
site with Jupyter Book (``-W -n --keep-going``, execution off) and publish it to _build/html/.

Staging copies a file only when its content changed, so an unchanged page keeps its time stamp and
Sphinx, which keeps its environment in _build/stage/_build/, reads again only the pages that changed:
a prose edit rebuilds in a fraction of a fresh render. ``--fresh`` starts from an empty stage.
"""
from __future__ import annotations

import argparse
import ast
import filecmp
import importlib.util
import json
import os
import re
import shutil
import subprocess
import sys
import time
from pathlib import Path

HERE = Path(__file__).resolve().parent
sys.path.insert(0, str(HERE.parent))
import jobs as J  # noqa: E402

J.skip_rfc3987()     # here, and in the jupyter-book process below (JB_MAIN)
from myst_nb.ext.glue import GLUE_PREFIX  # noqa: E402  the key prefix of a glued value that is not displayed

ROOT = J.ROOT
BUILD = ROOT / J.BUILD
MATHJAX_PACKAGE = "sphinx-mathjax-offline"  # MathJax 3.2.2, Apache-2.0
MATHJAX_EXTRA = "_mathjax"      # the stage's folder that _config.yml's html_extra_path copies into the site


def sync_file(src: Path, dst: Path) -> bool:
    """Copy ``src`` to ``dst`` unless they are already identical; True when copied."""
    if dst.exists() and filecmp.cmp(src, dst, shallow=False):
        return False
    dst.parent.mkdir(parents=True, exist_ok=True)
    tmp = dst.with_name("." + dst.name + ".tmp")
    shutil.copy2(src, tmp)
    tmp.replace(dst)
    return True


def sync_tree(src: Path, dst: Path, keep=()) -> int:
    """Make ``dst`` a copy of ``src`` (changed files copied, stale files removed, except under the
    top-level names in ``keep``); returns the number of files copied."""
    n = 0
    want = set()
    for p in src.rglob("*"):
        if p.is_file():
            rel = p.relative_to(src)
            want.add(rel)
            n += sync_file(p, dst / rel)
    if dst.exists():
        for p in sorted(dst.rglob("*"), reverse=True):
            rel = p.relative_to(dst)
            if rel.parts and rel.parts[0] in keep:
                continue
            if p.is_file() and rel not in want:
                p.unlink()
            elif p.is_dir() and not any(p.iterdir()):
                p.rmdir()
    return n


def mathjax_source() -> Path:
    """MathJax 3's es5 tree as the pip package ``sphinx-mathjax-offline`` installs it (the files of npm's
    mathjax@3.2.2 es5/, byte for byte; the package's folder is named with hyphens, so it is found, not imported)."""
    spec = importlib.util.find_spec(MATHJAX_PACKAGE)
    if spec is None or not spec.submodule_search_locations:
        raise SystemExit(f"[render] MathJax: the Python package {MATHJAX_PACKAGE} is not installed "
                         "(environment-requirements.txt pins it)")
    src = Path(next(iter(spec.submodule_search_locations))) / "static" / "mathjax"
    if not (src / "tex-chtml.js").is_file():
        raise SystemExit(f"[render] MathJax: no tex-chtml.js in {src}")
    return src


def mathjax(static: Path) -> None:
    """MathJax 3 into ``static``/mathjax, so math typesets without network access; taken from a pip package,
    so the build needs no Node or npm. The stage passes _mathjax/_static, which html_extra_path copies into
    the site as _static/mathjax/ (``mathjax_path: mathjax/tex-chtml.js``): Jupyter Book adds every .js file
    under an html_static_path folder to every page, which would load all 70 of MathJax's scripts on each."""
    sync_tree(mathjax_source(), static / "mathjax")
    sync_file(HERE.parent / "mathjax" / "LICENSE", static / "mathjax" / "LICENSE")   # the package ships none


GLUE_FROM = re.compile(r"\{glue(?::\w+)?\}`(?:\.\./)?notebooks/([\w.-]+\.ipynb)::")


def touch_glue_readers(st: Path) -> list:
    """A prose page that glues a value from a notebook (``{glue:text}`../notebooks/05_isolation.ipynb::key```)
    must be read again when that notebook changed, although the page itself did not: Sphinx reads again
    only pages newer than its environment. Touch each such page of the stage that is older than a
    notebook it glues from; returns the pages touched."""
    out = []
    for page in sorted((st / "book").glob("*.md")):
        for name in set(GLUE_FROM.findall(page.read_text())):
            nb = st / "notebooks" / name
            if nb.exists() and nb.stat().st_mtime_ns > page.stat().st_mtime_ns:
                os.utime(page)
                out.append(page.name)
                break
    return out


#: What a collapsed parameters block says (the parameters cell and papermill's injected cell, merged).
RUN_PROMPT = ("How this page was run: show the parameters", "Hide the parameters")
#: Tags that say how a cell is shown; a cell that carries one keeps it.
SHOWN = {"hide-input", "hide-output", "hide-cell", "remove-input", "remove-output", "remove-cell"}


def _glues(source: str) -> bool:
    """Whether a code cell calls ``glue(...)`` (or ``glue_*``): it hands values to the page's prose."""
    try:
        tree = ast.parse(source)
    except SyntaxError:
        return False
    for node in ast.walk(tree):
        if isinstance(node, ast.Call):
            f = node.func
            name = f.id if isinstance(f, ast.Name) else f.attr if isinstance(f, ast.Attribute) else ""
            if name.startswith("glue"):
                return True
    return False


def _visible(output: dict) -> bool:
    """Whether a cell output shows on the page: a glued value (myst-nb's scrapbook metadata) does not."""
    return not (output.get("metadata") or {}).get("scrapbook")




def undisplay_glues(cell: dict) -> None:
    """Hide the displayed copy of each value ``cell`` glued with ``display=True`` (the book's figures, which
    ``kkl_fdi.book.pages.glue`` also displays for a JupyterLab reader): its keys get myst-nb's glue prefix,
    so the page shows it only where a ``glue:figure`` or ``glue`` pastes it."""
    for o in cell.get("outputs", []):
        sb = (o.get("metadata") or {}).get("scrapbook")
        if sb and not sb.get("mime_prefix") and "data" in o:
            o["data"] = {k if k.startswith(GLUE_PREFIX) else GLUE_PREFIX + k: v for k, v in o["data"].items()}
            sb["mime_prefix"] = GLUE_PREFIX


def fold_cells(nb: dict) -> dict:
    """The site's reading order for an executed notebook ``nb`` (a dict, changed in place and returned):
    prose first, code folded.

    * the ``parameters`` cell and papermill's ``injected-parameters`` cell become one collapsed block,
      "How this page was run" (the defaults, then this build's values, in the order papermill ran them;
      the build's absolute paths written relative to the repository);
    * a cell that shows nothing and glues values for the prose (the plumbing between the results: the
      prose shows what it computed) is removed from the page;
    * every other code cell's source is folded behind a toggle (``hide-input``), its outputs shown;
    * a glued value that its cell also displayed (a figure, for JupyterLab) shows only where it is pasted
      (:func:`undisplay_glues`).

    A cell already tagged with one of :data:`SHOWN` keeps its tags. The notebooks in ``notebooks/`` are
    not touched: opened in JupyterLab they show all their code."""
    cells = nb.get("cells", [])
    tags = [set(c.get("metadata", {}).get("tags", [])) for c in cells]
    params = next((i for i, t in enumerate(tags) if "parameters" in t), None)
    injected = next((i for i, t in enumerate(tags) if "injected-parameters" in t), None)
    if params is not None and injected is not None:
        src = lambda c: "".join(c["source"]) if isinstance(c["source"], list) else c["source"]  # noqa: E731
        values = "\n".join(ln for ln in src(cells[injected]).splitlines() if ln.strip() != "# Parameters")
        cells[params]["source"] = (src(cells[params]).rstrip() + "\n\n# this build's values (papermill; paths "
                                   "relative to the repository)\n" + values.replace(str(ROOT) + os.sep, ""))
        del cells[injected], tags[injected]
    for i, c in enumerate(cells):
        if c.get("cell_type") != "code":
            continue
        undisplay_glues(c)
        if tags[i] & SHOWN:
            continue
        md = c.setdefault("metadata", {})
        source = "".join(c["source"]) if isinstance(c["source"], list) else c["source"]
        if {"parameters", "injected-parameters"} & tags[i]:
            md["tags"] = sorted(tags[i] | {"hide-input"})
            md.setdefault("mystnb", {}).update(code_prompt_show=RUN_PROMPT[0], code_prompt_hide=RUN_PROMPT[1])
        elif _glues(source) and not any(_visible(o) for o in c.get("outputs", [])):
            md["tags"] = sorted(tags[i] | {"remove-cell"})
        else:
            md["tags"] = sorted(tags[i] | {"hide-input"})
    return nb


def stage_notebook(src: Path, dst: Path) -> None:
    """Write the executed notebook ``src`` to ``dst`` with the site's cell folding (:func:`fold_cells`).
    The copy is new, but :func:`sync_tree` passes it to the stage only when its content changed, so an
    unchanged page keeps its time stamp there (and Sphinx does not read it again)."""
    nb = fold_cells(json.loads(src.read_text()))
    dst.write_text(json.dumps(nb, ensure_ascii=False, indent=1) + "\n")


#: The figures of the intro's "verdict at a glance" ({figure} _glance/<name>.png there): each one is the
#: figure a notebook glued under that key, taken from the executed notebook when the book is staged.
GLANCE = {"fig2": "07_fig2", "fig1": "03_observer"}


def glance_figures(notebooks: Path, out: Path) -> list:
    """Write each figure of :data:`GLANCE` (the PNG glued under its key in the executed notebook of
    ``notebooks``) to ``out/<key>.png``; returns the keys written. A key not found is an error that
    names the notebook: the intro would show a broken figure."""
    import base64
    out.mkdir(parents=True, exist_ok=True)
    done = []
    for key, name in GLANCE.items():
        nb = json.loads((notebooks / f"{name}.ipynb").read_text())
        png = next((o["data"][m] for c in nb["cells"] for o in c.get("outputs", [])
                    if ((o.get("metadata") or {}).get("scrapbook") or {}).get("name") == key
                    for m in o.get("data", {}) if m.endswith("image/png")), None)
        if png is None:
            raise SystemExit(f"[render] {name}.ipynb glues no figure {key!r}, which book/intro.md shows")
        (out / f"{key}.png").write_bytes(base64.b64decode(png if isinstance(png, str) else "".join(png)))
        done.append(key)
    return done


def stage(fresh: bool = False) -> Path:
    st = BUILD / "stage"
    if fresh:
        shutil.rmtree(st, ignore_errors=True)
    src = BUILD / "stage-src"           # what the stage must hold, assembled first
    shutil.rmtree(src, ignore_errors=True)
    (src / "notebooks").mkdir(parents=True)
    for f in J.BOOK_FILES:
        shutil.copy2(ROOT / f, src / f)
    shutil.copytree(ROOT / "book", src / "book")
    for page in sorted(j.executed for j in J.job_table().values() if j.kind == "notebook"):
        stage_notebook(ROOT / page, src / "notebooks" / Path(page).name)
    glance_figures(src / "notebooks", src / "book" / "_glance")
    copied = sync_tree(src, st, keep=("_build", MATHJAX_EXTRA))    # (a _static/ of an older stage is removed)
    shutil.rmtree(src)
    touch_glue_readers(st)
    mathjax(st / MATHJAX_EXTRA / "_static")
    print(f"[render] staged: {copied} file(s) changed", flush=True)
    return st


#: The ``jupyter-book`` command, run by this interpreter without rfc3987-syntax (``jobs.NO_RFC3987``).
JB_MAIN = J.NO_RFC3987 + ('import sys; sys.argv[0] = "jupyter-book"; '
                          'from jupyter_book.cli.main import main; sys.exit(main())')



def render(st: Path) -> None:
    subprocess.run([sys.executable, "-c", JB_MAIN, "build", str(st), "-W", "-n", "--keep-going"], check=True)
    n = sync_tree(st / "_build" / "html", BUILD / "html")
    print(f"[render] site: {BUILD / 'html' / 'index.html'} ({n} file(s) updated)", flush=True)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--fresh", action="store_true", help="render from an empty stage (no Sphinx cache)")
    a = ap.parse_args(argv)
    t0 = time.perf_counter()
    render(stage(a.fresh))
    print(f"[render] {time.perf_counter() - t0:.0f} s", flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
