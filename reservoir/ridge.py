"""Ridge-regression readout with sufficient statistics, for in-flight refits.

``partial_fit`` accumulates XᵀX, Xᵀy, the sums and the count (shifted by the
first batch's mean, for conditioning) without solving; ``solve`` turns them
into weights with one Cholesky solve of the (n_features x n_features)
centred system, the intercept recovered from the means (it is not
penalised). That is what the companion's 10 s refit calls. ``alpha="gcv"``
chooses the penalty by generalised cross-validation from the same
statistics and solves there (one tridiagonal reduction, no eigenvectors
and no second factorisation).

Files are ``.npz`` written with ``allow_pickle=False``; they carry the
metadata (feature count, reservoir configuration and its hash, input
scaling) that lets a predictor refuse a readout fitted on another reservoir.
"""
from __future__ import annotations

import json
import math
import os
import zipfile
from pathlib import Path

import numpy as np

from . import _kernels as K
from . import _lapack as LA

__all__ = ["Ridge", "ReadoutMismatchError", "ReadoutFileError", "fit_after_washout"]

FORMAT = "prc-companion/ridge"
FORMAT_VERSION = 1


class ReadoutMismatchError(ValueError):
    """A readout does not match the reservoir it is given to."""


class ReadoutFileError(ValueError):
    """A readout or predictor file is missing, corrupt or of another format."""


def _gcv_grid(scale: float) -> np.ndarray:
    return scale * np.logspace(-9, 1, 41)


