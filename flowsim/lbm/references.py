"""Reference curves the LBM cases are checked against (not used to drive them).

Ground effect, thrust ratio T_IGE / T_OGE at equal rotor speed, z the rotor
plane height above the floor:

- Cheeseman & Bennett (1955), single rotor: 1 / (1 - (R / 4z)^2).
- Sanchez-Cuevas, Heredia & Ollero (2017), Int. J. Aerospace Eng.,
  doi 10.1155/2017/1823056, multirotor with d the adjacent-rotor spacing,
  b the opposite-rotor spacing and K_b a body coefficient.

Momentum theory: hover induced velocity sqrt(T / (2 rho A)).
"""
from __future__ import annotations

import math

import numpy as np

from flightcore import ground_effect
from flowsim.vehicle.params import (
    P600,
    RHO_AIR_KG_M3,
    ROTOR_SPACING_ADJACENT_M,
    ROTOR_SPACING_OPPOSITE_M,
)


def cheeseman_bennett(z_m, radius_m: float = P600["rotor_radius_m"]):
    """:func:`flightcore.ground_effect.cheeseman_bennett_ratio`, unclamped, as an array."""
    return np.asarray(ground_effect.cheeseman_bennett_ratio(np.asarray(z_m, dtype=float), radius_m, 0.0))


def sanchez_cuevas(
    z_m,
    k_b: float = 2.0,
    radius_m: float = P600["rotor_radius_m"],
    d_m: float = ROTOR_SPACING_ADJACENT_M,
    b_m: float = ROTOR_SPACING_OPPOSITE_M,
):
    """:func:`flightcore.ground_effect.sanchez_cuevas_ratio`, unclamped, as an array."""
    return np.asarray(ground_effect.sanchez_cuevas_ratio(np.asarray(z_m, dtype=float), radius_m, d_m, b_m, k_b, 0.0))


def induced_velocity_m_s(thrust_N, radius_m: float = P600["rotor_radius_m"], rho: float = RHO_AIR_KG_M3):
    return np.sqrt(np.asarray(thrust_N, dtype=float) / (2.0 * rho * math.pi * radius_m**2))



def cheeseman_bennett_equal_speed(z_m, thrust_at_inflow, radius_m: float = P600["rotor_radius_m"],
                                  rho: float = RHO_AIR_KG_M3, iterations: int = 100):
    """Cheeseman-Bennett's image-reduced inflow, as a thrust ratio at *equal rotor speed*.

    The formula 1 / (1 - (R/4z)^2) holds at equal power. At equal rotor
    speed the inflow is momentum theory's for the thrust, times
    1 - (R/4z)^2, and the thrust is the blade's at that inflow:
    ``thrust_at_inflow(v)`` gives the thrust (N) at inflow v (m/s, down
    through the disk) at the fixed rotor speed, e.g.
    ``lambda v: blade.thrust_N(blade.omega_hover_rad_s, v)`` for a
    :class:`.rotor.BladeElementRotor`. Solved by fixed-point iteration (a
    contraction: the inflow moves as the square root of the thrust);
    returns T_IGE / T_OGE. For the P600's blade (C_T falling with the inflow
    ratio) it is 1.053 / 1.013 / 1.003 at z/R = 1 / 2 / 4.
    """
    def solve(factor: float) -> float:
        t = float(thrust_at_inflow(0.0))
        for _ in range(iterations):
            t = float(thrust_at_inflow(factor * float(induced_velocity_m_s(t, radius_m, rho))))
        return t

    z = np.atleast_1d(np.asarray(z_m, dtype=float))
    t_oge = solve(1.0)
    out = np.array([solve(1.0 - (radius_m / (4.0 * zi)) ** 2) / t_oge for zi in z])
    return out if np.ndim(z_m) else float(out[0])
