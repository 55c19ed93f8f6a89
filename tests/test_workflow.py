"""The book's Snakemake workflow on the tiny profile, in a copy of the repository: a whole build, and
what each kind of change makes it rerun (the dry runs list the jobs Snakemake would execute)."""
import atexit
import functools
import importlib.util
import json
import os
import re
import shutil
import signal
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np
import pytest
import yaml

ROOT = Path(__file__).resolve().parents[1]
PROFILE = "src/kkl_fdi/profiles/tiny.yaml"
sys.path.insert(0, str(ROOT / "workflow"))
import jobs as J  # noqa: E402

pytestmark = pytest.mark.workflow


def copy_repo(dst: Path) -> Path:
    """The working tree's files (tracked and untracked, not ignored) copied to ``dst``."""
    out = subprocess.run(["git", "ls-files", "--cached", "--others", "--exclude-standard", "-z"], cwd=ROOT,
                         capture_output=True, check=True).stdout.decode().split("\0")
    for rel in filter(None, out):
        src = ROOT / rel
        if src.is_file():
            (dst / rel).parent.mkdir(parents=True, exist_ok=True)
            shutil.copy2(src, dst / rel)
    return dst


NODE = ("npm", "npx", "node", "nodejs", "corepack")


@functools.cache
def path_without_node(path: str) -> str:
    """``path`` with no npm or Node on it: each entry that holds one of NODE is replaced by a temporary
    folder of links to that entry's other programs (npm often sits in /usr/bin, beside git and sh)."""
    out = []
    for entry in filter(None, path.split(os.pathsep)):
        if not any(shutil.which(n, path=entry) for n in NODE):
            out.append(entry)
            continue
        shim = Path(tempfile.mkdtemp(prefix="kkl-fdi-no-node-"))
        atexit.register(shutil.rmtree, shim, True)
        for prog in Path(entry).iterdir():
            if prog.name not in NODE and shutil.which(prog.name, path=entry) == str(prog):
                (shim / prog.name).symlink_to(prog)
        out.append(str(shim))
    return os.pathsep.join(out)


def env_for(repo: Path) -> dict:
    """The environment of a build in ``repo``: no npm or Node on PATH, so every tiny build shows that the
    book builds without them (render.py takes MathJax from a pip package)."""
    env = {k: v for k, v in os.environ.items() if k != "KKL_FDI_ARTIFACTS"}
    env["PYTHONPATH"] = str(repo / "src")           # the copy's package, in the jobs and their kernels
    env["PATH"] = path_without_node(env.get("PATH", os.defpath))
    assert not any(shutil.which(n, path=env["PATH"]) for n in NODE), env["PATH"]
    return env


def build(repo: Path, *extra, check=True, dry=False):
    cmd = [sys.executable, "tools/build_book.py", "--profile", PROFILE, "--cores", "2"]
    cmd += (["--dry-run"] if dry else []) + (["--", *extra] if extra else [])
    p = subprocess.run(cmd, cwd=repo, env=env_for(repo), capture_output=True, text=True)
    if check and p.returncode != 0:
        raise AssertionError(f"build failed ({p.returncode}):\n{p.stdout[-6000:]}\n{p.stderr[-6000:]}")
    return p


def would_run(repo: Path) -> set:
    """The jobs a build would execute now (Snakemake's dry run, job-stats table)."""
    p = build(repo, dry=True)
    out = p.stdout + p.stderr
    if "Nothing to be done" in out:
        return set()
    table = out.split("Job stats:", 1)[1]
    names = set()
    for line in table.splitlines()[3:]:
        m = re.match(r"^(\S+)\s+\d+\s*$", line)
        if m and m.group(1) != "total":
            names.add(m.group(1))
        elif names and not line.strip():
            break
    return names


