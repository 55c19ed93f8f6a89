"""The estimation study's summaries (:mod:`kkl_fdi.estimation`): the table's figures, the ratio to the
reference, the alignment of large errors with weak observability, the spec's refusals and the artefact's
round trip."""
import numpy as np
import pytest

from kkl_fdi import estimation as E


def _result(rng, B=4, T=400, n=5):
    """Synthetic errors: a reference of 0.01 rad, an estimator 10× as large with large errors placed on the
    windows whose bound is largest (``aligned``) and one with large errors at random (``random``)."""
    t = np.linspace(2.0, 10.0, T)
    idx = np.arange(0, T, 4)
    bound = rng.uniform(0.01, 0.05, (B, idx.size, n))
    ref = 0.01 * rng.standard_normal((B, T, n))
    aligned = 0.1 * rng.standard_normal((B, T, n))
    weak = bound >= np.quantile(bound, 0.9)
    sub = aligned[:, idx]
    sub[weak] = 2.0
    aligned[:, idx] = sub
    rand = 0.1 * rng.standard_normal((B, T, n))
    pick = rng.random((B, idx.size, n)) < 0.1
    sub = rand[:, idx]
    sub[pick] = 2.0
    rand[:, idx] = sub
    errors = {"geometry": aligned, "ukf": rand, "pf_n": 1.01 * ref, "pf_2n": ref}
    return {"t": t, "t_eval": 2.0, "t_late": 5.0, "errors": errors, "bound": bound, "bound_index": idx,
            "cost": {k: 1e-6 for k in errors}}


def test_the_summary_finds_large_errors_on_weak_moments_and_not_elsewhere():
    s = E.summarize(_result(np.random.default_rng(0)))
    assert s["geometry"]["alignment"]["lift"] == pytest.approx(1 / E.WEAK_SHARE, rel=1e-9)
    assert 0.5 < s["ukf"]["alignment"]["lift"] < 1.5
    assert s["geometry"]["alignment"]["spearman"] > s["ukf"]["alignment"]["spearman"]
    assert s["pf_2n"]["alignment"]["large"] == 0
    assert s["doubling_change"] == pytest.approx(1 / 1.01 - 1, rel=1e-9)
    assert s["pf_2n"]["over_ref"] == pytest.approx(1.0)
    lo, hi = s["geometry"]["over_ref_ci"]
    assert lo <= s["geometry"]["over_ref"] <= hi and s["geometry"]["over_ref"] > 10
    lo, hi = s["geometry"]["rmse_ci"]
    assert lo <= s["geometry"]["rmse"] <= hi


def test_the_late_figures_count_only_the_samples_after_the_transient():
    res = _result(np.random.default_rng(1))
    late = res["t"] >= res["t_late"]
    res["errors"]["ukf"][:, ~late] = 3.0            # a transient before t_late only
    s = E.summarize(res)
    assert s["ukf"]["rmse"] > 1.0
    want = np.sqrt(np.mean(res["errors"]["ukf"][:, late] ** 2))
    assert s["ukf"]["rmse_late"] == pytest.approx(want)


def test_the_spec_refuses_bad_settings_naming_them():
    for kw, name in (({"records": 0}, "records"), ({"particles": 1.5}, "particles"), ({"every": -1}, "every"),
                     ({"window": 0.0}, "window"), ({"records": True}, "records")):
        with pytest.raises(ValueError, match=name):
            E.EstimationSpec(**kw).validate()


def test_the_saved_study_comes_back_and_refuses_other_settings(tmp_path):
    res = _result(np.random.default_rng(2))
    res.update(window_samples=10, diagnostics={}, records=4, sigma_w=0.02, sigma_v=0.02, every_record={}, pcrb={},
               t_bound=res["t"][res["bound_index"]])
    spec, inputs = E.EstimationSpec(), {"data": "abc"}
    E.save(res, tmp_path, spec, inputs)
    back = E.load(tmp_path, spec, inputs)
    np.testing.assert_allclose(back["errors"]["geometry"], res["errors"]["geometry"])
    with pytest.raises(ValueError, match="other settings"):
        E.load(tmp_path, E.EstimationSpec(particles=7), inputs)
    with pytest.raises(ValueError, match="other settings"):
        E.load(tmp_path, spec, {"data": "xyz"})

