"""A hovering P600 on the lattice: four BEM actuator disks plus an airframe.

:func:`build_hover` voxelises a scene around the vehicle, places the four
rotor disks at the P600 rotor positions (level attitude) and the airframe as a
solid block whose momentum-exchange force is the fountain/downwash load on
the body; :func:`run_hover` steps it at fixed rotor speed and returns the
time-averaged forces.

Airframe (a documented equivalent of the P600 body, at 0.04 m resolution): a
0.24 m x 0.24 m block, 0.12 m tall, centred on the centre of mass, so its top
lies in the rotor plane (the P600's rotor plane is 0.06 m above the centre of
mass). Arms and landing gear are thinner than a cell and are left out.
Its faces are wall functions (``AIRFRAME_WALL``), like the flat walls below:
bounced back (no-slip) under the Smagorinsky closure, a wall takes a skin
friction of about 8 C_s^2 = 0.23 of the passing air's dynamic pressure at
any resolution (the first cell's eddy viscosity (C_s dx)^2 |S| with
|S| ~ 2 u / dx), some 50 times a turbulent boundary layer's. In free air the
downwash dragged on the block's sides: their layers of cells, which carry
only side faces, took -0.62 N per 0.04 m layer (about -1.9 N over the
block's height) and -0.09 N per 0.02 m layer (about -0.5 N); with wall
functions -0.005 and -0.002 N (0.4 s runs, 2026-12-18). The whole block's
free-air force, in ``flowsim validate ground-effect``'s free-air run (its
1.2 m half-width box of before 2026-12-18; -0.91 N in the 2.0 m box since), went
from -1.41 to -0.93 N at 0.04 m and from -0.36 to -0.14 N at 0.0267 m, where
voxelising by cell centres makes the block 0.213 m wide and 0.133 m tall
(0.24 and 0.12 m at 0.04 and 0.02 m). What is left is the pressure on its
top and bottom: the top lies in the rotor plane, under the disks' inner
edges (3 % of each disk's area lies over it).

Walls: flat floors, ceilings and duct sides lie on the box faces and are
*wall functions* (``FLAT_WALL``): at 0.04 m the first cell sits at y+ of
several hundred, where a no-slip wall under the Smagorinsky closure shears
the rotors' wall jet 10-40 times harder than the log law does, at any
resolution, and the ground effect at z/R = 2 came out below free air (see
``research/lbm/README.md``). So, since 2026-12-18, is the round duct's voxelised wall
(:func:`wall_function_solid`), where it can be: a link that crosses one
stair face of it reflects and carries the log law's stress, a link across a
stair's edge or into its corner still bounces back.
"""
from __future__ import annotations

import math
import time
from dataclasses import dataclass, field
from typing import Callable

import numpy as np

from flightcore.scenes import Scene
from flowsim.vehicle.params import P600
from .geometry import Box, box_solid, face_kinds, scene_solid
from .rotor import DEFAULT_INFLOW, ActuatorDisks, BladeElementRotor
from .solver import LBMSolver
from .units import LatticeUnits

BODY_HALF_EXTENT_M = (0.12, 0.12, 0.06)  # airframe block half sizes (x, y, z), m
SMAGORINSKY_C = 0.17  # Smagorinsky constant of the LES closure
#: the airframe block's faces: ``"wall-function"`` (specular reflection plus
#: the log law's wall shear, as on the flat walls) or ``"wall"`` (no-slip
#: bounce-back, as before 2026-12-18). See the module docstring.
AIRFRAME_WALL = "wall-function"
AIRFRAME_WALLS = ("wall-function", "wall")
#: how flat floors, ceilings and duct sides lying on the box faces are
#: modelled: specular reflection plus the log-law wall shear stress (see the
#: module docstring); voxelised curved walls (the round duct) follow where
#: they can (:func:`wall_function_solid`)
FLAT_WALL = "wall-function"


