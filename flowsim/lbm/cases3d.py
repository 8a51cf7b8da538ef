"""3-D cases on D3Q19: the hovering P600 near a floor, under a ceiling, in a duct.

Every case compares the vehicle at a fixed rotor speed (the free-air hover
speed) in the confined scene with the same vehicle in free air (no surface
within ``below_m``/``above_m``, open faces all round), so the ratios are
"at equal rotor speed" as the references define them. Two ratios are
reported:

- ``thrust_ratio``: total rotor thrust (blade element from the lattice inflow),
  what Cheeseman-Bennett and Sanchez-Cuevas (K_b = 0) describe;
- ``lift_ratio``: rotor thrust plus the airframe's vertical momentum-exchange
  force (fountain under the body in ground effect, downwash on it in free
  air): what a load cell under the whole vehicle reads.

Measured with the defaults (0.04 m cells, the derivation's 2.0 / 1.6 /
2.4 m box, :data:`HALF_WIDTH_M`; 0.4 s runs averaged over their last
0.15 s; wall-function floor and airframe faces; each disk cell's blade
element at its own inflow, :data:`.rotor.DEFAULT_INFLOW`; 2026-12-21,
80-191 s a case on this 2-core machine beside other runs):

- ``ground-effect``: thrust ratios 1.196 / 1.034 / 1.006 at z/R = 1 / 2 / 4,
  inside the band (Cheeseman-Bennett - 0.01 to Sanchez-Cuevas K_b = 2 +
  0.01), so ``passed`` is true; lift ratios 1.380 / 1.149 / 1.029;
  free-air induced velocity 5.613 m/s (momentum theory 5.40);
- ``ceiling``: 1.114 / 1.033 / 1.007 at depth/R = 1 / 2 / 4;
- ``duct`` (round pipe; the box spans the pipe, the free-air reference is in
  the default box): 1.257 / 0.983 / 1.010 at floor clearance/R = 1 / 2 / 4.

These are the *developing* flow: the rotors start from rest, and over a
floor the fountain under the airframe keeps growing for another 0.5 s. At
0.0267 m the rotor ratios stay inside the band (1.174 / 1.021 / 1.018); at
0.02 m z/R = 2 falls under it (0.990), so they are not converged in the
lattice spacing. With each disk's mean inflow
(``--rotor-inflow disk``, the model before 2026-12-21) they were 1.116 /
0.996 / 1.002, under the band at z/R = 2, and fell further on finer
lattices (0.959 at 0.0267 m, 0.956 at 0.02 m). ``research/lbm/README.md`` has
the whole record: both inflows, the resolution and window table
(``research/lbm/ground-effect-resolution.json``), the four rotors without the
airframe, one disk alone and its inviscid free-wake model, the rotor
loadings and gaps, the boxes and the walls.
"""
from __future__ import annotations

import argparse
from typing import Callable

import numpy as np

from flightcore.scenes import Scene, get_scene
from flightcore.constants import G_M_S2
from flowsim.vehicle.params import P600
from . import references
from .derive import FULL
from .hover import AIRFRAME_WALL, AIRFRAME_WALLS, FLAT_WALL, build_hover, run_hover
from .rotor import DEFAULT_INFLOW, INFLOWS, LOADINGS, BladeElementRotor
from .units import LatticeUnits

R_M = P600["rotor_radius_m"]
ROTOR_DZ_M = float(P600["rotor_pos_body_m"][0, 2])  # rotor plane above the centre of mass
FREE_AIR = Scene("free-air", "no surface near the vehicle", ground_z_m=None)
_BLADE = BladeElementRotor()  # the hover rig's rotors (build_hover's default)
V_I_MT_M_S = float(references.induced_velocity_m_s(P600["mass_kg"] * G_M_S2 / 4))
#: the lattice box around the vehicle (m): half width, and how far it reaches
#: above and below the rotor plane where no ceiling or floor is nearer (the
#: derivation's, :data:`.derive.FULL`). The free-air reference hover is what
#: the box size moves: in the 1.2 / 1.0 / 2.0 m box used before 2026-12-18 its
#: rotors drew 5.39 m/s, in 1.8 / 1.0 / 2.0 m 5.43, in 2.4 / 2.0 / 4.0 m 5.45
#: and in 3.6 / 1.0 / 2.0 m 5.44 (developing flow, 0.04 m), while the hovers
#: over a floor moved by 0.01 m/s, so the thrust ratio at z/R = 2 rose from
#: 0.985 to 0.995 / 0.998 / 0.998 (``--half-width``, ``--above``, ``--below``).
#: One disk alone (no airframe) barely moved: 0.987 and 0.989 at z/R = 2 in
#: 1.2 / 1.0 / 2.0 and 2.4 / 2.0 / 4.0 m boxes.
HALF_WIDTH_M, ABOVE_M, BELOW_M = (float(FULL[k]) for k in ("half_width_m", "above_m", "below_m"))


