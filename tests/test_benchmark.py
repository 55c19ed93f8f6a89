"""The benchmark's metrics on hand-made alarm sequences, its parameter checks, the UKF and the bank."""
import numpy as np
import pandas as pd
import pytest

from kkl_fdi import benchmark as bm
from kkl_fdi.artifacts import MissingArtifactError
from kkl_fdi.faults import KINDS
from kkl_fdi.simulate import PAPER_DT
from kkl_fdi.systems import kuramoto
from kkl_fdi.utils import wrap


# ------------------------------------------------------------------------------ metrics
def test_alarm_episodes_count_rising_edges():
    assert bm.alarm_episodes(np.array([1, 1, 0, 1], bool)) == 2
    assert bm.alarm_episodes(np.array([0, 0, 1, 1, 1, 0, 0, 1], bool)) == 2
    assert bm.alarm_episodes(np.zeros(0, bool)) == 0


def test_confusion_matrix_counts():
    M = bm.confusion_matrix([1, 1, 2, 3, 3, 3], [1, 0, 2, 1, 3, None], n_y=3)
    assert list(M.columns) == ["1", "2", "3", "none"]
    assert M.loc["1", "1"] == 1 and M.loc["1", "none"] == 1
    assert M.loc["3", "1"] == 1 and M.loc["3", "3"] == 1 and M.loc["3", "none"] == 1
    assert M.to_numpy().sum() == 6
    with pytest.raises(ValueError, match="^isolated:"):
        bm.confusion_matrix([1], [4], n_y=3)


def test_cusum_matches_its_recursion():
    u = np.array([[0.0], [3.0], [0.0], [5.0], [0.0]])
    g = bm.cusum(u, mu=1.0, sd=1.0, drift=0.5, start=1)
    # e = u - 1 - 0.5 = [-1.5, 1.5, -1.5, 3.5, -1.5]; g_0 = 0 (before start)
    assert g[:, 0].tolist() == pytest.approx([0.0, 1.5, 0.0, 3.5, 2.0])


def test_evaluate_method_on_a_hand_made_record():
    spec = bm.BenchmarkSpec(multipliers=[1.0, 2.0], t_start=0.0, onset_range=(2.0, 2.0), window=2.0, t_end=5.0)
    t = np.arange(11) * 0.5
    D = np.zeros((2, 11, 2))
    D[0, 6, 1] = 1.5          # run 0, faulty on sensor 2 from 2.0 s: alarm at 3.0 s on sensor 2
    D[1, 3, 0] = 3.0          # run 1, fault-free: one alarm at 1.5 s (above both multipliers)
    rows = pd.DataFrame({"run": [0, 1], "onset": [2.0, np.nan], "sensor": [2, 0]})
    dec = bm.evaluate_method(D, D, np.ones(2), np.ones(2), t, rows, spec).set_index(["run", "multiplier"])
    assert dec.loc[(0, 1.0), "detected"] and dec.loc[(0, 1.0), "delay"] == pytest.approx(1.0)
    assert dec.loc[(0, 1.0), "isolated"] == 2
    assert not dec.loc[(0, 2.0), "detected"] and dec.loc[(0, 2.0), "isolated"] == 0
    assert dec.loc[(1, 1.0), "fa"] and dec.loc[(1, 2.0), "fa"] and dec.loc[(1, 1.0), "episodes"] == 1
    assert not dec.loc[(0, 1.0), "fa"]


# ------------------------------------------------------------------------------ parameters
@pytest.mark.parametrize("kw, name", [
    ({"n_seeds": 0}, "n_seeds"),
    ({"methods": ["kalman"]}, "methods"),
    ({"magnitudes": {**bm.DEFAULT_MAGNITUDES, "noise": [-0.5]}}, "magnitudes"),
    ({"magnitudes": {**bm.DEFAULT_MAGNITUDES, "bias": [0.0]}}, "magnitudes"),
    ({"window": 30.0}, "window"),
    ({"kinds": ["creep"]}, "kinds"),
    ({"magnitudes": {**bm.DEFAULT_MAGNITUDES, "stuck": [0.5]}}, "magnitudes"),
    ({"magnitudes": {**bm.DEFAULT_MAGNITUDES, "gain": [-1.0]}}, "magnitudes"),
    ({"intermittent_frequency": 0.0}, "intermittent_frequency"),
    ({"sigma": 0.0}, "sigma"),
    ({"multipliers": [2.0]}, "multipliers"),
    ({"sensors": [6]}, "sensors"),
    ({"t_start": 6.0}, "t_start"),
])
def test_invalid_benchmark_parameters_name_the_parameter(kw, name):
    with pytest.raises(ValueError, match=rf"^{name}:"):
        bm.BenchmarkSpec(**kw).validate(n_y=5)