def wall_function_solid(scene_solid_cells: np.ndarray, flat_walls: str, body_mask: np.ndarray | None,
                        airframe_wall: str) -> np.ndarray | None:
    """The solid cells whose faces are wall functions (``LBMSolver``'s
    ``wall_function_solid``), or None: the scene's voxelised surfaces inside
    the box (``scene_solid_cells``, the box's cells without the ghost layer;
    a round duct's wall: flat walls lie on the box faces instead) when the
    flat walls are wall functions, and the airframe block when its faces are."""
    parts = []
    if flat_walls == "wall-function" and scene_solid_cells.any():
        parts.append(scene_solid_cells)
    if body_mask is not None and airframe_wall == "wall-function":
        parts.append(body_mask)
    return np.logical_or.reduce(parts) if parts else None


@dataclass
class HoverRig:
    sim: LBMSolver
    box: Box
    units: LatticeUnits
    disks: ActuatorDisks
    com_enu_m: np.ndarray
    has_body: bool
    info: dict = field(default_factory=dict)

    def step(self, n: int = 1) -> None:
        for _ in range(n):
            self.disks.step_forces()
            self.sim.step(1)

    def body_force_N(self) -> np.ndarray:
        if not self.has_body:
            return np.zeros(3)
        return self.sim.body_force["airframe"] * self.units.force_unit_N


def build_hover(
    scene: Scene,
    com_enu_m,
    *,
    units: LatticeUnits = LatticeUnits(),
    half_width_m: float = 1.2,
    above_m: float = 1.0,
    below_m: float = 2.0,
    length_x_m: float | None = None,
    omega_rad_s: float | None = None,
    body: bool = True,
    smagorinsky: float = SMAGORINSKY_C,
    blade: BladeElementRotor = BladeElementRotor(),
    streaming: str = "aa",
    fast_axis: int | None = None,
    flat_walls: str = FLAT_WALL,
    airframe_wall: str = AIRFRAME_WALL,
    rotor_loading: str = "uniform",
    rotor_inflow: str = DEFAULT_INFLOW,
    rotor_pos_body_m=None,
) -> HoverRig:
    """Lattice box around a level P600 with its centre of mass at ``com_enu_m``.

    The box spans ``half_width_m`` either side in y (and x, unless
    ``length_x_m``), from the floor (or ``below_m`` under the rotors where
    there is no floor within that) to the ceiling (or ``above_m`` over the
    rotors). Floors and ceilings are snapped onto cell faces, so they lie
    exactly on the domain faces, where they are ``flat_walls`` (a solver
    wall kind: ``"wall-function"``, ``"slip"`` or ``"wall"``, no-slip);
    other faces are open (pressure outlets). ``airframe_wall``: the airframe
    block's faces, one of :data:`AIRFRAME_WALLS`. ``rotor_loading``: how
    each disk spreads its thrust (:data:`.rotor.LOADINGS`); ``rotor_inflow``:
    whether the blades see each disk's mean inflow or each cell its own
    (:data:`.rotor.INFLOWS`).
    ``rotor_pos_body_m``: the rotor hubs in body FLU (n x 3, m), for studies
    of the rotor layout (``research/tools/lbm_rotor_gap.py``); the P600's by default.
    """
    if airframe_wall not in AIRFRAME_WALLS:
        raise ValueError(f"airframe_wall must be one of {', '.join(AIRFRAME_WALLS)}, not {airframe_wall!r}")
    dx = units.dx_m
    com = np.asarray(com_enu_m, dtype=float)
    hubs_body = P600["rotor_pos_body_m"] if rotor_pos_body_m is None else np.asarray(rotor_pos_body_m, float)
    if hubs_body.ndim != 2 or hubs_body.shape[1] != 3 or not np.isfinite(hubs_body).all():
        raise ValueError(f"rotor_pos_body_m must be finite n x 3 hub positions (m), not shape {hubs_body.shape}")
    hubs = com + hubs_body  # level attitude: body FLU axes = ENU
    z_rotor = float(hubs[0, 2])
    down, up, _ = scene.clearances(com[0], com[1], z_rotor)
    z_lo = z_rotor - min(down, below_m)
    z_hi = z_rotor + min(up, above_m)
    if math.isfinite(down) and down <= below_m:
        z_lo = z_rotor - down  # the floor is the bottom face
    nz = max(4, int(round((z_hi - z_lo) / dx)))
    lx = length_x_m if length_x_m is not None else 2 * half_width_m
    nx = max(4, int(round(lx / dx)))
    ny = max(4, int(round(2 * half_width_m / dx)))
    origin = (com[0] - nx * dx / 2, com[1] - ny * dx / 2, z_lo)
    box = Box(origin, (nx, ny, nz), dx)
    solid_pad = scene_solid(scene, box)
    scene_cells = solid_pad[1:-1, 1:-1, 1:-1].copy()
    kinds = face_kinds(solid_pad, flat_walls)
    body_mask = None
    if body:
        lo = com - np.array(BODY_HALF_EXTENT_M)
        hi = com + np.array(BODY_HALF_EXTENT_M)
        body_mask = box_solid(box, lo, hi)
        solid_pad[1:-1, 1:-1, 1:-1] |= body_mask
    sim = LBMSolver(box.shape, units.nu_lattice, boundaries=kinds, solid=solid_pad,
                    wall_function_solid=wall_function_solid(scene_cells, flat_walls, body_mask, airframe_wall),
                    smagorinsky=smagorinsky, streaming=streaming, fast_axis=fast_axis)
    if body:
        sim.add_body("airframe", body_mask)
    omega = blade.omega_hover_rad_s if omega_rad_s is None else omega_rad_s
    disks = ActuatorDisks(sim, box, units, hubs, omega, blade, loading=rotor_loading, inflow=rotor_inflow)
    info = {
        "box_shape": list(box.shape),
        "box_origin_enu_m": [float(v) for v in origin],
        "dx_m": dx,
        "dt_s": units.dt_s,
        "faces": kinds,
        "airframe_wall": airframe_wall if body else None,
        "rotor_loading": rotor_loading,
        "rotor_inflow": rotor_inflow,
        "rotor_plane_z_m": z_rotor,
        "body_cells": int(body_mask.sum()) if body else 0,
    }
    return HoverRig(sim, box, units, disks, com, body, info)


