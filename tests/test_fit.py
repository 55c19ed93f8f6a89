"""``kkl-fdi fit`` (kkl_fdi.fit, issue 27): a system of the user's own file to an observer folder that detect reads;
its settings against the notebooks', its refusals, its resumption, and the thresholds it computes against
the book's."""
import json
import shutil
import sys
from pathlib import Path

import numpy as np
import pytest

from kkl_fdi import calibration
from kkl_fdi import fit as F
from kkl_fdi.cli import main
from kkl_fdi.systems import Declaration, Declared, kuramoto

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / "workflow"))
import jobs as J  # noqa: E402

OSC = '''from kkl_fdi.systems import Declaration

def f(x, xp):
    return xp.stack([x[..., 1], -x[..., 0] + (1 - x[..., 0] ** 2) * x[..., 1], -0.5 * x[..., 2] + x[..., 0]], -1)

SYS = Declaration(f=f, n_x=3, measured=[1, 3], box=(-2.0, 2.0), name="oscillator and lag")
'''


def _file(tmp_path, text=OSC, name="osc.py") -> Path:
    p = tmp_path / name
    p.write_text(text)
    return p


def test_paper_settings_are_the_notebooks_parameters():
    s = F.settings(kuramoto(), "paper")        # the paper's network: 10 states, nothing scaled
    for stage, params in s.items():
        nb = J.notebook_parameters(stage)
        for k, v in params.items():
            assert nb[k] == v, (stage, k)


def test_settings_scale_with_the_state_and_take_profile_sigma_and_overrides():
    small = Declared(Declaration(f=lambda x: -x, n_x=2, measured=[1]), {})
    s = F.settings(small, "paper")
    assert s["02_data"]["n_train"] == 10 and s["02_data"]["n_val"] == 2 and s["03_observer"]["hidden"] == 64
    big = Declared(Declaration(f=lambda x: -x, n_x=20, measured=[1]), {})
    assert F.settings(big)["02_data"]["n_train"] == 100 and F.settings(big)["03_observer"]["hidden"] == 500
    q = F.settings(small, "quick", {"03_observer": {"epochs": 3}}, sigma=0.05)
    assert q["03_observer"]["epochs"] == 3 and q["02_data"]["n_test"] == F.QUICK["02_data"]["n_test"]
    assert {q[st][k] for st, k in F.SIGMA_KEYS} == {0.05}


@pytest.mark.parametrize("kw, where", [({"profile": "huge"}, "profile"), ({"sigma": -1.0}, "sigma"),
                                       ({"overrides": {"99_x": {"a": 1}}}, "set: unknown stage"),
                                       ({"overrides": {"03_observer": {"epoch": 1}}}, "set: 03_observer has no"),
                                       ({"overrides": {"02_data": {"t_end": 1.5}}}, "set: 02_data.t_end"),
                                       ({"overrides": {"10_long_horizon": {"hours_calib": 0.0}}}, "hours_calib")])
def test_settings_refuse_what_would_fail_later(kw, where):
    with pytest.raises(F.FitError, match=where):
        F.settings(kuramoto(), **kw)


def _fit(path, out, *extra):
    return main(["fit", f"{path}:SYS", "-o", str(out), "--profile", "quick", *extra])