def test_scenarios_grid_and_onsets():
    spec = bm.BenchmarkSpec(n_seeds=2, n_fault_free=3)
    df = bm.scenarios(spec, n_y=5)
    faulty = df[df["kind"] != "none"]
    n_mag = sum(len(spec.magnitudes[k]) for k in spec.kinds)
    assert len(faulty) == 5 * 2 * n_mag and (df["kind"] == "none").sum() == 3
    assert faulty["onset"].between(*spec.onset_range).all() and df.loc[df.kind == "none", "onset"].isna().all()


def test_negative_bias_is_allowed():
    spec = bm.BenchmarkSpec(magnitudes={**bm.DEFAULT_MAGNITUDES, "bias": [-0.5, 0.5]})
    assert spec.validate(5) is spec


# ------------------------------------------------------------------------------ UKF
def test_ukf_converges_on_a_fault_free_run():
    from kkl_fdi.scenario import simulate_case
    from kkl_fdi.ukf import ukf
    s = kuramoto()
    sim = simulate_case(s, [], sigma=0.02, seed=1, t_end=10.0, dt=PAPER_DT)
    out = ukf(s, sim["t"], sim["y"], sigma_w=0.02, sigma_v=0.02)
    late = sim["t"] > 5.0
    un = [j for j in range(s.n_x) if j not in s.measured]
    e = np.abs(wrap(out["x_hat"][late][:, un] - sim["x"][late][:, un]))
    e0 = np.abs(wrap(out["x_hat"][0, un] - sim["x"][0, un]))
    assert np.median(e) < 0.1 < np.median(e0)
    # the innovation is white-ish with the variance the filter predicts
    nu = out["innovation"][late]
    ratio = np.mean(nu ** 2 / out["S_diag"][late])
    assert 0.5 < ratio < 2.0


def test_a_records_ukf_does_not_depend_on_the_records_beside_it():
    """The benchmark runs the UKF on batches of records, a user on one record: both must give the same
    numbers. Records at odd places in a batch differed from the same record alone (by 0.45-1.3 rad at the
    end of 8 s, from a 1e-22 difference in S that the filter started from the prior amplified); the
    ceiling's bank of filters must not depend on it either."""
    from kkl_fdi.data import lhs
    from kkl_fdi.simulate import rk4, time_grid
    from kkl_fdi.ukf import bias_bank, ukf
    s = kuramoto()
    t = time_grid(8.0, 1067)
    x0 = lhs(8, s.box, s.n_x, seed=3)
    X = rk4(s, x0, t)
    y = s.h(X) + 0.02 * np.random.default_rng(0).standard_normal(s.h(X).shape)
    batch = ukf(s, t, y)["x_hat"]
    for r in range(8):
        assert np.array_equal(ukf(s, t, y[r:r + 1])["x_hat"][0], batch[r]), f"record {r}"
    g = bias_bank(s, t[:400], y[:3, :400], x0=x0[:3], x0_sd=0.05)["glr"]
    alone = [bias_bank(s, t[:400], y[r:r + 1, :400], x0=x0[r:r + 1], x0_sd=0.05)["glr"][0] for r in range(3)]
    assert np.array_equal(g, np.stack(alone))


def test_ukf_rejects_bad_input():
    from kkl_fdi.ukf import ukf
    s = kuramoto()
    t = np.arange(5) * 0.01
    with pytest.raises(ValueError, match="^sigma_v:"):
        ukf(s, t, np.zeros((5, 5)), sigma_v=0.0)
    with pytest.raises(ValueError, match="^y:"):
        ukf(s, t, np.zeros((5, 4)))


