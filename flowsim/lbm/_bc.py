"""Boundary sweeps on the flat population buffer (numba, cached on disk).

Populations are addressed as ``flat[i * ncell + cell]`` (see
:func:`flowsim.lbm.kernels.empty_field`). These loops touch only boundary
cells, but done in NumPy they cost as much as the whole stream-collide sweep
on a 60^3 box, so they are compiled.
"""
from __future__ import annotations

import numba as nb
import numpy as np


@nb.njit(cache=True, nogil=True)
def bounce_back(flat, dst, src, const, moving):  # pragma: no cover - jitted
    """Halfway bounce-back: solid slot dst[k] <- fluid slot src[k] (+ const[k])."""
    if moving:
        for k in range(dst.shape[0]):
            flat[dst[k]] = flat[src[k]] + const[k]
    else:
        for k in range(dst.shape[0]):
            flat[dst[k]] = flat[src[k]]


@nb.njit(cache=True, nogil=True, parallel=True)
def pressure_outlet(flat, ghost, adj, face, inward, face_axis, face_sign, ncell, c, w):  # pragma: no cover
    """Ghost cell <- zero-centred equilibrium at rest density with the
    velocity of its adjacent fluid cell where that flow leaves the box
    (outflow), and at rest where it enters (inflow from quiescent ambient
    air: a face cannot feed a mean wind back into the box).

    Only the populations that enter the domain through the ghost cell's face
    (``inward[face[k], i]``) are written. Cells are split into contiguous
    chunks over the threads (indices sorted, so memory is walked in order).
    """
    q, d = c.shape
    n = ghost.shape[0]
    nchunk = 64
    for ch in nb.prange(nchunk):
        k0 = ch * n // nchunk
        k1 = (ch + 1) * n // nchunk
        u = np.zeros(3, dtype=flat.dtype)
        for k in range(k0, k1):
            a = adj[k]
            u[0] = 0.0
            u[1] = 0.0
            u[2] = 0.0
            for i in range(q):
                fi = flat[i * ncell + a]
                for j in range(d):
                    u[j] += c[i, j] * fi
            fc = face[k]
            if u[face_axis[fc]] * face_sign[fc] > 0.0:  # flowing into the box
                u[0] = 0.0
                u[1] = 0.0
                u[2] = 0.0
            usq = u[0] * u[0] + u[1] * u[1] + u[2] * u[2]
            g = ghost[k]
            for i in range(q):
                if inward[fc, i]:
                    cu = 0.0
                    for j in range(d):
                        cu += c[i, j] * u[j]
                    flat[i * ncell + g] = w[i] * (3.0 * cu + 4.5 * cu * cu - 1.5 * usq)
