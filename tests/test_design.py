import numpy as np
import pytest
from scipy.integrate import solve_ivp

from kkl_fdi import ObserverDesign


def test_paper_design_checks(design):
    ch = design.checks()
    assert ch["hurwitz"] and ch["controllable"]
    assert ch["n_z"] == 105
    assert ch["kappa_V"] == pytest.approx(1.0)
    assert ch["c"] == pytest.approx(15.0)
    assert ch["norm_B"] == pytest.approx(np.sqrt(21))
    np.testing.assert_allclose(np.diag(design.A)[::5], np.linspace(-15, -21, 21))


def test_repeated_eigenvalue_is_not_controllable():
    d = ObserverDesign(1, 2, (-3.0, -3.0), n_z=4, allow_small_nz=True)
    assert not d.checks()["controllable"]


@pytest.mark.parametrize("kw,name", [
    (dict(lambda_range=(-1.0, 2.0)), "lambda_range"),
    (dict(lambda_range=(0.0, -2.0)), "lambda_range"),
    (dict(n_z=50), "n_z"),
    (dict(n_z=104), "n_z"),
])
def test_bad_design(kw, name):
    with pytest.raises(ValueError, match=f"^{name}:"):
        ObserverDesign(10, 5, **kw)


def test_small_nz_with_override():
    assert ObserverDesign(10, 5, n_z=50, allow_small_nz=True).m == 10


def test_foh_filter_is_exact_for_piecewise_linear_input(design, rng):
    dt, T = 0.0075, 60
    y = np.cumsum(rng.normal(size=(T, 5)), 0) * 0.1
    t = dt * np.arange(T)
    z = design.filter(y, dt, z0="zero")
    yi = lambda s: np.array([np.interp(s, t, y[:, i]) for i in range(5)])  # noqa: E731
    ref = solve_ivp(lambda s, v: design.A @ v + design.B @ yi(s), (0, t[-1]), np.zeros(105), t_eval=t,
                    rtol=1e-11, atol=1e-13, max_step=dt / 4).y.T
    assert np.abs(z - ref).max() < 1e-8


def test_filter_shift_identity(design, rng):
    """A common shift c of the outputs moves z by c (−A)^{-1} B 1 (steady start)."""
    y = rng.normal(size=(3, 200, 5))
    c = 2.5
    dz = design.filter(y + c, 0.0075) - design.filter(y, 0.0075)
    g = np.linalg.solve(-design.A, design.B @ np.ones(5))
    np.testing.assert_allclose(dz, np.broadcast_to(c * g, dz.shape), atol=1e-12)
    np.testing.assert_allclose(design.shift_vectors().sum(0), g)


def test_readout_inverts_shift_vectors(design):
    G = design.shift_vectors()
    w = design.readout_weights()
    lev = (G.reshape(5, 21, 5) * w[None, :, None]).sum(1)
    np.testing.assert_allclose(lev, np.eye(5), atol=1e-12)


def test_online_step_equals_whole_record_filter(design, rng):
    y = rng.normal(size=(50, 5))
    z = design.filter(y, 0.01)
    co = design.foh_coefficients(0.01)
    zk = design.steady_state(y[0])
    for k in range(1, 50):
        zk = design.step(zk, y[k - 1], y[k], co)
    np.testing.assert_allclose(zk, z[-1], atol=1e-12)


def test_filter_bad_inputs(design):
    with pytest.raises(ValueError, match=r"^y:"):
        design.filter(np.zeros((1, 5)), 0.01)
    with pytest.raises(ValueError, match=r"^dt:"):
        design.filter(np.zeros((4, 5)), 0.0)
    with pytest.raises(ValueError, match="^z0:"):
        design.filter(np.zeros((4, 5)), 0.01, z0="bogus")
