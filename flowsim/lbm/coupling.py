"""Live LBM coupling: the residual force from a lattice flow stepped in lockstep.

:class:`LBMResidual` is a :class:`~flowsim.aero.base.ResidualModel` whose
force comes from a D3Q19 flow around the vehicle, advanced by exactly the
physical time of each control tick (``dt_s / units.dt_s`` lattice steps, 100
at 0.04 m and a 10 ms tick). It is far slower than real time; flowsim's
clock follows vehicle time, so the companion does not notice (run
``flowsim --residual lbm --lockstep`` or ``--speed 0``).

Per tick:

1. the flow domain follows the vehicle. It is a box on a *global* lattice
   (cell faces at integer multiples of dx, so floors and ceilings on
   multiples of dx lie on cell faces), ``half_width_m`` either side of the
   centre of mass, from the floor (or ``below_m`` under the rotors) to the
   roof (or ``above_m`` over them), and across a box culvert from side wall
   to side wall where those lie nearer (so that they too lie on the box's
   faces, where they are wall functions). When the centre of mass has moved 0.75
   of a cell from where the box was built, a new box is built around it and
   the populations of every cell the two boxes share are carried over (the
   air keeps its motion; new cells start at rest, cells the airframe left
   start at rest);
2. the four blade-element actuator disks (:mod:`.rotor`) sit at the rotor
   hubs of :attr:`AeroInput.rotor_pos_enu_m`, re-placed every tick. The
   free-air thrust the vehicle model commands (:attr:`AeroInput.rotor_thrust_N`)
   is turned into the rotor speed at which the same blade gives that thrust
   at momentum theory's free-air hover inflow (:func:`omega_for_thrust`);
   the lattice then decides the thrust at that speed from the inflow it
   delivers;
3. the residual is the mean over the tick of what the vehicle feels (the
   four BEM thrusts plus the airframe's momentum-exchange force, ``L``)
   minus the nominal free-air force for the same command:
   ``L / kappa - sum(T_cmd)`` along z (and the airframe's horizontal force
   ``/ kappa``). ``kappa`` is the ratio of the lattice's own free-air lift
   (rotors plus airframe download) to the commanded thrust at hover,
   measured once on a free-air box of the same size (or read from the
   shipped reduced-model file when it was measured at the same resolution
   and on the same box):
   the lattice's forces are scaled so that its free air is the nominal
   model, so an under-resolved rotor or the airframe's download shows as no
   residual in free air, not as a constant bias, and the residual near a
   surface is ``(eta - 1) sum(T_cmd)`` with ``eta`` the lattice's lift ratio
   at equal rotor speed, the quantity the reduced model tabulates.

Approximations (say them when quoting numbers):

- disks stay horizontal (thrust along world z) whatever the attitude; only
  their hub positions follow the tilt; no swirl, no blade-passage forcing;
- the vehicle's own motion through the air is represented only by moving
  the disks and the airframe block on the lattice (whole-cell moves of the
  block, sub-cell moves of the disks); the moving block's faces (wall-function
  walls, :data:`.hover.AIRFRAME_WALL`) are those of a block at rest between moves;
- the airframe is the 0.24 x 0.24 x 0.12 m block of :mod:`.hover`, centred
  on the centre of mass, axis-aligned (yaw and tilt ignored);
- lateral residual = the airframe's horizontal momentum-exchange force only
  (the disks carry no in-plane load);
- at 0.04 m the rotor radius is 4.75 cells and the LES (Smagorinsky) closure
  replaces air's real viscosity; the box's open faces are pressure outlets
  that admit air at rest.

Unsupported (a clear :class:`ValueError`): a rotor disk that cuts a
surface of the scene on the lattice (more than 2 % of its weight in solid
cells, e.g. a hub closer than R to a duct wall sideways) or whose hub is
less than one cell from a floor or roof, a rotor outside the scene's fluid,
and a tilt over 45 degrees.

Configuration without code: ``FLOWSIM_LBM_DX`` (lattice spacing, m) and
``FLOWSIM_LBM_HALF_WIDTH`` (box half width, m) are read when the arguments
are not given, so ``flowsim --residual lbm`` can run coarser.
"""
from __future__ import annotations

import math
import os
import time
from pathlib import Path

import numpy as np

from ..aero.base import AeroInput, ResidualModel
from flightcore.scenes import Scene
from flowsim.vehicle.params import P600
from .geometry import Box, box_solid, disk_weights, face_kinds, scene_solid
from .hover import AIRFRAME_WALL, BODY_HALF_EXTENT_M, FLAT_WALL, SMAGORINSKY_C, wall_function_solid
from .reduced import (ReducedModelFileError, derivation_airframe_wall, derivation_box,
                      derivation_rotor_inflow, load_tables)
