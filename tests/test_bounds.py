import itertools

import numpy as np
import pytest
import torch

from kkl_fdi import KKLObserver, ObserverDesign, bounds, lipschitz, thresholds
from kkl_fdi.data import generate
from kkl_fdi.models import mlp
from kkl_fdi.training import train


def test_lemma1_holds_and_half_kappa_fails(system):
    design = ObserverDesign(10, 5)
    clean = generate(system, design, 2, 3, t_end=2.0, n_samples=267, burn_in=0.5)
    noisy = generate(system, design, 2, 3, t_end=2.0, n_samples=267, burn_in=0.5, sigma_w=0.02, sigma_v=0.02)
    ch = design.checks()
    psi = bounds.psi_estimate(noisy.x, clean.x, clean.t)["psi"]
    v_bar = noisy.config["v_abs_max"]
    # a large initial error along the slowest mode makes the transient term dominate
    z_hat = design.filter(noisy.y, clean.dt, z0=clean.z[:, 0] + 2.0 * np.eye(design.n_z)[0])
    z0_err = np.linalg.norm(clean.z[:, 0] - z_hat[:, 0], axis=-1).max()
    args = (ch["c"], ch["norm_B"], 1.0, psi, 5, v_bar)
    good = bounds.lemma1_check(clean.z, z_hat, clean.t, bounds.lemma1_bound(clean.t, z0_err, ch["kappa_V"], *args))
    bad = bounds.lemma1_check(clean.z, z_hat, clean.t, bounds.lemma1_bound(clean.t, z0_err, ch["kappa_V"] / 2, *args))
    assert good["holds"]
    assert not bad["holds"]


def test_exp_inequality(design):
    ex = bounds.exp_bound_check(design, np.linspace(0, 1, 501))
    assert ex["exp_holds"] and ex["int_holds"]


def _random_net(seed, n_in=3, n_out=2, hidden=4, layers=2):
    torch.manual_seed(seed)
    return mlp(n_in, n_out, hidden, layers).double()


@pytest.mark.parametrize("seed", range(5))
def test_lipschitz_upper_bounds_dominate_lower_bound(seed):
    net = _random_net(seed)
    Ws = lipschitz.linear_weights(net)
    spec, avg = lipschitz.spectral_product(Ws), lipschitz.averaged_bound(Ws)
    pts = torch.as_tensor(np.random.default_rng(seed).uniform(-3, 3, (4000, 3)))
    low = lipschitz.sampled_lower_bound(net, pts)
    assert low <= avg * (1 + 1e-9) <= spec * (1 + 1e-9)
    # stronger: the averaged bound dominates every activation pattern, feasible or not
    worst = 0.0
    for pattern in itertools.product([0, 1], repeat=8):
        D1, D2 = np.diag(pattern[:4]), np.diag(pattern[4:])
        worst = max(worst, np.linalg.norm(Ws[2] @ D2 @ Ws[1] @ D1 @ Ws[0], 2))
    assert worst <= avg * (1 + 1e-9)


def test_averaged_bound_single_layer_is_exact():
    W = np.random.default_rng(0).normal(size=(3, 4))
    assert lipschitz.averaged_bound([W]) == pytest.approx(np.linalg.norm(W, 2))


def test_r_delta_equals_spike_slope():
    t = np.arange(200) * 0.01
    r = np.full((2, 200, 3), 0.1)
    r[1, 150:, 2] += 0.37        # a jump of 0.37 at t = 1.5 s on sensor 3 of run 2
    out = bounds.r_delta(r, t, t_c=1.0)
    assert out["r_delta"] == pytest.approx(0.37 / 0.01)
    assert out["argmax"] == {"trajectory": 1, "t": pytest.approx(1.5), "sensor": 3}
    # before t_c a larger spike is ignored
    r[0, 50, 0] += 5.0
    assert bounds.r_delta(r, t, t_c=1.0)["r_delta"] == pytest.approx(37.0)


def test_r_delta_bad_t_c():
    t = np.arange(10) * 0.1
    with pytest.raises(ValueError, match=r"^t_c:"):
        bounds.r_delta(np.zeros((1, 10, 2)), t, t_c=5.0)
    with pytest.raises(ValueError, match=r"^t_c:"):
        bounds.r_delta(np.zeros((1, 10, 2)), t, t_c=-1.0)


def test_tau_hand_computation():
    d = ObserverDesign(1, 1, (-2.0, -4.0))          # Λ = diag(-2, -3, -4), B = 1: c = 2, ‖B‖ = √3
    ch = d.checks()
    assert ch["c"] == pytest.approx(2.0) and ch["norm_B"] == pytest.approx(np.sqrt(3))
    v_bar, eps_star, l_eta, psi = 0.1, 0.2, 3.0, 0.5
    hand = 0.1 + 1.0 * (0.2 + 3.0 * (1 / 2) * np.sqrt(3) * (1.0 * 0.5 + 1 * 0.1))
    got = bounds.tau(v_bar, 1.0, eps_star, l_eta, ch["kappa_V"], ch["c"], ch["norm_B"], 1.0, psi, 1)
    assert got == pytest.approx(hand)
    printed = bounds.tau(v_bar, 1.0, eps_star, l_eta, ch["kappa_V"], ch["c"], ch["norm_B"], 1.0, psi, 1, printed=True)
    assert printed == pytest.approx(0.1 + 0.2 + 0.5 * np.sqrt(3) * 0.6)


