#!/usr/bin/env python
"""How long the LBM hover takes to settle: block means of the forces over time.

Hovers the P600 (four BEM disks at the hover rotor speed, airframe block) on
the derivation's lattice box (:class:`flowsim.lbm.derive.Run`; the live
coupling's is smaller, 1.0 / 0.8 / 1.2 m), in a scene at a height, and beside it in
free air, for ``--time-s`` of flow from rest. Prints, per ``--block-s`` of
flow, the mean rotor thrust, the airframe's vertical momentum-exchange force
and the lift (their sum) in both, the ratios of thrust and of lift to free
air, and the vertical residual as the derivation defines it (the lift over
the free-air lift per commanded newton, less the commanded thrust), beside
the shipped reduced model's static value at that hover. The derivation
averages 0.12-0.22 s of flow and ``flowsim validate`` 0.25-0.40 s: this
shows what the flow does after that.

    python research/tools/lbm_settling.py [--scene ground] [--z 0.8] [--y 0] [--time-s 1.0]
        [--block-s 0.1] [--dx 0.04] [--half-width 2.0] [--above 1.6] [--below 2.4]
        [--model FILE] [--json]
"""
from __future__ import annotations

import argparse
import json
import sys
import time


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--scene", default="ground", help="flowsim scene (default ground)")
    ap.add_argument("--z", type=float, default=0.8, help="centre-of-mass height, m (default 0.8)")
    ap.add_argument("--y", type=float, default=0.0, help="lateral offset, m (default 0)")
    ap.add_argument("--time-s", type=float, default=1.0, help="flow time per run, s (default 1.0)")
    ap.add_argument("--block-s", type=float, default=0.1, help="averaging block, s (default 0.1)")
    ap.add_argument("--dx", type=float, default=0.04, help="lattice spacing, m (default 0.04)")
    ap.add_argument("--half-width", type=float, default=None, help="box half width, m (default: the derivation's)")
    ap.add_argument("--above", type=float, default=None, help="box above the rotors, m (default: the derivation's)")
    ap.add_argument("--below", type=float, default=None, help="box below the rotors, m (default: the derivation's)")
    ap.add_argument("--model", default=None, help="reduced model file (default: the shipped one)")
    ap.add_argument("--json", action="store_true", help="print one JSON object")
    args = ap.parse_args(argv)
    if args.time_s <= 0 or args.block_s <= 0 or args.block_s > args.time_s:
        ap.error("need 0 < --block-s <= --time-s")

    import numpy as np

    from flowsim.aero.base import AeroInput
    from flowsim.lbm import derive
    from flowsim.lbm.reduced import DEFAULT_PATH, ReducedLBMResidual
    from flowsim.lbm.rotor import BladeElementRotor
    from flowsim.lbm.units import LatticeUnits
    from flightcore.scenes import get_scene
    from flowsim.vehicle.params import P600

    try:
        scene = get_scene(args.scene)
    except ValueError as exc:
        ap.error(str(exc))
    units = LatticeUnits(dx_m=args.dx)
    blade = BladeElementRotor()
    T = np.full(4, blade.thrust_hover_N)
    cfg = dict(derive.FULL, dx_m=args.dx)
    for key, value in (("half_width_m", args.half_width), ("above_m", args.above), ("below_m", args.below)):
        if value is not None:
            cfg[key] = value
    n_tick = int(round(args.time_s / derive.TICK_S))
    per_block = max(1, int(round(args.block_s / derive.TICK_S)))
    n_block = n_tick // per_block
    log = (lambda *a: None) if args.json else (lambda *a: print(*a, file=sys.stderr, flush=True))

    def hover(sc, com):
        run = derive.scene_run(sc, com, cfg, units, blade)
        run.set_thrust(T)
        t0 = time.perf_counter()
        s = run.ticks(n_block * per_block)
        log(f"  {sc.name}: box {run.dom.sim.shape}, {n_block * per_block} ticks in {time.perf_counter() - t0:.1f} s")
        return s.reshape(n_block, per_block, -1).mean(axis=1)  # (block, [thrust, bx, by, bz, lift])

    free_scene, free_com = derive.node_scene(None, None, None)
    com = np.array([0.0, args.y, args.z])
    log(f"free air and {args.scene} at z = {args.z} m, {args.time_s} s of flow each")
    free = hover(free_scene, free_com)
    conf = hover(scene, com)
    kappa = free[:, 4] / T.sum()  # free-air lift per commanded newton, block by block
    model = ReducedLBMResidual.from_file(args.model or DEFAULT_PATH, unsteady=False)
    model.reset(0)
    hubs = com + P600["rotor_pos_body_m"]
    reduced_z = float(model.step(AeroInput(0.0, com, np.zeros(3), np.eye(3), hubs, T), scene, derive.TICK_S)[2])
    # the residual with the free-air lift of the derivation's window (0.12-0.22 s) and of the same block
    k_window = float(free[int(0.12 / args.block_s):max(int(0.22 / args.block_s), 1), 4].mean() / T.sum()) \
        if args.time_s >= 0.22 else float(kappa[-1])
    blocks = []
    for b in range(n_block):
        blocks.append({
            "t_end_s": round((b + 1) * per_block * derive.TICK_S, 6),
            "thrust_N": float(conf[b, 0]), "thrust_free_N": float(free[b, 0]),
            "body_z_N": float(conf[b, 3]), "body_z_free_N": float(free[b, 3]),
            "lift_N": float(conf[b, 4]), "lift_free_N": float(free[b, 4]),
            "thrust_ratio": float(conf[b, 0] / free[b, 0]), "lift_ratio": float(conf[b, 4] / free[b, 4]),
            "residual_z_N": float(conf[b, 4] / kappa[b] - T.sum()),
            "residual_z_window_kappa_N": float(conf[b, 4] / k_window - T.sum()),
        })
    out = {"scene": args.scene, "z_com_m": args.z, "y_m": args.y, "dx_m": args.dx, "time_s": args.time_s,
           "block_s": per_block * derive.TICK_S, "box": {k: cfg[k] for k in ("half_width_m", "above_m", "below_m")},
           "reduced_model_z_N": reduced_z, "kappa_derivation_window": k_window, "blocks": blocks}
    if args.json:
        print(json.dumps(out))
        return 0
    print(f"{args.scene}, z = {args.z} m, y = {args.y} m; reduced model (static): {reduced_z:+.2f} N")
    print(f"{'t_end s':>8} {'thrust':>7} {'free':>7} {'body z':>7} {'free':>7} {'T ratio':>8} {'L ratio':>8} "
          f"{'resid N':>8} {'resid*':>7}")
    for r in blocks:
        print(f"{r['t_end_s']:8.2f} {r['thrust_N']:7.2f} {r['thrust_free_N']:7.2f} {r['body_z_N']:7.2f} "
              f"{r['body_z_free_N']:7.2f} {r['thrust_ratio']:8.4f} {r['lift_ratio']:8.4f} {r['residual_z_N']:+8.2f} "
              f"{r['residual_z_window_kappa_N']:+7.2f}")
    print("resid: the block's lift over the same block's free-air lift per commanded newton, less the command;"
          " resid*: with the free-air lift of the derivation's window (0.12-0.22 s)")
    return 0


if __name__ == "__main__":
    sys.exit(main())
