"""The limit study's pieces: signatures through the z-filter, the CUSUM delay formulas, σ_eff."""
import math

import numpy as np
import pytest

from kkl_fdi import limit
from kkl_fdi.design import ObserverDesign
from kkl_fdi.simulate import PAPER_DT


def test_a_step_on_sensor_i_moves_z_exactly_along_its_direction():
    """The z-filter is linear in y: a bias on sensor i changes only the filters of output i (z[k·n_y + i]),
    by the same amount whatever the record, and twice as much for twice the bias."""
    d = ObserverDesign(10, 5)
    rng = np.random.default_rng(0)
    dt, T = PAPER_DT, 800
    t = dt * np.arange(T)
    y = np.cumsum(0.01 * rng.standard_normal((2, T, 5)), axis=1)
    step = (t >= 2.0).astype(float)
    for i in range(5):
        yb = y.copy()
        yb[..., i] += 0.3 * step
        dz = d.filter(yb, dt) - d.filter(y, dt)
        own = np.arange(d.n_z) % 5 == i
        assert np.abs(dz[..., ~own]).max() < 1e-12
        assert np.abs(dz[..., own]).max() > 1e-3
        np.testing.assert_allclose(dz[0], dz[1], atol=1e-12)          # the same for every record
        yb2 = y.copy()
        yb2[..., i] += 0.6 * step
        np.testing.assert_allclose(d.filter(yb2, dt) - d.filter(y, dt), 2 * dz, atol=1e-12)


def test_siegmund_matches_the_cusum_tables():
    """One-sided CUSUM with k = 0.5, h = 4 (standardised): ARL0 ≈ 336 and ARL ≈ 8.4 at a one-σ shift."""
    assert limit.siegmund_arl(0.0, 0.5, 4.0) == pytest.approx(336, rel=0.02)
    assert limit.siegmund_arl(1.0, 0.5, 4.0) == pytest.approx(8.38, rel=0.02)
    # the matched test's delay falls with the square of the shift, as Lorden's
    d1 = limit.siegmund_step_delay(1.0, 0.02, 0.02, 1.0, 1e5)
    d2 = limit.siegmund_step_delay(1.0, 0.04, 0.02, 1.0, 1e5)
    assert 3 < d1 / d2 < 5
    assert limit.siegmund_step_delay(0.0, 1.0, 0.02, 1.0, 1e5) == math.inf


def test_information_delay_of_a_constant_shift_is_lordens():
    dt, A = 0.0075, 4e5
    t = dt * np.arange(4000)
    mu = np.where(t[:, None] >= 5.0, 0.01, 0.0) * np.array([[1.0, 0.0]])
    d = limit.information_delay(mu, np.array([0.02, 0.02]), t, 5.0, A)
    assert d == pytest.approx(limit.lorden_step_delay(1.0, 0.01, 0.02, dt, A), abs=1.5 * dt)
    fading = mu * np.exp(-(t[:, None] - 5.0).clip(0) / 0.05)     # a signature that fades: never enough
    assert limit.information_delay(fading, np.array([0.02, 0.02]), t, 5.0, A) is None


def test_long_run_sd_sees_correlation():
    rng = np.random.default_rng(1)
    w = rng.standard_normal((20, 20000, 1))
    assert limit.long_run_sd(w, 100)[0] == pytest.approx(1.0, rel=0.1)
    ar = np.zeros_like(w)                                         # AR(1), φ = 0.9: σ_lr = 1/(1 − φ) = 10
    for k in range(1, w.shape[1]):
        ar[:, k] = 0.9 * ar[:, k - 1] + w[:, k]
    assert limit.long_run_sd(ar, 500)[0] == pytest.approx(10.0, rel=0.15)
