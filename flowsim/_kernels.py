"""Compiled (numba) kernels for flowsim's per-tick hot path.

The reduced residual's tables (:class:`PackedGrid`) and its whole step
(:func:`reduced_residual_step`), the scenes' geometry
(:func:`pack_scene`, :func:`scene_clearances`, :func:`wall_direction_xy`)
and the NED attitude the MAVLink streams send (:func:`ned_frd_attitude`).
Each kernel does the same floating-point operations, in the same order, as
the plain formula it stands in for (named in its docstring), so that a
flight is bit for bit the same with or without it; the tests in
``tests/flowsim/test_speed_equivalence.py`` check that on seeded inputs.
No fast-math: reordering is not allowed here.
"""
from __future__ import annotations

import math

import numba as nb
import numpy as np

from .vehicle.dynamics import quat_to_rot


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
        self.packed = (self.ax_all, self.ax_off, self.ax_len, self.stride, self.vals)  # what kernels take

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


# ---- scene geometry ------------------------------------------------------------
# flightcore.scenes.Scene packed as floats for the kernels below:
# [has ground, ground z, has ceiling, ceiling z, duct shape (0 none, 1 round,
#  2 box), duct axis y, duct axis z, half width, half height] (m, world ENU)
SCENE_GEOMETRY_LEN = 9
DUCT_SHAPES = {"round": 1.0, "box": 2.0}


def pack_scene(scene) -> np.ndarray:
    """A :class:`flightcore.scenes.Scene`'s surfaces as the vector that
    :func:`scene_clearances` reads."""
    g = np.zeros(SCENE_GEOMETRY_LEN)
    if scene.ground_z_m is not None:
        g[0], g[1] = 1.0, float(scene.ground_z_m)
    if scene.ceiling_z_m is not None:
        g[2], g[3] = 1.0, float(scene.ceiling_z_m)
    d = scene.duct
    if d is not None:
        g[4] = DUCT_SHAPES[d.shape]
        g[5], g[6], g[7] = float(d.y_c_m), float(d.z_c_m), float(d.half_width_m)
        g[8] = float(d.half_height_m) if d.half_height_m is not None else 0.0
    return g


@nb.njit(cache=True)
def scene_clearances(geom, x, y, z):
    """:meth:`flightcore.scenes.Scene.clearances` (and ``Duct.clearances``)
    of the scene :func:`pack_scene` packed, the same operations in the same
    order (``min`` as Python's: the second value only where it is smaller)."""
    down = np.inf
    up = np.inf
    side = np.inf
    if geom[0] != 0.0:
        down = z - geom[1]
    if geom[2] != 0.0:
        up = geom[3] - z
    shape = geom[4]
    if shape != 0.0:
        dy = y - geom[5]
        dz = z - geom[6]
        if shape == 2.0:
            hh = geom[8]
            d_down = hh + dz
            d_up = hh - dz
            d_side = geom[7] - abs(dy)
        else:
            r = geom[7]
            if abs(dy) >= r:
                d_down = 0.0
                d_up = 0.0
                d_side = 0.0
            else:
                chord = math.sqrt(r * r - dy * dy)
                d_down = chord + dz
                d_up = chord - dz
                d_side = r - math.sqrt(dy * dy + dz * dz)
        if d_down < down:
            down = d_down
        if d_up < up:
            up = d_up
        if d_side < side:
            side = d_side
    return down, up, side


@nb.njit(cache=True)
def wall_direction_xy(geom, x, y, z, eps_m):
    """:func:`flowsim.lbm.reduced.wall_direction` on a packed scene: minus
    the central-difference gradient of the side clearance, normalised;
    (0, 0) where it vanishes."""
    two_eps = 2 * eps_m
    gx = (scene_clearances(geom, x + eps_m, y, z)[2] - scene_clearances(geom, x - eps_m, y, z)[2]) / two_eps
    gy = (scene_clearances(geom, x, y + eps_m, z)[2] - scene_clearances(geom, x, y - eps_m, z)[2]) / two_eps
    n = math.hypot(gx, gy) if (np.isfinite(gx) and np.isfinite(gy)) else 0.0
    if n > 1e-6:
        return -gx / n, -gy / n
    return 0.0, 0.0