#: snapshots of the flow a probe of :func:`run_hover` is averaged over
PROBE_SNAPSHOTS = 20


def run_hover(
    rig: HoverRig,
    t_s: float,
    average_s: float,
    progress: Callable[[str], None] | None = None,
    probe: Callable[[HoverRig], dict] | None = None,
) -> dict:
    """Step ``t_s`` of flow time; average forces over the last ``average_s``.

    ``probe(rig)``, when given, measures the flow (a dict of floats); it is
    called on :data:`PROBE_SNAPSHOTS` snapshots spread over the averaging
    window and its mean is the result's ``"probe"``."""
    u = rig.units
    n_total = u.steps(t_s)
    n_avg = min(n_total, u.steps(average_s))
    every = max(1, n_avg // PROBE_SNAPSHOTS)
    probed: list[dict] = []
    thrust = np.zeros(len(rig.disks.hubs))
    inflow = np.zeros_like(thrust)
    body = np.zeros(3)
    t0 = time.perf_counter()
    for k in range(n_total):
        rig.step(1)
        if k >= n_total - n_avg:
            thrust += rig.disks.thrust_N
            inflow += rig.disks.inflow_m_s
            body += rig.body_force_N()
            if probe is not None and (n_total - 1 - k) % every == 0:
                probed.append(probe(rig))
        if progress and k % 200 == 0:
            if not rig.sim.is_finite():
                raise FloatingPointError(f"the flow diverged at step {k}")
            progress(f"step {k}/{n_total}: thrust {rig.disks.thrust_N.sum():.2f} N, "
                     f"body {rig.body_force_N()[2]:+.2f} N")
    if not rig.sim.is_finite():
        raise FloatingPointError("the flow diverged")
    wall = time.perf_counter() - t0
    thrust /= n_avg
    inflow /= n_avg
    body /= n_avg
    cells = int(np.prod(rig.box.shape))
    extra = {"probe": {key: float(np.mean([p[key] for p in probed])) for key in probed[0]}} if probed else {}
    return {
        "rotor_thrust_N": thrust.tolist(),
        "inflow_m_s": inflow.tolist(),
        "body_force_enu_N": body.tolist(),
        "total_lift_N": float(thrust.sum() + body[2]),
        "steps": n_total,
        "wall_s": wall,
        "mlups": cells * n_total / wall / 1e6,
        **rig.info,
        **extra,
    }