def test_the_ukf_log_likelihood_is_that_of_its_innovations():
    """_filter's log-likelihood is −½(νᵀS⁻¹ν + ln det S + n ln 2π) of the innovation it returns: checked on
    a system with one sensor, where S is its own diagonal."""
    import torch

    from kkl_fdi.simulate import rk4_step
    from kkl_fdi.ukf import _filter
    s = kuramoto("random", n=3, measured=[1], seed=2)
    rng = np.random.default_rng(0)
    T, dt = 200, 0.01
    Y = torch.as_tensor(0.1 * rng.standard_normal((2, T, 1)))
    x, P = torch.zeros((2, 3), dtype=torch.float64), torch.eye(3, dtype=torch.float64).expand(2, 3, 3).clone()
    out = _filter(lambda X, h: rk4_step(s.f_torch, X, h), lambda Xs: Xs[..., [0]], x, P, Y, np.full(T - 1, dt),
                  1e-6 * torch.eye(3, dtype=torch.float64), 1e-2 * torch.eye(1, dtype=torch.float64), 1e-10,
                  loglik=True)
    nu, S = out["innovation"][..., 0], out["S_diag"][..., 0]
    want = -0.5 * (nu[:, 1:] ** 2 / S[:, 1:] + np.log(S[:, 1:]) + np.log(2 * np.pi))
    assert np.allclose(out["loglik"][:, 1:], want) and np.all(out["loglik"][:, 0] == 0)


def test_a_common_shift_of_every_phase_leaves_the_network_unchanged():
    """The ceiling's symmetry: f(x + c·1) = f(x), so a common bias on every sensor equals a shift of every
    phase, which no filter can tell from no fault."""
    s = kuramoto()
    x = np.random.default_rng(1).uniform(-2, 2, (7, s.n_x))
    assert np.allclose(s.f(x + 0.7), s.f(x)) and not np.allclose(s.f(x + 0.7 * np.eye(s.n_x)[0]), s.f(x))


def test_the_ceiling_isolates_a_bias_on_each_sensor_it_is_given():
    from kkl_fdi.scenario import simulate_case
    from kkl_fdi.ukf import bias_bank
    s = kuramoto()
    for k in (2, 5):
        sim = simulate_case(s, [{"kind": "bias", "sensor": k, "onset": 4.0, "magnitude": 0.5}], sigma=0.02,
                            seed=k, t_end=8.0, dt=PAPER_DT)
        t = sim["t"]
        g = bias_bank(s, t, sim["y"][None], start=int(np.argmax(t >= 1.0)), x0=sim["x"][None, 0],
                      **bm.CEILING)["glr"][0]
        before, after = g[(t >= 1.0) & (t < 4.0)].max(0), g[t >= 7.0].mean(0)
        assert int(np.argmax(after)) + 1 == k, (k, after)
        assert after[k - 1] > 5 * before.max(), (k, before, after)
    with pytest.raises(ValueError, match="^bias_rate:"):
        bias_bank(s, t, sim["y"][None], bias_rate=0.0)
    with pytest.raises(ValueError, match="^start:"):
        bias_bank(s, t, sim["y"][None], start=0)
    with pytest.raises(ValueError, match="^x0:"):
        bias_bank(s, t, sim["y"][None], x0=np.zeros((2, s.n_x)))
    with pytest.raises(ValueError, match="^x0:"):
        bm.sources({}, s, t, sim["y"][None], bm.BenchmarkSpec(), {"glr_bank"})


def test_the_ceiling_keeps_its_calibrated_false_alarm_rate_and_runs_only_on_request():
    """Each threshold is the largest statistic of its sensor on n_calib fault-free runs, so a new
    fault-free run exceeds it with probability 1/(n_calib + 1): about 4.8 of the 20 × 5 (run, sensor)
    pairs below. The count spreads widely, since each sensor's 20 runs share one threshold (with these
    records it is 16, sensor 1's calibration maximum being low); more than 20 fails, as a threshold that
    is not the calibrated one would. A bias is detected and isolated."""
    s = kuramoto()
    spec = bm.BenchmarkSpec(sigma=0.02, n_seeds=1, n_fault_free=20, n_calib=20, kinds=["bias"],
                            magnitudes={"bias": [1.0]}, sensors=[3], t_end=8.0, onset_range=(4.0, 4.0),
                            window=3.0, multipliers=[1.0], methods=["ceiling"])
    cal = bm.calibrate_run(s, {}, spec, PAPER_DT)["calibration"]
    rows = bm.scenarios(spec, s.n_y)
    t, y, x = bm.simulate_records(s, spec, rows, PAPER_DT, stream=2, n_total=len(rows))
    g = bm.sources({}, s, t, y, spec, {"glr_bank"}, x0=x[:, 0])["glr_bank"]
    free = (rows["kind"] == "none").to_numpy()
    over = g[free][:, t >= spec.t_start].max(1) > cal["ceiling"]["D"]["h"]
    assert over.sum() <= 20, over.sum()
    dec = bm.evaluate_method(g, g, cal["ceiling"]["D"]["h"], cal["ceiling"]["I"]["h"], t, rows, spec)
    faulty = dec[~free[dec["run"]]]
    assert faulty["detected"].all() and (faulty["isolated"] == 3).all()
    assert "ceiling" in bm.METHODS and "ceiling" not in bm.available_methods({"paper": None})
    assert "ceiling" not in bm.BenchmarkSpec().methods