def _free_air(units, opts, progress, z_rotor_m: float = 10.0):
    rig = build_hover(FREE_AIR, (0.0, 0.0, z_rotor_m - ROTOR_DZ_M), units=units,
                      half_width_m=opts["half_width_m"], below_m=opts["below_m"],
                      above_m=opts["above_m"], body=opts["body"], airframe_wall=opts["airframe_wall"],
                      rotor_loading=opts["rotor_loading"], rotor_inflow=opts["rotor_inflow"],
                      rotor_pos_body_m=opts["rotor_pos_body_m"])
    if progress:
        progress(f"free air: box {rig.info['box_shape']}", force=True)
    return run_hover(rig, opts["t_s"], opts["average_s"], progress, probe=opts["probe"])


def _summary(res: dict) -> dict:
    keep = ("rotor_thrust_N", "inflow_m_s", "body_force_enu_N", "total_lift_N", "steps",
            "wall_s", "mlups", "box_shape", "rotor_plane_z_m", "probe")
    return {k: res[k] for k in keep if k in res}


def hover_sweep(kind: str, distances_over_r, *, units: LatticeUnits, opts: dict,
                progress: Callable | None = None) -> dict:
    """Thrust ratios vs distance (in rotor radii) to the floor / ceiling / duct floor."""
    free = _free_air(units, opts, progress)
    t_free, l_free = float(np.sum(free["rotor_thrust_N"])), free["total_lift_N"]
    rows = []
    for d in distances_over_r:
        h = float(d) * R_M
        if kind == "ground-effect":
            scene = get_scene("ground")
            z_rotor = scene.ground_z_m + h
            kw = {}
        elif kind == "ceiling":
            scene = Scene("ceiling-only", "a ceiling, no floor nearby", ground_z_m=None, ceiling_z_m=10.0)
            z_rotor = scene.ceiling_z_m - h
            kw = {}
        elif kind == "duct":
            scene = get_scene("duct")
            z_rotor = scene.duct.z_c_m - scene.duct.half_width_m + h
            kw = {"half_width_m": scene.duct.half_width_m, "length_x_m": opts["duct_length_m"]}
        else:
            raise ValueError(f"unknown hover case {kind!r}")
        rig = build_hover(scene, (0.0, 0.0, z_rotor - ROTOR_DZ_M), units=units,
                          half_width_m=kw.get("half_width_m", opts["half_width_m"]),
                          length_x_m=kw.get("length_x_m"), below_m=opts["below_m"],
                          above_m=opts["above_m"], body=opts["body"], flat_walls=opts["flat_walls"],
                          airframe_wall=opts["airframe_wall"], rotor_loading=opts["rotor_loading"],
                          rotor_inflow=opts["rotor_inflow"], rotor_pos_body_m=opts["rotor_pos_body_m"])
        if progress:
            progress(f"{kind} at {d:g} R: box {rig.info['box_shape']}", force=True)
        res = run_hover(rig, opts["t_s"], opts["average_s"], progress, probe=opts["probe"])
        # the distance as asked: h / R_M would give 1.5000000000000002
        rows.append((float(d), float(np.sum(res["rotor_thrust_N"])), res["total_lift_N"], res))
    out = {
        "case": kind,
        "distance_over_r": [r[0] for r in rows],
        "thrust_ratio": [r[1] / t_free for r in rows],
        "lift_ratio": [r[2] / l_free for r in rows],
        "free_air": _summary(free),
        "runs": [_summary(r[3]) for r in rows],
        "dx_m": units.dx_m,
        "dt_s": units.dt_s,
        "t_s": opts["t_s"],
        "average_s": opts["average_s"],
        "airframe": opts["body"],
        "airframe_wall": opts["airframe_wall"] if opts["body"] else None,
        "flat_walls": opts["flat_walls"],
        "rotor_loading": opts["rotor_loading"],
        "rotor_inflow": opts["rotor_inflow"],
        "box_m": {"half_width": opts["half_width_m"], "above": opts["above_m"], "below": opts["below_m"]},
    }
    if opts["rotor_pos_body_m"] is not None:  # a layout study's hubs, not the P600's
        out["rotor_pos_body_m"] = np.asarray(opts["rotor_pos_body_m"], float).tolist()
    v_free = float(np.mean(free["inflow_m_s"]))
    out["induced_velocity_free_m_s"] = v_free
    out["induced_velocity_momentum_theory_m_s"] = V_I_MT_M_S
    out["induced_velocity_rel_error"] = abs(v_free - V_I_MT_M_S) / V_I_MT_M_S
    out["thrust_per_rotor_free_N"] = t_free / len(free["rotor_thrust_N"])
    return out