@pytest.fixture(scope="module")
def repo(tiny_book):
    """The tiny book, built once for the session (conftest.tiny_book; $KKL_FDI_TEST_REPO reuses a built copy).
    tests/test_notebook_options.py reads it first, untouched; the tests below then edit and rebuild it."""
    return tiny_book


def records(repo: Path) -> dict:
    return {p.stem: p.stat().st_mtime_ns for p in (repo / J.TIMINGS).glob("*.json")}


def test_tiny_build_makes_every_page_and_artefact(repo):
    table = J.job_table(repo / PROFILE)
    for job in table.values():
        for f in job.outputs:
            assert (repo / f).exists(), f"{job.name}: {f} missing"
    assert (repo / "_build/html/index.html").exists()
    for page in J.pages(table):
        assert (repo / "_build/html" / f"{page}.html").exists(), page
    # a page loads MathJax's entry file only, not each of its 70 scripts (html_extra_path, not a static path)
    intro = (repo / "_build/html/book/intro.html").read_text()
    assert re.findall(r'<script[^>]+src="[^"]*_static/mathjax/([^"?]+)', intro) == ["tex-chtml.js"]
    assert (repo / "_build/html/_static/mathjax/output/chtml/fonts/woff-v2/MathJax_Main-Regular.woff").is_file()
    import pandas as pd

    from kkl_fdi.benchmark import METHODS
    runs = {r["parameters"]["label"]: r["parameters"] for r in
            yaml.safe_load((repo / "notebooks" / "benchmark_runs.yml").read_text())}
    dec = pd.read_csv(repo / J.ART / "benchmark" / "sigma_0.02_decisions.csv.gz")
    assert set(dec["method"]) == set(runs["sigma_0.02"]["methods"])   # every method it names ran, on the same records
    assert dec.groupby("method")["run"].nunique().nunique() == 1
    ceil = pd.read_csv(repo / J.ART / "benchmark" / "ceiling_decisions.csv.gz")   # the ceiling's and the hybrid's run
    assert set(ceil["method"]) == set(runs["ceiling"]["methods"])
    assert ceil.groupby("method")["run"].nunique().nunique() == 1
    # every method of the benchmark runs in one of the two, but those the main chain leaves out: the paper
    # observer's -glr and -manifold (the Rössler chain runs them) and the hybrid of a system without geometry
    left_out = {"paper-glr", "paper-manifold", "paper-hybrid-glr"}
    assert set(METHODS) - left_out <= set(dec["method"]) | set(ceil["method"])
    assert {"restarts", "off_lock"} <= set(ceil.columns)
    assert (repo / J.ART / "observers" / "geometry" / "thresholds_hybrid.json").exists()   # the front door's
    for chain, variants in (("kuramoto6", {"paper", "geometry"}), ("rossler", {"paper"})):
        obs = repo / J.ART / "systems" / chain / "observers"
        assert {p.name for p in obs.iterdir() if (p / "weights.pt").exists()} == variants
    # a job record per job; the notebook pages carry their run-file titles
    assert set(records(repo)) == set(table)
    nb = json.loads((repo / J.EXECUTED / "06_case_b.ipynb").read_text())
    assert "".join(nb["cells"][0]["source"]).startswith("# Fig. 2 (b): Abrupt degradation of sensors 1 and 5")
    nb = json.loads((repo / J.EXECUTED / "sys_rossler_09_benchmark.ipynb").read_text())
    assert "".join(nb["cells"][0]["source"]).startswith("# Rössler system (x1, x2 measured): FDI benchmark")


#: Text an executed page may carry on its standard error (each entry says why): none so far.
STDERR_ALLOWED: tuple = ()


def test_executed_pages_carry_no_stderr_or_warning_text(repo):
    bad = []
    for nb_path in sorted((repo / J.EXECUTED).glob("*.ipynb")):
        nb = json.loads(nb_path.read_text())
        for k, cell in enumerate(nb["cells"]):
            for out in cell.get("outputs", []):
                text = "".join(out.get("text", "")) if out.get("output_type") == "stream" else ""
                if (out.get("name") == "stderr" or "Warning" in text) and not any(a in text for a in STDERR_ALLOWED):
                    bad.append(f"{nb_path.name} cell {k}: {text[:160]!r}")
    assert not bad, "\n".join(bad)


