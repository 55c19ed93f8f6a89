"""The hybrid detector (kkl_fdi.hybrid): a KKL-anchored, bias-augmented filter bank with a GLR."""
import inspect

import numpy as np
import pytest
import torch

from kkl_fdi.hybrid import METHOD, hybrid_bank, periodic_coordinates
from kkl_fdi.scenario import simulate_case
from kkl_fdi.systems import System, kuramoto, rossler

JITTER = 1e-10   # the bank's default jitter, which the closed form below reproduces


@pytest.fixture(autouse=True, scope="module")
def _one_thread():
    """The bank's per-step tensors are small: threads only contend (20× slower on a busy 2-core machine)."""
    n = torch.get_num_threads()
    torch.set_num_threads(1)
    yield
    torch.set_num_threads(n)


class Linear(System):
    """ẋ = A x, y = x[measured]: the Kalman filter is exact."""

    def __init__(self, A, measured):
        A = np.asarray(A, dtype=np.float64)
        super().__init__(name="linear", n_x=A.shape[0], measured=tuple(measured))
        self.A = A

    def f_torch(self, x):
        return x @ torch.as_tensor(self.A.T).to(x)


class Broken(Linear):
    """A model that must never be evaluated (bad input is refused before any computation)."""

    def f_torch(self, x):
        raise AssertionError("the model was evaluated")


LIN = Linear([[0.0, 1.0, 0.0], [-1.0, -0.3, 0.5], [0.0, 0.0, -0.5]], measured=(0, 2))


def simulate_linear(system, t, x0, sigma, seed):
    rng = np.random.default_rng(seed)
    x = np.empty((t.size, system.n_x))
    x[0] = x0
    for k in range(1, t.size):
        dt = t[k] - t[k - 1]
        x[k] = x[k - 1] + dt * (system.A @ x[k - 1]) + sigma * np.sqrt(dt) * rng.standard_normal(system.n_x)
    return x, x[:, list(system.measured)] + sigma * rng.standard_normal((t.size, system.n_y))


def kalman_logliks(system, t, y, x_anchor, P_kkl, k_a, sigma_w, sigma_v, bias_rate):
    """The closed-form Kalman filter of each hypothesis (nominal, then a bias on each sensor) on the
    RK4-discretised linear model: ℓ^j_k for k > k_a, with invalid readings left out of the update."""
    n_x, n_y = system.n_x, system.n_y
    n = n_x + 1
    C = system.output_matrix()
    out = np.zeros((t.size, n_y + 1))
    for j in range(n_y + 1):
        Hj = np.hstack([C, np.zeros((n_y, 1))])
        if j:
            Hj[j - 1, n_x] = 1.0
        x = np.append(x_anchor, 0.0)
        P = np.zeros((n, n))
        P[:n_x, :n_x] = P_kkl
        P[n_x, n_x] = (bias_rate ** 2 if j else 0.0) + JITTER
        for k in range(k_a, t.size):
            if k > k_a:
                dt = t[k] - t[k - 1]
                M = dt * system.A
                Phi = np.eye(n)
                Phi[:n_x, :n_x] = np.eye(n_x) + M + M @ M / 2 + M @ M @ M / 6 + M @ M @ M @ M / 24
                q = np.full(n, (sigma_w * dt) ** 2 + JITTER)
                q[n_x] = (bias_rate ** 2 * dt if j else 0.0) + JITTER
                x, P = Phi @ x, Phi @ P @ Phi.T + np.diag(q)
            ok = np.isfinite(y[k])
            Hk, nu = Hj[ok], y[k][ok] - Hj[ok] @ x
            S = Hk @ P @ Hk.T + sigma_v ** 2 * np.eye(ok.sum())
            K = P @ Hk.T @ np.linalg.inv(S)
            x, P = x + K @ nu, (np.eye(n) - K @ Hk) @ P
            if k > k_a:
                out[k, j] = -0.5 * (nu @ np.linalg.solve(S, nu) + np.log(np.linalg.det(S))
                                    + ok.sum() * np.log(2 * np.pi))
    return out


@pytest.mark.parametrize("filt", ["ukf", "ekf"])
def test_logliks_on_a_linear_system_are_the_kalman_filters(filt):
    t = np.arange(250) * 0.01
    x, y = simulate_linear(LIN, t, [1.0, 0.0, -0.5], 0.02, seed=3)
    y[50:60, 0] += 0.3                                  # a bias on sensor 1, to give λ¹ something to do
    y[[120, 121, 230], 1] = np.nan                      # missing readings: left out of the update
    y[200, 0] = np.inf
    k_a = 40
    x_hat = x + np.random.default_rng(4).normal(0.0, 0.1, x.shape)
    P_kkl = np.diag([0.1, 0.2, 0.1]) ** 2
    kw = dict(sigma_w=0.05, sigma_v=0.02, bias_rate=0.1)
    r = hybrid_bank(LIN, t, y, x_hat, t_anchor=t[k_a], P0=P_kkl, reanchor_k=1e6, filter=filt, **kw)
    ref = kalman_logliks(LIN, t, y, x_hat[k_a], P_kkl, k_a, **kw)
    assert r.anchor == k_a and not r.reanchors
    np.testing.assert_allclose(r.loglik, ref, rtol=1e-9, atol=1e-9)
    np.testing.assert_allclose(r.llr, ref[:, 1:] - ref[:, :1], rtol=1e-8, atol=1e-8)
    assert np.all(r.loglik[:k_a + 1] == 0)


