"""Calibrate the reduced map of :class:`reservoir.DeepPRC` against its laser mode.

Method
------
1. Drive the laser-mode cascade (Lang–Kobayashi, RK4) with a random input
   sequence (inputs uniform in the scaled range [-1, 1]) and record every
   node intensity ``x^l_i(n)`` (normalised by the free-running intensity).
2. For each layer, fit the map's one-node update teacher-forced, i.e. with
   the laser's own values on the right-hand side::

       x_i(n) ≈ A1 x_{i-1}(n) + A2 x_{i-2}(n) + f_i + B1 f_{i-1} + B2 f_{i-2},
       f_i = F(d_i(n) + ETA x_i(n-1) + CARRY x_i(n-2))

   (``x_{-1}(n) = x_{N-1}(n-1)``; ``d_i`` the master drive for layer 1,
   ``sqrt(x^{l-1}_i(n))`` of the laser's layer above for the others; F a
   cubic) by nonlinear least squares (scipy ``least_squares``).
3. Check free-running: the map, driven by a fresh input sequence on its own
   (each layer fed by the map's layer above), against the laser's intensities
   on the same sequence: NRMSE per layer (RMS difference / laser std) and
   correlation. :func:`calibrate_map` returns these numbers; the defaults in
   :data:`reservoir.prc.CALIBRATED_MAP` record the ones measured when they
   were fitted.

This is a behavioural calibration: the map reproduces the laser's static
intensity response, its node-to-node inertia and its sample-to-sample
memory, not its phase dynamics.
"""
from __future__ import annotations

import json
import subprocess
import sys
import time
from pathlib import Path

import numpy as np

from .prc import MAP_GRID_FILE, DeepPRC, _map_row

__all__ = ["calibrate_map", "compare_modes", "calibrate_grid", "GRID_FILE"]

#: the grid calibration shipped with the package (see :func:`calibrate_grid`)
GRID_FILE = MAP_GRID_FILE


def _drive(res: DeepPRC, U: np.ndarray) -> np.ndarray:
    """Master drive of layer 1 per sample and node (T, N), as the kernels compute it."""
    lo = np.asarray(res.input_scaling["lo"])
    hi = np.asarray(res.input_scaling["hi"])
    us = np.clip((U - lo) * (2.0 / (hi - lo)) - 1.0, -res.clip, res.clip)
    return 1.0 + res.laser.input_depth / res.n_inputs * (us @ res.masks)


def _ring_lag(A, k):
    """Node-time lag k of A (T, N): element (n, i) is x_{i-k}(n), wrapping into n-1."""
    flat = A.reshape(-1)
    lag = np.empty_like(flat)
    lag[k:] = flat[:-k]
    lag[:k] = flat[0]
    return lag.reshape(A.shape)


def _layer_model(th, xm1, xm2, prev, prev2, d, d1, d2, p1, p2, q1, q2):
    """Teacher-forced one-node update; th = (a1, a2, b1, b2, eta, carry, c0, c1, c2, c3)."""
    a1, a2, b1, b2, eta, carry, c0, c1, c2, c3 = th

    def F(dd, pp, qq):
        v = dd + eta * pp + carry * qq
        return c0 + v * (c1 + v * (c2 + v * c3))

    return a1 * xm1 + a2 * xm2 + F(d, prev, prev2) + b1 * F(d1, p1, q1) + b2 * F(d2, p2, q2)


def _fit_layer(X, D):
    """Teacher-forced fit of one layer: X (T, N) laser intensities, D (T, N) drives."""
    from scipy.optimize import least_squares

    s = slice(3, None)
    tgt = X[s]
    xm1, xm2 = _ring_lag(X, 1)[s], _ring_lag(X, 2)[s]
    Xp = np.empty_like(X)
    Xp[1:] = X[:-1]
    Xp[0] = X[0]
    Xq = np.empty_like(X)
    Xq[1:] = Xp[:-1]
    Xq[0] = X[0]
    args = (xm1, xm2, Xp[s], Xq[s], D[s], _ring_lag(D, 1)[s], _ring_lag(D, 2)[s],
            _ring_lag(Xp, 1)[s], _ring_lag(Xp, 2)[s], _ring_lag(Xq, 1)[s], _ring_lag(Xq, 2)[s])
    c = np.polyfit(D[s].ravel(), tgt.ravel(), 3)[::-1]
    th0 = np.array([0.0, 0.0, 0.0, 0.0, 0.0, 0.0, c[0], c[1], c[2], c[3]])

    def resid(th):
        return (_layer_model(th, *args) - tgt).ravel()

    lb = [-1.99, -0.99, -20, -20, -2, -2, -np.inf, -np.inf, -np.inf, -np.inf]
    ub = [1.99, 0.99, 20, 20, 2, 2, np.inf, np.inf, np.inf, np.inf]
    sol = least_squares(resid, th0, bounds=(lb, ub), x_scale="jac")
    return sol.x, float(np.sqrt(np.mean(sol.fun**2)) / tgt.std())