class Ridge:
    """Linear readout ``y = X @ coef + intercept`` fitted by ridge regression.

    Parameters
    ----------
    alpha:
        Penalty on the weights (not the intercept), a float >= 0, or
        ``"gcv"`` to choose it by generalised cross-validation at each solve
        from ``alphas`` (default: a log grid relative to the mean feature
        variance).
    fit_intercept:
        Centre the features and targets (default True).
    alphas:
        Candidate penalties for ``"gcv"``.

    Attributes after a solve: ``coef_`` (n_features, n_targets),
    ``intercept_`` (n_targets,), ``alpha_`` (the penalty used),
    ``n_features``; ``meta`` is a dict saved with the readout (the
    predictor that owns it fills in the reservoir's identity).
    """

    def __init__(self, alpha: float | str = 1e-6, fit_intercept: bool = True, alphas=None) -> None:
        if isinstance(alpha, str):
            if alpha != "gcv":
                raise ValueError(f"alpha must be a number >= 0 or 'gcv', got {alpha!r}")
        elif not (np.isfinite(alpha) and alpha >= 0):
            raise ValueError(f"alpha must be a number >= 0 or 'gcv', got {alpha!r}")
        self.alpha = alpha
        self.fit_intercept = bool(fit_intercept)
        self.alphas = None if alphas is None else np.asarray(alphas, dtype=np.float64)
        self.meta: dict = {}
        self.coef_: np.ndarray | None = None
        self.intercept_: np.ndarray | None = None
        self._wb = None
        self.alpha_: float | None = None
        self.n_features: int | None = None
        self._y1d = False
        self.reset_stats()

    # ------------------------------------------------------------ statistics
    def reset_stats(self) -> None:
        """Forget the accumulated statistics (the solved weights stay)."""
        self._sxx = None  # (n, n) upper triangle of sum (x - shift)(x - shift)^T
        self._sx = None  # (n,)
        self._sxy = None  # (n, k)
        self._sy = None  # (k,)
        self._syy = None  # (k,) sum of (y - yshift)^2
        self._shift = None
        self._yshift = None
        self._pend_x = None  # rows waiting to be added in one batch (see partial_fit)
        self._pend_y = None
        self._n_pend = 0
        self.n_seen = 0.0

    def _prep(self, X, y):
        X = np.asarray(X, dtype=np.float64)
        y = np.asarray(y, dtype=np.float64)
        if X.ndim == 1:
            X = X[None, :]
            y = y.reshape(1, -1)
        if X.ndim != 2:
            raise ValueError(f"X must have shape (T, n_features) or (n_features,), got {X.shape}")
        y1d = y.ndim == 1
        if y1d:
            y = y[:, None]
        if y.ndim != 2 or y.shape[0] != X.shape[0]:
            raise ValueError(f"y must have shape (T,) or (T, k) with T = {X.shape[0]}, got {y.shape}")
        if self.n_features is not None and self._sxx is not None and X.shape[1] != self.n_features:
            raise ValueError(f"X has {X.shape[1]} features, the statistics {self.n_features}")
        # one sum is cheaper than isfinite over every element; it is inf/NaN
        # when any value is (or on overflow, which is no usable feature either)
        if not math.isfinite(float(X.sum()) + float(y.sum())):
            raise ValueError("X or y contains NaN or inf (or values too large to accumulate)")
        return np.ascontiguousarray(X), np.ascontiguousarray(y), y1d

    def partial_fit(self, X, y, weight: float = 1.0) -> "Ridge":
        """Add samples (X (T, n) or one row (n,), y (T,), (T, k) or a scalar).

        Accumulates only; call :meth:`solve` for weights. ``weight=-1``
        removes samples added before (a sliding window).
        """
        X, y, y1d = self._prep(X, y)
        T, n = X.shape
        k = y.shape[1]
        if self._sxx is None:
            self.n_features = n
            self._y1d = y1d
            self._sx = np.zeros(n)
            self._sxy = np.zeros((n, k))
            self._sy = np.zeros(k)
            self._syy = np.zeros(k)
            self._shift = X.mean(axis=0) if T else np.zeros(n)
            self._yshift = y.mean(axis=0) if T else np.zeros(k)
            self._sxx = np.zeros((n, n))  # last (see merge)
        elif k != self._sxy.shape[1]:
            raise ValueError(f"y has {k} targets, the statistics {self._sxy.shape[1]}")
        if T == 0:
            return self
        w = float(weight)
        if w == 1.0 and T < self.BATCH:
            # one tick: buffer the row, add BATCH rows at once (one pass over
            # the n x n statistics instead of one per tick: that pass is
            # memory-bound, ~30 µs for 200 features)
            if self._pend_x is None:
                self._pend_x = np.empty((self.BATCH, n))
                self._pend_y = np.empty((self.BATCH, k))
            for t in range(T):
                self._pend_x[self._n_pend] = X[t]
                self._pend_y[self._n_pend] = y[t]
                self._n_pend += 1
                if self._n_pend == self.BATCH:
                    self._flush()
        else:
            self._flush()
            self._add(X, y, w)
        self.n_seen += w * T
        return self

    BATCH = 32

    def decay(self, factor: float) -> "Ridge":
        """Exponential forgetting: scale every accumulated sample's weight by
        ``factor`` (0 < factor <= 1), so that older samples count less in the
        next :meth:`solve` (a refit that adapts but keeps what it learnt)."""
        if not 0.0 < factor <= 1.0:
            raise ValueError(f"decay factor must be in (0, 1], got {factor}")
        self._flush()
        if self._sxx is not None:
            for a in (self._sxx, self._sx, self._sxy, self._sy, self._syy):
                a *= factor
            self.n_seen *= factor
        return self

    def merge(self, other: "Ridge", weight: float = 1.0) -> "Ridge":
        """Add ``weight`` times another readout's accumulated statistics.

        The two may have been shifted differently (each takes its shift from
        its first batch); the other's sums are re-expressed about this one's
        shift, O(n²) and exact. What a refit uses to join a window that was
        accumulated tick by tick to the history, without touching the rows
        again.
        """
        other._flush()
        if other._sxx is None or other.n_seen == 0:
            return self
        self._flush()
        w = float(weight)
        if self._sxx is None:
            self.n_features = other.n_features
            self._y1d = other._y1d
            self._shift = other._shift.copy()
            self._yshift = other._yshift.copy()
            self._sx = w * other._sx
            self._sxy = w * other._sxy
            self._sy = w * other._sy
            self._syy = w * other._syy
            self.n_seen = w * other.n_seen
            self._sxx = w * other._sxx  # last: another thread takes a set _sxx for complete statistics
            return self
        if other._sxx.shape != self._sxx.shape or other._sxy.shape != self._sxy.shape:
            raise ValueError(f"cannot merge statistics of {other._sxy.shape} into {self._sxy.shape} "
                             "(features, targets)")
        n = other.n_seen
        d = other._shift - self._shift  # x - s = (x - s') + d
        dy = other._yshift - self._yshift
        if w == 1.0:
            self._sxx += other._sxx  # upper triangles (the only part read)
        else:
            self._sxx += w * other._sxx
        self._sxy += w * other._sxy
        self._syy += w * other._syy
        if d.any():
            self._sxx += w * (np.outer(d, other._sx) + np.outer(other._sx, d) + n * np.outer(d, d))
            self._sxy += w * np.outer(d, other._sy + n * dy)
        if dy.any():
            self._sxy += w * np.outer(other._sx, dy)
            self._syy += w * (2.0 * dy * other._sy + n * dy * dy)
        self._sx += w * (other._sx + n * d)
        self._sy += w * (other._sy + n * dy)
        self.n_seen += w * n
        return self

    def solved_at(self, alpha: float) -> "Ridge":
        """A weights-only readout solved from these statistics at another
        penalty; this one (its weights, its statistics) is left as it is.
        What the guard readout of an in-flight refit is made of."""
        if not (np.isfinite(alpha) and alpha >= 0):
            raise ValueError(f"alpha must be a number >= 0, got {alpha!r}")
        self._flush()
        r = Ridge(alpha=float(alpha), fit_intercept=self.fit_intercept)
        r.meta = self.meta
        r.n_features, r._y1d = self.n_features, self._y1d
        r._sxx, r._sx, r._sxy, r._sy, r._syy = self._sxx, self._sx, self._sxy, self._sy, self._syy
        r._shift, r._yshift, r.n_seen = self._shift, self._yshift, self.n_seen
        r.solve()  # reads the shared statistics, writes only r's own buffers
        return r.frozen()

    def solved_toward(self, prior: "Ridge", alpha: float) -> "Ridge":
        """A weights-only readout that fits these statistics while staying
        near ``prior``'s weights: it minimises the squared error plus
        ``alpha ||W - W_prior||²`` (the intercept free), so that
        directions the data do not excite keep the prior's weights instead
        of falling to zero. What an in-flight refit on recent data alone
        uses to adapt without forgetting what the flying readout knew."""
        if not (np.isfinite(alpha) and alpha > 0):
            raise ValueError(f"alpha must be a number > 0, got {alpha!r}")
        if prior.coef_ is None or prior.coef_.shape[0] != self.n_features:
            raise ValueError("the prior readout must be fitted, with as many features as these statistics")
        C, cxy, _, mx, my = self._centred()
        C.flat[:: C.shape[0] + 1] += alpha
        # scipy's cho_solve(cho_factor(C, lower=False), ...), without the interpreter lock
        W = np.asfortranarray(cxy + alpha * prior.coef_)
        info = LA.cho_solve_upper(C.T, W)  # C symmetric: C.T is C, Fortran-ordered
        if info > 0:
            raise np.linalg.LinAlgError(f"{info}-th leading minor not positive definite")
        if self.fit_intercept:
            b = (self._yshift + my) - (self._shift + mx) @ W
        else:
            b = np.zeros(W.shape[1])
        r = Ridge(alpha=float(alpha), fit_intercept=self.fit_intercept)
        r.meta = dict(self.meta)
        r._y1d = self._y1d
        r._set_weights(W, b, alpha)
        return r

    def empty_like(self) -> "Ridge":
        """An empty readout with this one's settings, metadata and shift.

        Statistics accumulated in it :meth:`merge` back into this one by plain
        addition (no re-centring): what the in-flight refit gives each window.
        """
        r = Ridge(alpha=self.alpha, fit_intercept=self.fit_intercept, alphas=self.alphas)
        r.meta = self.meta
        if self._sxx is not None:  # (reads no statistic: safe while another thread updates them)
            n, k = self._sxy.shape
            r.n_features, r._y1d = n, self._y1d
            r._sxx, r._sx = np.zeros((n, n)), np.zeros(n)
            r._sxy, r._sy, r._syy = np.zeros((n, k)), np.zeros(k), np.zeros(k)
            r._shift, r._yshift = self._shift, self._yshift
        return r

    def _add(self, X, y, w):
        from scipy.linalg import blas

        Xc = X - self._shift
        yc = y - self._yshift
        # upper triangle of sxx += w Xc^T Xc in place: sxx is C-ordered, so its
        # transpose is a Fortran array whose lower triangle is that upper one
        # (Xc.T is Fortran-ordered too: no copy; trans=0 gives Xc.T @ Xc)
        out = blas.dsyrk(w, Xc.T, beta=1.0, c=self._sxx.T, trans=0, lower=1, overwrite_c=1)
        if not np.shares_memory(out, self._sxx):  # pragma: no cover - BLAS copied
            self._sxx[:] = out.T
        self._sx += w * Xc.sum(axis=0)
        self._sxy += w * (Xc.T @ yc)
        self._sy += w * yc.sum(axis=0)
        self._syy += w * np.einsum("ij,ij->j", yc, yc)

    def _flush(self):
        m = self._n_pend
        if m:
            self._n_pend = 0
            if m < 8:
                K.syr_update(self._sxx, self._sx, self._sxy, self._sy, self._syy,
                             self._pend_x[:m], self._pend_y[:m], self._shift, self._yshift, 1.0)
            else:
                self._add(self._pend_x[:m], self._pend_y[:m], 1.0)

    def _centred(self):
        self._flush()
        if self._sxx is None or self.n_seen < 2:
            raise ValueError(f"ridge needs at least 2 accumulated samples, has {self.n_seen:g}")
        n = self.n_seen
        if self.fit_intercept:
            C = self._shifted_sxx()
            mx = self._sx / n
            my = self._sy / n
            C -= n * np.outer(mx, mx)
            cxy = self._sxy - n * np.outer(mx, my)
            cyy = self._syy - n * my**2
        else:
            mx = -self._shift
            my = -self._yshift
            s, ys = self._shift, self._yshift
            C = self._sum_xxT()
            cxy = self._sxy + np.outer(s, self._sy) + np.outer(self._sx, ys) + n * np.outer(s, ys)
            cyy = self._syy + 2 * ys * self._sy + n * ys**2
            mx = np.zeros_like(s)
            my = np.zeros_like(ys)
        return C, cxy, cyy, mx, my

    def _shifted_sxx(self) -> np.ndarray:
        """sum (x - shift)(x - shift)^T, both triangles (flushed statistics)."""
        S = np.triu(self._sxx)
        S += np.triu(S, 1).T
        return S

    def _sum_xxT(self) -> np.ndarray:
        """sum x x^T in the features' own units: un-shifted,
        S + shift sx^T + sx shift^T + n shift shift^T (flushed statistics)."""
        s, sx = self._shift, self._sx
        return self._shifted_sxx() + np.outer(s, sx) + np.outer(sx, s) + self.n_seen * np.outer(s, s)

    def moments(self) -> tuple[np.ndarray, float]:
        """The accumulated rows' uncentred moment matrix of ``[x, 1]``,
        ``[[sum x x^T, sum x], [sum x^T, n]]`` (n_features + 1 square, in the
        features' own units), and the (weighted) sample count n: what a
        recursive least-squares readout starts from
        (:class:`reservoir.rls.RecursiveReadout`)."""
        self._flush()
        if self._sxx is None or self.n_seen < 2:
            raise ValueError(f"ridge needs at least 2 accumulated samples, has {self.n_seen:g}")
        n, s, sx = self.n_seen, self._shift, self._sx
        m = len(sx)
        G = np.empty((m + 1, m + 1))
        G[:m, :m] = self._sum_xxT()
        G[:m, m] = G[m, :m] = sx + n * s  # sum x, un-shifted
        G[m, m] = n
        return G, float(n)

    def solve(self) -> "Ridge":
        """Weights from the accumulated statistics (one Cholesky solve).

        With a numeric alpha and an intercept this is one O(n²) pass that
        forms the centred system's upper triangle and one LAPACK ``dposv``
        (Cholesky factor and solve), called without the interpreter lock
        (:mod:`reservoir._lapack`).
        """
        if self._sxx is None or self.n_seen < 2:
            raise ValueError(f"ridge needs at least 2 accumulated samples, has {self.n_seen:g}")
        self._flush()
        n = self.n_seen
        W = None
        if self.alpha == "gcv" and self.fit_intercept:
            # the centred system's upper triangle in one compiled pass (a C-ordered
            # array's upper triangle is its Fortran-ordered transpose's lower one,
            # all the reduction reads), then the penalty and the weights there
            m, k = self._sxy.shape
            A, B = np.empty((m, m)), np.empty((m, k))
            K.centred_upper(self._sxx, self._sx, self._sxy, self._sy, n, 0.0, A, B)
            mx = self._sx / n
            my = self._sy / n
            alpha, W = self._gcv_reduce(A.T, B, self._syy - n * my**2, weights=True)
            if W is None:  # not finite (a singular system at a zero penalty): solved below
                C, B, _, _, _ = self._centred()
                C.flat[:: m + 1] += alpha
                A = C
        elif self.alpha == "gcv" or not self.fit_intercept:
            C, cxy, cyy, mx, my = self._centred()
            if self.alpha == "gcv":  # the penalty and, from the same reduction, the weights
                alpha, W = self._gcv(C, cxy, cyy, weights=True)
            else:
                alpha = float(self.alpha)
            if W is None:
                C.flat[:: C.shape[0] + 1] += alpha
            A, B = C, cxy
        else:
            alpha = float(self.alpha)
            m, k = self._sxy.shape
            if getattr(self, "_A", None) is None or self._A.shape != (m, m) or self._B.shape != (m, k):
                self._A = np.empty((m, m))
                self._B = np.empty((m, k))
            A, B = self._A, self._B
            K.centred_upper(self._sxx, self._sx, self._sxy, self._sy, n, alpha, A, B)
            mx = self._sx / n
            my = self._sy / n
        # A is C-ordered with its upper triangle set: A.T is Fortran-ordered
        # with that triangle as its lower one, so LAPACK works in place.
        info = 0
        if W is None:
            W = np.array(B, order="F")
            info = LA.dposv_lower(A.T, W)
        if info != 0:
            # not positive definite (alpha 0 on collinear features): least squares
            C2, cxy2, _, _, _ = self._centred()
            C2.flat[:: C2.shape[0] + 1] += alpha
            W = np.linalg.lstsq(C2, cxy2, rcond=None)[0]
        if self.fit_intercept:
            # b = mean(y) - mean(x) @ W, means in unshifted units
            b = (self._yshift + my) - (self._shift + mx) @ W
        else:
            b = np.zeros(W.shape[1])
        self._set_weights(W, b, alpha)
        return self

    def _set_weights(self, W, b, alpha):
        self.coef_ = np.ascontiguousarray(W)
        self.intercept_ = np.atleast_1d(np.asarray(b, dtype=np.float64)).copy()
        self.alpha_ = float(alpha)
        self.n_features = self.coef_.shape[0]
        # one tuple, replaced in one assignment: a reader in another thread
        # sees old or new weights, never a mix
        if self.coef_.shape[1] == 1:
            self._wb = (self.coef_[:, 0].copy(), float(self.intercept_[0]))
        else:
            self._wb = None

    def frozen(self) -> "Ridge":
        """A weights-only copy (no statistics), with a copy of ``meta`` (its
        top level; the nested values, never changed in place, are shared).

        What a predictor should hold while the original keeps accumulating.
        """
        if self.coef_ is None:
            raise ValueError("ridge readout has not been fitted")
        r = Ridge(alpha=self.alpha, fit_intercept=self.fit_intercept, alphas=self.alphas)
        r._y1d = self._y1d
        r.meta = dict(self.meta)
        r._set_weights(self.coef_.copy(), self.intercept_.copy(), self.alpha_)
        return r

    def _gcv(self, C, cxy, cyy, weights: bool = False):
        """The grid penalty of least GCV score ``RSS n / (n - dof)^2`` and,
        with ``weights``, the ridge weights there (else None).

        One tridiagonal reduction of C (LAPACK ``dsytrd``, a third of an
        eigendecomposition's cost) and then, per penalty, O(n) solves with
        the tridiagonal matrix, the scores and the weights at the best
        penalty in one compiled pass (:func:`reservoir._kernels.gcv_solve_tridiag`):
        the same scores as the eigen-basis formulas, to rounding. Neither
        holds the interpreter lock.
        """
        return self._gcv_reduce(C.copy().T, cxy, cyy, weights)  # C symmetric: its copy, Fortran-ordered

    def _gcv_reduce(self, a, cxy, cyy, weights: bool):
        """:meth:`_gcv` on ``a``, a Fortran-ordered (m, m) array whose lower
        triangle holds the centred Gram matrix (``dsytrd`` overwrites it)."""
        m = a.shape[0]
        n = self.n_seen
        grid = self.alphas if self.alphas is not None else _gcv_grid(max(np.trace(a) / m, 1e-300))
        grid = np.ascontiguousarray(grid, dtype=np.float64)
        d, e, tau = np.empty(m), np.empty(max(m - 1, 0)), np.empty(max(m - 1, 0))
        info = LA.dsytrd_lower(a, d, e, tau)
        if info != 0:  # pragma: no cover - LAPACK argument error
            raise RuntimeError(f"dsytrd failed (info {info})")
        scores = np.empty(len(grid))
        W = np.empty((m, cxy.shape[1]))
        g = K.gcv_solve_tridiag(a, tau, d, e, np.ascontiguousarray(cxy), np.asarray(cyy, dtype=np.float64),
                                grid, float(n), 1.0 if self.fit_intercept else 0.0, scores, W)
        self.gcv_score_ = float(scores[g])
        if not weights:
            return float(grid[g])
        return float(grid[g]), (W if np.isfinite(W).all() else None)

    # ------------------------------------------------------------ fitting
    def fit(self, X, y) -> "Ridge":
        """Fit on X (T, n_features), y (T,) or (T, k) from scratch; returns self."""
        self.reset_stats()
        self.partial_fit(X, y)
        return self.solve()

    def select_alpha(self, X=None, y=None, alphas=None) -> float:
        """The GCV choice of alpha on (X, y) or on the accumulated statistics."""
        if X is not None:
            self.reset_stats()
            self.partial_fit(X, y)
        old = self.alphas
        if alphas is not None:
            self.alphas = np.asarray(alphas, dtype=np.float64)
        try:
            C, cxy, cyy, _, _ = self._centred()
            return self._gcv(C, cxy, cyy)
        finally:
            self.alphas = old

    @property
    def fitted(self) -> bool:
        return self.coef_ is not None

    def predict(self, X) -> np.ndarray:
        """Predictions for X (T, n) -> (T,) or (T, k); X (n,) -> scalar or (k,)."""
        if self.coef_ is None:
            from .predictor import NotFittedError

            raise NotFittedError("ridge readout has not been fitted (call fit or solve)")
        X = np.asarray(X, dtype=np.float64)
        if X.shape[-1] != self.n_features or X.ndim > 2:
            raise ValueError(f"X must have {self.n_features} features in its last axis, got {X.shape}")
        out = X @ self.coef_ + self.intercept_
        if self._y1d:
            out = out[..., 0]
            if X.ndim == 1:
                return float(out)
        return out

    def predict_one(self, r: np.ndarray) -> float:
        """Fast path for one feature vector and one target: ``w @ r + b``."""
        w, b = self._wb
        return float(w @ r) + b

    # ------------------------------------------------------------ files
    def to_arrays(self, prefix: str = "") -> dict:
        if self.coef_ is None:
            raise ValueError("cannot save a ridge readout that has not been fitted")
        head = {
            "format": FORMAT,
            "version": FORMAT_VERSION,
            "alpha": self.alpha if isinstance(self.alpha, str) else float(self.alpha),
            "alpha_": self.alpha_,
            "fit_intercept": self.fit_intercept,
            "y1d": self._y1d,
            "n_features": int(self.n_features),
            "meta": self.meta,
        }
        return {
            prefix + "header": np.array(json.dumps(head, sort_keys=True)),
            prefix + "coef": self.coef_,
            prefix + "intercept": self.intercept_,
        }

    @classmethod
    def from_arrays(cls, z, prefix: str = "", source: str = "") -> "Ridge":
        try:
            head = json.loads(str(z[prefix + "header"][()]))
            coef = np.asarray(z[prefix + "coef"], dtype=np.float64)
            b = np.asarray(z[prefix + "intercept"], dtype=np.float64)
        except (KeyError, ValueError, TypeError, json.JSONDecodeError) as exc:
            raise ReadoutFileError(f"{source}: not a ridge readout file ({exc})") from None
        if head.get("format") != FORMAT or head.get("version") != FORMAT_VERSION:
            raise ReadoutFileError(
                f"{source}: format {head.get('format')!r} v{head.get('version')!r}, "
                f"expected {FORMAT!r} v{FORMAT_VERSION}"
            )
        n = head.get("n_features")
        if coef.ndim != 2 or coef.shape[0] != n or b.shape != (coef.shape[1],):
            raise ReadoutFileError(f"{source}: weights have shape {coef.shape}, header says {n} features")
        if not (np.all(np.isfinite(coef)) and np.all(np.isfinite(b))):
            raise ReadoutFileError(f"{source}: weights contain NaN or inf")
        r = cls(alpha=head["alpha"], fit_intercept=head["fit_intercept"])
        r._y1d = bool(head["y1d"])
        r.meta = dict(head.get("meta") or {})
        r._set_weights(coef, b, head["alpha_"])
        return r

    def save(self, path: str | os.PathLike) -> Path:
        """Write the readout and its metadata to ``path`` (.npz, no pickle), atomically."""
        return _atomic_savez(path, self.to_arrays())

    @classmethod
    def load(cls, path: str | os.PathLike) -> "Ridge":
        """Read a readout written by :meth:`save`; ReadoutFileError if corrupt."""
        with _open_npz(path) as z:
            return cls.from_arrays(z, source=str(path))

    def check_compatible(self, n_features: int, reservoir_hash: str | None = None,
                         input_scaling: dict | None = None) -> None:
        """Raise ReadoutMismatchError unless this readout fits that reservoir."""
        if self.coef_ is None:
            raise ReadoutMismatchError("readout has not been fitted")
        if self.n_features != n_features:
            raise ReadoutMismatchError(
                f"readout has {self.n_features} weights per target, the reservoir {n_features} features"
            )
        h = self.meta.get("reservoir_hash")
        if reservoir_hash is not None and h is not None and h != reservoir_hash:
            raise ReadoutMismatchError(
                f"readout was fitted on reservoir {h[:12]}…, this reservoir is {reservoir_hash[:12]}… "
                "(different configuration, masks or input scaling)"
            )
        sc = self.meta.get("input_scaling")
        if input_scaling is not None and sc is not None and sc != input_scaling and not (
            np.allclose(sc["lo"], input_scaling["lo"], rtol=1e-12, atol=0)
            and np.allclose(sc["hi"], input_scaling["hi"], rtol=1e-12, atol=0)
        ):
            raise ReadoutMismatchError(
                f"readout was fitted with input scaling {sc}, the reservoir has {input_scaling}"
            )

    def __repr__(self) -> str:
        state = f"n_features={self.n_features}" if self.fitted else "unfitted"
        return f"Ridge(alpha={self.alpha!r}, {state})"