def test_against_ceiling_counts_a_miss_as_never():
    assert bm.time_to_detection([0.1, 0.2, np.nan], [True, True, False]) == pytest.approx(0.2)
    assert bm.time_to_detection([0.1, np.nan, np.nan], [True, False, False]) == np.inf
    rows = []
    for m, delays in (("kkl", [0.5, 0.6, None, None]), ("ukf-cusum", [0.2, 0.3, 0.4, None]),
                      ("ceiling", [0.1, 0.1, 0.2, 0.2])):
        for r, d in enumerate(delays):
            rows.append({"method": m, "multiplier": 1.0, "kind": "bias", "run": r, "detected": d is not None,
                         "delay": np.nan if d is None else d})
        rows.append({"method": m, "multiplier": 1.0, "kind": "drift", "run": 9, "detected": False, "delay": np.nan})
    tab = bm.against_ceiling(pd.DataFrame(rows), "kkl").set_index("kind")
    assert tab.loc["bias", "ceiling method"] == "ceiling"
    assert tab.loc["bias", "ceiling time to detection"] == pytest.approx(0.15)
    assert tab.loc["bias", "kkl time to detection"] == np.inf and tab.loc["bias", "within"] is False
    assert tab.loc["drift", "within"] is None                       # the ceiling misses it too: no verdict
    rows = [{"method": m, "multiplier": 1.0, "kind": "bias", "run": r, "detected": True, "delay": d}
            for m, d in (("kkl", 0.01), ("ceiling", 0.0)) for r in range(3)]
    assert not bm.against_ceiling(pd.DataFrame(rows), "kkl").loc[0, "within"]              # 0.01 > 2 × 0
    assert bm.against_ceiling(pd.DataFrame(rows), "kkl", resolution=0.0075).loc[0, "within"]  # ≤ 2 samples
    with pytest.raises(ValueError, match="^kkl:"):
        bm.against_ceiling(pd.DataFrame(rows), "nope")


# ------------------------------------------------------------------------------ the KKL detectors of item 4
@pytest.fixture(scope="module")
def small_observer():
    """A geometry observer of a 4-node network, trained briefly: enough for its residuals to be calibrated."""
    from kkl_fdi.data import generate
    from kkl_fdi.design import ObserverDesign
    from kkl_fdi.observer import KKLObserver
    from kkl_fdi.training import train
    s = kuramoto("random", n=4, measured=[1, 2, 3], seed=3)
    d = ObserverDesign(s.n_x, s.n_y)
    ds = generate(s, d, 12, seed=1, t_end=15.0, n_samples=2000)
    T, Ts, _, _ = train(s, d, ds, variant="geometry", epochs=8, hidden=64, layers=2, batch_size=512,
                        lambda_pde=0.0, noise_v=0.01, progress=False)
    return KKLObserver(s, d, "geometry", T, Ts, {"dt": ds.dt}), ds.dt


def test_the_kkl_detectors_keep_their_calibrated_false_alarm_rate_and_catch_a_large_bias(small_observer):
    """The signature-matched and manifold residuals are calibrated like every method: on 20 fresh fault-free
    runs, a (run, sensor) pair exceeds its threshold with probability about 1/21, so about 2.9 of the 60
    pairs; more than 12 fails, as a threshold from another statistic would. A bias of 1 on each sensor is
    detected by both."""
    obs, dt = small_observer
    s = obs.system
    methods = ["geometry-glr", "geometry-manifold"]
    spec = bm.BenchmarkSpec(sigma=0.02, n_seeds=1, n_fault_free=20, n_calib=20, kinds=["bias"],
                            magnitudes={"bias": [1.0]}, t_end=8.0, onset_range=(4.0, 4.0), window=3.0,
                            multipliers=[1.0], methods=methods)
    cal = bm.calibrate_run(s, {"geometry": obs}, spec, dt)["calibration"]
    rows = bm.scenarios(spec, s.n_y)
    t, y, _ = bm.simulate_records(s, spec, rows, dt, stream=2, n_total=len(rows))
    src = bm.sources({"geometry": obs}, s, t, y, spec, {"sm_geometry", "m_geometry"})
    free = (rows["kind"] == "none").to_numpy()
    start = int(np.argmax(t >= spec.t_start - 1e-12))
    for m in methods:
        g = bm.statistic(src, cal[m], "D", spec, start)
        over = g[free][:, t >= spec.t_start].max(1) > cal[m]["D"]["h"]
        assert over.sum() <= 12, (m, over.sum())
        dec = bm.evaluate_method(g, g, cal[m]["D"]["h"], cal[m]["I"]["h"], t, rows, spec)
        assert dec[~free[dec["run"]]]["detected"].all(), m


