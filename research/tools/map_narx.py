#!/usr/bin/env python
"""How close a richer reduced map could follow the laser: a NARX surrogate per layer (issue 29).

    python -m research.tools.map_narx [--points=-5:-30,-10:-30] [--phase-check] [--json]

The map that flies (:data:`reservoir.prc.CALIBRATED_MAP`) has ten fitted
numbers per layer and follows the laser's node intensities within a
held-out NRMSE of 0.17 / 0.26 / 0.34 / 0.53 (layers 1-4) at the paper's
point. This study asks how much of that gap is the map's form. Each layer's
node intensity ``x_i(n)`` is fitted, by ridge least squares and linear in
its 58 weights, to

- the drive of this node and the 6 before it, ``d_i(n) .. d_{i-6}(n)`` (the
  master drive for layer 1, the square root of the layer above's intensity
  for the others; node lags wrap into the previous sample as the ring does),
- the intensities of the 6 nodes before it, ``x_{i-1}(n) .. x_{i-6}(n)``,
- the same node and its two neighbours each side one sample before,
  ``x_{i-2..i+2}(n-1)`` (the delay loop),
- all products of two of ``d_i .. d_{i-3}``, ``x_{i-1} .. x_{i-3}``,
  ``x_i(n-1)``, and the cubes of ``d_i .. d_{i-2}``

on 1500 uniform random samples of the laser; each layer is fitted driven by
the fitted layer above it (its own free run, not the laser's), then once
more with the regressors from its own free run stacked under the laser's
(one DAgger step). The check is what :mod:`reservoir.calibration` measures:
the surrogate free-running from rest on 600 fresh samples against the
laser, per layer, NRMSE of the node states (the first 50 samples left out).

Found at the commit that added this file (4 x 50 nodes, 3 inputs, seed 0):

    point (inj/fb dB)  free-running NRMSE, layers 1-4
    -5 / -30 (paper)   0.013  0.030  0.069  0.191
    -10 / -30          0.019  0.034  0.055  0.110
    -10 / -20          0.065  0.081  0.248  0.502
    -15 / -40          0.015  0.030  4.8    1.0     (layer 3 runs away)
     0 / -40           0.016  0.047  0.43   0.61
     0 / -20           0.033  0.085  0.41   0.56
    +5 / -40           0.011  0.026  0.088  0.42
    +5 / -10           0.061  0.162  0.349  0.667

So the first two layers can follow the laser within the issue's 0.10
almost everywhere (teacher-forced 0.01-0.10), with the same information the
map has; the deep layers cannot, even teacher-forced (layer 4 0.08-0.54,
1.0 where layer 3 ran away). Part of it is phase: a layer is injected by
the field of the one above, and its response depends on that field's phase
relative to its own, which intensities do not carry. Given the laser's own
fields (``--phase-check``: teacher-forced, the real and imaginary parts of
the upstream field at nodes i, i-1, i-2 times the conjugate of this
layer's at node i-1) the
error of layers 2-4 at the paper's point falls 0.022 -> 0.011, 0.058 ->
0.028, 0.115 -> 0.098 (0.087 with their products with the drive and their
squares): half of it for layers 2-3, little for layer 4. Layer intensities
also spread with depth (std 0.11 / 0.19 / 0.43 / 0.73 about a mean of 1.1
at the paper's point): the deep layers are spiky. Ten lags
instead of six changed the paper's point by under 0.02. NARMA10 does not
tell the surrogates apart there (laser 0.805, this surrogate 0.806, the
map that flies 0.814: none of the three has the memory for it at this
point). Not adopted: a map whose deep layers follow the laser needs state
(the fields' relative phase, and for layer 4 more than that), not more
terms of the intensities.
"""
from __future__ import annotations

import argparse
import json

import numba as nb
import numpy as np

from reservoir.calibration import _drive
from reservoir.prc import DeepPRC

LAGS = 6  # node lags of the drive and of the intensity
N_BASE = 1 + (LAGS + 1) + LAGS + 5  # constant, drive lags, intensity lags, previous sample i-2..i+2
N_SEL = 8  # the terms whose pairwise products enter
N_FEAT = N_BASE + N_SEL * (N_SEL + 1) // 2 + 3
N_LAYERS, N_NODES, N_INPUTS = 4, 50, 3


