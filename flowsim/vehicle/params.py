"""flowsim's model of the Amovlab P600: each value with its unit and its source.

The published geometry and mass come from :mod:`flightcore.vehicle`; the
rest (inertia, motor lag, thrust limit, drag) are the simulator's estimates,
which the companion never reads.

Frames: body FLU (x forward, y left, z up), world ENU. Rotors in an X
configuration, numbered as PX4's quad-X mixer numbers them (1 front right,
2 rear left, 3 front left, 4 rear right; here 0-based).
"""
from __future__ import annotations

import math

import numpy as np

from flightcore.constants import G_M_S2, RHO_AIR_KG_M3
from flightcore.vehicle import (P600_LANDED_COM_HEIGHT_M, P600_MASS_KG, P600_ROTOR_RADIUS_M,
                                P600_ROTOR_SPACING_ADJACENT_M, P600_ROTOR_SPACING_OPPOSITE_M, P600_WHEELBASE_M)

_S = P600_ROTOR_SPACING_ADJACENT_M / 2.0

P600 = {
    "mass_kg": P600_MASS_KG,
    "wheelbase_m": P600_WHEELBASE_M,
    "rotor_radius_m": P600_ROTOR_RADIUS_M,
    # Rotor hub positions in body FLU (m), PX4 quad-X order.
    "rotor_pos_body_m": np.array(
        [
            [+_S, -_S, 0.06],  # 1 front right, CCW
            [-_S, +_S, 0.06],  # 2 rear left, CCW
            [+_S, +_S, 0.06],  # 3 front left, CW
            [-_S, -_S, 0.06],  # 4 rear right, CW
        ]
    ),  # z: rotor plane 0.06 m above the centre of mass (estimated from photos)
    # Spin direction seen from above: +1 counter-clockwise (yaw reaction -).
    "rotor_dir": np.array([+1.0, +1.0, -1.0, -1.0]),
    # Inertia about the centre of mass (kg m^2): four 0.2 kg motor+prop
    # masses on 0.3 m arms plus a 2.5 kg 0.25 x 0.25 x 0.15 m body (estimate).
    "inertia_kg_m2": np.diag([0.054, 0.054, 0.098]),
    # Maximum thrust per rotor (N): chosen so that hover needs half of it,
    # matching PX4's default MPC_THR_HOVER = 0.5 (thrust-to-weight 2.0).
    "thrust_max_N": 2.0 * P600_MASS_KG * G_M_S2 / 4.0,
    # Yaw reaction torque per newton of thrust (m): typical of 15-inch props
    # (RotorPy's hummingbird k_m/k_eta = 0.013; larger props ~0.016).
    "torque_per_thrust_m": 0.016,
    # First-order motor+ESC lag (s): typical of 4114-class motors with 15 in
    # props (RotorPy uses 0.015-0.05 s for its vehicles).
    "motor_tau_s": 0.030,
    # Quadratic body drag coefficient (N / (m/s)^2): 0.5 rho Cd A with
    # Cd ~ 1.0 and a 0.08 m^2 frontal/planform area.
    "drag_quadratic_N_s2_m2": 0.5 * RHO_AIR_KG_M3 * 1.0 * 0.08,
    # Height of the centre of mass above the floor when landed (m): landing gear.
    "landed_com_height_m": P600_LANDED_COM_HEIGHT_M,
}

# Rotor spacings the ground-effect model needs (Sanchez-Cuevas et al. 2017):
# d adjacent rotors, b opposite rotors.
ROTOR_SPACING_ADJACENT_M = P600_ROTOR_SPACING_ADJACENT_M
ROTOR_SPACING_OPPOSITE_M = P600_ROTOR_SPACING_OPPOSITE_M


def hover_thrust_per_rotor_N(params: dict = P600) -> float:
    return params["mass_kg"] * G_M_S2 / 4.0


def induced_velocity_hover_m_s(params: dict = P600) -> float:
    """Momentum-theory induced velocity at hover, sqrt(T / (2 rho A))."""
    area = math.pi * params["rotor_radius_m"] ** 2
    return math.sqrt(hover_thrust_per_rotor_N(params) / (2.0 * RHO_AIR_KG_M3 * area))
