#!/usr/bin/env python
"""The P600's four rotors over a floor with the gap between neighbouring disks varied.

On the P600 the gap between adjacent rotor disks is 0.044 m (adjacent hubs
0.424 m apart, rotor radius 0.19 m): about one cell at the paper's 0.04 m
and two at 0.02 m. The rotors' thrust ratio at z/R = 2 from ``flowsim
validate ground-effect`` falls as the lattice gets finer while one disk
alone does not move (``research/lbm/README.md``). This tool moves the four hubs
along their arms so that the gap is what you ask for, the rotors still at
the free-air hover rotor speed and at the same height, and runs the
validation's hover sweep (:func:`flowsim.lbm.cases3d.ground_effect`, the
same box, window and walls) for each gap: free air, then the floor at each
z/R. A gap the lattice resolves lets the four wall jets' fountain rise
between the disks; a gap under a cell closes it.

    python research/tools/lbm_rotor_gap.py [--gap-m 0 0.044 0.12 0.2] [--z-over-r 2] [--dx 0.04]
        [--airframe] [--halves] [--time-s 0.4] [--average-s 0.15] [--threads N] [--json] [--out FILE] [--quiet]

Rotors only by default (``--airframe`` adds the P600's airframe block,
which does not move with the hubs). Each row gives the thrust ratio, both
thrusts, the rotors' mean inflow and the wall time; ``--halves`` adds the
inflow over each disk's half that faces the vehicle's centre and the half
that faces away (:func:`inflow_halves_m_s`). The JSON (``--json``,
``--out``) keeps the whole sweep of every gap.
"""
from __future__ import annotations

import argparse
import datetime
import sys
import time

import numpy as np

from flowsim.vehicle.params import P600

R_M = P600["rotor_radius_m"]
_HUBS = np.asarray(P600["rotor_pos_body_m"], float)
#: the P600's gap between neighbouring disks (hubs 1 and 3 are adjacent in PX4's quad-X order)
P600_GAP_M = float(np.hypot(*(_HUBS[0, :2] - _HUBS[2, :2]))) - 2 * R_M


def hubs_for_gap(gap_m: float):
    """The P600's hub positions (body FLU, m) moved along their arms so that
    neighbouring disks are ``gap_m`` apart at their closest."""
    scale = (2 * R_M + gap_m) / (P600_GAP_M + 2 * R_M)
    hubs = _HUBS.copy()
    hubs[:, :2] *= scale
    return hubs


def inflow_halves_m_s(rig) -> dict:
    """The downward velocity on the disks' cells (m/s, each cell's weight in
    the disk's inflow), over the half of each disk that faces the vehicle's
    centre and the half that faces away, averaged over the four disks (the
    gaps between neighbouring disks lie on the inboard halves' side). A
    :func:`flowsim.lbm.hover.run_hover` probe."""
    disks = rig.disks
    w_down = -rig.units.velocity_to_si(rig.sim.velocity()[..., 2])
    x, y, _ = rig.box.centres()
    centre = disks.hubs[:, :2].mean(axis=0)
    halves = {"inboard": [], "outboard": []}
    for hub, cells, weights in zip(disks.hubs, disks.cells, disks.weights):
        out = np.stack([x[cells[:, 0]], y[cells[:, 1]]], axis=1) - hub[:2]
        inward = out @ (centre - hub[:2]) > 0
        w = w_down[tuple(cells.T)]
        for key, sel in (("inboard", inward), ("outboard", ~inward)):
            halves[key].append(np.average(w[sel], weights=weights[sel]))
    return {f"inflow_{key}_m_s": float(np.mean(v)) for key, v in halves.items()}


