"""The readout's LAPACK calls without the interpreter lock give scipy's results, bit for bit, and let other threads run."""
from __future__ import annotations

import threading
import time

import numpy as np
import pytest
from scipy.linalg import cho_factor, cho_solve, lapack

from reservoir import _lapack as LA

pytestmark = pytest.mark.board


def _gram(n, seed):
    rng = np.random.default_rng(seed)
    X = rng.normal(size=(3 * n + 5, n))
    C = X.T @ X
    return (C + C.T) / 2, rng.normal(size=(n, 2))


@pytest.mark.parametrize("n", [1, 2, 7, 64, 200])
def test_each_kernel_is_scipys_routine_to_the_bit(n):
    C, B = _gram(n, n)
    lwork, info = lapack.dsytrd_lwork(n, lower=1)  # the workspace LAPACK asks for: its blocked algorithm
    assert info == 0
    for blocked, kw in ((True, {"lwork": max(int(lwork), n)}), (False, {})):  # (f2py's default: unblocked)
        a, d, e, tau, info = lapack.dsytrd(C, lower=1, **kw)
        mine = C.copy().T
        d2, e2, t2 = np.empty(n), np.empty(max(n - 1, 0)), np.empty(max(n - 1, 0))
        assert LA.dsytrd_lower(mine, d2, e2, t2, blocked) == info == 0
        for want, got in ((a, mine), (d, d2), (e, e2), (tau, t2)):
            np.testing.assert_array_equal(got, want)

    M = C + 0.1 * np.eye(n)
    _, W, info = lapack.dposv(M.copy().T, B, lower=1, overwrite_a=1, overwrite_b=0)
    W2 = np.asfortranarray(B.copy())
    assert LA.dposv_lower(M.copy().T, W2) == info == 0
    np.testing.assert_array_equal(W2, W)

    W3 = np.asfortranarray(B.copy())
    assert LA.cho_solve_upper(M.copy().T, W3) == 0
    np.testing.assert_array_equal(W3, cho_solve(cho_factor(M, lower=False, check_finite=False), B, check_finite=False))


def test_a_matrix_that_is_not_positive_definite_is_reported():
    C = -np.eye(4)
    W = np.asfortranarray(np.ones((4, 1)))
    assert LA.dposv_lower(C.copy().T, W) > 0
    assert LA.cho_solve_upper(C.copy().T, np.asfortranarray(np.ones((4, 1)))) > 0


def test_another_thread_runs_while_a_reduction_runs():
    # dsytrd of a 600 x 600 matrix takes tens of milliseconds; through f2py
    # the calling thread keeps the interpreter lock all that time and this
    # loop would not advance while it runs
    C, _ = _gram(600, 1)
    d, e, tau = np.empty(600), np.empty(599), np.empty(599)
    a = C.copy().T
    LA.dsytrd_lower(a, d, e, tau)  # compiled before the measurement
    state = {"in_call": False, "done": False}

    def work():
        a = C.copy().T
        state["in_call"] = True
        LA.dsytrd_lower(a, d, e, tau)
        state["done"] = True

    th = threading.Thread(target=work)
    th.start()
    spins = 0
    while not state["done"]:
        if state["in_call"]:
            spins += 1
        time.sleep(0)
    th.join()
    assert spins > 100, f"the main thread ran {spins} times while the reduction ran"
