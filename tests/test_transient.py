"""The transient-matched test on the KKL residual (kkl_fdi.transient): its signature against a step simulated
through the observer, its step response against the z-filter itself, and a detection on the shipped
observer."""
import numpy as np
import pytest

from kkl_fdi import KKLObserver
from kkl_fdi import transient as TR
from kkl_fdi.cli import shipped_observer
from kkl_fdi.scenario import simulate_case


def test_the_step_response_is_the_z_filters_own(design):
    dt, n, j0 = 0.008, 400, 37
    psi = TR.step_response(design, dt, n - j0)
    y = np.zeros((n, design.n_y))
    y[j0:, 2] = 1.0                                      # a unit step on sensor 3 at sample j0
    z = design.filter(y, dt, z0="zero").reshape(n, design.m, design.n_y)
    np.testing.assert_allclose(z[j0:, :, 2].T, psi, rtol=0, atol=1e-13)
    assert np.all(z[:, :, [0, 1, 3, 4]] == 0)
    np.testing.assert_allclose(psi[:, -1], 1 / np.abs(design.lambdas), rtol=1e-12)   # its steady value


def test_the_signature_is_the_residuals_response_to_a_small_step(model):
    """Δe/b of the whole observer (z-filter and decoder) after a step of b on one sensor is the signature
    e_i − J(z) ψ_i(ℓ), sample by sample over the window; a steady-gain signature would miss the onset."""
    _, obs = model
    rec = simulate_case(obs.system, [], sigma=0.0, seed=3, t_end=6.0, dt=obs.meta["dt"])
    t, y = rec["t"], rec["y"]
    j0, i, b, W = 400, 1, 1e-5, 60
    yf = y.copy()
    yf[j0:, i] += b
    base, step = obs.estimate(t, y, keep_z=True), obs.estimate(t, yf)
    de = ((yf - step.y_hat) - (y - base.y_hat))[j0:j0 + W] / b            # (W, n_y)
    psi = TR.step_response(obs.design, t[1] - t[0], W)
    s = TR.signatures(TR.output_jacobian(obs, base.z[j0:j0 + W]), psi)    # (W, W, n_y, n_y)
    mine = s[np.arange(W), np.arange(W), i]                              # at sample j0 + ℓ, lag ℓ
    assert np.abs(de - mine).max() < 1e-3 * np.abs(mine).max()
    assert mine[0, i] > 0.9 and abs(mine[-1, i]) < 0.5 * mine[0, i]     # nearly whole at onset, then followed
    steady = s[np.arange(W), W - 1, i]
    assert np.abs(de - steady).max() > 0.5


@pytest.fixture(scope="module")
def shipped():
    return KKLObserver.load(shipped_observer())


def test_the_glr_catches_a_small_step_at_once_names_its_sensor_and_dates_it(shipped):
    obs, dt = shipped, shipped.meta["dt"]
    sigma, start = 0.02, 3.0
    calib = [simulate_case(obs.system, [], sigma=sigma, seed=s, t_end=12.0, dt=dt) for s in (11, 12)]
    noise = TR.fit_noise([r["y"][r["t"] >= start] - obs.estimate(r["t"], r["y"]).y_hat[r["t"] >= start]
                          for r in calib])
    free = simulate_case(obs.system, [], sigma=sigma, seed=21, t_end=12.0, dt=dt)
    g_free = TR.glr(obs, free["t"], free["y"], noise, start_s=start)["g"]
    rec = simulate_case(obs.system, [], sigma=sigma, seed=22, t_end=12.0, dt=dt)
    j0, i = int(np.searchsorted(rec["t"], 7.0)), 3
    y = rec["y"].copy()
    y[j0:, i] += 0.1                                   # 5 σ, the benchmark's small bias
    out = TR.glr(obs, rec["t"], y, noise, start_s=start)
    assert np.all(out["g"][rec["t"] < start] == 0)
    after = slice(j0, j0 + 8)                          # the first 64 ms
    k = j0 + int(np.argmax(out["g"][after]))
    assert out["g"][k] > 2 * g_free.max(), (out["g"][k], g_free.max())
    assert out["sensor"][k] == i and k - out["lag"][k] == j0
    assert out["g"][:j0].max() < out["g"][k] / 2


def test_bad_noise_or_window_is_refused_by_name(design):
    with pytest.raises(ValueError, match="noise.cov"):
        TR.check_noise(TR.Noise(np.zeros(2), np.array([[1.0, 0.0], [0.0, -1.0]]), 10))
    with pytest.raises(ValueError, match="noise.cov"):
        TR.check_noise(TR.Noise(np.zeros(2), np.eye(3), 10))
    with pytest.raises(ValueError, match="noise.mu"):
        TR.check_noise(TR.Noise(np.array([np.nan, 0.0]), np.eye(2), 10))
    with pytest.raises(ValueError, match="e: need"):
        TR.fit_noise(np.zeros((3, 5)))
    with pytest.raises(ValueError, match="e: every record"):
        TR.fit_noise([np.zeros((30, 5)), np.zeros((30, 4))])
    rng = np.random.default_rng(0)
    assert TR.fit_noise([rng.normal(size=(30, 5)), rng.normal(size=(20, 5))]).n == 50   # other lengths pool
    obs = KKLObserver.load(shipped_observer())
    rec = simulate_case(obs.system, [], sigma=0.02, seed=1, t_end=3.0, dt=obs.meta["dt"])
    noise = TR.fit_noise(rec["y"] - obs.estimate(rec["t"], rec["y"]).y_hat)
    with pytest.raises(ValueError, match="start_s, ref_s"):         # never a silent g = 0 on a short record
        TR.glr(obs, rec["t"], rec["y"], noise, start_s=3.0)
    with pytest.raises(ValueError, match="n: must"):
        TR.step_response(design, 0.008, 0)
