"""Rotors as blade-element actuator disks coupled to the lattice.

Each rotor is a horizontal disk of cells (see :func:`geometry.disk_weights`).
Every lattice step the axial inflow through the disk is sampled from the
flow (the ENU-z velocity on the disk cells, passed through a first-order
dynamic-inflow lag), blade-element theory at the *fixed* rotor speed turns
it into thrust, and that thrust is spread back over the same cells as a
body force on the air (Guo forcing in the kernel). Because the thrust
depends on the inflow the lattice delivers, a floor that slows the inflow
raises the thrust: ground effect emerges from the flow.

Blade element (uniform inflow, ideal twist written at 75 % radius; Leishman,
Principles of Helicopter Aerodynamics, ch. 3):

    C_T = (sigma a / 2) (theta_75 / 3 - lambda / 2),  lambda = v_in / (Omega R)
    T   = rho pi R^2 (Omega R)^2 C_T

The P600 blade (2 blades, chord 0.032 m, lift slope 5.7 /rad) is calibrated at
one point only: the pitch theta_75 is chosen so that at the hover rotor speed
(5000 rpm) and momentum theory's hover inflow (5.40 m/s) the blade gives the
hover thrust (8.09 N). Everything else (the inflow the lattice delivers in or
out of ground effect) comes from the flow.

How the thrust is spread over the disk (``loading``, :data:`LOADINGS`) is a
separate choice; the total is always the blade's thrust at the disk's mean
inflow (with ``"local"`` inflow, below, the mean weighted by the loading).
``"uniform"`` (the default): the same force per unit area, which is
what the ideal twist above gives at uniform inflow (the classical actuator
disk). ``"propeller"``: the radial shape that blade elements of a
constant-pitch propeller (``pitch_m``, Prandtl's tip loss, no lift inside
``root_cutout``) give at the hover point, held fixed: 1.30 times its mean
over the disk at 0.31 R, 0.89 times at 0.9 R, zero at the tip.
``"linear"``: per-area loading growing linearly from the axis, a tip-heavy
shape for sensitivity studies (``research/tools/lbm_single_disk.py --loading``,
``flowsim validate ground-effect --rotor-loading``), not a propeller.

Which inflow the blade sees (``inflow``, :data:`INFLOWS`) is another.
``"local"`` (the default, :data:`DEFAULT_INFLOW`, since 2026-12-21): each
cell's own lagged inflow, as the blade-element actuator disks of
finite-volume codes take it (OpenFOAM's ``rotorDisk`` source with its
``local`` inlet flow): a cell's force is its share of the loading times the
blade's thrust at that cell's inflow, and the rotor's thrust is their sum.
``"disk"`` (before): the disk's area-mean inflow, one thrust per rotor
spread by the loading. The blade's thrust is linear in the inflow, so at
uniform inflow both give the same force on every cell; where the inflow
varies over the disk, ``"local"`` loads the cells that draw less air more.
On the lattice the slipstream's edge is smeared over the disk's outer
cells, which draw less air: in free air at 0.04 m the ring from 0.85 R out
carries 1.5 times the disks' mean load per area and the inside 0.74-0.84
times, and the air comes through more evenly (``research/lbm/README.md``).
"""
from __future__ import annotations

import functools
import math
from dataclasses import dataclass

import numpy as np

from flowsim.vehicle.params import P600, RHO_AIR_KG_M3, hover_thrust_per_rotor_N, induced_velocity_hover_m_s
from . import _bc
from .geometry import Box, disk_weights
from .solver import LBMSolver
from .units import LatticeUnits


LOADINGS = ("uniform", "propeller", "linear")
INFLOWS = ("disk", "local")
DEFAULT_INFLOW = "local"  # what every rig's disks see unless told (build_hover, the live coupling, derive)
INFLOW_LAG_S = 0.005  # s, the disks' first-order dynamic-inflow lag (ActuatorDisks' default)