def ground_effect(z_over_r=(1.0, 2.0, 4.0), *, units=LatticeUnits(), progress=None, **opts) -> tuple[dict, bool]:
    res = hover_sweep("ground-effect", z_over_r, units=units, opts=_opts(opts), progress=progress)
    z = np.array(res["distance_over_r"]) * R_M
    res["z_over_r"] = res.pop("distance_over_r")
    cb = references.cheeseman_bennett(z)
    sc2 = references.sanchez_cuevas(z, 2.0)
    res["reference"] = {
        "cheeseman_bennett": cb.tolist(),
        "sanchez_cuevas_kb2": sc2.tolist(),
        "sanchez_cuevas_kb0.5": references.sanchez_cuevas(z, 0.5).tolist(),
        "sanchez_cuevas_kb0": references.sanchez_cuevas(z, 0.0).tolist(),
        # the same image-reduced inflow at this blade's hover rotor speed (not the band's edge)
        "cheeseman_bennett_equal_speed": references.cheeseman_bennett_equal_speed(
            z, lambda v: _BLADE.thrust_N(_BLADE.omega_hover_rad_s, v)).tolist(),
    }
    tr = np.array(res["thrust_ratio"])
    # band from Cheeseman-Bennett to Sanchez-Cuevas K_b = 2, with 1 % slack for
    # the time average of an unsteady wake
    inside = (tr >= cb - 0.01) & (tr <= sc2 + 0.01)
    res["thrust_ratio_in_band"] = inside.tolist()
    res["lift_ratio_in_band"] = ((np.array(res["lift_ratio"]) >= cb - 0.01)
                                 & (np.array(res["lift_ratio"]) <= sc2 + 0.01)).tolist()
    ok = bool(inside.all() and res["induced_velocity_rel_error"] <= 0.10)
    return res, ok


def ceiling(depth_over_r=(1.0, 2.0, 4.0), *, units=LatticeUnits(), progress=None, **opts) -> tuple[dict, bool]:
    res = hover_sweep("ceiling", depth_over_r, units=units, opts=_opts(opts), progress=progress)
    res["depth_over_r"] = res.pop("distance_over_r")
    res["reference"] = (
        "thrust rises under a ceiling (Sanchez-Cuevas et al. 2017/2019; Hsiao & "
        "Chirarattananon 2019): checked qualitatively, ratio > 1 and falling with depth"
    )
    tr = np.array(res["thrust_ratio"])
    ok = bool((tr > 1.0).all() and (np.diff(tr) <= 0.005).all()
              and res["induced_velocity_rel_error"] <= 0.10)
    return res, ok


def duct(floor_clearance_over_r=(1.0, 2.0, 4.0), *, units=LatticeUnits(), progress=None,
         **opts) -> tuple[dict, bool]:
    res = hover_sweep("duct", floor_clearance_over_r, units=units, opts=_opts(opts), progress=progress)
    res["floor_clearance_over_r"] = res.pop("distance_over_r")
    z = np.array(res["floor_clearance_over_r"]) * R_M
    res["reference"] = {
        "note": ("inside the duct scene's round pipe (2.4 m diameter): floor clearance "
                 "measured at the pipe's lowest line; compared with flat-ground "
                 "references at the same clearance (the pipe wall curves away, and "
                 "the pipe also confines the recirculation)"),
        "cheeseman_bennett": references.cheeseman_bennett(z).tolist(),
        "sanchez_cuevas_kb2": references.sanchez_cuevas(z, 2.0).tolist(),
    }
    tr = np.array(res["thrust_ratio"])
    ok = bool(np.isfinite(tr).all() and (tr > 0.8).all() and (tr < 1.6).all())
    return res, ok