def test_fit_then_detect_a_fault_and_refuse_the_observer_once_its_file_changes(tmp_path, capsys):
    src = _file(tmp_path)
    out = tmp_path / "model"
    assert _fit(src, out) == 0
    io = capsys.readouterr()
    rec = json.loads(io.out.strip().splitlines()[-1])
    assert rec["variant"] == "paper" and rec["profile"] == "quick"
    assert "long records: 100 %" in io.err and "[6/6] 10_long_horizon" in io.err     # progress, stage by stage
    assert not F.partial_dir(out).exists()                       # the work folder is gone after success
    saved = F.load_record(out)
    assert saved["system"]["sha256"] and saved["settings"]["02_data"]["n_train"] == F.QUICK["02_data"]["n_train"]
    for section in ("detection", "isolation", "daily"):
        assert (out / f"thresholds_{section}.json").exists()
    # a bias on sensor 2, simulated for the fitted model, is detected after its onset and isolated on sensor 2
    csv, res = tmp_path / "bias.csv", tmp_path / "res.csv"
    assert main(["simulate", "--model", str(out), "--fault", "kind=bias,sensor=2,onset=10,magnitude=0.5",
                 "-o", str(csv)]) == 0
    capsys.readouterr()
    assert main(["detect", str(csv), "--model", str(out), "-o", str(res)]) == 0
    summ = json.loads(capsys.readouterr().out)
    assert summ["detected_at"] is not None and summ["detected_at"] >= 10.0
    assert min(summ["isolated"], key=summ["isolated"].get) == "2"
    assert summ["thresholds"].startswith("long-run")
    # the same record without a fault: no alarm
    assert main(["simulate", "--model", str(out), "--fault", "kind=bias,sensor=2,onset=10,magnitude=0",
                 "-o", str(csv)]) == 0
    capsys.readouterr()
    assert main(["detect", str(csv), "--model", str(out), "-o", str(res)]) == 0
    assert json.loads(capsys.readouterr().out)["detected_at"] is None
    # the hybrid is not calibrated by a fit: refused, saying so
    assert main(["detect", str(csv), "--model", str(out), "--method", "hybrid-glr", "-o", str(res)]) == 2
    assert "kkl-fdi fit does not calibrate the hybrid" in capsys.readouterr().err
    # info names the system, the fit's profile and its thresholds
    assert main(["info", "--model", str(out)]) == 0
    info = json.loads(capsys.readouterr().out)
    assert info["variant"] == "paper" and info["system"]["ref"] == f"{src}:SYS" and info["fit"]["profile"] == "quick"
    # a warning saved by the fit is repeated by every detect on the observer
    rec = json.loads((out / F.FIT_RECORD).read_text())
    (out / F.FIT_RECORD).write_text(json.dumps({**rec, "warnings": ["injectivity: a test warning"]}))
    assert main(["detect", str(csv), "--model", str(out), "-o", str(res)]) == 0
    assert "warning: the fit of this observer found: injectivity: a test warning" in capsys.readouterr().err
    # the system's file changes: the observer is refused
    src.write_text(OSC.replace("-0.5 *", "-0.6 *"))
    assert main(["detect", str(csv), "--model", str(out), "-o", str(tmp_path / "r2.csv")]) == 2
    err = capsys.readouterr().err
    assert "has changed" in err and str(src) in err and len(err.strip().splitlines()) == 1


BAD = {
    "missing file": (None, "does not exist"),
    "no such name": (OSC.replace("SYS =", "OTHER ="), "has no 'SYS'"),
    "wrong shape": (OSC.replace("], -1)", "][:2], -1)"), "returns shape"),
    "integers": (OSC.replace("return xp.stack", "return (0 * x).int() if hasattr(x, 'int') else (0 * x).astype(int)"
                             "\n    xp.stack"), "integers|floats"),
    "not finite": (OSC.replace("-0.5 * x[..., 2]", "1 / (x[..., 2] - x[..., 2])"), "not finite"),
    "measured out of range": (OSC.replace("measured=[1, 3]", "measured=[1, 4]"), "measured must list"),
    "empty box": (OSC.replace("box=(-2.0, 2.0)", "box=(1.0, 1.0)"), "box .* is empty"),
}


@pytest.mark.parametrize("case", sorted(BAD))
def test_bad_systems_are_refused_in_one_line_before_any_work(case, tmp_path, capsys):
    text, match = BAD[case]
    src = tmp_path / "osc.py" if text is None else _file(tmp_path, text)
    out = tmp_path / "model"
    assert _fit(src, out) == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and "osc.py" in err
    import re
    assert re.search(match, err), err
    assert not out.exists() and not F.partial_dir(out).exists()


@pytest.mark.parametrize("extra, match", [(["--profile", "huge"], "--profile: unknown profile"),
                                          (["--set", "03_observer.epoch=3"], "--set: 03_observer has no"),
                                          (["--set", "epochs"], "--set: expected STAGE.NAME=VALUE"),
                                          (["--sigma", "0"], "--sigma: must be")])
def test_bad_flags_are_refused_naming_the_flag(extra, match, tmp_path, capsys):
    out = tmp_path / "model"
    assert _fit(_file(tmp_path), out, *extra) == 2
    assert match in capsys.readouterr().err
    assert not F.partial_dir(out).exists()


