"""Check the built site: its links, and what a reader sees (in a real browser, headless Chromium, and in the HTML).

    python tools/check_site.py [_build/html] [--only NAME[,NAME]] [--all]

Checks, each reported by name with its number of problems and a list of them (page and a short excerpt):

* ``internal-links``: every internal link (href/src to a local file) of every page resolves;
* ``browser-pages``: the home page and a fault-case page load in Chromium, show their figures as images
  (loaded, with a non-zero natural size) and have their math typeset by MathJax (no raw TeX left);
* ``display-math-overflow``: no display equation (MathJax CHTML ``mjx-container[display="true"]``) is wider
  than its box, at a window of 1400 and of 800 px. Measured in Chromium after MathJax has typeset: a harness
  page loads every page with display math in a same-origin iframe of that width (one Chromium per width),
  waits for ``MathJax.startup.promise`` and the fonts, and compares each equation's width to its parent's
  content width and to the right edge of the text column, with 2 px of tolerance. An equation that only fits
  by scrolling counts as overflowing. (The same run reports, for the record, the bytes of .js each page loaded);
* ``wide-table``: no table of a page's article is wider than its box at a window of 1400 px (measured in
  Chromium, every page in a same-origin iframe, 2 px of tolerance): a table that only fits by scrolling
  hides its right-hand columns from a reader, who sees them clipped at the column's edge;
* ``truncated-table``: no cell output shows a table truncated by pandas (``...`` rows or cells, an
  "N rows × M columns" footer, ``[N rows x M columns]``, ``Length: N``);
* ``raw-repr``: no raw Python repr in the results (cell outputs and glued text) or the prose: ``NaN``,
  ``None`` (outputs and glued text only: in prose it is an English word), a Series' ``Name: … dtype: …``
  footer, ``dtype:``, dict/list/array reprs, ``<… object at 0x…>``, JSON dumps, absolute file-system paths
  (``/tmp/``, ``/work/``, ``/home/``, ``/root/``, ``site-packages``). Code inputs, code literals of the prose
  and math are not looked at; one problem per page and kind of repr, with how many times it occurs;
* ``figure-without-caption``: every figure image of a page (an ``<img>`` of a PNG/SVG/JPEG in its article,
  so not the theme's logo) is inside a ``<figure>`` with a non-empty ``<figcaption>`` (its text less the
  "Fig. N" number);
* ``script-bytes``: the bytes of script a page loads, the sizes of its local ``<script src>`` files plus the
  MathJax components it would make MathJax load (a ``loader.load`` of its MathJax configuration, a
  ``\\require``, or a macro that the TeX input autoloads from an extension), stay under SCRIPT_BYTES_MAX
  = 4,000,000 bytes. When this bound was set a page loaded at most 2,943,189 bytes (1,160,989 of them
  MathJax's one file, tex-chtml.js), so it leaves a third of headroom; before MathJax was loaded from that
  one file, a page loaded an estimated 21.4 MB (the 69 .js files of _static/mathjax, 19.6 MB, plus the
  page's other scripts).

The static checks (the last four) parse the HTML with html.parser; the browser ones need Chromium. Exits 1
when any check finds a problem, 2 when there is no built site.
"""
from __future__ import annotations

import argparse
import bisect
import functools
import html
import http.server
import json
import re
import shutil
import subprocess
import sys
import tempfile
import threading
import time
from html.parser import HTMLParser
from pathlib import Path
from urllib.parse import unquote, urlparse

FLAGS = ["--headless", "--no-sandbox", "--disable-gpu", "--no-first-run", "--disable-background-networking",
         "--disable-component-update", "--disable-sync", "--disable-quic"]
PAGES = ["book/intro.html", "notebooks/06_case_a.html", "notebooks/07_fig2.html"]
WIDTHS = (1400, 800)
TOLERANCE_PX = 2
SCRIPT_BYTES_MAX = 4_000_000  # bytes of script per page; 2,943,189 when set (see the docstring)
CHECKS = ("internal-links", "browser-pages", "display-math-overflow", "wide-table", "truncated-table", "raw-repr",
          "figure-without-caption", "script-bytes")
BROWSER_CHECKS = ("browser-pages", "display-math-overflow", "wide-table")
TABLE_WIDTH = 1400   # the window of the wide-table check (px)
LIST_MAX = 25  # problems listed per check unless --all


class Links(HTMLParser):
    def __init__(self):
        super().__init__()
        self.links = []

    def handle_starttag(self, tag, attrs):
        for k, v in attrs:
            if k in ("href", "src") and v:
                self.links.append(v)


def site_pages(site: Path) -> list[Path]:
    """The site's HTML pages, not the theme's templates nor the copied sources."""
    return sorted(p for p in site.rglob("*.html") if "_static" not in p.parts and "_sources" not in p.parts)


def broken_links(site: Path) -> list[str]:
    bad = []
    for page in site_pages(site):
        p = Links()
        p.feed(page.read_text(errors="replace"))
        for link in p.links:
            u = urlparse(link)
            if u.scheme or link.startswith(("#", "mailto:", "//", "data:", "javascript:")):
                continue
            target = (page.parent / unquote(u.path)).resolve() if u.path else page
            if u.path and not target.exists():
                bad.append(f"{page.relative_to(site)}: broken link {link}")
    return bad


