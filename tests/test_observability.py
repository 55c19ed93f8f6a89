"""The sliding-window observability Gramian (:mod:`kkl_fdi.observability`): in closed form on a linear
oscillator, its Cramér–Rao bound against a least-squares fit, the Kuramoto network's weakly observable
moments, and its refusals."""
import numpy as np
import pytest
import torch

from kkl_fdi import kuramoto
from kkl_fdi.observability import local_bound, step_jacobians, window_gramian
from kkl_fdi.simulate import rk4
from kkl_fdi.systems import System


class Oscillator(System):
    """ẋ = A x with A = [[0, 1], [−ω², 0]], the position measured."""

    def __init__(self, omega=2.0, measured=(0,)):
        super().__init__(name="oscillator", n_x=2, measured=measured, box=(-1.0, 1.0), config={})
        self.A = np.array([[0.0, 1.0], [-omega ** 2, 0.0]])

    def f_torch(self, x):
        return x @ torch.as_tensor(self.A.T, dtype=x.dtype, device=x.device)


def _closed_form(omega, taus):
    """Σ_m Φ(τ_m)ᵀ cᵀ c Φ(τ_m) with c Φ(τ) = [cos ωτ, sin(ωτ)/ω], the oscillator's sampled Gramian."""
    row = np.stack([np.cos(omega * taus), np.sin(omega * taus) / omega], axis=-1)
    return row.T @ row


def test_the_window_gramian_of_a_linear_oscillator_is_its_sampled_gramian_in_closed_form():
    omega, dt = 2.0, 0.01
    sys_ = Oscillator(omega)
    t = np.arange(0, 3.0 + 1e-9, dt)
    x = rk4(sys_, np.array([[0.3, -0.2]]), t)
    obs = window_gramian(sys_, t, x, window=1.0, every=50, device="cpu")
    M = obs.samples
    assert M == 101
    want = _closed_form(omega, np.arange(M) * dt)
    # the RK4 step is e^{Aδ} to O(δ⁵) per step: the same Gramian at every start of a linear system
    for k in range(obs.t_start.size):
        np.testing.assert_allclose(obs.gramian[0, k], want, rtol=1e-6, atol=1e-8)
    # the sampled sum approaches the continuous Gramian / δ: ∫₀ᵀ cos² = T/2 + sin(2ωT)/(4ω)
    T = (M - 1) * dt
    assert abs(obs.gramian[0, 0, 0, 0] * dt - (T / 2 + np.sin(2 * omega * T) / (4 * omega))) < 2 * dt
    assert np.all(obs.eig_min > 0) and np.all(np.isfinite(obs.cond))


def test_the_local_bound_is_the_spread_of_the_least_squares_estimate_of_the_window_start():
    """σ_v √diag(W⁻¹) is the standard deviation of the best unbiased estimate of x_k from the window's
    noisy readings: measured over 4000 noise draws of a least-squares fit of the oscillator."""
    omega, dt, sigma_v = 2.0, 0.02, 0.05
    sys_ = Oscillator(omega)
    t = np.arange(0, 1.0 + 1e-9, dt)
    x = rk4(sys_, np.array([[0.5, 0.1]]), t)
    obs = window_gramian(sys_, t, x, window=1.0, device="cpu")
    b = local_bound(obs, sigma_v)[0, 0]
    H = np.stack([np.cos(omega * t), np.sin(omega * t) / omega], axis=-1)       # y = H x₀ exactly (linear)
    rng = np.random.default_rng(0)
    y = x[0, :, 0] + sigma_v * rng.standard_normal((4000, t.size))
    est = np.linalg.lstsq(H, y.T, rcond=None)[0].T
    np.testing.assert_allclose(est.std(0), b, rtol=0.05)
    # the state at the window's end, x(T) = Φ(T) x₀: its estimate's spread is the bound at="end"
    T = t[-1]
    Phi = np.array([[np.cos(omega * T), np.sin(omega * T) / omega], [-omega * np.sin(omega * T), np.cos(omega * T)]])
    np.testing.assert_allclose((est @ Phi.T).std(0), local_bound(obs, sigma_v, at="end")[0, 0], rtol=0.05)
    assert np.isclose(obs.t_end[0], T)
    # a bound that ignored the sensitivity (σ_v / √M for both coordinates) would be far off on the velocity
    assert b[1] > 2 * sigma_v / np.sqrt(t.size)