def _opts(opts: dict) -> dict:
    base = {"t_s": 0.4, "average_s": 0.15, "half_width_m": HALF_WIDTH_M, "below_m": BELOW_M,
            "above_m": ABOVE_M, "body": True, "duct_length_m": 2.4, "flat_walls": FLAT_WALL,
            "airframe_wall": AIRFRAME_WALL, "rotor_loading": "uniform", "rotor_inflow": DEFAULT_INFLOW,
            "rotor_pos_body_m": None,  # None: the P600's hubs (build_hover)
            "probe": None}  # a measurement of the flow, run_hover's probe
    unknown = set(opts) - set(base)
    if unknown:
        raise ValueError(f"unknown options {sorted(unknown)}")
    base.update({k: v for k, v in opts.items() if v is not None})
    if base["average_s"] > base["t_s"]:
        raise ValueError("--average-s must not exceed --time-s")
    return base


# ---- command line --------------------------------------------------------
def add_parsers(sub, common, pos_float, pos_int) -> None:
    for name, what, dest in (
        ("ground-effect", "T_IGE/T_OGE of the hovering P600 vs rotor height over a floor", "z_over_r"),
        ("ceiling", "thrust ratio of the hovering P600 vs depth below a ceiling", "depth_over_r"),
        ("duct", "thrust ratio of the hovering P600 in the duct scene's round pipe", "clearance_over_r"),
    ):
        c = sub.add_parser(name, help=what)
        flag = {"z_over_r": "--z-over-r", "depth_over_r": "--depth-over-r",
                "clearance_over_r": "--clearance-over-r"}[dest]
        c.add_argument(flag, dest="distances", type=pos_float, nargs="+", default=[1.0, 2.0, 4.0],
                       help="distances in rotor radii (default 1 2 4)")
        c.add_argument("--dx", type=pos_float, default=0.04, help="lattice spacing, m (default 0.04)")
        c.add_argument("--time-s", type=pos_float, default=None, help="flow time per run, s (default 0.4)")
        c.add_argument("--average-s", type=pos_float, default=None,
                       help="averaging window at the end of each run, s (default 0.15)")
        c.add_argument("--half-width", type=pos_float, default=None,
                       help=f"box half width around the vehicle, m (default {HALF_WIDTH_M})")
        c.add_argument("--above", type=pos_float, default=None,
                       help=f"box above the rotor plane where no ceiling is nearer, m (default {ABOVE_M})")
        c.add_argument("--below", type=pos_float, default=None,
                       help=f"box below the rotor plane where no floor is nearer, m (default {BELOW_M})")
        c.add_argument("--no-body", action="store_true", help="rotors only, no airframe block")
        c.add_argument("--walls", choices=("wall-function", "slip", "wall"), default=None,
                       help="flat floors and ceilings: log-law wall function (default), free slip, "
                            "or no-slip bounce-back (the round duct's wall: a wall function with the "
                            "default, bounce-back otherwise)")
        c.add_argument("--airframe-wall", choices=AIRFRAME_WALLS, default=None,
                       help="the airframe block's faces: log-law wall function (default) or no-slip "
                            "bounce-back (before 2026-12-18)")
        c.add_argument("--rotor-loading", choices=LOADINGS, default=None,
                       help="how each disk spreads its thrust: uniform (default), the radial shape of a "
                            "constant-pitch propeller, or linear in radius (tip-heavy, for sensitivity)")
        c.add_argument("--rotor-inflow", choices=INFLOWS, default=None,
                       help=f"the inflow each disk's blade elements see: the disk's mean, one thrust a rotor "
                            f"(disk), or each cell its own (local); default {DEFAULT_INFLOW}")
        common(c)


def run(args: argparse.Namespace, progress) -> tuple[dict, bool]:
    units = LatticeUnits(dx_m=args.dx)
    if units.dx_m > R_M / 1.5:
        raise ValueError(f"--dx {args.dx} m leaves less than 1.5 cells per rotor radius ({R_M} m)")
    kw = dict(units=units, progress=progress, t_s=args.time_s, average_s=args.average_s,
              half_width_m=args.half_width, above_m=args.above, below_m=args.below, body=not args.no_body,
              flat_walls=args.walls, airframe_wall=args.airframe_wall, rotor_loading=args.rotor_loading,
              rotor_inflow=args.rotor_inflow)
    fn = {"ground-effect": ground_effect, "ceiling": ceiling, "duct": duct}[args.case]
    if args.case == "duct":
        d = get_scene("duct").duct
        too_high = [v for v in args.distances if v * R_M > 2 * d.half_width_m - 0.3]
        if too_high:
            raise ValueError(f"clearances {too_high} R put the rotors against the pipe's crown")
    return fn(tuple(args.distances), **kw)