def test_the_bank_never_reads_what_comes_before_the_anchor():
    """Two records whose true initial states, readings and KKL estimates differ before t_anchor but agree
    from it on give the same bank, to rounding; the bank has no parameter for a true state at all."""
    s = kuramoto()
    a, b = (simulate_case(s, [], sigma=0.02, seed=seed, t_end=2.0) for seed in (1, 2))
    assert np.abs(a["x0"] - b["x0"]).max() > 0.5
    t, k_a = a["t"], 120
    rng = np.random.default_rng(0)
    xa = a["x"] + rng.normal(0.0, 0.05, a["x"].shape)
    y, x_hat = np.stack([a["y"], a["y"]]), np.stack([xa, xa])
    y[1, :k_a], x_hat[1, :k_a] = b["y"][:k_a], b["x"][:k_a]    # record 1: another start, same from t_anchor
    r = hybrid_bank(s, t, y, x_hat, t_anchor=t[k_a], x0_sd=0.05)
    for name in ("glr", "llr", "loglik", "nis", "distance"):
        v = getattr(r, name)
        np.testing.assert_allclose(v[1], v[0], rtol=1e-12, atol=1e-12, err_msg=name)
        assert np.all(v[:, :k_a] == 0), name
    np.testing.assert_allclose(r.x_nominal[1, k_a:], r.x_nominal[0, k_a:], rtol=1e-12, atol=1e-12)
    assert np.isnan(r.x_nominal[:, :k_a]).all()
    params = inspect.signature(hybrid_bank).parameters
    assert not {"x0", "x_true", "x0_true"} & set(params)


def test_a_filter_that_lost_lock_is_reanchored_and_recovers():
    """The anchor is 1.5 rad off on every unmeasured phase while the filter is told 0.05 rad; the KKL
    estimate is right from 0.1 s after the anchor on. The filter's windowed NIS says it is inconsistent
    once its window (``lock_window`` = 1 s) is full, the KKL disagrees, and the bank re-anchors there,
    once; its innovations are consistent again. Without re-anchoring they stay far from consistent."""
    s = kuramoto()
    rec = simulate_case(s, [], sigma=0.02, seed=5, t_end=4.0)
    t, k_a = rec["t"], 100
    un = [j for j in range(s.n_x) if j not in s.measured]
    x_hat = rec["x"] + np.random.default_rng(1).normal(0.0, 0.05, rec["x"].shape)
    x_hat[:k_a + 14, un] += 1.5
    r = hybrid_bank(s, t, rec["y"], x_hat, t_anchor=t[k_a], x0_sd=0.05)
    assert [e.cause for e in r.reanchors] == ["lock"]
    e = r.reanchors[0]
    W = int(round(1.0 / np.median(np.diff(t))))
    assert e.record == 0 and k_a + 14 <= e.sample <= k_a + W + 1 and e.time == t[e.sample]
    assert r.n_reanchors.tolist() == 1
    late = slice(e.sample + 100, None)
    assert 0.7 < r.nis[late].mean() < 1.4
    assert r.distance[late].max() < 8.0
    assert r.glr[late].max() < 10.0
    stuck = hybrid_bank(s, t, rec["y"], x_hat, t_anchor=t[k_a], x0_sd=0.05, reanchor_k=1e6)
    assert not stuck.reanchors
    assert stuck.nis[late].mean() > 2.0


def _far_anchor(seed=5, t_end=4.0):
    """A fault-free record whose anchor is 1.5 rad off on every unmeasured phase (told 0.05 rad), with the
    KKL right from 0.1 s after the anchor on (the lock test's record above)."""
    s = kuramoto()
    rec = simulate_case(s, [], sigma=0.02, seed=seed, t_end=t_end)
    k_a = 100
    un = [j for j in range(s.n_x) if j not in s.measured]
    x_hat = rec["x"] + np.random.default_rng(1).normal(0.0, 0.05, rec["x"].shape)
    x_hat[:k_a + 14, un] += 1.5
    return s, rec, k_a, x_hat


def test_the_settling_gate_holds_the_cusum_until_the_nominal_filter_is_consistent():
    """Without the gate, the CUSUM runs from the anchor while the far-off filter converges, and g gathers
    what the transient leaves. With it, g is 0 until the bank restarted and its nominal filter's windowed
    NIS over a full window is consistent; from then on it is the CUSUM of the same λ, and stays small.
    Everything but g and the arming is the same as without the gate here (the restart is the lock
    test's, at the same sample)."""
    s, rec, k_a, x_hat = _far_anchor()
    t = rec["t"]
    off = hybrid_bank(s, t, rec["y"], x_hat, t_anchor=t[k_a], x0_sd=0.05)
    on = hybrid_bank(s, t, rec["y"], x_hat, t_anchor=t[k_a], x0_sd=0.05, settle_p=0.2)
    assert off.armed[k_a:].all() and [e.sample for e in on.reanchors] == [e.sample for e in off.reanchors]
    k_r = on.reanchors[0].sample
    W = int(round(1.0 / np.median(np.diff(t))))
    k_arm = int(np.argmax(on.armed))
    assert k_r + W <= k_arm < k_r + W + 50 and on.armed[k_arm:].all() and not on.armed[:k_arm].any()
    assert np.all(on.glr[:k_arm] == 0)
    assert off.glr[k_a:k_r].max() > 3 * on.glr.max()
    g = np.zeros(s.n_y)
    for k in range(k_arm, t.size):
        g = np.maximum(0.0, g + on.llr[k])
    np.testing.assert_allclose(on.glr[-1], g, rtol=1e-12, atol=1e-12)


def test_a_fault_from_the_start_is_tested_by_the_gates_deadline():
    """A 0.5 bias on sensor 2 from the first sample keeps the nominal filter inconsistent: the gate never
    sees it settle, re-anchors it while it waits, and opens at its deadline (``settle_max`` after the
    start), never later; the fault is then detected and isolated. No silent "no fault"."""
    s = kuramoto()
    rec = simulate_case(s, [{"kind": "bias", "sensor": 2, "onset": 0.0, "magnitude": 0.5}], sigma=0.02,
                        seed=24, t_end=T_END)
    t = rec["t"]
    x_hat = rec["x"] + np.random.default_rng(8).normal(0.0, 0.05, rec["x"].shape)
    r = hybrid_bank(s, t, rec["y"], x_hat, t_anchor=T_ANCHOR, x0_sd=0.05, start=2.0, settle_p=0.2,
                    settle_max=1.0)
    k_s, k_dead = int(np.argmax(t >= 2.0)), int(np.argmax(t >= 3.0))
    k_arm = int(np.argmax(r.armed))
    assert k_s < k_arm <= k_dead + 1, "held while inconsistent, armed by the deadline"
    assert r.glr[-1].max() > THRESHOLD and r.isolate()[-1] == 2