# ---------------------------------------------------------------------------------------------------------
# static checks: one parse of each page

VOID = {"area", "base", "br", "col", "embed", "hr", "img", "input", "link", "meta", "source", "track", "wbr"}
BLOCK = {"p", "div", "td", "th", "tr", "li", "br", "pre", "table", "h1", "h2", "h3", "h4", "h5", "h6",
         "section", "figure", "figcaption", "dt", "dd", "blockquote", "details", "summary", "caption", "ul",
         "ol", "dl", "thead", "tbody", "hr", "img"}
SKIP_TAGS = {"script", "style", "nav", "header", "footer", "button", "svg", "template", "noscript", "head",
             "title", "select", "textarea", "summary"}  # summary: "Show code cell source" of the toggles
IMAGE_RE = re.compile(r"(\.(png|svg|jpe?g|gif|webp)$)|^data:image/(png|svg|jpe?g|gif|webp)", re.I)


class PageParse(HTMLParser):
    """What the static checks need from a page, in one pass.

    text/spans: the text a reader sees in the article (block elements separated by newlines), with, for each
    run of it, its kind -- "output" (a cell output), "glued" (glued text) or "prose" -- and the block it
    belongs to (one id per cell output or glued value). Code inputs, code of the prose, math, the theme's
    navigation and scripts are left out. Also: the article's tables, its images and their figures, the
    page's scripts, its math source."""

    def __init__(self):
        super().__init__(convert_charrefs=True)
        self.stack: list[tuple[str, tuple[str, ...]]] = []
        self.n = {k: 0 for k in ("article", "output", "glued", "input", "code", "math", "skip", "caption_skip")}
        self.blocks: list[int] = []  # open output/glued blocks, innermost last
        self.next_block = 1
        self.parts: list[str] = []
        self.length = 0
        self.spans: list[tuple[int, int, str, int]] = []  # (start, end, kind, block)
        self.heading = ""
        self.headings: list[tuple[int, str]] = []  # (text position, heading) of the article's headings
        self._heading: list[str] | None = None
        self.tables: list[dict] = []
        self._cell: list[str] | None = None
        self.figures: list[dict] = []  # open <figure>s
        self.images: list[dict] = []  # {src, alt, heading, figure: bool, caption: str}
        self.scripts: list[str] = []
        self.inline_scripts: list[str] = []
        self._script: list[str] | None = None
        self.tex: list[str] = []

    # -- helpers
    def _kind(self) -> str | None:
        n = self.n
        if not n["article"] or n["skip"] or n["input"] or n["math"]:
            return None
        if n["output"]:
            return "output"
        if n["glued"]:
            return "glued"
        return None if n["code"] else "prose"

    def _emit(self, s: str, kind: str | None):
        if not s or (kind is None and s != "\n"):
            return  # text that is not looked at (code, math, the theme) is left out, excerpts too
        start = self.length
        self.parts.append(s)
        self.length += len(s)
        if kind is None:
            return
        block = self.blocks[-1] if self.blocks and kind != "prose" else 0
        if self.spans and self.spans[-1][1] == start and self.spans[-1][2:] == (kind, block):
            self.spans[-1] = (self.spans[-1][0], self.length, kind, block)
        else:
            self.spans.append((start, self.length, kind, block))

    def _flags(self, tag: str, cls: tuple[str, ...]) -> tuple[str, ...]:
        f = []
        if tag == "article" and "bd-article" in cls:
            f.append("article")
        if tag in SKIP_TAGS or (tag == "a" and "headerlink" in cls):
            f.append("skip")
        if "cell_output" in cls or (tag == "div" and "output" in cls):
            f.append("output")
        if "pasted-text" in cls or "pasted-inline" in cls:
            f.append("glued")
        if "cell_input" in cls:
            f.append("input")
        if tag in ("pre", "code", "kbd", "samp") or any(c.startswith("highlight") for c in cls):
            f.append("code")
        if "math" in cls or tag.startswith("mjx-"):
            f.append("math")
        if tag == "span" and "caption-number" in cls:
            f.append("caption_skip")
        return tuple(f)

    # -- parser callbacks
    def handle_starttag(self, tag, attrs):
        a = dict(attrs)
        cls = tuple((a.get("class") or "").split())
        if tag == "script":
            if a.get("src"):
                self.scripts.append(a["src"])
            else:
                self._script = []
        flags = self._flags(tag, cls)
        if tag in BLOCK:
            self._emit("\n", None)
        if self.n["article"] or "article" in flags:
            if tag in ("h1", "h2", "h3", "h4", "h5", "h6"):
                self._heading = []
            elif tag == "table" and (self._kind() in ("output", "glued") or "dataframe" in cls):
                self.tables.append({"block": self.blocks[-1] if self.blocks else 0, "cells": [],
                                    "heading": self.heading})
            elif tag in ("td", "th") and self.tables:
                self._cell = []
            elif tag == "figure":
                self.figures.append({"caption": [], "in_caption": 0, "images": []})
            elif tag == "figcaption" and self.figures:
                self.figures[-1]["in_caption"] += 1
            elif tag == "img":
                src = a.get("src") or ""
                if IMAGE_RE.search(urlparse(src).path if not src.startswith("data:") else src[:20]) \
                        and "logo" not in src and "logo" not in cls:
                    img = {"src": src, "alt": a.get("alt") or "", "heading": self.heading,
                           "figure": bool(self.figures)}
                    (self.figures[-1]["images"] if self.figures else self.images).append(img)
        if tag in VOID:
            return
        self.stack.append((tag, flags))
        for f in flags:
            self.n[f] += 1
        if "output" in flags or "glued" in flags:
            self.blocks.append(self.next_block)
            self.next_block += 1

    def handle_startendtag(self, tag, attrs):
        self.handle_starttag(tag, attrs)
        if tag not in VOID:
            self.handle_endtag(tag)

    def handle_endtag(self, tag):
        if tag not in {t for t, _ in self.stack}:
            return
        while self.stack:
            t, flags = self.stack.pop()
            self._close(t, flags)
            if t == tag:
                break

    def _close(self, tag, flags):
        if tag == "script" and self._script is not None:
            self.inline_scripts.append("".join(self._script))
            self._script = None
        if tag in ("h1", "h2", "h3", "h4", "h5", "h6") and self._heading is not None:
            self.heading = " ".join("".join(self._heading).split())
            self.headings.append((self.length, self.heading))
            self._heading = None
        if tag in ("td", "th") and self._cell is not None and self.tables:
            self.tables[-1]["cells"].append(" ".join("".join(self._cell).split()))
            self._cell = None
        if tag == "table" and self.tables:
            self.tables[-1]["end"] = self.length
        if tag == "figcaption" and self.figures:
            self.figures[-1]["in_caption"] -= 1
        if tag == "figure" and self.figures:
            fig = self.figures.pop()
            caption = " ".join("".join(fig["caption"]).split())
            for img in fig["images"]:
                img["caption"] = caption
                (self.figures[-1]["images"] if self.figures else self.images).append(img)
        if tag in BLOCK:
            self._emit("\n", None)
        for f in flags:
            self.n[f] -= 1
        if "output" in flags or "glued" in flags:
            self.blocks.pop()

    def handle_data(self, data):
        if self._script is not None:
            self._script.append(data)
            return
        if self.n["math"] and self.n["article"]:
            self.tex.append(data)
        if self._heading is not None and not self.n["skip"]:
            self._heading.append(data)
        if self._cell is not None:
            self._cell.append(data)
        if self.figures and self.figures[-1]["in_caption"] and not self.n["skip"] and not self.n["caption_skip"]:
            self.figures[-1]["caption"].append(data)
        self._emit(data, self._kind())

    # -- results
    @functools.cached_property
    def text(self) -> str:
        return "".join(self.parts)

    def span_at(self, pos: int) -> tuple[int, int, str, int] | None:
        i = bisect.bisect_right([s[0] for s in self.spans], pos) - 1
        if i >= 0 and self.spans[i][0] <= pos < self.spans[i][1]:
            return self.spans[i]
        return None

    def heading_at(self, pos: int) -> str:
        """The heading of the section a text position is in (the last heading before it)."""
        i = bisect.bisect_right([h[0] for h in self.headings], pos) - 1
        return self.headings[i][1] if i >= 0 else ""

    def excerpt(self, start: int, end: int, width: int = 40) -> str:
        s = self.text[max(0, start - width):end + width]
        s = " ".join(s.split())
        return s if len(s) <= 2 * width + 60 else s[:2 * width + 57] + "..."


