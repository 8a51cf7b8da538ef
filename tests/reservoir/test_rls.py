"""The per-tick readout: recursive least squares with forgetting and a
windup bound, started from a ridge readout and its statistics."""
from __future__ import annotations

import numpy as np
import pytest

from reservoir import Ridge
from reservoir.rls import RecursiveReadout


def _data(T, n, seed=0):
    rng = np.random.default_rng(seed)
    X = rng.normal(1.0, 0.5, size=(T, n))  # an offset, as intensities have: the intercept matters
    w = rng.normal(size=n)
    return X, w, rng


def test_moments_are_the_rows_uncentred_moments_with_the_intercept_column():
    X, w, rng = _data(300, 6)
    r = Ridge(alpha=1e-6)
    for k in range(len(X)):  # row by row: the shifted, batched accumulation
        r.partial_fit(X[k], float(X[k] @ w))
    G, n = r.moments()
    Xa = np.column_stack([X, np.ones(len(X))])
    assert n == len(X)
    np.testing.assert_allclose(G, Xa.T @ Xa, rtol=1e-12, atol=1e-9)


def test_it_equals_the_exponentially_weighted_least_squares_it_stands_for():
    # started from a ridge fit, then fed rows of another law: its weights are
    # at every step those of the batch problem (the start's moments scaled to
    # the memory, plus the prior, all discounted, plus the new rows discounted)
    n, T0, T = 8, 400, 600
    X, w, rng = _data(T0 + T, n)
    y0 = X[:T0] @ w + 0.3
    w2 = w + rng.normal(0, 0.5, n)
    y1 = X[T0:] @ w2 - 0.2 + 0.01 * rng.normal(size=T)
    r = Ridge(alpha=1e-6).fit(X[:T0], y0)
    G, n_seen = r.moments()
    memory = 150.0
    tr = RecursiveReadout(n, memory, trace_max=0).start(r.coef_[:, 0], r.intercept_[0], G, n_seen)
    for k in range(T):
        assert tr.update(X[T0 + k], y1[k])
    lam = tr.lam
    A0 = G * (memory / n_seen) + 1e-6 * np.eye(n + 1)
    Xb = np.column_stack([X[T0:], np.ones(T)])
    wts = lam ** np.arange(T - 1, -1, -1)
    A = A0 * lam**T + (Xb * wts[:, None]).T @ Xb
    b = A0 @ np.append(r.coef_[:, 0], r.intercept_[0]) * lam**T + (Xb * wts[:, None]).T @ y1
    want = np.linalg.solve(A, b)
    np.testing.assert_allclose(np.append(tr.coef_, tr.intercept_), want, rtol=1e-8, atol=1e-8)
    # and it has learnt the new law (a memory of 150 rows: the old one is forgotten)
    assert np.abs(tr.coef_ - w2).max() < 0.05 and abs(tr.intercept_ + 0.2) < 0.05
    assert tr.predict(X[-1]) == pytest.approx(float(X[-1] @ tr.coef_ + tr.intercept_))


def test_a_hover_does_not_wind_its_inverse_up_past_the_bound():
    # inputs that stop moving excite one direction: with forgetting alone the
    # other directions' entries of P grow as lam^-k; the bound stops that
    n = 10
    X, w, rng = _data(500, n)
    r = Ridge(alpha=1e-6).fit(X, X @ w)
    G, n_seen = r.moments()
    hover = X[0]
    bounded = RecursiveReadout(n, 100.0, trace_max=10.0).start(r.coef_[:, 0], r.intercept_[0], G, n_seen)
    free = RecursiveReadout(n, 100.0, trace_max=0).start(r.coef_[:, 0], r.intercept_[0], G, n_seen)
    t0 = bounded.trace
    for _ in range(3000):  # 30 s at 100 Hz
        bounded.update(hover, float(hover @ w))
        free.update(hover, float(hover @ w))
    assert bounded.trace <= 10.0 * t0 * (1 + 1e-9)
    assert free.trace > 1e6 * t0  # what the bound prevents
    # still a readout that fits the data it saw, and symmetric
    assert abs(bounded.predict(hover) - hover @ w) < 1e-6
    P = bounded._P
    assert np.array_equal(P, P.T) or np.abs(P - P.T).max() <= 1e-12 * np.abs(P).max()


def test_a_non_finite_pair_stops_it_untouched_and_a_bad_start_is_refused():
    n = 5
    X, w, _ = _data(100, n)
    r = Ridge(alpha=1e-6).fit(X, X @ w)
    G, n_seen = r.moments()
    tr = RecursiveReadout(n, 50.0).start(r.coef_[:, 0], r.intercept_[0], G, n_seen)
    before = (tr.coef_, tr.intercept_)
    assert not tr.update(X[0], float("nan"))
    assert not tr.active and not tr.update(X[1], 1.0)
    np.testing.assert_array_equal(tr.coef_, before[0])
    with pytest.raises(ValueError, match="positive definite"):
        RecursiveReadout(n, 50.0).start(np.zeros(n), 0.0, -np.eye(n + 1), 10.0)
    with pytest.raises(ValueError, match="weights"):
        RecursiveReadout(n, 50.0).start(np.zeros(n + 1), 0.0, G, n_seen)
    with pytest.raises(ValueError, match="memory_samples"):
        RecursiveReadout(n, 1.0)
    with pytest.raises(ValueError, match="trace_max"):
        RecursiveReadout(n, 50.0, trace_max=0.5)
