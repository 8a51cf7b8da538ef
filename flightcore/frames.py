"""ENU/FLU <-> NED/FRD: the one place where frames are converted.

Physics inside flowsim is world ENU (x east, y north, z up) with body FLU
(x forward, y left, z up). MAVLink is world NED (x north, y east, z down)
with body FRD. Every MAVLink message flowsim sends or reads goes through
these functions.
"""
from __future__ import annotations

import math

import numpy as np

from .rotations import quat_to_rot, rot_to_quat

# world: NED <- ENU (north = y_enu, east = x_enu, down = -z_enu); an involution
T_NED_ENU = np.array([[0.0, 1.0, 0.0], [1.0, 0.0, 0.0], [0.0, 0.0, -1.0]])
# body: FRD <- FLU
T_FRD_FLU = np.diag([1.0, -1.0, -1.0])


def enu_to_ned(v_enu) -> np.ndarray:
    v = np.asarray(v_enu, dtype=float)
    return np.array([v[1], v[0], -v[2]])


ned_to_enu = enu_to_ned  # the same swap and sign flip


def flu_to_frd(v_flu) -> np.ndarray:
    v = np.asarray(v_flu, dtype=float)
    return np.array([v[0], -v[1], -v[2]])


frd_to_flu = flu_to_frd


def rot_enu_flu_to_ned_frd(R_enu_flu: np.ndarray) -> np.ndarray:
    return T_NED_ENU @ R_enu_flu @ T_FRD_FLU


rot_ned_frd_to_enu_flu = rot_enu_flu_to_ned_frd  # both maps are involutions


def quat_enu_flu_to_ned_frd(q_enu_flu) -> np.ndarray:
    return rot_to_quat(rot_enu_flu_to_ned_frd(quat_to_rot(q_enu_flu)))


quat_ned_frd_to_enu_flu = quat_enu_flu_to_ned_frd


def euler_ned_frd(R_ned_frd: np.ndarray) -> tuple[float, float, float]:
    """(roll, pitch, yaw) in rad, aerospace ZYX convention, as PX4 reports."""
    roll = math.atan2(R_ned_frd[2, 1], R_ned_frd[2, 2])
    pitch = -math.asin(max(-1.0, min(1.0, R_ned_frd[2, 0])))
    yaw = math.atan2(R_ned_frd[1, 0], R_ned_frd[0, 0])
    return roll, pitch, yaw


def yaw_ned_to_enu(yaw_ned_rad: float) -> float:
    """Heading from north, clockwise -> angle of body x from east, CCW."""
    return math.pi / 2 - yaw_ned_rad


yaw_enu_to_ned = yaw_ned_to_enu