def parse_page(path: Path) -> PageParse:
    st = path.stat()
    return _parse_page(path, st.st_mtime_ns, st.st_size)


@functools.cache
def _parse_page(path: Path, mtime_ns: int, size: int) -> PageParse:
    p = PageParse()
    p.feed(path.read_text(errors="replace"))
    p.close()
    return p


TRUNC_TEXT = re.compile(r"\b\d+ rows × \d+ columns\b|\[\d+ rows x \d+ columns\]|\bLength: \d+, dtype\b"
                        r"|^[ \t]*\.\.(?:[ \t]+\.\.\.)+[ \t]*$", re.M)
ELLIPSIS = {"...", "…"}


def truncated_tables_in(p: PageParse) -> list[str]:
    """Truncation marks of pandas in the page's cell outputs and glued values, one problem per output."""
    found: dict[int, list[str]] = {}
    heading: dict[int, str] = {}
    for t in p.tables:
        if any(c in ELLIPSIS for c in t["cells"]):
            n_ell = sum(c in ELLIPSIS for c in t["cells"])
            key = t["block"] or -len(found) - 1
            found.setdefault(key, []).append(f"HTML table with {n_ell} '...' cells")
            heading.setdefault(key, t["heading"])
    for m in TRUNC_TEXT.finditer(p.text):
        sp = p.span_at(m.start()) or p.span_at(m.start() + len(m.group(0).lstrip()))
        if not sp or sp[2] == "prose":
            continue
        mark = " ".join(m.group(0).split())
        found.setdefault(sp[3], []).append(f"'{mark}'" if not mark.startswith("..") else "a '...' row")
        heading.setdefault(sp[3], p.heading_at(m.start()))
    out = []
    for key, marks in found.items():
        marks = list(dict.fromkeys(marks))
        where = f' under "{heading[key][:60]}"' if heading.get(key) else ""
        out.append(f"{'; '.join(marks)}{where}")
    return out