def test_prop1_vacuous_when_not_contraction():
    assert bounds.prop1_bound(1, 2.0, 0.6, 0.1, 0.1, 0.05) == float("inf")
    assert bounds.prop1_bound(1, 0.5, 0.5, 0.1, 0.1, 0.05) == pytest.approx((0.05 + 0.1) / 0.75 + 0.05)


def test_thresholds_bad_input_and_config_refusal(system, design, tmp_path):
    ds = generate(system, design, 2, 1, t_end=2.0, n_samples=267, burn_in=0.5)
    T, Ts, *_ = train(system, design, ds, "paper", epochs=1, hidden=8, layers=1, progress=False)
    obs = KKLObserver(system, design, "paper", T, Ts)
    lip = {"l_theta": 1.0, "l_eta": 1.0, "l_yhat": 1.0}
    with pytest.raises(ValueError, match="test"):
        bounds.detection_constants(obs, None, ds, lip, 0.1, 0.1)
    with pytest.raises(ValueError, match="v_bar"):
        bounds.detection_constants(obs, ds, ds, lip, 0.0, 0.1)
    with pytest.raises(ValueError, match="w_bar"):
        bounds.detection_constants(obs, ds, ds, lip, 0.1, -1.0)
    with pytest.raises(ValueError, match="directory"):
        thresholds.save_thresholds(tmp_path / "nowhere", "detection", {}, {})
    obs.save(tmp_path / "obs")
    thresholds.save_thresholds(tmp_path / "obs", "detection", {"tau": [1.0]}, {"sigma_v": 0.02})
    thresholds.save_thresholds(tmp_path / "obs", "isolation", {"r_delta": 3.0}, {"t_c": 1.0})
    assert thresholds.load_thresholds(tmp_path / "obs", "detection", expect={"sigma_v": 0.02}) == {"tau": [1.0]}
    assert thresholds.load_thresholds(tmp_path / "obs", "isolation")["r_delta"] == 3.0
    with pytest.raises(ValueError, match="sigma_v"):
        thresholds.load_thresholds(tmp_path / "obs", "detection", expect={"sigma_v": 0.05})
    with pytest.raises(FileNotFoundError, match="thresholds"):
        thresholds.load_thresholds(tmp_path, "detection")


def test_tau_empirical_is_the_largest_residual_after_the_transient_per_sensor():
    t = np.linspace(0.0, 2.0, 201)
    r = np.zeros((2, t.size, 3))
    r[0, 10, 0] = 9.0                      # before t_start: ignored
    r[1, 150, 0], r[0, 120, 1], r[1, 200, 2] = 0.5, 0.7, 0.3
    assert bounds.tau_empirical(r, t, 1.0) == [0.5, 0.7, 0.3]
    assert bounds.tau_empirical(r, t, 0.0)[0] == 9.0
    with pytest.raises(ValueError, match="^t_start:"):
        bounds.tau_empirical(r, t, 3.0)
    with pytest.raises(ValueError, match="^r:"):
        bounds.tau_empirical(r[0], t, 1.0)


def test_r_delta_rules_paper_noisy_filtered():
    t = np.linspace(0.0, 1.0, 101)
    dt = float(t[1] - t[0])
    rng = np.random.default_rng(0)
    clean = np.abs(np.sin(t))[None, :, None] * np.ones((2, 1, 2))
    noisy = clean + 0.02 * np.abs(rng.normal(size=clean.shape))
    rules = bounds.r_delta_rules(clean, noisy, t, 0.2, 0.05)
    assert set(rules) == set(bounds.R_DELTA_RULES)
    assert rules["paper"]["r_delta"] == bounds.r_delta(clean, t, 0.2)["r_delta"]
    assert rules["noisy"]["r_delta"] == bounds.r_delta(noisy, t, 0.2)["r_delta"]
    assert rules["filtered"]["r_delta"] == bounds.r_delta(bounds.smooth(noisy, dt, 0.05), t, 0.2)["r_delta"]
    # noise raises the threshold of the paper's definition, and the filter takes most of it away again
    assert rules["paper"]["r_delta"] < rules["filtered"]["r_delta"] < rules["noisy"]["r_delta"]
    # each rule's statistic reaches its own threshold on the runs it was calibrated on, after t_c
    m = t >= 0.2
    for rule, r in (("paper", clean), ("noisy", noisy), ("filtered", noisy)):
        stat = bounds.isolation_statistic(r, dt, rule, 0.05)
        assert stat[:, m].max() == pytest.approx(rules[rule]["r_delta"])
    with pytest.raises(ValueError, match="^rule:"):
        bounds.isolation_statistic(noisy, dt, "median", 0.05)
