#!/usr/bin/env python
"""How the lattice box's size moves the LBM residual: the derivation's nodes in growing boxes.

Hovers the P600 at the hover rotor speed on the derivation's lattice box
(:class:`flowsim.lbm.derive.Run`, the derivation's run length and window) in
free air, over a floor at 4, 2 and 1 R and under a ceiling at 2 R, for each
box given, and prints per box the free-air kappa (lift per commanded newton),
each node's rotor thrust, lift ratio to free air and the vertical residual
as the derivation defines it (lift over kappa, less the commanded thrust).
Where the numbers stop moving as the box grows, the box is large enough;
``research/lbm/domain-study.json`` is this tool's output at 0.04 m.

    python research/tools/lbm_domain.py [--boxes 1.0:0.8:1.2,1.5:1.2:1.8,2.0:1.6:2.4,2.4:2.0:3.0]
        [--dx 0.04] [--time-s 0.22] [--average-s 0.10] [--threads 2] [--json] [--out FILE] [--quiet]
"""
from __future__ import annotations

import argparse
import datetime
import sys
import time


DEFAULT_BOXES = "1.0:0.8:1.2,1.5:1.2:1.8,2.0:1.6:2.4,2.4:2.0:3.0"


def parse_boxes(text: str) -> list[tuple[float, float, float]]:
    """'hw:above:below,...' (m) -> [(hw, above, below), ...]; positive finite numbers."""
    boxes = []
    for item in text.split(","):
        parts = item.strip().split(":")
        try:
            box = tuple(float(p) for p in parts)
        except ValueError:
            raise ValueError(f"box {item!r} is not HALF_WIDTH:ABOVE:BELOW in metres") from None
        if len(box) != 3 or not all(0 < v < 1e3 for v in box):
            raise ValueError(f"box {item!r} is not HALF_WIDTH:ABOVE:BELOW, three positive lengths in metres")
        boxes.append(box)
    return boxes


def nodes(r_m: float) -> dict[str, tuple]:
    """The nodes: label -> (floor clearance h, roof clearance c, wall w) of the rotor plane, m."""
    return {"free air": (None, None, None), "floor 4 R": (4 * r_m, None, None), "floor 2 R": (2 * r_m, None, None),
            "floor 1 R": (r_m, None, None), "ceiling 2 R": (None, 2 * r_m, None)}


def study(boxes, dx_m: float, t_s: float, average_s: float, progress=print) -> dict:
    import numpy as np

    from flowsim.lbm import derive
    from flowsim.lbm.rotor import BladeElementRotor
    from flowsim.lbm.units import LatticeUnits

    units, blade = LatticeUnits(dx_m=dx_m), BladeElementRotor()
    T_h = blade.thrust_hover_N
    n_run = int(round(t_s / derive.TICK_S))
    n_avg = max(1, int(round(average_s / derive.TICK_S)))
    rows = []
    for hw, above, below in boxes:
        cfg = dict(derive.FULL, dx_m=dx_m, half_width_m=hw, above_m=above, below_m=below)
        t0 = time.perf_counter()
        got = {}
        for label, (h, c, w) in nodes(derive.R_M).items():
            scene, com = derive.node_scene(h, c, w)
            run = derive.Run(scene, com, cfg, units, blade)
            s = run.ticks(n_run)[-n_avg:]
            got[label] = {"rotor_thrust_N": float(s[:, 0].mean()), "lift_N": float(s[:, 4].mean()),
                          "box_cells": [int(v) for v in run.dom.box.shape]}
        kappa = got["free air"]["lift_N"] / (4 * T_h)
        for g in got.values():
            g["lift_ratio"] = g["lift_N"] / got["free air"]["lift_N"]
            g["residual_N"] = g["lift_N"] / kappa - 4 * T_h
        row = {"box_m": {"half_width": hw, "above": above, "below": below}, "kappa": kappa, "nodes": got,
               "wall_s": round(time.perf_counter() - t0, 1)}
        rows.append(row)
        progress(f"box {hw:g} / {above:g} / {below:g} m: kappa {kappa:.4f}, residual "
                 + ", ".join(f"{k} {g['residual_N']:+.2f} N" for k, g in got.items() if k != "free air")
                 + f" ({row['wall_s']:.0f} s)")
    return {"what": "derivation nodes (research/tools/lbm_domain.py) in growing lattice boxes",
            "dx_m": dx_m, "run_s": t_s, "average_s": average_s, "commanded_N": 4 * T_h,
            "git_commit": derive._git_commit(), "rows": rows,
            "date_utc": datetime.datetime.now(datetime.timezone.utc).isoformat(timespec="seconds")}


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--boxes", default=DEFAULT_BOXES,
                    help=f"boxes as HALF_WIDTH:ABOVE:BELOW in m, comma separated (default {DEFAULT_BOXES})")
    ap.add_argument("--dx", type=float, default=0.04, help="lattice spacing, m (default 0.04)")
    ap.add_argument("--time-s", type=float, default=None, help="flow time per hover, s (default: the derivation's)")
    ap.add_argument("--average-s", type=float, default=None, help="averaging window, s (default: the derivation's)")
    ap.add_argument("--threads", type=int, default=None, help="lattice threads (default: numba's, every core)")
    ap.add_argument("--json", action="store_true", help="print one JSON object")
    ap.add_argument("--quiet", action="store_true", help="no progress on stderr")
    ap.add_argument("--out", default=None, help="also write the JSON to this file")
    args = ap.parse_args(argv)
    try:
        boxes = parse_boxes(args.boxes)
    except ValueError as exc:
        ap.error(str(exc))
    from flowsim.lbm import derive

    t_s = args.time_s if args.time_s is not None else derive.FULL["t_s"]
    avg = args.average_s if args.average_s is not None else derive.FULL["average_s"]
    if not (args.dx > 0 and 0 < avg <= t_s) or (args.threads is not None and args.threads < 1):
        ap.error("need --dx > 0, 0 < --average-s <= --time-s and --threads >= 1")
    if args.dx > derive.R_M / 1.5:
        ap.error(f"--dx {args.dx} m leaves less than 1.5 cells per rotor radius ({derive.R_M} m)")
    if args.threads is not None:
        from flowsim.lbm import set_threads

        set_threads(args.threads)
    say = (lambda m: None) if args.quiet else (lambda m: print(m, file=sys.stderr, flush=True))
    res = study(boxes, args.dx, t_s, avg, progress=say)
    from flowsim.lbm.records import write_record

    text = write_record(res, args.out)
    if args.json:
        print(text)
    else:
        for row in res["rows"]:
            b = row["box_m"]
            print(f"{b['half_width']:4.1f} {b['above']:4.1f} {b['below']:4.1f}  kappa {row['kappa']:.4f}  "
                  + "  ".join(f"{k}: {g['residual_N']:+.2f} N" for k, g in row["nodes"].items() if k != "free air"))
    return 0


if __name__ == "__main__":
    sys.exit(main())