def test_the_build_saves_the_default_method_and_the_cusum_calibration(repo):
    from kkl_fdi.thresholds import load_thresholds
    vals = load_thresholds(repo / J.ART / "observers" / "geometry", "daily")
    assert vals["method"]["default"] in ("paper", "cusum-r") and vals["method"]["benchmark"] == "sigma_0.02"
    cu = vals["cusum"]
    assert cu["variant"] == "geometry" and set(cu["calibrations"]) == set(vals["calibrations"])
    assert all(len(c["h"]) == 5 and min(c["h"]) > 0 for c in cu["calibrations"].values())


def test_second_build_executes_nothing(repo):
    before = records(repo)
    html = (repo / "_build/html/index.html").stat().st_mtime_ns
    p = build(repo)
    assert "Nothing to be done" in p.stdout + p.stderr
    assert records(repo) == before
    assert (repo / "_build/html/index.html").stat().st_mtime_ns == html


def edited(path: Path, text: str):
    """Context manager: append ``text`` to ``path``, restore it afterwards."""
    class _Edit:
        def __enter__(self):
            self.old = path.read_bytes()
            path.write_bytes(self.old + text.encode())

        def __exit__(self, *exc):
            path.write_bytes(self.old)
    return _Edit()


def test_prose_edit_reruns_only_the_render(repo):
    with edited(repo / "book/intro.md", "\nOne more sentence.\n"):
        assert would_run(repo) == {"render", "all"}
    assert would_run(repo) == set()


def test_fig2_case_parameters_rerun_that_case_and_its_readers(repo):
    runs = repo / "notebooks/fig2_cases.yml"
    old = runs.read_text()
    runs.write_text(old.replace("parameters: {case: b}", "parameters: {case: b, seed: 1}"))
    try:
        assert would_run(repo) == {"06_case_b", "07_fig2", "90_performance", "render", "all"}
    finally:
        runs.write_text(old)


@pytest.mark.parametrize("module", ["fdi.py", "book/plotting.py"])
def test_library_edits_do_not_retrain(repo, module):
    with edited(repo / "src/kkl_fdi" / module, "\n# an edit\n"):
        jobs = would_run(repo)
    assert jobs and "render" in jobs
    assert not {j for j in jobs if j.startswith(("train_", "bench_"))}, jobs
    if module == "fdi.py":
        assert {"04_bounds", "05_isolation", "06_case_a"} <= jobs


def test_run_file_errors_stop_the_build_before_any_job(repo):
    runs = repo / "notebooks/fig2_cases.yml"
    old = runs.read_text()
    try:
        for bad, msg in ((old.replace("name: 06_case_b", "name: 06_case_a"), "duplicate page or job name '06_case_a'"),
                         (old.replace("{case: b}", "{case: b, sigmaa: 0.1}"), "unknown parameter(s) ['sigmaa']"),
                         (old.replace('  title: "Fig. 2 (c): Smooth sigmoidal fault in sensor 2"\n', ""),
                          "fig2_cases.yml: entry 3 (06_case_c) has no 'title'")):
            runs.write_text(bad)
            before = records(repo)
            p = build(repo, check=False)
            assert p.returncode != 0
            assert msg in p.stdout + p.stderr
            assert records(repo) == before
    finally:
        runs.write_text(old)
    systems = repo / "notebooks/systems.yml"
    old = systems.read_text()
    try:
        assert "    08_bank: {}\n" in old
        systems.write_text(old.replace("    08_bank: {}\n", "    08_banks: {}\n"))
        p = build(repo, check=False)
        assert p.returncode != 0 and "unknown notebook '08_banks'" in p.stdout + p.stderr
    finally:
        systems.write_text(old)