def test_an_unobservable_direction_gives_an_infinite_bound():
    """ẋ = 0 with only x₁ measured: x₂ never reaches the readings."""

    class Still(System):
        def __init__(self):
            super().__init__(name="still", n_x=2, measured=(0,), box=(-1.0, 1.0), config={})

        def f_torch(self, x):
            return torch.zeros_like(x)

    t = np.linspace(0, 1, 51)
    obs = window_gramian(Still(), t, np.zeros((1, t.size, 2)), window=0.5, device="cpu")
    b = local_bound(obs, 0.1)
    assert np.all(np.isinf(b[..., 1])) and np.all(np.isfinite(b[..., 0]))
    assert np.allclose(b[..., 0], 0.1 / np.sqrt(obs.samples))


def test_the_step_jacobians_of_the_kuramoto_network_match_autograd():
    sys_ = kuramoto()
    t = np.linspace(0, 0.3, 41)
    rng = np.random.default_rng(1)
    x = rk4(sys_, rng.uniform(-2, 2, (2, 10)), t)
    D = step_jacobians(sys_, t, x, device="cpu")
    from kkl_fdi.simulate import rk4_step
    dt = float(t[1] - t[0])
    J = torch.autograd.functional.jacobian(lambda z: rk4_step(sys_.f_torch, z, dt),
                                           torch.as_tensor(x[1, 7]))
    np.testing.assert_allclose(D[1, 7], J.numpy(), atol=1e-8)


def test_the_gramian_refuses_bad_input_naming_the_parameter():
    sys_ = Oscillator()
    t = np.linspace(0, 1, 51)
    x = np.zeros((1, t.size, 2))
    with pytest.raises(ValueError, match="window"):
        window_gramian(sys_, t, x, window=0.0)
    with pytest.raises(ValueError, match="window"):
        window_gramian(sys_, t, x, window=5.0)
    with pytest.raises(ValueError, match="every"):
        window_gramian(sys_, t, x, every=0)
    with pytest.raises(ValueError, match="x: expected"):
        window_gramian(sys_, t, x[:, :10])
    with pytest.raises(ValueError, match="x: the trajectory"):
        window_gramian(sys_, t, np.full_like(x, np.nan))
    obs = window_gramian(sys_, t, x, window=0.5)
    with pytest.raises(ValueError, match="sigma_v"):
        local_bound(obs, 0.0)
    with pytest.raises(ValueError, match="at:"):
        local_bound(obs, 0.1, at="middle")
    with pytest.raises(ValueError, match="coords"):
        local_bound(obs, 0.1, coords=[2])


def test_the_pcrb_of_a_linear_gaussian_system_is_the_kalman_filters_error():
    """Linear and Gaussian: the posterior Cramér–Rao bound is the Kalman filter's covariance, and that
    filter's measured error over many noise draws meets it."""
    from test_pf import Linear, _kalman

    from kkl_fdi.observability import pcrb
    s = Linear([[0.0, 1.0], [-1.0, -0.2]])
    t = np.arange(300) * 0.01
    sigma_w, sigma_v = 0.3, 0.05
    rng = np.random.default_rng(3)
    x0 = np.array([0.5, -0.3]) + np.array([0.0, np.sqrt(4 / 12)]) * rng.standard_normal((400, 2))
    x0[:, 1] = rng.uniform(-1, 1, 400)                                   # the unmeasured state from the box
    x = rk4(s, x0, t, sigma_w=sigma_w, seed=6)
    y = x[..., :1] + sigma_v * rng.standard_normal(x[..., :1].shape)
    kf, sd = _kalman(s, t, y, sigma_w, sigma_v)
    P0 = np.diag([1e6, 4 / 12])          # the measured state: a flat prior, so the first reading sets it
    b = np.sqrt(pcrb(s, t, x[:1], sigma_w, sigma_v, P0=P0))[0]
    np.testing.assert_allclose(b[1:], sd[0, 1:], rtol=0.02)
    measured = np.sqrt(np.mean((kf - x) ** 2, axis=0))                  # (T, 2) over the draws
    late = t >= 0.5
    np.testing.assert_allclose(measured[late], b[late], rtol=0.15)
    # from the truth the bound starts at 0 and meets the prior's once the start is forgotten
    b0 = np.sqrt(pcrb(s, t, x[:1], sigma_w, sigma_v))[0]
    assert b0[0, 1] == 0 and b0[5, 1] < 0.5 * b[5, 1]
    assert abs(b0[-1, 1] / b[-1, 1] - 1) < 0.05
    with pytest.raises(ValueError, match="P0"):
        pcrb(s, t, x[:1], sigma_w, sigma_v, P0=-np.eye(2))
    with pytest.raises(ValueError, match="sigma_v"):
        pcrb(s, t, x[:1], sigma_w, 0.0)
