"""A system declared in the user's own file (issue 27): ``path/to/file.py:Name`` through the same mechanism as
the package's systems, recorded with the file's hash, refused when the file changes, and every bad input
refused in one line that names the file and the problem."""
import numpy as np
import pytest

from kkl_fdi.simulate import rk4, time_grid
from kkl_fdi.systems import Declared, SystemFileError, load_system, make_system

VDP = '''
from kkl_fdi.systems import Declaration

def f(x, xp):
    """The Van der Pol oscillator, mu = 1."""
    return xp.stack([x[..., 1], -x[..., 0] + (1 - x[..., 0] ** 2) * x[..., 1]], -1)

VDP = Declaration(f=f, n_x=2, measured=[1], box=(-2.0, 2.0), name="van der pol")
'''


def _write(tmp_path, text, name="vdp.py"):
    p = tmp_path / name
    p.write_text(text)
    return p


def test_a_declared_system_simulates_and_is_rebuilt_from_its_config(tmp_path):
    p = _write(tmp_path, VDP)
    s = load_system(f"{p}:VDP")
    assert isinstance(s, Declared) and s.n_x == 2 and s.measured == (0,) and s.n_y == 1
    t = time_grid(5.0, 501)
    x = rk4(s, np.array([[1.0, 0.0], [-0.5, 0.5]]), t)
    assert np.isfinite(x).all() and np.abs(x).max() < 3.0
    assert s.config["sha256"] and s.config["file"] == str(p.resolve())
    again = make_system(s.config)
    np.testing.assert_allclose(rk4(again, x[:, 0], t), x)
    import torch
    np.testing.assert_allclose(s.f(torch.as_tensor(x[0])).numpy(), s.f(x[0]))


def test_the_package_systems_resolve_through_the_same_mechanism():
    k = load_system("kkl_fdi.systems:kuramoto", form="random", n=4, seed=3)
    assert k.n_x == 4 and make_system(k.config).config == k.config
    r = load_system("kkl_fdi.systems:rossler")
    assert make_system({"system": "rossler"}).config == r.config


def test_a_changed_file_is_refused(tmp_path):
    p = _write(tmp_path, VDP)
    cfg = load_system(f"{p}:VDP").config
    p.write_text(VDP.replace("(1 - x[..., 0] ** 2)", "(2 - x[..., 0] ** 2)"))
    with pytest.raises(SystemFileError, match=r"vdp\.py: has changed since"):
        make_system(cfg)


@pytest.mark.parametrize("text, ref_name, match", [
    (None, "VDP", "does not exist"),
    (VDP, "Nope", "has no 'Nope'; it has VDP"),
    (VDP.replace("xp.stack([x[..., 1], -x[..., 0] + (1 - x[..., 0] ** 2) * x[..., 1]], -1)", "x[..., :1]"),
     "VDP", r"returns shape \(66, 1\) on a numpy batch of shape \(66, 2\)"),
    (VDP.replace("xp.stack([x[..., 1], -x[..., 0] + (1 - x[..., 0] ** 2) * x[..., 1]], -1)",
                 "(x > 0).astype(int) if xp.__name__ == 'numpy' else (x > 0).int()"), "VDP", "returns int"),
    (VDP.replace("xp.stack([x[..., 1], -x[..., 0] + (1 - x[..., 0] ** 2) * x[..., 1]], -1)", "x / (x[..., :1] - 2.0)"),
     "VDP", "not finite on the box"),
    (VDP.replace("measured=[1]", "measured=[3]"), "VDP", r"measured must list distinct coordinates in 1\.\.2"),
    (VDP.replace("box=(-2.0, 2.0)", "box=(1.0, 1.0)"), "VDP", "box .* is empty"),
    (VDP + "\nX = 3\n", "X", "is a int, not a kkl_fdi.systems.Declaration"),
    ("raise RuntimeError('broken')\n", "VDP", "importing it failed: RuntimeError: broken"),
])
def test_bad_declarations_are_refused_naming_the_file_and_the_problem(tmp_path, text, ref_name, match):
    p = tmp_path / "vdp.py" if text is None else _write(tmp_path, text)
    with pytest.raises(SystemFileError, match=match) as e:
        load_system(f"{p}:{ref_name}")
    assert "vdp.py" in str(e.value) and "\n" not in str(e.value)


def test_a_reference_without_a_name_is_refused():
    with pytest.raises(SystemFileError, match="expected path/to/file.py:Name"):
        load_system("some_file.py")
    with pytest.raises(SystemFileError, match="cannot be imported"):
        load_system("no_such_module_here:X")


def test_simulate_writes_a_faulty_record_of_a_declared_system_and_refuses_a_bad_one(tmp_path, capsys):
    import json

    from kkl_fdi.cli import main
    p = _write(tmp_path, VDP)
    out = tmp_path / "rec.csv"
    assert main(["simulate", "--system", f"{p}:VDP", "--fault", "kind=bias,sensor=1,onset=2,magnitude=0.5",
                 "--t-end", "4", "-o", str(out)]) == 0
    info = json.loads(capsys.readouterr().out.strip().splitlines()[-1])
    rows = np.loadtxt(out, delimiter=",", skiprows=1)
    assert out.read_text().splitlines()[0] == "t,y1" and rows.shape == (info["samples"], 2)
    assert np.isfinite(rows).all()
    for argv, match in ((["--system", f"{p}:Nope"], "has no 'Nope'"),
                        (["--system", f"{tmp_path / 'missing.py'}:VDP"], "does not exist"),
                        (["--system", f"{p}:VDP", "--model", str(tmp_path)], "not both")):
        assert main(["simulate", *argv, "--case", "a", "-o", str(tmp_path / "x.csv")]) == 2
        err = capsys.readouterr().err
        assert match in err and err.count("\n") == 1 and not (tmp_path / "x.csv").exists()
    assert main(["simulate", "--system", f"{p}:VDP", "--fault", "kind=bias,sensor=2,onset=1,magnitude=1",
                 "-o", str(tmp_path / "x.csv")]) == 2
    assert "sensors 1..1" in capsys.readouterr().err


def test_simulate_refuses_a_trajectory_that_diverges_instead_of_writing_nans(tmp_path, capsys):
    from kkl_fdi.cli import main
    p = _write(tmp_path, VDP.replace("-x[..., 0] + (1 - x[..., 0] ** 2) * x[..., 1]", "-x[..., 0] ** 3"))
    out = tmp_path / "o.csv"
    assert main(["simulate", "--system", f"{p}:VDP", "--fault", "kind=bias,sensor=1,onset=1,magnitude=1",
                 "--sigma", "1e6", "--t-end", "2", "-o", str(out)]) == 2
    err = capsys.readouterr().err
    assert "not finite" in err and "nothing written" in err and not out.exists()
    assert main(["simulate", "--system", f"{tmp_path}:VDP", "--case", "a", "-o", str(out)]) == 2
    assert "is a folder" in capsys.readouterr().err