def compare_modes(laser_res: DeepPRC, map_res: DeepPRC, U: np.ndarray) -> dict:
    """Run both from rest on ``U``; per-layer NRMSE and correlation of map vs laser."""
    laser_res.reset()
    map_res.reset()
    XL = laser_res.run(U)
    XM = map_res.run(U)
    L, N = laser_res.n_layers, laser_res.n_nodes
    out = {"nrmse": [], "corr": []}
    for l in range(L):
        a = XL[:, l * N : (l + 1) * N]
        b = XM[:, l * N : (l + 1) * N]
        out["nrmse"].append(float(np.sqrt(np.mean((a - b) ** 2)) / a.std()))
        out["corr"].append(float(np.corrcoef(a.ravel(), b.ravel())[0, 1]))
    return out


def calibrate_map(
    n_layers: int = 4,
    n_nodes: int = 50,
    n_inputs: int = 3,
    injection_db: float = -5.0,
    feedback_db: float = -30.0,
    laser: dict | None = None,
    n_train: int = 400,
    n_check: int = 400,
    seed: int = 0,
) -> dict:
    """Fit map parameters to the laser mode; return them with the measured closeness.

    Returns ``{"params": (n_layers, N_MAP_PARAMS) list, "teacher_forced_nrmse":
    [...], "free_run": {"nrmse": [...], "corr": [...]}}``.
    """
    kw = dict(n_layers=n_layers, n_nodes=n_nodes, n_inputs=n_inputs,
              injection_db=injection_db, feedback_db=feedback_db, seed=seed)
    las = DeepPRC(mode="laser", laser=laser, **kw)
    rng = np.random.default_rng(seed + 1)
    U = rng.uniform(-1.0, 1.0, size=(n_train, n_inputs))
    las.reset()
    X = las.run(U).reshape(n_train, n_layers, n_nodes)
    D0 = _drive(las, U)
    rows, tf = [], []
    for l in range(n_layers):
        D = D0 if l == 0 else np.sqrt(np.maximum(X[:, l - 1], 0.0))
        th, err = _fit_layer(X[:, l], D)
        a1, a2, b1, b2, eta, carry, c0, c1, c2, c3 = th
        # a stable node-time filter: roots of z^2 - a1 z - a2 inside the unit circle
        if np.max(np.abs(np.roots([1.0, -a1, -a2]))) >= 1.0:
            raise RuntimeError(f"layer {l}: fitted node-time filter is unstable ({a1:.3f}, {a2:.3f})")
        xmax = float(2.0 * X[:, l].max())
        rows.append(_map_row(a1=a1, a2=a2, b1=b1, b2=b2, eta=eta, carry=carry, gain=1.0, bias=0.0,
                             c=(c0, c1, c2, c3), fmax=4.0 * xmax, mu=las.laser.input_depth,
                             clip=las.clip, xmax=xmax))
        tf.append(err)
    mp = np.array(rows)
    mres = DeepPRC(mode="map", map_params=mp, **kw)
    Uc = np.random.default_rng(seed + 2).uniform(-1.0, 1.0, size=(n_check, n_inputs))
    return {
        "params": mp.tolist(),
        "teacher_forced_nrmse": tf,
        "free_run": compare_modes(las, mres, Uc),
    }


def _narma_scores(kw: dict, map_params, seed: int, T: int = 1200, n_train: int = 800) -> dict:
    """NARMA10 NRMSE of the laser and of the map at one point (the input on every channel)."""
    from .ridge import Ridge
    from .tasks import narma10, nrmse

    u, y = narma10(T, seed=seed)
    U = np.repeat(u[:, None], kw["n_inputs"], axis=1)
    out = {}
    for name, res in (("laser", DeepPRC(mode="laser", **kw)),
                      ("map", DeepPRC(mode="map", map_params=map_params, **kw))):
        res.fit_scaling(U[:n_train])
        F = res.run(U)
        rd = Ridge(alpha="gcv").fit(F[100:n_train], y[100:n_train])
        out[name] = nrmse(y[n_train:], rd.predict(F[n_train:]))
    return out