from .rotor import DEFAULT_INFLOW, ActuatorDisks, BladeElementRotor
from .solver import LBMSolver
from .units import LatticeUnits

R_M = float(P600["rotor_radius_m"])
DEFAULT_DATA = Path(__file__).with_name("data") / "reduced-residual.npz"


def omega_for_thrust(thrust_N, blade: BladeElementRotor = BladeElementRotor()) -> np.ndarray:
    """Rotor speed (rad/s) at which ``blade`` gives ``thrust_N`` in free-air
    hover, i.e. with momentum theory's inflow ``sqrt(T / (2 rho A))``.

    BEM: T = k1 W^2 - k2 v W with k1 = rho A (s a / 2)(theta/3) R^2 and
    k2 = rho A (s a / 2) R / 2; solved for W >= 0.
    """
    T = np.maximum(np.asarray(thrust_N, dtype=float), 0.0)
    A, R = blade.area_m2, blade.radius_m
    sa2 = 0.5 * blade.solidity * blade.lift_slope_per_rad
    k1 = blade.rho_kg_m3 * A * sa2 * blade.theta75_rad / 3.0 * R * R
    k2 = blade.rho_kg_m3 * A * sa2 * R / 2.0
    v = np.sqrt(T / (2.0 * blade.rho_kg_m3 * A))
    return (k2 * v + np.sqrt((k2 * v) ** 2 + 4.0 * k1 * T)) / (2.0 * k1)


def _env_float(name: str) -> float | None:
    v = os.environ.get(name)
    if not v:
        return None
    try:
        return float(v)
    except ValueError:
        raise ValueError(f"{name}={v!r} is not a number") from None


def _face_below(p_m: float, dx: float) -> int:
    """The cell face nearest a wall at ``p_m`` that bounds the box from below
    (floor, low side wall): a wall midway between two faces goes on the lower
    one, so that the ghost cell beyond the face, centred less than half a cell
    beyond the wall, lies inside it (and the face is a wall, not open)."""
    return int(math.ceil(p_m / dx - 0.5))


def _face_above(p_m: float, dx: float) -> int:
    """As :func:`_face_below` for a wall bounding the box from above (roof,
    high side wall): a wall midway goes on the upper face."""
    return int(math.floor(p_m / dx + 0.5))