RAW_REPR = [  # (name, pattern, kinds of text it is looked for in)
    ("NaN", re.compile(r"\b(?:NaN|nan)\b"), ("output", "glued", "prose")),
    ("None", re.compile(r"\bNone\b"), ("output", "glued")),
    ("Series footer", re.compile(r"\bName: [^\n]{0,80}?dtype: ?\w+"), ("output", "glued", "prose")),
    ("dtype", re.compile(r"\bdtype[:=] ?'?\w+"), ("output", "glued", "prose")),
    ("dict/list repr", re.compile(r"\{\s*'[^'\n]{0,60}'\s*:|\[\s*'[^'\n]{0,60}'\s*[,\]]|\b(?:array|tensor)\(\[?"
                                  r"|\bnp\.(?:float|int|bool|str)\w*\("), ("output", "glued", "prose")),
    ("number-list repr", re.compile(r"\[-?\d[\d.e+-]*(?:, -?\d[\d.e+-]*){2,}\]"), ("output", "glued")),
    ("object repr", re.compile(r"<[\w.]+ object at 0x[0-9a-fA-F]+>|<Figure size [^>\n]*>|<Axes[:\s][^>\n]*>"
                               r"|<matplotlib\.[^>\n]*>"), ("output", "glued", "prose")),
    ("JSON dump", re.compile(r"\{\s*\"[^\"\n]{0,60}\"\s*:|\[\s*\{\s*\""), ("output", "glued", "prose")),
    ("file path", re.compile(r"(?<![\w.~-])/(?:tmp|work|home|root)/|site-packages"), ("output", "glued", "prose")),
]


def raw_reprs_in(p: PageParse) -> list[str]:
    """One problem per kind of raw repr found in the page's results or prose: how often, and where first."""
    out = []
    claimed: list[tuple[int, int]] = []  # a Series footer's dtype is not a second problem
    for name, rx, kinds in RAW_REPR:
        hits = []
        for m in rx.finditer(p.text):
            sp = p.span_at(m.start())
            if not sp or sp[2] not in kinds or any(a <= m.start() < b for a, b in claimed):
                continue
            hits.append((m, sp[2]))
        if name == "Series footer":
            claimed += [(m.start(), m.end()) for m, _ in hits]
        if hits:
            counts = {k: sum(1 for _, kk in hits if kk == k) for k in kinds}
            where = ", ".join(f"{c} in {k}" for k, c in counts.items() if c)
            m = hits[0][0]
            sec = p.heading_at(m.start())
            sec = f' under "{sec[:50]}"' if sec else ""
            out.append(f"{name} ×{len(hits)} ({where}), first{sec}: \"{p.excerpt(m.start(), m.end())}\"")
    return out


def figures_without_caption_in(p: PageParse) -> list[str]:
    out = []
    for img in p.images:
        name = Path(urlparse(img["src"]).path).name if not img["src"].startswith("data:") else "inline data image"
        name = name if len(name) < 30 else name[:12] + "…" + name[-8:]
        where = f' under "{img["heading"][:60]}"' if img["heading"] else ""
        if not img["figure"]:
            out.append(f"image {name}{where}: not in a <figure>")
        elif not re.search(r"\w", img.get("caption", "")):
            out.append(f"image {name}{where}: its <figure> has no caption text")
    return out


@functools.cache
def mathjax_autoload(js: Path) -> tuple[dict[str, tuple[set[str], set[str]]], set[str]]:
    """The TeX input's autoload table of a MathJax combined component (extension -> macros, environments)
    and the components it preloads, read from the file; empty when it has none."""
    s = js.read_text(errors="replace")
    table: dict[str, tuple[set[str], set[str]]] = {}
    m = re.search(r"autoload:\(0,\w+\.expandable\)\((\{[^{}]*\})\)", s)
    if m:
        try:
            raw = json.loads(re.sub(r"([{,])\s*(\w+)\s*:", r'\1"\2":', m.group(1)))
            for ext, v in raw.items():
                if v and isinstance(v[0], list):
                    table[ext] = (set(v[0]), set(v[1]) if len(v) > 1 else set())
                else:
                    table[ext] = (set(v), set())
        except (json.JSONDecodeError, IndexError, TypeError):
            table = {}
    pre = set()
    for m in re.finditer(r"Loader\.preLoad\(([^)]*)\)", s):
        pre |= set(re.findall(r'"([^"]+)"', m.group(1)))
    return table, pre


def mathjax_component_file(root: Path, name: str) -> Path:
    for prefix, sub in (("[tex]/", "input/tex/extensions/"), ("[mml]/", "input/mml/extensions/")):
        if name.startswith(prefix):
            name = sub + name[len(prefix):]
    return root / (name + ".js")