def test_a_residual_source_that_is_not_finite_is_refused_not_decided(small_observer):
    """A NaN statistic never crosses a threshold, so a method decided on it would say "no fault" silently:
    the benchmark refuses the source instead, naming it."""
    obs, dt = small_observer

    class Broken:
        system, design = obs.system, obs.design

        def estimate(self, t, y, directions=None):
            est = obs.estimate(t, y, directions=directions)
            est.y_hat[..., 100, 1] = np.nan
            return est
    spec = bm.BenchmarkSpec(sigma=0.02, n_calib=2, t_end=4.0, onset_range=(2.0, 2.0), window=1.0,
                            methods=["geometry-cusum-r"], multipliers=[1.0])
    with pytest.raises(ValueError, match="r_geometry.*not finite.*sample 100, sensor 2"):
        bm.calibrate_run(obs.system, {"geometry": Broken()}, spec, dt)


def test_the_manifold_residual_is_z_minus_t_of_tstar_projected(small_observer):
    """off_manifold is (z − T_θ(T*_η(z))) projected on the given directions, computed group by group as the
    estimate is; a step bias changes z, and so this residual, only through the filters of its own sensor."""
    obs, dt = small_observer
    d = obs.design.shift_vectors()
    t = dt * np.arange(600)
    rng = np.random.default_rng(0)
    y = np.cumsum(0.01 * rng.standard_normal((3, 600, obs.system.n_y)), axis=1)
    est = obs.estimate(t, y, keep_z=True, directions=d)
    want = (est.z - obs.t_map(obs.tstar(est.z))) @ d.T
    np.testing.assert_allclose(est.off_manifold, want, rtol=1e-6, atol=1e-9)
    assert est.off_manifold.shape == (3, 600, obs.system.n_y)
    with pytest.raises(ValueError, match="^directions:"):
        obs.estimate(t, y, directions=np.ones((2, obs.design.n_z + 1)))


def test_the_step_gain_matrix_of_a_linear_residual_is_its_gain():
    """A residual generator whose residual is e = g·y (ŷ = (1 − g)·y) keeps the share g of every bias on its
    own sensor and none on the others: G = g·I."""
    from kkl_fdi.limit import step_gain_matrix

    class Linear:
        system = kuramoto()

        def estimate(self, t, y):
            from types import SimpleNamespace
            return SimpleNamespace(y_hat=0.7 * y)
    G = step_gain_matrix(Linear(), PAPER_DT, n_twins=2)
    np.testing.assert_allclose(G, 0.3 * np.eye(5), atol=1e-12)


# ------------------------------------------------------------------------------ bank
def test_bank_isolates_a_large_step_on_each_sensor():
    from kkl_fdi.bank import bank_residuals, train_bank
    from kkl_fdi.data import generate
    from kkl_fdi.design import ObserverDesign
    from kkl_fdi.scenario import simulate_case
    s = kuramoto("random", n=4, measured=[1, 2, 3], seed=3)
    d = ObserverDesign(s.n_x, s.n_y)
    ds = generate(s, d, 12, seed=1, t_end=15.0, n_samples=2000)
    bank = train_bank(s, d, ds, variant="geometry", epochs=8, hidden=64, layers=2, batch_size=512,
                      lambda_pde=0.0, noise_v=0.01)
    bank = {k: o for k, (o, _) in bank.items()}
    for k in (1, 2, 3):
        sim = simulate_case(s, [{"kind": "bias", "sensor": k, "onset": 5.0, "magnitude": 2.5}], sigma=0.01,
                            seed=k, t_end=10.0, dt=ds.dt)
        r = bank_residuals(bank, s, sim["t"], sim["y"])
        post = r[sim["t"] > 6.0].mean(0)
        assert int(np.argmax(post)) + 1 == k, (k, post)