class _Domain:
    """One lattice box: solver, airframe body, disks, and where it sits."""

    def __init__(self, scene: Scene, com: np.ndarray, hubs: np.ndarray, units: LatticeUnits,
                 half_width_m: float, above_m: float, below_m: float, body: bool,
                 blade: BladeElementRotor, smagorinsky: float):
        dx = units.dx_m
        self.scene_name = scene.name
        self.units = units
        self.anchor = np.round(com / dx) * dx  # box built around this COM (snapped)
        z_rot = float(hubs[:, 2].mean())
        x_rot, y_rot = float(com[0]), float(com[1])
        down, up, _ = scene.clearances(x_rot, y_rot, z_rot)
        if math.isfinite(down) and down <= below_m:
            k_lo = _face_below(z_rot - down, dx)  # the floor on a cell face
        else:
            k_lo = int(math.floor((z_rot - below_m) / dx))
        if math.isfinite(up) and up <= above_m:
            k_hi = _face_above(z_rot + up, dx)  # the roof on a cell face
        else:
            k_hi = int(math.ceil((z_rot + above_m) / dx))
        n = int(round(half_width_m / dx))
        i0 = int(round(self.anchor[0] / dx)) - n
        j0 = int(round(self.anchor[1] / dx)) - n
        j1 = j0 + 2 * n
        duct = scene.duct
        if duct is not None and duct.shape == "box":
            # a box culvert's flat side walls inside the box go on its y faces
            # (cell faces), like the floor and the roof: there they are wall
            # functions; voxelised inside the box they would bounce back
            lo, hi = duct.y_c_m - duct.half_width_m, duct.y_c_m + duct.half_width_m
            if lo > j0 * dx:
                j0 = _face_below(lo, dx)
            if hi < j1 * dx:
                j1 = _face_above(hi, dx)
        self.ijk0 = np.array([i0, j0, k_lo])
        shape = (2 * n, max(4, j1 - j0), max(4, k_hi - k_lo))
        self.box = Box((i0 * dx, j0 * dx, k_lo * dx), shape, dx)
        solid_pad = scene_solid(scene, self.box)
        self.scene_solid = solid_pad[1:-1, 1:-1, 1:-1].copy()
        self.scene_label = scene.name
        kinds = face_kinds(solid_pad, FLAT_WALL)
        self.has_body = body
        body_mask = None
        if body:
            lo = self.anchor - np.array(BODY_HALF_EXTENT_M)
            hi = self.anchor + np.array(BODY_HALF_EXTENT_M)
            body_mask = box_solid(self.box, lo, hi)
            solid_pad[1:-1, 1:-1, 1:-1] |= body_mask
        self.sim = LBMSolver(shape, units.nu_lattice, boundaries=kinds, solid=solid_pad,
                             wall_function_solid=wall_function_solid(self.scene_solid, FLAT_WALL, body_mask,
                                                                     AIRFRAME_WALL),
                             smagorinsky=smagorinsky)
        if body:
            self.sim.add_body("airframe", body_mask)
        self.blade = blade
        self.check_disks(hubs)
        self.disks = ActuatorDisks(self.sim, self.box, units, hubs, blade.omega_hover_rad_s, blade)
        self.hubs = hubs.copy()

    def check_disks(self, hubs: np.ndarray) -> None:
        """Refuse rotor disks that cut a surface of the scene (voxelised)."""
        for i, h in enumerate(hubs):
            try:
                c, w = disk_weights(self.box, h, R_M)
            except ValueError as exc:
                raise ValueError(f"live LBM coupling: {exc}") from None
            cut = float(w[self.scene_solid[tuple(c.T)]].sum() / w.sum())
            if cut > 0.02:
                raise ValueError(
                    f"live LBM coupling: rotor {i + 1} at ({h[0]:.2f}, {h[1]:.2f}, {h[2]:.2f}) m cuts a surface "
                    f"of scene {self.scene_label!r} ({100 * cut:.0f} % of its disk inside the wall): not supported")

    def contains(self, hubs: np.ndarray) -> bool:
        """True while every disk (hub +- R, one cell margin) lies inside the box."""
        dx = self.units.dx_m
        lo = np.asarray(self.box.origin_enu_m)
        hi = lo + np.asarray(self.box.extent_m)
        m = R_M + dx
        return bool((hubs[:, :2] - m >= lo[:2]).all() and (hubs[:, :2] + m <= hi[:2]).all()
                    and (hubs[:, 2] - dx >= lo[2]).all() and (hubs[:, 2] + dx <= hi[2]).all())

    def move_disks(self, hubs: np.ndarray) -> None:
        """Re-place the disks at new hub positions, keeping their inflow state."""
        if np.abs(hubs - self.hubs).max() < 0.25 * self.units.dx_m:
            return
        self.check_disks(hubs)
        fz = self.sim.force[..., 2]
        for c in self.disks.cells:
            fz[tuple(c.T)] = 0.0
        old = self.disks
        self.disks = ActuatorDisks(self.sim, self.box, self.units, hubs, old.omega, self.blade,
                                   inflow_lag_s=old.inflow_lag_s, inflow=old.inflow)
        self.disks.take_state(old)
        self.hubs = hubs.copy()

    def take_flow_from(self, other: "_Domain") -> None:
        """Copy the populations of the cells both boxes share (world-aligned)."""
        a, b = other.sim, self.sim
        off = other.ijk0 - self.ijk0  # other's cell (0,0,0) in self's indices
        src_sl, dst_sl = [], []
        for ax in range(3):
            lo = max(0, off[ax])
            hi = min(b.shape[ax], off[ax] + a.shape[ax])
            if hi <= lo:
                return
            dst_sl.append(slice(lo + 1, hi + 1))
            src_sl.append(slice(lo - off[ax] + 1, hi - off[ax] + 1))
        f = np.zeros(b.pshape + (b.st.q,), dtype=b.dtype)
        f[tuple(dst_sl)] = a.f[tuple(src_sl)]
        b.set_populations(f)
        b.time_step = a.time_step
        self.disks.take_state(other.disks)

    def lift_N(self) -> tuple[float, np.ndarray]:
        """(sum of the rotor thrusts, airframe force ENU) now, N."""
        body = (self.sim.body_force["airframe"] * self.units.force_unit_N) if self.has_body else np.zeros(3)
        return float(self.disks.thrust_N.sum()), np.asarray(body, dtype=float)