def tree_hashes(root: Path) -> dict:
    import hashlib
    return {str(p.relative_to(root)): hashlib.sha256(p.read_bytes()).hexdigest()
            for p in sorted(root.rglob("*")) if p.is_file()}


def papermill(repo: Path, nb: str, out: Path, **params):
    """Run a notebook by hand, as a user would: a papermill process with the copy's package and no
    build marker in its environment."""
    import papermill as pm
    cmd = [str(Path(sys.executable).with_name("papermill")), str(repo / "notebooks" / f"{nb}.ipynb"), str(out),
           "--cwd", str(out.parent), "-k", "python3", "--no-progress-bar", "-y", json.dumps(params)]
    p = subprocess.run(cmd, env=env_for(repo), capture_output=True, text=True)
    if p.returncode:
        errors = [o for c in json.loads(out.read_text())["cells"] for o in c.get("outputs", [])
                  if o.get("output_type") == "error"] if out.exists() else []
        ename, evalue = (errors[0]["ename"], errors[0]["evalue"]) if errors else ("papermill", p.stderr[-3000:])
        raise pm.PapermillExecutionError(0, 0, "", ename, evalue, [f"{ename}: {evalue}"])
    return json.loads(out.read_text())


def printed(nb: dict) -> str:
    return "".join("".join(o.get("text", "")) for c in nb["cells"] for o in c.get("outputs", []))


def test_readme_rerun_example_leaves_the_books_artefacts_untouched(repo, tmp_path):
    book = repo / J.ART
    before = tree_hashes(book)
    nb = papermill(repo, "06_fault_case", tmp_path / "c.ipynb", case="e", sigma=0.05, seed=3)
    assert tree_hashes(book) == before
    m = re.search(r"This run writes its artefacts to (\S+)", printed(nb))
    assert m, "the run names its folder at the top"
    run = Path(m.group(1))
    assert run.parent == repo / "_build" / "runs" and run.name.startswith("06_fault_case-")
    assert json.loads((run / "fdi" / "case_e.json").read_text())["sigma"] == 0.05


def test_rerun_chain_in_its_own_folder_is_consistent(repo, tmp_path):
    prof = yaml.safe_load((repo / PROFILE).read_text())
    book = repo / J.ART
    before = tree_hashes(book)
    d = tmp_path / "rerun"
    one = {"variants": ["geometry"], "artifacts": str(d)}       # the default observer only, to keep it short
    papermill(repo, "03_observer", tmp_path / "03.ipynb", **{**prof["03_observer"], "epochs": 2, **one})
    from concurrent.futures import ThreadPoolExecutor
    with ThreadPoolExecutor(2) as ex:          # 04 and 05 read the same observer and write different files
        jobs = [ex.submit(papermill, repo, "04_bounds", tmp_path / "04.ipynb", **{**prof["04_bounds"], **one}),
                ex.submit(papermill, repo, "05_isolation", tmp_path / "05.ipynb", **{**prof["05_isolation"], **one})]
        [j.result() for j in jobs]
    papermill(repo, "06_fault_case", tmp_path / "06.ipynb", **{**prof["06_fault_case"], "case": "a", **one})
    assert tree_hashes(book) == before
    from kkl_fdi.observer import KKLObserver
    mine = KKLObserver.load(d / "observers" / "geometry")
    assert mine.meta["training"]["epochs"] == 2
    assert mine.weights_sha256 != KKLObserver.load(book / "observers" / "geometry").weights_sha256
    th = json.loads((d / "observers" / "geometry" / "thresholds_detection.json").read_text())
    assert th["config"]["observer"]["weights_sha256"] == mine.weights_sha256
    case = json.loads((d / "fdi" / "case_a.json").read_text())
    assert case["observers"]["geometry"] == mine.weights_sha256
    # the Fig. 2 page refuses to mix: cases b–e in that folder are still the book's, made with other weights
    import papermill as pm
    with pytest.raises(pm.PapermillExecutionError, match="computed with other"):
        papermill(repo, "07_fig2", tmp_path / "07.ipynb", cases=["a", "b"], artifacts=str(d))


