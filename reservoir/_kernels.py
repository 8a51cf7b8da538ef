"""Numba kernels behind :mod:`reservoir.prc`, :mod:`reservoir.esn` and :mod:`reservoir.ridge`.

Each kernel advances a reservoir by one control sample (one delay period) in
place, on preallocated arrays, so that the Python side of ``step()`` is a
single call. Kernels return an int status: 0 on success, 1 when the input
sample holds NaN or inf (the state is then left untouched).

All kernels are compiled with ``cache=True``: the first import in a fresh
environment compiles them (a few seconds), later imports load the cache.
"""
from __future__ import annotations

import math

import numpy as np
from numba import njit

# ---------------------------------------------------------------- parameters
# Indices into the float64 parameter vector of the laser kernel (P_*), so the
# kernel takes one array instead of a dozen scalars (each argument costs
# dispatch time on every call).
P_ALPHA = 0  # linewidth enhancement factor (1)
P_GN = 1  # differential gain g_n (1/s)
P_N0 = 2  # carrier number at transparency (1)
P_S = 3  # gain compression s (1)
P_INV_TAU_S = 4  # 1/carrier lifetime (1/s)
P_INV_TAU_P = 5  # 1/photon lifetime (1/s)
P_J_Q = 6  # pump rate J/q (1/s)
P_EREF = 7  # field amplitude of the free-running slave, sqrt(photons)
P_MU = 8  # modulation depth of the master lasers (1)
P_DT = 9  # integration step (s)
P_NOISE = 10  # spontaneous-emission coefficient beta_sp (1); 0: no noise
P_SUB = 11  # integration steps per virtual node (theta / dt), as a float
P_PREF = 12  # intensity that normalises the features (photons)
P_CLIP = 13  # scaled inputs are clipped to [-clip, clip]
P_SCHEME = 14  # 0: Heun (2 stages), 1: RK4 (4 stages, quadratic interpolation at midpoints)
P_WDM = 15  # 0: the channels summed into one coherent field; 1: each on its own carrier (WDM)
N_LASER_PARAMS = 16

# Per-layer laser parameters: row l of an (n_layers, N_LAYER_PARAMS) array.
Y_KFR = 0  # feedback rate times cos(phase): kappa_fb cos(phi) (1/s), kappa_fb = field ratio / tau_in
Y_KFI = 1  # kappa_fb sin(phi) (1/s)
Y_KINJ = 2  # injection rate kappa_inj = field ratio / tau_in (1/s): the masters' into layer 0,
#            layer l - 1's into layer l
Y_DELAY = 3  # the layer's delay in integration steps, as a float (at most the history's D)
N_LAYER_PARAMS = 4

# Map kernel parameters, per layer: row l of an (n_layers, N_MAP_PARAMS) array.
M_A1 = 0  # node-time IIR: weight of x_{i-1}(n) (the node before on the ring)
M_A2 = 1  # weight of x_{i-2}(n)
M_B1 = 2  # weight of F(v_{i-1}) (F(v_i) has weight 1)
M_B2 = 3  # weight of F(v_{i-2})
M_ETA = 4  # delayed feedback: weight of the node's own x_i(n-1) in v_i
M_CARRY = 5  # slow (carrier) memory: weight of x_i(n-2) in v_i
M_GAIN = 6  # weight of the drive d_i(n) in v_i
M_BIAS = 7  # offset of v_i
M_C0 = 8  # F(v) = C0 + C1 v + C2 v^2 + C3 v^3, clamped to [-FMAX, FMAX]
M_C1 = 9
M_C2 = 10
M_C3 = 11
M_FMAX = 12
M_MU = 13  # modulation depth of the master lasers (layer 0 row only)
M_CLIP = 14  # scaled inputs clipped to [-clip, clip] (layer 0 row only)
M_XMAX = 15  # node values clamped to [0, XMAX] (intensities)
N_MAP_PARAMS = 16


