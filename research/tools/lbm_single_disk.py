#!/usr/bin/env python
"""One rotor disk alone over a floor: the LBM's ground effect against Cheeseman-Bennett.

The P600's thrust ratio from ``flowsim validate ground-effect`` mixes four
rotors, the fountain between them and the airframe block. This tool takes
the simplest case the image-theory curve is written for: one blade-element
actuator disk (:class:`flowsim.lbm.rotor.ActuatorDisks`) at the hover rotor
speed, no airframe, hovering in free air and over a flat floor at each z/R.
It prints the thrust ratio T_IGE / T_OGE at equal rotor speed beside
Cheeseman-Bennett at equal power and at equal speed
(:func:`flowsim.lbm.references.cheeseman_bennett_equal_speed`; both at the
disk's height on the lattice, a whole number of cells), the inflow
the disk drew, and two numbers of the flow around it, averaged over the
window in the vertical plane through the disk's axis:

- ``down_1r_above_m_s``: the mean downward velocity over the disk's
  footprint one radius above it (how hard the air is drawn down from above);
- ``radial_2r_m_s``: the mean radial velocity two radii from the axis, from
  half a radius above the floor (over the wall jet, which is thinner) up to
  the rotor plane (negative: air flowing in towards the slipstream), and
  ``radial_2r_free_air_m_s`` the same at the same depths under the disk in
  free air, where the free wake draws air in as well;
- gauge pressures (Pa, against the open faces' nominal pressure), all
  averaged over the footprint in that plane but the first:
  ``p_top_Pa``, the still air under the top face (the open faces hold the
  velocity and let little mass through, so the box's still air can sit a few
  pascals under them); ``p_1r_above_Pa`` and ``p_total_1r_above_Pa`` (with
  the mean flow's dynamic pressure) one radius above the disk; and
  ``p_above_disk_Pa``, ``p_below_disk_Pa`` 1.5 cells above and below the
  rotor plane, just outside the cell layers the disk's force is spread on;
- ``w_down_inner_m_s``, ``w_down_edge_m_s``, ``w_down_outside_m_s``: the
  mean downward velocity on those cell layers inside 0.7 R, from 0.7 R to
  R and from R to 1.5 R (negative: air rising past the edge), and
  ``w_down_by_radius`` the same in 0.1 R rings ([from, to, m/s], the rings
  that hold a cell centre), to see where over the disk the floor changes
  the inflow.

    python research/tools/lbm_single_disk.py [--z-over-r 1 2 4] [--dx 0.04] [--time-s 0.4] [--average-s 0.15]
        [--half-width 1.2] [--above 1.0] [--below 2.0] [--walls wall-function|slip|wall]
        [--smagorinsky 0.17] [--loading uniform|propeller|linear] [--inflow local|disk]
        [--u-ref-lattice 0.1] [--threads N] [--json] [--out FILE] [--quiet]

``--loading`` spreads the disk's thrust (always the blade's thrust at the
disk's mean inflow) evenly (the default), in the radial shape of a
constant-pitch propeller, or linearly growing with radius
(:data:`flowsim.lbm.rotor.LOADINGS`). ``--inflow``: each cell's blade
element at its own inflow (``local``, flowsim's default) or one thrust at
the disk's mean inflow (``disk``, the default before 2026-12-21;
:data:`flowsim.lbm.rotor.INFLOWS`). ``--u-ref-lattice`` sets the lattice
velocity that stands for 40 m/s (flowsim's 0.1): half of it halves the
lattice Mach number of the flow and the time step (twice the steps), which
shows whether the lattice's compressibility moves the ratios.
"""
from __future__ import annotations

import argparse
import datetime
import sys
import time


FLOOR_KINDS = ("wall-function", "slip", "wall")
FIELD_SAMPLES = 30  # velocity snapshots over the averaging window


