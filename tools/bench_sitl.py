#!/usr/bin/env python3
"""flowsim's real-time factor and the companion's per-tick latency and CPU.

    python -m tools.bench_sitl [--json] [--seconds 30]

1. flowsim alone, fastest mode: Simulation + PX4 face (every stream encoded
   and sent on both links, to ports that are bound but not read) stepped as
   fast as possible, no client (so the vehicle stays landed and disarmed),
   with the datagrams it sends a tick and one ``sendto``'s cost; and
   flowsim's physics, autopilot and reduced residual alone, flying an
   OFFBOARD setpoint, no MAVLink.
2. flowsim + companion in lockstep (as fast as they go together): over the
   whole flight (``real_time_factor``: from the companion's start, so with
   flowsim's start-up, which it waits for, and the connection, the
   parameters and the arming, about half a second of wall clock) and on the
   trajectory only (``real_time_factor_tracking``: steady flight, what a
   sweep of long flights runs at).
3. the companion's latency from a LOCAL_POSITION_NED parsed to its setpoint
   sent (median, p99, max) and its CPU use while flowsim runs at real time
   (100 Hz), measured as process CPU time over wall time, over the whole
   flight (``companion_cpu_fraction``: the start's one-off work included)
   and on the trajectory only (``companion_cpu_fraction_tracking``: steady
   flight, what the board carries for hours); with the PRC, the
   readout is refit every 10 s in the background, as in flight, and the
   latency is also given for the ticks during a refit's solve and without;
   ``companion_cpu_us_per_tick_tracking``, the same CPU per tick; and
   ``wake_penalty``: what this machine charges for work done after the
   loop's idle wait (:func:`wake_penalty`), to read the CPU figure by;
4. flowsim's batched headless mode (:mod:`flowsim.batch`, for sweeps):
   vehicle-seconds flown per wall-second over worker processes.

``--record``: the companion at 100 Hz records its dataset and .tlog, as the
daemon does (it does by default). ``--companion-only``: section 3 alone;
``--repeat N`` flies it N times and adds each run and the medians (``companion_at_100hz_real_time_runs``,
``..._median``): this machine's speed varies from run to run, so compare
two versions by alternating such runs.

``--board``: the board profile. This process (the companion) is pinned to
one core and flowsim to another (``os.sched_setaffinity``, what ``taskset``
does), as on a board where the companion has one core to itself; a Jetson
class ARM core runs this kind of Python about 2-3 times slower than a
desktop x86 core, so multiply the CPU fraction and the latencies by that.
"""
from __future__ import annotations

import argparse
import contextlib
import json
import math
import os
import socket
import sys
import tempfile
import time
from pathlib import Path

import numpy as np


from companion.flight import Flight, FlightConfig, Phase
from companion.link import VehicleLink
from companion.predictors import make_predictor
from harness.lockstep import LOCKSTEP_SPIN_S
from harness.sitl import FlowsimProcess
from companion.refit import RefitManager
from companion.trajectory import band_above_home, make_trajectory
from tools._ticktime import TickClock, latency_split


def bench_flowsim_alone(seconds: float) -> dict:
    from flowsim.autopilot.params import ParamStore
    from flowsim.px4.link import UdpLink
    from flowsim.px4.server import Px4Face
    from flowsim.runner import Clock, Runner
    from flowsim.sim import CONTROL_DT_S, Simulation

    sim = Simulation("confined", params=ParamStore(), seed=0)
    # each link sends to a bound port that nobody reads, as to a client that listens (the
    # kernel drops what overflows its buffer); a port nobody binds costs an ICMP error a datagram
    sinks = [socket.socket(socket.AF_INET, socket.SOCK_DGRAM) for _ in range(2)]
    for s in sinks:
        s.bind(("127.0.0.1", 0))
    links = [
        UdpLink("onboard", ("127.0.0.1", 0), sinks[0].getsockname(), "onboard"),
        UdpLink("gcs", ("127.0.0.1", 0), sinks[1].getsockname(), "normal"),
    ]
    runner = Runner(sim, Px4Face(sim, links), Clock(speed=0.0))
    runner.run(1.0)  # warm up (numba cache, first encodes)
    tx0 = sum(link.stats.tx_messages for link in links)
    ticks0 = runner.stats.ticks  # the runner's stats count every run's ticks; its wall time is the last run's
    stats = runner.run(seconds)
    ticks = stats.ticks - ticks0
    datagrams = sum(link.stats.tx_messages for link in links) - tx0
    runner.close()
    sendto_us = _sendto_us(sinks[0].getsockname())
    for s in sinks:
        s.close()
    # no client arms it: this is a landed, disarmed vehicle (no residual is stepped)
    per_tick = datagrams / ticks
    return {"vehicle_s": ticks * CONTROL_DT_S, "wall_s": stats.wall_s,
            "real_time_factor": ticks * CONTROL_DT_S / stats.wall_s,
            "tick_us": stats.wall_s / ticks * 1e6, "vehicle_armed": bool(sim.commander.armed),
            # PX4 sends one message a datagram: the sendto calls alone bound the real-time factor
            "datagrams_per_tick": per_tick, "sendto_us": sendto_us,
            "real_time_factor_bound_by_sendto": CONTROL_DT_S / (per_tick * sendto_us * 1e-6)}


