#!/usr/bin/env python3
"""Soak the companion at 100 Hz against flowsim in real time.

    python -m tools.soak [--minutes 60] [--json]

flowsim runs at real time (100 Hz wall clock); the companion flies the
confined-scene multisine (repeating) with a PRC feedforward and the readout
refit every 10 s in a background thread. Reported: the tick latency from a
LOCAL_POSITION_NED parsed to its setpoint sent (median, p99, max), split into
ticks while a refit was running and ticks without; late ticks (a gap between
consecutive ticks of more than 15 ms of wall clock); the companion's CPU use;
its resident memory at the start and the end (growth per hour); refit solve
times.

Memory over time: the resident set size (RSS, /proc/self/statm) is sampled
every ``--sample-s`` seconds of wall clock (default 30) from the flight
loop's own thread, and the growth after ``--warm-up-s`` (default 120 s: the
imports, the first refits' buffers and the allocator settle) is the slope
of a least-squares line through the post-warm-up samples, in MB/h
(``rss_series``, ``rss_growth_after_warmup_mb_per_h``). The soak's own
bookkeeping (the wall clock of every tick) is one array allocated and
touched before the flight, as is the flight's own record of tick latencies
(``companion.ring.FloatRing``, an hour at 100 Hz), so neither shows as
growth.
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

import numpy as np

from companion.flight import Flight, FlightConfig
from companion.link import VehicleLink
from companion.refit import RefitManager
from harness.sitl import FlowsimProcess
from companion.trajectory import band_above_home, make_trajectory
from reservoir import PRCPredictor
from tools._ticktime import TickClock, latency_split


def rss_mb() -> float:
    with open("/proc/self/statm") as f:
        return int(f.read().split()[1]) * os.sysconf("SC_PAGE_SIZE") / 1e6


def growth_mb_per_h(series: list[tuple[float, float]], warm_up_s: float) -> dict:
    """Least-squares slope of RSS (MB) against time (s) over the samples at or
    after ``warm_up_s``, in MB/h; None with fewer than 3 such samples."""
    pts = [(t, mb) for t, mb in series if t >= warm_up_s]
    out = {"samples": len(pts), "span_s": round(pts[-1][0] - pts[0][0], 1) if len(pts) >= 2 else 0.0}
    if len(pts) < 3 or pts[-1][0] <= pts[0][0]:
        out["mb_per_h"] = None
        return out
    t = np.array([p[0] for p in pts])
    y = np.array([p[1] for p in pts])
    slope, icpt = np.polyfit(t, y, 1)
    out["mb_per_h"] = float(slope * 3600.0)
    out["residual_rms_mb"] = float(np.sqrt(np.mean((y - (slope * t + icpt)) ** 2)))
    return out


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--minutes", type=float, default=60.0, help="soak length in minutes of vehicle time (default 60)")
    ap.add_argument("--sample-s", type=float, default=30.0, help="RSS sampling period, wall clock (default 30 s)")
    ap.add_argument("--warm-up-s", type=float, default=120.0,
                    help="samples before this (wall clock from the first tick) are left out of the growth fit "
                         "(default 120 s)")
    ap.add_argument("--json", action="store_true")
    a = ap.parse_args(argv)
    if not (a.minutes > 0 and a.sample_s > 0 and a.warm_up_s >= 0):
        print("soak.py: --minutes and --sample-s must be > 0, --warm-up-s >= 0", file=sys.stderr)
        return 2
    duration = a.minutes * 60.0
    # a PRC readout fitted on a short synthetic series, so the loop does the
    # full work (features, readout, refit) from the first tick
    rng = np.random.default_rng(0)
    U = np.column_stack([rng.normal(0, 0.5, 3000), 32.4 + rng.normal(0, 1, 3000), 1 + rng.normal(0, 0.4, 3000)])
    pred = PRCPredictor(seed=0).fit(U, 0.3 * rng.normal(size=3000))
    lo, hi = band_above_home("confined")
    fs = FlowsimProcess("confined", lockstep=False, speed=1.0, seed=0)
    timeout_s = duration * 1.5 + 120
    rss = []  # (monotonic, RSS MB)
    next_sample = [0.0]
    t_vehicle = []

    def on_tick(flight, sample, p, a_ff):
        now = time.monotonic()
        if not t_vehicle:
            t_vehicle.append(sample.t_s)
        t_vehicle[1:] = [sample.t_s]
        if now >= next_sample[0]:
            rss.append((now, rss_mb()))
            next_sample[0] = (next_sample[0] or now) + a.sample_s
            if next_sample[0] <= now:  # a stall longer than a period: resume the grid from now
                next_sample[0] = now + a.sample_s

    with fs:
        link = VehicleLink(fs.endpoint)
        mgr = RefitManager(pred, period_s=10.0)
        # every tick's wall clock, in one array written now (np.full touches its
        # pages: their RSS is counted before the first sample, not as growth)
        clock = TickClock(int(timeout_s * 110) + 1000, then=on_tick)
        flight = Flight(link, make_trajectory("multisine", lo, hi, duration), pred, FlightConfig(keep_rows=False),
                        on_tick=clock, refit=mgr)
        c0, w0 = time.process_time(), time.monotonic()
        res = flight.run(timeout_s=timeout_s)
        cpu, wall = time.process_time() - c0, time.monotonic() - w0
        link.close()
    rss.append((time.monotonic(), rss_mb()))
    ticks_wall = clock.ticks_wall()
    gaps = np.diff(ticks_wall)
    solve = [e.solve_ms for e in mgr.events if e.solve_ms > 0]
    hours = (rss[-1][0] - rss[0][0]) / 3600.0
    t_rss0 = rss[0][0]
    fit = growth_mb_per_h([(t - t_rss0, mb) for t, mb in rss], a.warm_up_s)
    out = {
        "vehicle_s": t_vehicle[-1] - t_vehicle[0],
        "ticks": res.ticks,
        "latency_us": latency_split(flight.tick_latency_s, ticks_wall, mgr.events),
        "late_ticks_over_15ms": int((gaps > 0.015).sum()),
        "max_gap_ms": float(gaps.max() * 1e3),
        "cpu_fraction": cpu / wall,
        "rss_mb_start": rss[0][1],
        "rss_mb_end": rss[-1][1],
        "rss_growth_mb_per_h": (rss[-1][1] - rss[0][1]) / hours if hours > 0 else None,
        "rss_sample_s": a.sample_s,
        "warm_up_s": a.warm_up_s,
        # [seconds since the first sample, RSS MB]
        "rss_series": [[round(t - t_rss0, 1), round(mb, 3)] for t, mb in rss],
        "rss_growth_after_warmup": fit,
        "rss_growth_after_warmup_mb_per_h": fit["mb_per_h"],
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
            if k == "rss_series":
                v = " ".join(f"{t:g}s:{mb:.1f}" for t, mb in v)
            print(f"{k:24s} {v}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
