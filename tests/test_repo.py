"""The conventions of the repository: its citation file, and the lint and strip checks of CI."""
import json
import re
import shutil
import subprocess
import sys
from pathlib import Path

import yaml

ROOT = Path(__file__).resolve().parents[1]


def test_citation_file_is_cff_with_the_paper_as_reference():
    cff = yaml.safe_load((ROOT / "CITATION.cff").read_text())
    for key in ("cff-version", "message", "title", "authors"):
        assert cff.get(key), key
    assert cff["cff-version"] == "1.2.0" and cff["license"] == "BSD-3-Clause"
    paper = cff["references"][0]
    assert paper["title"].startswith("Sensor Fault Detection and Isolation in Autonomous Nonlinear Systems")
    assert [a["family-names"] for a in paper["authors"]] == ["Cao", "Niazi", "Barreau", "Johansson"]
    assert (ROOT / "LICENSE").read_text().startswith("BSD 3-Clause License")


def _copy(dst: Path) -> Path:
    files = subprocess.run(["git", "ls-files", "--cached", "--others", "--exclude-standard", "-z"], cwd=ROOT,
                           capture_output=True, check=True).stdout.decode().split("\0")
    for rel in filter(None, files):
        if (ROOT / rel).is_file():
            (dst / rel).parent.mkdir(parents=True, exist_ok=True)
            shutil.copy2(ROOT / rel, dst / rel)
    return dst


def test_lint_passes_here_and_fails_on_a_notebook_with_outputs(tmp_path):
    repo = _copy(tmp_path / "repo")
    lint = [sys.executable, str(repo / "tools" / "lint.py")]
    ok = subprocess.run(lint, capture_output=True, text=True)
    assert ok.returncode == 0, ok.stdout + ok.stderr
    nb_path = repo / "notebooks" / "06_fault_case.ipynb"
    nb = json.loads(nb_path.read_text())
    cell = next(c for c in nb["cells"] if c["cell_type"] == "code")
    cell["outputs"] = [{"output_type": "stream", "name": "stdout", "text": ["a result\n"]}]
    cell["execution_count"] = 1
    nb_path.write_text(json.dumps(nb, indent=1))
    bad = subprocess.run(lint, capture_output=True, text=True)
    assert bad.returncode == 1
    assert "notebooks must be committed without outputs" in bad.stderr
    # and a lint error in the code fails it too
    shutil.copy2(ROOT / "notebooks" / "06_fault_case.ipynb", nb_path)
    (repo / "src" / "kkl_fdi" / "faults.py").write_text((ROOT / "src/kkl_fdi/faults.py").read_text() + "\nimport os\n")
    assert subprocess.run(lint, capture_output=True, text=True).returncode == 1


def test_every_artefact_kind_names_what_makes_it():
    """A missing artefact's error names the notebook or job that makes it: every kind passed to
    artifacts.require in the package has an entry in artifacts.MAKERS."""
    from kkl_fdi.artifacts import MAKERS
    kinds = set()
    for f in (ROOT / "src" / "kkl_fdi").rglob("*.py"):
        kinds |= set(re.findall(r'require\(.*,\s*"([^"]+)"\)', f.read_text()))
    assert {"observer", "benchmark", "dataset"} <= kinds, kinds       # the scan finds the calls
    assert kinds <= set(MAKERS), sorted(kinds - set(MAKERS))


def test_readme_layout_lists_every_module():
    """The README's layout rows of the library and of the book's plumbing name every module there."""
    lines = (ROOT / "README.md").read_text().splitlines()
    pkg = ROOT / "src" / "kkl_fdi"
    for folder in (pkg, pkg / "book", pkg / "benchmark"):
        head = "| `src/kkl_fdi/book/`" if folder.name == "book" else "| `src/kkl_fdi/`"
        row = next(line for line in lines if line.startswith(head))
        listed = set(re.findall(r"`([a-z_]+)`", row))
        modules = {p.stem for p in folder.glob("*.py") if p.stem != "__init__"}
        if folder == pkg:  # subpackages too, except book/, which has a row of its own
            modules |= {p.name for p in folder.iterdir() if (p / "__init__.py").exists() and p.name != "book"}
        assert modules <= listed, (folder.name, sorted(modules - listed))


