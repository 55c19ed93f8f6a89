"""tools/check_site.py's static checks on tiny hand-written pages (no Chromium, no build): each passes a clean
page and fails a page with the fault it is for."""
from __future__ import annotations

import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / "tools"))
import check_site as cs  # noqa: E402

CODE = ("<div class=\"cell_input docutils container\"><div class=\"highlight-ipython3 notranslate\">"
        "<div class=\"highlight\"><pre>x = None; d = {'a': float('nan')}; print(\"/tmp/x\", {\"k\": 1})</pre>"
        "</div></div></div>")


def page(output: str = "<p>done</p>", prose: str = "<p>None of the sensors alarms.</p>", head: str = "") -> str:
    """A page laid out as Jupyter Book lays one out: the theme's navigation with its logo, then the article
    with a code cell (its input holds every repr the checks look for, which must not count) and its output."""
    return f"""<!DOCTYPE html><html><head>{head}</head><body>
<nav class="bd-header"><img src="_static/logo.png" alt="logo"/> NaN site-packages</nav>
<main><article class="bd-article"><section id="s"><h1>A page<a class="headerlink" href="#s">#</a></h1>
{prose}
<div class="cell docutils container">{CODE}
<div class="cell_output docutils container">{output}</div></div>
<p>Inline code <code class="docutils literal">{{'a': 1}} /home/u</code> and math
<span class="math notranslate nohighlight">\\(\\{{x : x = 0\\}}\\)</span>.</p>
</section></article></main></body></html>"""


def site_with(tmp_path: Path, html: str, name: str = "p.html") -> Path:
    (tmp_path / "index.html").write_text('<meta http-equiv="Refresh" content="0; url=p.html" />')
    (tmp_path / name).write_text(html)
    return tmp_path


def run(check, tmp_path, html):
    return check(site_with(tmp_path, html))


# -- raw-repr

def test_raw_repr_clean_page_passes(tmp_path):
    clean = page(output='<div class="output text_plain"><pre>threshold 0.31 s, detected at 10.0 s</pre></div>',
                 prose='<p>None of the sensors alarms; it took <span class="pasted-text">0.31</span> s.</p>')
    assert run(cs.check_raw_reprs, tmp_path, clean) == []


@pytest.mark.parametrize("output, kind", [
    ("<table><tr><td>0.1</td><td>NaN</td></tr></table>", "NaN"),
    ("<pre>detected_at None</pre>", "None"),
    ("<pre>a    1.0\nb    2.0\nName: seconds, dtype: float64</pre>", "Series footer"),
    ("<pre>dtype: int64</pre>", "dtype"),
    ("<pre>{'hurwitz': True, 'c': 0.5}</pre>", "dict/list repr"),
    ("<pre>['paper', 'geometry']</pre>", "dict/list repr"),
    ("<pre>[0.5, 1.0, 2.0, 4.0]</pre>", "number-list repr"),
    ("<pre>&lt;kkl_fdi.Detector object at 0x7f3a2b1c&gt;</pre>", "object repr"),
    ("<pre>&lt;Figure size 640x480 with 1 Axes&gt;</pre>", "object repr"),
    ('<pre>{"detected_at": 10.0, "isolated": true}</pre>', "JSON dump"),
    ("<pre>kept /tmp/build/artifacts/setup.json</pre>", "file path"),
    ("<pre>/usr/lib/python3/site-packages/torch/x.py:3: UserWarning</pre>", "file path"),
])
def test_raw_repr_in_an_output_fails(tmp_path, output, kind):
    bad = run(cs.check_raw_reprs, tmp_path, page(output=output))
    assert len(bad) == 1 and bad[0].startswith(f"p.html: {kind} ×1 (1 in output)"), bad


def test_raw_repr_in_glued_text_and_prose(tmp_path):
    html = page(prose='<p>It took <span class="pasted-text">nan</span> ms, read from /work/x.</p>'
                      '<p>The value is <span class="pasted-text">None</span>.</p>')
    bad = run(cs.check_raw_reprs, tmp_path, html)
    assert any(b.startswith("p.html: NaN ×1 (1 in glued)") for b in bad), bad
    assert any(b.startswith("p.html: None ×1 (1 in glued)") for b in bad), bad
    assert any(b.startswith("p.html: file path ×1 (1 in prose)") for b in bad), bad
    assert len(bad) == 3


def test_a_series_footer_is_one_problem(tmp_path):
    bad = run(cs.check_raw_reprs, tmp_path, page(output="<pre>x 1\nName: s, dtype: float64</pre>"))
    assert len(bad) == 1 and "Series footer" in bad[0]