def script_files(site: Path, page: Path, p: PageParse) -> dict[Path, str]:
    """The local script files a page loads: its <script src>s, and the MathJax components it would load
    (its configuration's loader.load, \\require{...} and autoloaded extensions of its TeX)."""
    files: dict[Path, str] = {}
    for src in p.scripts:
        u = urlparse(src)
        if u.scheme or src.startswith("//"):
            continue
        f = (page.parent / unquote(u.path)).resolve()
        if f.is_file():
            files[f] = src
    mj = [f for f in files if f.parent.name == "mathjax" or "mathjax" in f.parts]
    if not mj:
        return files
    root = next((f.parent for f in mj if re.match(r"(tex|mml)-.*\.js$|startup\.js$|loader\.js$", f.name)),
                mj[0].parent)
    wanted: set[str] = set()
    for s in p.inline_scripts:
        m = re.search(r"MathJax\s*=\s*(\{.*\})", s, re.S)
        if m:
            try:
                conf = json.loads(m.group(1))
            except json.JSONDecodeError:
                conf = {}
            wanted |= set((conf.get("loader") or {}).get("load") or [])
    tex = "".join(p.tex)
    wanted |= {f"[tex]/{x.strip()}" for r in re.findall(r"\\require\{([^}]*)\}", tex) for x in r.split(",")}
    macros = set(re.findall(r"\\([A-Za-z]+)", tex))
    envs = set(re.findall(r"\\begin\{([A-Za-z*]+)\}", tex))
    for f in mj:
        table, pre = mathjax_autoload(f)
        for ext, (mac, env) in table.items():
            if f"[tex]/{ext}" not in pre and (mac & macros or env & envs):
                wanted.add(f"[tex]/{ext}")
    for name in sorted(wanted):
        f = mathjax_component_file(root, name).resolve()
        if f.is_file():
            files.setdefault(f, f"MathJax component {name}")
    return files


def script_bytes(site: Path, page: Path) -> int:
    return sum(f.stat().st_size for f in script_files(site, page, parse_page(page)))


def script_bytes_problems(site: Path, page: Path, limit: int = SCRIPT_BYTES_MAX) -> list[str]:
    files = script_files(site, page, parse_page(page))
    total = sum(f.stat().st_size for f in files)
    if total <= limit:
        return []
    big = sorted(files, key=lambda f: -f.stat().st_size)[:3]
    largest = ", ".join(f"{f.relative_to(site) if f.is_relative_to(site.resolve()) else f.name} "
                        f"{f.stat().st_size:,}" for f in big)
    return [f"{total:,} bytes of script in {len(files)} files, above the bound of {limit:,} bytes "
            f"(largest: {largest})"]


def static_check(site: Path, fn) -> list[str]:
    bad = []
    for page in site_pages(site):
        rel = page.relative_to(site)
        bad += [f"{rel}: {x}" for x in fn(parse_page(page))]
    return bad


def check_truncated_tables(site: Path) -> list[str]:
    return static_check(site, truncated_tables_in)


def check_raw_reprs(site: Path) -> list[str]:
    return static_check(site, raw_reprs_in)


def check_figure_captions(site: Path) -> list[str]:
    return static_check(site, figures_without_caption_in)


def check_script_bytes(site: Path, limit: int = SCRIPT_BYTES_MAX) -> list[str]:
    bad, sizes = [], {}
    for page in site_pages(site):
        sizes[page.relative_to(site)] = script_bytes(site, page)
        bad += [f"{page.relative_to(site)}: {x}" for x in script_bytes_problems(site, page, limit)]
    if sizes:
        top = max(sizes, key=sizes.get)
        print(f"[site]   script bytes per page: at most {sizes[top]:,} ({top}), bound {limit:,}")
    return bad


# ---------------------------------------------------------------------------------------------------------
# browser checks

def chromium() -> str | None:
    for name in ("chromium", "chromium-browser", "google-chrome"):
        if shutil.which(name):
            return shutil.which(name)
    return None


def dump_dom(browser: str, url: str) -> str:
    with tempfile.TemporaryDirectory() as prof:
        out = subprocess.run([browser, *FLAGS, f"--user-data-dir={prof}", "--virtual-time-budget=20000",
                              "--run-all-compositor-stages-before-draw", "--dump-dom", url],
                             capture_output=True, text=True, timeout=120)
    return out.stdout


class Server:
    """The site over http on a free local port, plus pages of the checker's own under /__check__/."""

    def __init__(self, site: Path):
        extra: dict[str, bytes] = {}
        self.extra = extra

        class Handler(http.server.SimpleHTTPRequestHandler):
            def log_message(self, *args):
                pass

            def do_GET(self):
                body = extra.get(self.path.split("?")[0])
                if body is None:
                    return super().do_GET()
                self.send_response(200)
                self.send_header("Content-Type", "text/html; charset=utf-8")
                self.send_header("Content-Length", str(len(body)))
                self.end_headers()
                self.wfile.write(body)

        self.srv = http.server.ThreadingHTTPServer(("127.0.0.1", 0), functools.partial(Handler, directory=str(site)))
        self.url = f"http://127.0.0.1:{self.srv.server_port}"

    def __enter__(self):
        threading.Thread(target=self.srv.serve_forever, daemon=True).start()
        return self

    def __exit__(self, *exc):
        self.srv.shutdown()
        self.srv.server_close()


