"""The notebooks as JupyterLab shows them (issue #29, item 7): with ``jupyterlab-myst`` (pinned in
environment-requirements.txt), a notebook's MyST markup renders, so a JupyterLab reader sees no raw
``{glue:…}`` role, ``{doc}`` role or directive option in the rendered markdown. JupyterLab is served on
localhost and the notebook opened in headless Chromium; skipped where either is missing."""
import os
import re
import shutil
import socket
import subprocess
import sys
import tempfile
import time
import urllib.request
from html.parser import HTMLParser
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
NOTEBOOK = "notebooks/04_bounds.ipynb"


class RenderedMyST(HTMLParser):
    """The text of JupyterLab's rendered MyST markdown (``div.myst``), not of the cells' editors."""

    def __init__(self):
        super().__init__()
        self.depth, self.text, self.blocks = 0, [], 0

    def handle_starttag(self, tag, attrs):
        cls = dict(attrs).get("class") or ""
        if self.depth:
            self.depth += tag == "div"
        elif tag == "div" and "myst" in cls.split() and "lm-Widget" in cls.split():
            self.depth, self.blocks = 1, self.blocks + 1

    def handle_endtag(self, tag):
        if self.depth and tag == "div":
            self.depth -= 1

    def handle_data(self, data):
        if self.depth:
            self.text.append(data)


def _port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def _rendered_text() -> str:
    browser = shutil.which("chromium") or shutil.which("chromium-browser")
    lab = Path(sys.executable).with_name("jupyter-lab")
    if browser is None or not lab.exists():
        pytest.skip("needs chromium and jupyter-lab")
    port = _port()
    with tempfile.TemporaryDirectory() as home:
        env = dict(os.environ, HOME=home, JUPYTER_RUNTIME_DIR=home, JUPYTER_CONFIG_DIR=home)
        srv = subprocess.Popen([str(lab), "--no-browser", f"--port={port}", "--ServerApp.token=",
                                "--ServerApp.password=", "--allow-root", f"--ServerApp.root_dir={ROOT}",
                                "--LabApp.news_url=", "--ServerApp.open_browser=False"],
                               env=env, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
        try:
            url = f"http://127.0.0.1:{port}/lab/tree/{NOTEBOOK}"
            for _ in range(120):
                try:
                    urllib.request.urlopen(f"http://127.0.0.1:{port}/lab", timeout=2)
                    break
                except OSError:
                    time.sleep(0.5)
            dom = subprocess.run([browser, "--headless", "--no-sandbox", "--disable-gpu", f"--user-data-dir={home}/c",
                                  "--window-size=1400,1800", "--virtual-time-budget=40000", "--dump-dom", url],
                                 capture_output=True, text=True, timeout=180).stdout
        finally:
            srv.terminate()
            srv.wait(timeout=30)
    p = RenderedMyST()
    p.feed(dom)
    assert p.blocks >= 5, "JupyterLab rendered no MyST markdown: is jupyterlab-myst installed?"
    return " ".join(p.text)


@pytest.fixture(scope="module")
def rendered():
    return _rendered_text()


def test_jupyterlab_renders_the_myst_roles_of_a_notebook(rendered):
    """No raw role: jupyterlab-myst renders ``{doc}`` as a link and a glue role as its key (the value
    exists only once the notebook has run: myst-nb's glue is not a JupyterLab extension)."""
    raw = re.findall(r"\{glue[^}]*\}|\{doc\}|\{numref\}|\{cite\}", rendered)
    assert not raw, f"raw MyST roles in JupyterLab's rendering of {NOTEBOOK}: {sorted(set(raw))}"


@pytest.mark.xfail(strict=True, reason="jupyterlab-myst 2.7.0 does not know myst-nb's glue:figure directive: it "
                   "shows an 'Unknown Directive' box with the directive's options (:name:, :figclass:) as text")
def test_jupyterlab_shows_no_directive_options(rendered):
    raw = re.findall(r":name:|:figclass:|Unknown Directive", rendered)
    assert not raw, f"raw directive options in JupyterLab's rendering of {NOTEBOOK}: {sorted(set(raw))}"
