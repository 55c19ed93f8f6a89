"""The long-run study end to end on a tiny observer (notebook 10's computation): records decided in
blocks, the daily calibrations saved beside the observer, the CUSUM's drift chosen per sensor."""

import numpy as np
import pytest
from _models import tiny_long_spec

from kkl_fdi.fdi import Detector


def test_long_run_in_blocks_keeps_the_maxima_of_a_whole_record_run(model):
    """run_parts decides its records block by block; its per-second maxima are those of one whole-record
    run of the same record, and its error is that of the observer on it."""
    from kkl_fdi import longrun as L
    from kkl_fdi.utils import wrap
    _, obs = model
    spec, dt = tiny_long_spec(), obs.meta["dt"]
    part = L.run_parts(obs, spec, ("eval",), dt)["eval"]
    blocks = list(L.simulate_blocks(obs.system, spec, "eval", dt))
    t = np.concatenate([b[0] for b in blocks])
    x = np.concatenate([b[1] for b in blocks], axis=1)[0]
    y = np.concatenate([b[2] for b in blocks], axis=1)[0]
    whole = Detector(obs, np.inf, np.inf, spec.t_start).run(t, y)
    g = L.grid(spec, dt, "eval")
    n = (t.size // g["n_bin"]) * g["n_bin"]
    r = np.where((t >= spec.t_start)[:, None], whole.r, 0.0)[:n]
    want = r.reshape(-1, g["n_bin"], 5).max(1)
    np.testing.assert_allclose(part["r_max"][0], want, rtol=1e-5, atol=1e-6)
    assert part["r_max"].shape == (1, n // g["n_bin"], 5) and part["t_bin"][-1] == pytest.approx(t[n - 1])
    un = [j for j in range(10) if j not in obs.system.measured]
    S = g["n_block"]
    e = wrap(whole.x_hat[1:S + 1, un] - x[1:S + 1, un])  # the second block's error (block 0 has t = 0 too)
    e2 = wrap(whole.x_hat[S + 1:2 * S + 1, un] - x[S + 1:2 * S + 1, un])
    assert part["err_rmse"][0, 1] == pytest.approx(float(np.sqrt(np.mean(e2 ** 2))), rel=1e-6)
    assert np.isfinite(e).all()


def test_long_run_study_saves_calibrations_with_their_target_and_rate(daily_model):
    from kkl_fdi.thresholds import load_thresholds
    d, obs, summ, dec = daily_model
    vals = load_thresholds(d, "daily")
    assert vals["default"] == "1"
    assert sorted(c["false_alarms_per_day"] for c in vals["calibrations"].values()) == [0.1, 1.0, 10.0]
    c1, c01 = vals["calibrations"]["1"], vals["calibrations"]["0.1"]
    assert all(a < b for a, b in zip(c1["tau"], c01["tau"])) and c1["r_delta"] < c01["r_delta"]
    assert c1["validation_hours"] == pytest.approx(summ["eval_hours"]) and c1["measured_per_day_95ci"][1] > 0
    # the cost table ran every setting on the same records
    assert dec.groupby("method")["run"].apply(lambda r: tuple(sorted(r))).nunique() == 1
    assert len(dec["method"].unique()) == 4


def test_long_run_cusum_drift_is_chosen_among_candidates_that_hold_the_detectors_own(cusum_model):
    """The long-run records carry the CUSUM at every candidate drift; at the benchmark's drift it is the
    detector's own g_i, and the drift saved for kkl-fdi detect is the one chosen per sensor."""
    from kkl_fdi import longrun as L
    from kkl_fdi.thresholds import load_thresholds
    d, obs, summ, _ = cusum_model
    ev = L.load_part(L.part_stem(d.parent, "eval"))
    nus = ev["cusum"]["drifts"]
    assert ev["g_nu_max"].shape == ev["g_max"].shape + (len(nus),)
    np.testing.assert_allclose(ev["g_nu_max"][..., nus.index(ev["cusum"]["drift"])], ev["g_max"], rtol=1e-5,
                               atol=1e-5)
    assert np.all(np.diff(ev["g_nu_max"], axis=-1) <= 1e-6)          # a larger drift never sums more
    ch = summ["cusum"]["drift_choice"]
    assert len(ch["drift"]) == obs.system.n_y and set(ch["drift"]) <= set(nus)
    assert load_thresholds(d, "daily")["cusum"]["drift"] == ch["drift"]