def wide_figures_styled(site: Path, dom: str) -> bool:
    """Whether a stylesheet the page links has a rule for figure.full-width (the theme's own rule reaches
    only div.full-width, so a wide figure would stay in the text column)."""
    for href in re.findall(r'<link[^>]+href="([^"]+\.css)[^"]*"', dom):
        path = site / "_static" / Path(urlparse(href).path).name
        if path.exists() and re.search(r"figure\.full-width\s*\{", path.read_text(errors="replace")):
            return True
    return False


def check_pages(site: Path, browser: str, srv: Server) -> list[str]:
    bad = []
    for page in PAGES:
        if not (site / page).exists():
            bad.append(f"{page}: missing from the site")
            continue
        dom = dump_dom(browser, f"{srv.url}/{page}")
        if "<body" not in dom:
            bad.append(f"{page}: did not load in Chromium")
            continue
        n_math = len(re.findall(r"<mjx-container", dom))
        raw = re.findall(r'class="math[^"]*"[^>]*>\s*\\\(', dom)
        if n_math == 0:
            bad.append(f"{page}: no math typeset by MathJax")
        if raw:
            bad.append(f"{page}: {len(raw)} math elements left as raw TeX")
        imgs = re.findall(r"<img[^>]+src=\"([^\"]+)\"", dom)
        figs = [s for s in imgs if s.endswith((".png", ".svg", ".jpg")) and "logo" not in s]
        if page.startswith("notebooks/") and not figs:
            bad.append(f"{page}: no figure images")
        for s in figs:
            path = (site / Path(page).parent / s).resolve()
            if not path.exists() or path.stat().st_size == 0:
                bad.append(f"{page}: image {s} missing or empty")
        if re.search(r'<figure[^>]+class="[^"]*full-width', dom) and not wide_figures_styled(site, dom):
            bad.append(f"{page}: a full-width figure, but no stylesheet of the page widens figure.full-width")
        print(f"[site]   {page}: {n_math} typeset math elements, {len(figs)} figures")
    return bad


#: A harness page (:func:`harness_page`): it loads each page of PAGES in a same-origin iframe W px wide,
#: calls ``measure(page, f)`` on it (``f``: the iframe), and writes the results as JSON into #result.
HARNESS_FRAME = r"""<!doctype html><html><head><meta charset="utf-8"><title>__TITLE__</title></head><body>
<pre id="result">pending</pre><script>
const PAGES = __PAGES__, W = __WIDTH__;
async function load(page) {
  const f = document.createElement('iframe');
  f.style.cssText = `width:${W}px;height:900px;border:0;display:block`;
  document.body.appendChild(f);
  await new Promise(r => { f.onload = r; f.src = page; });
  return f;
}
__MEASURE__
(async () => {
  const out = [];
  for (const p of PAGES) {
    try { const f = await load(p); out.push(await measure(p, f)); f.remove(); }
    catch (e) { out.push({page: p, error: String(e)}); }
  }
  document.getElementById('result').textContent = JSON.stringify(out);
})();
</script></body></html>"""


def harness_page(title: str, measure_js: str, pages: list[str], width: int) -> bytes:
    """The harness page (:data:`HARNESS_FRAME`) with its ``measure`` function, pages and width."""
    return (HARNESS_FRAME.replace("__TITLE__", title).replace("__MEASURE__", measure_js)
            .replace("__PAGES__", json.dumps(pages)).replace("__WIDTH__", str(width)).encode())


def harness_chromium(browser: str, srv: Server, path: str, width: int, profile) -> subprocess.Popen:
    """A headless Chromium that runs the harness page at ``path`` in a window ``width`` px wide."""
    return subprocess.Popen([browser, *FLAGS, f"--user-data-dir={profile}", f"--window-size={width + 40},1000",
                             "--virtual-time-budget=300000", "--dump-dom", srv.url + path],
                            stdout=subprocess.PIPE, stderr=subprocess.DEVNULL, text=True)


def harness_result(proc: subprocess.Popen, timeout: float) -> list | None:
    """The JSON the harness wrote into #result, or None when it did not finish within ``timeout`` s."""
    try:
        dom, _ = proc.communicate(timeout=timeout)
    except subprocess.TimeoutExpired:
        proc.kill()
        dom, _ = proc.communicate()
    m = re.search(r'<pre id="result">(.*?)</pre>', dom or "", re.S)
    try:
        return json.loads(html.unescape(m.group(1))) if m else None
    except json.JSONDecodeError:
        return None


