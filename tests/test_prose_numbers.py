"""No typed results in the prose: every number in the book's pages (book/*.md) and in the notebooks'
markdown cells is glued from the notebook that computes it (or read from the parameters and glued), unless
it is on the short, commented allow-list below.

What the scanner reads as a number: decimals (3.8, .5, 1e-3, 2.5e-4), integers of two or more digits
(15, 250, 1024, 4000) and digit groups split by a space (193 000). Single digits are left out: they are
sensor and state indices, small counts of the definitions (n_y = 5 sensors, 3 hidden layers) and
exponents far more often than results, and a test that flagged them would be ignored.

What it does not read (not typed results): glue roles and directives ({glue:text}`key`, {glue:figure}),
every other role ({ref}, {numref}, {eq}, {cite}, {doc}, {prf:ref}, …; the content of {math} is read),
code spans and code blocks (plain fences and {code-cell}/{code-block}), directive fence lines and their
option lines (:name:, :width:, :label:, …), label targets ``(label)=`` and equation labels ``$$ (eq-x)``,
``\\label``/``\\tag``/``\\ref``/``\\eqref``/``\\cite`` in math, URLs and link targets (the link text is read),
HTML comments, heading numbers (``# 4. Bounds``), references by number (Fig. 2, eq. (3), Prop. 1,
Lemma 1, Sec. 3, Table 1, notebook 05, issue 12, …), file names (05_isolation.ipynb, fig2_cases.yml) and
years of citations ((2023), et al. 2022). Numbers in LaTeX math are read.
"""
from __future__ import annotations

import json
import re
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]

# ----------------------------------------------------------------------------- the allow-list
#: (where, regex, why). ``where`` is a path prefix (a book page or a notebook; "" is everywhere). A match is
#: removed from the text before its numbers are read, so an entry allows a number only in the context its
#: regex spells out. What may stand here: the paper's printed values where the prose quotes the paper (or
#: the authors' code), mathematical constants and definitions, and the CLI's documented constants (checked
#: against the code by test_cli_constants_in_the_prose_are_the_codes). A value the book computes, or
#: configures in a notebook's parameters, is glued instead, so it is never added here.
ALLOW: list[tuple[str, str, str]] = [
    # --- the paper's printed values (Sec. IV), quoted as the paper's
    ("", r"4\.74", "the paper's printed r_Δ, the value the claims ledger judges against"),
    ("", r"\\mathcal\s*\{?N\}?\s*\(0,\s*0\.02\)", "the paper's noise N(0, 0.02), in its notation"),
    ("", r"paper's noise level \$\\sigma = 0\.02\$", "the paper's noise level, named as the paper's"),
    ("notebooks/02_data.ipynb", r"whether 0\.02 is a variance",
     "the paper's noise level, in the sentence that asks how to read it"),
    ("", r"\^\{10\}", "the paper's state dimension n_x = 10 as an exponent: R^10, T^10, the box [-2, 2]^10"),
    ("", r"n_x\s*=\s*10\b|n_z\s*=\s*105\b", "the paper's printed dimensions (Sec. IV-A)"),
    ("", r"\\theta_\{?10\}?|\\dots,\s*10\\\}", "the index of the last of the paper's 10 phases"),
    ("", r"\[-15,\s*-21\]|\[-21,\s*-15\]", "the paper's printed range of the eigenvalues of A"),
    ("book/theory.md", r"c = 15\b|(?:15/)?\\sqrt\{21\}",
     "the theory chapter's consequences of the paper's design: c = 15 and ||B|| = sqrt(2 n_x + 1)"),
    # --- the authors' code, quoted (notebook 01 compares it with the paper)
    ("notebooks/01_model.ipynb", r"\[-15,\s*-20\]", "the eigenvalue range of the authors' code"),
    ("notebooks/01_model.ipynb", r"K = 3,\\;\s*N = 10|K/N = 0\.3", "the coupling constants of the authors' code"),
    # --- definitions and constants
    ("", r"\b95 %", "the confidence level of the Wilson, Garwood and Poisson intervals (a definition)"),
    ("", r"\b24 h\b", "the hours of a day"),
    ("book/systems.md", r"\(0\.2,\s*0\.2,\s*5\.7\)", "Rössler's classic parameters, the definition of the system"),
    ("notebooks/90_performance.ipynb", r"[≥≤]\s*\d+",
     "the goals column: the project's performance requirements, which the measured column is judged by"),
    # --- the sources' own values, quoted with their source
    ("notebooks/09_benchmark.ipynb", r"factor 1\.2\)", "the wind-turbine benchmark's own gain factor (odgaard2013), "
     "the source the gain fault's magnitude is taken from"),
    # --- the CLI's constants, on its reference page (test_cli_constants_in_the_prose_are_the_codes)
    ("book/cli.md", r"within 0\.1 %", "records.RATE_RTOL = 1e-3: the tolerance on the mean sample spacing"),
    ("book/cli.md", r"half a sample spacing", "records.JITTER = 0.5: the tolerance on each spacing"),
    ("book/cli.md", r"1\.5 spacings", "a spacing of 1.5·dt or more is a gap (records.TimeGrid)"),
    ("book/cli.md", r"9 decimals", "records.format_rows: fixed point with DECIMALS = 9 below 1e10"),
    ("book/cli.md", r"default 20 000", "the default of --block"),
    ("book/cli.md", r"\$10\^\{12\}\$", "observer.INVALID_ABS: readings beyond it are invalid"),
    ("book/cli.md", r"status 130", "the exit status after Ctrl-C (128 + SIGINT)"),
    ("book/cli.md", r"\(default 100 readings\)", "the default of detect's --frozen (cli.FROZEN_DEFAULT)"),
    ("book/cli.md", r"\(default 100 missing readings\)", "the default of detect's --lost (cli.LOST_DEFAULT)"),
    ("book/cli.md", r"more than 5 % of the samples", "the share of samples with a missing reading over which "
     "detect warns (cli.MISSING_WARN; a single digit, which the scanner skips anyway: listed so that it is "
     "checked against the code)"),
    ("book/cli.md", r"\(default 0\.02\)", "the default of simulate's --sigma"),
]