class LBMResidual(ResidualModel):
    """Residual force from a live lattice-Boltzmann flow around the vehicle.

    Parameters
    ----------
    seed : unused by the flow (the lattice is deterministic); kept for the
        ResidualModel interface.
    dx_m : lattice spacing (default 0.04 m; env ``FLOWSIM_LBM_DX``).
    half_width_m, above_m, below_m : box size around the vehicle (default
        1.0 / 0.8 / 1.2 m, for speed; the shipped model was derived in
        2.0 / 1.6 / 2.4 m boxes, in which the residual near a floor or roof
        is 0.2-0.8 N higher: ``research/tools/lbm_domain.py``).
    kappa : free-air lift / commanded thrust of this lattice; ``None`` reads
        it from the shipped reduced-model file when that was made at the same
        dx and box, else measures it (``calibrate_s`` of free-air flow).
    spinup_s : flow time run at the first command before the first residual
        (the lattice starts at rest; without it the first ticks see the
        thrust of a rotor with no inflow yet).
    """

    name = "lbm"

    def __init__(self, seed: int | None = None, *, dx_m: float | None = None,
                 half_width_m: float | None = None, above_m: float = 0.8, below_m: float = 1.2,
                 body: bool = True, kappa: float | None = None, calibrate_s: float = 0.2,
                 spinup_s: float = 0.1,
                 smagorinsky: float = SMAGORINSKY_C, blade: BladeElementRotor = BladeElementRotor()):
        dx = dx_m if dx_m is not None else (_env_float("FLOWSIM_LBM_DX") or 0.04)
        if not (0 < dx <= R_M / 1.5):
            raise ValueError(f"dx {dx} m leaves less than 1.5 cells per rotor radius ({R_M} m)")
        hw = half_width_m if half_width_m is not None else (_env_float("FLOWSIM_LBM_HALF_WIDTH") or 1.0)
        if hw < 0.3 + 2 * R_M:
            raise ValueError(f"half width {hw} m does not hold the rotors (need > {0.3 + 2 * R_M:.2f} m)")
        self.units = LatticeUnits(dx_m=dx)
        self.half_width_m, self.above_m, self.below_m = hw, above_m, below_m
        self.body, self.blade, self.smagorinsky = body, blade, smagorinsky
        self.calibrate_s = calibrate_s
        self.spinup_s = spinup_s
        self._kappa_arg = kappa
        self.kappa: float | None = kappa
        self.kappa_source = "argument" if kappa is not None else None
        self.reset(seed)

    # ---- interface ------------------------------------------------------
    def reset(self, seed: int | None = None) -> None:
        self.seed = seed
        self.dom: _Domain | None = None
        self.steps_total = 0
        self.wall_s = 0.0
        self.rebuilds = 0
        self.last: dict = {}

    def step(self, inp: AeroInput, scene: Scene, dt_s: float) -> np.ndarray:
        t0 = time.perf_counter()
        hubs = np.asarray(inp.rotor_pos_enu_m, dtype=float).reshape(4, 3)
        com = np.asarray(inp.pos_enu_m, dtype=float)
        self._check_supported(inp, scene, hubs)
        if self.kappa is None:
            self.kappa, self.kappa_source = self._find_kappa()
        self._follow(scene, com, hubs)
        dom = self.dom
        dom.move_disks(hubs)
        T_cmd = np.maximum(np.asarray(inp.rotor_thrust_N, dtype=float), 0.0)
        dom.disks.omega[:] = omega_for_thrust(T_cmd, self.blade)
        if self.steps_total == 0 and self.spinup_s > 0:
            # the air starts at rest: spin the wake up at the first command
            # before the first residual, instead of an impulsive start
            ns = self.units.steps(self.spinup_s)
            for _ in range(ns):
                dom.disks.step_forces()
                dom.sim.step(1)
            self.steps_total += ns
        n = max(1, int(round(dt_s / self.units.dt_s)))
        thrust = np.zeros(4)
        body = np.zeros(3)
        for _ in range(n):
            dom.disks.step_forces()
            dom.sim.step(1)
            thrust += dom.disks.thrust_N
            b = dom.sim.body_force.get("airframe")
            if b is not None:
                body += b
        if not dom.sim.is_finite():
            raise FloatingPointError(f"the live LBM flow diverged at t={inp.t_s:.2f} s")
        thrust /= n
        body = body / n * self.units.force_unit_N
        self.steps_total += n
        lift = float(thrust.sum() + body[2])
        k = self.kappa
        f = np.array([body[0] / k, body[1] / k, lift / k - float(T_cmd.sum())])
        self.wall_s += time.perf_counter() - t0
        self.last = {"rotor_thrust_lbm_N": thrust, "body_force_N": body, "lift_N": lift,
                     "thrust_cmd_N": T_cmd, "steps": n, "kappa": self.kappa,
                     "inflow_m_s": dom.disks.inflow_m_s.copy()}
        return f

    # ---- internals ------------------------------------------------------
    def _check_supported(self, inp: AeroInput, scene: Scene, hubs: np.ndarray) -> None:
        Rm = np.asarray(inp.R_body_to_enu, dtype=float)
        if Rm[2, 2] < math.cos(math.radians(45.0)):
            raise ValueError(f"live LBM coupling: tilt {math.degrees(math.acos(max(-1, min(1, Rm[2, 2])))):.0f} deg "
                             "exceeds 45 deg (the disks are modelled horizontal)")
        for i, (x, y, z) in enumerate(hubs):
            down, up, side = scene.clearances(x, y, z)
            if min(down, up) <= 0 or side <= 0:
                raise ValueError(f"live LBM coupling: rotor {i + 1} at ({x:.2f}, {y:.2f}, {z:.2f}) m is "
                                 f"outside the fluid of scene {scene.name!r}")
            if min(down, up) < self.units.dx_m:
                raise ValueError(
                    f"live LBM coupling: rotor {i + 1} is {min(down, up):.3f} m from a floor or roof of scene "
                    f"{scene.name!r}, less than one lattice cell ({self.units.dx_m} m): not supported")

    def _new_domain(self, scene: Scene, com: np.ndarray, hubs: np.ndarray) -> _Domain:
        return _Domain(scene, com, hubs, self.units, self.half_width_m, self.above_m, self.below_m,
                       self.body, self.blade, self.smagorinsky)

    def _follow(self, scene: Scene, com: np.ndarray, hubs: np.ndarray) -> None:
        dom = self.dom
        # hysteresis: move the box (and the airframe block) once the centre of
        # mass is 0.75 cell from where it was built, so hovering on a cell
        # boundary does not rebuild every tick
        moved = dom is not None and np.abs(com - dom.anchor).max() > 0.75 * self.units.dx_m
        if dom is not None and not moved and dom.scene_name == scene.name and dom.contains(hubs):
            return
        new = self._new_domain(scene, com, hubs)
        if dom is not None:
            new.take_flow_from(dom)
            self.rebuilds += 1
        self.dom = new

    def _find_kappa(self) -> tuple[float, str]:
        try:
            kappa = file_kappa(load_tables(DEFAULT_DATA), self.units.dx_m,
                               (self.half_width_m, self.above_m, self.below_m), self.body)
        except (ReducedModelFileError, KeyError):
            kappa = None
        if kappa is not None:
            return kappa, f"{DEFAULT_DATA.name} (free-air run of the derivation)"
        return free_air_kappa(self.units, self.half_width_m, self.above_m, self.below_m, self.body,
                              self.calibrate_s, self.blade, self.smagorinsky), \
            f"free-air calibration run of {self.calibrate_s:g} s"


