"""Compiled (numba) kernels for flowsim's per-tick hot path.

Each kernel does the same floating-point operations, in the same order, as
the plain numpy formula it stands in for (named in its docstring), so that
a flight is bit for bit the same with or without it; the tests in
``tests/flowsim/test_speed_equivalence.py`` check that on seeded inputs.
No fast-math: reordering is not allowed here.
"""
from __future__ import annotations

import numba as nb
import numpy as np


class PackedGrid:
    """A regular grid's axes and values laid out for :func:`multilinear_packed`.

    ``axes``: d increasing 1-D arrays (an axis may have a single node);
    ``values``: the grid's shape plus any trailing shape. The kernel sees the
    axes concatenated (``ax_all`` with ``ax_off``/``ax_len``), the values as
    ``(n_nodes, n_trailing)`` in C order and the C strides of the grid.
    """

    def __init__(self, axes, values: np.ndarray):
        axes = [np.asarray(a, dtype=np.float64) for a in axes]
        d = len(axes)
        values = np.asarray(values, dtype=np.float64)
        self.d = d
        self.grid_shape = tuple(len(a) for a in axes)
        if values.shape[:d] != self.grid_shape:
            raise ValueError(f"values of shape {values.shape} do not fit a grid of {self.grid_shape}")
        self.trailing = values.shape[d:]
        self.ax_all = np.ascontiguousarray(np.concatenate(axes))
        self.ax_len = np.array([len(a) for a in axes], dtype=np.int64)
        self.ax_off = np.concatenate([[0], np.cumsum(self.ax_len)[:-1]]).astype(np.int64)
        stride = np.ones(d, dtype=np.int64)
        for a in range(d - 2, -1, -1):
            stride[a] = stride[a + 1] * self.ax_len[a + 1]
        self.stride = stride
        m = int(np.prod(self.trailing)) if self.trailing else 1
        self.vals = np.ascontiguousarray(values.reshape(int(np.prod(self.grid_shape)), m))

    def __call__(self, q) -> np.ndarray:
        """Interpolate at ``q`` ((n, d) or (d,)); (n,) + trailing shape."""
        q = np.ascontiguousarray(np.atleast_2d(np.asarray(q, dtype=np.float64)))
        out = multilinear_packed(self.ax_all, self.ax_off, self.ax_len, self.stride, self.vals, q)
        return out.reshape((len(q),) + self.trailing)

    def at(self, q: np.ndarray) -> np.ndarray:
        """:meth:`__call__` without the argument checks, for the per-tick
        path: ``q`` must be a C-contiguous (n, d) float64 array; returns
        (n, n_trailing_flat), or (n,) when the values have no trailing shape."""
        out = multilinear_packed(self.ax_all, self.ax_off, self.ax_len, self.stride, self.vals, q)
        return out[:, 0] if not self.trailing else out


@nb.njit(cache=True)
def multilinear_packed(ax_all, ax_off, ax_len, stride, vals, q):
    """:func:`flowsim.lbm.reduced.multilinear` on a :class:`PackedGrid`:
    queries clipped to the grid, the bracketing node by ``searchsorted(side=
    "right") - 1`` clipped to the last cell, corner weights multiplied axis
    by axis from 1.0 and the corners summed in ``np.ndindex`` order (first
    axis slowest) onto zeros, exactly as the numpy version does."""
    n = q.shape[0]
    d = q.shape[1]
    m = vals.shape[1]
    out = np.zeros((n, m))
    idx = np.empty(d, dtype=np.int64)
    w0 = np.empty(d)
    w1 = np.empty(d)
    single = np.empty(d, dtype=np.bool_)
    for k in range(n):
        for a in range(d):
            o = ax_off[a]
            L = ax_len[a]
            x = q[k, a]
            lo = ax_all[o]
            hi = ax_all[o + L - 1]
            if x < lo:
                x = lo
            elif x > hi:
                x = hi
            if L == 1:
                single[a] = True
                idx[a] = 0
                w0[a] = 1.0
                w1[a] = 0.0
                continue
            single[a] = False
            i = 0
            while i < L and ax_all[o + i] <= x:
                i += 1
            i -= 1
            if i < 0:
                i = 0
            elif i > L - 2:
                i = L - 2
            t = (x - ax_all[o + i]) / (ax_all[o + i + 1] - ax_all[o + i])
            idx[a] = i
            w0[a] = 1.0 - t
            w1[a] = t
        for corner in range(1 << d):
            w = 1.0
            flat = 0
            for a in range(d):
                c = (corner >> (d - 1 - a)) & 1
                if c == 1:
                    w = w * w1[a]
                    if not single[a]:
                        flat += (idx[a] + 1) * stride[a]
                else:
                    w = w * w0[a]
                    flat += idx[a] * stride[a]
            for j in range(m):
                out[k, j] += w * vals[flat, j]
    return out


@nb.njit(cache=True)
def inverse_clearances(cl, R, ax_max):
    """:meth:`flowsim.lbm.reduced.ReducedLBMResidual.coords` of the rows of
    ``cl`` ((n, 3): floor, roof, side clearance in m): ``R / d`` where ``d``
    is finite and positive, 0 for no surface (``+inf``), the grid's last
    node for ``d <= 0`` (in or behind the wall), then clipped to
    ``[0, ax_max[a]]``."""
    n = cl.shape[0]
    out = np.empty((n, 3))
    for k in range(n):
        for a in range(3):
            d = cl[k, a]
            hi = ax_max[a]
            if np.isfinite(d) and d > 0.0:
                s = R / max(d, 1e-9)
            elif d > 0.0:
                s = 0.0
            else:
                s = hi
            if s < 0.0:
                s = 0.0
            elif s > hi:
                s = hi
            out[k, a] = s
    return out
