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

Ground effect, measured (0.04 m cells, P600 at the hover rotor speed,
``flowsim validate ground-effect``, 89 s here): thrust ratios 1.116 / 0.996 /
1.002 at z/R = 1 / 2 / 4, outside the band (Cheeseman-Bennett - 0.01 to
Sanchez-Cuevas K_b = 2 + 0.01) at z/R = 2, by 0.010, so ``passed`` is false;
lift ratios 1.298 / 1.123 / 1.027, inside at z/R = 2 and 4; free-air induced
velocity 5.44 m/s (momentum theory 5.40). That is in the 2.0 / 1.6 / 2.4 m
box (:data:`HALF_WIDTH_M`); in the 1.2 / 1.0 / 2.0 m box of before
2026-12-18, where the free-air reference drew 5.39 m/s, they were 1.104 /
0.985 / 0.994 and 1.285 / 1.110 / 1.018 (the table below gives each row's
box). The airframe block's faces are
wall functions (:data:`.hover.AIRFRAME_WALL`); with the no-slip block of
before 2026-12-18 (``--airframe-wall wall``, small box) the thrust ratios
were 1.095 / 1.008 / 1.001, inside the band, and the lift ratios 1.293 /
1.142 / 1.050.
The floor is a *wall function* (:class:`~flowsim.lbm.solver.LBMSolver`
``"wall-function"``: specular reflection plus Reichardt's log-law shear at
the first cell). Over a no-slip floor (halfway bounce-back, ``--walls
wall``, no-slip block) the ratios were 1.063 / 0.974 / 0.998, and 0.903 at
z/R = 2 with 0.02 m cells: the first cell sits at y+ of several hundred, where
bounce-back with the Smagorinsky eddy viscosity shears the wall jet with a
stress of order C_s^2 U^2 whatever the resolution, 10-40 times the log law's
(0.07 m^2/s^2 for a 5 m/s jet at 0.02 m); the jet dies within a few radii,
lifts off and is re-ingested by the rotors. A free-slip floor (``--walls
slip``) gives 1.095 / 1.009 / 1.000, the log-law stress being that small.
One BEM disk alone (no fountain between rotors, no airframe;
``tools/lbm_single_disk.py``, 1.2 / 1.0 / 2.0 m box, developing flow) at
z/R = 1 / 2 / 4 gives 1.018 / 0.988 / 0.996 over the wall-function floor
at 0.04 m, 1.026 / 0.987 / 0.996 at 0.0267 m and 1.017 / 0.987 / 0.996 at
0.02 m (CB 1.067 / 1.016 / 1.004 at the nominal heights; the tool takes it
at the disk's height on each lattice): a single disk falls short of the
image-theory curve at every spacing, by the same amount. The quad without
its airframe (``--no-body``, default box) gives 1.113 / 1.000 / 0.995: its
neighbours' images add 0.012 at z/R = 2, where Sanchez-Cuevas's K_b = 0
terms add 0.030. Part of the gap is the curve's own premise:
Cheeseman-Bennett's 1/(1 - (R/4z)^2) holds at equal power, and at equal
rotor speed this blade (C_T falling with the inflow ratio) gains less from
the same image-reduced inflow, 1.053 / 1.013 / 1.003
(:func:`.references.cheeseman_bennett_equal_speed`). The rest of the gap,
0.007-0.030, is open. It is not the box, the window, the floor's wall model,
the closure's constant or the resolution: the disk alone in a 2.4 / 2.0 /
4.0 m box gives 1.019 / 0.989 / 0.997 (developing) and 1.018 / 0.985 /
0.992 (settled, 1.2 s; the same to 0.001 over a free-slip floor), with
C_s = 0.10 1.003 / 0.989 / 0.995 (C_s = 0.06 diverges), and the three
spacings above agree to 0.001 at z/R = 2. A third of the eddy viscosity
(C_s = 0.10) or a quarter of it at equal strain (0.02 m cells) leaves the
ratio where it is, so the reading given here before (the lattice's free
wake mixing at a low effective Reynolds number) does not hold. What the flow
does show: over a floor the disk draws 0.9 % *more* inflow at z/R = 2 than
in free air (developing; 1.1 % settled), where image theory takes 1.6 % off,
and the air one radius above it comes down faster, 1.47 m/s against 1.34 in
free air at 0.04 m (1.60 at z/R = 1, 1.37 at z/R = 4; 1.42 against 1.30 at
0.02 m; ``docs/lbm/single-disk.json``), while at 2 R from the
axis, between the wall jet and the rotor plane, air flows in towards the
slipstream a little faster than in free air (-0.39 against -0.33 m/s). The
floor feeds the disk from above more than it blocks it from below, and it
does so at the disk's edge (the downward velocity on the disk's cell
layers, ``single-disk.json`` ``radial``): inside 0.7 R the floor slows the inflow
at every height, at z/R = 2 by 1.0 % at 0.04 m and 1.3 % at 0.02 m (image
theory takes 1.6 % off at equal power), while on the edge ring from 0.7 R
to R it speeds it up, by 4.1 % at both spacings. In free air the air
rises round the disk's edge (0.6-0.8 m/s on average from R to 1.5 R, up
to 1.4 m/s just past it at 0.02 m); over the floor it rises less (0.3-0.6
m/s at z/R = 2). The thrust follows the whole disk's mean inflow, in which
the ring is half the area: the shortfall is the edge's. An inviscid model
of the same disk (``tools/vortex_ring_disk.py``,
``docs/lbm/vortex-ring-disk.json``: its wake as vortex rings shed from the
edge, moving with what they and their mirror images under the floor
induce, the same blade at the same speed) falls short the same way: 1.028 /
0.993 / 0.999 at z/R = 1 / 2 / 4 with a 0.05 R ring core, whose free-air
inflow is momentum theory's, and 1.020 / 0.985 / 0.995 with a 0.1 R one,
its inflow inside 0.7 R 1.1 % lower at z/R = 2 and on the edge ring 3.4 %
higher. So one disk's shortfall is what a uniformly loaded disk with a
free wake does, not a fault of the lattice; Cheeseman-Bennett's point
source and its image have no wake, and the wake's edge is where both
models part from it.
Nor is it the open faces, which hold the velocity and let little mass
through, so that the box's still air floats 5-11 Pa under their nominal
pressure in the 1.2 / 1.0 / 2.0 m box: in a 2.4 / 2.0 / 4.0 m one it sits
under 0.5 Pa from it and z/R = 2 gives the same ratio (0.9885 against
0.9875; ``single-disk.json`` ``pressure``). Against the still air the floor
does raise the pressure under the disk (at z/R = 2 by 1.0 Pa in the large
box, 3.1 Pa in the small one, of a 25 Pa static jump), as image theory has
it, and deepens the suction over it (0.4 and 1.6 Pa). Half the lattice
Mach number (``--u-ref-lattice 0.05``) gives 0.9877.
How the disks spread their thrust (``--rotor-loading``, the same total)
moves the ratios more than any of these (``docs/lbm/rotor-loading.json``,
0.04 m, developing): with a constant-pitch propeller's radial shape one disk
gives 1.050 / 0.983 / 0.995 (Cheeseman-Bennett's 1.048 at equal speed at
z/R = 1) and the P600 1.105 / 0.948 / 1.007; with a loading linear in the
radius (tip-heavy) 1.185 / 1.007 / 0.997 and 1.289 / 1.054 / 1.004, inside
the band at z/R = 2 and 4 and above it at z/R = 1. No spread tried puts all
three heights inside; the default stays the even one. Between and beyond
the three heights (``docs/lbm/ground-effect-curve.json``, even loading) one
disk stays under Cheeseman-Bennett at equal speed from z/R = 1.5 to 4 (0.987
/ 0.988 / 0.989 / 0.992 / 0.996 at 1.5 / 2 / 2.5 / 3 / 4) and meets it at 6
(1.001) and 8 (1.001, Cheeseman-Bennett 1.001; ``single-disk.json``
``far_field``), so the shortfall is the floor's, not an offset between the
boxes. The free-air reference itself still gains thrust with the depth of
its box (8.243 / 8.265 / 8.275 N with 1 / 2 / 4 m under the disk), which
would take another 0.1 % off every ratio with a deeper one. The P600's
rotors at 0.04 m are inside the band at 1.5, 2.5, 3 and 6 (1.040 / 1.018
/ 1.022 / 0.993), so z/R = 2 is a dip, and at 0.0267 m under it from 1.5
to 3 (0.965 / 0.960 / 0.973 / 0.995).
Ceiling, same settings: 1.144 / 1.041 / 1.008 at depth/R = 1 / 2 / 4 (99 s;
in the small box 1.129 / 1.032 / 1.005, and 1.126 / 1.031 / 1.005 with the
no-slip block). Duct (round pipe; the box spans the pipe, the free-air
reference is in the default box): 1.173 / 0.929 / 1.005 at floor
clearance/R = 1 / 2 / 4 with its voxelised wall a wall function where a
link crosses one stair face (since 2026-12-18, :func:`.hover.wall_function_solid`;
100 s beside another run), 1.138 / 0.911 / 1.003 with all of it bouncing
back (with the small box's free-air reference 1.122 / 0.900 / 0.990, and
1.116 / 0.906 / 0.996 with the no-slip block).

