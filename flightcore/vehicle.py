"""The Amovlab P600's published geometry and mass: what a user of the real
vehicle knows, each value with its unit and its source.

This is the part of the vehicle that the companion, the learners and the
simulator share. The simulator's own model of the vehicle (inertia, motor
lag, drag, thrust limits: estimates the companion must not rely on) is in
:mod:`flowsim.vehicle.params`.
"""
from __future__ import annotations

import math

#: Take-off mass (kg): Amovlab P600 with an Allspark NX board (paper, Sec. V-A).
P600_MASS_KG = 3.3
#: Motor to opposite motor (m): Amovlab P600 spec; the paper.
P600_WHEELBASE_M = 0.600
#: Rotor radius (m): 15-inch class propeller (paper, Sec. V-A).
P600_ROTOR_RADIUS_M = 0.19
#: Height of the centre of mass above the floor when landed (m): landing
#: gear. PX4's home, and the companion's altitude zero, sit there.
P600_LANDED_COM_HEIGHT_M = 0.15

_ARM_M = P600_WHEELBASE_M / 2.0  # centre to rotor hub
_S = _ARM_M / math.sqrt(2.0)
#: Adjacent and opposite rotor spacing (m) of the X frame, as the
#: Sanchez-Cuevas ground-effect model needs them (d and b).
P600_ROTOR_SPACING_ADJACENT_M = 2.0 * _S  # 0.424 m
P600_ROTOR_SPACING_OPPOSITE_M = 2.0 * _ARM_M  # 0.600 m
