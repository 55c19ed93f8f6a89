"""The reference particle filter (:mod:`kkl_fdi.pf`): exact against a Kalman filter on a linear-Gaussian
system, on the torus for the Kuramoto network, and its refusals."""
import numpy as np
import pytest
import torch

from kkl_fdi import kuramoto
from kkl_fdi.pf import ESS_FLOOR, particle_filter
from kkl_fdi.simulate import rk4, rk4_step
from kkl_fdi.systems import System
from kkl_fdi.utils import wrap


class Linear(System):
    """ẋ = M x, the first coordinate measured; declared periodic so that the torus filter takes it (its
    posteriors stay far narrower than 2π, where the circle and the line agree)."""

    def __init__(self, M, periodic=True):
        super().__init__(name="linear", n_x=2, measured=(0,), box=(-1.0, 1.0), config={})
        self.M = np.asarray(M, dtype=np.float64)
        self.periodic = periodic

    def f_torch(self, x):
        return x @ torch.as_tensor(self.M.T, dtype=x.dtype, device=x.device)

    def f_numpy(self, x):
        return x @ self.M.T


def _kalman(system, t, y, sigma_w, sigma_v):
    """The exact filter of the same discrete model: x_{k+1} = Φ x_k + Γ w_k (the RK4 step is linear in x
    and in the w it holds over the step), started as the particle filter is (measured: N(y_0, σ_v²);
    unmeasured: the box's mean and variance)."""
    dt = float(t[1] - t[0])
    f = system.f_numpy
    eye = np.eye(2)
    Phi = rk4_step(f, eye, dt).T                      # rows of the batch are the images of the basis
    Gam = rk4_step(f, np.zeros((2, 2)), dt, w=eye).T
    Q = sigma_w ** 2 * Gam @ Gam.T
    C = system.output_matrix()
    lo, hi = system.box
    out = np.empty((y.shape[0], t.size, 2))
    sd = np.empty((y.shape[0], t.size, 2))
    for b in range(y.shape[0]):
        m = np.array([y[b, 0, 0], 0.5 * (lo + hi)])
        P = np.diag([sigma_v ** 2, (hi - lo) ** 2 / 12.0])
        out[b, 0], sd[b, 0] = m, np.sqrt(np.diag(P))
        for k in range(1, t.size):
            m, P = Phi @ m, Phi @ P @ Phi.T + Q
            S = C @ P @ C.T + sigma_v ** 2
            K = P @ C.T / S
            m = m + (K * (y[b, k] - C @ m)).ravel()
            P = (eye - K @ C) @ P
            out[b, k], sd[b, k] = m, np.sqrt(np.diag(P))
    return out, sd


def test_the_particle_filter_matches_the_kalman_filter_on_a_linear_gaussian_system():
    s = Linear([[0.0, 1.0], [-1.0, -0.2]])
    t = np.arange(400) * 0.01
    sigma_w, sigma_v = 0.3, 0.05
    x = rk4(s, np.array([[0.5, -0.3], [-0.4, 0.6], [0.1, 0.9], [-0.8, -0.2]]), t, sigma_w=sigma_w, seed=4)
    y = x[..., :1] + sigma_v * np.random.default_rng(5).standard_normal(x[..., :1].shape)
    kf, sd = _kalman(s, t, y, sigma_w, sigma_v)
    pf = particle_filter(s, t, y, sigma_w, sigma_v, n_particles=2000, seed=1)
    late = t >= 2.0
    gap = np.sqrt(np.mean((pf.x_hat[:, late, 1] - kf[:, late, 1]) ** 2))
    assert gap < 0.25 * sd[:, late, 1].mean(), (gap, sd[:, late, 1].mean())
    rmse_pf = np.sqrt(np.mean((pf.x_hat[:, late, 1] - x[:, late, 1]) ** 2))
    rmse_kf = np.sqrt(np.mean((kf[:, late, 1] - x[:, late, 1]) ** 2))
    assert abs(rmse_pf / rmse_kf - 1) < 0.15, (rmse_pf, rmse_kf)
    assert pf.x_hat.shape == x.shape and (pf.collapses == 0).all() and (pf.resamples > 0).all()
    # the test can fail: a filter that ignores the readings after the first is far from the Kalman filter
    blind = particle_filter(s, t, np.repeat(y[:, :1], t.size, axis=1), sigma_w, sigma_v, n_particles=2000)
    assert np.sqrt(np.mean((blind.x_hat[:, late, 1] - kf[:, late, 1]) ** 2)) > 2 * gap