def test_an_artefact_edited_by_hand_is_rebuilt_with_its_readers(repo):
    f = repo / J.ART / "observers" / "geometry" / "thresholds_detection.json"
    old, st = f.read_bytes(), f.stat()
    d = json.loads(old)
    d["values"]["tau_empirical"] = [10 * v for v in d["values"]["tau_empirical"]]
    f.write_text(json.dumps(d))
    try:
        p = build(repo, dry=True)
        assert f"{J.ART}/observers/geometry/thresholds_detection.json was changed outside the build" in p.stdout
        jobs = would_run(repo)
        assert {"04_bounds", "06_case_a", "07_fig2", "render"} <= jobs
        assert not {j for j in jobs if j.startswith(("train_", "bench_"))}
    finally:
        f.write_bytes(old)
        os.utime(f, ns=(st.st_atime_ns, st.st_mtime_ns))
    assert would_run(repo) == set()


def test_toc_lists_every_executed_page():
    """Every page the build executes is in _toc.yml, and the toc names no notebook it does not build."""
    def files(node):
        if isinstance(node, dict):
            if "file" in node:
                yield node["file"]
            for v in node.values():
                yield from files(v)
        elif isinstance(node, list):
            for v in node:
                yield from files(v)
    toc = {f for f in files(yaml.safe_load((ROOT / "_toc.yml").read_text())) if f.startswith("notebooks/")}
    assert toc == J.pages(J.job_table())


def test_mathjax_is_copied_from_the_pip_package_without_npm(tmp_path, monkeypatch):
    """render.mathjax puts MathJax's entry file (_config.yml's mathjax_path), its fonts and extensions into
    the site's _static/mathjax with no npm on PATH and no npm cache to fall back on."""
    monkeypatch.setenv("PATH", path_without_node(os.environ.get("PATH", os.defpath)))
    assert shutil.which("npm") is None and shutil.which("node") is None
    spec = importlib.util.spec_from_file_location("render", ROOT / "workflow" / "scripts" / "render.py")
    render = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(render)
    monkeypatch.setattr(render, "BUILD", tmp_path / "_build")
    static = tmp_path / "_static"
    (static / "mathjax").mkdir(parents=True)
    (static / "mathjax" / "stale.js").write_text("")
    render.mathjax(static)
    mj = static / "mathjax"
    path = yaml.safe_load((ROOT / "_config.yml").read_text())["sphinx"]["config"]["mathjax_path"]
    assert (static / path).is_file() and path == "mathjax/tex-chtml.js"
    assert b"3.2.2" in (mj / "tex-chtml.js").read_bytes()
    assert (mj / "output/chtml/fonts/woff-v2/MathJax_Main-Regular.woff").is_file()
    assert (mj / "input/tex/extensions/ams.js").is_file()
    assert not (mj / "stale.js").exists() and not (tmp_path / "_build").exists()
    assert "Apache License" in (mj / "LICENSE").read_text()                 # the package ships no licence text
    assert render.sync_tree(render.mathjax_source(), mj) == 0        # a second render copies nothing


