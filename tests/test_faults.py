"""Fault signals φ_i(t) and ζ_i(t) (book eq-system, the paper's system_output): :mod:`kkl_fdi.faults`."""

import numpy as np
import pytest

from kkl_fdi.faults import FIG2_CASES, Fault, apply, make_faults

T_GRID = np.arange(0, 3000) * 0.01


def test_bias_and_failure_shapes():
    z = Fault("bias", 2, onset=5.0, magnitude=0.7).zeta(T_GRID)
    assert np.all(z[T_GRID < 5] == 0) and np.all(z[T_GRID >= 5] == 0.7)
    phi = Fault("failure", 1, onset=10.0).phi(T_GRID)
    assert np.all(phi[T_GRID < 10] == 1) and np.all(phi[T_GRID >= 10] == 0)


def test_sigmoid_is_continuous_zero_at_onset_and_reaches_magnitude():
    f = Fault("sigmoid", 1, onset=5.0, magnitude=2.0, rate=2.0)
    z = f.zeta(T_GRID)
    assert np.all(z[T_GRID <= 5.0] == 0)
    assert np.max(np.abs(np.diff(z))) < 0.02          # no jump anywhere
    assert z[-1] == pytest.approx(2.0, rel=1e-3)
    assert np.all(np.diff(z[T_GRID >= 5]) >= -1e-12)  # monotone


def test_the_field_kinds_follow_their_definitions():
    y = np.stack([np.linspace(0.0, 30.0, T_GRID.size), np.cos(T_GRID)], axis=-1)   # (T, 2): a drifting phase
    k5 = int(np.searchsorted(T_GRID, 5.0))
    stuck, _, _ = apply(T_GRID, y, [{"kind": "stuck", "sensor": 1, "onset": 5.0}])
    assert np.allclose(stuck[k5:, 0], y[k5 - 1, 0], rtol=0, atol=1e-12) and np.array_equal(stuck[:k5], y[:k5])
    assert np.array_equal(stuck[:, 1], y[:, 1])
    gain, _, _ = apply(T_GRID, y, [{"kind": "gain", "sensor": 1, "onset": 5.0, "magnitude": 0.2}])
    assert np.allclose(gain[k5:, 0] - y[k5 - 1, 0], 1.2 * (y[k5:, 0] - y[k5 - 1, 0]))
    drift = Fault("drift", 1, onset=5.0, magnitude=0.05).zeta(T_GRID)
    assert np.all(drift[:k5] == 0) and drift[-1] == pytest.approx(0.05 * (T_GRID[-1] - 5.0))
    inter = Fault("intermittent", 1, onset=5.0, magnitude=0.5, frequency=0.5).zeta(T_GRID)
    on_s = T_GRID[inter > 0] - 5.0
    assert set(np.unique(inter)) == {0.0, 0.5} and np.all((on_s % 2.0) < 1.0) and on_s.min() == pytest.approx(0.0)
    with pytest.raises(ValueError, match="^y:"):
        Fault("stuck", 1).zeta(T_GRID)
    with pytest.raises(ValueError, match="^magnitude:"):
        Fault("stuck", 1, magnitude=0.3)
    with pytest.raises(ValueError, match="^magnitude:"):
        Fault("gain", 1, magnitude=-1.5)


@pytest.mark.parametrize("kind", ["noise", "sinusoid"])
def test_growing_amplitude(kind):
    f = Fault(kind, 3, onset=5.0, magnitude=5.0, rate=0.1, frequency=1.0, seed=1)
    z = f.zeta(T_GRID)
    assert np.all(z[T_GRID < 5] == 0)
    stat = np.std if kind == "noise" else (lambda a: np.abs(a).max())
    early = stat(z[(T_GRID >= 5) & (T_GRID < 7)])
    late = stat(z[(T_GRID >= 20)])
    assert early < 1.2 and 4.0 < late < 6.0     # amplitude grows from 0 to 5 over 1/rate = 10 s
    if kind == "sinusoid":
        assert late == pytest.approx(5.0, rel=1e-3)


def test_faults_compose_and_validate():
    t = T_GRID
    y0 = np.ones((t.size, 5))
    y, phi, zeta = apply(t, y0, make_faults(FIG2_CASES["b"]["faults"]))
    assert np.all(y[t < 5] == 1)
    assert np.all(y[(t >= 5), 0] == 2) and np.all(y[(t >= 5) & (t < 15), 4] == 1) and np.all(y[t >= 15, 4] == 2)
    y, *_ = apply(t, y0, [Fault("failure", 4, onset=10.0)])
    assert np.all(y[t >= 10, 3] == 0) and np.all(y[:, 2] == 1)
    for kw, name in ((dict(kind="spike", sensor=1), "kind"), (dict(kind="bias", sensor=0), "sensor"),
                     (dict(kind="sigmoid", sensor=1, rate=0), "rate"),
                     (dict(kind="bias", sensor=1, onset=-1), "onset")):
        with pytest.raises(ValueError, match=f"^{name}:"):
            Fault(**kw)
    with pytest.raises(ValueError, match="^sensor:"):
        apply(t, y0, [Fault("bias", 6)])