@pytest.mark.parametrize("armed, spans", [
    ([1, 1, 1, 1, 1], []),
    ([0, 0, 1, 1, 1], [(2.0, 4.0)]),
    ([0, 0, 0, 1, 0], [(2.0, 6.0), (8.0, None)]),
    ([0, 0, 0, 0, 0], [(2.0, None)]),
])
def test_held_spans_are_the_gaps_from_the_start_on(armed, spans):
    from kkl_fdi.hybrid import held_spans
    t = 2.0 * np.arange(5.0)
    assert held_spans(t, np.asarray(armed, bool), 1) == spans


def test_a_covariance_that_breaks_restarts_the_bank_instead_of_giving_nan():
    """An unobservable unstable mode (ẋ₂ = 200 x₂): its variance overflows within a few hundred samples.
    The bank restarts from the anchor each time (cause "covariance"), and every statistic stays finite."""
    s = Linear([[-1.0, 0.0], [0.0, 200.0]], measured=(0,))
    t = np.arange(600) * 0.01
    x = np.zeros((t.size, 2))
    x[:, 0] = np.exp(-t)
    y = x[:, :1] + 0.02 * np.random.default_rng(0).standard_normal((t.size, 1))
    x_hat = x + 0.01
    r = hybrid_bank(s, t, y, x_hat, t_anchor=0.0, x0_sd=0.05)
    assert r.reanchors and {e.cause for e in r.reanchors} == {"covariance"}
    for name in ("glr", "llr", "loglik", "nis", "distance"):
        assert np.isfinite(getattr(r, name)).all(), name
    assert np.isfinite(r.x_nominal).all()


def test_invalid_readings_never_enter_the_filter():
    s = kuramoto()
    rec = simulate_case(s, [], sigma=0.02, seed=7, t_end=2.0)
    t, k_a = rec["t"], 60
    x_hat = rec["x"] + np.random.default_rng(2).normal(0.0, 0.05, rec["x"].shape)
    bad = [(100, 0), (101, 0), (150, 3), (151, 1)]
    runs = []
    for value in (np.nan, np.inf, -2e12, 1e300):
        y = rec["y"].copy()
        for k, i in bad:
            y[k, i] = value
        runs.append(hybrid_bank(s, t, y, x_hat, t_anchor=t[k_a], x0_sd=0.05))
    for r in runs:
        assert not r.reanchors
        for name in ("glr", "llr", "loglik", "nis"):
            assert np.isfinite(getattr(r, name)).all()
            np.testing.assert_array_equal(getattr(r, name), getattr(runs[0], name))
    clean = hybrid_bank(s, t, rec["y"], x_hat, t_anchor=t[k_a], x0_sd=0.05)
    np.testing.assert_array_equal(clean.loglik[:100], runs[0].loglik[:100])
    assert not np.array_equal(clean.loglik[100], runs[0].loglik[100])


def test_an_observer_computes_the_estimate_from_held_readings():
    """``observer=``: its estimate is computed on the readings with the invalid ones held (an observer
    refuses NaN), and the bank is the one given that estimate."""
    s = kuramoto()
    rec = simulate_case(s, [], sigma=0.02, seed=8, t_end=1.0)
    x_hat = rec["x"] + 0.01
    seen = []

    class Stub:
        def estimate(self, t, y):
            seen.append(np.array(y))
            return type("E", (), {"x_hat": np.broadcast_to(x_hat, y.shape[:-1] + (s.n_x,)).copy()})()

    y = rec["y"].copy()
    y[50, 2] = np.nan
    a = hybrid_bank(s, rec["t"], y, observer=Stub(), t_anchor=0.3, x0_sd=0.05)
    b = hybrid_bank(s, rec["t"], y, x_hat, t_anchor=0.3, x0_sd=0.05)
    assert np.isfinite(seen[0]).all() and seen[0][0, 50, 2] == y[49, 2]
    np.testing.assert_array_equal(a.glr, b.glr)


def good_args():
    t = np.arange(50) * 0.01
    return dict(system=Broken([[0.0, 1.0], [-1.0, 0.0]], measured=(0,)), t=t, y=np.zeros((2, 50, 1)),
                x_hat=np.zeros((2, 50, 2)), t_anchor=0.1, x0_sd=0.1)


@pytest.mark.parametrize("change, name", [
    ({"x0_sd": 0.0}, "x0_sd"),
    ({"x0_sd": -0.1}, "x0_sd"),
    ({"x0_sd": [0.1, np.nan]}, "x0_sd"),
    ({"x0_sd": [0.1, 0.1, 0.1]}, "x0_sd"),
    ({"x0_sd": None}, "x0_sd"),
    ({"x0_sd": None, "P0": [[1.0, 2.0], [2.0, 1.0]]}, "P0"),
    ({"x0_sd": None, "P0": [[1.0, 0.0], [0.0, 0.0]]}, "P0"),
    ({"x0_sd": None, "P0": [[1.0, 0.1], [0.0, 1.0]]}, "P0"),
    ({"x0_sd": None, "P0": np.eye(3)}, "P0"),
    ({"P0": np.eye(2)}, "x0_sd"),
    ({"sigma_v": 0.0}, "sigma_v"),
    ({"sigma_v": -1.0}, "sigma_v"),
    ({"sigma_w": 0.0}, "sigma_w"),
    ({"sigma_w": np.nan}, "sigma_w"),
    ({"reanchor_k": 0.0}, "reanchor_k"),
    ({"reanchor_k": -3.0}, "reanchor_k"),
    ({"bias_rate": 0.0}, "bias_rate"),
    ({"q_inflation": 0.0}, "q_inflation"),
    ({"filter": "pf"}, "filter"),
    ({"lock_window": 0.0}, "lock_window"),
    ({"lock_p": 0.0}, "lock_p"),
    ({"lock_p": 1.0}, "lock_p"),
    ({"lead_glr": -1.0}, "lead_glr"),
    ({"lead_glr": np.inf}, "lead_glr"),
    ({"settle_p": 0.0}, "settle_p"),
    ({"settle_p": 1.0}, "settle_p"),
    ({"settle_p": "often"}, "settle_p"),
    ({"settle_max": 0.0}, "settle_max"),
    ({"settle_max": np.nan}, "settle_max"),
    ({"bias_sd": 0.0}, "bias_sd"),
    ({"bias_sd": -0.1}, "bias_sd"),
    ({"engine": "gpu"}, "engine"),
    ({"start": 0.5}, "start"),
    ({"start": -1.0}, "start"),
    ({"start": 0.05}, "start"),          # before the anchor (0.1 s): no filter runs there yet
    ({"start": "soon"}, "start"),
    ({"t_anchor": 0.49}, "t_anchor"),
    ({"t_anchor": -1.0}, "t_anchor"),
    ({"y": np.zeros((2, 49, 1))}, "y"),
    ({"y": np.zeros((2, 50, 2))}, "y"),
    ({"x_hat": np.zeros((2, 50, 3))}, "x_hat"),
    ({"x_hat": np.zeros((1, 50, 2))}, "x_hat"),
    ({"x_hat": np.full((2, 50, 2), np.nan)}, "x_hat"),
    ({"x_hat": None}, "x_hat"),
    ({"t": np.zeros(50)}, "t"),
])
def test_bad_input_is_refused_before_any_computation(change, name):
    kw = good_args()
    kw.update(change)
    with pytest.raises(ValueError, match=f"^{name}:"):
        hybrid_bank(kw.pop("system"), kw.pop("t"), kw.pop("y"), kw.pop("x_hat"), **kw)