def hover_disk(z_over_r, *, dx_m: float, t_s: float, average_s: float, half_width_m: float, above_m: float,
               below_m: float, walls: str, smagorinsky: float, loading: str = "uniform",
               u_ref_lattice: float | None = None, inflow: str | None = None) -> dict:
    """One disk at the hover rotor speed; ``z_over_r`` None for free air.

    The floor (when there is one) is the box's bottom face, ``z_over_r * R``
    below the disk; without one the box reaches ``below_m`` below it, where
    the face is open, as are the sides and the top."""
    import numpy as np

    from flowsim.lbm.geometry import Box
    from flowsim.lbm.rotor import DEFAULT_INFLOW, ActuatorDisks, BladeElementRotor
    from flowsim.lbm.solver import LBMSolver
    from flowsim.lbm.units import LatticeUnits

    units = LatticeUnits(dx_m=dx_m) if u_ref_lattice is None else LatticeUnits(dx_m=dx_m, u_ref_lattice=u_ref_lattice)
    blade = BladeElementRotor()
    r_m = blade.radius_m
    n_xy = int(round(2 * half_width_m / dx_m))
    n_below = int(round((below_m if z_over_r is None else z_over_r * r_m) / dx_m))
    nz = n_below + int(round(above_m / dx_m))
    z_disk = n_below * dx_m  # on a cell face: the floor face to the disk is a whole number of cells
    box = Box((-n_xy * dx_m / 2, -n_xy * dx_m / 2, 0.0), (n_xy, n_xy, nz), dx_m)
    kinds = {f: "open" for f in ("x-", "x+", "y-", "y+", "z-", "z+")}
    if z_over_r is not None:
        kinds["z-"] = walls
    sim = LBMSolver(box.shape, units.nu_lattice, boundaries=kinds, smagorinsky=smagorinsky)
    disk = ActuatorDisks(sim, box, units, np.array([[0.0, 0.0, z_disk]]), blade.omega_hover_rad_s, blade,
                         loading=loading, inflow=DEFAULT_INFLOW if inflow is None else inflow)
    n_total, n_avg = units.steps(t_s), min(units.steps(t_s), units.steps(average_s))
    every = max(1, n_avg // FIELD_SAMPLES)
    thrust = inflow = 0.0
    plane, p_plane, n_plane = None, None, 0
    x, y, z = box.centres()
    layers = np.abs(z - z_disk) < dx_m  # the cell layers the disk's force lies on
    w_disk = np.zeros((n_xy, n_xy))  # mean downward velocity over those layers, summed over snapshots
    t0 = time.perf_counter()
    for k in range(n_total):
        disk.step_forces()
        sim.step(1)
        if k >= n_total - n_avg:
            thrust += disk.thrust_N[0]
            inflow += disk.inflow_m_s[0]
            if (n_total - 1 - k) % every == 0:
                v3 = sim.velocity()
                w_disk -= v3[:, :, layers, 2].mean(axis=2)
                v = v3[:, n_xy // 2, :, :]  # the x-z plane through the axis
                rho = sim.density()[:, n_xy // 2, :]
                plane = v.copy() if plane is None else plane + v
                p_plane = rho - 1.0 if p_plane is None else p_plane + (rho - 1.0)
                n_plane += 1
    wall = time.perf_counter() - t0
    if not sim.is_finite():
        raise FloatingPointError(f"the flow diverged (z/R {z_over_r}, dx {dx_m} m, C_s {smagorinsky}, "
                                 f"{loading} loading)")
    plane = units.velocity_to_si(plane / n_plane)
    # gauge pressure (Pa): rho' c_s^2 in lattice units, c_s^2 = 1/3
    p_pa = (p_plane / n_plane) / 3.0 * units.rho_kg_m3 * (dx_m / units.dt_s) ** 2
    foot = np.abs(x) < r_m
    k_above = int(np.argmin(np.abs(z - (z_disk + r_m))))
    out = {"rotor_thrust_N": thrust / n_avg, "inflow_m_s": inflow / n_avg,
           "down_1r_above_m_s": float(-plane[foot, k_above, 2].mean()),
           "disk_height_m": z_disk if z_over_r is not None else None,
           "box_cells": [int(v) for v in box.shape], "wall_s": round(wall, 1)}
    # pressure over the footprint one radius above (static, and total with the
    # mean flow's dynamic pressure) and 1.5 cells above and below the rotor plane
    k_up, k_down = int(np.argmin(np.abs(z - (z_disk + 1.5 * dx_m)))), int(np.argmin(np.abs(z - (z_disk - 1.5 * dx_m))))
    q_pa = 0.5 * units.rho_kg_m3 * (plane[foot, k_above] ** 2).sum(axis=-1)
    out["p_1r_above_Pa"] = float(p_pa[foot, k_above].mean())
    out["p_total_1r_above_Pa"] = float((p_pa[foot, k_above] + q_pa).mean())
    out["p_above_disk_Pa"] = float(p_pa[foot, k_up].mean())
    out["p_below_disk_Pa"] = float(p_pa[foot, k_down].mean())
    out["p_top_Pa"] = float(p_pa[:, -1].mean())  # the still air under the top face
    # the downward velocity on the disk's layers by radius: its inner part,
    # its edge ring and the ring outside it, and in 0.1 R bins
    w_disk = units.velocity_to_si(w_disk / n_plane)
    r_over_r = np.hypot(x[:, None], y[None, :]) / r_m
    for key, lo, hi in (("inner", 0.0, 0.7), ("edge", 0.7, 1.0), ("outside", 1.0, 1.5)):
        out[f"w_down_{key}_m_s"] = float(w_disk[(r_over_r >= lo) & (r_over_r < hi)].mean())
    out["w_down_by_radius"] = [[round(0.1 * b, 1), round(0.1 * b + 0.1, 1), float(w_disk[sel].mean())]
                               for b in range(15) if (sel := (r_over_r >= 0.1 * b) & (r_over_r < 0.1 * b + 0.1)).any()]
    # radial velocity at r = 2 R below the disk, both sides averaged (x > 0:
    # outward is +u_x; x < 0: -u_x), by depth under the rotor plane
    i_pos, i_neg = int(np.argmin(np.abs(x - 2 * r_m))), int(np.argmin(np.abs(x + 2 * r_m)))
    below = z <= z_disk
    u_r = 0.5 * (plane[i_pos, below, 0] - plane[i_neg, below, 0])
    out["radial_2r_profile"] = [[round(float(z_disk - zz), 6), float(u)] for zz, u in zip(z[below], u_r)]
    return out


def radial_band_m_s(profile, depth_max_m: float):
    """Mean of a ``radial_2r_profile`` from the rotor plane down to ``depth_max_m`` under it."""
    vals = [u for depth, u in profile if depth <= depth_max_m + 1e-9]
    return sum(vals) / len(vals) if vals else float("nan")


def study(z_over_r, progress=print, **cfg) -> dict:
    from flowsim.lbm import references
    from flowsim.lbm.rotor import BladeElementRotor

    blade = BladeElementRotor()
    r_m = blade.radius_m
    rows, free = [], None
    for zr in [None, *z_over_r]:
        res = hover_disk(zr, **cfg)
        label = "free air" if zr is None else f"z/R {zr:g}"
        if zr is None:
            free = res
        else:
            res["z_over_r"] = zr
            res["thrust_ratio"] = res["rotor_thrust_N"] / free["rotor_thrust_N"]
            res["inflow_ratio"] = res["inflow_m_s"] / free["inflow_m_s"]
            # over the wall jet (half a radius above the floor and up), and free air at the same depths
            depth = res["disk_height_m"] - 0.5 * r_m
            res["radial_2r_m_s"] = radial_band_m_s(res["radial_2r_profile"], depth)
            res["radial_2r_free_air_m_s"] = radial_band_m_s(free["radial_2r_profile"], depth)
            rows.append(res)
        progress(f"{label}: thrust {res['rotor_thrust_N']:.3f} N, inflow {res['inflow_m_s']:.3f} m/s, "
                 f"1 R above {res['down_1r_above_m_s']:.2f} m/s down ({res['wall_s']:.0f} s)")
    z_m = [r["disk_height_m"] for r in rows]  # the references at the lattice's heights (whole cells)
    return {
        "what": "one BEM actuator disk, no airframe, at the hover rotor speed, over a floor (research/tools/lbm_single_disk.py)",
        "settings": dict(cfg), "radius_m": r_m, "free_air": free, "rows": rows,
        "z_over_r": list(z_over_r), "z_over_r_lattice": [z / r_m for z in z_m],
        "thrust_ratio": [r["thrust_ratio"] for r in rows],
        "cheeseman_bennett_equal_power": references.cheeseman_bennett(z_m).tolist(),
        "cheeseman_bennett_equal_speed": references.cheeseman_bennett_equal_speed(
            z_m, lambda v: blade.thrust_N(blade.omega_hover_rad_s, v)).tolist(),
        "momentum_inflow_m_s": float(references.induced_velocity_m_s(free["rotor_thrust_N"], r_m)),
        "git_commit": _git_commit(),
        "date_utc": datetime.datetime.now(datetime.timezone.utc).isoformat(timespec="seconds"),
    }


def run_and_report(study, args, cfg: dict, *, name: str, detail) -> int:
    """Run ``study(args.z_over_r, progress=..., **cfg)`` with progress on
    stderr unless ``args.quiet``, and :func:`emit` its result; a diverged
    flow is a message and exit status 1. ``research/tools/vortex_ring_disk.py`` ends
    so too."""
    say = (lambda m: None) if args.quiet else (lambda m: print(m, file=sys.stderr, flush=True))
    try:
        res = study(args.z_over_r, progress=say, **cfg)
    except FloatingPointError as exc:
        print(f"{name}: {exc}", file=sys.stderr)
        return 1
    emit(res, as_json=args.json, out=args.out, detail=detail)
    return 0


def emit(res: dict, *, as_json: bool, out, detail) -> None:
    """Write ``res`` to the file ``out`` (when given) and print it: as JSON,
    or as the free air's inflow and one line per height with the thrust
    ratio beside Cheeseman-Bennett, the inflow ratio and ``detail(row, res)``
    (the rest of the line)."""
    from flowsim.lbm.records import write_record

    text = write_record(res, out)
    if as_json:
        print(text)
        return
    print(f"free air: inflow {res['free_air']['inflow_m_s']:.3f} m/s (momentum theory "
          f"{res['momentum_inflow_m_s']:.3f})")
    for row, cbp, cbs in zip(res["rows"], res["cheeseman_bennett_equal_power"], res["cheeseman_bennett_equal_speed"]):
        print(f"z/R {row['z_over_r']:4g}: thrust ratio {row['thrust_ratio']:.4f} (CB {cbp:.4f} at equal power, "
              f"{cbs:.4f} at equal speed), inflow x {row['inflow_ratio']:.4f}" + detail(row, res))


def _git_commit():
    from flowsim.lbm import derive

    return derive._git_commit()


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--z-over-r", type=float, nargs="+", default=[1.0, 2.0, 4.0], metavar="Z",
                    help="floor distances in rotor radii (default 1 2 4)")
    ap.add_argument("--dx", type=float, default=0.04, help="lattice spacing, m (default 0.04)")
    ap.add_argument("--time-s", type=float, default=0.4, help="flow time per hover, s (default 0.4)")
    ap.add_argument("--average-s", type=float, default=0.15, help="averaging window at the end, s (default 0.15)")
    ap.add_argument("--half-width", type=float, default=1.2, help="box half width, m (default 1.2)")
    ap.add_argument("--above", type=float, default=1.0, help="box above the disk, m (default 1.0)")
    ap.add_argument("--below", type=float, default=2.0, help="box below the disk in free air, m (default 2.0)")
    ap.add_argument("--walls", choices=FLOOR_KINDS, default="wall-function",
                    help="the floor: log-law wall function (default), free slip, or no-slip bounce-back")
    ap.add_argument("--smagorinsky", type=float, default=None, help="Smagorinsky constant (default flowsim's, 0.17)")
    ap.add_argument("--loading", default="uniform",
                    help="how the disk spreads its thrust: uniform (default), propeller, linear")
    ap.add_argument("--inflow", default=None,
                    help="the inflow the blade elements see: the disk's mean (disk) or each cell its own "
                         "(local); default flowsim's (flowsim.lbm.rotor.DEFAULT_INFLOW)")
    ap.add_argument("--u-ref-lattice", type=float, default=None,
                    help="lattice velocity that stands for 40 m/s (default flowsim's, 0.1): half of it halves "
                         "the lattice Mach number and the time step")
    ap.add_argument("--threads", type=int, default=None, help="lattice threads (default: numba's, every core)")
    ap.add_argument("--json", action="store_true", help="print one JSON object")
    ap.add_argument("--quiet", action="store_true", help="no progress on stderr")
    ap.add_argument("--out", default=None, help="also write the JSON to this file")
    args = ap.parse_args(argv)
    from flowsim.lbm.hover import SMAGORINSKY_C
    from flowsim.lbm.rotor import DEFAULT_INFLOW, INFLOWS, LOADINGS, BladeElementRotor
    from flowsim.lbm.units import LatticeUnits

    u_lat = LatticeUnits().u_ref_lattice if args.u_ref_lattice is None else args.u_ref_lattice
    r_m = BladeElementRotor().radius_m
    c_s = SMAGORINSKY_C if args.smagorinsky is None else args.smagorinsky
    if not (args.dx > 0 and 0 < args.average_s <= args.time_s):
        ap.error("need --dx > 0 and 0 < --average-s <= --time-s")
    if args.dx > r_m / 1.5:
        ap.error(f"--dx {args.dx} m leaves less than 1.5 cells per rotor radius ({r_m} m)")
    if not all(z * r_m >= 2 * args.dx for z in args.z_over_r):
        ap.error(f"--z-over-r: each floor must lie at least two cells ({2 * args.dx:g} m) below the disk")
    if not (args.half_width >= 2 * r_m and args.above >= 2 * args.dx and args.below >= 2 * args.dx):
        ap.error(f"the box must reach at least 2 R ({2 * r_m:g} m) to each side and two cells above and below")
    if args.loading not in LOADINGS:
        ap.error(f"--loading must be one of {', '.join(LOADINGS)}, not {args.loading!r}")
    inflow = DEFAULT_INFLOW if args.inflow is None else args.inflow
    if inflow not in INFLOWS:
        ap.error(f"--inflow must be one of {', '.join(INFLOWS)}, not {inflow!r}")
    if not 0 <= c_s < 1 or (args.threads is not None and args.threads < 1):
        ap.error("need 0 <= --smagorinsky < 1 and --threads >= 1")
    if not 0 < u_lat <= 0.3:
        ap.error("--u-ref-lattice must lie in (0, 0.3]: the lattice's velocities stay well under its sound speed")
    if args.threads is not None:
        from flowsim.lbm import set_threads

        set_threads(args.threads)
    cfg = dict(dx_m=args.dx, t_s=args.time_s, average_s=args.average_s, half_width_m=args.half_width,
               above_m=args.above, below_m=args.below, walls=args.walls, smagorinsky=c_s, loading=args.loading,
               u_ref_lattice=u_lat, inflow=inflow)
    return run_and_report(study, args, cfg, name="lbm_single_disk", detail=lambda row, res: (
        f", 1 R above {row['down_1r_above_m_s']:.2f} m/s down (free air "
        f"{res['free_air']['down_1r_above_m_s']:.2f}), at 2 R radial {row['radial_2r_m_s']:+.2f} m/s "
        f"(free air {row['radial_2r_free_air_m_s']:+.2f}); pressure against the still air "
        f"{row['p_above_disk_Pa'] - row['p_top_Pa']:+.2f} Pa above the disk, "
        f"{row['p_below_disk_Pa'] - row['p_top_Pa']:+.2f} below (free air "
        f"{res['free_air']['p_above_disk_Pa'] - res['free_air']['p_top_Pa']:+.2f}, "
        f"{res['free_air']['p_below_disk_Pa'] - res['free_air']['p_top_Pa']:+.2f})"))


if __name__ == "__main__":
    sys.exit(main())