def study(gaps_m, z_over_r, *, dx_m: float, airframe: bool, t_s: float, average_s: float, progress=print,
          halves: bool = False) -> dict:
    from flowsim.lbm import cases3d
    from flowsim.lbm.units import LatticeUnits

    units = LatticeUnits(dx_m=dx_m)
    rows = []
    for gap in gaps_m:
        hubs = hubs_for_gap(gap)
        t0 = time.perf_counter()
        say = (lambda m, force=False, g=gap: progress(f"gap {g:g} m: {m}"))
        res, _ = cases3d.ground_effect(tuple(z_over_r), units=units, progress=say, body=airframe,
                                       t_s=t_s, average_s=average_s, rotor_pos_body_m=hubs,
                                       probe=inflow_halves_m_s if halves else None)
        row = {
            "gap_m": gap,
            "gap_cells": gap / dx_m,
            "adjacent_hub_spacing_m": float(np.hypot(*(hubs[0, :2] - hubs[2, :2]))),
            "z_over_r": res["z_over_r"],
            "thrust_ratio": res["thrust_ratio"],
            "lift_ratio": res["lift_ratio"] if airframe else None,
            "thrust_free_N": float(np.sum(res["free_air"]["rotor_thrust_N"])),
            "thrust_floor_N": [float(np.sum(r["rotor_thrust_N"])) for r in res["runs"]],
            "inflow_free_m_s": float(np.mean(res["free_air"]["inflow_m_s"])),
            "inflow_floor_m_s": [float(np.mean(r["inflow_m_s"])) for r in res["runs"]],
            "cheeseman_bennett": res["reference"]["cheeseman_bennett"],
            "wall_s": time.perf_counter() - t0,
            "sweep": res,
        }
        if halves:
            for key in ("inboard", "outboard"):
                row[f"inflow_{key}_free_m_s"] = res["free_air"]["probe"][f"inflow_{key}_m_s"]
                row[f"inflow_{key}_floor_m_s"] = [r["probe"][f"inflow_{key}_m_s"] for r in res["runs"]]
        rows.append(row)
        progress(f"gap {gap:g} m ({row['gap_cells']:.2f} cells): thrust ratio "
                 + " / ".join(f"{v:.4f}" for v in row["thrust_ratio"])
                 + f" at z/R = {' / '.join(f'{z:g}' for z in row['z_over_r'])} ({row['wall_s']:.0f} s)")
    from flowsim.lbm import derive

    return {
        "what": ("the P600's four rotors (rotors only unless airframe) over a wall-function floor with "
                 "the gap between neighbouring disks varied, at the free-air hover rotor speed, in "
                 "flowsim validate ground-effect's box and window (research/tools/lbm_rotor_gap.py)"),
        "p600_gap_m": P600_GAP_M,
        "dx_m": dx_m, "airframe": airframe, "t_s": t_s, "average_s": average_s,
        "rows": rows,
        "git_commit": derive._git_commit(),
        "date_utc": datetime.datetime.now(datetime.timezone.utc).isoformat(timespec="seconds"),
    }


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--gap-m", type=float, nargs="+", default=[0.0, P600_GAP_M, 0.12, 0.2], metavar="G",
                    help=f"gaps between neighbouring disks, m (default 0, the P600's {P600_GAP_M:.3f}, 0.12, 0.2)")
    ap.add_argument("--z-over-r", type=float, nargs="+", default=[2.0], metavar="Z",
                    help="floor distances in rotor radii (default 2)")
    ap.add_argument("--dx", type=float, default=0.04, help="lattice spacing, m (default 0.04)")
    ap.add_argument("--airframe", action="store_true", help="add the P600's airframe block (default rotors only)")
    ap.add_argument("--halves", action="store_true",
                    help="also measure each disk's inflow over the half facing the vehicle's centre and the half "
                         "facing away")
    ap.add_argument("--time-s", type=float, default=0.4, help="flow time per hover, s (default 0.4)")
    ap.add_argument("--average-s", type=float, default=0.15, help="averaging window at the end, s (default 0.15)")
    ap.add_argument("--threads", type=int, default=None, help="lattice threads (default: numba's, every core)")
    ap.add_argument("--json", action="store_true", help="print one JSON object")
    ap.add_argument("--quiet", action="store_true", help="no progress on stderr")
    ap.add_argument("--out", default=None, help="also write the JSON to this file")
    args = ap.parse_args(argv)
    r_m = R_M
    if not (args.dx > 0 and 0 < args.average_s <= args.time_s):
        ap.error("need --dx > 0 and 0 < --average-s <= --time-s")
    if args.dx > r_m / 1.5:
        ap.error(f"--dx {args.dx} m leaves less than 1.5 cells per rotor radius ({r_m} m)")
    if any(g < 0 or g > 2.0 for g in args.gap_m):
        ap.error("--gap-m: each gap must lie in [0, 2] m (a negative gap overlaps the disks)")
    if not all(z * r_m >= 2 * args.dx for z in args.z_over_r):
        ap.error(f"--z-over-r: each floor must lie at least two cells ({2 * args.dx:g} m) below the rotors")
    if args.threads is not None and args.threads < 1:
        ap.error("--threads must be at least 1")
    if args.threads is not None:
        from flowsim.lbm import set_threads

        set_threads(args.threads)
    say = (lambda m: None) if args.quiet else (lambda m: print(m, file=sys.stderr, flush=True))
    try:
        res = study(args.gap_m, args.z_over_r, dx_m=args.dx, airframe=args.airframe, t_s=args.time_s,
                    average_s=args.average_s, progress=say, halves=args.halves)
    except FloatingPointError as exc:
        print(f"lbm_rotor_gap: {exc}", file=sys.stderr)
        return 1
    from flowsim.lbm.records import write_record

    text = write_record(res, args.out)
    if args.json:
        print(text)
        return 0
    for row in res["rows"]:
        split = ("" if not args.halves else
                 f" (inboard / outboard halves {row['inflow_inboard_free_m_s']:.3f} / "
                 f"{row['inflow_outboard_free_m_s']:.3f}; over the floor "
                 + ", ".join(f"{a:.3f} / {b:.3f}" for a, b in zip(row["inflow_inboard_floor_m_s"],
                                                                 row["inflow_outboard_floor_m_s"])) + ")")
        print(f"gap {row['gap_m']:.3f} m ({row['gap_cells']:.2f} cells, hubs {row['adjacent_hub_spacing_m']:.3f} m "
              f"apart): free air {row['thrust_free_N']:.2f} N, inflow {row['inflow_free_m_s']:.3f} m/s; "
              + "; ".join(f"z/R {z:g}: thrust ratio {t:.4f} (CB {cb:.4f}), inflow {v:.3f} m/s"
                          for z, t, cb, v in zip(row["z_over_r"], row["thrust_ratio"], row["cheeseman_bennett"],
                                                 row["inflow_floor_m_s"])) + split)
    return 0


if __name__ == "__main__":
    sys.exit(main())
