"""The hybrid bank's compiled EKF (kkl_fdi._bank_numba): the torch EKF bank's results, at compiled speed."""
import numpy as np
import pytest
import torch
from test_hybrid import LIN, _one_thread, simulate_linear  # noqa: F401 - _one_thread: the module's autouse fixture

from kkl_fdi import _bank_numba as nb
from kkl_fdi.hybrid import _ekf_predict, hybrid_bank
from kkl_fdi.scenario import simulate_case
from kkl_fdi.systems import kuramoto, rossler

pytestmark = pytest.mark.skipif(nb.njit is None, reason="numba is not installed")

FIELDS = ("glr", "llr", "loglik", "nis", "distance", "x_nominal", "window_nis")
EXACT = ("cause", "tested", "armed")


def test_the_compiled_bank_clips_the_nis_as_the_lock_test_does():
    from kkl_fdi.hybrid import NIS_CLIP
    assert nb.NIS_CLIP == NIS_CLIP


def _same(a, b):
    """The compiled bank gives the torch bank's every output, to rounding, and the same restarts."""
    for name in FIELDS:
        u, v = getattr(a, name), getattr(b, name)
        scale = max(1.0, float(np.nanmax(np.abs(u))))
        np.testing.assert_allclose(v, u, rtol=0, atol=1e-8 * scale, err_msg=name)
    for name in EXACT:
        np.testing.assert_array_equal(getattr(b, name), getattr(a, name), err_msg=name)
    assert b.reanchors == a.reanchors
    assert (b.anchor, b.start) == (a.anchor, a.start)


def _records(system, faults, t_end, seed=0):
    recs = [simulate_case(system, f, sigma=0.02, seed=seed + i, t_end=t_end) for i, f in enumerate(faults)]
    return recs[0]["t"], np.stack([r["y"] for r in recs]), np.stack([r["x"] for r in recs])


def _kuramoto_case():
    """Two fault-free records, a bias and a drift, a gap of NaN readings, and one record whose anchor is
    1.5 rad off on every unmeasured phase (so its filter loses lock and is re-anchored)."""
    s = kuramoto()
    faults = [[], [], [{"kind": "bias", "sensor": 2, "onset": 4.0, "magnitude": 0.1}],
              [{"kind": "drift", "sensor": 5, "onset": 3.5, "magnitude": 0.05}], []]
    t, y, x = _records(s, faults, 7.0)
    x_hat = x + np.random.default_rng(1).normal(0.0, 0.05, x.shape)
    k_a = int(np.argmax(t >= 1.0))
    un = [j for j in range(s.n_x) if j not in s.measured]
    x_hat[4, :k_a + 14, un] += 1.5
    y[1, 300:310, 2] = np.nan
    y[2, 500, 0] = np.inf
    return s, t, y, x_hat


@pytest.mark.parametrize("settle_p, bias_sd", [(None, None), (0.2, None), (0.2, 1.0)])
def test_the_compiled_bank_is_the_torch_ekf_bank_on_the_kuramoto_network(settle_p, bias_sd):
    s, t, y, x_hat = _kuramoto_case()
    kw = dict(t_anchor=1.0, x0_sd=0.05, start=1.5, settle_p=settle_p, settle_max=1.0, filter="ekf", bias_sd=bias_sd)
    a = hybrid_bank(s, t, y, x_hat, engine="torch", **kw)
    b = hybrid_bank(s, t, y, x_hat, engine="numba", **kw)
    assert [e.record for e in a.reanchors if e.cause == "lock"], "the far anchor must lose lock"
    assert a.glr[2].max() > 50 and a.glr[3].max() > 50, "both faults must be seen"
    _same(a, b)


def test_the_compiled_bank_is_the_torch_ekf_bank_on_the_rossler_system():
    s = rossler()
    t, y, x = _records(s, [[], [{"kind": "bias", "sensor": 1, "onset": 3.0, "magnitude": 0.2}]], 6.0, seed=3)
    x_hat = x + np.random.default_rng(2).normal(0.0, 0.1, x.shape)
    kw = dict(t_anchor=1.0, x0_sd=0.1, settle_p=0.2, filter="ekf")
    _same(hybrid_bank(s, t, y, x_hat, engine="torch", **kw), hybrid_bank(s, t, y, x_hat, engine="numba", **kw))


