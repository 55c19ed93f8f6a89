import json

import numpy as np
import pytest
import torch

from kkl_fdi import KKLObserver, thresholds
from kkl_fdi.artifacts import MissingArtifactError
from kkl_fdi.book import pipeline
from kkl_fdi.data import Dataset, generate
from kkl_fdi.models import build_maps, fit_stats
from kkl_fdi.training import pde_residual, pde_residual_jacobian, train


def small(system, design, n=2, seed=1, **kw):
    return generate(system, design, n, seed, t_end=3.0, n_samples=401, burn_in=1.0, **kw)


def test_dataset_shapes_and_burn_in(system, design):
    ds = small(system, design, n=3)
    assert ds.x.shape == (3, 401, 10) and ds.y.shape == (3, 401, 5) and ds.z.shape == (3, 401, 105)
    x, z = ds.pairs()
    assert ds.t[ds.mask].min() >= 1.0 - 1e-12 and ds.t[~ds.mask].max() < 1.0
    assert x.shape == (3 * ds.mask.sum(), 10) and z.shape[1] == 105
    # after the burn-in the filter has forgotten its start: a zero start gives the same samples
    z0 = design.filter(ds.y, ds.dt, z0="zero")
    assert np.abs(z0[:, ds.mask] - ds.z[:, ds.mask]).max() < 1e-5
    assert np.abs(z0[:, 0] - ds.z[:, 0]).max() > 1e-2


def test_initial_conditions_in_box_and_seeded(system, design):
    a, b, c = small(system, design, seed=5), small(system, design, seed=5), small(system, design, seed=6)
    assert np.all((a.x0 >= -2) & (a.x0 <= 2))
    np.testing.assert_array_equal(a.x, b.x)
    assert not np.allclose(a.x0, c.x0)


def test_z_shift_identity_on_data(system, design):
    """Shifting all phases by c shifts z by c (−A)^{-1}B 1."""
    ds = small(system, design)
    sh = generate(system, design, 2, 1, t_end=3.0, n_samples=401, x0=ds.x0 + 0.8)
    g = np.linalg.solve(-design.A, design.B @ np.ones(5))
    np.testing.assert_allclose(sh.z - ds.z, np.broadcast_to(0.8 * g, ds.z.shape), atol=1e-9)


def test_noise_is_recorded(system, design):
    ds = small(system, design, sigma_w=0.02, sigma_v=0.02)
    assert 0 < ds.config["v_abs_max"] < 0.2 and 0 < ds.config["w_abs_max"] < 0.2
    assert np.std(ds.y - ds.y_clean) == pytest.approx(0.02, rel=0.1)


@pytest.mark.parametrize("kw,name", [(dict(sigma_v=-0.1), "sigma_v"), (dict(sigma_w=-1), "sigma_w"),
                                     (dict(n_samples=1), "n_samples"), (dict(burn_in=5.0), "burn_in")])
def test_bad_generation_parameters(system, design, kw, name):
    args = dict(t_end=3.0, n_samples=401, burn_in=1.0) | kw
    with pytest.raises(ValueError, match=f"^{name}:"):
        generate(system, design, 2, 0, **args)


def test_dataset_save_load_and_config_check(system, design, tmp_path):
    ds = small(system, design)
    ds.save(tmp_path / "d.npz")
    back = Dataset.load(tmp_path / "d.npz", expect={"seed": 1})
    np.testing.assert_array_equal(back.z, ds.z)
    with pytest.raises(ValueError, match="seed"):
        Dataset.load(tmp_path / "d.npz", expect={"seed": 2})


def test_missing_artifact_names_its_notebook(tmp_path):
    with pytest.raises(MissingArtifactError, match="02_data"):
        Dataset.load(tmp_path / "none.npz")
    with pytest.raises(MissingArtifactError, match="01_model"):
        pipeline.load_setup(tmp_path)
    with pytest.raises(MissingArtifactError, match="03_observer"):
        pipeline.load_observer("paper", tmp_path)


