"""Small trained observers shared by the detector, CLI and long-run tests (session fixtures, registered
in conftest.py), and the helpers that write their input records."""

import numpy as np
import pytest

from kkl_fdi import KKLObserver, ObserverDesign, kuramoto, thresholds
from kkl_fdi.cli import main
from kkl_fdi.data import generate
from kkl_fdi.scenario import simulate_case
from kkl_fdi.training import train


@pytest.fixture(scope="session")
def model(tmp_path_factory):
    """A small trained observer with thresholds calibrated on one clean run."""
    d = tmp_path_factory.mktemp("model")
    system, design = kuramoto(), ObserverDesign(10, 5)
    ds = generate(system, design, 3, 1, t_end=8.0, n_samples=1067, burn_in=1.0)
    T, Ts, *_ = train(system, design, ds, "geometry", epochs=3, hidden=32, layers=2, pde_batch=32,
                      progress=False, seed=0)
    obs = KKLObserver(system, design, "geometry", T, Ts, {"dt": ds.dt})
    obs.save(d / "obs")
    clean = simulate_case(system, [], sigma=0.0, seed=5, t_end=8.0, dt=ds.dt)
    r = np.abs(clean["y"] - obs.estimate(clean["t"], clean["y"]).y_hat)[clean["t"] >= 1.0]
    tau = (3 * r.max(0) + 0.05).tolist()
    dr = np.abs(np.diff(r, axis=0)).max() / ds.dt
    thresholds.save_thresholds(d / "obs", "detection", {"tau_empirical": tau, "tau_printed": tau, "tau": tau}, {})
    thresholds.save_thresholds(d / "obs", "isolation", {"r_delta": 3 * dr + 5.0, "r_delta_paper": 3 * dr + 5.0,
                                                    "t_c": 1.0}, {})
    return d / "obs", obs


# ------------------------------------------------------------------------------ long runs (notebook 10)
def tiny_long_spec():
    from kkl_fdi.longrun import LongRunSpec
    return LongRunSpec(hours_calib=120 / 3600, calib_record_hours=60 / 3600, hours_eval=60 / 3600,
                       record_hours=60 / 3600, block_s=20.0, max_s=1.0, gumbel_s=5.0,
                       tail_s=5.0).validate()


@pytest.fixture(scope="session")
def daily_model(model, tmp_path_factory):
    """A copy of the model with a long-run calibration (the whole of notebook 10's computation, tiny)."""
    import shutil

    from kkl_fdi import longrun as L
    path, obs = model
    root = tmp_path_factory.mktemp("long")
    d = root / "obs"
    shutil.copytree(path, d)
    summ, ev, dec = L.obtain(root, obs, d, tiny_long_spec(), cost_seeds=1, cost_fault_free=2)
    return d, obs, summ, dec


# ------------------------------------------------------------------------------ CUSUM and --method
@pytest.fixture(scope="session")
def cusum_model(model, tmp_path_factory):
    """A copy of the model with a tiny benchmark run (its calibration standardises the CUSUM, its results
    choose the default method) and a long-run calibration of both methods."""
    import shutil

    from kkl_fdi import benchmark as bm
    from kkl_fdi import longrun as L
    path, obs = model
    root = tmp_path_factory.mktemp("cusum")
    d = root / "obs"
    shutil.copytree(path, d)
    spec = bm.BenchmarkSpec(kinds=["bias"], magnitudes={"bias": [3.0]}, sensors=[1, 2], n_seeds=1, n_fault_free=2,
                            n_calib=2, t_end=8.0, onset_range=(3.0, 4.0), window=4.0, t_start=1.0,
                            methods=["geometry", "geometry-cusum-r"])
    dt = obs.meta["dt"]
    cal = bm.calibrate_run(obs.system, {"geometry": obs}, spec, dt)
    bm.save_calibration(cal, root / "benchmark" / "tiny" / "calibration.json", spec)
    res = bm.run_benchmark(obs.system, {"geometry": obs}, spec, dt, progress=False)
    bm.save_results(res, root / "benchmark", "tiny")
    summ, ev, dec = L.obtain(root, obs, d, tiny_long_spec(), cost_seeds=1, cost_fault_free=2, bench="tiny")
    return d, obs, summ, dec


def write_csv(path, text):
    path.write_text(text)
    return path


def bias_record(model_dir, tmp_path, capsys):
    """An input CSV (a bias of 3 on sensor 2 at 5 s, noise-free) made by the CLI, and an output path."""
    src = tmp_path / "in.csv"
    assert main(["simulate", "--fault", "kind=bias,sensor=2,onset=5,magnitude=3", "-o", str(src),
                 "--model", str(model_dir), "--t-end", "8", "--sigma", "0"]) == 0
    capsys.readouterr()
    return src, tmp_path / "o.csv"