These are the *developing* flow: the rotors start from rest and each run
averages 0.25-0.40 s of flow. The flow over the floor settles later: the
fountain that the four wall jets raise under the airframe keeps growing for
another 0.5 s (``tools/lbm_settling.py`` shows a hover block by block). At
three lattice spacings, in both windows (``--dx``, ``--time-s 1.2
--average-s 0.4`` for the settled one; from 50 s a row at 0.04 m to 20 min
at 0.02 m here; record: ``docs/lbm/ground-effect-resolution.json``), at
z/R = 1 / 2 / 4, with the airframe block's faces no-slip (``wall``) or wall
functions (``wf``, the default), in the 1.2 / 1.0 / 2.0 m box of before
(box 1.2) or the derivation's 2.0 / 1.6 / 2.4 m one (box 2.0, the default;
one thread a run, beside other runs: 4 min a developing row at 0.04 m,
14 min at 0.0267 m and 37 min at 0.02 m; the settled 0.0267 m row 25 min
on two threads alone):

=====  ==========  ======  =====  =======================  =======================  ========
block  window      dx (m)  box    thrust ratio             lift ratio               F_free
=====  ==========  ======  =====  =======================  =======================  ========
wall   developing  0.04    1.2    1.095 / 1.008 / 1.001    1.293 / 1.142 / 1.050    -1.41 N
wall   developing  0.0267  1.2    1.111 / 0.960 / 1.006    1.250 / 1.047 / 1.056    -0.36 N
wall   developing  0.02    1.2    1.115 / 0.969 / 0.993    1.295 / 1.073 / 1.057    -0.57 N
wall   settled     0.04    1.2    1.104 / 1.001 / 0.990    1.309 / 1.136 / 1.079    -1.52 N
wall   settled     0.0267  1.2    1.129 / 0.981 / 0.972    1.264 / 1.066 / 1.028    -0.48 N
wall   settled     0.02    1.2    1.095 / 0.975 / 0.963    1.262 / 1.084 / 1.025    -0.61 N
wf     developing  0.04    1.2    1.104 / 0.985 / 0.994    1.285 / 1.110 / 1.018    -0.93 N
wf     developing  0.0267  1.2    1.113 / 0.947 / 1.001    1.246 / 1.032 / 1.034    -0.14 N
wf     settled     0.04    1.2    1.111 / 0.977 / 0.984    1.303 / 1.103 / 1.065    -1.06 N
wf     settled     0.0267  1.2    1.132 / 0.989 / 0.965    1.258 / 1.078 / 1.030    -0.31 N
wf     settled     0.02    1.2    1.107 / 0.950 / 0.960    1.276 / 1.056 / 1.005    -0.66 N
wf     developing  0.04    2.0    1.116 / 0.996 / 1.002    1.298 / 1.123 / 1.027    -0.91 N
wf     developing  0.0267  2.0    1.128 / 0.959 / 1.012    1.263 / 1.047 / 1.048    -0.14 N
wf     developing  0.02    2.0    1.133 / 0.956 / 0.998    1.305 / 1.069 / 1.039    -0.44 N
wf     settled     0.04    2.0    1.142 / 0.994 / 1.003    1.329 / 1.122 / 1.083    -1.03 N
wf     settled     0.0267  2.0    1.146 / 0.973 / 0.975    1.279 / 1.056 / 1.031    -0.32 N
wf     settled     0.02    2.0    1.101 / 0.955 / 0.959    1.269 / 1.064 / 1.015    -0.65 N
=====  ==========  ======  =====  =======================  =======================  ========

