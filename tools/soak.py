#!/usr/bin/env python3
"""Soak the companion at 100 Hz against flowsim in real time.

    python tools/soak.py [--minutes 60] [--json]

flowsim runs at real time (100 Hz wall clock); the companion flies the
confined-scene multisine (repeating) with a PRC feedforward and the readout
refit every 10 s in a background thread. Reported: the tick latency from a
LOCAL_POSITION_NED parsed to its setpoint sent (median, p99, max), split into
ticks while a refit was running and ticks without; late ticks (a gap between
consecutive ticks of more than 15 ms of wall clock); the companion's CPU use;
its resident memory at the start and the end (growth per hour; the wall
clock's tick times themselves are kept in memory for the statistics, 8 bytes
a tick); refit solve times.
"""
from __future__ import annotations

import argparse
import json
import os
import resource
import sys
import time

os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")  # as the systemd unit pins it
os.environ.setdefault("OMP_NUM_THREADS", "1")

import numpy as np  # noqa: E402

sys.path.insert(0, os.path.join(os.path.dirname(__file__), ".."))

from companion.flight import Flight, FlightConfig  # noqa: E402
from companion.link import VehicleLink  # noqa: E402
from companion.refit import RefitManager  # noqa: E402
from companion.sitl import FlowsimProcess  # noqa: E402
from companion.trajectory import band_above_home, make_trajectory  # noqa: E402
from reservoir import PRCPredictor  # noqa: E402


def rss_mb() -> float:
    with open("/proc/self/statm") as f:
        return int(f.read().split()[1]) * os.sysconf("SC_PAGE_SIZE") / 1e6


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--minutes", type=float, default=60.0, help="soak length in minutes of vehicle time (default 60)")
    ap.add_argument("--json", action="store_true")
    a = ap.parse_args(argv)
    duration = a.minutes * 60.0
    # a PRC readout fitted on a short synthetic series, so the loop does the
    # full work (features, readout, refit) from the first tick
    rng = np.random.default_rng(0)
    U = np.column_stack([rng.normal(0, 0.5, 3000), 32.4 + rng.normal(0, 1, 3000), 1 + rng.normal(0, 0.4, 3000)])
    pred = PRCPredictor(seed=0).fit(U, 0.3 * rng.normal(size=3000))
    lo, hi = band_above_home("confined")
    fs = FlowsimProcess("confined", lockstep=False, speed=1.0, seed=0)
    ticks_wall = []
    rss = []
    t_vehicle = []

    def on_tick(flight, sample, p, a_ff):
        now = time.monotonic()
        ticks_wall.append(now)
        if not t_vehicle:
            t_vehicle.append(sample.t_s)
        t_vehicle[1:] = [sample.t_s]
        if len(ticks_wall) % 6000 == 1:
            rss.append((now, rss_mb()))

    with fs:
        link = VehicleLink(fs.endpoint)
        mgr = RefitManager(pred, period_s=10.0)
        flight = Flight(link, make_trajectory("multisine", lo, hi, duration), pred, FlightConfig(keep_rows=False),
                        on_tick=on_tick, refit=mgr)
        c0, w0 = time.process_time(), time.monotonic()
        res = flight.run(timeout_s=duration * 1.5 + 120)
        cpu, wall = time.process_time() - c0, time.monotonic() - w0
        link.close()
    rss.append((time.monotonic(), rss_mb()))
    lat = np.array(flight.tick_latency_s) * 1e6
    tw = np.array(ticks_wall)[-len(lat):]
    busy = np.zeros(len(lat), bool)
    for ev in mgr.events:
        busy |= (tw >= ev.wall_start) & (tw <= ev.wall_end)
    gaps = np.diff(np.array(ticks_wall))
    solve = [e.solve_ms for e in mgr.events if e.solve_ms > 0]
    hours = (rss[-1][0] - rss[0][0]) / 3600.0
    out = {
        "vehicle_s": t_vehicle[-1] - t_vehicle[0],
        "ticks": res.ticks,
        "latency_us": {
            "all": {"median": float(np.median(lat)), "p99": float(np.percentile(lat, 99)), "max": float(lat.max())},
            "during_refit": {"n": int(busy.sum()), "median": float(np.median(lat[busy])) if busy.any() else None,
                             "p99": float(np.percentile(lat[busy], 99)) if busy.any() else None,
                             "max": float(lat[busy].max()) if busy.any() else None},
            "without_refit": {"median": float(np.median(lat[~busy])), "p99": float(np.percentile(lat[~busy], 99)),
                              "max": float(lat[~busy].max())},
        },
        "late_ticks_over_15ms": int((gaps > 0.015).sum()),
        "max_gap_ms": float(gaps.max() * 1e3),
        "cpu_fraction": cpu / wall,
        "rss_mb_start": rss[0][1],
        "rss_mb_end": rss[-1][1],
        "rss_growth_mb_per_h": (rss[-1][1] - rss[0][1]) / hours if hours > 0 else None,
        "refits": len(mgr.events),
        "refits_accepted": sum(e.outcome.name == "ACCEPTED" for e in mgr.events),
        "refit_solve_ms": {"median": float(np.median(solve)), "max": float(np.max(solve))} if solve else None,
        "peak_rss_mb": resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1e3,
        "end": res.phase.name,
    }
    if a.json:
        print(json.dumps(out, indent=2))
    else:
        for k, v in out.items():
            print(f"{k:24s} {v}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