# ------------------------------------------------------------------------------ a non-oscillator system
def test_rossler_runs_through_training_and_the_benchmark():
    """The package path (data → paper observer → UKF/KKL benchmark) on a system that is not a phase
    network: errors are not wrapped and a large bias is caught on both sensors."""
    from kkl_fdi.data import generate
    from kkl_fdi.design import ObserverDesign
    from kkl_fdi.observer import KKLObserver, estimation_errors
    from kkl_fdi.systems import make_system, rossler
    from kkl_fdi.training import train
    s = rossler()
    assert make_system(s.config).config == s.config and not s.phase_symmetric
    d = ObserverDesign(s.n_x, s.n_y)
    ds = generate(s, d, 8, seed=1, t_end=15.0, n_samples=2000)
    with pytest.raises(ValueError, match="^variant:"):
        train(s, d, ds, variant="geometry", epochs=1)
    T, Ts, _, _ = train(s, d, ds, variant="paper", epochs=4, hidden=64, layers=2, batch_size=512, progress=False)
    obs = KKLObserver(s, d, "paper", T, Ts, {"dt": ds.dt})
    err = estimation_errors(obs, ds)
    # the unmeasured state is estimated better than by its mean, and typically to a fifth of its spread
    # (measured here: RMSE 1.08 and median 0.08 against a spread of 1.25)
    spread = ds.x[:, ds.t >= ds.config["burn_in"]][..., [j for j in range(s.n_x) if j not in s.measured]].std()
    assert err["rmse"] < spread and err["median"] < 0.2 * spread, (err, spread)
    spec = bm.BenchmarkSpec(kinds=["bias"], magnitudes={"bias": [2.0]}, n_seeds=2, n_fault_free=2, n_calib=4,
                            t_end=10.0, onset_range=(4.0, 5.0), window=5.0, multipliers=[1.0],
                            methods=["paper", "ukf"])
    res = bm.run_benchmark(s, {"paper": obs}, spec, ds.dt, progress=False)
    dec = res["decisions"]
    ukf = dec[(dec["method"] == "ukf") & (dec["kind"] == "bias")]
    assert len(ukf) == 4 and ukf["detected"].all() and (ukf["isolated"] == ukf["sensor"]).all()
    # the workflow's split (calibration, chunks of seeds, gathered) gives the same decisions
    split = bm.run_benchmark(s, {"paper": obs}, spec, ds.dt, progress=False, n_jobs=2)
    pd.testing.assert_frame_equal(split["decisions"], dec)
    # saved and loaded for the same specification; refused for another one, loudly inside the build
    import os
    from pathlib import Path
    d = Path(os.environ["KKL_FDI_ARTIFACTS"])
    bm.save_results(res, d, "x")
    back = bm.load_results(d, "x", spec)
    pd.testing.assert_frame_equal(back["decisions"], dec, check_dtype=False)
    other = bm.BenchmarkSpec(**{**spec.to_dict(), "n_seeds": 3})
    with pytest.raises(ValueError, match="n_seeds"):
        bm.load_results(d, "x", other)
    os.environ["KKL_FDI_BUILD"] = "1"
    try:
        with pytest.raises(MissingArtifactError, match=r"^benchmark 'x': made with other settings: n_seeds "):
            bm.obtain_results(s, {"paper": obs}, other, ds.dt, d, "x")
    finally:
        del os.environ["KKL_FDI_BUILD"]
    assert bm.obtain_results(s, {"paper": obs}, spec, ds.dt, d, "x")[1] == "loaded"
    with pytest.raises(ValueError, match="^methods:"):
        bm.run_benchmark(s, {"paper": obs}, bm.BenchmarkSpec(methods=["geometry"]), ds.dt)