def test_estimates_before_the_anchor_may_be_anything():
    kw = good_args()
    kw["x_hat"][:, :5] = np.nan
    kw["system"] = Linear([[0.0, 1.0], [-1.0, 0.0]], measured=(0,))
    r = hybrid_bank(kw.pop("system"), kw.pop("t"), kw.pop("y"), kw.pop("x_hat"), **kw)
    assert np.isfinite(r.glr).all()


def test_periodic_coordinates_come_from_the_system():
    assert periodic_coordinates(kuramoto()).all()
    assert not periodic_coordinates(rossler()).any()
    s = Linear(np.zeros((3, 3)), measured=(0,))
    s.periodic = (2,)
    assert periodic_coordinates(s).tolist() == [False, False, True]


def test_wrapped_innovations_ignore_whole_turns():
    """Readings of an angle written modulo 2π (an instrument's wrapped output) give the bank of the
    unwrapped readings."""
    s = kuramoto()
    rec = simulate_case(s, [], sigma=0.02, seed=9, t_end=1.5)
    x_hat = rec["x"] + np.random.default_rng(3).normal(0.0, 0.05, rec["x"].shape)
    a = hybrid_bank(s, rec["t"], rec["y"], x_hat, t_anchor=0.3, x0_sd=0.05)
    b = hybrid_bank(s, rec["t"], np.mod(rec["y"], 2 * np.pi), x_hat, t_anchor=0.3, x0_sd=0.05)
    np.testing.assert_allclose(b.loglik, a.loglik, rtol=1e-7, atol=1e-7)


# --------------------------------------------------------------------------- detection
T_END, T_ANCHOR, ONSET, THRESHOLD = 6.0, 1.5, 3.5, 15.0
FAULTS = [[], [], [], [{"kind": "bias", "sensor": 2, "onset": ONSET, "magnitude": 0.1}],
          [{"kind": "bias", "sensor": 4, "onset": ONSET, "magnitude": 0.1}]]


@pytest.fixture(scope="module")
def kuramoto_bank():
    s = kuramoto()
    recs = [simulate_case(s, f, sigma=0.02, seed=20 + i, t_end=T_END) for i, f in enumerate(FAULTS)]
    x = np.stack([r["x"] for r in recs])
    x_hat = x + np.random.default_rng(5).normal(0.0, 0.05, x.shape)   # the KKL, to its measured error
    return recs[0]["t"], hybrid_bank(s, recs[0]["t"], np.stack([r["y"] for r in recs]), x_hat,
                                     t_anchor=T_ANCHOR, x0_sd=0.05)


def test_no_false_alarm_on_fault_free_records(kuramoto_bank):
    t, r = kuramoto_bank
    assert METHOD == r.method == "hybrid-glr"
    assert r.glr[:3].max() < THRESHOLD / 2
    assert r.n_reanchors[:3].tolist() == [0, 0, 0]
    assert 0.8 < r.nis[:3, r.anchor + 1:].mean() < 1.2


def test_a_bias_is_detected_and_isolated_to_its_sensor(kuramoto_bank):
    t, r = kuramoto_bank
    onset = int(np.argmax(t >= ONSET))
    for b, sensor in ((3, 2), (4, 4)):
        assert r.glr[b, :onset].max() < THRESHOLD / 2
        k = int(np.argmax(r.glr[b].max(-1) > THRESHOLD))
        assert onset <= k < onset + int(1.0 / (t[1] - t[0])), "detected within 1 s"
        assert r.isolate()[b, k] == sensor
        assert r.isolate()[b, -1] == sensor


def test_the_bank_runs_on_the_rossler_system():
    s = rossler()
    recs = [simulate_case(s, f, sigma=0.02, seed=30, t_end=5.0)
            for f in ([], [{"kind": "bias", "sensor": 2, "onset": 2.5, "magnitude": 0.2}])]
    x_hat = np.stack([r["x"] for r in recs]) + np.random.default_rng(6).normal(0.0, 0.05, (2, recs[0]["t"].size, 3))
    r = hybrid_bank(s, recs[0]["t"], np.stack([q["y"] for q in recs]), x_hat, t_anchor=1.0, x0_sd=0.05)
    assert r.glr[0].max() < THRESHOLD / 2 and not r.reanchors
    assert r.glr[1].max() > THRESHOLD and r.isolate()[1, -1] == 2


