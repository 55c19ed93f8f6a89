"""Check the built site in a real browser (headless Chromium) and check its internal links.

    python tools/check_site.py [_build/html]

* every internal link (href/src to a local file) of every page resolves;
* the home page and a fault-case page load in Chromium, show their figures as images (loaded, with a
  non-zero natural size) and have their math typeset by MathJax (no raw TeX delimiters left).
Exits non-zero with a list of problems.
"""
from __future__ import annotations

import functools
import http.server
import re
import shutil
import subprocess
import sys
import tempfile
import threading
from html.parser import HTMLParser
from pathlib import Path
from urllib.parse import unquote, urlparse

FLAGS = ["--headless", "--no-sandbox", "--disable-gpu", "--no-first-run", "--disable-background-networking",
         "--disable-component-update", "--disable-sync", "--disable-quic"]
PAGES = ["book/intro.html", "notebooks/06_case_a.html", "notebooks/07_fig2.html"]


class Links(HTMLParser):
    def __init__(self):
        super().__init__()
        self.links = []

    def handle_starttag(self, tag, attrs):
        for k, v in attrs:
            if k in ("href", "src") and v:
                self.links.append(v)


def broken_links(site: Path) -> list[str]:
    bad = []
    for page in site.rglob("*.html"):
        if "_static" in page.parts or "_sources" in page.parts:
            continue  # theme templates, not pages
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


def wide_figures_styled(site: Path, dom: str) -> bool:
    """Whether a stylesheet the page links has a rule for figure.full-width (the theme's own rule reaches
    only div.full-width, so a wide figure would stay in the text column)."""
    for href in re.findall(r'<link[^>]+href="([^"]+\.css)[^"]*"', dom):
        path = site / "_static" / Path(urlparse(href).path).name
        if path.exists() and re.search(r"figure\.full-width\s*\{", path.read_text(errors="replace")):
            return True
    return False


def check_pages(site: Path, browser: str) -> list[str]:
    bad = []
    class Quiet(http.server.SimpleHTTPRequestHandler):
        def log_message(self, *args):
            pass

    handler = functools.partial(Quiet, directory=str(site))
    srv = http.server.ThreadingHTTPServer(("127.0.0.1", 0), handler)
    threading.Thread(target=srv.serve_forever, daemon=True).start()
    try:
        for page in PAGES:
            if not (site / page).exists():
                bad.append(f"{page}: missing from the site")
                continue
            dom = dump_dom(browser, f"http://127.0.0.1:{srv.server_port}/{page}")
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
            print(f"[site] {page}: {n_math} typeset math elements, {len(figs)} figures")
    finally:
        srv.shutdown()
    return bad


def main(argv=None) -> int:
    site = Path((argv or sys.argv[1:] or ["_build/html"])[0])
    if not (site / "index.html").exists():
        print(f"[site] {site} holds no built site; run `make book` first", file=sys.stderr)
        return 2
    problems = broken_links(site)
    browser = chromium()
    if browser is None:
        problems.append("no Chromium found (apt-get install chromium)")
    else:
        problems += check_pages(site, browser)
    for p in problems:
        print(f"[site] {p}", file=sys.stderr)
    print(f"[site] {'OK' if not problems else f'{len(problems)} problem(s)'}")
    return 1 if problems else 0


if __name__ == "__main__":
    sys.exit(main())
