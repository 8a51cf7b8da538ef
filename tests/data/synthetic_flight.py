"""A multicopter flight with a known residual force, for the log writers of
the retrain tests (:mod:`ardupilot_logs`, :mod:`px4_logs`).

Closed-form and smooth (the position's first two derivatives continuous),
so a log of it at any rate can be checked against the truth: on the ground
disarmed, armed at idle, take-off to 1.2 m, two slow bobs of 0.3 m with roll
and pitch while a residual force ``0.8 sin(3t) + 0.3`` N acts, descent,
touchdown, on the ground, disarmed. The thrust command is what the dynamics
need, in the autopilots' unit (fraction of full thrust, ``hover`` at hover).
On the ground the ground's reaction holds the rest: ``residual_N`` there is
what a retrain must not see.
"""
from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from flightcore.constants import G_M_S2

DT_S = 0.0025  # the truth's time base, 400 Hz
T0_S = 0.005  # the vehicle's clock at the first sample


@dataclass
class Flight:
    t_s: np.ndarray
    z_up_m: np.ndarray
    vz_up_m_s: np.ndarray
    az_up_m_s2: np.ndarray
    residual_N: np.ndarray  # up, N: the flow's force in the air, the ground's reaction on it
    airborne: np.ndarray
    roll_rad: np.ndarray
    pitch_rad: np.ndarray
    yaw_rad: np.ndarray
    q_ned_frd: np.ndarray  # (T, 4) w, x, y, z
    specific_force_frd: np.ndarray  # (T, 3) what an accelerometer measures, body FRD
    throttle: np.ndarray  # collective thrust command, fraction of full thrust
    armed: np.ndarray
    landed_state: np.ndarray  # MAV_LANDED_STATE: 1 on the ground, 2 in the air
    hover: float
    mass_kg: float
    arm_s: float
    takeoff_s: float  # the land detector's "not landed"
    maybe_landed_s: float
    landed_s: float
    disarm_s: float


def _smooth_step(t, t0, t1):
    """0 -> 1 over [t0, t1] with zero slope and curvature at both ends, and
    its first two derivatives."""
    x = np.clip((t - t0) / (t1 - t0), 0.0, 1.0)
    s = x * x * x * (10 - 15 * x + 6 * x * x)
    ds = 30 * x * x * (1 - x) ** 2 / (t1 - t0)
    dds = 60 * x * (1 - x) * (1 - 2 * x) / (t1 - t0) ** 2
    inside = (t > t0) & (t < t1)
    return s, np.where(inside, ds, 0.0), np.where(inside, dds, 0.0)


def _quat_zyx(roll, pitch, yaw):
    cr, sr, cp, sp, cy, sy = (np.cos(roll / 2), np.sin(roll / 2), np.cos(pitch / 2), np.sin(pitch / 2),
                              np.cos(yaw / 2), np.sin(yaw / 2))
    return np.stack([cr * cp * cy + sr * sp * sy, sr * cp * cy - cr * sp * sy,
                     cr * sp * cy + sr * cp * sy, cr * cp * sy - sr * sp * cy], axis=-1)