# ----------------------------------------------------------------------------- the scanner
NUMBER = re.compile(r"(?<![\w.])(?:\d{1,3}(?:[ \u00a0\u202f\u2009]\d{3})+(?![\d.])|\d+\.\d+(?:[eE][-+]?\d+)?"
                    r"|\.\d+|\d+[eE][-+]?\d+|\d{2,})(?![\w])")

#: Directives whose body is code (or not prose): blanked whole.
CODE_DIRECTIVES = {"code-cell", "code-block", "code", "sourcecode", "literalinclude", "raw", "eval-rst",
                   "toctree", "tableofcontents", "bibliography", "include", "mermaid", "glossary"}
#: Directives whose argument is a key, a path or a target, not a title (glue:* too): their fence line is blanked.
UNTITLED = {"figure", "image", "embed", "csv-table", "literalinclude", "include"}
FENCE = re.compile(r"^(\s*)(`{3,}|~{3,}|:{3,})\s*(?:\{([\w:.-]+)\})?(.*)$")
OPTION = re.compile(r"^\s*:[\w.-]+:(\s|$)")
ROLE = re.compile(r"\{([\w:.-]+)\}(`+)(.*?)\2", re.S)
CODE_SPAN = re.compile(r"(`+)(.+?)\1", re.S)
REFERENCE = re.compile(
    r"\b(?:Figs?\.?|Figures?|[Ee]qs?\.|[Ee]quations?|Props?\.|Propositions?|Lemmas?|Secs?\.|Sections?|§|"
    r"Tables?|Thms?\.|Theorems?|Assumptions?|Asm\.|Remarks?|Rem\.|Definitions?|Def\.|Corollary|Corollaries|"
    r"Examples?|Algorithms?|Appendix|[Nn]otebooks?|nb\.?|[Cc]hapters?|Ch\.|[Ii]ssues?|PR|[Ss]teps?|[Ii]tems?|"
    r"[Cc]ases?|[Rr]ows?|[Cc]olumns?|[Pp]arts?|[Pp]ages?|pp?\.)\s*~?"
    r"\(?\d+[\w.]*\)?(?:\s*(?:–|-|,|and|or|to)\s*\(?\d+[\w.]*\)?)*")
YEAR = re.compile(r"(?:(?<=\()|(?<=et al\. )|(?<=et al\., )|(?<=, ))(?:19|20)\d\d[a-z]?(?=[),;.])")
VERSION = re.compile(r"\b(?:[Vv]ersion\s+|v)\d+(?:\.\d+)+\b")
FILE_NAME = re.compile(r"[\w./-]*\d[\w./-]*\.(?:ipynb|md|py|yml|yaml|json|npz|pt|csv|png|svg|pdf|txt)\b"
                       r"|\b\d+_\w+")