# -- truncated-table

def test_full_table_passes(tmp_path):
    table = ('<div class="output text_html"><table class="dataframe"><thead><tr><th>a</th><th>b</th></tr></thead>'
             "<tbody><tr><td>1</td><td>2</td></tr><tr><td>3</td><td>4</td></tr></tbody></table></div>")
    assert run(cs.check_truncated_tables, tmp_path, page(output=table)) == []


def test_truncated_html_table_fails_once(tmp_path):
    table = ('<div class="output text_html"><table class="dataframe"><tbody><tr><td>1</td><td>2</td></tr>'
             "<tr><th>...</th><td>...</td></tr><tr><td>3</td><td>4</td></tr></tbody></table>"
             "<p>80 rows × 2 columns</p></div>")
    bad = run(cs.check_truncated_tables, tmp_path, page(output=table))
    assert len(bad) == 1 and "'...' cells" in bad[0] and "80 rows × 2 columns" in bad[0], bad
    assert 'under "A page"' in bad[0]


@pytest.mark.parametrize("text", ["     a    b\n0    1    2\n..  ...  ...\n9    3    4\n\n[80 rows x 2 columns]",
                                  "0    1.0\n1    2.0\nLength: 80, dtype: float64"])
def test_truncated_text_repr_fails(tmp_path, text):
    out = f'<div class="output text_plain"><pre>{text}</pre></div>'
    bad = run(cs.check_truncated_tables, tmp_path, page(output=out))
    assert len(bad) == 1, bad


def test_ellipsis_in_prose_is_not_a_table(tmp_path):
    assert run(cs.check_truncated_tables, tmp_path, page(prose="<p>1, 2, 3, ... and 80 rows × 2 columns.</p>")) == []


# -- figure-without-caption

FIG = ('<figure class="align-default" id="fig-a"><img alt="" src="_images/a.png" /><figcaption><p>'
       '<span class="caption-number">Fig. 1 </span><span class="caption-text">{}</span>'
       '<a class="headerlink" href="#fig-a">#</a></p></figcaption></figure>')


def test_captioned_figure_passes(tmp_path):
    # the theme's logo (outside the article) is not a figure of the page
    assert run(cs.check_figure_captions, tmp_path, page(prose=FIG.format("The residuals."))) == []


def test_bare_output_image_fails(tmp_path):
    bad = run(cs.check_figure_captions, tmp_path, page(output='<img alt="" src="_images/b.png" />'))
    assert bad == ['p.html: image b.png under "A page": not in a <figure>']


def test_figure_with_only_its_number_fails(tmp_path):
    bad = run(cs.check_figure_captions, tmp_path, page(prose=FIG.format("")))
    assert bad == ['p.html: image a.png under "A page": its <figure> has no caption text']


def test_svg_and_inline_images_count(tmp_path):
    out = '<img src="_images/c.svg"/><img src="data:image/png;base64,iVBOR"/><img src="_images/icon.ico"/>'
    bad = run(cs.check_figure_captions, tmp_path, page(output=out))
    assert len(bad) == 2 and "c.svg" in bad[0] and "inline data image" in bad[1], bad


# -- script-bytes

def scripts_site(tmp_path: Path, sizes: dict[str, int], extra_head: str = "", prose: str = "") -> Path:
    for name, n in sizes.items():
        f = tmp_path / name
        f.parent.mkdir(parents=True, exist_ok=True)
        f.write_text("x" * n)
    head = "".join(f'<script src="{name}?v=1"></script>' for name in sizes
                   if not name.startswith("_static/mathjax/input"))  # MathJax loads these itself
    return site_with(tmp_path, page(head=head + extra_head, prose=prose))


def test_script_bytes_under_the_bound_pass(tmp_path):
    site = scripts_site(tmp_path, {"_static/a.js": 1000, "_static/b.js": 500})
    assert cs.script_bytes(site, site / "p.html") == 1500
    assert cs.check_script_bytes(site, limit=2000) == []


def test_script_bytes_above_the_bound_fail(tmp_path):
    site = scripts_site(tmp_path, {"_static/a.js": 1000, "_static/b.js": 1500})
    bad = cs.check_script_bytes(site, limit=2000)
    assert len(bad) == 1 and "2,500 bytes of script in 2 files, above the bound of 2,000 bytes" in bad[0], bad
    assert cs.SCRIPT_BYTES_MAX == 4_000_000 and "4,000,000" in cs.__doc__