@pytest.mark.parametrize("variant", ["paper", "geometry"])
def test_jvp_pde_residual_equals_jacobian(system, design, variant):
    rng = np.random.default_rng(0)
    x = rng.uniform(-2, 2, (64, 10))
    z = rng.normal(size=(64, 105))
    stats = fit_stats(variant, x, z, design, list(system.measured))
    T, _ = build_maps(variant, 10, 5, 105, list(system.measured), stats, design, hidden=16, layers=2)
    T = T.double()
    A = torch.as_tensor(design.eig_diag)
    Bm = torch.as_tensor(design.B.T)
    Bh = lambda s: s[..., :5] @ Bm  # noqa: E731
    X = torch.as_tensor(x[:8])
    r1 = pde_residual(T, system.f_torch, A, Bh)(X)
    r2 = pde_residual_jacobian(T, system.f_torch, A, Bh, X)
    torch.testing.assert_close(r1, r2, rtol=1e-10, atol=1e-10)
    # the map's own tangent pass is torch.func.jvp, value and tangent, and so are their gradients
    from torch.func import jvp
    V = system.f_torch(X)
    a, da = T.value_and_tangent(X, V)
    b, db = jvp(T, (X,), (V,))
    torch.testing.assert_close(a, b, rtol=1e-12, atol=1e-12)
    torch.testing.assert_close(da, db, rtol=1e-12, atol=1e-12)
    g1 = torch.autograd.grad((da ** 2).sum(), list(T.net.parameters()))
    g2 = torch.autograd.grad((jvp(T, (X,), (V,))[1] ** 2).sum(), list(T.net.parameters()))
    for u, w in zip(g1, g2):
        torch.testing.assert_close(u, w, rtol=1e-10, atol=1e-12)
    # and the gradient flows through the JVP into the parameters
    r1.pow(2).mean().backward()
    assert all(p.grad is not None and p.grad.abs().sum() > 0 for p in T.net.parameters())


def _tiny_train(system, design, ds, variant, seed=0):
    return train(system, design, ds, variant, epochs=2, batch_size=256, hidden=16, layers=2, pde_batch=32,
                 seed=seed, progress=False, noise_v=0.02 if variant == "geometry" else 0.0)


@pytest.mark.parametrize("variant", ["paper", "geometry"])
def test_training_is_deterministic(system, design, variant):
    ds = small(system, design)
    a = _tiny_train(system, design, ds, variant)
    b = _tiny_train(system, design, ds, variant)
    for pa, pb in zip(a[1].state_dict().values(), b[1].state_dict().values()):
        torch.testing.assert_close(pa, pb, rtol=0, atol=0)
    c = _tiny_train(system, design, ds, variant, seed=1)
    assert not torch.equal(a[1].net[0].weight, c[1].net[0].weight)


def test_bad_training_parameters(system, design):
    ds = small(system, design)
    with pytest.raises(ValueError, match="^variant:"):
        train(system, design, ds, "lstm", epochs=1, progress=False)
    with pytest.raises(ValueError, match="^epochs:"):
        train(system, design, ds, "paper", epochs=0, progress=False)
    with pytest.raises(ValueError, match="^lambda_pde:"):
        train(system, design, ds, "paper", epochs=1, lambda_pde=-1, progress=False)


@pytest.mark.parametrize("variant", ["paper", "geometry"])
def test_observer_save_load_online(system, design, variant, tmp_path):
    ds = small(system, design)
    T, Ts, hist, info = _tiny_train(system, design, ds, variant)
    obs = KKLObserver(system, design, variant, T, Ts, {"dt": ds.dt})
    obs.save(tmp_path / "obs")
    back = KKLObserver.load(tmp_path / "obs", expect={"variant": variant})
    e1, e2 = obs.estimate(ds.t, ds.y[0]), back.estimate(ds.t, ds.y[0])
    np.testing.assert_array_equal(e1.x_hat, e2.x_hat)
    # online == whole record
    on = back.online(ds.dt)
    xs = np.stack([on.step(ds.y[0, k])[0] for k in range(len(ds.t))])
    np.testing.assert_allclose(xs, e2.x_hat, atol=1e-4)
    # a NaN sample never poisons the state
    on2 = back.online(ds.dt)
    for k in range(20):
        yk = ds.y[0, k].copy()
        if k == 10:
            yk[2] = np.nan
        xh, yh = on2.step(yk)
    assert np.all(np.isfinite(on2.z)) and np.all(np.isfinite(xh))
    other = "geometry" if variant == "paper" else "paper"
    with pytest.raises(ValueError, match="variant"):
        KKLObserver.load(tmp_path / "obs", expect={"variant": other})
    with pytest.raises(ValueError, match="lambda_range"):
        KKLObserver.load(tmp_path / "obs", expect={"design": dict(design.config(), lambda_range=[-15, -20])})
    cfg = json.loads((tmp_path / "obs" / "config.json").read_text())
    assert cfg["variant"] == variant and "hash" in cfg