MATH_MEASURE = r"""async function measure(page, f) {
  const w = f.contentWindow, d = w.document, res = {page, eqs: [], js: []};
  if (w.MathJax && w.MathJax.startup && w.MathJax.startup.promise) {
    try { await w.MathJax.startup.promise; } catch (e) { res.error = 'MathJax: ' + e; }
  } else res.error = 'no MathJax on the page';
  try { await d.fonts.ready; } catch (e) {}
  const tex = new Map();
  try { for (const m of w.MathJax.startup.document.math) tex.set(m.typesetRoot, m.math); } catch (e) {}
  const col = d.querySelector('article.bd-article') || d.querySelector('main') || d.body;
  const cr = col.getBoundingClientRect(), ccs = w.getComputedStyle(col);
  const colRight = Math.min(cr.right - parseFloat(ccs.paddingRight), d.documentElement.clientWidth);
  for (const c of d.querySelectorAll('mjx-container[display="true"]')) {
    const par = c.parentElement, cs = w.getComputedStyle(par), pr = par.getBoundingClientRect();
    const avail = par.clientWidth - parseFloat(cs.paddingLeft) - parseFloat(cs.paddingRight);
    const m = c.querySelector('mjx-math');
    const content = Math.max(c.scrollWidth, m ? m.scrollWidth : 0, m ? m.getBoundingClientRect().width : 0);
    const left = pr.left + par.clientLeft + parseFloat(cs.paddingLeft);
    let sec = par.closest('section[id]');  // the section, not a proof's inner section (id proof-content)
    while (sec && /^proof/.test(sec.id)) sec = sec.parentElement.closest('section[id]');
    if (par.id && par.id.startsWith('equation-') || !sec) sec = par;
    res.eqs.push({tex: (tex.get(c) || c.textContent || '').trim().slice(0, 300), where: sec.id || '',
                  content: Math.round(content), avail: Math.round(avail),
                  over: Math.round(Math.max(content - avail, left + content - colRight))});
  }
  for (const e of w.performance.getEntriesByType('resource'))
    if (/\.js(\?|$)/.test(e.name)) res.js.push([e.name.replace(location.origin, ''), e.decodedBodySize]);
  return res;
}"""


TABLE_MEASURE = r"""async function measure(page, f) {
  const d = f.contentWindow.document, res = {page, tables: []};
  try { await d.fonts.ready; } catch (e) {}
  const col = d.querySelector('article.bd-article') || d.querySelector('main') || d.body;
  const right = col.getBoundingClientRect().right;
  for (const t of col.querySelectorAll('table')) {
    const box = t.parentElement, sec = t.closest('section[id]');
    const head = (t.querySelector('th') || t.querySelector('td') || t).textContent.trim().slice(0, 80);
    res.tables.push({head, where: sec ? sec.id : '', over: Math.round(Math.max(t.scrollWidth - box.clientWidth,
                     t.getBoundingClientRect().right - right))});
  }
  return res;
}"""


def measure_tables(site: Path, browser: str, srv: Server, width: int = TABLE_WIDTH) -> list[dict] | None:
    """How far each table of every page reaches past its box at a window of ``width`` px, measured in one
    Chromium that loads the pages one after the other in an iframe; None when the harness did not finish."""
    pages = [f"/{p.relative_to(site).as_posix()}" for p in site_pages(site)]
    path = "/__check__/tables.html"
    srv.extra[path] = harness_page("table widths", TABLE_MEASURE, pages, width)
    with tempfile.TemporaryDirectory() as prof:
        return harness_result(harness_chromium(browser, srv, path, width, prof), timeout=300)


def wide_table_problems(results: list[dict] | None, width: int = TABLE_WIDTH, tol: int = TOLERANCE_PX) -> list[str]:
    """One problem per table wider than its box by more than ``tol`` px (page, section, its first header
    and by how much), per page the harness could not load, or one when the harness did not finish."""
    if results is None:
        return [f"(all pages) at {width} px: the table harness did not finish in Chromium"]
    bad = []
    for r in results:
        page = r["page"].lstrip("/")
        if "error" in r:
            bad.append(f"{page}: not measured ({r['error']})")
            continue
        for t in r["tables"]:
            if t["over"] > tol:
                bad.append(f"{page}#{t['where']}: the table headed {t['head']!r} is {t['over']} px wider than its "
                           f"box at {width} px")
    n = sum(len(r.get("tables", [])) for r in results)
    print(f"[site]   {width} px: {n} tables on {len(results)} pages measured")
    return bad


def display_math_pages(site: Path) -> list[Path]:
    """Pages whose HTML may hold display math: a div.math, or, on a page that loads MathJax, $$, \\[ or
    \\begin{ for it to find."""
    div, tex = re.compile(r'<div class="math[ "]'), re.compile(r"\$\$|\\\[|\\begin\{")
    mathjax = re.compile(r"<script[^>]+src=\"[^\"]*mathjax[^\"]*\"", re.I)
    out = []
    for p in site_pages(site):
        s = p.read_text(errors="replace")
        if div.search(s) or (mathjax.search(s) and tex.search(s)):
            out.append(p)
    return out


def measure_display_math(site: Path, browser: str, srv: Server, widths=WIDTHS) -> dict[int, list[dict]]:
    """Each display equation of every page with display math, measured at each window width: one Chromium
    per width, run side by side, each loading the pages one after the other in an iframe."""
    pages = [f"/{p.relative_to(site).as_posix()}" for p in display_math_pages(site)]
    procs = {}
    tmp = tempfile.TemporaryDirectory()
    for w in widths:
        path = f"/__check__/math-{w}.html"
        srv.extra[path] = harness_page("math widths", MATH_MEASURE, pages, w)
        procs[w] = harness_chromium(browser, srv, path, w, Path(tmp.name) / str(w))
    try:
        return {w: harness_result(proc, timeout=240) for w, proc in procs.items()}
    finally:
        tmp.cleanup()