# ------------------------------------------------------------------------------ records and jobs
def test_a_record_is_the_same_whichever_batch_simulates_it():
    """Each record's noise comes from its own seeds, so the workflow may split records into any jobs."""
    s = kuramoto()
    spec = bm.BenchmarkSpec(kinds=["noise", "bias"], magnitudes={"noise": [0.5], "bias": [1.0]}, n_seeds=2,
                            n_fault_free=2, t_end=6.0, onset_range=(2.0, 3.0), window=3.0)
    rows = bm.scenarios(spec, s.n_y)
    dt = PAPER_DT
    _, y_all, x_all = bm.simulate_records(s, spec, rows, dt, stream=2, n_total=len(rows))
    part = bm.chunk_rows(rows, 1, 2)
    assert 0 < len(part) < len(rows) and (part["rep"] % 2 == 1).all()
    _, y_part, x_part = bm.simulate_records(s, spec, part, dt, stream=2, n_total=len(rows))
    idx = part.index.to_numpy()
    assert np.array_equal(y_part, y_all[idx]) and np.array_equal(x_part, x_all[idx])
    with pytest.raises(ValueError, match="^job:"):
        bm.chunk_rows(rows, 2, 2)


def test_spec_from_notebook_parameters():
    p = {"sigma": 0.01, "n_seeds": 3, "n_fault_free": 7, "n_calib": 5, "methods": None, "kinds": None,
         "magnitudes": None, "sensors": None, "t_end": 20.0, "onset_range": [5.0, 10.0], "window": 10.0,
         "t_start": 1.0, "cusum_drift": 1.0, "multipliers": None, "seed": 0, "chunk": 200, "label": "x"}
    spec = bm.BenchmarkSpec.from_parameters(p, {"paper": None})
    assert spec.sigma == 0.01 and spec.onset_range == (5.0, 10.0) and spec.kinds == list(KINDS)
    assert spec.methods == ["paper", "paper-cusum-r", "paper-glr", "paper-manifold", "ukf", "ukf-cusum"]
    assert spec.n_records(5) == 5 * 3 * sum(len(v) for v in bm.DEFAULT_MAGNITUDES.values()) + 7


# ------------------------------------------------------------------------------ operating points
def _op_decisions():
    """Two methods, 10 fault-free runs and 4 faulty runs of the abrupt class, at three multipliers."""
    rows = []
    for m, fa_at in (("a", {0.5: 3, 1.0: 1, 2.0: 0}), ("b", {0.5: 0, 1.0: 0, 2.0: 0})):
        for mult, n_fa in fa_at.items():
            for r in range(10):
                rows.append({"method": m, "multiplier": mult, "run": r, "kind": "none", "sensor": 0,
                             "fa": r < n_fa, "detected": False, "isolated": 0, "delay": np.nan, "class": None})
            for r in range(4):
                det = (m == "a" and r < {0.5: 4, 1.0: 3, 2.0: 1}[mult]) or (m == "b" and r < 2)
                rows.append({"method": m, "multiplier": mult, "run": 10 + r, "kind": "bias", "sensor": 1,
                             "fa": False, "detected": det, "isolated": 1 if det else 0,
                             "delay": 0.5 if det else np.nan, "class": bm.ABRUPT})
    return pd.DataFrame(rows)


def test_operating_points_take_the_lowest_threshold_within_the_target():
    op = bm.operating_points(_op_decisions(), targets=(0.1, 0.001))
    a = op[(op["method"] == "a") & (op["target_fa"] == 0.1)].iloc[0]
    assert a["multiplier"] == 1.0 and a["fa_runs"] == pytest.approx(0.1) and a["resolved"]
    assert a["detection"] == pytest.approx(0.75) and a["isolation"] == pytest.approx(0.75)
    lo, hi = a["detection_95ci"]
    assert lo < 0.75 < hi and (lo, hi) == bm.wilson(3, 4)
    a0 = op[(op["method"] == "a") & (op["target_fa"] == 0.001)].iloc[0]
    assert a0["multiplier"] == 2.0 and a0["fa_runs"] == 0 and not a0["resolved"]   # 0.001 · 10 runs < 1
    b = op[(op["method"] == "b") & (op["target_fa"] == 0.1)].iloc[0]
    assert b["multiplier"] == 0.5 and b["detection"] == pytest.approx(0.5)