def test_observer_rejects_bad_records(system, design):
    ds = small(system, design)
    T, Ts, *_ = _tiny_train(system, design, ds, "paper")
    obs = KKLObserver(system, design, "paper", T, Ts)
    with pytest.raises(ValueError, match=r"^t:"):
        obs.estimate(ds.t[::-1], ds.y[0])
    with pytest.raises(ValueError, match=r"^y:"):
        obs.estimate(ds.t, ds.y[0, :, :4])
    with pytest.raises(ValueError, match="^variant:"):
        KKLObserver(system, design, "lstm", T, Ts)


def test_obtain_observer_loads_only_what_matches_and_never_trains_in_the_build(system, design, tmp_path,
                                                                              monkeypatch):
    root = tmp_path / "art"
    pipeline.save_setup(system, design, root)
    for name, seed in (("train", 1), ("val", 3)):
        small(system, design, seed=seed).save(pipeline.dataset_path(name, root))
    kw = dict(epochs=1, batch_size=256, lr=1e-3, lambda_pde=0.1, pde_batch=16, noise_v=0.0, hidden=8, layers=1,
              seed=0, precision="fp32")
    obs, how = pipeline.obtain_observer("paper", root, **kw)
    assert how == "trained" and obs.meta["training"]["epochs"] == 1
    assert pipeline.obtain_observer("paper", root, **kw)[1] == "loaded"
    folder, s2, d2, setup, obs2 = pipeline.open_chain(root, "t", ["paper"])      # what a page opens first
    assert folder == root and list(obs2) == ["paper"] and s2.n_x == system.n_x and d2.n_z == design.n_z
    assert obs2["paper"].meta["training"] == obs.meta["training"]
    assert "paper" in pipeline.open_chain(root, "t")[4]             # None: every trained variant
    monkeypatch.setenv("KKL_FDI_BUILD", "1")
    with pytest.raises(MissingArtifactError, match=r"^observer 'paper' under .*: made with other settings: epochs "
                       r"\(expected 2, found 1\); in the book's workflow the training job makes it"):
        pipeline.obtain_observer("paper", root, **{**kw, "epochs": 2})
    monkeypatch.delenv("KKL_FDI_BUILD")
    assert pipeline.obtain_observer("paper", root, **{**kw, "epochs": 2})[1] == "trained"
    # thresholds name the weights they were computed for; new weights make them stale
    d = pipeline.observer_dir("paper", root)
    thresholds.save_thresholds(d, "detection", {"tau": [1.0]}, {"observer": KKLObserver.load(d).config()})
    assert thresholds.load_thresholds(d, "detection") == {"tau": [1.0]}
    pipeline.obtain_observer("paper", root, **{**kw, "epochs": 3})
    with pytest.raises(ValueError, match="other weights"):
        thresholds.load_thresholds(d, "detection")
    # weights replaced behind the configuration's back are refused
    (d / "weights.pt").write_bytes((d / "weights.pt").read_bytes() + b"\0")
    with pytest.raises(ValueError, match="weights.pt is not the file"):
        KKLObserver.load(d)
    with pytest.raises(ValueError, match="^settings:"):
        pipeline.obtain_observer("paper", root, epochs=1)