@nb.njit(cache=True)
def interp1(x, xp, fp):
    """``np.interp(x, xp, fp)`` for one scalar, as numpy computes it: ends
    held, a node's own value on a node, ``slope * (x - xp[j]) + fp[j]``
    between (and the form from the right node where that is NaN)."""
    n = xp.shape[0]
    if np.isnan(x):
        return x
    if x < xp[0]:
        return fp[0]
    if x > xp[n - 1]:
        return fp[n - 1]
    j = 0
    while j < n - 1 and xp[j + 1] <= x:
        j += 1
    if j == n - 1 or xp[j] == x:
        return fp[j]
    slope = (fp[j + 1] - fp[j]) / (xp[j + 1] - xp[j])
    r = slope * (x - xp[j]) + fp[j]
    if np.isnan(r):
        r = slope * (x - xp[j + 1]) + fp[j + 1]
        if np.isnan(r) and fp[j] == fp[j + 1]:
            r = fp[j]
    return r


# the slots of reduced_residual_step's `par` and `out` vectors
PAR_R, PAR_FLIGHT_TAU, PAR_FLIGHT_K_VZ, PAR_V_I, PAR_TAU_U, PAR_LAT_MAX, PAR_LEN = range(7)
OUT_F, OUT_STATIC, OUT_TARGET, OUT_DYN, OUT_UNST, OUT_LAT, OUT_LEN = 0, 3, 4, 5, 6, 9, 11


