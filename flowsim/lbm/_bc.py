"""Boundary sweeps on the flat population buffer (numba, cached on disk).

Populations are addressed as ``flat[i * ncell + cell]`` (see
:func:`flowsim.lbm.kernels.empty_field`). These loops touch only boundary
cells, but done in NumPy they cost as much as the whole stream-collide sweep
on a 60^3 box, so they are compiled. :func:`pressure_outlet` (cell by cell,
19 interleaved gathers per ghost cell) is the reference that the row-by-row
:func:`outlet_faces` the solver runs is tested against; :func:`disk_inflow`
and :func:`disk_force` are the actuator disks' sampling and forcing;
:func:`wall_function_stress` the log-law walls' stress,
:func:`momentum_exchange` the force on a body, and :func:`gather` /
:func:`scatter` keep the force boxes' slots across a sweep. The small ones
too: a step at 96^3 takes about 6 ms, and in NumPy the momentum exchange
took 0.08 ms of it, the saved slots 0.12 ms, and each wall-stress update
(one step in 20) 2.9 ms.
"""
from __future__ import annotations

import numba as nb
import numpy as np


@nb.njit(cache=True, nogil=True, inline="always")
def _chunk(ch, n, nchunk):  # pragma: no cover - jitted
    """Cells k0:k1 of chunk ``ch`` when n cells are split into nchunk chunks."""
    return ch * n // nchunk, (ch + 1) * n // nchunk


@nb.njit(cache=True, nogil=True)
def bounce_back(flat, dst, src, const, moving):  # pragma: no cover - jitted
    """Wall links: solid slot dst[k] <- fluid slot src[k] (+ const[k]): halfway
    bounce-back, or specular reflection (free-slip and wall-function faces,
    whose wall stress is in const), by what the maps hold."""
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
        k0, k1 = _chunk(ch, n, nchunk)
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