def test_docstrings_name_equations_by_labels_the_book_defines():
    """A module names the equation it implements by the book's label (book eq-…); every such label
    is defined in the book, and the map of the paper's labels in problem.md lists it."""
    defined = set()
    for p in (ROOT / "book").glob("*.md"):
        defined |= set(re.findall(r"\$\$ \((eq-[a-z0-9-]+)\)", p.read_text()))
    used = set()
    for f in (ROOT / "src" / "kkl_fdi").rglob("*.py"):
        used |= set(re.findall(r"\b(eq-[a-z0-9-]+)", f.read_text()))
    assert {"eq-system", "eq-observer", "eq-residual-i"} <= used, used      # the scan finds them
    assert used <= defined, sorted(used - defined)
    table = (ROOT / "book" / "problem.md").read_text().split("## The paper's labels and the book's", 1)[1]
    assert defined <= set(re.findall(r"\{eq\}`(eq-[a-z0-9-]+)`", table)), sorted(defined)


def test_render_touches_prose_pages_that_glue_from_a_changed_notebook(tmp_path):
    """Sphinx reads again only pages newer than its environment: a prose page that glues from a notebook
    is touched when that notebook is newer, and only then."""
    import os
    import sys
    sys.path.insert(0, str(ROOT / "workflow" / "scripts"))
    import render
    (tmp_path / "book").mkdir()
    (tmp_path / "notebooks").mkdir()
    reader = tmp_path / "book" / "theory.md"
    reader.write_text("about {glue:text}`../notebooks/05_isolation.ipynb::noise_pred:.1f`")
    other = tmp_path / "book" / "intro.md"
    other.write_text("no glue here")
    nb = tmp_path / "notebooks" / "05_isolation.ipynb"
    nb.write_text("{}")
    for p, t in ((reader, 1_000), (other, 1_000), (nb, 2_000)):
        os.utime(p, (t, t))
    assert render.touch_glue_readers(tmp_path) == ["theory.md"]
    assert reader.stat().st_mtime > nb.stat().st_mtime and other.stat().st_mtime == 1_000
    assert render.touch_glue_readers(tmp_path) == []            # now newer than the notebook: left alone


def test_the_package_imports_form_no_cycle_and_the_library_never_imports_the_book():
    """The import graph of ``kkl_fdi`` (imports inside functions included, those only for type checking and
    of a module's own parent packages left out) has no cycle, and no module outside ``kkl_fdi.book`` imports
    it: the book's plumbing depends on the library, never the other way round."""
    import ast
    sys.path.insert(0, str(ROOT / "workflow"))
    import jobs as J

    def name(p):
        parts = list(p.relative_to(J.PKG).with_suffix("").parts)
        return ".".join(parts[:-1] if parts[-1] == "__init__" else parts) or "__init__"

    def imports(m):
        tree = ast.parse(J._module_path(m).read_text())
        for node in ast.walk(tree):
            for f in ("body", "orelse"):
                if isinstance(getattr(node, f, None), list):
                    setattr(node, f, [n for n in getattr(node, f) if not (
                        isinstance(n, ast.If) and isinstance(n.test, ast.Name) and n.test.id == "TYPE_CHECKING")])
        parents = {"__init__"} | {".".join(m.split(".")[:k]) for k in range(1, m.count(".") + 1)}
        return J._imports_of(tree, m) - parents - {m}

    graph = {name(p): set() for p in J.PKG.rglob("*.py")}
    for m in graph:
        graph[m] = imports(m)
    assert {"benchmark.rules", "limit", "book.pipeline"} <= set(graph) and "benchmark" in graph["limit"]
    book = {m for m in graph if m == "book" or m.startswith("book.")}
    assert not {m: graph[m] & book for m in set(graph) - book if graph[m] & book}
    state: dict = {}

    def visit(m, path):
        state[m] = "open"
        for d in sorted(graph[m]):
            assert state.get(d) != "open", "import cycle: " + " -> ".join(path[path.index(d):] + [d])
            if d not in state:
                visit(d, path + [d])
        state[m] = "done"
    for m in sorted(graph):
        if m not in state:
            visit(m, [m])


def _render():
    import sys
    sys.path.insert(0, str(ROOT / "workflow" / "scripts"))
    import render
    return render


