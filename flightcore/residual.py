"""The residual target: the paper's equations for f_net and delta f.

Pure functions on arrays or scalars, SI units, world ENU z up. The dataset's
``residual_N`` column is made by these (see :mod:`flightcore.dataset`).
"""
from __future__ import annotations

import math

import numpy as np

from .constants import G_M_S2

__all__ = ["thrust_up_from_norm", "residual_velocity_difference", "motor_lag_step", "residual_accelerometer"]

def thrust_up_from_norm(thrust_norm, hover_thrust_norm: float, mass_kg: float, r33) -> np.ndarray:
    """World-z thrust (N) from a normalised collective command.

    The free-air model: ``thrust_norm / hover_thrust_norm`` times the weight,
    projected on world z by ``r33`` (the (3,3) entry of body->world, i.e. the
    cosine of the tilt). ``hover_thrust_norm`` is the vehicle's calibrated
    free-air hover thrust (PX4's MPC_THR_HOVER), not the in-flight estimate.
    Python floats in, a Python float out (the same arithmetic, the 100 Hz
    loop's case, without numpy's scalar overhead).
    """
    if type(thrust_norm) is float and type(r33) is float:
        return thrust_norm / hover_thrust_norm * mass_kg * G_M_S2 * r33
    return np.asarray(thrust_norm) / hover_thrust_norm * mass_kg * G_M_S2 * np.asarray(r33)


def residual_velocity_difference(vz_up_k, vz_up_k1, thrust_up_N_k, mass_kg: float, dt_s) -> np.ndarray:
    """The paper's target: ``m((vz[k+1] - vz[k])/Ts + g) - f_u[k]`` (N, up);
    Python floats in, a Python float out."""
    if type(vz_up_k) is float and type(vz_up_k1) is float and type(thrust_up_N_k) is float:
        return mass_kg * ((vz_up_k1 - vz_up_k) / dt_s + G_M_S2) - thrust_up_N_k
    return mass_kg * ((np.asarray(vz_up_k1) - np.asarray(vz_up_k)) / dt_s + G_M_S2) - np.asarray(thrust_up_N_k)


def motor_lag_step(thrust_cmd_N: float, thrust_now_N: float, motor_tau_s: float, dt_s: float) -> tuple[float, float]:
    """One tick of first-order motor lag: with the command ``thrust_cmd_N``
    held over the tick and the motors delivering ``thrust_now_N`` at its
    start, returns (the mean thrust they deliver over the tick, the thrust at
    its end). ``motor_tau_s = 0``: the command itself (the paper's target).

    The paper's target subtracts the commanded thrust; the motors deliver it
    about ``motor_tau_s`` later, so on a fast-changing command (the random
    trajectories) the target carries ``-tau dT/dt`` that no flow produced.
    """
    if motor_tau_s <= 0:
        return float(thrust_cmd_N), float(thrust_cmd_N)
    e = math.exp(-dt_s / motor_tau_s)
    d = thrust_now_N - thrust_cmd_N
    return float(thrust_cmd_N + d * (motor_tau_s / dt_s) * (1.0 - e)), float(thrust_cmd_N + d * e)


def residual_accelerometer(az_up_m_s2, thrust_up_N, mass_kg: float) -> np.ndarray:
    """The less noisy variant: ``m (a_z + g) - f_u``, ``a_z`` the world-frame
    kinematic acceleration from the accelerometer (gravity removed), so that
    ``a_z + g`` is the measured specific force along world z."""
    return mass_kg * (np.asarray(az_up_m_s2) + G_M_S2) - np.asarray(thrust_up_N)