@nb.njit(cache=True, nogil=True, parallel=True)
def outlet_faces(flat, ncell, dims, strides, axis, b1s, b2s, ghost, adj, sign, rows, order, write, inward,
                 c, w, rslot, rshift, wslot, wshift, cache, refresh):  # pragma: no cover
    """Every open face in one parallel sweep: the update of
    :func:`pressure_outlet`, done plane row by plane row.

    ``dims``, ``strides``: padded extents and flat strides (x, y, z; z = 1
    and 0 in 2-D). Face f lies on ``axis[f]``, is swept in rows along
    ``b1s[f]`` (the faster in memory of the other two axes), row after row
    along ``b2s[f]``; its ghost and adjacent layers are ``ghost[f]``/``adj[f]``,
    ``sign[f]`` = +1 on a low face, -1 on a high one; its rows (the slower of
    the two other axes) are ``rows[f]:rows[f + 1]`` of the row range, swept
    in the sequence ``order`` (the faces' rows interleaved, so that both
    threads get a share of the x faces, whose rows cost the most), and
    ``write[f, p, o2, o1]`` says whether the face writes its ``p``-th inward
    population ``inward[f, p]`` (-1 pads) into ghost cell (o1, o2): fluid
    ghosts only, and on an edge shared with a later open face not the
    populations that face writes too (the later face wins, as in the
    cell-by-cell sweep), so rows never race. Each population is read as one
    stream along a row (contiguous for y and z faces, one stride apart for
    x faces, which touch a cache line per cell and population) instead of
    19 interleaved gathers per cell; ghost cells on the face's edges take
    the velocity of the nearest interior row.

    Where the populations lie depends on the streaming step (see
    :mod:`flowsim.lbm.solver`): population j of cell x is read from slot
    ``rslot[j]`` of cell ``x + rshift[j]`` (flat offsets), and the value
    for the inward population i of ghost g goes to slot ``wslot[i]`` of
    cell ``g + wshift[i]``. Identity maps and zero shifts: the pull sweep.

    ``cache[f, p, o2, o1]`` holds the values written (the equilibria):
    ``refresh`` computes them from the adjacent cells' velocity and stores
    them; without it the stored ones are written again (the faces' velocity
    held between refreshes). Reading the adjacent cells is most of what the
    sweep costs: on a face across the fastest axis each of their 18 moving
    populations is a cache line of its own, against 5 for the writes.
    """
    q, d = c.shape
    nc = np.int64(ncell)
    zero = np.float32(0.0)
    for rr in nb.prange(order.shape[0]):
        r = order[rr]
        f = 0
        while rows[f + 1] <= r:
            f += 1
        o2 = np.int64(r - rows[f])
        a = axis[f]
        sa = strides[a]
        st1 = strides[b1s[f]]
        st2 = strides[b2s[f]]
        n1 = np.int64(dims[b1s[f]])
        n2 = np.int64(dims[b2s[f]])
        lo1 = np.int64(1) if n1 > 1 else np.int64(0)
        hi1 = n1 - 2 if n1 > 1 else np.int64(0)
        lo2 = np.int64(1) if n2 > 1 else np.int64(0)
        hi2 = n2 - 2 if n2 > 1 else np.int64(0)
        a2 = min(max(o2, lo2), hi2)
        base_a = np.int64(adj[f]) * sa + a2 * st2
        base_g = np.int64(ghost[f]) * sa + o2 * st2
        if refresh:  # the adjacent cells' velocity, and the equilibria it gives
            ux = np.zeros(n1, dtype=np.float32)
            uy = np.zeros(n1, dtype=np.float32)
            uz = np.zeros(n1, dtype=np.float32)
            for i in range(q):
                cx = c[i, 0]
                cy = c[i, 1]
                cz = c[i, d - 1] if d == 3 else zero
                if cx == zero and cy == zero and cz == zero:
                    continue  # the rest population carries no momentum (a cache line per cell on x faces)
                off = rslot[i] * nc + base_a + rshift[i]
                if st1 == 1:  # a contiguous row: one loop per component, which LLVM vectorises
                    row = flat[off + lo1: off + hi1 + 1]
                    if cx != zero:
                        for k in range(row.shape[0]):
                            ux[lo1 + k] += cx * row[k]
                    if cy != zero:
                        for k in range(row.shape[0]):
                            uy[lo1 + k] += cy * row[k]
                    if cz != zero:
                        for k in range(row.shape[0]):
                            uz[lo1 + k] += cz * row[k]
                else:
                    for k in range(lo1, hi1 + 1):
                        v = flat[off + k * st1]
                        ux[k] += cx * v
                        uy[k] += cy * v
                        uz[k] += cz * v
            if lo1 > 0:  # edge ghosts: velocity of the nearest interior cell
                ux[0], uy[0], uz[0] = ux[1], uy[1], uz[1]
                ux[n1 - 1], uy[n1 - 1], uz[n1 - 1] = ux[n1 - 2], uy[n1 - 2], uz[n1 - 2]
            un = ux if a == 0 else (uy if a == 1 else uz)
            sg = np.float32(sign[f])
            usq = np.empty(n1, dtype=np.float32)
            for o1 in range(n1):
                if un[o1] * sg > zero:  # flowing into the box: ambient air at rest
                    ux[o1] = zero
                    uy[o1] = zero
                    uz[o1] = zero
                usq[o1] = ux[o1] * ux[o1] + uy[o1] * uy[o1] + uz[o1] * uz[o1]
            val = np.empty(n1, dtype=np.float32)
            for p in range(inward.shape[1]):
                i = inward[f, p]
                if i < 0:
                    break
                cx = c[i, 0]
                cy = c[i, 1]
                cz = c[i, d - 1] if d == 3 else zero
                wi = w[i]
                for o1 in range(n1):
                    cu = cx * ux[o1] + cy * uy[o1] + cz * uz[o1]
                    val[o1] = wi * (np.float32(3.0) * cu + np.float32(4.5) * cu * cu - np.float32(1.5) * usq[o1])
                cache[f, p, o2, :n1] = val
        for p in range(inward.shape[1]):
            i = inward[f, p]
            if i < 0:
                break
            off = wslot[i] * nc + base_g + wshift[i]
            out = cache[f, p, o2]
            m = write[f, p, o2]
            # the row's written cells, where they are one run (walls and
            # faces met at its ends mask only its ends): one slice store
            k0 = 0
            while k0 < n1 and not m[k0]:
                k0 += 1
            k1 = n1
            while k1 > k0 and not m[k1 - 1]:
                k1 -= 1
            run = st1 == 1
            for o1 in range(k0, k1):
                run = run and m[o1]
            if run:
                flat[off + k0: off + k1] = out[k0:k1]
            else:
                for o1 in range(n1):
                    if m[o1]:
                        flat[off + o1 * st1] = out[o1]


