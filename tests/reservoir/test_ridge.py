"""Ridge: sufficient statistics, GCV, files and their errors."""
import numpy as np
import pytest

from reservoir import ReadoutFileError, ReadoutMismatchError, Ridge
from reservoir.predictor import NotFittedError

# fast and extra-free: CI runs these in the board's install too (Python 3.10, core only)
pytestmark = pytest.mark.board


def _data(T=300, n=20, k=None, seed=0):
    rng = np.random.default_rng(seed)
    X = rng.normal(size=(T, n)) + 5.0  # offset: the intercept matters
    w = rng.normal(size=(n,) if k is None else (n, k))
    y = X @ w + 3.0 + 0.05 * rng.normal(size=(T,) if k is None else (T, k))
    return X, y


def test_fit_matches_closed_form():
    X, y = _data()
    r = Ridge(alpha=0.1).fit(X, y)
    Xc, yc = X - X.mean(0), y - y.mean()
    W = np.linalg.solve(Xc.T @ Xc + 0.1 * np.eye(X.shape[1]), Xc.T @ yc)
    np.testing.assert_allclose(r.coef_[:, 0], W, rtol=1e-9, atol=1e-10)
    assert r.intercept_[0] == pytest.approx(y.mean() - X.mean(0) @ W)
    assert r.predict(X).shape == (300,)
    assert isinstance(r.predict(X[0]), float)


@pytest.mark.parametrize("chunk", [1, 7, 64])
def test_partial_fit_then_solve_equals_fit(chunk):
    X, y = _data()
    full = Ridge(alpha=1e-3).fit(X, y)
    r = Ridge(alpha=1e-3)
    for i in range(0, len(X), chunk):
        if chunk == 1:
            r.partial_fit(X[i], y[i])  # one tick: a row and a scalar
        else:
            r.partial_fit(X[i : i + chunk], y[i : i + chunk])
    assert r.coef_ is None  # partial_fit does not solve
    r.solve()
    np.testing.assert_allclose(r.coef_, full.coef_, rtol=1e-8, atol=1e-9)
    np.testing.assert_allclose(r.intercept_, full.intercept_, rtol=1e-8, atol=1e-8)
    assert r.n_seen == len(X)


def test_sliding_window_by_negative_weight():
    X, y = _data(T=400)
    r = Ridge(alpha=1e-2)
    r.partial_fit(X[:300], y[:300])
    r.partial_fit(X[300:], y[300:])
    r.partial_fit(X[:100], y[:100], weight=-1.0)
    r.solve()
    ref = Ridge(alpha=1e-2).fit(X[100:], y[100:])
    np.testing.assert_allclose(r.coef_, ref.coef_, rtol=1e-7, atol=1e-8)


@pytest.mark.parametrize("fit_intercept", [True, False])
def test_merge_joins_statistics_accumulated_apart(fit_intercept):
    # a window accumulated tick by tick (its own shift) joins a decayed
    # history: the same readout as weighting the rows directly
    X, y = _data(T=500, k=2)
    hist = Ridge(alpha=1e-2, fit_intercept=fit_intercept).partial_fit(X[:300], y[:300])
    win = Ridge(alpha=1e-2, fit_intercept=fit_intercept)
    for i in range(300, 500):
        win.partial_fit(X[i] * 1.5 - 2.0, y[i] + 4.0)  # another range: another shift
    hist.decay(0.3).merge(win).solve()
    Xw = np.vstack([X[:300], X[300:] * 1.5 - 2.0])
    yw = np.vstack([y[:300], y[300:] + 4.0])
    sw = np.sqrt(np.r_[np.full(300, 0.3), np.ones(200)])[:, None]
    if fit_intercept:
        mx = (sw**2 * Xw).sum(0) / (sw**2).sum()
        my = (sw**2 * yw).sum(0) / (sw**2).sum()
    else:
        mx, my = 0.0, 0.0
    Xc, yc = sw * (Xw - mx), sw * (yw - my)
    W = np.linalg.solve(Xc.T @ Xc + 1e-2 * np.eye(X.shape[1]), Xc.T @ yc)
    np.testing.assert_allclose(hist.coef_, W, rtol=1e-8, atol=1e-9)
    assert hist.n_seen == pytest.approx(0.3 * 300 + 200)
    empty = Ridge(alpha=1e-2, fit_intercept=fit_intercept).merge(win).solve()
    ref = Ridge(alpha=1e-2, fit_intercept=fit_intercept).fit(X[300:] * 1.5 - 2.0, y[300:] + 4.0)
    np.testing.assert_allclose(empty.coef_, ref.coef_, rtol=1e-8, atol=1e-9)
    with pytest.raises(ValueError, match="cannot merge"):
        Ridge().partial_fit(X[:10, :5], y[:10, 0]).merge(win)


