#!/usr/bin/env python
"""Per-step latency of the reservoirs and the ridge solve, in one run.

Measures, from a Python loop (one 3-dim sample per call, as the companion):
DeepPRC laser 4x50, DeepPRC map 4x50 (reservoir step alone and step + 200-
term readout), the project's ESN 200 and reservoirpy's ESN 200 (when
installed); then Ridge.solve() after partial_fit on a 1000 x 200 window (fixed
alpha and GCV), the per-tick partial_fit, a direct fit, and reservoirpy's
Ridge fit on the same window. BLAS is pinned to one thread (env
vars set before numpy is imported, and threadpoolctl when available).

    python -m tools.bench_reservoir [--steps 3000] [--json]
"""
from __future__ import annotations

import os

for _v in ("OPENBLAS_NUM_THREADS", "OMP_NUM_THREADS", "MKL_NUM_THREADS"):
    os.environ.setdefault(_v, "1")

import argparse
import json
import platform
import sys
import time


import numpy as np

try:
    from threadpoolctl import threadpool_limits
except ImportError:  # pragma: no cover
    threadpool_limits = None


def _stats(ts) -> dict:
    a = np.asarray(ts) * 1e6
    return {"median_us": float(np.median(a)), "p99_us": float(np.percentile(a, 99)),
            "mean_us": float(a.mean()), "n": int(len(a))}


def time_loop(fn, U, warm=50) -> dict:
    for u in U[:warm]:
        fn(u)
    ts = np.empty(len(U))
    pc = time.perf_counter
    for i, u in enumerate(U):
        t0 = pc()
        fn(u)
        ts[i] = pc() - t0
    return _stats(ts)


def bench_steps(steps: int, laser_steps: int) -> dict:
    from reservoir import DeepPRC, EchoStateNetwork, Ridge

    rng = np.random.default_rng(0)
    U = rng.uniform(-1, 1, size=(steps, 3))
    out = {}
    w = rng.normal(size=200)
    b = 0.1

    las = DeepPRC(mode="laser", seed=0)
    out["prc_laser_4x50"] = time_loop(las.step, U[:laser_steps])
    mp = DeepPRC(mode="map", seed=0)
    out["prc_map_4x50"] = time_loop(mp.step, U)
    buf = np.empty(200)
    out["prc_map_4x50_out_buffer"] = time_loop(lambda u: mp.step(u, out=buf), U)
    rd = Ridge(alpha=1e-4).fit(rng.normal(size=(300, 200)), rng.normal(size=300))
    out["prc_map_4x50_plus_readout"] = time_loop(lambda u: rd.predict_one(mp.step(u)), U)
    out["prc_map_4x50_fused_readout"] = time_loop(lambda u: mp.step_readout(u, *rd._wb), U)
    esn = EchoStateNetwork(units=200, seed=0)
    out["esn_200"] = time_loop(esn.step, U)
    out["esn_200_plus_readout"] = time_loop(lambda u: float(w @ esn.step(u)) + b, U)
    try:
        from reservoir.baselines.reservoirpy_esn import make_reservoirpy_reservoir

        rp = make_reservoirpy_reservoir(units=200, seed=0)
        n_rp = min(steps, 3000)
        out["reservoirpy_esn_200"] = time_loop(rp.step, U[:n_rp])
        out["reservoirpy_esn_200_plus_readout"] = time_loop(lambda u: float(w @ rp.step(u)) + b, U[:n_rp])
        import reservoirpy

        out["reservoirpy_version"] = reservoirpy.__version__
    except ImportError as exc:
        out["reservoirpy_esn_200"] = f"skipped: {exc}"
    return out