def test_a_system_built_in_code_without_a_record_is_refused(tmp_path):
    """A System whose record cannot rebuild it (the saved observer could never be loaded) is refused before any
    work."""
    bare = Declared(Declaration(f=lambda x: -x, n_x=2, measured=[1]), {})
    with pytest.raises(F.FitError, match="system: .* cannot be rebuilt"):
        F.fit(bare, tmp_path / "model", profile="quick")
    assert not F.partial_dir(tmp_path / "model").exists()


def test_an_existing_folder_is_never_overwritten(tmp_path, capsys):
    out = tmp_path / "model"
    out.mkdir()
    (out / "keep.txt").write_text("mine")
    assert _fit(_file(tmp_path), out) == 2
    assert "-o:" in capsys.readouterr().err and (out / "keep.txt").read_text() == "mine"


def test_an_interrupted_fit_leaves_no_observer_and_resumes(tmp_path, capsys, monkeypatch):
    src, out = _file(tmp_path), tmp_path / "model"

    def interrupted(*a, **k):
        raise KeyboardInterrupt
    monkeypatch.setattr(calibration, "daily", interrupted)
    fast = ["--set", "03_observer.epochs=5"]
    assert _fit(src, out, *fast) == 130
    assert "resume" in capsys.readouterr().err
    assert not out.exists() and F.partial_dir(out).exists()      # nothing detect could take for complete
    with pytest.raises(ValueError, match="holds no observer"):
        from kkl_fdi.fdi import Detector
        Detector.from_saved(out)
    monkeypatch.undo()
    assert _fit(src, out, *fast) == 0
    err = capsys.readouterr().err
    assert "(resuming)" in err and err.count("loaded in") == 2      # the datasets and the observer, not redone
    assert F.load_record(out)["resumed"] and not F.partial_dir(out).exists()


def _dataset(f, n_x, measured, n_traj=6):
    from kkl_fdi.data import generate
    from kkl_fdi.design import ObserverDesign
    system = Declared(Declaration(f=f, n_x=n_x, measured=measured), {})
    design = ObserverDesign(n_x, len(measured))
    return system, generate(system, design, n_traj, 0, t_end=6.0, n_samples=800, burn_in=1.0)


def test_the_checks_pass_an_observable_system_and_warn_on_an_unobservable_one():
    vdp = lambda x, xp: xp.stack([x[..., 1], -x[..., 0] + (1 - x[..., 0] ** 2) * x[..., 1]], -1)  # noqa: E731
    system, ds = _dataset(vdp, 2, [1])
    ok = F.check_assumptions(system, ds, 0.02)
    assert ok["warnings"] == [] and ok["observability"]["unobservable_share"] == 0.0
    assert ok["injectivity"]["collisions"] == 0
    # x2 never reaches the output: unobservable, and T maps states with the same x1 onto one z
    blind = lambda x, xp: xp.stack([-x[..., 0], 0 * x[..., 1]], -1)  # noqa: E731
    system, ds = _dataset(blind, 2, [1])
    bad = F.check_assumptions(system, ds, 0.02)
    assert bad["observability"]["unobservable_share"] > 0.5 and bad["injectivity"]["collisions"] > 0
    assert any(w.startswith("observability:") for w in bad["warnings"])
    # ẏ = x2²: observable wherever x2 ≠ 0, but x2 and −x2 give one output, so T folds the box
    fold = lambda x, xp: xp.stack([x[..., 1] ** 2, 0 * x[..., 1]], -1)  # noqa: E731
    system, ds = _dataset(fold, 2, [1])
    folded = F.check_assumptions(system, ds, 0.02)
    assert folded["observability"]["unobservable_share"] < 0.05 and folded["injectivity"]["collisions"] > 0
    assert [w.split(":")[0] for w in folded["warnings"]] == ["injectivity"]