@dataclass(frozen=True)
class BladeElementRotor:
    radius_m: float = P600["rotor_radius_m"]
    n_blades: int = 2
    chord_m: float = 0.032  # m, mean chord of a 15-inch propeller (estimate)
    lift_slope_per_rad: float = 5.7  # /rad, 2-D slope with 3-D losses (Leishman)
    omega_hover_rad_s: float = 5000.0 * 2.0 * math.pi / 60.0  # 5000 rpm (estimate)
    thrust_hover_N: float = hover_thrust_per_rotor_N()
    inflow_hover_m_s: float = induced_velocity_hover_m_s()
    rho_kg_m3: float = RHO_AIR_KG_M3
    # the "propeller" loading's blade: a 15 x 5.5 in fixed-pitch propeller, common
    # on 600 mm quadrotors (estimate; the paper gives only the radius)
    pitch_m: float = 5.5 * 0.0254
    root_cutout: float = 0.2  # fraction of the radius without lift (hub)

    # cached (the disks evaluate thrust_N for every rotor at every lattice
    # step); a frozen dataclass still takes them, into its __dict__
    @functools.cached_property
    def area_m2(self) -> float:
        return math.pi * self.radius_m**2

    @functools.cached_property
    def solidity(self) -> float:
        return self.n_blades * self.chord_m / (math.pi * self.radius_m)

    @functools.cached_property
    def theta75_rad(self) -> float:
        """Collective pitch at 75 % radius from the hover calibration point."""
        tip = self.omega_hover_rad_s * self.radius_m
        ct = self.thrust_hover_N / (self.rho_kg_m3 * self.area_m2 * tip**2)
        lam = self.inflow_hover_m_s / tip
        return 3.0 * (2.0 * ct / (self.solidity * self.lift_slope_per_rad) + 0.5 * lam)

    def _propeller_sections(self, r_over_r: np.ndarray, dtheta_rad: float) -> np.ndarray:
        """Thrust per unit disk area (N/m^2) of the constant-pitch blade's
        elements at ``r_over_r`` in hover (uniform inflow ``inflow_hover_m_s``),
        its geometric pitch offset by ``dtheta_rad``."""
        r = np.asarray(r_over_r, dtype=float) * self.radius_m
        out = np.zeros_like(r)
        on = (r >= self.root_cutout * self.radius_m) & (r < self.radius_m)
        r = r[on]
        phi = np.arctan(self.inflow_hover_m_s / (self.omega_hover_rad_s * r))
        tip = np.exp(-self.n_blades * (self.radius_m - r) / (2.0 * r * np.sin(phi)))
        f_tip = (2.0 / math.pi) * np.arccos(np.clip(tip, 0.0, 1.0))  # Prandtl's tip loss
        alpha = np.arctan(self.pitch_m / (2.0 * math.pi * r)) + dtheta_rad - phi
        # dT/dr = N_b 1/2 rho (Omega r)^2 c a alpha F, per annulus area 2 pi r dr
        out[on] = (self.n_blades * 0.5 * self.rho_kg_m3 * (self.omega_hover_rad_s * r) ** 2 * self.chord_m
                   * self.lift_slope_per_rad * alpha * f_tip / (2.0 * math.pi * r))
        return out

    @functools.cached_property
    def propeller_pitch_offset_rad(self) -> float:
        """The offset of the geometric pitch (the airfoil's zero-lift angle,
        sign reversed) that makes the constant-pitch blade give the hover
        thrust at the hover point. The sections' lift is linear in the offset,
        so two midpoint-rule thrusts give it."""
        n = 2000
        x = (np.arange(n) + 0.5) / n
        da = 2.0 * math.pi * x * self.radius_m**2 / n  # annulus areas
        t0, t1 = (float(np.sum(self._propeller_sections(x, dth) * da)) for dth in (0.0, 1.0))
        return (self.thrust_hover_N - t0) / (t1 - t0)

    def radial_loading(self, r_over_r, kind: str = "uniform") -> np.ndarray:
        """Relative thrust per unit area at ``r_over_r`` for a loading of
        :data:`LOADINGS` (any scale: the disks normalise it)."""
        x = np.asarray(r_over_r, dtype=float)
        if kind == "uniform":
            return np.ones_like(x)
        if kind == "linear":
            return x.copy()
        if kind == "propeller":
            return self._propeller_sections(x, self.propeller_pitch_offset_rad)
        raise ValueError(f"rotor loading must be one of {', '.join(LOADINGS)}, not {kind!r}")

    def thrust_N(self, omega_rad_s: float, inflow_m_s: float) -> float:
        """Thrust at rotor speed ``omega`` with axial inflow ``inflow`` (m/s,
        positive down through the disk), never negative."""
        tip = omega_rad_s * self.radius_m
        if tip <= 0:
            return 0.0
        return max(0.0, self.rho_kg_m3 * self.area_m2 * tip * tip * self._thrust_coefficient(inflow_m_s / tip))

    def thrust_N_array(self, omega_rad_s: np.ndarray, inflow_m_s: np.ndarray) -> np.ndarray:
        """:meth:`thrust_N` element by element, for arrays of rotor speeds
        (rad/s) and inflows."""
        tip = np.asarray(omega_rad_s, dtype=float) * self.radius_m
        turning = tip > 0
        tip_or_1 = np.where(turning, tip, 1.0)
        ct = self._thrust_coefficient(np.asarray(inflow_m_s, dtype=float) / tip_or_1)
        return np.where(turning, np.maximum(0.0, self.rho_kg_m3 * self.area_m2 * tip_or_1**2 * ct), 0.0)

    def _thrust_coefficient(self, lam):
        """C_T at inflow ratio ``lam`` (a number or an array), before the clip at zero."""
        return 0.5 * self.solidity * self.lift_slope_per_rad * (self.theta75_rad / 3.0 - 0.5 * lam)