def bench_ridge(repeats: int = 50) -> dict:
    from reservoir import Ridge

    rng = np.random.default_rng(1)
    X = rng.normal(size=(1000, 200))
    y = X @ rng.normal(size=200) + 0.1 * rng.normal(size=1000)
    r = Ridge(alpha=1e-4)
    # partial_fit tick by tick (what the companion does at 100 Hz)
    ts = []
    for i in range(1000):
        t0 = time.perf_counter()
        r.partial_fit(X[i], y[i])
        ts.append(time.perf_counter() - t0)
    out = {"partial_fit_one_row": _stats(ts)}
    r.solve()
    ts = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        r.solve()
        ts.append(time.perf_counter() - t0)
    s = _stats(ts)
    out["solve_1000x200"] = {"median_ms": s["median_us"] / 1e3, "p99_ms": s["p99_us"] / 1e3}
    for T in (700, 1000, 100_000):
        XT = X if T <= 1000 else rng.normal(size=(T, 200))
        yT = y if T <= 1000 else XT[:, 0]
        reps = 3 if T > 10_000 else 20
        ts = []
        for _ in range(reps):
            t0 = time.perf_counter()
            Ridge(alpha=1e-4).fit(XT[:T], yT[:T])
            ts.append(time.perf_counter() - t0)
        out[f"fit_{T}x200_ms"] = float(np.median(ts) * 1e3)
    g = Ridge(alpha="gcv")
    g.partial_fit(X, y)
    g.solve()
    ts = []
    for _ in range(max(5, repeats // 5)):
        t0 = time.perf_counter()
        g.solve()
        ts.append(time.perf_counter() - t0)
    out["solve_gcv_1000x200_ms"] = float(np.median(ts) * 1e3)
    out["gcv_over_fixed_solve"] = out["solve_gcv_1000x200_ms"] / out["solve_1000x200"]["median_ms"]
    try:
        from reservoir.baselines.reservoirpy_esn import require_reservoirpy

        require_reservoirpy()
        from reservoirpy.nodes import Ridge as RpRidge

        ts = []
        for _ in range(10):
            rr = RpRidge(ridge=1e-4)
            t0 = time.perf_counter()
            rr.fit(X, y[:, None])
            ts.append(time.perf_counter() - t0)
        out["reservoirpy_ridge_fit_1000x200_ms"] = float(np.median(ts) * 1e3)
    except ImportError as exc:
        out["reservoirpy_ridge_fit_1000x200_ms"] = f"skipped: {exc}"
    return out


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--steps", type=int, default=5000, help="steps per map/ESN loop (default 5000)")
    ap.add_argument("--laser-steps", type=int, default=2000, help="steps of the laser loop (default 2000)")
    ap.add_argument("--json", action="store_true", help="print one JSON object")
    a = ap.parse_args(argv)
    ctx = threadpool_limits(limits=1) if threadpool_limits is not None else None
    try:
        if ctx is not None:
            ctx.__enter__()
        res = {"machine": {"python": platform.python_version(), "cpu_count": os.cpu_count(),
                           "processor": platform.processor() or platform.machine(),
                           "blas_threads": 1, "loadavg_1min": os.getloadavg()[0]}}
        res["steps"] = bench_steps(a.steps, a.laser_steps)
        res["ridge"] = bench_ridge()
    finally:
        if ctx is not None:
            ctx.__exit__(None, None, None)
    st = res["steps"]
    targets = {}
    targets["laser_4x50_le_50us"] = st["prc_laser_4x50"]["median_us"] <= 50.0
    targets["map_4x50_le_3us"] = st["prc_map_4x50"]["median_us"] <= 3.0
    if isinstance(st.get("reservoirpy_esn_200"), dict):
        ratio = st["reservoirpy_esn_200"]["median_us"] / st["prc_map_4x50"]["median_us"]
        res["map_speedup_vs_reservoirpy"] = ratio
        targets["map_ge_6x_faster_than_reservoirpy"] = ratio >= 6.0
    targets["solve_le_0.3ms"] = res["ridge"]["solve_1000x200"]["median_ms"] <= 0.3
    targets["gcv_solve_le_2x_fixed"] = res["ridge"]["gcv_over_fixed_solve"] <= 2.0
    res["targets_met"] = targets
    if a.json:
        print(json.dumps(res, indent=1))
        return 0
    print(f"# {res['machine']}")
    print(f"{'per step, Python loop':40s} {'median us':>10s} {'p99 us':>10s}")
    for k, v in st.items():
        if isinstance(v, dict):
            print(f"{k:40s} {v['median_us']:10.2f} {v['p99_us']:10.2f}")
        elif k != "reservoirpy_version":
            print(f"{k:40s} {v}")
    if "map_speedup_vs_reservoirpy" in res:
        print(f"map 4x50 vs reservoirpy ESN 200: {res['map_speedup_vs_reservoirpy']:.1f}x faster")
    r = res["ridge"]
    print(f"ridge partial_fit one row: median {r['partial_fit_one_row']['median_us']:.1f} us")
    print(f"ridge solve after partial_fit 1000x200: median {r['solve_1000x200']['median_ms']:.3f} ms, "
          f"p99 {r['solve_1000x200']['p99_ms']:.3f} ms")
    for T in (700, 1000, 100_000):
        print(f"ridge fit {T}x200: {r[f'fit_{T}x200_ms']:.2f} ms")
    print(f"ridge solve with GCV 1000x200: {r['solve_gcv_1000x200_ms']:.2f} ms "
          f"({r['gcv_over_fixed_solve']:.1f}x the fixed-alpha solve)")
    print(f"reservoirpy Ridge fit 1000x200: {r['reservoirpy_ridge_fit_1000x200_ms']} ms")
    print("targets:", ", ".join(f"{k} {'met' if v else 'MISSED'}" for k, v in targets.items()))
    return 0


if __name__ == "__main__":
    sys.exit(main())