@nb.njit(cache=True, nogil=True)
def momentum_exchange(flat, dst, src, sel, link_q, src_q, w, c, out):  # pragma: no cover - jitted
    """Force the fluid puts on a body through its links ``sel``: the
    momentum that reaches the wall less what comes back,
    out = sum_k (c_j f_out - c_i f_in) over link k, which takes population
    j = src_q[k] of the fluid out (read at ``src``) and sends population
    i = link_q[k] in (written at ``dst``); on a no-slip link j = opposite(i)
    and this is -c_i (f_out + f_in). The populations full (zero-centred
    ones + w each), summed in float64."""
    d = c.shape[1]
    for a in range(d):
        out[a] = 0.0
    for k in sel:
        i = link_q[k]
        j = src_q[k]
        f_in = np.float64(flat[dst[k]]) + w[i]
        f_out = np.float64(flat[src[k]]) + w[j]
        for a in range(d):
            out[a] += c[j, a] * f_out - c[i, a] * f_in


@nb.njit(cache=True, nogil=True)
def gather(flat, idx, out):  # pragma: no cover - jitted
    """out[k] = flat[idx[k]] (the force boxes' slots, kept across a sweep)."""
    for k in range(idx.shape[0]):
        out[k] = flat[idx[k]]


@nb.njit(cache=True, nogil=True)
def scatter(flat, idx, vals):  # pragma: no cover - jitted
    """flat[idx[k]] = vals[k]."""
    for k in range(idx.shape[0]):
        flat[idx[k]] = vals[k]


@nb.njit(cache=True, nogil=True)
def disk_inflow(flat, fflat, ncell, cells, weights, starts, cz, slot, shift, out):  # pragma: no cover
    """Weighted mean of -u_z over each disk's cells (lattice units) into out.

    ``cells``/``weights`` hold every disk's flat cell indices and normalised
    weights back to back, disk r in ``starts[r]:starts[r + 1]``; u_z is the
    post-collision first moment minus half the force (Guo), as in
    :meth:`LBMSolver.velocity`; population i of cell x is read from slot
    ``slot[i]`` of cell ``x + shift[i]`` (:meth:`LBMSolver.state_map`)."""
    q = cz.shape[0]
    for r in range(out.shape[0]):
        acc = 0.0
        for k in range(starts[r], starts[r + 1]):
            cell = cells[k]
            uz = -0.5 * fflat[2 * ncell + cell]
            for i in range(q):
                if cz[i] != 0.0:
                    uz += cz[i] * flat[slot[i] * ncell + cell + shift[i]]
            acc += weights[k] * uz
        out[r] = -acc


@nb.njit(cache=True, nogil=True)
def disk_force(fflat, ncell, cells, weights, starts, fz_per_weight):  # pragma: no cover - jitted
    """Vertical force fz_per_weight[r] * weight on each cell of disk r."""
    for r in range(fz_per_weight.shape[0]):
        for k in range(starts[r], starts[r + 1]):
            fflat[2 * ncell + cells[k]] = fz_per_weight[r] * weights[k]


def bucket_index(xp: np.ndarray, m: int) -> np.ndarray:
    """For :func:`_interp_bucketed`: the bracket index of increasing ``xp``
    at each of m + 1 points spaced evenly from xp[0] to xp[-1]."""
    grid = np.linspace(xp[0], xp[-1], m + 1)
    return np.clip(np.searchsorted(xp, grid, side="right") - 1, 0, len(xp) - 2).astype(np.int64)