def test_the_particle_filter_from_the_truth_tracks_the_kuramoto_network_on_the_circle():
    s = kuramoto()
    t = np.arange(150) * 0.0075
    sw = 0.5          # process noise large enough that the readings, not the known start, carry the estimate
    x = rk4(s, np.random.default_rng(2).uniform(-2, 2, (1, s.n_x)), t, sigma_w=sw, seed=3)
    y = s.h(x) + 0.02 * np.random.default_rng(6).standard_normal(s.h(x).shape)
    pf = particle_filter(s, t, y, sw, 0.02, n_particles=1000, seed=0, x0=x[:, 0])
    un = [j for j in range(s.n_x) if j not in s.measured]
    me = list(s.measured)
    open_loop = rk4(s, x[:, 0], t)             # the known start alone, without the readings
    err = {name: np.sqrt(np.mean(wrap(xh[..., me] - x[..., me]) ** 2)) for name, xh in (("pf", pf.x_hat),
                                                                                          ("open", open_loop))}
    assert err["pf"] < 0.6 * err["open"] and err["pf"] < 0.02, err
    assert np.sqrt(np.mean(wrap(pf.x_hat[..., un] - x[..., un]) ** 2)) < 0.1
    assert np.isfinite(pf.x_hat).all() and pf.ess_min.min() >= 1.0 and pf.seconds_per_sample > 0
    # the weights follow the readings: readings frozen at the first one drag the measured phases away
    frozen = particle_filter(s, t, np.repeat(y[:, :1], t.size, axis=1), sw, 0.02, n_particles=1000, x0=x[:, 0])
    assert np.sqrt(np.mean(wrap(frozen.x_hat[..., me] - x[..., me]) ** 2)) > 0.05
    # from the prior: the counts of a run are reported per record, whatever the filter found
    prior = particle_filter(s, t[:40], y[:, :40], 0.02, 0.02, n_particles=500, seed=1)
    assert prior.collapses.shape == prior.resamples.shape == (1,) and prior.collapses[0] <= 40
    with pytest.raises(ValueError, match="x0"):
        particle_filter(s, t, y, 0.02, 0.02, n_particles=10, x0=x[0, 0])
    assert ESS_FLOOR > 1


def test_the_particle_filter_refuses_bad_input_naming_the_parameter():
    s = kuramoto()
    t = np.arange(10) * 0.0075
    y = np.zeros((1, 10, s.n_y))
    for kw, name in ((dict(n_particles=0), "n_particles"), (dict(n_particles=2.5), "n_particles"),
                     (dict(sigma_v=0.0), "sigma_v"), (dict(sigma_w=-1.0), "sigma_w"), (dict(roughen=-0.1), "roughen"),
                     (dict(roughen=1.0), "roughen")):
        args = {**dict(sigma_w=0.02, sigma_v=0.02, n_particles=10), **kw}
        with pytest.raises(ValueError, match=name):
            particle_filter(s, t, y, **args)
    with pytest.raises(ValueError, match="system"):
        particle_filter(Linear(np.eye(2), periodic=[]), t, np.zeros((1, 10, 1)), 0.1, 0.1, 10)
    with pytest.raises(ValueError, match="y: expected readings of shape"):
        particle_filter(s, t, y[:, :5], 0.02, 0.02, 10)
    bad = y.copy()
    bad[0, 3, 1] = np.nan
    with pytest.raises(ValueError, match="finite"):
        particle_filter(s, t, bad, 0.02, 0.02, 10)
