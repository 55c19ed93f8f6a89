"""Every option that a notebook's parameters cell documents renders: notebook 11 run by hand (papermill, as a user
would) against the tiny build's artefacts, with the parts that its parameters may leave out left out. The run must
execute, and every glue key that its markdown cells use must be glued, with a number wherever the text formats one;
the parts left out say so."""
import ast
import json
import re

import pytest
from test_workflow import J, papermill

pytestmark = pytest.mark.workflow

#: {glue:text}`key:fmt` and the other glue roles, and the glue directives (```{glue} key, ```{glue:figure} key).
ROLE = re.compile(r"\{glue(?::\w+)?\}`([^`]+)`")
DIRECTIVE = re.compile(r"^\s*(?:`{3,}|:{3,})\{glue(?::\w+)?\}\s+(\S+)", re.M)
OFF = "not run in this build"


def build_parameters(repo, nb: str) -> dict:
    """The parameters the tiny build gave ``nb`` (its executed copy's injected cell), less ``artifacts``, so
    that a run by hand gets its own folder."""
    cells = json.loads((repo / J.EXECUTED / f"{nb}.ipynb").read_text())["cells"]
    src = next("".join(c["source"]) for c in cells if "injected-parameters" in c["metadata"].get("tags", []))
    params = {t.id: ast.literal_eval(node.value) for node in ast.parse(src).body if isinstance(node, ast.Assign)
              for t in node.targets}
    params.pop("artifacts", None)
    return params


def glued(nb: dict) -> dict:
    """{key: text/plain} of every value the executed notebook glued."""
    out = {}
    for c in nb["cells"]:
        for o in c.get("outputs", []):
            book = o.get("metadata", {}).get("scrapbook", {})
            if book.get("name"):
                out[book["name"]] = o.get("data", {}).get(book.get("mime_prefix", "") + "text/plain")
    return out


def referenced(nb: dict) -> dict:
    """{key: format spec or ""} of every glue key of this notebook that its markdown cells use."""
    refs = {}
    for c in nb["cells"]:
        if c["cell_type"] != "markdown":
            continue
        text = "".join(c["source"])
        for m in ROLE.finditer(text):
            key, _, fmt = m.group(1).partition(":")
            if not fmt.startswith(":"):             # "../notebooks/x.ipynb::key" is another page's
                refs[key] = refs.get(key) or fmt
        for m in DIRECTIVE.finditer(text):
            refs.setdefault(m.group(1), "")
    return refs


def check_renders(nb: dict) -> dict:
    values, refs = glued(nb), referenced(nb)
    missing = sorted(set(refs) - set(values))
    assert not missing, f"glue keys used in the text but never glued: {missing}"
    for key, fmt in refs.items():
        if fmt and fmt[-1] in "eEfFgGn%d":
            try:
                float(ast.literal_eval(values[key]) if values[key] not in ("nan", "inf", "-inf") else values[key])
            except (ValueError, SyntaxError, TypeError):
                pytest.fail(f"{key}: formatted with {fmt!r} in the text but glued as {values[key]!r}")
    return values


@pytest.mark.parametrize("option, part", [("slow_lambda_range", ("slow_range", "slow_g", "slow_sd", "slow_ep",
                                                                 "slow_faster", "slow_vs_fast")),
                                          ("ceiling_label", ("ceil_best_kkl", "ceil_records", "ceil_within",
                                                             "ceil_beyond"))])
def test_limit_page_renders_with_a_part_left_out(tiny_book, tmp_path, option, part):
    params = {**build_parameters(tiny_book, "11_limit"), option: None}
    nb = papermill(tiny_book, "11_limit", tmp_path / "11.ipynb", **params)
    values = check_renders(nb)
    for key in part:
        assert ast.literal_eval(values[key]) == OFF, f"{key}: {values[key]!r}"


def test_the_limit_page_of_the_build_glues_every_key_it_uses(tiny_book):
    check_renders(json.loads((tiny_book / J.EXECUTED / "11_limit.ipynb").read_text()))