(F_free: the airframe's vertical force in free air; the band is 1.057-1.238 /
1.006-1.127 / 0.994-1.051.) The settled lift ratio comes closest to
converging: 0.0267 and 0.02 m agree to 0.018 with the no-slip block and to
0.025 with the wall-function one (voxelised by cell centres, the block is
0.213 m wide and 0.133 m tall at 0.0267 m, 0.24 and 0.12 m at 0.04 and
0.02 m, so that pair also compares two blocks). On the finest lattice the
whole vehicle gains 26-28 / 6-8 / 0.5-2.5 % over free air: inside the band at
z/R = 2 and 4, above its top at z/R = 1, where the block's underside is
0.07 m off the floor. In the settled flow on the finer lattices the rotors
alone fall 1-5 % below free air at z/R = 2 and 4 with either block (their
inflow is 5.50-5.66 m/s against 5.44-5.48 in free air), and so they do at
0.04 m with the wall-function block, so the thrust ratio misses the band
there; the airframe's
fountain load makes up the lift. Against the 0.02 m settled lift (same
block), 0.04 m settled is +0.047 / +0.052 / +0.054 high with the no-slip
block and +0.027 / +0.047 / +0.060 with the wall-function one; the free-air
download, whose 0.04 m error was 0.91 N with the no-slip block (mostly the
Smagorinsky skin friction on its sides, :mod:`.hover`), is 0.40 N off. Settled
over a free-slip floor (``--walls slip``, 0.04 m, no-slip block) the ratios
are the wall function's to 0.01; over a no-slip floor (``--walls wall``)
1.119 / 0.973 / 0.975 (thrust) and 1.314 / 1.097 / 1.032 (lift).
In the derivation's box the developing rotor ratio at z/R = 2 falls from
0.996 to 0.959 and 0.956 as the spacing goes from 0.04 to 0.0267 and 0.02 m,
so the validation misses the band by more on finer lattices, not less; the
lift ratio stays inside it at z/R = 2 and 4 (1.123 / 1.047 / 1.069 at z/R =
2) and above it at z/R = 1 (1.26-1.31). The settled one is inside at
z/R = 2 (1.122 / 1.056 / 1.064 at 0.04 / 0.0267 / 0.02 m), at z/R = 4 on
the two finer lattices (1.031, 1.015; 1.083 at 0.04 m) and above the top at
z/R = 1 (1.33, 1.28, 1.27); its rotors fall to 0.973 / 0.975 at z/R = 2 /
4 at 0.0267 m and to 0.955 / 0.959 at 0.02 m, where they are inside the
band at z/R = 1 only (1.101; the 0.02 m row is ``settled_finest_large_box``
in the record: 39 min for free air and 14-21 min a floor height on one
thread). The four rotors without the block (``--no-body``) fall the same
way, 1.000 / 0.958 / 0.906 from 0.04 to 0.0267 and 0.02 m (developing; at
0.02 m the window averages over a dip: the rotors' thrust over the floor
peaks near 0.2 s and falls 8 % by 0.3 s, while free air's keeps rising)
and 0.965 settled at 0.02 m (0.955 with the block; ``rotors_only`` in the
record), and one disk alone does not move (0.988 / 0.987 / 0.987): what the finer lattice
changes is the flow between the rotors, whose gap (0.044 m) is about one cell
at 0.04 m. Two rotors side by side over a ground are measured to lose thrust
so: their wall jets meet and rise between them as a fountain that tilts the
wakes and is re-ingested (Lee, Chae, Shin & Kim 2026, "Aerodynamic effects
of rotor-rotor interaction on a twin-rotor system in ground effect"; Dekker
et al. 2023, "Unsteady flow behaviour of multi-rotors in ground proximity",
Flow). One disk's shortfall under Cheeseman-Bennett
(0.02-0.04 from z/R = 1 to 2, at every spacing, Smagorinsky constant and run
length tried; ``docs/lbm/single-disk.json``) has no such cause: the
inviscid free-wake model of the disk has it too (above).
"""
from __future__ import annotations

import argparse
from typing import Callable

import numpy as np

from ..scenes import Scene, get_scene
from ..vehicle.params import P600
from . import references
from .derive import FULL
from .hover import AIRFRAME_WALL, AIRFRAME_WALLS, FLAT_WALL, build_hover, run_hover
from .rotor import LOADINGS, BladeElementRotor
from .units import LatticeUnits

R_M = P600["rotor_radius_m"]
ROTOR_DZ_M = float(P600["rotor_pos_body_m"][0, 2])  # rotor plane above the centre of mass
FREE_AIR = Scene("free-air", "no surface near the vehicle", ground_z_m=None)
_BLADE = BladeElementRotor()  # the hover rig's rotors (build_hover's default)
V_I_MT_M_S = float(references.induced_velocity_m_s(P600["mass_kg"] * 9.80665 / 4))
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
                      rotor_loading=opts["rotor_loading"])
    if progress:
        progress(f"free air: box {rig.info['box_shape']}", force=True)
    return run_hover(rig, opts["t_s"], opts["average_s"], progress)


def _summary(res: dict) -> dict:
    keep = ("rotor_thrust_N", "inflow_m_s", "body_force_enu_N", "total_lift_N", "steps",
            "wall_s", "mlups", "box_shape", "rotor_plane_z_m")
    return {k: res[k] for k in keep}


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
                          airframe_wall=opts["airframe_wall"], rotor_loading=opts["rotor_loading"])
        if progress:
            progress(f"{kind} at {d:g} R: box {rig.info['box_shape']}", force=True)
        res = run_hover(rig, opts["t_s"], opts["average_s"], progress)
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
        "box_m": {"half_width": opts["half_width_m"], "above": opts["above_m"], "below": opts["below_m"]},
    }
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
            "airframe_wall": AIRFRAME_WALL, "rotor_loading": "uniform"}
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
        common(c)


def run(args: argparse.Namespace, progress) -> tuple[dict, bool]:
    units = LatticeUnits(dx_m=args.dx)
    if units.dx_m > R_M / 1.5:
        raise ValueError(f"--dx {args.dx} m leaves less than 1.5 cells per rotor radius ({R_M} m)")
    kw = dict(units=units, progress=progress, t_s=args.time_s, average_s=args.average_s,
              half_width_m=args.half_width, above_m=args.above, below_m=args.below, body=not args.no_body,
              flat_walls=args.walls, airframe_wall=args.airframe_wall, rotor_loading=args.rotor_loading)
    fn = {"ground-effect": ground_effect, "ceiling": ceiling, "duct": duct}[args.case]
    if args.case == "duct":
        d = get_scene("duct").duct
        too_high = [v for v in args.distances if v * R_M > 2 * d.half_width_m - 0.3]
        if too_high:
            raise ValueError(f"clearances {too_high} R put the rotors against the pipe's crown")
    return fn(tuple(args.distances), **kw)