def _atomic_savez(path, arrays: dict) -> Path:
    path = Path(path)
    if path.suffix != ".npz":
        path = path.with_name(path.name + ".npz")
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(path.name + ".tmp")
    with open(tmp, "wb") as fh:
        np.savez(fh, **arrays)
        fh.flush()
        os.fsync(fh.fileno())
    os.replace(tmp, path)
    return path


class _open_npz:
    """``np.load(allow_pickle=False)`` with clear errors for bad files."""

    def __init__(self, path):
        self.path = Path(path)

    def __enter__(self):
        if not self.path.exists():
            raise ReadoutFileError(f"{self.path}: no such file")
        try:
            self.z = np.load(self.path, allow_pickle=False)
        except (zipfile.BadZipFile, ValueError, OSError, EOFError) as exc:
            raise ReadoutFileError(f"{self.path}: not a readable .npz file ({exc})") from None
        if not hasattr(self.z, "files"):
            raise ReadoutFileError(f"{self.path}: a .npy array, not an .npz archive")
        return _SafeNpz(self.z, self.path)

    def __exit__(self, *exc):
        self.z.close()


class _SafeNpz:
    """Wraps NpzFile so that a damaged member raises ReadoutFileError."""

    def __init__(self, z, path):
        self._z = z
        self._path = path
        self.files = z.files

    def __contains__(self, k):
        return k in self._z.files

    def __getitem__(self, k):
        if k not in self._z.files:
            raise KeyError(f"missing entry {k!r}")
        try:
            return self._z[k]
        except (zipfile.BadZipFile, ValueError, OSError, EOFError) as exc:
            raise ReadoutFileError(f"{self._path}: entry {k!r} is damaged ({exc})") from None


def fit_after_washout(ridge: "Ridge", R: np.ndarray, y: np.ndarray, washout: int) -> "Ridge":
    """Fit ``ridge`` on the reservoir features ``R`` (T, n) and targets ``y``
    (T,), leaving out the first ``washout`` rows (the reservoir's start-up
    transient) and the rows without a finite target."""
    keep = np.isfinite(y)
    keep[:washout] = False
    if keep.sum() < 2:
        raise ValueError("fewer than 2 rows with a finite target after the washout")
    return ridge.fit(R[keep], y[keep])