@njit(cache=True, nogil=True)
def _scaled_drive(u, lo, inv_half, masks, mu, clip, drive):
    """Master-laser amplitudes per virtual node, relative to the mean.

    ``u`` (n_inputs,) raw sample; scaled per channel to [-1, 1] by
    ``(u - lo) * inv_half - 1`` and clipped; each channel c is modulated with
    its own mask ``masks[c]`` (WDM) and the channels are summed:
    ``drive[i] = 1 + mu * sum_c masks[c, i] * u_c / n_inputs``.
    Returns 1 on a non-finite input, else 0.
    """
    n_in = u.shape[0]
    n = drive.shape[0]
    for i in range(n):
        drive[i] = 0.0
    for c in range(n_in):
        v = u[c]
        if not (v - v == 0.0):  # NaN or inf
            return 1
        x = (v - lo[c]) * inv_half[c] - 1.0
        if x > clip:
            x = clip
        elif x < -clip:
            x = -clip
        for i in range(n):
            drive[i] += masks[c, i] * x
    g = mu / n_in
    for i in range(n):
        drive[i] = 1.0 + g * drive[i]
    return 0


@njit(cache=True, nogil=True)
def _wdm_drive(u, lo, inv_half, masks, mu, clip, wd):
    """Per-channel master amplitudes ``wd[c, i] = (1 + mu masks[c, i] u_c) / sqrt(n_in)``
    (the injected power split equally between the carriers; u_c scaled and
    clipped as in :func:`_scaled_drive`); 1 on a non-finite input."""
    n_in = u.shape[0]
    n = wd.shape[1]
    for c in range(n_in):
        v = u[c]
        if not (v - v == 0.0):
            return 1
    g = 1.0 / math.sqrt(n_in)
    for c in range(n_in):
        x = (u[c] - lo[c]) * inv_half[c] - 1.0
        if x > clip:
            x = clip
        elif x < -clip:
            x = -clip
        for i in range(n):
            wd[c, i] = g * (1.0 + mu * masks[c, i] * x)
    return 0


@njit(cache=True, nogil=True, inline="always", fastmath={"contract", "arcp"})
def _lk_rhs(er, ei, nc, fbr, fbi, ir, ii, alpha, gn, n0, s, its, itp, jq):
    """Lang–Kobayashi right-hand side; (fbr, fbi), (ir, ii) already scaled by their rates."""
    pw = er * er + ei * ei
    g = gn * (nc - n0) / (1.0 + s * pw)
    h = 0.5 * (g - itp)
    return (h * (er - alpha * ei) + fbr + ir, h * (ei + alpha * er) + fbi + ii, jq - nc * its - g * pw)


