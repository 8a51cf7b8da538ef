#!/usr/bin/env python
"""Benchmark the live LBM coupling: real-time factor of ``--residual lbm``.

Steps :class:`flowsim.lbm.coupling.LBMResidual` as flowsim calls it, once
per 10 ms control tick, for a P600 hovering with its rotors ``--h-over-r``
rotor radii over the ground scene's floor (1 % thrust jitter, drifting
2 mm per tick so the box follows it); each tick advances the lattice by
10 ms of flow (100 lattice steps at 0.04 m). The rest of a flowsim tick
(autopilot + 1 kHz physics) is timed separately and added. Reports the
real-time factor (vehicle seconds per wall second), lattice updates per
second, and the one-off start-up (box build, free-air kappa, spin-up).

    python -m tools.bench_lbm_coupling [--dx 0.04] [--ticks 30] [--threads 1] [--json]
"""
from __future__ import annotations

import argparse
import json
import sys
import time



def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--dx", type=float, default=0.04)
    ap.add_argument("--ticks", type=int, default=30)
    ap.add_argument("--h-over-r", type=float, default=2.0)
    ap.add_argument("--half-width", type=float, default=1.0)
    ap.add_argument("--threads", type=int, default=1, help="lattice threads (default 1; 2 cores shared)")
    ap.add_argument("--json", action="store_true")
    args = ap.parse_args(argv)
    import numpy as np

    from flowsim.lbm import set_threads

    set_threads(args.threads)
    from flowsim.aero.base import AeroInput, NoResidual
    from flowsim.lbm.coupling import LBMResidual
    from flightcore.scenes import get_scene
    from flowsim.sim import Simulation
    from flightcore.constants import G_M_S2
    from flowsim.vehicle.params import P600

    scene = get_scene("ground")
    res = LBMResidual(dx_m=args.dx, half_width_m=args.half_width)
    z = args.h_over_r * P600["rotor_radius_m"] - P600["rotor_pos_body_m"][0, 2]
    com = np.array([0.0, 0.0, z])
    T_h = P600["mass_kg"] * G_M_S2 / 4
    rng = np.random.default_rng(0)

    def inp(k):
        # hover with 1 % thrust jitter and a 2 mm/tick drift (the box follows)
        c = com + np.array([0.002 * k, 0.0, 0.0])
        return AeroInput(0.01 * k, c, np.array([0.2, 0.0, 0.0]), np.eye(3), c + P600["rotor_pos_body_m"],
                         T_h * (1 + 0.01 * rng.standard_normal(4)))

    t0 = time.perf_counter()
    res.step(inp(0), scene, 0.01)  # first tick: box, kappa, spin-up
    t_start = time.perf_counter() - t0
    fz = []
    t1 = time.perf_counter()
    for k in range(1, args.ticks + 1):
        fz.append(res.step(inp(k), scene, 0.01)[2])
    wall_lbm = time.perf_counter() - t1
    # the rest of a flowsim tick (autopilot + 1 kHz physics), without a residual
    sim = Simulation("ground", residual=NoResidual(), seed=0)
    t2 = time.perf_counter()
    for _ in range(200):
        sim.step()
    wall_sim = (time.perf_counter() - t2) / 200
    per_tick = wall_lbm / args.ticks + wall_sim
    cells = int(np.prod(res.dom.box.shape))
    out = {
        "dx_m": args.dx, "dt_lattice_s": res.units.dt_s, "box_cells": list(res.dom.box.shape),
        "ticks": args.ticks, "lattice_steps_per_tick": res.last["steps"], "threads": args.threads,
        "real_time_factor": 0.01 / per_tick,
        "wall_s_per_tick": per_tick, "wall_s_per_tick_lbm": wall_lbm / args.ticks,
        "wall_s_per_tick_rest": wall_sim,
        "mlups_whole_step": cells * args.ticks * res.last["steps"] / wall_lbm / 1e6,
        "startup_s": t_start, "box_rebuilds": res.rebuilds, "kappa": res.kappa, "kappa_source": res.kappa_source,
        "mean_residual_z_N": float(np.mean(fz)),
    }
    if args.json:
        print(json.dumps(out, indent=1))
    else:
        for k, v in out.items():
            print(f"{k:24s} {v}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