def test_a_pages_kernel_skips_the_rfc3987_parser(tmp_path):
    """run_job.kernel_startup gives each page's kernel a startup file that keeps rfc3987-syntax out (its
    parser cost every page 2.4 s at the first glue): a kernel started as a page's is, that then imports
    nbformat as glue does, finds the module blocked, not loaded, and no name of the startup file's."""
    code = f"""
import sys
from pathlib import Path
sys.path.insert(0, {str(ROOT / "workflow" / "scripts")!r})
import run_job, nbformat, papermill as pm
run_job.kernel_startup(Path({str(tmp_path)!r}))
nb = nbformat.v4.new_notebook(cells=[nbformat.v4.new_code_cell(
    "print('sys' in dir())\\nimport sys, nbformat\\nprint(repr(sys.modules.get('rfc3987_syntax', 'absent')))")])
nb.metadata["kernelspec"] = {{"name": "python3", "display_name": "python3", "language": "python"}}
nbformat.write(nb, {str(tmp_path / "in.ipynb")!r})
pm.execute_notebook({str(tmp_path / "in.ipynb")!r}, {str(tmp_path / "out.ipynb")!r}, kernel_name="python3",
                    progress_bar=False)
out = nbformat.read({str(tmp_path / "out.ipynb")!r}, 4).cells[0].outputs
print(" ".join("".join(o.get("text", "") for o in out).split()))
"""
    p = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, cwd=tmp_path)
    assert p.returncode == 0, p.stderr[-3000:]
    assert p.stdout.strip().splitlines()[-1] == "False None"     # no name left in the page; the module blocked
    assert (tmp_path / "ipython" / "profile_default" / "startup" / "00-kkl-fdi-build.py").is_file()


def test_job_inputs_name_the_modules_each_job_imports():
    table = J.job_table()
    train = set(table["train_main_geometry"].inputs)
    assert "src/kkl_fdi/training.py" in train and "src/kkl_fdi/models.py" in train
    assert not {"src/kkl_fdi/book/plotting.py", "src/kkl_fdi/fdi.py"} & train
    assert "src/kkl_fdi/fdi.py" in table["04_bounds"].inputs
    assert "src/kkl_fdi/book/plotting.py" in table["03_observer"].inputs
    assert "notebooks/06_fault_case.ipynb" in table["06_case_a"].inputs


def test_benchmark_chunks_split_records_by_seed():
    table = J.job_table()
    chunks = [j for j in table.values() if j.kind == "bench_chunk" and j.params["label"] == "sigma_0.02"]
    assert len(chunks) > 1
    assert sorted(j.params["job"] for j in chunks) == list(range(len(chunks)))
    gather = table["bench_main_sigma_0.02_gather"]
    assert all(f in gather.inputs for j in chunks for f in j.writes)


def test_a_benchmark_run_with_banks_of_filters_is_split_into_more_jobs():
    """A bank of filters costs several times a record's other methods, so the run that has them (the
    ceiling's) gets jobs of about the cost of the others, up to one per seed, instead of two unequal ones."""
    p = {"label": "x", "sigma": 0.02, "n_seeds": 3, "n_fault_free": 60, "methods": ["geometry", "ukf-cusum"]}
    banks = {**p, "methods": p["methods"] + ["ceiling", "hybrid-glr", "hybrid-prior"]}
    assert J.bench_chunks(p, 5) == 2            # 330 records, about RECORDS_PER_JOB each
    assert J.bench_chunks(banks, 5) == 3        # one per seed: the most the split by seed allows
    assert J.bench_record_seconds(banks["methods"]) > 3 * J.bench_record_seconds(p["methods"])
    # the Rössler system's bank (3 filters of 9 sigma points against 6 of 23) costs a fifth as much a record
    small = J.bench_record_seconds(["ukf-cusum", "paper-hybrid-glr"], n_x=3, n_y=2) - J.RECORD_S
    assert small == pytest.approx(J.BANK_RECORD_S * 27 / 138)
    ross = [j for j in J.job_table().values() if j.kind == "bench_chunk" and j.params["label"] == "rossler"]
    assert 1 < len(ross) <= 6
    chunks = [j for j in J.job_table().values() if j.kind == "bench_chunk" and j.params["label"] == "ceiling"]
    assert len(chunks) == 3 and len({j.records for j in chunks}) == 1