URL = re.compile(r"<?https?://[^\s)>]+>?|\bwww\.[^\s)]+")
LINK = re.compile(r"(!?\[[^\]]*\])\(([^)]*)\)")
LINK_DEF = re.compile(r"^\s*\[[^\]]+\]:\s*\S+.*$", re.M)
LABEL = re.compile(r"^\s*\([\w:.-]+\)=\s*$", re.M)
EQ_LABEL = re.compile(r"(\$\$)\s*\([\w:.-]+\)")
TEX_LABEL = re.compile(r"\\(?:label|tag|ref|eqref|cite\w*)\{[^}]*\}")
HEADING_NUMBER = re.compile(r"^(#{1,6}\s+)(\d+(?:\.\d+)*\.?)(?=\s)", re.M)
COMMENT = re.compile(r"<!--.*?-->", re.S)


def _blank(m: re.Match) -> str:
    """The match replaced by spaces, its newlines kept (line numbers stay right)."""
    return re.sub(r"[^\n]", " ", m.group(0))


def _blank_blocks(text: str) -> str:
    """Code blocks blanked whole; directive fence lines, their option lines (and a leading ``---`` option
    block) blanked; the bodies of the other directives (admonitions, proofs, math, figure captions) kept."""
    out, stack = [], []                  # stack: (fence chars, length, is_code)
    lines = text.split("\n")
    i = 0
    while i < len(lines):
        line = lines[i]
        m = FENCE.match(line)
        in_code = bool(stack) and stack[-1][2]
        if m and stack and m.group(2)[0] == stack[-1][0][0] and len(m.group(2)) >= stack[-1][1] \
                and not m.group(3) and not m.group(4).strip():
            stack.pop()                                        # a closing fence
            out.append("")
            i += 1
            continue
        if in_code:
            out.append("")
            i += 1
            continue
        if m:
            name = m.group(3)
            is_code = name is None and m.group(2)[0] != ":" or name in CODE_DIRECTIVES
            stack.append((m.group(2), len(m.group(2)), is_code))
            keep_title = name is not None and not name.startswith("glue") and name not in UNTITLED
            out.append(m.group(4) if keep_title else "")
            i += 1
            if not is_code:                                   # the options that follow the fence
                if i < len(lines) and lines[i].strip() == "---":
                    out.append("")
                    i += 1
                    while i < len(lines) and lines[i].strip() != "---":
                        out.append("")
                        i += 1
                    if i < len(lines):
                        out.append("")
                        i += 1
                while i < len(lines) and OPTION.match(lines[i]):
                    out.append("")
                    i += 1
            continue
        out.append(line)
        i += 1
    return "\n".join(out)


def _role(m: re.Match) -> str:
    """{math}`…` keeps its content (math is read); every other role is blanked (glue, ref, eq, cite, …)."""
    if m.group(1) == "math":
        return " " * (len(m.group(1)) + 2 + len(m.group(2))) + m.group(3) + " " * len(m.group(2))
    return _blank(m)


def prose(text: str, where: str = "") -> str:
    """``text`` (MyST markdown, from ``where``) with everything that is not a typed value blanked, and the
    allowed values of ``where`` blanked; its line structure is kept."""
    text = COMMENT.sub(_blank, text)
    text = _blank_blocks(text)
    text = ROLE.sub(_role, text)
    text = CODE_SPAN.sub(_blank, text)
    text = LABEL.sub(_blank, text)
    text = EQ_LABEL.sub(lambda m: m.group(1) + _blank(m)[2:], text)
    text = TEX_LABEL.sub(_blank, text)
    text = LINK_DEF.sub(_blank, text)
    text = LINK.sub(lambda m: m.group(1) + " " * (len(m.group(2)) + 2), text)
    text = URL.sub(_blank, text)
    text = FILE_NAME.sub(_blank, text)
    text = HEADING_NUMBER.sub(lambda m: m.group(1) + " " * len(m.group(2)), text)
    text = REFERENCE.sub(_blank, text)
    text = YEAR.sub(_blank, text)
    text = VERSION.sub(_blank, text)
    for scope, pattern, _why in ALLOW:
        if where.startswith(scope):
            text = re.sub(pattern, _blank, text)
    return text


def typed_numbers(text: str, where: str = "") -> list[tuple[int, str, str]]:
    """(line, number, the line as written) for every number left in the prose of ``text`` (from ``where``)."""
    raw = text.split("\n")
    found = []
    for n, line in enumerate(prose(text, where).split("\n"), start=1):
        for m in NUMBER.finditer(line):
            found.append((n, m.group(0), raw[n - 1].strip()))
    return found