def file_kappa(tables: dict, dx_m: float, box_m: tuple[float, float, float], body: bool) -> float | None:
    """A reduced-model file's free-air kappa where it holds for a coupling at
    ``dx_m`` on the box ``box_m`` (half width, above, below) with or without
    the airframe: the file's was measured at the same resolution, on the same
    box, with the same airframe and faces and rotor inflow; else None."""
    if (abs(float(tables["dx_m"]) - dx_m) < 1e-9
            and np.allclose(derivation_box(tables), box_m, rtol=0, atol=1e-9)
            and bool(tables["body"]) == body and derivation_airframe_wall(tables) == AIRFRAME_WALL
            and derivation_rotor_inflow(tables) == DEFAULT_INFLOW):
        return float(tables["kappa_free_air"])
    return None


def free_air_kappa(units: LatticeUnits, half_width_m: float, above_m: float, below_m: float, body: bool,
                   t_s: float, blade: BladeElementRotor = BladeElementRotor(),
                   smagorinsky: float = SMAGORINSKY_C) -> float:
    """Free-air lift (rotors + airframe) / commanded thrust at hover on this lattice,
    averaged over the second half of ``t_s`` of flow."""
    free = Scene("free-air", "no surface near the vehicle", ground_z_m=None)
    com = np.array([0.0, 0.0, 10.0])
    hubs = com + P600["rotor_pos_body_m"]
    dom = _Domain(free, com, hubs, units, half_width_m, above_m, below_m, body, blade, smagorinsky)
    n = units.steps(t_s)
    acc, m = 0.0, 0
    for k in range(n):
        dom.disks.step_forces()
        dom.sim.step(1)
        if k >= n // 2:
            t, b = dom.lift_N()
            acc += t + b[2]
            m += 1
    return acc / m / (4.0 * blade.thrust_hover_N)


__all__ = ["LBMResidual", "omega_for_thrust", "free_air_kappa", "file_kappa"]