def test_render_folds_code_merges_the_parameters_and_drops_glue_plumbing():
    """The site shows prose first: code folded behind a toggle, the parameters cell and papermill's
    injected cell as one collapsed block, cells that only glue values for the prose removed; a cell
    that shows something stays on the page, and a cell's own display tags are kept."""
    render = _render()
    glued = {"output_type": "display_data", "data": {"application/papermill.record/text/plain": "1"},
             "metadata": {"scrapbook": {"name": "k", "mime_prefix": "application/papermill.record/"}}}
    shown = {"output_type": "execute_result", "data": {"text/plain": "3"}, "metadata": {}}
    cell = lambda src, tags=(), outputs=(): {"cell_type": "code", "source": src,  # noqa: E731
                                             "metadata": {"tags": list(tags)}, "outputs": list(outputs)}
    nb = {"cells": [{"cell_type": "markdown", "source": "# Title", "metadata": {}},
                    cell("# Parameters\nn = 1\n", ["parameters"]),
                    cell(f"# Parameters\nn = 5\nartifacts = \"{render.ROOT}/_build/a\"\n", ["injected-parameters"]),
                    cell("x = n + 1\nglue('k', x)", outputs=[glued]),
                    cell("for i in range(2):\n    glue(f'k{i}', i)\nx", outputs=[glued, shown]),
                    cell("import numpy"),
                    cell("secret()", ["remove-input"])]}
    out = render.fold_cells(nb)["cells"]
    assert len(out) == 6                                            # the injected cell merged away
    params = out[1]
    assert params["source"].index("n = 1") < params["source"].index("n = 5")
    assert 'artifacts = "_build/a"' in params["source"] and str(render.ROOT) not in params["source"]
    assert "hide-input" in params["metadata"]["tags"]
    assert params["metadata"]["mystnb"]["code_prompt_show"].startswith("How this page was run")
    assert out[2]["metadata"]["tags"] == ["remove-cell"]            # glue only, nothing shown
    assert out[3]["metadata"]["tags"] == ["hide-input"]             # glues, but shows a result
    assert out[4]["metadata"]["tags"] == ["hide-input"]
    assert out[5]["metadata"]["tags"] == ["remove-input"]           # its own tag kept


def test_a_figure_glue_shows_in_jupyterlab_and_once_on_the_page():
    """kkl_fdi.book.pages.glue displays a figure too (JupyterLab's MyST has no glue:figure, so a reader who
    runs the notebook there sees it under its code), and the render gives that displayed copy the glue
    prefix, so the page shows the figure only where it is pasted; a number stays undisplayed."""
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    from IPython.core.interactiveshell import InteractiveShell
    from IPython.utils.capture import capture_output

    from kkl_fdi.book import pages
    InteractiveShell.instance()
    fig = plt.figure()
    with capture_output() as cap:
        pages.glue("fig_x", fig)
        pages.glue("n_x", 3)
    plt.close(fig)
    shown = [o for o in cap.outputs if any(not k.startswith("application/papermill") for k in o.data)]
    assert [o.metadata["scrapbook"]["name"] for o in shown] == ["fig_x"]
    assert pages.is_figure(fig) and not pages.is_figure(3.0)
    render = _render()
    out = {"output_type": "display_data", "data": {"image/png": "AAAA", "text/plain": "<Figure>"},
           "metadata": {"scrapbook": {"name": "fig_x", "mime_prefix": ""}}}
    cell = {"cell_type": "code", "source": "glue('fig_x', fig)", "metadata": {"tags": ["hide-input"]},
            "outputs": [out]}
    render.fold_cells({"cells": [cell]})
    assert set(out["data"]) == {render.GLUE_PREFIX + "image/png", render.GLUE_PREFIX + "text/plain"}
    assert out["metadata"]["scrapbook"]["mime_prefix"] == render.GLUE_PREFIX


def test_render_writes_the_intro_figures_and_names_a_missing_one(tmp_path):
    """The intro's figures are the PNGs glued in the executed notebooks; a missing one stops the render
    naming the notebook and the key, instead of a broken image on the front page."""
    import base64
    import json

    import pytest
    render = _render()
    png = base64.b64encode(b"\x89PNG fake").decode()
    for key, name in render.GLANCE.items():
        out = {"output_type": "display_data", "data": {"application/papermill.record/image/png": png},
               "metadata": {"scrapbook": {"name": key, "mime_prefix": "application/papermill.record/"}}}
        (tmp_path / f"{name}.ipynb").write_text(json.dumps({"cells": [{"cell_type": "code", "outputs": [out]}]}))
    assert render.glance_figures(tmp_path, tmp_path / "g") == list(render.GLANCE)
    assert (tmp_path / "g" / "fig2.png").read_bytes() == b"\x89PNG fake"
    name = render.GLANCE["fig1"]
    (tmp_path / f"{name}.ipynb").write_text(json.dumps({"cells": []}))
    with pytest.raises(SystemExit, match=f"{name}.ipynb glues no figure 'fig1'"):
        render.glance_figures(tmp_path, tmp_path / "g")
    assert "_glance/fig1.png" in (ROOT / "book" / "intro.md").read_text()