# --------------------------------------------------------------------------- the lock test
def test_a_locked_filter_is_not_reanchored_when_only_the_kkl_wanders(kuramoto_bank):
    """A fault-free record, the filter locked: the KKL estimate makes a 2-rad excursion on every
    unmeasured phase for 1 s. The filter's own innovations stay consistent, so the bank does not follow
    the KKL: no restart, and the GLR is the one of the undisturbed KKL, bit for bit. The KKL does
    disagree far beyond k (the disagreement alone, the old rule, would have restarted it)."""
    s = kuramoto()
    rec = simulate_case(s, [], sigma=0.02, seed=20, t_end=T_END)
    t = rec["t"]
    un = [j for j in range(s.n_x) if j not in s.measured]
    x_hat = rec["x"] + np.random.default_rng(5).normal(0.0, 0.05, rec["x"].shape)
    wander = x_hat.copy()
    k0, k1 = int(np.argmax(t >= 3.0)), int(np.argmax(t >= 4.0))
    wander[k0:k1, un] += 2.0
    a = hybrid_bank(s, t, rec["y"], x_hat, t_anchor=T_ANCHOR, x0_sd=0.05)
    b = hybrid_bank(s, t, rec["y"], wander, t_anchor=T_ANCHOR, x0_sd=0.05)
    assert not a.reanchors and not b.reanchors
    assert b.distance[k0:k1].max() > 8.0 * 3
    np.testing.assert_array_equal(b.glr, a.glr)
    np.testing.assert_array_equal(b.x_nominal[k0:], a.x_nominal[k0:])
    assert b.window_nis[k0:k1].max() < 1.3


def test_a_bias_fault_does_not_restart_the_bank_once_its_hypothesis_leads():
    """A 0.5 bias on sensor 3, and a KKL that the fault drags 1 rad off on the unmeasured phases from the
    onset on. The nominal filter is then inconsistent and far from the KKL, but the lock test tests the
    leading hypothesis's filter, which explains the readings: no restart, the fault's evidence keeps
    growing, and it isolates sensor 3. Testing the nominal filter instead (``lead_glr`` never reached)
    restarts the bank and erases the evidence."""
    s = kuramoto()
    rec = simulate_case(s, [{"kind": "bias", "sensor": 3, "onset": ONSET, "magnitude": 0.5}], sigma=0.02,
                        seed=23, t_end=T_END)
    t = rec["t"]
    onset = int(np.argmax(t >= ONSET))
    un = [j for j in range(s.n_x) if j not in s.measured]
    x_hat = rec["x"] + np.random.default_rng(7).normal(0.0, 0.05, rec["x"].shape)
    x_hat[onset:, un] += 1.0
    r = hybrid_bank(s, t, rec["y"], x_hat, t_anchor=T_ANCHOR, x0_sd=0.05)
    assert not r.reanchors
    assert (r.tested[onset + 5:] == 3).all()
    assert r.distance[onset + 5:].max() > 8.0
    assert r.window_nis[onset + 5:].max() < 1.3
    assert r.glr[-1].max() > 10 * THRESHOLD and r.isolate()[-1] == 3
    nominal = hybrid_bank(s, t, rec["y"], x_hat, t_anchor=T_ANCHOR, x0_sd=0.05, lead_glr=1e12)
    assert nominal.reanchors and all(e.sample > onset for e in nominal.reanchors)
    assert nominal.glr[-1].max() < r.glr[-1].max() / 2


def test_start_begins_the_cusum_and_leaves_the_rest_alone(kuramoto_bank):
    """``start``: g is 0 before it and the CUSUM of the same λ from it on; the filters, λ and restarts do
    not depend on it; the default is the anchor."""
    t, r = kuramoto_bank
    assert r.start == r.anchor
    s = kuramoto()
    recs = [simulate_case(s, f, sigma=0.02, seed=20 + i, t_end=T_END) for i, f in enumerate(FAULTS)]
    x = np.stack([q["x"] for q in recs])
    x_hat = x + np.random.default_rng(5).normal(0.0, 0.05, x.shape)
    late = hybrid_bank(s, t, np.stack([q["y"] for q in recs]), x_hat, t_anchor=T_ANCHOR, x0_sd=0.05,
                       start=3.0)
    k_s = int(np.argmax(t >= 3.0))
    assert late.start == k_s
    np.testing.assert_array_equal(late.llr, r.llr)
    np.testing.assert_array_equal(late.x_nominal, r.x_nominal)
    assert np.all(late.glr[:, :k_s] == 0)
    g = np.zeros(late.glr.shape[::2])
    for k in range(k_s, t.size):
        g = np.maximum(0.0, g + late.llr[:, k])
        np.testing.assert_allclose(late.glr[:, k], g, rtol=1e-12, atol=1e-12)


# ------------------------------------------------------------------------------ in the benchmark
def _bench_spec(**kw):
    from kkl_fdi import benchmark as bm
    base = dict(sigma=0.02, t_end=9.0, n_seeds=1, n_fault_free=3, n_calib=3, kinds=["bias"],
                magnitudes={"bias": [0.5]}, onset_range=(6.0, 6.5), window=2.5, multipliers=[1.0, 2.0],
                methods=["geometry-cusum-r", "hybrid-glr", "hybrid-prior"])
    return bm.BenchmarkSpec(**{**base, **kw})