@nb.njit(cache=True)
def reduced_residual_step(thrust_N, rotor_pos, vz_up_m_s, geom, dt_s, par, ax_max, eta_grid, sigma_grid, lat_grid,
                          has_lat, dyn_x, dyn_tau, dyn_gain, unsteady, normals, lag, ou, out, eta_out):
    """One tick of :meth:`flowsim.lbm.reduced.ReducedLBMResidual.step` (its
    numpy formulas, the same operations in the same order; sums left to
    right as numpy sums four numbers). Grids are :class:`PackedGrid`'s
    ``(ax_all, ax_off, ax_len, stride, vals)``; ``lag`` ((2,): static-map
    lag, thrust lag; NaN before the first tick) and ``ou`` ((3,)) are the
    model's state, updated in place; ``normals``: this tick's three
    standard normal draws (unused unless ``unsteady``). Writes the force and
    its parts into ``out`` (the ``OUT_*`` slots), each rotor's lift ratio
    into ``eta_out``."""
    n = thrust_N.shape[0]
    R = par[PAR_R]
    T = np.empty(n)
    T_sum = 0.0
    for i in range(n):
        t = thrust_N[i]
        T[i] = t if (t >= 0.0 or np.isnan(t)) else 0.0
        T_sum += T[i]
    cl = np.empty((n, 3))
    for i in range(n):
        d, u, s = scene_clearances(geom, rotor_pos[i, 0], rotor_pos[i, 1], rotor_pos[i, 2])
        cl[i, 0] = d
        cl[i, 1] = u
        cl[i, 2] = s
    q = inverse_clearances(cl, R, ax_max)
    eta = multilinear_packed(eta_grid[0], eta_grid[1], eta_grid[2], eta_grid[3], eta_grid[4], q)
    target = 0.0
    for i in range(n):
        target += (eta[i, 0] - 1.0) * T[i]
    if np.isnan(lag[0]):
        lag[0] = target
    ftau = par[PAR_FLIGHT_TAU]
    a = 1.0 - math.exp(-dt_s / ftau) if ftau > 0 else 1.0
    lag[0] += a * (target - lag[0])
    static = lag[0] + par[PAR_FLIGHT_K_VZ] * vz_up_m_s / par[PAR_V_I] * T_sum
    qh = 0.0
    for i in range(n):
        qh += q[i, 0]
    qh = qh / n
    tau = interp1(qh, dyn_x, dyn_tau)
    gain = interp1(qh, dyn_x, dyn_gain)
    if np.isnan(lag[1]):
        lag[1] = T_sum
    lag[1] += (1.0 - math.exp(-dt_s / tau)) * (T_sum - lag[1])
    dyn = gain * (T_sum - lag[1])
    fx = 0.0
    fy = 0.0
    fz = static + dyn
    lat_x = 0.0
    lat_y = 0.0
    any_wall = False
    for i in range(n):
        if np.isfinite(cl[i, 2]):
            any_wall = True
    if has_lat and any_wall:
        lat_max = par[PAR_LAT_MAX]
        ql = np.empty((n, 2))
        for i in range(n):
            ql[i, 0] = q[i, 0]
            w = cl[i, 2]
            if w > 0:
                w_inv = R / (1e-9 if 1e-9 > w else w)
            else:
                w_inv = np.inf
            if 0.0 > w_inv:
                w_inv = 0.0
            ql[i, 1] = lat_max if lat_max < w_inv else w_inv
        l = multilinear_packed(lat_grid[0], lat_grid[1], lat_grid[2], lat_grid[3], lat_grid[4], ql)
        for i in range(n):
            if l[i, 0] != 0.0 and np.isfinite(cl[i, 2]):
                k = l[i, 0] * T[i]
                dx, dy = wall_direction_xy(geom, rotor_pos[i, 0], rotor_pos[i, 1], rotor_pos[i, 2], 1e-3)
                lat_x = lat_x + k * dx
                lat_y = lat_y + k * dy
        fx += lat_x
        fy += lat_y
    ux = 0.0
    uy = 0.0
    uz = 0.0
    if unsteady:
        phi = math.exp(-dt_s / par[PAR_TAU_U])
        c = math.sqrt(1.0 - phi * phi)
        for j in range(3):
            ou[j] = phi * ou[j] + c * normals[j]
        qm = np.empty((1, 3))
        for j in range(3):
            s = 0.0
            for i in range(n):
                s += q[i, j]
            qm[0, j] = s / n
        sig = multilinear_packed(sigma_grid[0], sigma_grid[1], sigma_grid[2], sigma_grid[3], sigma_grid[4], qm)
        ux = sig[0, 0] * T_sum * ou[0]
        uy = sig[0, 1] * T_sum * ou[1]
        uz = sig[0, 2] * T_sum * ou[2]
        fx += ux
        fy += uy
        fz += uz
    out[OUT_F] = fx
    out[OUT_F + 1] = fy
    out[OUT_F + 2] = fz
    out[OUT_STATIC] = static
    out[OUT_TARGET] = target
    out[OUT_DYN] = dyn
    out[OUT_UNST] = ux
    out[OUT_UNST + 1] = uy
    out[OUT_UNST + 2] = uz
    for i in range(n):
        eta_out[i] = eta[i, 0]
    out[OUT_LAT] = lat_x
    out[OUT_LAT + 1] = lat_y


@nb.njit(cache=True)
def _ned_frd_from_enu_flu(q, R):
    """``R`` (3, 3) <- T_NED_ENU @ quat_to_rot(q) @ T_FRD_FLU, the products
    written out with the 0 and +-1 entries of the two maps multiplied in and
    summed onto +0.0, as numpy's matmul forms them (signed zeros included)."""
    E = quat_to_rot(q)  # flightcore.rotations.quat_to_rot's formulas
    A = np.array([[0.0, 1.0, 0.0], [1.0, 0.0, 0.0], [0.0, 0.0, -1.0]])  # flightcore.frames.T_NED_ENU
    B = np.array([[1.0, 0.0, 0.0], [0.0, -1.0, 0.0], [0.0, 0.0, -1.0]])  # T_FRD_FLU
    AE = np.empty((3, 3))
    for i in range(3):
        for j in range(3):
            AE[i, j] = 0.0 + A[i, 0] * E[0, j] + A[i, 1] * E[1, j] + A[i, 2] * E[2, j]
    for i in range(3):
        for j in range(3):
            R[i, j] = 0.0 + AE[i, 0] * B[0, j] + AE[i, 1] * B[1, j] + AE[i, 2] * B[2, j]