# ----------------------------------------------------------------------------- the sources
def sources() -> list[tuple[str, str]]:
    """(where, markdown) for each book page and each notebook markdown cell."""
    out = [(str(p.relative_to(ROOT)), p.read_text()) for p in sorted((ROOT / "book").glob("*.md"))]
    for p in sorted((ROOT / "notebooks").glob("*.ipynb")):
        cells = json.loads(p.read_text())["cells"]
        for k, c in enumerate(cells):
            if c["cell_type"] == "markdown":
                src = c["source"] if isinstance(c["source"], str) else "".join(c["source"])
                out.append((f"{p.relative_to(ROOT)} cell {k} (id {c.get('id', '?')})", src))
    return out


def _files() -> list[str]:
    return sorted({w.split(" cell ")[0] for w, _ in sources()})


@pytest.mark.parametrize("path", _files())
def test_no_typed_numbers_in_prose(path):
    bad = [f"{where} line {n}: {num!r} in: {line}" for where, text in sources() if where.split(" cell ")[0] == path
           for n, num, line in typed_numbers(text, where)]
    assert not bad, (f"{len(bad)} number(s) typed into the prose of {path}; glue them from the notebook that "
                     "computes (or configures) them, or, for the paper's own values, add a commented entry to "
                     "ALLOW in tests/test_prose_numbers.py:\n" + "\n".join(bad))


# ----------------------------------------------------------------------------- the scanner itself
SAMPLE = r"""# 4. A page

(sec-x)=
## Sec. 3 of the paper

The delay is 0.035 s, over 4000 samples, and $c = 15$ here; {glue:text}`delay:.3f` s is glued.
See Fig. 2, eq. (3), Prop. 1, Lemma 1, Table 12, notebook 05 and `05_isolation.ipynb`, {eq}`eq-12`,
{cite}`cao2024`, {numref}`fig-12`, [the docs](https://example.org/v2.5/page) and (Smith et al. 2021).
Code `x = 12.5` is skipped and the text of the link [run 42](#x) is read.

```python
n = 1024
```

```{figure} figures/fig_10.png
:name: fig-10
:width: 80%

A caption with 2.5 in it.
```

$$
r = 3.8
$$ (eq-30)

Math {math}`\sigma = 0.07` is read; the paper's $r_\Delta = 4.74$ is allowed; 193 000 pairs.
<!-- a comment with 99 -->
"""


def test_the_scanner_reads_typed_numbers_and_skips_the_rest():
    got = [(n, num) for n, num, _ in typed_numbers(SAMPLE, "book/x.md")]
    assert got == [(6, "0.035"), (6, "4000"), (6, "15"), (9, "42"), (19, "2.5"), (23, "3.8"), (26, "0.07"),
                   (26, "193 000")]


def test_an_allow_entry_holds_only_where_it_is_scoped():
    text = "In the paper's design $c = 15$."
    assert typed_numbers(text, "book/theory.md") == []
    assert [num for _, num, _ in typed_numbers(text, "notebooks/02_data.ipynb cell 3")] == ["15"]


def test_notebook_cells_are_read_with_their_index():
    where = [w for w, _ in sources() if w.startswith("notebooks/")]
    assert where and all(re.fullmatch(r"notebooks/\S+\.ipynb cell \d+ \(id \S+\)", w) for w in where)


def test_cli_constants_in_the_prose_are_the_codes():
    """The CLI's constants that the allow-list lets book/cli.md state are the code's."""
    import inspect

    from kkl_fdi import cli, observer, records
    assert records.RATE_RTOL == 1e-3 and records.JITTER == 0.5 and records.DECIMALS == 9
    assert "1.5 * dt" in inspect.getsource(records.TimeGrid)
    assert observer.INVALID_ABS == 1e12
    ap = cli.build_parser()
    assert ap.parse_args(["detect", "x.csv"]).block == 20000
    assert ap.parse_args(["detect", "x.csv"]).frozen == cli.FROZEN_DEFAULT == 100
    assert ap.parse_args(["detect", "x.csv"]).lost == cli.LOST_DEFAULT == 100
    assert cli.MISSING_WARN == 0.05
    assert ap.parse_args(["simulate", "--case", "a", "-o", "x.csv"]).sigma == 0.02
    assert "return 130" in inspect.getsource(cli)