@pytest.mark.parametrize("system", [kuramoto(), kuramoto(form="printed"), rossler()],
                         ids=["kuramoto-authors", "kuramoto-printed", "rossler"])
def test_the_compiled_prediction_is_forward_mode_differentiation_of_the_rk4_step(system):
    """x⁻ and F P Fᵀ + Q of one filter against the torch EKF's (F by forward-mode differentiation)."""
    code, om, A, kap, pr = nb.model_spec(system)
    n_x = system.n_x
    rng = np.random.default_rng(4)
    x = np.r_[rng.uniform(-2, 2, n_x), 0.3]
    L = np.tril(rng.normal(size=(n_x + 1, n_x + 1))) * 0.2
    P = L @ L.T
    m = max(n_x + 1, 3)
    ws, wsv = np.zeros((15, m, m)), np.zeros((8, m))
    work = tuple(wsv) + tuple(ws[:7])
    xn, Pn = x.copy(), P.copy()
    nb._predict(code, xn, Pn, 0.01, om, A, kap, pr, 1e-6, 3e-5, work)
    xt, Pt = _ekf_predict(system.f_torch, torch.tensor(np.stack([x, x])), torch.tensor(np.stack([P, P])), None,
                          0.01, n_x, 1e-6, 3e-5)
    np.testing.assert_allclose(xn, xt[0].numpy(), rtol=0, atol=1e-13)
    np.testing.assert_allclose(Pn, Pt[0].numpy(), rtol=0, atol=1e-13)
    assert not np.allclose(Pn, P + np.diag(np.r_[np.full(n_x, 1e-6), 3e-5]), atol=1e-6), "F must act"


def test_auto_runs_the_ekf_compiled_on_the_cpu_and_the_ukf_in_torch(monkeypatch):
    s, t, y, x_hat = _kuramoto_case()
    calls = []
    real = nb._records
    monkeypatch.setattr(nb, "_records", lambda *a: calls.append(1) or real(*a))
    kw = dict(t_anchor=1.0, x0_sd=0.05)
    hybrid_bank(s, t[:200], y[:1, :200], x_hat[:1, :200], filter="ekf", **kw)
    assert calls == [1]
    hybrid_bank(s, t[:200], y[:1, :200], x_hat[:1, :200], filter="ukf", **kw)
    hybrid_bank(s, t[:200], y[:1, :200], x_hat[:1, :200], filter="ekf", engine="torch", **kw)
    assert calls == [1]


@pytest.mark.parametrize("kw, words", [
    ({"engine": "numba", "filter": "ukf"}, "EKF only"),
    ({"engine": "jit", "filter": "ekf"}, "unknown engine"),
])
def test_an_engine_that_cannot_run_is_refused_by_name(kw, words):
    s, t, y, x_hat = _kuramoto_case()
    with pytest.raises(ValueError, match=f"^engine: .*{words}"):
        hybrid_bank(s, t, y, x_hat, t_anchor=1.0, x0_sd=0.05, **kw)


def test_a_system_without_a_compiled_model_is_refused_by_the_numba_engine_and_runs_in_torch():
    t = np.arange(300) * 0.01
    x, y = simulate_linear(LIN, t, np.array([1.0, 0.0, 0.5]), 0.02, 0)
    assert nb.model_spec(LIN) is None and not nb.available(LIN)
    with pytest.raises(ValueError, match="^engine: .*no compiled model"):
        hybrid_bank(LIN, t, y, x + 0.01, t_anchor=0.0, x0_sd=0.05, filter="ekf", engine="numba")
    r = hybrid_bank(LIN, t, y, x + 0.01, t_anchor=0.0, x0_sd=0.05, filter="ekf")
    assert np.isfinite(r.glr).all()