@pytest.mark.workflow
def test_the_fit_calibration_reproduces_the_books_thresholds(tiny_book, tmp_path):
    """calibration.calibrate_observer with notebooks 04 and 05's parameters (the tiny profile's) writes the
    thresholds the book's notebooks saved: one implementation."""
    import yaml

    from kkl_fdi.book import pipeline
    A = tiny_book / J.ART
    prof = yaml.safe_load((ROOT / "src/kkl_fdi/profiles/tiny.yaml").read_text())
    p4 = {**J.notebook_parameters("04_bounds"), **prof.get("04_bounds", {})}
    p5 = {**J.notebook_parameters("05_isolation"), **prof.get("05_isolation", {})}
    test, test_noisy = pipeline.load_dataset("test", A), pipeline.load_dataset("test_noisy", A)
    for v in pipeline.trained_variants(A):
        d = tmp_path / v
        shutil.copytree(pipeline.observer_dir(v, A), d)
        obs = pipeline.load_observer(v, A)
        calibration.calibrate_observer(obs, d, test, test_noisy, sigma=p4["sigma"],
                                       detection_calib_seeds=p4["calib_seeds"], detection_eval_seeds=p4["eval_seeds"],
                                       isolation_calib_seeds=p5["calib_seeds"], isolation_eval_seeds=p5["eval_seeds"],
                                       t_transient=p4["t_transient"], t_c=p5["t_c"], tau_f=p5["tau_f"],
                                       n_lip=p4["n_lip"], lip_seed=p4["lip_seed"], default_rule=p5["default_rule"])
        for section in ("detection", "isolation"):
            book = json.loads((pipeline.observer_dir(v, A) / f"thresholds_{section}.json").read_text())
            mine = json.loads((d / f"thresholds_{section}.json").read_text())
            assert mine["config"] == book["config"], (v, section)
            for k, val in book["values"].items():
                if isinstance(val, (int, float, list)) and not isinstance(val, bool):
                    np.testing.assert_allclose(mine["values"][k], val, rtol=1e-9, err_msg=f"{v} {section} {k}")
                else:
                    assert mine["values"][k] == val, (v, section, k)


def test_the_readme_example_runs(tmp_path, monkeypatch):
    """The README's section on kkl-fdi fit: its declaration file and its Python example, as written there."""
    import re
    import subprocess
    text = (ROOT / "README.md").read_text()
    sec = text[text.index("## `kkl-fdi fit`"):]
    decl, example = re.findall(r"```python\n(.*?)```", sec, re.S)[:2]
    (tmp_path / "vdp.py").write_text(decl)
    (tmp_path / "example.py").write_text(example)
    p = subprocess.run([sys.executable, "example.py"], cwd=tmp_path, capture_output=True, text=True, timeout=600)
    assert p.returncode == 0, p.stderr[-3000:]
    assert float(p.stdout.strip().splitlines()[-1]) >= 10.0          # detected at or after the bias's onset
    assert (tmp_path / "vdp" / "fit.json").exists()


PHASES = '''import numpy as np
from kkl_fdi.systems import Declaration

OMEGA = [1.0, 1.3, 0.7]

def f(x, xp):
    d = x[..., None, :] - x[..., :, None]                 # d[i, j] = θ_j − θ_i
    om = xp.asarray(OMEGA, dtype=x.dtype) if xp is np else xp.tensor(OMEGA, dtype=x.dtype, device=x.device)
    return om + xp.sin(d).sum(-1)

NET = Declaration(f=f, n_x=3, measured=[1, 2], box=(-2.0, 2.0), periodic=True, name="three phases")
'''


def test_a_phase_network_of_ones_own_fits_the_geometry_observer_and_detects_on_wrapped_readings(tmp_path, capsys):
    """periodic=True: the geometry-aware observer, errors on the circle, and detect unwraps the readings."""
    src, out = _file(tmp_path, PHASES, "net.py"), tmp_path / "model"
    small = ["--set", "03_observer.epochs=5", "--set", "03_observer.hidden=32", "--set", "02_data.n_test=8"]
    assert main(["fit", f"{src}:NET", "-o", str(out), "--profile", "quick", *small]) == 0
    assert json.loads(capsys.readouterr().out.strip().splitlines()[-1])["variant"] == "geometry"
    csv, res = tmp_path / "bias.csv", tmp_path / "res.csv"
    assert main(["simulate", "--model", str(out), "--fault", "kind=bias,sensor=2,onset=10,magnitude=1.0",
                 "-o", str(csv)]) == 0
    capsys.readouterr()
    data = np.loadtxt(csv, delimiter=",", skiprows=1)
    data[:, 1:] = np.angle(np.exp(1j * data[:, 1:]))              # as an instrument writes phases: wrapped
    np.savetxt(csv, data, delimiter=",", header="t,y1,y2", comments="", fmt="%.12g")
    assert main(["detect", str(csv), "--model", str(out), "-o", str(res)]) == 0
    summ = json.loads(capsys.readouterr().out)
    assert summ["detected_at"] is not None and summ["detected_at"] >= 10.0 and summ["unwrapped"]["sensors"] == [1, 2]