def test_the_benchmarks_hybrid_never_reads_the_truth(model):
    """The hybrid's source is the same whether the records' true states are right or garbage; only the
    scoring of its lock (off_lock) reads them. A bank that started from, or re-anchored on, the truth
    would fail this."""
    from kkl_fdi import benchmark as bm
    from kkl_fdi.benchmark.grid import scenarios, simulate_records
    _, obs = model
    s, dt = obs.system, float(obs.meta["dt"])
    spec = _bench_spec()
    rows = scenarios(spec, s.n_y).iloc[:4]
    t, y, x = simulate_records(s, spec, rows, dt, stream=2, n_total=len(rows))
    anchor = {"geometry": np.full(s.n_x, 0.3), "paper": np.full(s.n_x, 0.3)}
    need = {"hy_geometry", "hy_prior", "hy_paper"}          # hy_paper: the route of a system without geometry
    kw = dict(anchor=anchor, onset=rows["onset"].to_numpy(dtype=float))
    models = {"geometry": obs, "paper": obs}
    a = bm.sources(models, s, t, y, spec, need, x0=x[:, 0], truth=x, **kw)
    rng = np.random.default_rng(3)
    junk = x + rng.uniform(-3, 3, x.shape)
    b = bm.sources(models, s, t, y, spec, need, x0=junk[:, 0], truth=junk, **kw)
    for name in ("hy_geometry", "hy_prior", "hy_geometry:restarts", "hy_prior:restarts"):
        np.testing.assert_array_equal(a[name], b[name])
    np.testing.assert_array_equal(a["hy_paper"], a["hy_geometry"])     # the same observer under either name
    assert a["hy_geometry"].shape == y.shape and a["hy_geometry"][:, t < bm.HYBRID["start"] - 1e-9].max() == 0.0
    assert not np.array_equal(a["hy_prior:off_lock"], b["hy_prior:off_lock"]) or \
        not np.array_equal(a["hy_geometry:off_lock"], b["hy_geometry:off_lock"])


def test_the_hybrid_runs_in_the_benchmark_with_its_anchor_and_lock_counts(model):
    from kkl_fdi import benchmark as bm
    _, obs = model
    s, dt = obs.system, float(obs.meta["dt"])
    spec = _bench_spec()
    res = bm.run_benchmark(s, {"geometry": obs}, spec, dt, progress=False)
    cal = res["calibration"]
    sd = np.asarray(cal["hybrid-glr"]["anchor"])
    assert sd.shape == (s.n_x,) and np.all(sd > 0) and "anchor" not in cal["hybrid-prior"]
    d = res["decisions"]
    hy = d[d["method"] == "hybrid-glr"]
    assert hy["restarts"].notna().all() and hy["off_lock"].isin([0.0, 1.0]).all()
    assert d.loc[d["method"] == "geometry-cusum-r", "restarts"].isna().all()
    assert "hybrid-glr" in res["timing"]["sources"] or "hy_geometry" in res["timing"]["sources"]
    lt = bm.lock_table(d)
    assert set(lt["method"]) == {"hybrid-glr", "hybrid-prior"}
    assert (lt["fault-free records"] == spec.n_fault_free).all()
    m = bm.matched_delays(bm.with_classes(d), ["hybrid-glr", "geometry-cusum-r"], reference="hybrid-glr",
                          resolution=dt)
    assert set(m["method"]) <= {"hybrid-glr", "geometry-cusum-r"}
    ref = m[m["method"] == "hybrid-glr"]
    assert ((ref["ratio"] == 1.0) | ref["ratio"].isna()).all()
    view = bm.matched_view(m)
    assert ("hybrid-glr", "detected") in view.columns


def test_the_calibration_keeps_the_hybrids_anchor(model, tmp_path):
    from kkl_fdi import benchmark as bm
    _, obs = model
    s, dt = obs.system, float(obs.meta["dt"])
    spec = _bench_spec(methods=["hybrid-glr"])
    part = bm.calibrate_run(s, {"geometry": obs}, spec, dt)
    bm.save_calibration(part, tmp_path / "cal.json", spec)
    back = bm.load_calibration(tmp_path / "cal.json", spec)["calibration"]
    np.testing.assert_allclose(back["hybrid-glr"]["anchor"], part["calibration"]["hybrid-glr"]["anchor"])


def test_anchor_sd_is_the_wrapped_rmse_at_the_anchor():
    from kkl_fdi import kuramoto
    from kkl_fdi.hybrid import anchor_sd
    s = kuramoto()
    t = np.linspace(0.0, 3.0, 31)
    x = np.zeros((4, t.size, s.n_x))
    xh = x.copy()
    xh[:, :, 7] = 2 * np.pi + 0.1           # a whole turn off: wrapped, 0.1
    xh[:, 10, 8] = [0.3, -0.3, 0.3, -0.3]
    sd = anchor_sd(s, t, xh, x, 1.0)
    assert sd[7] == pytest.approx(0.1) and sd[8] == pytest.approx(0.3) and sd[0] == pytest.approx(1e-3)
    with pytest.raises(ValueError, match="^t_anchor"):
        anchor_sd(s, t, xh, x, 5.0)
    with pytest.raises(ValueError, match="^x_hat"):
        anchor_sd(s, t, xh[:, :5], x, 1.0)


def test_off_lock_looks_only_between_start_and_onset():
    from kkl_fdi import kuramoto
    from kkl_fdi.hybrid import off_lock
    s = kuramoto()
    t = np.linspace(0.0, 10.0, 101)
    x = np.zeros((3, t.size, s.n_x))
    xn = x.copy()
    xn[:, 80:, 6] = 1.5                     # off by 1.5 rad from 8 s on
    xn[:, :, 0] = 3.0                       # a measured coordinate never counts
    got = off_lock(s, xn, x, t, 2.0, np.array([np.nan, 5.0, 9.0]))
    assert got.tolist() == [True, False, True]
    xn[:, 80:, 6] = 2 * np.pi               # a whole turn is no error
    assert not off_lock(s, xn, x, t, 2.0).any()


# ------------------------------------------------------------------------------ the front door
@pytest.fixture(scope="module")
def hybrid_model(model, tmp_path_factory):
    """A copy of the small observer with the hybrid's thresholds, from a tiny calibration run."""
    import shutil

    from kkl_fdi import benchmark as bm
    path, obs = model
    d = tmp_path_factory.mktemp("hybrid") / "obs"
    shutil.copytree(path, d)
    spec = _bench_spec(methods=["hybrid-glr"], n_calib=3)
    part = bm.calibrate_run(obs.system, {"geometry": obs}, spec, float(obs.meta["dt"]))
    assert bm.save_hybrid_thresholds(part, spec, d).name == "thresholds_hybrid.json"
    return d, obs