@nb.njit(cache=False)  # a cache would be keyed to how the file was loaded (a script, a module, a test)
def _node_features(f, d_now, d_prev, x_now, x_prev, x_prev2, i, n):
    """The regressors of node i (this sample's nodes before i already known)."""
    f[0] = 1.0
    for k in range(LAGS + 1):
        j = i - k
        f[1 + k] = d_now[j] if j >= 0 else d_prev[j + n]
    for k in range(1, LAGS + 1):
        j = i - k
        f[LAGS + 1 + k] = x_now[j] if j >= 0 else x_prev[j + n]
    o = 2 * LAGS + 2
    for m in range(5):
        j = i + m - 2
        if j < 0:
            f[o + m] = x_prev2[j + n]
        elif j >= n:
            f[o + m] = x_now[j - n]
        else:
            f[o + m] = x_prev[j]
    sel = (f[1], f[2], f[3], f[4], f[LAGS + 2], f[LAGS + 3], f[LAGS + 4], f[o + 2])
    p = N_BASE
    for a in range(N_SEL):
        for b in range(a, N_SEL):
            f[p] = sel[a] * sel[b]
            p += 1
    f[p], f[p + 1], f[p + 2] = sel[0] ** 3, sel[1] ** 3, sel[2] ** 3


@nb.njit(cache=False)  # a cache would be keyed to how the file was loaded (a script, a module, a test)
def _teacher_features(x, d):
    t, n = x.shape
    out = np.zeros((t, n, N_FEAT))
    for s in range(2, t):
        for i in range(n):
            _node_features(out[s, i], d[s], d[s - 1], x[s], x[s - 1], x[s - 2], i, n)
    return out


@nb.njit(cache=False)  # a cache would be keyed to how the file was loaded (a script, a module, a test)
def _free_run_layer(d, w, lo, hi, x0):
    t, n = d.shape
    x = np.empty((t, n))
    x[0] = x0
    x[1] = x0
    f = np.empty(N_FEAT)
    for s in range(2, t):
        for i in range(n):
            _node_features(f, d[s], d[s - 1], x[s], x[s - 1], x[s - 2], i, n)
            v = 0.0
            for q in range(N_FEAT):
                v += w[q] * f[q]
            x[s, i] = min(max(v, lo), hi)
    return x


def _ridge(F, y, alpha):
    sc = F.std(0)
    sc[0] = 1.0
    sc[sc == 0] = 1.0
    A = F / sc
    G = A.T @ A + alpha * len(y) * np.eye(A.shape[1])
    if not np.isfinite(G).all():
        raise FloatingPointError("the surrogate's free run left the finite numbers")
    return np.linalg.lstsq(G, A.T @ y, rcond=None)[0] / sc


def fit(injection_db: float, feedback_db: float, n_train: int = 1500, seed: int = 0, alpha: float = 1e-8):
    """The surrogate's weights per layer, its clamps, the laser, and the teacher-forced NRMSE."""
    las = DeepPRC(mode="laser", n_layers=N_LAYERS, n_nodes=N_NODES, n_inputs=N_INPUTS,
                  injection_db=injection_db, feedback_db=feedback_db, seed=seed)
    U = np.random.default_rng(seed + 1).uniform(-1.0, 1.0, size=(n_train, N_INPUTS))
    las.reset()
    X = las.run(U).reshape(n_train, N_LAYERS, N_NODES)
    spread = X.std(axis=(0, 2))
    lo, hi = X.min(axis=(0, 2)) - 0.25 * spread, X.max(axis=(0, 2)) + 0.25 * spread
    W, tf = np.zeros((N_LAYERS, N_FEAT)), []
    d = _drive(las, U)
    for layer in range(N_LAYERS):
        x = np.ascontiguousarray(X[:, layer])
        d = np.ascontiguousarray(d)
        F = _teacher_features(x, d)[10:].reshape(-1, N_FEAT)
        y = x[10:].ravel()
        w = _ridge(F, y, alpha)
        own = _teacher_features(_free_run_layer(d, w, lo[layer], hi[layer], x[0]), d)[10:].reshape(-1, N_FEAT)
        w = _ridge(np.vstack([F, own]), np.concatenate([y, y]), alpha)  # one DAgger step
        W[layer] = w
        tf.append(float(np.sqrt(np.mean((F @ w - y) ** 2)) / y.std()))
        d = np.sqrt(np.maximum(_free_run_layer(d, w, lo[layer], hi[layer], x[0]), 0.0))
    return las, W, lo, hi, tf


def free_running_nrmse(las: DeepPRC, W, lo, hi, n_check: int = 600, seed: int = 7) -> list:
    """Per layer, the surrogate free-running from rest against the laser on fresh samples."""
    U = np.random.default_rng(seed).uniform(-1.0, 1.0, size=(n_check, N_INPUTS))
    las.reset()
    XL = las.run(U).reshape(n_check, N_LAYERS, N_NODES)
    d = _drive(las, U)
    out = []
    for layer in range(N_LAYERS):
        xm = _free_run_layer(np.ascontiguousarray(d), W[layer], lo[layer], hi[layer], np.ones(N_NODES))
        a, b = XL[50:, layer], xm[50:]
        out.append(float(np.sqrt(np.mean((a - b) ** 2)) / a.std()))
        d = np.sqrt(np.maximum(xm, 0.0))
    return out