@nb.njit(cache=True)
def rot_to_quat_into(R, q_out):
    """flightcore.rotations.rot_to_quat of ``R`` into ``q_out`` (w, x, y, z;
    w >= 0), its norm a sum of squares."""
    tr = R[0, 0] + R[1, 1] + R[2, 2]
    if tr > 0:
        s = math.sqrt(tr + 1.0) * 2
        w, x, y, z = 0.25 * s, (R[2, 1] - R[1, 2]) / s, (R[0, 2] - R[2, 0]) / s, (R[1, 0] - R[0, 1]) / s
    elif R[0, 0] > R[1, 1] and R[0, 0] > R[2, 2]:
        s = math.sqrt(1.0 + R[0, 0] - R[1, 1] - R[2, 2]) * 2
        w, x, y, z = (R[2, 1] - R[1, 2]) / s, 0.25 * s, (R[0, 1] + R[1, 0]) / s, (R[0, 2] + R[2, 0]) / s
    elif R[1, 1] > R[2, 2]:
        s = math.sqrt(1.0 + R[1, 1] - R[0, 0] - R[2, 2]) * 2
        w, x, y, z = (R[0, 2] - R[2, 0]) / s, (R[0, 1] + R[1, 0]) / s, 0.25 * s, (R[1, 2] + R[2, 1]) / s
    else:
        s = math.sqrt(1.0 + R[2, 2] - R[0, 0] - R[1, 1]) * 2
        w, x, y, z = (R[1, 0] - R[0, 1]) / s, (R[0, 2] + R[2, 0]) / s, (R[1, 2] + R[2, 1]) / s, 0.25 * s
    if w < 0:
        w, x, y, z = -w, -x, -y, -z
    n = math.sqrt(w * w + x * x + y * y + z * z)
    q_out[0] = w / n
    q_out[1] = x / n
    q_out[2] = y / n
    q_out[3] = z / n


@nb.njit(cache=True)
def ned_frd_attitude(q_enu_flu, q_sp_enu_flu, R_ned_frd, q_ned_frd, euler_ned_frd, q_sp_ned_frd):
    """The NED/FRD views of one snapshot's attitude that flowsim's MAVLink
    streams send (:class:`flowsim.px4.streams.Telemetry`): the rotation
    matrix, its quaternion, roll/pitch/yaw (aerospace ZYX) and the attitude
    setpoint's quaternion, written into the four output arrays. The same
    operations as :mod:`flightcore.frames`, but for the quaternions' norms
    (sums of squares; numpy's go through BLAS): equal to the last bit or one
    unit in it."""
    _ned_frd_from_enu_flu(q_enu_flu, R_ned_frd)
    rot_to_quat_into(R_ned_frd, q_ned_frd)
    r20 = R_ned_frd[2, 0]
    r20 = r20 if r20 < 1.0 else 1.0  # Python's max(-1.0, min(1.0, r20))
    r20 = r20 if r20 > -1.0 else -1.0
    euler_ned_frd[0] = math.atan2(R_ned_frd[2, 1], R_ned_frd[2, 2])
    euler_ned_frd[1] = -math.asin(r20)
    euler_ned_frd[2] = math.atan2(R_ned_frd[1, 0], R_ned_frd[0, 0])
    Rs = np.empty((3, 3))
    _ned_frd_from_enu_flu(q_sp_enu_flu, Rs)
    rot_to_quat_into(Rs, q_sp_ned_frd)
