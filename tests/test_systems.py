import numpy as np
import pytest
import torch
from scipy.integrate import solve_ivp

from kkl_fdi import kuramoto, make_system
from kkl_fdi.simulate import rk4, time_grid
from kkl_fdi.systems import authors_parameters


def test_authors_form_matches_the_written_equation(system, rng):
    p = authors_parameters()
    x = rng.uniform(-3, 3, 10)
    A, om = np.array(p["A"]), np.array(p["omega"])
    ref = [om[i] + p["K"] / 10 * sum(A[j, i] * np.sin(x[j] - x[i]) for j in range(10)) for i in range(10)]
    np.testing.assert_allclose(system.f(x), ref, rtol=1e-12)


def test_printed_form_matches_the_paper(rng):
    s = kuramoto("printed")
    p = authors_parameters()
    x = rng.uniform(-3, 3, 10)
    A, om = np.array(p["A"]), np.array(p["omega"])
    ref = [om[i] + sum(A[i, j] * np.sin(x[i] - x[j]) for j in range(10)) for i in range(10)]
    np.testing.assert_allclose(s.f(x), ref, rtol=1e-12)


@pytest.mark.parametrize("form", ["authors", "printed", "random"])
def test_rk4_against_solve_ivp(form):
    s = kuramoto(form, n=10, seed=4)
    t = time_grid(5.0, 667)
    x0 = np.random.default_rng(1).uniform(-2, 2, (2, 10))
    x = rk4(s, x0, t)
    for b in range(2):
        ref = solve_ivp(lambda _t, v: s.f(v), (0, 5), x0[b], method="DOP853", t_eval=t,
                        rtol=1e-12, atol=1e-12).y.T
        assert np.abs(x[b] - ref).max() < 1e-7


def test_f_is_shift_invariant_and_periodic(system, rng):
    x = rng.uniform(-5, 5, (20, 10))
    np.testing.assert_allclose(system.f(x + 1.234), system.f(x), atol=1e-12)
    e7 = np.eye(10)[7]
    np.testing.assert_allclose(system.f(x + 2 * np.pi * e7), system.f(x), atol=1e-12)
    # and the shift is not trivially satisfied by a wrong f: a single-node shift changes f
    assert np.abs(system.f(x + 0.5 * e7) - system.f(x)).max() > 1e-2


def test_torch_and_numpy_agree(system, rng):
    x = rng.uniform(-2, 2, (3, 10))
    np.testing.assert_allclose(system.f(torch.as_tensor(x)).numpy(), system.f(x))


def test_random_network_is_seeded():
    a, b, c = kuramoto("random", n=7, seed=3), kuramoto("random", n=7, seed=3), kuramoto("random", n=7, seed=4)
    np.testing.assert_array_equal(a.A, b.A)
    assert not np.allclose(a.A, c.A)
    assert a.n_y == 3


def test_make_system_round_trip(system):
    s2 = make_system(system.config)
    x = np.linspace(-1, 1, 10)
    np.testing.assert_array_equal(s2.f(x), system.f(x))


@pytest.mark.parametrize("kw,name", [
    (dict(form="nope"), "form"),
    (dict(measured=[0, 1]), "measured"),
    (dict(measured=[1, 11]), "measured"),
    (dict(form="random", n=1), "n"),
    (dict(form="authors", n=12), "n"),
])
def test_bad_system_parameters(kw, name):
    with pytest.raises(ValueError, match=f"^{name}:"):
        kuramoto(**kw)


def test_unknown_system():
    with pytest.raises(ValueError, match="^system:"):
        make_system({"system": "lorenz"})


def test_rk4_bad_inputs(system):
    with pytest.raises(ValueError, match="^sigma_w:"):
        rk4(system, np.zeros(10), time_grid(1, 10), sigma_w=-1)
    with pytest.raises(ValueError, match="^n_samples:"):
        time_grid(1.0, 1)
    with pytest.raises(ValueError, match="^x0:"):
        rk4(system, np.zeros(9), time_grid(1, 10))


def test_variants_for_a_system():
    """The geometry-aware observer applies only to phase networks."""
    from kkl_fdi.book.pipeline import variants_for
    from kkl_fdi.systems import kuramoto, rossler
    assert variants_for(kuramoto("authors")) == ["paper", "geometry"]
    assert variants_for(rossler()) == ["paper"]


def test_describe_names_every_kind_with_its_parameters():
    """faults.describe: one phrase per fault, for titles, legends and the command line."""
    from kkl_fdi.faults import FIG2_CASES, KINDS, Fault, describe
    assert describe([]) == "no fault"
    assert describe([Fault("bias", 2, onset=5.0, magnitude=0.5)]) == "bias of 0.5 on sensor 2 from 5 s"
    assert describe(FIG2_CASES["b"]["faults"]).count(";") == 1
    for k in KINDS:
        text = Fault(k, 3, onset=2.5, magnitude=1.0 if k == "stuck" else 0.2).describe()
        assert "sensor 3" in text and "from 2.5 s" in text, text
    assert "×1.2" in Fault("gain", 1, magnitude=0.2).describe()