@njit(cache=True, nogil=True, fastmath={"contract", "arcp"})
def laser_step(u, lo, inv_half, masks, p, lay, tre, tim, carriers, noise, drive, wd, trig, out):
    """Integrate the cascade of Lang–Kobayashi slave lasers over one delay period.

    Shapes: ``lay`` (L, N_LAYER_PARAMS) each layer's feedback, injection and
    delay (``Y_*``); ``tre``, ``tim`` (L, D + K + 1) field history per layer
    (real and imaginary parts, sqrt(photons)): columns 0..D are the last D+1
    grid points (the delay lines; layer l reads ``lay[l, Y_DELAY]`` <= D
    steps back), columns D+1..D+K receive this period; ``carriers`` (L,)
    carrier numbers; ``noise`` (L, K, 2) standard normals (unused when
    ``p[P_NOISE] == 0``); ``drive`` (n_nodes,) scratch; ``out`` (L * n_nodes,)
    receives the node intensities |E|^2 / P_ref sampled at the end of each
    node's time slot.

    Heun's method (explicit trapezoid) with step dt on the grid: the delayed
    feedback E(t - tau) and the upstream layer's field are grid values, so no
    interpolation is needed. Layer 0 is injected by the modulated masters,
    layer l > 0 by the field of layer l - 1 (unidirectional injection
    locking, no propagation delay).

    Masters: with ``p[P_WDM] == 0`` one coherent field whose amplitude
    carries the sum of the masked channels (``drive``); with 1, channel c
    rides its own carrier detuned by Δω_c from the slave, the injected field
    ``Σ_c (E_ref / sqrt(n_in)) (1 + μ m_c,i u_c) e^{−iΔω_c t}``: ``wd`` (n_in, n_nodes)
    receives the amplitudes, ``trig`` (4, n_in, K + 1) holds cos and −sin of
    Δω_c t at the grid points (rows 0, 1) and at the midpoints (rows 2, 3).
    The detunings are whole multiples of the clock rate, so the phases
    repeat every sample.
    """
    n_nodes = masks.shape[1]
    wdm = p[P_WDM] != 0.0
    wmr = 0.0
    wmi = 0.0
    if wdm:
        if _wdm_drive(u, lo, inv_half, masks, p[P_MU], p[P_CLIP], wd):
            return 1
    elif _scaled_drive(u, lo, inv_half, masks, p[P_MU], p[P_CLIP], drive):
        return 1
    L = tre.shape[0]
    sub = int(p[P_SUB])
    K = n_nodes * sub
    D = tre.shape[1] - K - 1
    alpha = p[P_ALPHA]
    gn = p[P_GN]
    n0 = p[P_N0]
    s = p[P_S]
    its = p[P_INV_TAU_S]
    itp = p[P_INV_TAU_P]
    jq = p[P_J_Q]
    eref = p[P_EREF]
    dt = p[P_DT]
    hdt = 0.5 * dt
    beta = p[P_NOISE]
    inv_pref = 1.0 / p[P_PREF]
    scheme = int(p[P_SCHEME])
    # Skewed wavefront: layer l runs one grid step behind layer l - 1, so the
    # L layers' (latency-bound) dependency chains are independent within one
    # iteration and the CPU overlaps them.
    for it in range(K + L - 1):
        for l in range(L):
            k = it - l
            if k < 0 or k >= K:
                continue
            j = D + k
            kfr = lay[l, Y_KFR]
            kfi = lay[l, Y_KFI]
            kinj = lay[l, Y_KINJ]
            dl = int(lay[l, Y_DELAY])
            nc = carriers[l]
            er = tre[l, j]
            ei = tim[l, j]
            # delayed feedback at t_k and t_k+1 (complex multiply by e^{i phi})
            fr0 = tre[l, j - dl]
            fi0 = tim[l, j - dl]
            fr1 = tre[l, j + 1 - dl]
            fi1 = tim[l, j + 1 - dl]
            bfr0 = kfr * fr0 - kfi * fi0
            bfi0 = kfr * fi0 + kfi * fr0
            bfr1 = kfr * fr1 - kfi * fi1
            bfi1 = kfr * fi1 + kfi * fr1
            if l == 0 and wdm:
                i = k // sub
                ir0 = 0.0
                ii0 = 0.0
                ir1 = 0.0
                ii1 = 0.0
                wmr = 0.0
                wmi = 0.0
                for c in range(wd.shape[0]):
                    a = kinj * eref * wd[c, i]
                    ir0 += a * trig[0, c, k]
                    ii0 += a * trig[1, c, k]
                    ir1 += a * trig[0, c, k + 1]
                    ii1 += a * trig[1, c, k + 1]
                    wmr += a * trig[2, c, k]
                    wmi += a * trig[3, c, k]
            elif l == 0:
                a = kinj * eref * drive[k // sub]
                ir0 = a
                ii0 = 0.0
                ir1 = a
                ii1 = 0.0
            else:
                ir0 = kinj * tre[l - 1, j]
                ii0 = kinj * tim[l - 1, j]
                ir1 = kinj * tre[l - 1, j + 1]
                ii1 = kinj * tim[l - 1, j + 1]
            if scheme == 0:
                d0r, d0i, d0n = _lk_rhs(er, ei, nc, bfr0, bfi0, ir0, ii0, alpha, gn, n0, s, its, itp, jq)
                d1r, d1i, d1n = _lk_rhs(er + dt * d0r, ei + dt * d0i, nc + dt * d0n,
                                        bfr1, bfi1, ir1, ii1, alpha, gn, n0, s, its, itp, jq)
                er = er + hdt * (d0r + d1r)
                ei = ei + hdt * (d0i + d1i)
                nc = nc + hdt * (d0n + d1n)
            else:
                # midpoint values: the (weak) delayed feedback linearly, the
                # upstream field by quadratic interpolation through grid points
                # k-1, k, k+1
                bmr = 0.5 * (bfr0 + bfr1)
                bmi = 0.5 * (bfi0 + bfi1)
                if l == 0 and wdm:
                    imr = wmr
                    imi = wmi
                elif l == 0:
                    imr = ir0
                    imi = 0.0
                else:
                    imr = kinj * (-tre[l - 1, j - 1] + 6.0 * tre[l - 1, j] + 3.0 * tre[l - 1, j + 1]) * 0.125
                    imi = kinj * (-tim[l - 1, j - 1] + 6.0 * tim[l - 1, j] + 3.0 * tim[l - 1, j + 1]) * 0.125
                d0r, d0i, d0n = _lk_rhs(er, ei, nc, bfr0, bfi0, ir0, ii0, alpha, gn, n0, s, its, itp, jq)
                d1r, d1i, d1n = _lk_rhs(er + hdt * d0r, ei + hdt * d0i, nc + hdt * d0n,
                                        bmr, bmi, imr, imi, alpha, gn, n0, s, its, itp, jq)
                d2r, d2i, d2n = _lk_rhs(er + hdt * d1r, ei + hdt * d1i, nc + hdt * d1n,
                                        bmr, bmi, imr, imi, alpha, gn, n0, s, its, itp, jq)
                d3r, d3i, d3n = _lk_rhs(er + dt * d2r, ei + dt * d2i, nc + dt * d2n,
                                        bfr1, bfi1, ir1, ii1, alpha, gn, n0, s, its, itp, jq)
                sx = dt / 6.0
                er = er + sx * (d0r + 2.0 * (d1r + d2r) + d3r)
                ei = ei + sx * (d0i + 2.0 * (d1i + d2i) + d3i)
                nc = nc + sx * (d0n + 2.0 * (d1n + d2n) + d3n)
            if beta > 0.0:
                # spontaneous emission, <|dE|^2> = 2 beta_sp N / tau_s dt
                amp = math.sqrt(beta * max(nc, 0.0) * its * dt)
                er += amp * noise[l, k, 0]
                ei += amp * noise[l, k, 1]
            tre[l, j + 1] = er
            tim[l, j + 1] = ei
            carriers[l] = nc
    for l in range(L):
        base = l * n_nodes
        for i in range(n_nodes):
            jj = D + (i + 1) * sub
            out[base + i] = (tre[l, jj] * tre[l, jj] + tim[l, jj] * tim[l, jj]) * inv_pref
        # slide the delay line: the last D + 1 points become the history
        for jj in range(D + 1):
            tre[l, jj] = tre[l, jj + K]
            tim[l, jj] = tim[l, jj + K]
    return 0


@njit(cache=True, nogil=True)
def laser_run_packed(U, blob, noise, out):
    """``laser_step`` over every row of ``U`` (T, n_inputs); ``out`` (T, n_feat).

    ``noise`` is (T, L, K, 2) here (or (1, 1, 1, 2) when noise is off).
    Returns the index + 1 of the first non-finite row (0 when all are fine).
    """
    lo, ih, masks, p, lay, tre, tim, car, drive, wd, trig = _laser_views(blob)
    for t in range(U.shape[0]):
        nz = noise[t] if noise.shape[0] == U.shape[0] else noise[0]
        if laser_step(U[t], lo, ih, masks, p, lay, tre, tim, car, nz, drive, wd, trig, out[t]):
            return t + 1
    return 0


# inline="always", and every caller compiled with the same contraction: each
# caller compiles the map in its own module, so that a fresh compile and a
# load from numba's cache give the same features to the bit. Called as a
# separate function, the callers' features differed by rounding between the
# two (a first flight after an install against every later one).
@njit(cache=True, nogil=True, fastmath={"contract"}, inline="always")
def map_step(u, lo, inv_half, masks, mp, x, aux, drive, out):
    """Reduced delay map of the same cascade, one sample.

    ``x`` (L, N) node values of the previous sample (overwritten with the new
    ones); ``aux`` (L, N + 2): columns 0..N-1 the node values two samples
    back, N and N+1 the nonlinearity's last two outputs of the previous
    sample (ring closure). ``mp`` (L, N_MAP_PARAMS). Per layer, nodes are
    updated in time order along the ring (a Hammerstein model: static
    nonlinearity, then a second-order filter along node time):

        v_i    = GAIN d_i(n) + ETA x_i(n-1) + CARRY x_i(n-2) + BIAS
        f_i    = F(v_i)
        x_i(n) = A1 x_{i-1}(n) + A2 x_{i-2}(n) + f_i + B1 f_{i-1} + B2 f_{i-2}

    with indices below 0 wrapping into the previous sample (the delay ring),
    ``d_i`` the master drive (layer 0) or ``sqrt(x_i)`` of the layer above
    (the upstream laser's field amplitude), F a cubic clamped to
    [-FMAX, FMAX], x clamped to [0, XMAX]. ``out`` (L * N,) gets the new x.
    """
    L = x.shape[0]
    n = x.shape[1]
    if _scaled_drive(u, lo, inv_half, masks, mp[0, M_MU], mp[0, M_CLIP], drive):
        return 1
    for l in range(L):
        a1 = mp[l, M_A1]
        a2 = mp[l, M_A2]
        b1 = mp[l, M_B1]
        b2 = mp[l, M_B2]
        eta = mp[l, M_ETA]
        carry = mp[l, M_CARRY]
        gain = mp[l, M_GAIN]
        bias = mp[l, M_BIAS]
        c0 = mp[l, M_C0]
        c1 = mp[l, M_C1]
        c2 = mp[l, M_C2]
        c3 = mp[l, M_C3]
        fmax = mp[l, M_FMAX]
        xmax = mp[l, M_XMAX]
        xl = x[l]
        al = aux[l]
        ol = out[l * n : (l + 1) * n]
        # F(v_i) of every node first, into the layer's output row: it reads
        # nothing of this sample's ring, so the loop runs on SIMD lanes
        # (a fifth off the step against one fused loop; the values agree with
        # it to rounding, 1.6e-13, where FMA contraction differs)
        if l == 0:
            for i in range(n):
                v = gain * drive[i] + eta * xl[i] + carry * al[i] + bias
                f = c0 + v * (c1 + v * (c2 + v * c3))
                ol[i] = -fmax if f < -fmax else (fmax if f > fmax else f)
        else:
            up = out[(l - 1) * n : l * n]
            for i in range(n):
                d = up[i]
                v = gain * (math.sqrt(d) if d > 0.0 else 0.0) + eta * xl[i] + carry * al[i] + bias
                f = c0 + v * (c1 + v * (c2 + v * c3))
                ol[i] = -fmax if f < -fmax else (fmax if f > fmax else f)
        # then the filter along node time, which waits for the node before
        xm1 = xl[n - 1]
        xm2 = xl[n - 2] if n > 1 else al[0]
        fm1 = al[n + 1]
        fm2 = al[n]
        for i in range(n):
            f = ol[i]
            # only the last term waits for the previous node: keep the
            # loop-carried dependency one multiply-add long
            new = (f + b1 * fm1 + b2 * fm2 + a2 * xm2) + a1 * xm1
            if new < 0.0:
                new = 0.0
            elif new > xmax:
                new = xmax
            al[i] = xl[i]
            xl[i] = new
            ol[i] = new
            xm2 = xm1
            xm1 = new
            fm2 = fm1
            fm1 = f
        al[n] = fm2
        al[n + 1] = fm1
    return 0


@njit(cache=True, nogil=True, fastmath={"contract"})
def map_run(U, lo, inv_half, masks, mp, x, aux, drive, out):
    for t in range(U.shape[0]):
        if map_step(U[t], lo, inv_half, masks, mp, x, aux, drive, out[t]):
            return t + 1
    return 0


@njit(cache=True, nogil=True)
def esn_step(u, lo, inv_half, win, bias, indptr, indices, data, leak, x, pre, out):
    """Leaky echo-state update with a CSR recurrent matrix, one sample.

    ``x_new = (1 - leak) x + leak tanh(W x + W_in u_scaled + bias)``; ``u`` is
    scaled per channel to [-1, 1] (unclipped); ``pre`` (n,) scratch; ``out``
    (n,) receives the new state (also written into ``x``).
    """
    n = x.shape[0]
    n_in = u.shape[0]
    for i in range(n):
        pre[i] = bias[i]
    for c in range(n_in):
        v = u[c]
        if not (v - v == 0.0):
            return 1
        us = (v - lo[c]) * inv_half[c] - 1.0
        for i in range(n):
            pre[i] += win[i, c] * us
    for i in range(n):
        acc = pre[i]
        for k in range(indptr[i], indptr[i + 1]):
            acc += data[k] * x[indices[k]]
        pre[i] = acc
    for i in range(n):
        v = (1.0 - leak) * x[i] + leak * math.tanh(pre[i])
        x[i] = v
        out[i] = v
    return 0


@njit(cache=True, nogil=True)
def esn_run(U, lo, inv_half, win, bias, indptr, indices, data, leak, x, pre, out):
    for t in range(U.shape[0]):
        if esn_step(U[t], lo, inv_half, win, bias, indptr, indices, data, leak, x, pre, out[t]):
            return t + 1
    return 0


@njit(cache=True, nogil=True)
def syr_update(sxx, sx, sxy, sy, syy, X, Y, shift, yshift, w):
    """Add ``w`` times the rows of X (T, n) and Y (T, k) to the statistics.

    Rows are shifted by ``shift`` / ``yshift`` first (better conditioning);
    ``sxx`` (n, n) receives only its upper triangle (the solver reads only
    that). Returns 1 if a value is NaN or inf (statistics then partly
    updated: the caller checks first), else 0.
    """
    T, n = X.shape
    k = Y.shape[1]
    xs = np.empty(n)
    for t in range(T):
        for i in range(n):
            xs[i] = X[t, i] - shift[i]
        for i in range(n):
            xi = w * xs[i]
            sx[i] += xi
            row = sxx[i]
            for j in range(i, n):
                row[j] += xi * xs[j]
            for c in range(k):
                sxy[i, c] += xi * (Y[t, c] - yshift[c])
        for c in range(k):
            yc = Y[t, c] - yshift[c]
            sy[c] += w * yc
            syy[c] += w * yc * yc
    return 0


@njit(cache=True, nogil=True)
def centred_upper(sxx, sx, sxy, sy, n, alpha, A, B):
    """Upper triangle of ``A = S_xx - sx sx^T / n + alpha I`` and ``B = S_xy - sx sy^T / n``."""
    m = sxx.shape[0]
    k = sxy.shape[1]
    inv = 1.0 / n
    for i in range(m):
        si = sx[i] * inv
        for j in range(i, m):
            A[i, j] = sxx[i, j] - si * sx[j]
        A[i, i] += alpha
        for c in range(k):
            B[i, c] = sxy[i, c] - si * sy[c]
    return 0


# ------------------------------------------------------------------ packed calls
# Numba's dispatcher unboxes every array argument on every call (a few
# hundred ns each), which dominates a 200-node map step. The packed kernels
# take one float64 "blob" holding the scaling, masks, parameters and state
# (the Python side keeps numpy views into it) plus the input and output.
# Blob header (floats): [n_in, L, N, lo, ih, masks, mp, x, aux, drive] with
# the last seven the offsets of those arrays.
HDR = 10


@njit(cache=True, nogil=True, inline="always")
def _map_views(blob):
    n_in = int(blob[0])
    L = int(blob[1])
    n = int(blob[2])
    o = blob
    lo = o[int(o[3]) : int(o[3]) + n_in]
    ih = o[int(o[4]) : int(o[4]) + n_in]
    masks = o[int(o[5]) : int(o[5]) + n_in * n].reshape((n_in, n))
    mp = o[int(o[6]) : int(o[6]) + L * N_MAP_PARAMS].reshape((L, N_MAP_PARAMS))
    x = o[int(o[7]) : int(o[7]) + L * n].reshape((L, n))
    aux = o[int(o[8]) : int(o[8]) + L * (n + 2)].reshape((L, n + 2))
    drive = o[int(o[9]) : int(o[9]) + n]
    return lo, ih, masks, mp, x, aux, drive


@njit(cache=True, nogil=True, fastmath={"contract"})
def map_step_packed(u, blob, out):
    lo, ih, masks, mp, x, aux, drive = _map_views(blob)
    return map_step(u, lo, ih, masks, mp, x, aux, drive, out)


@njit(cache=True, nogil=True, fastmath={"contract"})
def map_step_readout_packed(u, blob, out, w, b):
    """map_step then the readout ``w @ out + b``; NaN on a bad input (state untouched)."""
    lo, ih, masks, mp, x, aux, drive = _map_views(blob)
    if map_step(u, lo, ih, masks, mp, x, aux, drive, out):
        return np.nan
    acc = b
    for i in range(out.shape[0]):
        acc += w[i] * out[i]
    return acc


# Laser blob header (floats): [n_in, L, N, width, lo, ih, masks, p, lay, tre,
# tim, carriers, drive, wd, trig], the last eleven the offsets of those arrays
# (wd and trig are empty without WDM).
LHDR = 15


@njit(cache=True, nogil=True, inline="always")
def _laser_views(blob):
    n_in = int(blob[0])
    L = int(blob[1])
    n = int(blob[2])
    w = int(blob[3])
    o = blob
    lo = o[int(o[4]) : int(o[4]) + n_in]
    ih = o[int(o[5]) : int(o[5]) + n_in]
    masks = o[int(o[6]) : int(o[6]) + n_in * n].reshape((n_in, n))
    p = o[int(o[7]) : int(o[7]) + N_LASER_PARAMS]
    lay = o[int(o[8]) : int(o[8]) + L * N_LAYER_PARAMS].reshape((L, N_LAYER_PARAMS))
    tre = o[int(o[9]) : int(o[9]) + L * w].reshape((L, w))
    tim = o[int(o[10]) : int(o[10]) + L * w].reshape((L, w))
    car = o[int(o[11]) : int(o[11]) + L]
    drive = o[int(o[12]) : int(o[12]) + n]
    nw = n_in if p[P_WDM] != 0.0 else 0
    wd = o[int(o[13]) : int(o[13]) + nw * n].reshape((nw, n))
    kk = n * int(p[P_SUB]) + 1 if nw else 0
    trig = o[int(o[14]) : int(o[14]) + 4 * nw * kk].reshape((4, nw, kk))
    return lo, ih, masks, p, lay, tre, tim, car, drive, wd, trig


@njit(cache=True, nogil=True)
def laser_step_packed(u, blob, noise, out):
    """:func:`laser_step` on the arrays packed in ``blob`` (one dispatch of 4 arguments)."""
    lo, ih, masks, p, lay, tre, tim, car, drive, wd, trig = _laser_views(blob)
    return laser_step(u, lo, ih, masks, p, lay, tre, tim, car, noise, drive, wd, trig, out)


# ------------------------------------------------------------------ GCV
@njit(cache=True, nogil=True)
def _apply_reflectors(a, tau, q, transpose):
    """``q`` (n, k) in place: ``Q^T q`` (``transpose``) or ``Q q``, with Q
    from LAPACK ``dsytrd`` (lower): H(0) H(1) ... H(n-2), H(i) = I - tau_i
    v v^T, v = [0..0, 1, a[i+2:, i]]."""
    n, k = q.shape
    for step in range(n - 1):
        i = step if transpose else n - 2 - step
        t = tau[i]
        if t == 0.0:
            continue
        for c in range(k):
            s = q[i + 1, c]
            for j in range(i + 2, n):
                s += a[j, i] * q[j, c]
            s *= t
            q[i + 1, c] -= s
            for j in range(i + 2, n):
                q[j, c] -= s * a[j, i]


@njit(cache=True, nogil=True)
def _ldl_tridiag(d, e, al, dd, inv, ll):
    """LDL^T of T + alpha I (T: diagonal d, subdiagonal e): pivots dd, their
    reciprocals inv, multipliers ll (ll[i] below the diagonal of row i)."""
    n = d.shape[0]
    dd[0] = d[0] + al
    inv[0] = 1.0 / dd[0]
    for i in range(1, n):
        ll[i] = e[i - 1] * inv[i - 1]
        dd[i] = d[i] + al - ll[i] * e[i - 1]
        inv[i] = 1.0 / dd[i]


@njit(cache=True, nogil=True)
def _solve_ldl(q, c, inv, ll, v):
    """v = (T + alpha I)^{-1} q[:, c] from :func:`_ldl_tridiag`'s factors."""
    n = v.shape[0]
    v[0] = q[0, c]
    for i in range(1, n):
        v[i] = q[i, c] - ll[i] * v[i - 1]
    for i in range(n):
        v[i] *= inv[i]
    for i in range(n - 2, -1, -1):
        v[i] -= ll[i + 1] * v[i + 1]


@njit(cache=True, nogil=True)
def gcv_solve_tridiag(a, tau, d, e, B, cyy, grid, n_seen, dof_offset, scores, W):
    """Generalised cross-validation over the penalties of ``grid``, and the
    weights at the best one, from one tridiagonal reduction.

    ``a``, ``tau``, ``d``, ``e``: LAPACK ``dsytrd`` (lower) of the centred
    Gram matrix C = Q T Q^T (reflectors below the subdiagonal of ``a``, T with
    diagonal ``d`` and subdiagonal ``e``); ``B`` (n, k) the centred X^T y,
    ``cyy`` (k,) the centred y^T y; ``n_seen`` the (weighted) sample count,
    ``dof_offset`` 1 for a fitted intercept, else 0. For each alpha, with
    q = Q^T B and v = (T + alpha I)^{-1} q (one O(n) LDL^T solve), the
    residual is ``cyy - 2 v.q + v.T v`` (the eigen-basis formula
    ``cyy - sum (lam + 2 alpha) z^2 / (lam + alpha)^2`` without the
    eigenvectors), the degrees of freedom ``n - alpha tr (T + alpha I)^{-1}
    + dof_offset`` (the trace from the twisted factorisation: with the
    pivots p_i of the top-down and r_i of the bottom-up LDL^T, the i-th
    diagonal element of the inverse is 1 / (p_i + r_i - T_ii - alpha)), the
    score ``RSS n_seen / (n_seen - dof)^2`` (the residuals summed over the
    k targets, each floored at 0; inf where dof >= n_seen) into ``scores``.
    ``W`` (n, k) receives ``Q v`` at the least score (the first grid point
    when none is finite), the ridge weights there without another
    factorisation. Returns that grid index.
    """
    n, k = B.shape
    q = B.copy()
    _apply_reflectors(a, tau, q, True)
    dd = np.empty(n)
    inv = np.empty(n)
    ll = np.empty(n)
    rr = np.empty(n)
    v = np.empty(n)
    best = np.inf
    best_g = 0
    for g in range(grid.shape[0]):
        al = grid[g]
        _ldl_tridiag(d, e, al, dd, inv, ll)
        rr[n - 1] = d[n - 1] + al
        for i in range(n - 2, -1, -1):
            rr[i] = d[i] + al - e[i] * e[i] / rr[i + 1]
        tr = 0.0
        for i in range(n):
            tr += 1.0 / (dd[i] + rr[i] - d[i] - al)
        dof = n - al * tr + dof_offset
        if not dof < n_seen:
            scores[g] = np.inf
            continue
        rss = 0.0
        for c in range(k):
            _solve_ldl(q, c, inv, ll, v)
            vq = 0.0
            vtv = 0.0
            for i in range(n):
                tv = d[i] * v[i]
                if i > 0:
                    tv += e[i - 1] * v[i - 1]
                if i < n - 1:
                    tv += e[i] * v[i + 1]
                vq += v[i] * q[i, c]
                vtv += v[i] * tv
            r = cyy[c] - 2.0 * vq + vtv
            if r > 0.0:
                rss += r
        score = rss * n_seen / (n_seen - dof) ** 2
        scores[g] = score
        if score < best:
            best = score
            best_g = g
    _ldl_tridiag(d, e, grid[best_g], dd, inv, ll)
    for c in range(k):
        _solve_ldl(q, c, inv, ll, v)
        for i in range(n):
            W[i, c] = v[i]
    _apply_reflectors(a, tau, W, False)
    return best_g


# ------------------------------------------------------------------ RLS
@njit(cache=True, nogil=True)
def rls_update(P, w, r, y, lam, trace_max, Px):
    """One step of exponentially weighted recursive least squares, in place.

    ``w`` (n + 1,): the readout's weights on the features ``r`` (n,), then its
    intercept; ``P`` (n + 1, n + 1) the inverse of the weighted moment
    matrix of ``[r, 1]``; ``y`` the target paired with ``r``; ``lam`` the
    forgetting factor per sample; ``Px`` (n + 1,) scratch. With
    ``trace_max > 0`` the forgetting is skipped (``lam`` taken as 1) on a
    step that would leave the trace of P above it: directions the inputs no
    longer excite (a long hover) would otherwise grow as lam^-k. Returns 1,
    touching nothing, when the error or the gain's denominator is not finite
    and positive, else 0.
    """
    n = r.shape[0]
    e = y - w[n]
    for i in range(n):
        e -= w[i] * r[i]
    # Px = P [r, 1]; den = lam + [r, 1] . Px
    for i in range(n + 1):
        s = P[i, n]
        for j in range(n):
            s += P[i, j] * r[j]
        Px[i] = s
    den = lam + Px[n]
    for i in range(n):
        den += r[i] * Px[i]
    if not (den > 0.0 and den - den == 0.0 and e - e == 0.0):
        return 1
    c = 1.0 / den
    inv = 1.0 / lam
    if trace_max > 0.0:
        tr = 0.0
        for i in range(n + 1):
            tr += P[i, i] - Px[i] * Px[i] * c
        if tr * inv > trace_max:
            inv = 1.0
    g = e * c
    for i in range(n + 1):
        w[i] += Px[i] * g
    for i in range(n + 1):
        a = Px[i] * c
        for j in range(n + 1):
            P[i, j] = (P[i, j] - a * Px[j]) * inv
    return 0
