"""A readout refitted on every sample: exponentially weighted recursive least squares.

The in-flight refit (:mod:`companion.refit`) solves the readout from its
statistics every 10 s; between two refits the weights stand still while
the flow the vehicle flies through moves on. :class:`RecursiveReadout`
takes each ``(features, target)`` pair as it becomes known and moves the
weights by the standard RLS step (Haykin, *Adaptive Filter Theory*, 5th
ed., sec. 10.3: the gain ``k = P x / (lambda + x^T P x)``, ``w += k e``,
``P = (P - k x^T P) / lambda``), with ``x = [features, 1]`` so that the
intercept adapts too, and the forgetting factor ``lambda = exp(-1 /
memory_samples)``: a sample's weight falls to 1/e after ``memory_samples``
more. One step is O(n^2) for n features (a compiled kernel that releases
the interpreter lock: about 40k multiply-adds for the 200 of the deep PRC).

It starts from a fitted readout's weights and the statistics it was fitted
on (:meth:`start`): ``P`` is the inverse of their moment matrix scaled to
the memory (a readout that has seen ``memory_samples`` rows like those),
plus ``prior`` on the diagonal so that the inverse exists.

With forgetting, a direction of the features that the inputs stop exciting
(a long hover: the reservoir's state barely moves) sees its entry of ``P``
grow as lambda^-k without bound ("covariance windup"): after minutes the
next excitation would throw the weights about. The forgetting is therefore
skipped on any step that would take the trace of ``P`` past ``trace_max``
times its value at the start (a bounded-trace RLS); the weights then keep
learning, without forgetting, until excitation brings the trace down.
"""
from __future__ import annotations

import math

import numpy as np

from . import _kernels as K
from . import _lapack as LA

__all__ = ["RecursiveReadout"]

#: P is made exactly symmetric again every this many steps
SYMMETRISE_EVERY = 100


class RecursiveReadout:
    """Exponentially weighted RLS on a linear readout ``y = w . r + b`` (see the module docstring).

    Parameters
    ----------
    n_features:
        Length of the feature vectors.
    memory_samples:
        The forgetting's time constant, in samples (> 1).
    trace_max:
        The bound on the trace of P, a multiple of its value at :meth:`start`
        (> 1; 0: no bound).
    prior:
        Added to the diagonal of the scaled moment matrix before it is
        inverted (> 0).
    """

    def __init__(self, n_features: int, memory_samples: float, trace_max: float = 10.0, prior: float = 1e-6):
        if not memory_samples > 1:
            raise ValueError(f"memory_samples must be > 1, got {memory_samples}")
        if not (trace_max == 0 or trace_max > 1):
            raise ValueError(f"trace_max must be > 1 (or 0: no bound), got {trace_max}")
        if not prior > 0:
            raise ValueError(f"prior must be > 0, got {prior}")
        self.n_features = int(n_features)
        self.memory_samples = float(memory_samples)
        self.lam = math.exp(-1.0 / self.memory_samples)
        self.trace_max_ratio = float(trace_max)
        self.prior = float(prior)
        n1 = self.n_features + 1
        self._P = np.zeros((n1, n1))
        self._w = np.zeros(n1)
        self._Px = np.empty(n1)
        self._trace_max = 0.0
        self.active = False
        self.updates = 0

    def start(self, coef: np.ndarray, intercept: float, moments: np.ndarray, n_seen: float) -> "RecursiveReadout":
        """Start from a readout's weights (``coef`` (n,), ``intercept``) and
        the moment matrix of the rows it was fitted on
        (:meth:`reservoir.Ridge.moments`, ``n_seen`` rows). ValueError if
        the shapes do not match or the matrix cannot be inverted."""
        n1 = self.n_features + 1
        coef = np.asarray(coef, dtype=np.float64).reshape(-1)
        if coef.shape != (self.n_features,) or np.shape(moments) != (n1, n1) or not n_seen > 0:
            raise ValueError(f"expected {self.n_features} weights, a ({n1}, {n1}) moment matrix and rows > 0; "
                             f"got {coef.shape}, {np.shape(moments)}, {n_seen}")
        A = np.asarray(moments, dtype=np.float64) * (self.memory_samples / float(n_seen))
        A.flat[:: n1 + 1] += self.prior
        P = np.asfortranarray(np.eye(n1))
        A = np.ascontiguousarray(A)  # symmetric: its transpose is the Fortran array LAPACK factors
        if LA.dposv_lower(A.T, P) != 0 or not np.all(np.isfinite(P)):
            raise ValueError("the moment matrix is not positive definite: the readout cannot be tracked from it")
        P = np.ascontiguousarray(P)
        w = np.append(coef, float(intercept))
        if not np.all(np.isfinite(w)):
            raise ValueError("the readout's weights contain NaN or inf")
        self._P, self._w = P, w
        self._trace_max = self.trace_max_ratio * float(np.trace(P))
        self.active = True
        return self

    def stop(self) -> None:
        """Stop tracking (:meth:`predict` is then not to be used until the next :meth:`start`)."""
        self.active = False

    def update(self, r: np.ndarray, y: float) -> bool:
        """One RLS step with the pair ``(r, y)``; False (and stopped) if it
        could not be taken (a non-finite error or gain), True otherwise."""
        if not self.active:
            return False
        if K.rls_update(self._P, self._w, r, float(y), self.lam, self._trace_max, self._Px) != 0:
            self.active = False
            return False
        self.updates += 1
        if self.updates % SYMMETRISE_EVERY == 0:
            # the update keeps P symmetric in exact arithmetic only: rounding
            # would let it drift apart (and lose its positive definiteness)
            P = self._P
            Pt = P.T.copy()
            P += Pt
            P *= 0.5
        return True

    def predict(self, r: np.ndarray) -> float:
        """``w . r + b`` with the current weights."""
        w = self._w
        return float(w[:-1] @ r) + float(w[-1])

    @property
    def coef_(self) -> np.ndarray:
        """The current weights on the features (a copy)."""
        return self._w[:-1].copy()

    @property
    def intercept_(self) -> float:
        return float(self._w[-1])

    @property
    def trace(self) -> float:
        """The trace of P now (grows while the inputs excite little)."""
        return float(np.trace(self._P))
