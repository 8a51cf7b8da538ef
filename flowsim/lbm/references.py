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

from ..vehicle.params import (
    P600,
    RHO_AIR_KG_M3,
    ROTOR_SPACING_ADJACENT_M,
    ROTOR_SPACING_OPPOSITE_M,
)


def cheeseman_bennett(z_m, radius_m: float = P600["rotor_radius_m"]):
    z = np.asarray(z_m, dtype=float)
    return 1.0 / (1.0 - (radius_m / (4.0 * z)) ** 2)


def sanchez_cuevas(
    z_m,
    k_b: float = 2.0,
    radius_m: float = P600["rotor_radius_m"],
    d_m: float = ROTOR_SPACING_ADJACENT_M,
    b_m: float = ROTOR_SPACING_OPPOSITE_M,
):
    z = np.asarray(z_m, dtype=float)
    r2 = radius_m**2
    denom = (
        1.0
        - (radius_m / (4.0 * z)) ** 2
        - r2 * z / (d_m**2 + 4.0 * z**2) ** 1.5
        - 0.5 * r2 * z / (2.0 * d_m**2 + 4.0 * z**2) ** 1.5
        - 2.0 * r2 * k_b * z / (b_m**2 + 4.0 * z**2) ** 1.5
    )
    return 1.0 / denom


def induced_velocity_m_s(thrust_N, radius_m: float = P600["rotor_radius_m"], rho: float = RHO_AIR_KG_M3):
    return np.sqrt(np.asarray(thrust_N, dtype=float) / (2.0 * rho * math.pi * radius_m**2))
