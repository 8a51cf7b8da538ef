"""LAPACK called from compiled code that releases the interpreter lock.

The readout's solves (:mod:`reservoir.ridge`) run in the refit thread beside
the companion's 100 Hz loop. Through ``scipy.linalg.lapack`` (f2py) a LAPACK
call keeps the interpreter lock for its whole length: ``dsytrd`` on a
200 x 200 Gram matrix holds it about 1.3 ms, and the control tick that needs
the lock meanwhile waits. Here the same routines, of the same library (the
function pointers ``scipy.linalg.cython_lapack`` exports, which numba's own
``np.linalg`` calls too), are called from numba kernels compiled with
``nogil=True``, with the arguments f2py would pass, so the results are the
same to the bit (``tests/reservoir/test_lapack_nogil.py``; ``dsytrd`` with
the workspace LAPACK asks for, or f2py's default).

Each kernel works in place on Fortran-ordered arrays; a symmetric matrix in
C order is its own Fortran-ordered transpose, so ``A.T`` of a C-contiguous
symmetric ``A`` is passed as it is.
"""
from __future__ import annotations

import llvmlite.binding as llvm
import numba as nb
import numpy as np
from numba import types
from numba.extending import get_cython_function_address


def _external(name: str, n_args: int):
    """``name`` from scipy's ``cython_lapack``, as an external symbol numba
    links by name in each process (so the kernels can be cached on disk,
    which a ctypes function pointer would not allow)."""
    symbol = f"prc_companion_{name}"
    llvm.add_symbol(symbol, get_cython_function_address("scipy.linalg.cython_lapack", name))
    return types.ExternalFunction(symbol, types.void(*([types.voidptr] * n_args)))


# void dsytrd(char *uplo, int *n, d *a, int *lda, d *d, d *e, d *tau, d *work, int *lwork, int *info)
_dsytrd = _external("dsytrd", 10)
# void dposv(char *uplo, int *n, int *nrhs, d *a, int *lda, d *b, int *ldb, int *info)
_dposv = _external("dposv", 8)
# void dpotrf(char *uplo, int *n, d *a, int *lda, int *info)
_dpotrf = _external("dpotrf", 5)
# void dpotrs(char *uplo, int *n, int *nrhs, d *a, int *lda, d *b, int *ldb, int *info)
_dpotrs = _external("dpotrs", 8)

_LOWER = ord("L")
_UPPER = ord("U")


@nb.njit(cache=True, nogil=True)
def dsytrd_lower(a_f, d, e, tau, blocked=True) -> int:
    """``scipy.linalg.lapack.dsytrd(a, lower=1, lwork=...)`` in place: ``a_f``
    (n, n), Fortran-ordered, becomes the reduction's ``c``; ``d`` (n), ``e``
    and ``tau`` (n - 1) are written. ``blocked``: with the workspace LAPACK
    asks for (its blocked algorithm, on BLAS-3: 5x faster at n = 200 here),
    else with f2py's default ``lwork = max(n, 1)`` (unblocked). Returns
    LAPACK's ``info``."""
    n = a_f.shape[0]
    uplo = np.array([_LOWER], dtype=np.uint8)
    ints = np.array([n, max(n, 1), -1, 0], dtype=np.int32)  # n, lda, lwork, info
    query = np.empty(1)
    lwork = max(n, 1)
    if blocked:  # workspace query (lwork = -1)
        _dsytrd(uplo.ctypes, ints[0:1].ctypes, a_f.ctypes, ints[1:2].ctypes, d.ctypes, e.ctypes, tau.ctypes,
                query.ctypes, ints[2:3].ctypes, ints[3:4].ctypes)
        if ints[3] != 0:
            return ints[3]
        lwork = max(int(query[0]), lwork)
    ints[2] = lwork
    work = np.empty(lwork)
    _dsytrd(uplo.ctypes, ints[0:1].ctypes, a_f.ctypes, ints[1:2].ctypes, d.ctypes, e.ctypes, tau.ctypes,
            work.ctypes, ints[2:3].ctypes, ints[3:4].ctypes)
    return ints[3]


@nb.njit(cache=True, nogil=True)
def dposv_lower(a_f, b_f) -> int:
    """``scipy.linalg.lapack.dposv(a, b, lower=1)`` in place: the lower
    triangle of ``a_f`` (n, n, Fortran-ordered) becomes its Cholesky factor
    and ``b_f`` (n, k, Fortran-ordered) the solution. Returns ``info``."""
    n = a_f.shape[0]
    ints = np.array([n, b_f.shape[1], max(n, 1), max(n, 1), 0], dtype=np.int32)  # n, nrhs, lda, ldb, info
    uplo = np.array([_LOWER], dtype=np.uint8)
    _dposv(uplo.ctypes, ints[0:1].ctypes, ints[1:2].ctypes, a_f.ctypes, ints[2:3].ctypes, b_f.ctypes,
           ints[3:4].ctypes, ints[4:5].ctypes)
    return ints[4]


@nb.njit(cache=True, nogil=True)
def cho_solve_upper(a_f, b_f) -> int:
    """``cho_solve(cho_factor(a, lower=False), b)`` in place (LAPACK
    ``dpotrf`` then ``dpotrs`` on the upper triangle): ``a_f`` (n, n) and
    ``b_f`` (n, k), Fortran-ordered. Returns ``dpotrf``'s ``info`` (> 0:
    not positive definite, ``b_f`` left as it was), else ``dpotrs``'s."""
    n = a_f.shape[0]
    ints = np.array([n, b_f.shape[1], max(n, 1), max(n, 1), 0], dtype=np.int32)  # n, nrhs, lda, ldb, info
    uplo = np.array([_UPPER], dtype=np.uint8)
    _dpotrf(uplo.ctypes, ints[0:1].ctypes, a_f.ctypes, ints[2:3].ctypes, ints[4:5].ctypes)
    if ints[4] != 0:
        return ints[4]
    _dpotrs(uplo.ctypes, ints[0:1].ctypes, ints[1:2].ctypes, a_f.ctypes, ints[2:3].ctypes, b_f.ctypes,
            ints[3:4].ctypes, ints[4:5].ctypes)
    return ints[4]
