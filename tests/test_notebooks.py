"""The notebooks' cell tags (the whole notebooks run through the workflow: tests/test_workflow.py)."""
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]


def test_select_cells_keeps_the_cells_of_one_kind(tmp_path):
    """The kind tags: a phase chain drops the general-system cells and vice versa; untagged cells stay."""
    import nbformat

    from kkl_fdi.book.pages import KIND_TAGS, select_cells
    src = ROOT / "notebooks" / "01_model.ipynb"   # it has cells of both kinds
    cells = nbformat.read(str(src), as_version=4).cells
    tags = [set(c.metadata.get("tags", [])) for c in cells]
    for kind, keep in KIND_TAGS.items():
        got = nbformat.read(str(select_cells(src, tmp_path / f"{kind}.ipynb", kind)), as_version=4).cells
        other = set(KIND_TAGS.values()) - {keep}
        assert len(got) == sum(1 for t in tags if not t & other)
        assert all(not other & set(c.metadata.get("tags", [])) for c in got)
        assert any(keep in c.metadata.get("tags", []) for c in got)
    with pytest.raises(ValueError, match="^kind:"):
        select_cells(src, tmp_path / "x.ipynb", "spherical")


def test_each_names_the_observers_only_when_there_are_several():
    from kkl_fdi.book.pages import each
    assert each({"paper": 0.1234}, ".2f", " rad") == "0.12 rad"
    assert each({"paper": 0.1234, "geometry": 2.0}, ".3g") == "0.123 (paper) and 2 (geometry)"
    assert each({"a": 1, "b": 2, "c": 3}, "", " %") == "1.0 % (a), 2.0 % (b) and 3.0 % (c)"


def test_observers_phrase_reads_right_for_one_observer_or_several():
    """The end of notebook 03's sentence "This page trains …" for every system."""
    from kkl_fdi.book.pages import observers_phrase
    assert observers_phrase(["geometry", "paper"], True) == (
        "two observers, geometry (a design for phase networks) and paper (the paper's recipe)")
    one = observers_phrase(["paper"], False)
    assert one.startswith("one observer, paper (the paper's recipe): the geometry-aware observer is built on")
    assert one.endswith("this system has none")
    assert observers_phrase(["paper"], True) == "one observer, paper (the paper's recipe)"


def test_no_notebook_repeats_a_heading_or_a_figure_name():
    """A notebook reads as one text in JupyterLab, whichever kind of system it runs for: the cells of the
    two kinds never repeat a heading or a figure's ``:name:`` (the text that differs is glued)."""
    import re

    import nbformat
    bad = []
    for path in sorted((ROOT / "notebooks").glob("*.ipynb")):
        md = [c.source for c in nbformat.read(str(path), as_version=4).cells if c.cell_type == "markdown"]
        lines = [ln.strip() for s in md for ln in s.splitlines()]
        heads = [ln for ln in lines if re.match(r"#+ ", ln)]
        names = [ln for ln in lines if ln.startswith(":name:")]
        bad += [f"{path.name}: {x!r} twice" for x in set(heads + names) if (heads + names).count(x) > 1]
    assert not bad, "\n".join(bad)
