#!/usr/bin/env python3
"""flowsim's real-time factor and the companion's per-tick latency and CPU.

    python -m tools.bench_sitl [--json] [--seconds 30]

1. flowsim alone, fastest mode: Simulation + PX4 face (every stream encoded
   and sent on both links) stepped as fast as possible, no client.
2. flowsim + companion in lockstep (as fast as they go together).
3. the companion's latency from a LOCAL_POSITION_NED parsed to its setpoint
   sent (median, p99, max) and its CPU use while flowsim runs at real time
   (100 Hz), measured as process CPU time over wall time.
"""
from __future__ import annotations

import argparse
import json
import os
import sys
import time

import numpy as np


from companion.flight import Flight, FlightConfig
from companion.link import VehicleLink
from companion.predictors import make_predictor
from harness.sitl import FlowsimProcess, free_udp_port
from companion.trajectory import band_above_home, make_trajectory


def bench_flowsim_alone(seconds: float) -> dict:
    from flowsim.autopilot.params import ParamStore
    from flowsim.px4.link import UdpLink
    from flowsim.px4.server import Px4Face
    from flowsim.runner import Clock, Runner
    from flowsim.sim import Simulation

    sim = Simulation("confined", params=ParamStore(), seed=0)
    links = [
        UdpLink("onboard", ("127.0.0.1", 0), ("127.0.0.1", free_udp_port()), "onboard"),
        UdpLink("gcs", ("127.0.0.1", 0), ("127.0.0.1", free_udp_port()), "normal"),
    ]
    runner = Runner(sim, Px4Face(sim, links), Clock(speed=0.0))
    runner.run(1.0)  # warm up (numba cache, first encodes)
    stats = runner.run(seconds)
    runner.close()
    return {"vehicle_s": seconds, "wall_s": stats.wall_s, "real_time_factor": stats.real_time_factor,
            "tick_us": stats.wall_s / stats.ticks * 1e6}


def fly(lockstep: bool, speed: float, duration: float, predictor: str) -> tuple[dict, Flight]:
    fs = FlowsimProcess("confined", lockstep=lockstep, speed=speed, seed=0)
    lo, hi = band_above_home("confined")
    traj = make_trajectory("multisine", lo, hi, duration)
    with fs:
        link = VehicleLink(fs.endpoint)
        pred = make_predictor("none") if predictor == "none" else None
        if pred is None:
            from reservoir import PRCPredictor

            pred = PRCPredictor()
            rng = np.random.default_rng(0)
            U = np.column_stack([rng.normal(0, 1, 3000), 32 + rng.normal(0, 2, 3000), 1 + rng.normal(0, 0.5, 3000)])
            pred.fit(U, rng.normal(0, 1, 3000))
        flight = Flight(link, traj, pred, FlightConfig(feedforward=predictor != "none"))
        w0, c0 = time.monotonic(), time.process_time()
        res = flight.run(timeout_s=600)
        wall, cpu = time.monotonic() - w0, time.process_time() - c0
        link.close()
    lat = np.array(flight.tick_latency_s) * 1e6
    t = res.columns["t_s"]
    vehicle_s = float(np.nanmax(t) - np.nanmin(t))
    return {
        "phase": res.phase.name,
        "vehicle_s": vehicle_s,
        "wall_s": wall,
        "real_time_factor": vehicle_s / wall,
        "companion_cpu_fraction": cpu / wall,
        "latency_us_median": float(np.median(lat)),
        "latency_us_p99": float(np.percentile(lat, 99)),
        "latency_us_max": float(lat.max()),
        "ticks": res.ticks,
    }, flight


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seconds", type=float, default=30.0, help="vehicle seconds per measurement (default 30)")
    ap.add_argument("--predictor", default="prc", choices=["none", "prc"])
    ap.add_argument("--json", action="store_true")
    a = ap.parse_args(argv)
    os.environ.setdefault("OMP_NUM_THREADS", "1")
    out = {"flowsim_alone_fastest": bench_flowsim_alone(a.seconds)}
    print(f"flowsim alone, fastest: {out['flowsim_alone_fastest']['real_time_factor']:.1f}x real time", file=sys.stderr)
    out["lockstep_with_companion"], _ = fly(True, 0.0, a.seconds, a.predictor)
    print(f"lockstep with companion: {out['lockstep_with_companion']['real_time_factor']:.1f}x real time", file=sys.stderr)
    out["companion_at_100hz_real_time"], _ = fly(False, 1.0, a.seconds, a.predictor)
    r = out["companion_at_100hz_real_time"]
    print(f"companion at 100 Hz: latency median {r['latency_us_median']:.0f} us, p99 {r['latency_us_p99']:.0f} us, "
          f"CPU {100 * r['companion_cpu_fraction']:.1f} %", file=sys.stderr)
    if a.json:
        print(json.dumps(out, indent=2))
    else:
        for k, v in out.items():
            print(k)
            for kk, vv in v.items():
                print(f"  {kk:28s} {vv:.4g}" if isinstance(vv, float) else f"  {kk:28s} {vv}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
