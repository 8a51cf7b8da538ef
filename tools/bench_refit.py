#!/usr/bin/env python
"""Benchmark the in-flight refit: what the tick pays, and how long a refit takes.

Feeds a PRC predictor (the default 4 x 50 deep PRC: 200 features) a
synthetic altitude series at 100 Hz through :class:`companion.refit.RefitManager`,
as the flight loop does, and reports, medians and 99th percentiles:

- ``tick_us``: one ``on_tick`` call (pairing, per-tick accumulation of the
  window's statistics, the change detector, and the per-tick tracker's
  step, which the flight loop takes after its send), the reservoir step
  excluded;
- ``solve_ms``: forgetting + merge of the window's statistics + the solve;
- ``refit_ms``: solve + scoring the candidate and the flying readout on the
  held-out tail + the swap: a window's close to the new readout flying;
- ``latency_ms`` (background mode, at most 10 refits, the loop idling 2 ms
  per tick as the flight loop does while it waits for telemetry): the tick
  that closes the window to the swap, thread hand-over included.

Fixed penalty (the default) and GCV side by side, in the same run.

    python tools/bench_refit.py [--refits 30] [--json]
"""
from __future__ import annotations

import argparse
import json
import math
import os
import sys
import time

os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")  # as the companion runs
os.environ.setdefault("OMP_NUM_THREADS", "1")

import numpy as np


def _series(n: int, seed: int):
    rng = np.random.default_rng(seed)
    t = np.arange(n) * 0.01
    z = 1.0 + 0.4 * np.sin(2 * np.pi * 0.1 * t) + 0.3 * np.sin(2 * np.pi * 0.37 * t)
    vz = np.gradient(z, 0.01)
    f = 32.4 + rng.normal(0, 0.3, n)
    y = 3.0 * np.exp(-z / 0.4) + 0.05 * rng.normal(size=n)
    return np.column_stack([vz, f, z]), y


def run(alpha, refits: int, synchronous: bool, seed: int = 0, idle_s: float = 0.0) -> dict:
    from companion.refit import RefitManager
    from reservoir import PRCPredictor

    U, y = _series(3000, seed)
    pred = PRCPredictor(seed=0).fit(U, np.roll(y, -1))
    n = int(refits * 1000 + 20)
    U2, y2 = _series(n, seed + 1)
    pred.reset()
    R = pred.collect_features(U2)  # the reservoir's cost is not the refit's
    P = pred.readout.predict(R).reshape(-1)  # nor the readout's: the flown predictions, for the offset tracker
    mgr = RefitManager(pred, period_s=10.0, alpha=alpha, synchronous=synchronous, change_ratio=0)
    mgr.seed(pred.collect_features(U), np.roll(y, -1))
    tick_ns = np.empty(n)
    closes = []
    for k in range(n):
        tgt = y2[k - 1] if k >= 2 else math.nan
        before = len(mgr.events)
        t0 = time.perf_counter_ns()
        mgr.on_tick(k * 0.01, R[k], tgt, P[k])
        tick_ns[k] = time.perf_counter_ns() - t0
        if mgr._win is not None and mgr._win.n == 0 and k > 10:  # this tick closed a window
            closes.append((k, time.monotonic()))
        if synchronous and len(mgr.events) > before:
            tick_ns[k] = np.nan  # the tick that ran the refit itself
        if idle_s:
            time.sleep(idle_s)  # the flight loop waits for telemetry most of each 10 ms tick
    mgr.close(timeout_s=10)
    ev = [e for e in mgr.events if e.outcome.name not in ("TOO_FEW", "FAILED")]
    solve = np.array([e.solve_ms for e in ev])
    refit = np.array([e.refit_ms for e in ev])
    out = {
        "alpha": alpha, "mode": "synchronous" if synchronous else "background", "refits": len(ev),
        "n_features": int(R.shape[1]),
        "tick_us_median": float(np.nanmedian(tick_ns) / 1e3), "tick_us_p99": float(np.nanpercentile(tick_ns, 99) / 1e3),
        "solve_ms_median": float(np.median(solve)), "solve_ms_max": float(solve.max()),
        "refit_ms_median": float(np.median(refit)), "refit_ms_p90": float(np.percentile(refit, 90)),
        "refit_ms_max": float(refit.max()),
    }
    if not synchronous:
        lat = [(e.wall_end - c[1]) * 1e3 for e, c in zip(ev, closes) if math.isfinite(e.wall_end)]
        if lat:
            out["latency_ms_median"] = float(np.median(lat))
    return out


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    p.add_argument("--refits", type=int, default=30, help="refits per configuration (10 s windows; default 30)")
    p.add_argument("--json", action="store_true", help="print one JSON object")
    a = p.parse_args(argv)
    if a.refits < 2:
        p.error("--refits must be >= 2")
    from companion.refit import REFIT_ALPHA

    t0 = time.perf_counter()
    # background: the loop idles 2 ms per tick, as the flight loop waits for
    # telemetry (a loop that never yields starves the refit thread of the GIL)
    rows = [run(REFIT_ALPHA, a.refits, True), run("gcv", a.refits, True),
            run(REFIT_ALPHA, min(a.refits, 10), False, idle_s=0.002)]
    res = {"results": rows, "wall_s": time.perf_counter() - t0, "load_avg": os.getloadavg()[0]}
    if a.json:
        print(json.dumps(res))
        return 0
    print(f"{'alpha':>8} {'mode':>11} {'refits':>6} {'tick us med/p99':>16} {'solve ms med/max':>17} "
          f"{'refit ms med/p90/max':>21} {'latency ms':>10}")
    for r in rows:
        lat = f"{r['latency_ms_median']:.2f}" if "latency_ms_median" in r else "-"
        print(f"{r['alpha']!s:>8} {r['mode']:>11} {r['refits']:>6} {r['tick_us_median']:7.1f}/{r['tick_us_p99']:<7.1f} "
              f"{r['solve_ms_median']:8.3f}/{r['solve_ms_max']:<7.3f} {r['refit_ms_median']:6.3f}/{r['refit_ms_p90']:.3f}"
              f"/{r['refit_ms_max']:<6.3f} {lat:>10}")
    print(f"({rows[0]['n_features']} features; load average {res['load_avg']:.2f}; {res['wall_s']:.0f} s)")
    return 0


if __name__ == "__main__":
    sys.exit(main())