def calibrate_grid(injections_db=(-15.0, -10.0, -5.0, 0.0, 5.0), feedbacks_db=(-40.0, -30.0, -20.0, -10.0),
                   n_layers: int = 4, n_nodes: int = 50, n_inputs: int = 3, n_train: int = 200,
                   n_check: int = 300, seed: int = 0, log=None) -> dict:
    """:func:`calibrate_map` at every (injection, feedback) of a rectangular grid.

    Returns the data :data:`GRID_FILE` holds: ``"grid"`` (the axes and the
    configuration they were fitted at), ``"points"`` (per point the map
    parameters, the teacher-forced and the free-running per-layer NRMSE of
    the map's node states against the laser's on a held-out drive, and the
    NARMA10 NRMSE of both) and ``"provenance"``.
    """
    t0 = time.time()
    pts = []
    for inj in injections_db:
        for fb in feedbacks_db:
            t1 = time.perf_counter()
            cal = calibrate_map(n_layers=n_layers, n_nodes=n_nodes, n_inputs=n_inputs, injection_db=inj,
                                feedback_db=fb, n_train=n_train, n_check=n_check, seed=seed)
            kw = dict(n_layers=n_layers, n_nodes=n_nodes, n_inputs=n_inputs, injection_db=inj,
                      feedback_db=fb, seed=seed)
            pt = {"injection_db": float(inj), "feedback_db": float(fb), "params": cal["params"],
                  "teacher_forced_nrmse": [round(x, 4) for x in cal["teacher_forced_nrmse"]],
                  "held_out_nrmse": [round(x, 4) for x in cal["free_run"]["nrmse"]],
                  "held_out_corr": [round(x, 4) for x in cal["free_run"]["corr"]],
                  "narma10_nrmse": {k: round(v, 4) for k, v in _narma_scores(kw, np.array(cal["params"]),
                                                                              seed).items()}}
            pts.append(pt)
            if log is not None:
                log(f"{inj:+.1f} dB / {fb:+.1f} dB: held-out NRMSE {pt['held_out_nrmse']}, NARMA10 "
                    f"{pt['narma10_nrmse']} ({time.perf_counter() - t1:.1f} s)")
    try:
        commit = subprocess.run(["git", "rev-parse", "HEAD"], capture_output=True, text=True,
                                cwd=Path(__file__).parent, timeout=10).stdout.strip() or None
    except (OSError, subprocess.SubprocessError):
        commit = None
    from dataclasses import asdict

    from .prc import LaserParams

    return {
        "format": "prc-companion/map-calibration-grid",
        "version": 1,
        "grid": {"injection_db": [float(x) for x in injections_db], "feedback_db": [float(x) for x in feedbacks_db],
                 "n_layers": n_layers, "n_nodes": n_nodes, "n_inputs": n_inputs, "clip": 1.0,
                 "delay_offset_nodes": 0, "laser": asdict(LaserParams())},
        "points": pts,
        "provenance": {
            "command": "python -m reservoir.calibration --grid",
            "method": ("reservoir.calibration.calibrate_map at every grid point: teacher-forced least squares "
                       f"on {n_train} uniform random samples, checked free-running on {n_check} fresh ones "
                       f"(seeds {seed + 1}, {seed + 2}); NARMA10 1200 samples, ridge GCV, test 400"),
            "git_commit": commit,
            "created_utc": time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime(t0)),
            "runtime_s": round(time.time() - t0, 1),
            "python": sys.version.split()[0],
            "numpy": np.__version__,
        },
    }


def _floats(text: str, name: str) -> tuple:
    try:
        vals = tuple(float(v) for v in text.split(","))
    except ValueError:
        raise SystemExit(f"{name}: expected comma-separated numbers, got {text!r}") from None
    if not vals or not all(np.isfinite(vals)) or list(vals) != sorted(set(vals)):
        raise SystemExit(f"{name}: expected finite, strictly increasing numbers, got {text!r}")
    return vals


def main(argv=None) -> int:
    """``python -m reservoir.calibration [--grid] [--out FILE]``: re-calibrate."""
    import argparse

    ap = argparse.ArgumentParser(prog="python -m reservoir.calibration",
                                 description="Calibrate the reduced map against the laser mode.")
    ap.add_argument("--grid", action="store_true", help=f"calibrate over a grid and write {GRID_FILE.name}")
    ap.add_argument("--injections-db", default="-15,-10,-5,0,5")
    ap.add_argument("--feedbacks-db", default="-40,-30,-20,-10")
    ap.add_argument("--out", default=str(GRID_FILE), help="output JSON (default the packaged file)")
    a = ap.parse_args(argv)
    if not a.grid:
        print(json.dumps(calibrate_map(), indent=1))
        return 0
    inj = _floats(a.injections_db, "--injections-db")
    fb = _floats(a.feedbacks_db, "--feedbacks-db")
    data = calibrate_grid(inj, fb, log=lambda m: print(m, file=sys.stderr, flush=True))
    data["provenance"]["command"] = ("python -m reservoir.calibration --grid --injections-db "
                                     f"{a.injections_db} --feedbacks-db {a.feedbacks_db}")
    out = Path(a.out)
    out.parent.mkdir(parents=True, exist_ok=True)
    out.write_text(json.dumps(data, indent=1) + "\n")
    print(f"wrote {out}", file=sys.stderr)
    return 0


if __name__ == "__main__":  # pragma: no cover - manual re-calibration
    sys.exit(main())