def test_saved_files_get_the_usual_permissions(tmp_path):
    import os

    from kkl_fdi.artifacts import atomic_write_json
    atomic_write_json(tmp_path / "x.json", {"a": 1})
    umask = os.umask(0)
    os.umask(umask)
    assert (tmp_path / "x.json").stat().st_mode & 0o777 == 0o666 & ~umask


def test_hand_runs_never_write_the_books_artefacts(tmp_path, monkeypatch):
    """Outside the build, a write into the book's folder is refused, and a run gets a folder of its own
    that reads the book's files through links (a write there replaces the link, not the book's file)."""
    import os

    from kkl_fdi import artifacts
    from kkl_fdi.artifacts import BookArtifactError, atomic_write_json
    book = tmp_path / "repo" / "_build" / "artifacts"
    (book / "observers").mkdir(parents=True)
    (book / "observers" / "default.json").write_text('{"variant": "geometry"}')
    monkeypatch.setattr(artifacts, "book_dir", lambda: book)
    monkeypatch.delenv("KKL_FDI_ARTIFACTS")
    with pytest.raises(BookArtifactError, match="belong to its build"):
        atomic_write_json(book / "observers" / "default.json", {"variant": "paper"})
    with pytest.raises(BookArtifactError, match="^artifacts:"):
        pipeline.workspace(book, "x")
    ws = pipeline.workspace(None, "06_fault_case", quiet=True)
    assert ws.parent == book.parent / "runs" and ws.name.startswith("06_fault_case-")
    assert pipeline.default_variant(ws) == "geometry"                     # reads the book's file
    assert os.path.samefile(ws / "observers" / "default.json", book / "observers" / "default.json")
    atomic_write_json(ws / "observers" / "default.json", {"variant": "paper"})
    assert pipeline.default_variant(ws) == "paper"
    assert json.loads((book / "observers" / "default.json").read_text()) == {"variant": "geometry"}
    mine = pipeline.workspace(tmp_path / "mine", "03", quiet=True)       # a named folder, filled the same way
    assert (mine / "observers" / "default.json").exists()
    monkeypatch.setenv("KKL_FDI_BUILD", "1")                             # the build writes its own folder
    atomic_write_json(book / "observers" / "default.json", {"variant": "paper"})


def test_auto_precision_takes_bfloat16_only_where_it_is_native():
    """``precision="auto"`` is bfloat16 exactly where the device multiplies it natively (emulated, it was
    9 × slower than float32 on an AVX2-only CPU), and a named precision is kept."""
    from kkl_fdi.training import native_bf16, resolve_precision
    want = "bf16" if native_bf16("cpu") else "fp32"
    assert resolve_precision("auto", "cpu") == want
    assert resolve_precision("fp32", "cpu") == "fp32" and resolve_precision("bf16", "cpu") == "bf16"
    with pytest.raises(ValueError, match="^precision:"):
        resolve_precision("fp16", "cpu")


def test_a_dataset_refiltered_through_a_slower_filter_is_the_one_generated_with_it():
    """refiltered keeps the trajectories and gives the z that generate gives with the other design, and a
    slower filter gets a longer burn-in (it forgets its start more slowly)."""
    from kkl_fdi.data import generate, refiltered
    from kkl_fdi.design import ObserverDesign
    from kkl_fdi.systems import kuramoto
    s = kuramoto("random", n=4, measured=[1, 2], seed=3)
    fast, slow = ObserverDesign(4, 2), ObserverDesign(4, 2, lambda_range=(-2.0, -3.0))
    ds = generate(s, fast, 2, seed=1, t_end=8.0, n_samples=600)
    want = generate(s, slow, 2, seed=1, t_end=8.0, n_samples=600)
    got = refiltered(ds, slow)
    np.testing.assert_array_equal(got.x, ds.x)
    np.testing.assert_array_equal(got.z, want.z)
    assert got.config["design"] == slow.config() and got.config["burn_in"] == pytest.approx(slow.burn_in_time(1e-3))
    assert got.config["burn_in"] > ds.config["burn_in"] and got.pairs()[1].shape[-1] == slow.n_z
    with pytest.raises(ValueError, match="^design:"):
        refiltered(ds, ObserverDesign(3, 2))