def _sendto_us(addr, n: int = 2000, repeats: int = 5) -> float:
    """One 60-byte datagram's ``sendto`` to a bound port on loopback, µs
    (median of ``repeats`` batches of ``n``): the floor of every frame sent."""
    tx = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    tx.setblocking(False)
    buf = bytes(60)
    per = []
    try:
        for _ in range(repeats):
            t0 = time.perf_counter()
            for _ in range(n):
                try:
                    tx.sendto(buf, addr)
                except OSError:  # a full buffer (EAGAIN): the call costs the same
                    pass
            per.append((time.perf_counter() - t0) / n * 1e6)
    finally:
        tx.close()
    return float(np.median(per))


def _setpoints_from_home_enu_m(seconds: float) -> np.ndarray:
    """The benchmarks' fixed multisine position setpoint, m from home (ENU),
    one row per 10 ms tick: ``seconds`` of flight after the arming at 1.2 s."""
    n = int(round((seconds + 1.2) / 0.01))
    t = np.arange(n) * 0.01
    return np.column_stack([0.2 * np.sin(0.3 * t), 0.1 * np.sin(0.5 * t), 0.6 + 0.3 * np.sin(0.7 * t)])


def bench_flowsim_physics_flying(seconds: float) -> dict:
    """flowsim's physics, autopilot and residual alone (no MAVLink, no
    sockets): one :mod:`flowsim.batch` trial in this process, the vehicle the
    flowsim program flies (reduced LBM residual, confined scene), armed in
    OFFBOARD at t = 1.2 s and flying the multisine setpoint, as fast as it goes."""
    from flowsim.batch import Trial, fly_trial

    sp = _setpoints_from_home_enu_m(seconds)
    fly_trial(Trial(sp[:200]))  # warm up (numba cache)
    r = fly_trial(Trial(sp, scene="confined", seed=0))
    return {"vehicle_s": r.vehicle_s, "wall_s": r.wall_s, "real_time_factor": r.vehicle_s / r.wall_s,
            "tick_us": r.wall_s / r.ticks * 1e6, "flying": r.flying, "residual": "reduced-lbm"}


def bench_batch(seconds: float, workers: int) -> dict:
    """flowsim's batched headless mode (:mod:`flowsim.batch`): ``2 x workers``
    trials of ``seconds`` each (the multisine setpoint, in the confined and
    duct scenes, seeds 0...), over ``workers`` processes, each flying
    several; throughput in vehicle-seconds per wall-second (one trial alone
    in one process: ``flowsim_physics_flying``)."""
    from flowsim.batch import Trial, run_batch

    sp = _setpoints_from_home_enu_m(seconds)
    trials = [Trial(sp, scene=("confined", "duct")[k % 2], seed=k) for k in range(2 * workers)]
    w0 = time.perf_counter()
    results = run_batch(trials, workers=workers)
    wall = time.perf_counter() - w0
    vehicle_s = sum(r.vehicle_s for r in results)
    return {"workers": workers, "trials": len(trials), "vehicle_s": vehicle_s, "wall_s": wall,
            "vehicle_s_per_wall_s": vehicle_s / wall, "all_flying": all(r.flying for r in results),
            "residual": "reduced-lbm"}