def display_math_problems(results: dict[int, list[dict] | None], tol: int = TOLERANCE_PX) -> list[str]:
    bad = []
    for w, pages in results.items():
        if pages is None:
            bad.append(f"(all pages) at {w} px: the harness did not finish in Chromium")
            continue
        n = 0
        for r in pages:
            if r.get("error") and not r.get("eqs"):
                bad.append(f"{r['page'].lstrip('/')} at {w} px: {r['error']}")
            for e in r.get("eqs", []):
                n += 1
                if e["over"] > tol:
                    tex = " ".join(e["tex"].split())
                    tex = tex if len(tex) <= 70 else tex[:67] + "..."
                    where = f" #{e['where']}" if e["where"] else ""
                    bad.append(f"{r['page'].lstrip('/')}{where} at {w} px: {e['content']} px wide in "
                               f"{e['avail']} px (+{e['over']}): {tex}")
        print(f"[site]   {w} px: {n} display equations on {len(pages)} pages measured")
    return bad


def loaded_script_bytes(results: dict[int, list[dict] | None]) -> dict[str, int]:
    """Bytes of .js each page loaded in Chromium (resource timing), from the display-math run."""
    out = {}
    for pages in results.values():
        for r in pages or []:
            out[r["page"].lstrip("/")] = max(out.get(r["page"].lstrip("/"), 0), sum(b for _, b in r.get("js", [])))
    return out


# ---------------------------------------------------------------------------------------------------------

def report(name: str, problems: list[str], show_all: bool) -> None:
    print(f"[site] == {name}: {len(problems)} problem(s)")
    for p in problems if show_all else problems[:LIST_MAX]:
        print(f"[site]   {p}")
    if not show_all and len(problems) > LIST_MAX:
        print(f"[site]   ... and {len(problems) - LIST_MAX} more (--all lists every one)")


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("site", nargs="?", default="_build/html")
    ap.add_argument("--only", default="", help=f"comma-separated checks, of: {', '.join(CHECKS)}")
    ap.add_argument("--all", action="store_true", help=f"list every problem (else the first {LIST_MAX} of a check)")
    args = ap.parse_args(argv)
    site = Path(args.site)
    only = [c.strip() for c in args.only.split(",") if c.strip()] or list(CHECKS)
    unknown = [c for c in only if c not in CHECKS]
    if unknown:
        print(f"[site] unknown check(s) {', '.join(unknown)}; known: {', '.join(CHECKS)}", file=sys.stderr)
        return 2
    if not (site / "index.html").exists():
        print(f"[site] {site} holds no built site; run `make book` first", file=sys.stderr)
        return 2
    t_all = time.monotonic()
    summary: list[tuple[str, int, float]] = []

    def run(name, fn):
        t = time.monotonic()
        print(f"[site] -- {name}")
        problems = fn()
        summary.append((name, len(problems), time.monotonic() - t))
        report(name, problems, args.all)

    browser = chromium() if any(c in only for c in BROWSER_CHECKS) else None
    no_browser = ["no Chromium found (apt-get install chromium)"]
    if "internal-links" in only:
        run("internal-links", lambda: broken_links(site))
    with Server(site) as srv:
        if "browser-pages" in only:
            run("browser-pages", lambda: check_pages(site, browser, srv) if browser else no_browser)
        if "display-math-overflow" in only:
            results: dict = {}

            def math():
                if not browser:
                    return no_browser
                results.update(measure_display_math(site, browser, srv))
                return display_math_problems(results)
            run("display-math-overflow", math)
            loaded = loaded_script_bytes(results)
            if loaded:
                top = max(loaded, key=loaded.get)
                print(f"[site]   (for the record: .js bytes loaded in Chromium, at most {loaded[top]:,} on {top})")
        if "wide-table" in only:
            run("wide-table", lambda: wide_table_problems(measure_tables(site, browser, srv)) if browser
                else no_browser)
    if "truncated-table" in only:
        run("truncated-table", lambda: check_truncated_tables(site))
    if "raw-repr" in only:
        run("raw-repr", lambda: check_raw_reprs(site))
    if "figure-without-caption" in only:
        run("figure-without-caption", lambda: check_figure_captions(site))
    if "script-bytes" in only:
        run("script-bytes", lambda: check_script_bytes(site))

    width = max(len(n) for n, _, _ in summary)
    print(f"\n[site] {'check':<{width}} | problems | seconds")
    print(f"[site] {'-' * width}-+----------+--------")
    for name, n, dt in summary:
        print(f"[site] {name:<{width}} | {n:>8} | {dt:7.1f}")
    total = sum(n for _, n, _ in summary)
    print(f"[site] {'OK' if not total else f'{total} problem(s)'} in {time.monotonic() - t_all:.1f} s")
    return 1 if total else 0


if __name__ == "__main__":
    sys.exit(main())
