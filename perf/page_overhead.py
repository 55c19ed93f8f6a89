"""What a book page costs before it computes anything, every figure measured in this one run: a notebook
of the imports and the one glued figure that every page has, executed by papermill as the build's job
runner executes a page (workflow/scripts/run_job.py), with and without the kernel startup file that keeps
rfc3987-syntax out (``run_job.kernel_startup``; that package builds a parser at import, and the first
``glue`` imports it through nbformat and jsonschema), and then with the kernel stopped as the runner stops
it (``run_job.KERNEL_SHUTDOWN``: killed once the last cell has run) instead of nbclient's graceful stop.
Prints the seconds of each, best of ``--repeat``, and their ratios; a fresh build runs 35 pages, and the
tiny book of ``make test`` 35 more.

    python perf/page_overhead.py [--repeat 3]
"""
import argparse
import importlib.util
import os
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
CELLS = ["import matplotlib.pyplot as plt\nimport pandas as pd\nimport torch",
         "from kkl_fdi.book import plotting\nfrom kkl_fdi.book.pages import glue\nplotting.use_style()",
         "fig, ax = plt.subplots()\nax.plot([0, 1])\nglue('fig', fig)\nplt.close(fig)"]


def runner():
    spec = importlib.util.spec_from_file_location("run_job", ROOT / "workflow" / "scripts" / "run_job.py")
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod


def page_seconds(folder: Path, startup: bool, repeat: int, shutdown: str = "graceful") -> float:
    import nbformat
    import papermill as pm
    nb = nbformat.v4.new_notebook(cells=[nbformat.v4.new_code_cell(c) for c in CELLS])
    nb.metadata["kernelspec"] = {"name": "python3", "display_name": "python3", "language": "python"}
    src = folder / "page.ipynb"
    nbformat.write(nb, str(src))
    if startup:
        runner().kernel_startup(folder)
    else:
        os.environ["IPYTHONDIR"] = str(folder / "ipython-plain")
    best = float("inf")
    for _ in range(repeat):
        t0 = time.perf_counter()
        pm.execute_notebook(str(src), str(folder / "out.ipynb"), kernel_name="python3", progress_bar=False,
                            request_save_on_cell_execute=False, log_output=False, cwd=str(folder),
                            shutdown_kernel=shutdown)
        best = min(best, time.perf_counter() - t0)
    return best


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--repeat", type=int, default=3)
    a = ap.parse_args()
    os.environ["PYTHONPATH"] = os.pathsep.join([str(ROOT / "src"), os.environ.get("PYTHONPATH", "")])
    sys.path.insert(0, str(ROOT / "src"))
    with tempfile.TemporaryDirectory() as d:
        plain, startup, killed = Path(d) / "plain", Path(d) / "startup", Path(d) / "killed"
        for f in (plain, startup, killed):
            f.mkdir()
        before = page_seconds(plain, False, a.repeat)
        after = page_seconds(startup, True, a.repeat)
        stop = runner().KERNEL_SHUTDOWN
        last = page_seconds(killed, True, a.repeat, stop)
    print(f"a page's fixed cost (imports, one glued figure), best of {a.repeat}: {before:.2f} s with the "
          f"parser, {after:.2f} s without -> {before / after:.2f}x, {before - after:.2f} s a page")
    print(f"without the parser, the kernel stopped gracefully: {after:.2f} s; {stop}: {last:.2f} s -> "
          f"{after / last:.2f}x, {after - last:.2f} s a page")


if __name__ == "__main__":
    main()