class _SteadyCpu:
    """``on_tick`` that notes this process's CPU time (every thread: the
    refit's too) and the wall clock at the first tick on the trajectory and
    at the first tick after it: the companion's share of a core in steady
    flight, without the start's one-off work (connecting, the parameters,
    loading the compiled kernels, the climb). It reads the clocks only at
    those two ticks, so that it does not add to what it measures."""

    def __init__(self):
        self.first = self.last = None
        self._tracking = False

    def __call__(self, flight, sample, pred, a_ff) -> None:
        tracking = flight.phase is Phase.TRACKING
        if tracking is not self._tracking:
            self._tracking = tracking
            now = (time.process_time(), time.monotonic(), sample.t_s, flight.ticks)
            if tracking and self.first is None:
                self.first = now
            elif not tracking and self.first is not None and self.last is None:
                self.last = now

    def _per_wall_s(self, i: int) -> float | None:
        """Clock ``i`` of the marks (0: CPU, 2: vehicle) per wall second on the trajectory."""
        if self.first is None or self.last is None or self.last[1] - self.first[1] <= 0:
            return None
        return (self.last[i] - self.first[i]) / (self.last[1] - self.first[1])

    def fraction(self) -> float | None:
        return self._per_wall_s(0)

    def real_time_factor(self) -> float | None:
        """Vehicle seconds per wall second on the trajectory."""
        return self._per_wall_s(2)

    def cpu_us_per_tick(self) -> float | None:
        """Process CPU time per control tick on the trajectory (µs)."""
        if self.first is None or self.last is None or self.last[3] <= self.first[3]:
            return None
        return (self.last[0] - self.first[0]) / (self.last[3] - self.first[3]) * 1e6


def wake_penalty(repeats: int = 300, gap_s: float = 0.01) -> dict:
    """What this machine charges for work done after an idle wait: a fixed
    unit like a tick's (five datagrams read from a loopback UDP socket, a
    struct unpack each, a small numpy operation), its thread CPU time
    (median, µs) back to back (0.2 ms apart, for the datagrams to queue)
    and after a ``gap_s`` sleep, as the 100 Hz loop does it. On a 2-core cloud VM the unit costs several times more
    after the sleep (caches, TLBs and branch predictors refilled, a vCPU
    woken): the companion's CPU at 100 Hz is that penalty times its work."""
    import struct

    rx = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    tx = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    rx.bind(("127.0.0.1", 0))
    rx.setblocking(False)
    addr = rx.getsockname()
    frames = [bytes(range(n)) for n in (52, 60, 64, 48, 40)]
    unpack = struct.Struct("<6f").unpack_from
    v = np.zeros(201)
    out = {}
    try:
        for name, gap in (("back_to_back", 0.0), ("after_sleep", gap_s)):
            ts = []
            for _ in range(repeats):
                for f in frames:
                    tx.sendto(f, addr)
                time.sleep(gap if gap else 0.0002)  # (the datagrams in the socket's queue either way)
                t0 = time.thread_time_ns()
                while True:
                    try:
                        data = rx.recv(65535)
                    except BlockingIOError:
                        break
                    unpack(data, 10)
                v += 1.0
                float(v @ v)
                ts.append(time.thread_time_ns() - t0)
            out[f"{name}_us"] = float(np.median(ts)) / 1e3
    finally:
        rx.close()
        tx.close()
    out["factor"] = out["after_sleep_us"] / out["back_to_back_us"]
    out["gap_s"] = gap_s
    return out