def synthetic_flight(*, mass_kg: float = 3.3, hover: float = 0.40, duration_s: float = 16.0,
                     ground_only: bool = False) -> Flight:
    """The flight (module docstring); ``ground_only``: armed at idle, never takes off."""
    t = np.arange(0.0, duration_s, DT_S)
    t_arm, t_up0, t_up1 = 2.0, 2.5, 4.5
    t_dn0 = duration_s - 4.5
    t_dn1 = t_dn0 + 2.0
    s1, ds1, dds1 = _smooth_step(t, t_up0, t_up1)
    s2, ds2, dds2 = _smooth_step(t, t_dn0, t_dn1)
    # the bob: A sin^4(w tau / 2), two periods, starting and ending with no speed nor acceleration
    span = (t >= t_up1) & (t <= t_dn0)
    A, w = 0.3, 4.0 * math.pi / (t_dn0 - t_up1)
    u = 0.5 * w * (t - t_up1)
    su, cu = np.sin(u), np.cos(u)
    bob = np.where(span, A * su ** 4, 0.0)
    dbob = np.where(span, 2 * A * w * su ** 3 * cu, 0.0)
    ddbob = np.where(span, A * w * w * (3 * su ** 2 * cu ** 2 - su ** 4), 0.0)
    k = 0.0 if ground_only else 1.0
    z = k * (1.2 * (s1 - s2) + bob)
    vz = k * (1.2 * (ds1 - ds2) + dbob)
    az = k * (1.2 * (dds1 - dds2) + ddbob)
    air = (t > t_up0) & (t < t_dn1) & (not ground_only)
    env = s1 - s2
    roll = np.where(air, 0.10 * np.sin(0.7 * t) * env, 0.0)
    pitch = np.where(air, 0.05 * np.sin(0.5 * t + 1.0) * env, 0.0)
    yaw = 0.6 + 0.02 * t
    res = np.where(air, 0.8 * np.sin(3.0 * t) + 0.3, 0.0)
    weight = mass_kg * G_M_S2
    r33 = np.cos(roll) * np.cos(pitch)
    armed = (t >= t_arm) & (t < duration_s - 0.5)
    idle = 0.08
    f_up = mass_kg * (az + G_M_S2) - res  # the thrust's world-up component the dynamics need
    throttle = np.where(air, f_up / weight * hover / r33, np.where(armed, idle, 0.0))
    true_res = np.where(air, res, weight - throttle / hover * weight)
    q = _quat_zyx(roll, pitch, yaw)
    # specific force, body FRD: R^T (a - g), a and g in NED
    w_, x_, y_, z_ = q[:, 0], q[:, 1], q[:, 2], q[:, 3]
    R = np.empty((len(t), 3, 3))
    R[:, 0] = np.stack([1 - 2 * (y_ * y_ + z_ * z_), 2 * (x_ * y_ - w_ * z_), 2 * (x_ * z_ + w_ * y_)], -1)
    R[:, 1] = np.stack([2 * (x_ * y_ + w_ * z_), 1 - 2 * (x_ * x_ + z_ * z_), 2 * (y_ * z_ - w_ * x_)], -1)
    R[:, 2] = np.stack([2 * (x_ * z_ - w_ * y_), 2 * (y_ * z_ + w_ * x_), 1 - 2 * (x_ * x_ + y_ * y_)], -1)
    a_ned = np.zeros((len(t), 3))
    a_ned[:, 2] = -az
    f_frd = np.einsum("tji,tj->ti", R, a_ned - np.array([0.0, 0.0, G_M_S2]))
    landed_state = np.where((t > t_up0 + 0.05) & (t < t_dn1 + 0.6) & (not ground_only), 2, 1)
    return Flight(t_s=t + T0_S, z_up_m=z, vz_up_m_s=vz, az_up_m_s2=az, residual_N=true_res, airborne=air,
                  roll_rad=roll, pitch_rad=pitch, yaw_rad=yaw, q_ned_frd=q, specific_force_frd=f_frd,
                  throttle=throttle, armed=armed, landed_state=landed_state, hover=hover, mass_kg=mass_kg,
                  arm_s=t_arm + T0_S, takeoff_s=t_up0 + 0.05 + T0_S, maybe_landed_s=t_dn1 + 0.3 + T0_S,
                  landed_s=t_dn1 + 0.6 + T0_S, disarm_s=duration_s - 0.5 + T0_S)


def truth_at(flight: Flight, t_s, *, interval_s: float = 0.0) -> np.ndarray:
    """The true residual at times ``t_s``; ``interval_s`` > 0: its mean over
    ``[t, t + interval_s]`` (what the velocity-difference target measures)."""
    t_s = np.asarray(t_s, dtype=float)
    if interval_s <= 0:
        return np.interp(t_s, flight.t_s, flight.residual_N)
    c = np.concatenate([[0.0], np.cumsum(flight.residual_N[:-1] * np.diff(flight.t_s))])
    return (np.interp(t_s + interval_s, flight.t_s, c) - np.interp(t_s, flight.t_s, c)) / interval_s