def test_script_bytes_count_the_mathjax_components_it_would_load(tmp_path):
    tex_chtml = ('Loader.preLoad("input/tex-base","[tex]/ams");x={autoload:(0,u.expandable)'
                 '({cancel:["cancel","bcancel"],amscd:[[],["CD"]],ams:["eqref"]})};')
    site = scripts_site(tmp_path, {"_static/mathjax/input/tex/extensions/cancel.js": 300,
                                   "_static/mathjax/input/tex/extensions/amscd.js": 200,
                                   "_static/mathjax/input/tex/extensions/ams.js": 100,
                                   "_static/mathjax/input/tex/extensions/physics.js": 50,
                                   "_static/mathjax/input/tex/extensions/color.js": 1000},
                        extra_head='<script>window.MathJax = {"loader": {"load": ["[tex]/physics"]}}</script>',
                        prose='<p><span class="math">\\(\\cancel{x} + \\eqref{e}\\)</span></p>'
                              '<div class="math">\\[\\begin{CD} A @>>> B \\end{CD}\\]</div>')
    (site / "_static/mathjax/tex-chtml.js").write_text(tex_chtml)
    tag = '<script src="_static/mathjax/tex-chtml.js"></script>'
    html = (site / "p.html").read_text().replace("</head>", tag + "</head>")
    (site / "p.html").write_text(html)
    p = cs.PageParse()
    p.feed(html)
    names = sorted(f.name for f in cs.script_files(site, site / "p.html", p))
    # cancel and amscd are autoloaded by the page's TeX, physics is in its loader.load; ams is preloaded, color unused
    assert names == ["amscd.js", "cancel.js", "physics.js", "tex-chtml.js"]


# -- display-math-overflow: the judgement on the browser's measurements

def test_display_math_problems_from_measurements():
    eq = {"tex": r"a = b", "where": "s", "content": 700, "avail": 700, "over": 0}
    results = {1400: [{"page": "/p.html", "eqs": [eq, {**eq, "content": 702, "over": 2},
                                                  {**eq, "content": 750, "over": 50}]}],
               800: None}
    bad = cs.display_math_problems(results)
    assert bad == ["p.html #s at 1400 px: 750 px wide in 700 px (+50): a = b",
                   "(all pages) at 800 px: the harness did not finish in Chromium"]


# -- wide-table

def test_wide_table_problems_from_measurements():
    results = [{"page": "/p.html", "tables": [{"head": "method", "where": "s", "over": 110},
                                             {"head": "kind", "where": "s", "over": 0}]},
               {"page": "/q.html", "error": "TypeError"}]
    assert cs.wide_table_problems(results) == [
        "p.html#s: the table headed 'method' is 110 px wider than its box at 1400 px",
        "q.html: not measured (TypeError)"]
    assert cs.wide_table_problems(None) == ["(all pages) at 1400 px: the table harness did not finish in Chromium"]


@pytest.mark.skipif(cs.chromium() is None, reason="needs Chromium")
def test_a_table_wider_than_the_column_fails_in_chromium(tmp_path):
    """A real browser: a table of 30 wide columns in a 900-px column overflows; a two-column one does not."""
    narrow = "<table><tr><th>a</th><th>b</th></tr><tr><td>1</td><td>2</td></tr></table>"
    wide = "<table><tr>" + "".join(f"<th>column_number_{i}</th>" for i in range(30)) + "</tr></table>"
    style = "<style>article{width:900px} div.box{overflow-x:auto}</style>"
    for body, n_bad in ((narrow, 0), (f'<div class="box">{wide}</div>', 1)):
        site = site_with(tmp_path, page(output=body, head=style))
        with cs.Server(site) as srv:
            bad = cs.wide_table_problems(cs.measure_tables(site, cs.chromium(), srv))
        assert len(bad) == n_bad, bad


# -- the command line

def test_only_and_exit_status(tmp_path, capsys):
    site = site_with(tmp_path, page(output="<pre>NaN</pre>"))
    assert cs.main([str(site), "--only", "truncated-table,figure-without-caption"]) == 0
    out = capsys.readouterr().out
    assert "truncated-table        |        0" in out and "raw-repr" not in out
    assert cs.main([str(site), "--only", "raw-repr"]) == 1
    out = capsys.readouterr().out
    assert "== raw-repr: 1 problem(s)" in out and "raw-repr |        1" in out
    assert cs.main([str(site), "--only", "nonsense"]) == 2