def test_the_front_door_gives_the_hybrid_with_its_calibration(hybrid_model, tmp_path):
    from kkl_fdi.fdi import Detector
    from kkl_fdi.hybrid import HybridDetector
    from kkl_fdi.scenario import simulate_case
    d, obs = hybrid_model
    det = Detector.from_saved(d, method="hybrid-glr")
    assert isinstance(det, HybridDetector) and det.method == "hybrid-glr"
    desc = det.describe()
    assert desc["method"] == "hybrid-glr" and "not a rate per day" in desc["thresholds"]
    assert len(desc["threshold_values"]["h"]) == obs.system.n_y
    case = simulate_case(obs.system, [{"kind": "bias", "sensor": 3, "onset": 6.0, "magnitude": 1.0}], sigma=0.02,
                         seed=2, t_end=9.0, dt=float(obs.meta["dt"]))
    res = det.run(case["t"], case["y"])
    t = case["t"]
    # a calibration of three short records on a briefly trained observer: an early alarm may happen, but
    # the fault must be caught and its sensor isolated once it is there and the test runs (the settling
    # gate may hold it up to settle_max after the start, and says so), and nothing decided before the start
    st = det.settings
    assert st["settle_p"] > 0 and all(b is not None and b <= st["start"] + st["settle_max"] + 0.01
                                      for a, b in res.held)
    live = max([6.0] + [b for a, b in res.held])
    assert res.detection_time is not None and res.detected[t >= live + 0.5].mean() > 0.5
    assert 3 in res.isolation_times and res.isolated[t >= live + 0.5, 2].mean() > 0.5
    assert not res.detected[t < st["start"] - 1e-9].any()
    for a, b in res.held:
        assert not res.detected[(t >= a) & (t < b)].any()
    assert set(res.summary()) >= {"detected_at", "isolated", "reanchors", "held", "samples"}
    with pytest.raises(ValueError, match="^t:"):
        det.run(case["t"][case["t"] < 4.0], case["y"][case["t"] < 4.0])
    with pytest.raises(ValueError, match="^false_alarms_per_day"):
        Detector.from_saved(d, method="hybrid-glr", false_alarms_per_day=1.0)


def test_the_front_door_refuses_the_hybrid_without_its_calibration(model):
    from kkl_fdi.fdi import Detector
    with pytest.raises(ValueError, match="^method: hybrid-glr: .* no hybrid calibration"):
        Detector.from_saved(model[0], method="hybrid-glr")


def test_the_cli_runs_the_hybrid_on_a_file_and_refuses_a_stream(hybrid_model, model, tmp_path, capsys):
    import io
    import json

    from kkl_fdi.cli import main
    d, obs = hybrid_model
    src, out = tmp_path / "in.csv", tmp_path / "out.csv"
    assert main(["simulate", "--fault", "kind=bias,sensor=2,onset=6,magnitude=1", "-o", str(src), "--model", str(d),
                 "--t-end", "9"]) == 0
    capsys.readouterr()
    assert main(["detect", str(src), "-o", str(out), "--model", str(d), "--method", "hybrid-glr"]) == 0
    summ = json.loads(capsys.readouterr().out)
    assert summ["method"] == "hybrid-glr" and summ["detected_at"] is not None and "2" in summ["isolated"]
    dec = np.loadtxt(out, delimiter=",", skiprows=1)
    n_y = obs.system.n_y
    live = max([7.0] + [r["until"] + 0.5 for r in summ["held"]])   # once the fault is there and the test runs
    assert dec[dec[:, 0] >= live, 1 + n_y + 1 + 1].mean() > 0.5       # isolated2
    assert isinstance(summ["reanchors"], list) and isinstance(summ["held"], list)
    header = out.read_text().splitlines()[0].split(",")
    n = obs.system.n_y
    each = range(1, n + 1)
    assert header == (["t"] + [f"g{i}" for i in each] + ["detected"] + [f"isolated{i}" for i in each] + ["restart"]
                      + [f"invalid{i}" for i in each])
    import sys
    old = sys.stdin
    sys.stdin = io.StringIO(src.read_text())
    try:
        assert main(["detect", "-", "--model", str(d), "--method", "hybrid-glr"]) == 2
    finally:
        sys.stdin = old
    assert "--method: hybrid-glr decides a whole record" in capsys.readouterr().err
    assert main(["detect", str(src), "-o", str(tmp_path / "x.csv"), "--model", str(model[0]),
                 "--method", "hybrid-glr"]) == 2
    err = capsys.readouterr().err
    assert "--method: hybrid-glr" in err and "no hybrid calibration" in err and not (tmp_path / "x.csv").exists()


def test_invalid_readings_are_a_fault_of_their_sensor_not_a_silent_no_fault(hybrid_model):
    from kkl_fdi.fdi import Detector
    from kkl_fdi.scenario import simulate_case
    d, obs = hybrid_model
    det = Detector.from_saved(d, method="hybrid-glr")
    case = simulate_case(obs.system, [], sigma=0.02, seed=4, t_end=8.0, dt=float(obs.meta["dt"]))
    y = case["y"].copy()
    y[case["t"] >= 6.0, 1] = 1e300
    res = det.run(case["t"], y)
    assert res.detection_time == case["t"][case["t"] >= 6.0][0]          # the first invalid sample
    assert 2 in res.isolation_times and res.isolated[case["t"] >= 6.0, 1].all()


class Spy(Linear):
    """Records torch's thread count at each evaluation of the model."""

    def __init__(self, *a):
        super().__init__(*a)
        self.threads = set()

    def f_torch(self, x):
        self.threads.add(torch.get_num_threads())
        return super().f_torch(x)


@pytest.mark.parametrize("records, inside", [(1, {1}), (33, {2})])
def test_a_small_batch_runs_on_one_thread_and_the_callers_setting_is_restored(records, inside):
    """One thread for a few records (a second only spins on tensors this small); a large batch keeps the
    caller's threads; either way the caller's setting is back afterwards."""
    spy = Spy(LIN.A, LIN.measured)
    t = np.arange(40) * 0.01
    x, y = simulate_linear(spy, t, np.array([1.0, 0.0, 0.5]), 0.02, 0)
    torch.set_num_threads(2)
    try:
        hybrid_bank(spy, t, np.repeat(y[None], records, 0), np.repeat(x[None], records, 0) + 0.01, t_anchor=0.0,
                    x0_sd=0.05, device="cpu")
        assert spy.threads == inside
        assert torch.get_num_threads() == 2
    finally:
        torch.set_num_threads(1)