def fly(lockstep: bool, speed: float, duration: float, predictor: str, refit: bool = False,
        flowsim_cpu: int | None = None, record_dir: Path | None = None) -> tuple[dict, Flight]:
    fs = FlowsimProcess("confined", lockstep=lockstep, speed=speed, seed=0)
    lo, hi = band_above_home("confined")
    traj = make_trajectory("multisine", lo, hi, duration)
    with fs:
        tlog = str(record_dir / "bench.tlog") if record_dir is not None else None
        link = VehicleLink(fs.endpoint, spin_s=LOCKSTEP_SPIN_S if lockstep else 0.0, tlog_path=tlog)
        pred = make_predictor("none") if predictor == "none" else None
        if pred is None:
            from reservoir import PRCPredictor

            pred = PRCPredictor(mode="laser") if predictor == "prc-laser" else PRCPredictor()
            rng = np.random.default_rng(0)
            U = np.column_stack([rng.normal(0, 1, 3000), 32 + rng.normal(0, 2, 3000), 1 + rng.normal(0, 0.5, 3000)])
            pred.fit(U, rng.normal(0, 1, 3000))
        if flowsim_cpu is not None:
            os.sched_setaffinity(fs.proc.pid, {flowsim_cpu})
        mgr = RefitManager(pred, period_s=10.0) if refit and predictor != "none" else None
        steady = _SteadyCpu()
        clock = TickClock(int(duration * 200) + 10_000, then=steady)
        flight = Flight(link, traj, pred, FlightConfig(feedforward=predictor != "none"), on_tick=clock, refit=mgr,
                        dataset_path=record_dir / "bench.csv" if record_dir is not None else None)
        w0, c0 = time.monotonic(), time.process_time()
        res = flight.run(timeout_s=600)
        wall, cpu = time.monotonic() - w0, time.process_time() - c0
        link.close()
    split = latency_split(flight.tick_latency_s, clock.ticks_wall(), mgr.events if mgr else [])
    t = res.columns["t_s"]
    vehicle_s = float(np.nanmax(t) - np.nanmin(t))
    out = {
        "phase": res.phase.name,
        "vehicle_s": vehicle_s,
        "wall_s": wall,
        "real_time_factor": vehicle_s / wall,
        "real_time_factor_tracking": steady.real_time_factor(),
        "companion_cpu_fraction": cpu / wall,
        "companion_cpu_fraction_tracking": steady.fraction(),
        "companion_cpu_us_per_tick_tracking": steady.cpu_us_per_tick(),
        "latency_us_median": split["all"]["median"],
        "latency_us_p99": split["all"]["p99"],
        "latency_us_max": split["all"]["max"],
        "ticks": res.ticks,
        "recording": record_dir is not None,
    }
    if mgr is not None:
        solve = [e.solve_ms for e in mgr.events if e.solve_ms > 0]
        out.update(refits=len(mgr.events),
                   refit_solve_ms_median=float(np.median(solve)) if solve else None,
                   latency_us_during_refit=split["during_refit"], latency_us_without_refit=split["without_refit"])
    return out, flight


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seconds", type=float, default=30.0, help="vehicle seconds per measurement (default 30)")
    ap.add_argument("--predictor", default="prc", choices=["none", "prc", "prc-laser"],
                    help="the companion's predictor (default prc: the map; prc-laser: the laser emulation)")
    ap.add_argument("--board", action="store_true",
                    help="pin the companion (this process) to one core and flowsim to another, as on the board")
    ap.add_argument("--workers", type=int, default=None,
                    help="processes for the batched mode (default: the CPUs this process may use)")
    ap.add_argument("--companion-only", action="store_true",
                    help="only the companion at 100 Hz against real-time flowsim (section 3)")
    ap.add_argument("--repeat", type=int, default=1,
                    help="fly the companion at 100 Hz this many times and give the medians (default 1)")
    ap.add_argument("--record", action="store_true",
                    help="the companion at 100 Hz records its dataset and .tlog, as the daemon does "
                         "(into a temporary directory, removed after)")
    ap.add_argument("--json", action="store_true")
    a = ap.parse_args(argv)
    if a.repeat < 1:
        print("bench_sitl: --repeat must be >= 1", file=sys.stderr)
        return 2
    if a.workers is not None and a.workers < 1:
        print("bench_sitl: --workers must be >= 1", file=sys.stderr)
        return 2
    if not a.seconds > 0:
        print("bench_sitl: --seconds must be > 0", file=sys.stderr)
        return 2
    os.environ.setdefault("OMP_NUM_THREADS", "1")
    os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")  # as the systemd unit pins it
    flowsim_cpu = None
    out = {}
    if a.board:
        cpus = sorted(os.sched_getaffinity(0))
        os.sched_setaffinity(0, {cpus[0]})
        flowsim_cpu = cpus[1] if len(cpus) > 1 else cpus[0]
        out["board_profile"] = {"companion_cpu": cpus[0], "flowsim_cpu": flowsim_cpu,
                                "note": "a Jetson-class ARM core: about 2-3x the CPU and latency figures"}
    if not a.companion_only:
        out["flowsim_alone_fastest"] = bench_flowsim_alone(a.seconds)
        r = out["flowsim_alone_fastest"]
        print(f"flowsim alone, fastest: {r['real_time_factor']:.1f}x real time ({r['datagrams_per_tick']:.1f} datagrams "
              f"a tick at {r['sendto_us']:.1f} us of sendto each: at most {r['real_time_factor_bound_by_sendto']:.0f}x)",
              file=sys.stderr)
        out["flowsim_physics_flying"] = bench_flowsim_physics_flying(a.seconds)
        r = out["flowsim_physics_flying"]
        print(f"flowsim physics + autopilot + residual, flying, no MAVLink: {r['real_time_factor']:.1f}x real time, "
              f"{r['tick_us']:.0f} us per tick", file=sys.stderr)
        workers = a.workers or len(os.sched_getaffinity(0))
        out["batch"] = bench_batch(a.seconds, workers)
        r = out["batch"]
        print(f"batched headless, {r['trials']} trials over {r['workers']} processes: {r['vehicle_s_per_wall_s']:.1f} "
              f"vehicle-s per wall-s", file=sys.stderr)
        out["lockstep_with_companion"], _ = fly(True, 0.0, a.seconds, a.predictor, flowsim_cpu=flowsim_cpu)
        r = out["lockstep_with_companion"]
        print(f"lockstep with companion: {r['real_time_factor']:.1f}x real time over the flight (start-up included), "
              + (f"{r['real_time_factor_tracking']:.1f}x on the trajectory" if r["real_time_factor_tracking"]
                 else "no trajectory flown"), file=sys.stderr)
    out["wake_penalty"] = wp = wake_penalty()
    print(f"this machine's wake penalty: a tick-like unit of work takes {wp['back_to_back_us']:.0f} us back to back, "
          f"{wp['after_sleep_us']:.0f} us after a {1e3 * wp['gap_s']:.0f} ms sleep ({wp['factor']:.1f}x)", file=sys.stderr)
    runs = []
    for _ in range(a.repeat):
        with (tempfile.TemporaryDirectory(prefix="bench_sitl-") if a.record else contextlib.nullcontext()) as tmp:
            r, _ = fly(False, 1.0, a.seconds, a.predictor, refit=True, flowsim_cpu=flowsim_cpu,
                       record_dir=Path(tmp) if tmp is not None else None)
        runs.append(r)
        print(f"companion at 100 Hz: latency median {r['latency_us_median']:.0f} us, p99 {r['latency_us_p99']:.0f} us, "
              f"CPU {100 * r['companion_cpu_fraction']:.1f} % "
              f"({100 * (r['companion_cpu_fraction_tracking'] or float('nan')):.1f} % on the trajectory, "
              f"{r['companion_cpu_us_per_tick_tracking'] or float('nan'):.0f} us a tick)", file=sys.stderr)
        if "latency_us_during_refit" in r:
            d = r["latency_us_during_refit"]
            print(f"  during {d['n']} ticks of refit solves: p99 {d['p99'] or float('nan'):.0f} us, "
                  f"max {d['max'] or float('nan'):.0f} us", file=sys.stderr)
    out["companion_at_100hz_real_time"] = runs[0]
    if a.repeat > 1:
        out["companion_at_100hz_real_time_runs"] = runs
        keys = ("companion_cpu_fraction", "companion_cpu_fraction_tracking", "companion_cpu_us_per_tick_tracking",
                "latency_us_median", "latency_us_p99")
        out["companion_at_100hz_real_time_median"] = med = {
            k: float(np.median([r[k] for r in runs if r[k] is not None] or [math.nan])) for k in keys}
        print(f"companion at 100 Hz, median of {a.repeat} runs: CPU {100 * med['companion_cpu_fraction']:.2f} % "
              f"({100 * med['companion_cpu_fraction_tracking']:.2f} % on the trajectory), "
              f"p99 {med['latency_us_p99']:.0f} us", file=sys.stderr)
    if a.json:
        print(json.dumps(out, indent=2))
    else:
        for k, v in out.items():
            if isinstance(v, list):
                print(f"{k}: {len(v)} runs (each in --json)")
                continue
            print(k)
            for kk, vv in v.items():
                print(f"  {kk:28s} {vv:.4g}" if isinstance(vv, float) else f"  {kk:28s} {vv}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
