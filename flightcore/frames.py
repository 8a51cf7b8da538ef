"""ENU/FLU <-> NED/FRD: the one place where frames are converted.

Physics inside flowsim is world ENU (x east, y north, z up) with body FLU
(x forward, y left, z up). MAVLink is world NED (x north, y east, z down)
with body FRD. Every MAVLink message flowsim sends or reads goes through
these functions, and so do the companion's MAVLink adapter
(:mod:`companion.link`) and its log readers (:mod:`companion.logs`),
the two places where the companion meets NED.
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


def enu_to_ned_floats(x: float, y: float, z: float) -> tuple[float, float, float]:
    """:func:`enu_to_ned` of one vector given and returned as Python floats
    (the same values, without arrays: the 100 Hz loop's setpoint)."""
    return float(y), float(x), -float(z)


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


# ----- MAVLink's NED/FRD attitude quaternion (w, x, y, z), read into ENU/FLU -----
# Every function below takes R_ned<-frd as a quaternion, one of shape (4,) or
# many of shape (..., 4), and returns world-ENU / body-FLU quantities.


def _wxyz(q_ned_frd):
    q = np.asarray(q_ned_frd, dtype=float)
    return q[..., 0], q[..., 1], q[..., 2], q[..., 3]


def frd_to_enu_one(q_ned_frd: tuple, v_frd: tuple) -> tuple[float, float, float]:
    """One body-FRD vector (3 floats) in world ENU by one NED/FRD quaternion
    (4 floats), in plain floats: what the companion's link runs on every
    attitude and IMU message (numpy on 0-d values costs it ~50 times as much)."""
    w, x, y, z = q_ned_frd
    a, b, c = v_frd
    north = (1 - 2 * (y * y + z * z)) * a + 2 * (x * y - w * z) * b + 2 * (x * z + w * y) * c
    east = 2 * (x * y + w * z) * a + (1 - 2 * (x * x + z * z)) * b + 2 * (y * z - w * x) * c
    down = 2 * (x * z - w * y) * a + 2 * (y * z + w * x) * b + (1 - 2 * (x * x + y * y)) * c
    return (east, north, -down)


def frd_to_enu(q_ned_frd, v_frd) -> np.ndarray:
    """Body-FRD vector(s) ``v_frd`` (..., 3) in world ENU, by the NED/FRD
    attitude quaternion(s): ``T_ENU_NED @ R_ned<-frd @ v`` (e.g. the
    accelerometer's specific force in the world)."""
    if np.shape(q_ned_frd) == (4,) and np.shape(v_frd) == (3,):
        return np.array(frd_to_enu_one(np.asarray(q_ned_frd, dtype=float).tolist(),
                                       np.asarray(v_frd, dtype=float).tolist()))
    w, x, y, z = _wxyz(q_ned_frd)
    v = np.asarray(v_frd, dtype=float)
    a, b, c = v[..., 0], v[..., 1], v[..., 2]
    north = (1 - 2 * (y * y + z * z)) * a + 2 * (x * y - w * z) * b + 2 * (x * z + w * y) * c
    east = 2 * (x * y + w * z) * a + (1 - 2 * (x * x + z * z)) * b + 2 * (y * z - w * x) * c
    down = 2 * (x * z - w * y) * a + 2 * (y * z + w * x) * b + (1 - 2 * (x * x + y * y)) * c
    return np.stack([east, north, -down], axis=-1)


def frd_to_up(q_ned_frd, v_frd) -> np.ndarray:
    """The world-up (ENU z) component of body-FRD vector(s): ``frd_to_enu(...)[..., 2]``."""
    w, x, y, z = _wxyz(q_ned_frd)
    v = np.asarray(v_frd, dtype=float)
    return -(2 * (x * z - w * y) * v[..., 0] + 2 * (y * z + w * x) * v[..., 1] + (1 - 2 * (x * x + y * y)) * v[..., 2])


def r33_enu_flu(q_ned_frd):
    """``R_enu<-flu[2, 2]``, the world-up component of body up (cos of the
    tilt), from the NED/FRD quaternion(s): the same number as ``R_ned<-frd[2, 2]``."""
    if isinstance(q_ned_frd, tuple):  # one quaternion in plain floats (the link's)
        w, x, y, z = q_ned_frd
        return 1.0 - 2.0 * (x * x + y * y)
    w, x, y, z = _wxyz(q_ned_frd)
    return 1.0 - 2.0 * (x * x + y * y)


def thrust_axis_enu(q_ned_frd) -> tuple[float, float, float]:
    """Unit vector along which the rotors push (body +z FLU = -z FRD) in
    world ENU, from one NED/FRD quaternion: the third column of ``R_enu<-flu``.
    Plain floats: the companion's link runs it on every attitude message."""
    w, x, y, z = q_ned_frd
    # minus the third column of R_ned<-frd, then NED -> ENU (x_e = y_n, y_e = x_n, z_e = -z_n)
    return (-2.0 * (y * z - w * x), -2.0 * (x * z + w * y), 1.0 - 2.0 * (x * x + y * y))


def yaw_ned_from_quat_ned_frd(q_ned_frd) -> float:
    """PX4's heading (rad, from north, clockwise) of one NED/FRD quaternion."""
    w, x, y, z = q_ned_frd
    return math.atan2(2 * (w * z + x * y), 1 - 2 * (y * y + z * z))