def test_multi_target_and_no_intercept():
    X, y = _data(k=3)
    r = Ridge(alpha=1e-4).fit(X, y)
    assert r.coef_.shape == (20, 3)
    assert r.predict(X).shape == (300, 3)
    n = Ridge(alpha=1e-4, fit_intercept=False).fit(X, y)
    W = np.linalg.solve(X.T @ X + 1e-4 * np.eye(20), X.T @ y)
    np.testing.assert_allclose(n.coef_, W, rtol=1e-7, atol=1e-8)
    np.testing.assert_array_equal(n.intercept_, 0.0)


@pytest.mark.parametrize("fit_intercept", [True, False])
def test_gcv_scores_match_the_eigen_basis_formula(fit_intercept):
    # the tridiagonal GCV must choose what the textbook formula chooses:
    # score(a) = RSS(a) n / (n - dof(a))^2 from the eigendecomposition of C
    X, y = _data(T=120, n=40, seed=3)
    y = y + 2.0 * np.random.default_rng(4).normal(size=len(y))  # noisy: an interior optimum
    r = Ridge(alpha="gcv", fit_intercept=fit_intercept).fit(X, y)
    Xc = X - X.mean(0) if fit_intercept else X
    yc = y - y.mean() if fit_intercept else y
    lam, V = np.linalg.eigh(Xc.T @ Xc)
    z = V.T @ (Xc.T @ yc)
    grid = lam.mean() * np.logspace(-9, 1, 41)
    scores = []
    for a in grid:
        f = lam / (lam + a)
        rss = yc @ yc - np.sum((2 * f - f * f) * z * z / lam)
        dof = f.sum() + fit_intercept
        scores.append(rss * len(y) / (len(y) - dof) ** 2)
    assert r.alpha_ == pytest.approx(grid[int(np.argmin(scores))], rel=1e-12)
    assert r.gcv_score_ == pytest.approx(min(scores), rel=1e-9)
    assert grid[0] < r.alpha_ < grid[-1]
    # the weights it flies come from the same reduction (no second
    # factorisation): the ridge solution at the chosen penalty
    ref = Ridge(alpha=r.alpha_, fit_intercept=fit_intercept).fit(X, y)
    np.testing.assert_allclose(r.coef_, ref.coef_, rtol=1e-9, atol=1e-12 * np.abs(ref.coef_).max())
    np.testing.assert_allclose(r.intercept_, ref.intercept_, rtol=1e-9, atol=1e-12)


def test_gcv_picks_a_sensible_alpha():
    rng = np.random.default_rng(1)
    X = rng.normal(size=(200, 50))
    y = X[:, 0] + 0.5 * rng.normal(size=200)  # mostly noise features: needs shrinkage
    r = Ridge(alpha="gcv").fit(X, y)
    assert r.alpha_ > 1e-3
    Xt = rng.normal(size=(2000, 50))
    yt = Xt[:, 0]
    err_gcv = np.mean((r.predict(Xt) - yt) ** 2)
    err_tiny = np.mean((Ridge(alpha=1e-10).fit(X, y).predict(Xt) - yt) ** 2)
    assert err_gcv < err_tiny
    assert Ridge().select_alpha(X, y) == pytest.approx(r.alpha_)


def test_errors():
    with pytest.raises(ValueError):
        Ridge(alpha=-1)
    with pytest.raises(ValueError):
        Ridge(alpha="loo")
    with pytest.raises(NotFittedError):
        Ridge().predict(np.zeros((2, 3)))
    with pytest.raises(ValueError, match="at least 2"):
        Ridge().solve()
    X, y = _data()
    with pytest.raises(ValueError, match="NaN"):
        Ridge().fit(np.where(X > 6, np.nan, X), y)
    r = Ridge().fit(X, y)
    with pytest.raises(ValueError, match="features"):
        r.predict(np.zeros((2, 5)))
    with pytest.raises(ValueError, match="features"):
        r.partial_fit(np.zeros((2, 5)), np.zeros(2))


