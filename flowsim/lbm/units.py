"""Lattice <-> SI units for a flow of air.

A lattice of spacing ``dx_m`` whose time step is fixed by mapping a reference
speed ``u_ref_m_s`` onto the lattice speed ``u_ref_lattice`` (acoustic
scaling): ``dt = dx * u_ref_lattice / u_ref_m_s``. With the defaults
(0.04 m, 40 m/s -> 0.1) dt = 1e-4 s and air's viscosity is about 1e-6 in
lattice units, which plain BGK cannot run: the solver adds a Smagorinsky
closure.
"""
from __future__ import annotations

import math
from dataclasses import dataclass

from flowsim.vehicle.params import RHO_AIR_KG_M3

NU_AIR_M2_S = 1.5e-5  # m^2/s, kinematic viscosity of air at about 15-20 C, sea level


@dataclass(frozen=True)
class LatticeUnits:
    dx_m: float = 0.04
    u_ref_m_s: float = 40.0
    u_ref_lattice: float = 0.1
    rho_kg_m3: float = RHO_AIR_KG_M3
    nu_m2_s: float = NU_AIR_M2_S

    def __post_init__(self) -> None:
        for name in ("dx_m", "u_ref_m_s", "u_ref_lattice", "rho_kg_m3", "nu_m2_s"):
            v = getattr(self, name)
            if not (v > 0 and math.isfinite(v)):
                raise ValueError(f"{name} must be positive and finite, got {v}")
        if self.u_ref_lattice > 0.3:
            raise ValueError(f"u_ref_lattice {self.u_ref_lattice} is too close to the lattice sound speed")

    @property
    def dt_s(self) -> float:
        return self.dx_m * self.u_ref_lattice / self.u_ref_m_s

    @property
    def nu_lattice(self) -> float:
        return self.nu_m2_s * self.dt_s / self.dx_m**2

    def velocity_to_lattice(self, v_m_s):
        return v_m_s * self.dt_s / self.dx_m

    def velocity_to_si(self, v_lattice):
        return v_lattice * self.dx_m / self.dt_s

    @property
    def force_unit_N(self) -> float:
        """One lattice force unit in newtons (rho dx^4 / dt^2)."""
        return self.rho_kg_m3 * self.dx_m**4 / self.dt_s**2

    def steps(self, t_s: float) -> int:
        return max(1, int(round(t_s / self.dt_s)))