class ActuatorDisks:
    """A set of horizontal BEM actuator disks on one lattice.

    ``step_forces()`` is called before every lattice step: it samples the
    inflow, updates the thrusts and writes the force field. ``thrust_N`` holds
    the thrust of each rotor (N, on the vehicle, +ENU z), ``inflow_m_s`` the
    lagged inflow the blades saw (its area mean over the disk). ``loading``
    (:data:`LOADINGS`): how the thrust is spread over each disk; ``inflow``
    (:data:`INFLOWS`): whether the blade sees the disk's mean inflow or each
    cell its own (see the module docstring).
    """

    def __init__(
        self,
        sim: LBMSolver,
        box: Box,
        units: LatticeUnits,
        hubs_enu_m: np.ndarray,
        omega_rad_s: np.ndarray | float,
        blade: BladeElementRotor = BladeElementRotor(),
        inflow_lag_s: float = INFLOW_LAG_S,
        loading: str = "uniform",
        inflow: str = DEFAULT_INFLOW,
    ) -> None:
        if loading not in LOADINGS:
            raise ValueError(f"rotor loading must be one of {', '.join(LOADINGS)}, not {loading!r}")
        if inflow not in INFLOWS:
            raise ValueError(f"rotor inflow must be one of {', '.join(INFLOWS)}, not {inflow!r}")
        self.sim, self.box, self.units, self.blade, self.loading = sim, box, units, blade, loading
        self.inflow = inflow
        self.hubs = np.asarray(hubs_enu_m, dtype=float).reshape(-1, 3)
        n = len(self.hubs)
        self.omega = np.broadcast_to(np.asarray(omega_rad_s, dtype=float), (n,)).copy()
        self.cells, self.weights, self.force_weights = [], [], []
        for h in self.hubs:
            c, w = disk_weights(box, h, blade.radius_m)
            keep = sim.fluid[tuple(c.T)]  # cells inside a solid (the airframe) carry no force
            c, w = c[keep], w[keep]
            self.cells.append(c)
            self.weights.append(w / w.sum())
            # the share of the thrust each cell carries: its area times the loading at its centre
            centre = box.cell_of(h)
            r_over_r = np.hypot(c[:, 0] - centre[0], c[:, 1] - centre[1]) * box.dx_m / blade.radius_m
            wf = w * blade.radial_loading(r_over_r, loading)
            self.force_weights.append(wf / wf.sum())
        self._flat = [sim._cell_flat(c + 1) for c in self.cells]
        # the same, back to back, for the compiled sampling and forcing loops
        self._cells_cat = np.concatenate(self._flat) if n else np.zeros(0, np.int64)
        self._w_cat = np.concatenate(self.weights) if n else np.zeros(0)
        self._wf_cat = np.concatenate(self.force_weights) if n else np.zeros(0)
        self._starts = np.r_[0, np.cumsum([len(f) for f in self._flat])].astype(np.int64)
        self._cz = sim.st.c[:, 2].astype(np.float64)
        self._v_lat = np.empty(n)
        if inflow == "local":
            # every cell its own group of one, for the same compiled loops
            ncells = len(self._cells_cat)
            self._ones = np.ones(ncells)
            self._each = np.arange(ncells + 1, dtype=np.int64)
            self._rotor_of = np.repeat(np.arange(n), np.diff(self._starts))
            self._v_cell_lat = np.empty(ncells)
            self.inflow_cell_m_s = np.zeros(ncells)  # each cell's lagged inflow (m/s)
        # the disks are the only force on the air: the forced kernel needs to
        # sweep only their cells (see LBMSolver.limit_force_to); a solver that
        # already carries a force elsewhere keeps its whole-box forced sweep
        boxes = [(tuple(c.min(axis=0)), tuple(c.max(axis=0) + 1)) for c in self.cells if len(c)]
        try:
            sim.limit_force_to(boxes)
        except ValueError:
            sim.limit_force_to(None)
        self.inflow_lag_s = inflow_lag_s
        # the air starts at rest: the blades first see no inflow
        self.inflow_m_s = np.zeros(n)
        self.thrust_N = np.array([blade.thrust_N(o, 0.0) for o in self.omega])

    def take_state(self, other: "ActuatorDisks") -> None:
        """Carry ``other``'s inflow and thrust over to these disks (the same
        rotors re-placed on the lattice): each cell's inflow too where both
        see it by cell and their disks hold as many cells, else each
        rotor's mean inflow on all its cells."""
        self.inflow_m_s[:] = other.inflow_m_s
        self.thrust_N[:] = other.thrust_N
        if self.inflow != "local":
            return
        if other.inflow == "local" and np.array_equal(np.diff(other._starts), np.diff(self._starts)):
            self.inflow_cell_m_s[:] = other.inflow_cell_m_s
        else:
            self.inflow_cell_m_s[:] = other.inflow_m_s[self._rotor_of]

    def sample_inflow_m_s(self) -> np.ndarray:
        """Weighted mean downward velocity through each disk (m/s)."""
        sim = self.sim
        flat, slot, shift = sim.state_map()
        _bc.disk_inflow(flat, sim._fbuf.reshape(-1), sim.ncell_pad, self._cells_cat, self._w_cat,
                        self._starts, self._cz, slot, shift, self._v_lat)
        return self.units.velocity_to_si(self._v_lat.copy())

    def step_forces(self) -> None:
        """Sample the inflow, update the thrusts, write the disk forces."""
        a = 1.0 if self.inflow_lag_s <= 0 else min(1.0, self.units.dt_s / self.inflow_lag_s)
        if self.inflow == "local":
            self._step_forces_local(a)
            return
        v = self.sample_inflow_m_s()
        self.inflow_m_s += a * (v - self.inflow_m_s)
        for r in range(len(self.hubs)):
            self.thrust_N[r] = self.blade.thrust_N(self.omega[r], self.inflow_m_s[r])
        # force on the air: -T (downwards), in lattice units per cell
        _bc.disk_force(self.sim._fbuf.reshape(-1), self.sim.ncell_pad, self._cells_cat, self._wf_cat,
                       self._starts, -self.thrust_N / self.units.force_unit_N)

    def _step_forces_local(self, a: float) -> None:
        """``step_forces`` with each cell's blade element at its own inflow
        (``inflow="local"``), lagged by ``a`` of a step."""
        sim, n = self.sim, len(self.hubs)
        flat, slot, shift = sim.state_map()
        _bc.disk_inflow(flat, sim._fbuf.reshape(-1), sim.ncell_pad, self._cells_cat, self._ones,
                        self._each, self._cz, slot, shift, self._v_cell_lat)
        v = self.units.velocity_to_si(self._v_cell_lat)
        self.inflow_cell_m_s += a * (v - self.inflow_cell_m_s)
        t_cell = self._wf_cat * self.blade.thrust_N_array(self.omega[self._rotor_of], self.inflow_cell_m_s)
        self.thrust_N[:] = np.bincount(self._rotor_of, t_cell, minlength=n)
        self.inflow_m_s[:] = np.bincount(self._rotor_of, self._w_cat * self.inflow_cell_m_s, minlength=n)
        _bc.disk_force(sim._fbuf.reshape(-1), sim.ncell_pad, self._cells_cat, self._ones, self._each,
                       -t_cell / self.units.force_unit_N)