def test_a_failing_notebook_stops_the_build_naming_the_cell_error(repo):
    """(Near the end of this file: it leaves case b to be rebuilt, which the next test does.)"""
    runs = repo / "notebooks/fig2_cases.yml"
    old = runs.read_text()
    runs.write_text(old.replace("parameters: {case: b}", "parameters: {case: b, detection: nope}"))
    try:
        p = build(repo, "06_case_b", check=False)
    finally:
        runs.write_text(old)
    out = p.stdout + p.stderr
    assert p.returncode != 0
    assert "[book] FAILED 06_case_b: notebooks/06_fault_case.ipynb (page 06_case_b)" in out
    assert "ValueError: detection: unknown threshold 'nope'" in out
    assert not (repo / J.ART / "fdi" / "case_b.json").exists()          # its outputs are removed
    assert (repo / J.BUILD / "logs" / "06_case_b.failed.ipynb").exists()


def test_killed_build_resumes_without_redoing_finished_jobs(repo, tmp_path):
    """Kill a build in the middle (SIGKILL, the worst case), then build again: the jobs that the engine
    had recorded as finished are not redone, the others are, and no artefact is left half-written.
    (Last in this file: it leaves the pages that read the cases to be rebuilt.)"""
    cases = [f"06_case_{c}" for c in "abc"]
    t0 = time.time()
    out = tmp_path / "build.log"
    # the three cases only (not the pages that read them), forced to run again, then killed
    cmd = [sys.executable, "tools/build_book.py", "--profile", PROFILE, "--cores", "2", "--", *cases,
           "--forcerun", *cases]
    with open(out, "w") as fh:
        proc = subprocess.Popen(cmd, cwd=repo, env=env_for(repo), stdout=fh, stderr=subprocess.STDOUT,
                                start_new_session=True)

    def finished():
        return set(re.findall(r"Finished jobid: \d+ \(Rule: (06_case_\w)\)", out.read_text())) & set(cases)
    deadline = time.time() + 300
    while not finished() and time.time() < deadline and proc.poll() is None:
        time.sleep(0.1)
    os.killpg(proc.pid, signal.SIGKILL)
    proc.wait()
    done = finished()
    assert 1 <= len(done) < len(cases), (done, out.read_text()[-3000:])
    rec = repo / J.TIMINGS
    stamps = {c: (rec / f"{c}.json").stat().st_mtime_ns for c in done}
    # nothing half-written: every artefact that exists parses, and no temporary file is left
    for f in (repo / J.ART / "fdi").glob("*"):
        assert not f.name.startswith("."), f"temporary file left: {f}"
        json.loads(f.read_text()) if f.suffix == ".json" else np.load(f)
    started = set(re.findall(r"\[book\] start (06_case_\w)", out.read_text()))
    p = build(repo, *cases)
    assert "releasing the lock of a build that was killed" in p.stdout
    assert {c: (rec / f"{c}.json").stat().st_mtime_ns for c in done} == stamps   # finished: not redone
    for c in started - done:                                                    # killed mid-way: redone
        assert (rec / f"{c}.json").stat().st_mtime > t0, c
    for c in cases:                                                             # and all are complete
        for f in J.job_table(repo / PROFILE)[c].outputs:
            assert (repo / f).exists(), f


@pytest.mark.parametrize("params, name", [({"slow_lambda_range": [5, 7]}, "slow_lambda_range"),
                                          ({"slow_lambda_range": "abc"}, "slow_lambda_range"),
                                          ({"slow_epochs": 0}, "slow_epochs"), ({"slow_epochs": 2.5}, "slow_epochs")])
def test_a_bad_slower_filter_is_refused_when_the_build_is_planned(params, name):
    """The slower filter's parameters are checked before any job runs, not when its training starts."""
    with pytest.raises(J.RunFileError, match=f"11_limit: {name}"):
        J.job_table({"11_limit": params})
    assert "train_main_geometry_slow" not in J.job_table({"11_limit": {"slow_lambda_range": None}})