def test_the_field_kinds_are_in_the_default_grid_and_simulate():
    from kkl_fdi import kuramoto
    spec = bm.BenchmarkSpec(kinds=list(bm.FIELD_KINDS), n_seeds=1, n_fault_free=1, t_end=12.0,
                            onset_range=(5.0, 5.0), window=5.0, methods=["ukf"])
    s = kuramoto()
    rows = bm.scenarios(spec, s.n_y)
    assert set(rows["kind"]) == set(bm.FIELD_KINDS) | {"none"}
    dt = 0.01
    _, y, x = bm.simulate_records(s, spec, rows, dt, stream=2, n_total=len(rows))
    k5 = int(round(5.0 / dt))
    for b, r in enumerate(rows.itertuples()):
        if r.kind == "stuck":
            i = r.sensor - 1
            assert np.allclose(y[b, k5:, i], y[b, k5 - 1, i], rtol=0, atol=1e-12)
            assert np.ptp(x[b, k5:, s.measured[i]]) > 0.1      # the true phase moves on


def test_simulate_batch_records_are_independent_and_faults_stay_on_their_record():
    """The one batched simulator: a record of a batch is the record simulated alone, a fault changes
    only its own record and sensor, and simulate_case is its one-record case."""
    from kkl_fdi.scenario import simulate_batch, simulate_case
    s = kuramoto()
    t = PAPER_DT * np.arange(400)
    rng = np.random.default_rng(1)
    x0 = rng.uniform(-2, 2, (2, s.n_x))
    w, v = rng.standard_normal((2, 399, s.n_x)), rng.standard_normal((2, 400, s.n_y))
    fl = [[], [{"kind": "bias", "sensor": 3, "onset": 1.0, "magnitude": 0.5}]]
    both = simulate_batch(s, x0, t, 0.02, w, v, fl)
    alone = simulate_batch(s, x0[1:], t, 0.02, w[1:], v[1:], fl[1:])
    # equal up to the rounding of the batched matrix products of f
    assert np.allclose(both["y"][1], alone["y"][0], rtol=0, atol=1e-12)
    assert np.allclose(both["x"][1], alone["x"][0], rtol=0, atol=1e-12)
    free = simulate_batch(s, x0, t, 0.02, w, v, None)
    assert np.array_equal(free["y"][0], both["y"][0])
    d = both["y"][1] - free["y"][1]
    assert np.allclose(d[t >= 1.0, 2], 0.5) and not d[:, [0, 1, 3, 4]].any() and not d[t < 1.0].any()
    case = simulate_case(s, [], sigma=0.02, seed=4, t_end=2.0)
    n = case["t"].size
    w1 = np.random.default_rng(5).standard_normal((1, n - 1, s.n_x))
    v1 = np.random.default_rng(6).standard_normal((1, n, s.n_y))
    one = simulate_batch(s, case["x0"][None], case["t"], 0.02, w1, v1)
    assert np.array_equal(one["y"][0], case["y"])
def test_confusion_grid_draws_one_matrix_per_method():
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    dec = pd.DataFrame({"method": ["a", "a", "b", "c", "c"], "sensor": [1, 2, 1, 2, 2],
                        "isolated": [1, 0, 2, 2, 1]})
    seen = []
    fig = bm.confusion_grid(dec, ["a", "b", "c"], 2, lambda ax, M, m: seen.append((m, M)), ncol=2)
    assert [m for m, _ in seen] == ["a", "b", "c"]
    assert seen[0][1].loc["2", "none"] == 1 and seen[2][1].loc["2", "1"] == 1
    assert [M.to_numpy().sum() for _, M in seen] == [2, 1, 2]
    axes = fig.axes
    assert len(axes) == 4 and not axes[3].axison and axes[0].axison
    plt.close(fig)
    from kkl_fdi.book.plotting import confusion
    fig = bm.confusion_grid(dec, ["a", "b", "c"], 2, confusion)   # the book's drawing
    assert [ax.get_title() for ax in fig.axes[:3]] == ["a", "b", "c"]
    plt.close(fig)


def test_smallest_magnitudes_names_what_drop_smallest_leaves_out():
    spec = bm.BenchmarkSpec(kinds=["failure", "bias", "sinusoid"])
    assert bm.smallest_magnitudes(spec) == "0.1 for bias, 0.5 for sinusoid"      # failure has one magnitude
    dec = pd.DataFrame({"kind": ["bias", "bias", "sinusoid", "sinusoid", "failure", "none"],
                        "magnitude": [0.1, 0.5, 0.5, 1.0, 1.0, 0.0]})
    assert bm.drop_smallest(dec)["magnitude"].tolist() == [0.5, 1.0, 1.0, 0.0]
    assert bm.fault_class({"kind": "bias", "magnitude": bm.ABRUPT_BIAS}) == bm.ABRUPT
    assert bm.fault_class({"kind": "bias", "magnitude": 0.1}) is None