@nb.njit(cache=True, nogil=True, inline="always")
def _interp_bucketed(x, xp, fp, start):  # pragma: no cover - jitted
    """np.interp for one x on increasing xp: the bracket is found
    from the evenly spaced index ``start`` (:func:`bucket_index`) and a walk
    of a few entries, not by bisection, whose unpredictable branches cost
    80 ns a call (numba's own np.interp checks the whole table every call)."""
    n = xp.shape[0]
    if not x >= xp[0]:  # NaN (a diverged flow) stays NaN, not an index out of bounds
        return fp[0] if x < xp[0] else x
    if x >= xp[n - 1]:
        return fp[n - 1]
    m = start.shape[0] - 1
    lo = start[min(int((x - xp[0]) * (m / (xp[n - 1] - xp[0]))), m)]
    while lo > 0 and xp[lo] > x:
        lo -= 1
    while xp[lo + 1] <= x:
        lo += 1
    return fp[lo] + (fp[lo + 1] - fp[lo]) * (x - xp[lo]) / (xp[lo + 1] - xp[lo])


@nb.njit(cache=True, nogil=True)
def wall_function_stress(flat, ncell, cells, normal_axis, c, slot, shift, re_per_speed, nu_over_y,
                         log_re_table, log_y_plus_table, log_re_start, u, const, base, links, rows,
                         c_t):  # pragma: no cover
    """The wall-function faces' log-law stress, from the populations to the
    reflected links' constants, in one compiled pass; returns the mean
    u_tau^2 over the rows. What ``LBMSolver._update_wall_stress`` documents,
    with :func:`flowsim.lbm.solver.friction_velocity` inlined.

    Row r is the fluid cell ``cells[r]`` next to a face whose normal is axis
    ``normal_axis[r]``: its velocity (first moment, population i of cell x
    read from slot ``slot[i]`` of cell ``x + shift[i]``; read one population
    at a time across the sorted cells, a constant stride, into the scratch
    ``u``, (n, d) float64) less the normal component is the tangential
    velocity u_t; its Reynolds number ``re_per_speed * |u_t|`` gives y+ on
    the tabulated profile (``log_re_table`` -> ``log_y_plus_table``, linear
    in between, the end values beyond its top, y+ = sqrt(Re) in the viscous
    sublayer below it; ``log_re_start``: :func:`bucket_index` of the
    table), ``u_tau = y+ * nu_over_y``, and the wall stress
    ``tau = u_tau^2 u_t / |u_t|``. Link k then carries
    ``const[links[k]] = base[links[k]] - (c_t[k] . tau[rows[k]]) / 2``.
    """
    q, d = c.shape
    n = cells.shape[0]
    for k in range(n):
        for a in range(d):
            u[k, a] = 0.0
    for i in range(1, q):
        off = slot[i] * ncell + shift[i]
        for a in range(d):
            ca = c[i, a]
            if ca != 0.0:
                for k in range(n):
                    u[k, a] += ca * flat[off + cells[k]]
    total = 0.0
    for k in range(n):
        u[k, normal_axis[k]] = 0.0  # tangential part
        s2 = 0.0
        for a in range(d):
            s2 += u[k, a] * u[k, a]
        speed = np.sqrt(s2)
        re = speed * re_per_speed
        if re <= 0.0:
            y_plus = 0.0
        else:
            log_re = np.log(re)
            if log_re < log_re_table[0]:
                y_plus = np.sqrt(re)  # viscous sublayer: u+ = y+
            else:
                y_plus = np.exp(_interp_bucketed(log_re, log_re_table, log_y_plus_table, log_re_start))
        u_tau = y_plus * nu_over_y
        total += u_tau * u_tau
        g = u_tau * u_tau / max(speed, 1e-30)
        for a in range(d):
            u[k, a] *= g  # now the stress
    for j in range(links.shape[0]):
        s = 0.0
        r = rows[j]
        for a in range(d):
            s += c_t[j, a] * u[r, a]
        const[links[j]] = base[links[j]] - 0.5 * s
    return total / n if n else 0.0