def test_a_bias_present_at_the_anchor_is_isolated_with_either_bias_prior():
    """A bias of 0.5 rad on sensor 2 from the start, which the KKL estimate follows: the summed log-likelihood
    ratios over the first second after the anchor name sensor 2 with the default prior on the biases (sd 0.05)
    and with ``bias_sd`` = 1, and the prior acts (the evidence differs)."""
    s = kuramoto()
    rec = simulate_case(s, [{"kind": "bias", "sensor": 2, "onset": 0.0, "magnitude": 0.5}], sigma=0.02, seed=9,
                        t_end=3.0)
    x_hat = rec["x"] + np.random.default_rng(3).normal(0.0, 0.05, rec["x"].shape)
    x_hat[:, 1] += 0.5                       # the KKL follows the biased reading
    k_a, k_end = 40, 40 + 130
    ev = [hybrid_bank(s, rec["t"], rec["y"], x_hat, t_anchor=rec["t"][k_a], x0_sd=0.05, **kw).llr[k_a:k_end].sum(0)
          for kw in ({}, {"bias_sd": 1.0})]
    assert [int(np.argmax(e)) for e in ev] == [1, 1]
    assert abs(ev[0][1] - ev[1][1]) > 1.0


# --------------------------------------------------------------------------- isolation after an alarm
@pytest.fixture(scope="module")
def shipped_windows():
    """The shipped observer's hybrid, and four records of 16 s: an abrupt bias on sensor 4 at 10 s, a slow drift
    on sensor 2 from 8 s (which the KKL residual loses), and two fault-free ones, with the KKL estimate."""
    from kkl_fdi.cli import shipped_observer
    from kkl_fdi.fdi import Detector
    hy = Detector.from_saved(shipped_observer(), method="hybrid-glr")
    obs, dt = hy.obs, float(hy.obs.meta["dt"])
    faults = [[{"kind": "bias", "sensor": 4, "onset": 10.0, "magnitude": 0.5}],
              [{"kind": "drift", "sensor": 2, "onset": 8.0, "magnitude": 0.05}], [], []]
    recs = [simulate_case(obs.system, f, sigma=0.02, seed=40 + i, t_end=16.0, dt=dt) for i, f in enumerate(faults)]
    t = recs[0]["t"]
    y = np.stack([r["y"] for r in recs])
    return hy, t, y, np.stack([obs.estimate(t, r["y"]).x_hat for r in recs])


def test_window_isolation_names_the_faulty_sensor_and_none_after_a_false_alarm(shipped_windows):
    """An alarm 50 ms after the bias, one 6 s after the drift began (its window starts with the fault present),
    one on a fault-free record (a false alarm: no single bias explains it, so no sensor is named), none on the
    last record."""
    from kkl_fdi.hybrid import window_isolation
    hy, t, y, x_hat = shipped_windows
    out = window_isolation(hy, t, y, x_hat, [10.05, 14.0, 12.0, None])
    assert [o and o["sensor"] for o in out] == [4, 2, None, None]
    assert out[0]["anchor"] == pytest.approx(5.05, abs=0.01) and out[0]["time"] == pytest.approx(12.05, abs=0.01)
    assert out[1]["time"] == t[-1] and out[1]["anchor"] == pytest.approx(9.0, abs=0.01)   # kept inside the record
    assert max(out[2]["evidence"]) < 0
    for o in out[:2]:
        e = sorted(o["evidence"])
        assert e[-1] > 3 * e[-2], "the faulty sensor's evidence dominates"


def test_window_isolation_reads_nothing_before_its_window(shipped_windows):
    from kkl_fdi.hybrid import window_isolation
    hy, t, y, x_hat = shipped_windows
    a = window_isolation(hy, t, y[:1], x_hat[:1], [10.05])
    k0 = int(np.searchsorted(t, a[0]["anchor"] - 1e-9))
    y2, x2 = y[:1].copy(), x_hat[:1].copy()
    y2[:, :k0], x2[:, :k0] = 1e300, np.nan
    assert window_isolation(hy, t, y2, x2, [10.05]) == a


@pytest.mark.parametrize("change, name", [
    ({"look": 0.0}, "look"), ({"bias_sd": -1.0}, "bias_sd"), ({"horizon": np.nan}, "horizon"),
    ({"skip": 8.0}, "skip"), ({"alarms": [10.0]}, "alarms"), ({"alarms": [10.0, 99.0]}, "alarms"),
    ({"t_cut": 600}, "t"), ({"t_jitter": True}, "t"), ({"x_shape": True}, "x_hat"),
])
def test_window_isolation_refuses_bad_input_by_name(shipped_windows, monkeypatch, change, name):
    from kkl_fdi import hybrid
    hy, t, y, x_hat = shipped_windows
    y, x_hat = y[:2], x_hat[:2]
    monkeypatch.setattr(hybrid, "hybrid_bank", lambda *a, **k: pytest.fail("computed before refusing"))
    kw = {"alarms": [10.05, None], **{k: v for k, v in change.items() if not k.startswith(("t_", "x_"))}}
    if "t_cut" in change:
        t, y, x_hat = t[:change["t_cut"]], y[:, :change["t_cut"]], x_hat[:, :change["t_cut"]]
    if "t_jitter" in change:
        t = t + np.where(np.arange(t.size) % 2, 1e-4, 0.0)
    if "x_shape" in change:
        x_hat = x_hat[:, :, :3]
    with pytest.raises(ValueError, match=f"^{name}:"):
        hybrid.window_isolation(hy, t, y, x_hat, **kw)


def test_window_isolation_without_an_alarm_computes_nothing(shipped_windows, monkeypatch):
    from kkl_fdi import hybrid
    hy, t, y, x_hat = shipped_windows
    monkeypatch.setattr(hybrid, "hybrid_bank", lambda *a, **k: pytest.fail("no alarm, no bank"))
    assert hybrid.window_isolation(hy, t, y, x_hat, [None] * 4) == [None] * 4