def phase_check(injection_db: float, feedback_db: float, n_train: int = 1500, seed: int = 0,
                alpha: float = 1e-8) -> dict:
    """Teacher-forced NRMSE of layers 2-4 without and with the fields' relative phase.

    The laser is stepped sample by sample and each node's complex field read
    at the end of its slot (the emulation's delay line, a private view); the
    phase terms are the real and imaginary parts of the upstream field at
    nodes i, i-1, i-2 times the conjugate of this layer's at node i-1 (both
    known before node i), and in the third column also their products with
    the drive and their squares.
    """
    las = DeepPRC(mode="laser", n_layers=N_LAYERS, n_nodes=N_NODES, n_inputs=N_INPUTS,
                  injection_db=injection_db, feedback_db=feedback_db, seed=seed)
    U = np.random.default_rng(seed + 1).uniform(-1.0, 1.0, size=(n_train, N_INPUTS))
    las.reset()
    at = (np.arange(N_NODES) + 1) * las._sub  # each node's slot end in the slid delay line
    X = np.empty((n_train, N_LAYERS, N_NODES))
    E = np.empty((n_train, N_LAYERS, N_NODES), complex)
    for n in range(n_train):
        X[n] = las.step(U[n]).reshape(N_LAYERS, N_NODES)
        E[n] = las._tre[:, at] + 1j * las._tim[:, at]

    def lag(A, k):
        flat = A.reshape(-1)
        out = np.empty_like(flat)
        out[k:], out[:k] = flat[:-k], flat[0]
        return out.reshape(A.shape)

    rows = {"without": [], "with_phase": [], "with_phase_products": []}
    for layer in range(1, N_LAYERS):
        d = np.ascontiguousarray(np.sqrt(np.maximum(X[:, layer - 1], 0.0)))
        F = _teacher_features(np.ascontiguousarray(X[:, layer]), d)[10:].reshape(-1, N_FEAT)
        y = X[10:, layer].ravel()
        own = np.conj(lag(E[:, layer], 1))
        cross = [E[:, layer - 1] * own, lag(E[:, layer - 1], 1) * own, lag(E[:, layer - 1], 2) * own]
        ex = np.stack([part[10:].ravel() for c in cross for part in (c.real, c.imag)], 1)
        for key, G in (("without", F), ("with_phase", np.hstack([F, ex])),
                       ("with_phase_products", np.hstack([F, ex, ex * F[:, 1:2], ex ** 2]))):
            w = _ridge(G, y, alpha)
            rows[key].append(round(float(np.sqrt(np.mean((G @ w - y) ** 2)) / y.std()), 3))
    return rows


def _points(text: str) -> list:
    try:
        pts = [tuple(float(v) for v in p.split(":")) for p in text.split(",")]
    except ValueError:
        raise SystemExit(f"--points: expected INJ:FB pairs in dB, e.g. -5:-30,0:-20; got {text!r}") from None
    if not pts or any(len(p) != 2 or not all(np.isfinite(p)) for p in pts):
        raise SystemExit(f"--points: expected INJ:FB pairs in dB, e.g. -5:-30,0:-20; got {text!r}")
    return pts


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(prog="python -m research.tools.map_narx", description=__doc__.split("\n")[0])
    ap.add_argument("--points", default="-5:-30,-10:-30,-10:-20,-15:-40,0:-40,0:-20,5:-40,5:-10",
                    help="injection:feedback operating points, dB (default the study's eight)")
    ap.add_argument("--json", action="store_true", help="print one JSON object")
    ap.add_argument("--phase-check", action="store_true",
                    help="instead: layers 2-4 teacher-forced without and with the fields' relative phase")
    a = ap.parse_args(argv)
    rows = []
    if a.phase_check:
        for inj, fb in _points(a.points):
            r = {"injection_db": inj, "feedback_db": fb, **phase_check(inj, fb)}
            rows.append(r)
            if not a.json:
                print(f"{inj:+.0f} / {fb:+.0f} dB, layers 2-4 teacher-forced: without {r['without']}, with the "
                      f"phase {r['with_phase']}, and its products {r['with_phase_products']}", flush=True)
        if a.json:
            print(json.dumps({"phase_check": rows}))
        return 0
    for inj, fb in _points(a.points):
        las, W, lo, hi, tf = fit(inj, fb)
        row = {"injection_db": inj, "feedback_db": fb, "teacher_forced_nrmse": [round(v, 3) for v in tf],
               "free_running_nrmse": [round(v, 3) for v in free_running_nrmse(las, W, lo, hi)]}
        rows.append(row)
        if not a.json:
            print(f"{inj:+.0f} / {fb:+.0f} dB: free-running NRMSE {row['free_running_nrmse']} "
                  f"(teacher-forced {row['teacher_forced_nrmse']})", flush=True)
    if a.json:
        print(json.dumps({"n_features_per_node": N_FEAT, "points": rows}))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