def test_save_load_roundtrip(tmp_path):
    X, y = _data()
    r = Ridge(alpha=0.5).fit(X, y)
    r.meta.update({"n_features": 20, "reservoir_hash": "abc", "input_scaling": {"lo": [0.0], "hi": [1.0]}})
    p = r.save(tmp_path / "ro.npz")
    q = Ridge.load(p)
    np.testing.assert_array_equal(q.coef_, r.coef_)
    np.testing.assert_array_equal(q.predict(X), r.predict(X))
    assert q.meta["reservoir_hash"] == "abc"
    assert q.alpha_ == 0.5
    # no pickle: the file loads with allow_pickle=False
    with np.load(p, allow_pickle=False) as z:
        assert set(z.files) == {"header", "coef", "intercept"}
    q.check_compatible(20, "abc", {"lo": [0.0], "hi": [1.0]})
    with pytest.raises(ReadoutMismatchError, match="20 weights"):
        q.check_compatible(200)
    with pytest.raises(ReadoutMismatchError, match="reservoir"):
        q.check_compatible(20, "abd")
    with pytest.raises(ReadoutMismatchError, match="scaling"):
        q.check_compatible(20, "abc", {"lo": [0.0], "hi": [2.0]})


def test_corrupt_files_refused(tmp_path):
    X, y = _data()
    p = Ridge().fit(X, y).save(tmp_path / "ro.npz")
    raw = p.read_bytes()
    (tmp_path / "trunc.npz").write_bytes(raw[: len(raw) // 2])
    (tmp_path / "junk.npz").write_bytes(b"not a zip file at all")
    np.savez(tmp_path / "other.npz", a=np.zeros(3))
    np.savez(tmp_path / "nan.npz", header=np.load(p)["header"], coef=np.full((20, 1), np.nan),
             intercept=np.zeros(1))
    for name, match in [("trunc.npz", "npz|damaged"), ("junk.npz", "npz"), ("other.npz", "not a ridge"),
                        ("nan.npz", "NaN"), ("missing.npz", "no such file")]:
        with pytest.raises(ReadoutFileError, match=match):
            Ridge.load(tmp_path / name)


def test_empty_like_shares_the_shift_so_merge_is_addition():
    X, y = _data(T=400)
    hist = Ridge(alpha=1e-2).partial_fit(X[:300], y[:300])
    win = hist.empty_like()
    assert win._shift is hist._shift and win.n_seen == 0 and win.meta is hist.meta
    for i in range(300, 400):
        win.partial_fit(X[i], y[i])
    hist.merge(win).solve()
    ref = Ridge(alpha=1e-2).fit(X, y)
    np.testing.assert_allclose(hist.coef_, ref.coef_, rtol=1e-8, atol=1e-9)
    assert Ridge(alpha=0.5).empty_like().alpha == 0.5  # no statistics yet: an empty one


def test_solved_toward_keeps_the_prior_where_the_data_say_nothing():
    from reservoir import Ridge

    rng = np.random.default_rng(3)
    X = rng.normal(size=(400, 3))
    X[:, 2] = 0.0  # the third feature never moves: the data say nothing about its weight
    y = X @ np.array([1.0, -2.0, 0.0]) + 0.5 + 0.01 * rng.normal(size=400)
    prior = Ridge(alpha=1e-6).fit(rng.normal(size=(50, 3)), rng.normal(size=50))
    prior._set_weights(np.array([[0.0], [0.0], [7.0]]), np.array([0.0]), 1e-6)
    stats = Ridge(alpha=1e-6)
    stats.partial_fit(X, y)
    near = stats.solved_toward(prior, alpha=1e-3)
    assert np.allclose(near.coef_[:2, 0], [1.0, -2.0], atol=1e-2)  # the data win where they speak
    assert near.coef_[2, 0] == pytest.approx(7.0)  # the prior stays where they do not
    assert near.predict(X[:5]).ravel() == pytest.approx(y[:5], abs=0.05)
    held = stats.solved_toward(prior, alpha=1e9)  # a huge penalty: the prior's weights
    assert np.allclose(held.coef_[:, 0], [0.0, 0.0, 7.0], atol=1e-3)
    with pytest.raises(ValueError):
        stats.solved_toward(prior, alpha=0.0)
