"""PX4's multicopter position controller (PositionControl.cpp), in ENU.

The structure follows PX4's mc_pos_control:

1. ``vel_sp = vel_ff + MPC_*_P (pos_sp - pos)``, constrained;
2. ``acc_sp = acc_ff + MPC_*_VEL_P_ACC (vel_sp - vel) + I - D``: the
   acceleration feedforward is added here;
3. collective thrust from the acceleration with the hover thrust,
   ``T = T_hover (1 + a_z/g) / cos(tilt)``, limited by MPC_THR_MIN/MAX, body z
   along the horizontal acceleration demand, tilt limited;
4. the hover thrust from :class:`HoverThrustEstimator` (MPC_USE_HTE), with
   the vertical integrator compensated when it changes.

An axis whose setpoint is NaN is "not set", as in PX4: position NaN ->
velocity control, velocity NaN too -> acceleration only.
"""
from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from flightcore.rotations import rot_to_quat
from flowsim.vehicle.params import G_M_S2


@dataclass
class Setpoint:
    """A trajectory setpoint in world ENU (NaN = not set)."""

    pos_enu_m: np.ndarray = field(default_factory=lambda: np.full(3, np.nan))
    vel_enu_m_s: np.ndarray = field(default_factory=lambda: np.full(3, np.nan))
    acc_enu_m_s2: np.ndarray = field(default_factory=lambda: np.full(3, np.nan))
    yaw_rad: float = math.nan
    yawrate_rad_s: float = math.nan

    @staticmethod
    def hold(pos_enu_m, yaw_rad: float = 0.0) -> "Setpoint":
        return Setpoint(pos_enu_m=np.array(pos_enu_m, dtype=float), vel_enu_m_s=np.zeros(3), yaw_rad=yaw_rad)


@dataclass
class ControlOutput:
    thrust_norm: float  # collective, 0..1
    q_sp_wxyz: np.ndarray  # attitude setpoint, body FLU -> ENU
    yawrate_ff_rad_s: float
    acc_sp_enu_m_s2: np.ndarray
    vel_sp_enu_m_s: np.ndarray


class HoverThrustEstimator:
    """PX4's zero-order hover-thrust EKF (hover_thrust_estimator).

    State: the hover thrust ``h`` (normalised). Measurement: the vertical
    acceleration, modelled as ``a_z = g (T / h) - g`` (ENU, T the collective
    thrust projected on world z). Process noise MPC_HTE_HT_NOISE, innovation
    gate MPC_HTE_ACC_GATE.
    """

    def __init__(self, hover_thrust: float, ht_noise: float, acc_gate: float, ht_err_init: float):
        self.h = hover_thrust
        self.P = ht_err_init**2
        self.q = ht_noise**2
        self.gate = acc_gate
        self.r = 5.0  # (m/s^2)^2, PX4 initial acceleration-noise variance
        self.valid = False

    def reset(self, hover_thrust: float, ht_err_init: float) -> None:
        self.h = hover_thrust
        self.P = ht_err_init**2
        self.valid = False

    def update(self, acc_z_up_m_s2: float, thrust_z: float, dt_s: float) -> float:
        self.P += self.q * dt_s
        h = max(self.h, 0.05)
        pred = G_M_S2 * thrust_z / h - G_M_S2
        H = -G_M_S2 * thrust_z / (h * h)
        S = H * self.P * H + self.r
        innov = acc_z_up_m_s2 - pred
        if innov * innov / S > self.gate**2:
            # outlier: PX4 rejects and slowly inflates the noise estimate
            self.r = min(self.r * 1.01, 25.0)
            return self.h
        K = self.P * H / S
        self.h = min(max(self.h + K * innov, 0.1), 0.9)
        self.P = max((1.0 - K * H) * self.P, 1e-8)
        self.valid = self.P < 0.05**2
        return self.h


class PositionController:
    """One PX4-like position/velocity/acceleration loop, run at 100 Hz."""

    def __init__(self, params):
        self.p = params  # ParamStore-like mapping, read every step (live tuning)
        self.vel_int = np.zeros(3)
        self.prev_vel = np.zeros(3)
        self.hover_thrust = float(params["MPC_THR_HOVER"])
        self.hte = HoverThrustEstimator(
            self.hover_thrust,
            params["MPC_HTE_HT_NOISE"],
            params["MPC_HTE_ACC_GATE"],
            params["MPC_HTE_HT_ERR_I"],
        )
        self._acc_sp = np.zeros(3)

    def reset_integrators(self) -> None:
        self.vel_int[:] = 0.0

    def reset_hover_thrust(self) -> None:
        self.hover_thrust = float(self.p["MPC_THR_HOVER"])
        self.hte.reset(self.hover_thrust, self.p["MPC_HTE_HT_ERR_I"])

    def update_hover_thrust(self, acc_z_up_m_s2: float, thrust_z: float, vel_enu: np.ndarray, dt_s: float) -> None:
        """Run the estimator and hand a new hover thrust to the controller."""
        p = self.p
        if not int(p["MPC_USE_HTE"]):
            self.hover_thrust = float(p["MPC_THR_HOVER"])
            return
        if abs(vel_enu[2]) > p["MPC_HTE_VZ_THR"] or math.hypot(vel_enu[0], vel_enu[1]) > p["MPC_HTE_VXY_THR"]:
            return
        new = self.hte.update(acc_z_up_m_s2, thrust_z, dt_s)
        old = self.hover_thrust
        if new != old:
            # PX4 PositionControl::updateHoverThrust: keep the thrust unchanged
            a = self._acc_sp[2]
            a_new = (1.0 + a / G_M_S2) * old / new * G_M_S2 - G_M_S2
            self.vel_int[2] += a_new - a
            self.hover_thrust = new

    def update(self, sp: Setpoint, pos: np.ndarray, vel: np.ndarray, dt_s: float, landed: bool,
               yaw_rad: float = math.nan) -> ControlOutput:
        """One step; ``yaw_rad`` is the current heading, the yaw setpoint
        when the setpoint leaves yaw unset."""
        p = self.p
        pos_gain = np.array([p["MPC_XY_P"], p["MPC_XY_P"], p["MPC_Z_P"]])
        vp = np.array([p["MPC_XY_VEL_P_ACC"], p["MPC_XY_VEL_P_ACC"], p["MPC_Z_VEL_P_ACC"]])
        vi = np.array([p["MPC_XY_VEL_I_ACC"], p["MPC_XY_VEL_I_ACC"], p["MPC_Z_VEL_I_ACC"]])
        vd = np.array([p["MPC_XY_VEL_D_ACC"], p["MPC_XY_VEL_D_ACC"], p["MPC_Z_VEL_D_ACC"]])

        # 1. position -> velocity (NaN position: pure velocity control)
        vel_ff = np.where(np.isfinite(sp.vel_enu_m_s), sp.vel_enu_m_s, 0.0)
        pos_err = np.where(np.isfinite(sp.pos_enu_m), sp.pos_enu_m - pos, 0.0)
        vel_sp = vel_ff + pos_gain * pos_err
        has_vel = np.isfinite(sp.pos_enu_m) | np.isfinite(sp.vel_enu_m_s)
        xy = math.hypot(vel_sp[0], vel_sp[1])
        vmax_xy = p["MPC_XY_VEL_MAX"]
        if xy > vmax_xy:
            vel_sp[:2] *= vmax_xy / xy
        vel_sp[2] = min(max(vel_sp[2], -p["MPC_Z_VEL_MAX_DN"]), p["MPC_Z_VEL_MAX_UP"])

        # 2. velocity -> acceleration, with the acceleration feedforward
        acc_ff = np.where(np.isfinite(sp.acc_enu_m_s2), sp.acc_enu_m_s2, 0.0)
        vel_dot = (vel - self.prev_vel) / dt_s
        self.prev_vel = vel.copy()
        vel_err = np.where(has_vel, vel_sp - vel, 0.0)
        acc_sp = acc_ff + vp * vel_err + self.vel_int - vd * vel_dot * has_vel
        self._acc_sp = acc_sp

        # 3. acceleration -> thrust vector (PX4 _accelerationControl, ENU)
        body_z = np.array([acc_sp[0], acc_sp[1], G_M_S2])
        body_z /= np.linalg.norm(body_z)
        tilt_max = math.radians(p["MPC_TILTMAX_AIR"])
        cos_tilt = body_z[2]
        if math.acos(min(cos_tilt, 1.0)) > tilt_max:
            h = math.hypot(body_z[0], body_z[1])
            body_z[:2] *= math.sin(tilt_max) / h
            body_z[2] = math.cos(tilt_max)
            cos_tilt = body_z[2]
        ht = self.hover_thrust
        thrust = ht * (1.0 + acc_sp[2] / G_M_S2) / cos_tilt
        thr_min, thr_max = p["MPC_THR_MIN"], p["MPC_THR_MAX"]
        thrust_c = min(max(thrust, thr_min), thr_max)

        # anti-windup in z (PX4: stop integrating into the saturated side)
        if (thrust_c <= thr_min and vel_err[2] <= 0.0) or (thrust_c >= thr_max and vel_err[2] >= 0.0):
            vel_err[2] = 0.0
        if landed:
            self.vel_int[:] = 0.0
        else:
            self.vel_int += vel_err * vi * dt_s
            # PX4 limits the vertical integrator so it alone cannot exceed g
            self.vel_int[2] = min(max(self.vel_int[2], -G_M_S2), G_M_S2)

        # PositionControl.cpp: a NaN yaw setpoint is the current yaw (no yaw
        # correction), so a yaw-rate feed-forward alone turns the vehicle
        yaw = sp.yaw_rad if math.isfinite(sp.yaw_rad) else (yaw_rad if math.isfinite(yaw_rad) else 0.0)
        q_sp = attitude_from_body_z(body_z, yaw)
        yawrate = sp.yawrate_rad_s if math.isfinite(sp.yawrate_rad_s) else 0.0
        return ControlOutput(thrust_c, q_sp, yawrate, acc_sp, vel_sp)


def attitude_from_body_z(body_z: np.ndarray, yaw_rad: float) -> np.ndarray:
    """PX4 ControlMath::bodyzToAttitude in ENU/FLU: quaternion whose body z
    is ``body_z`` and whose heading is ``yaw_rad`` (from world x, CCW)."""
    z = body_z / np.linalg.norm(body_z)
    # the two cross products written out, with np.cross's terms in its order
    # (the same numbers; np.cross on 3-vectors costs more than the control law)
    z0, z1, z2 = z.tolist()
    y0, y1 = -math.sin(yaw_rad), math.cos(yaw_rad)
    x = np.array([y1 * z2 - 0.0 * z1, 0.0 * z0 - y0 * z2, y0 * z1 - y1 * z0])  # y_c x z, y_c = (y0, y1, 0)
    n = np.linalg.norm(x)
    if n < 1e-6:
        x = np.array([math.cos(yaw_rad), math.sin(yaw_rad), 0.0])
    else:
        x /= n
    x0, x1, x2 = x.tolist()
    y = np.array([z1 * x2 - z2 * x1, z2 * x0 - z0 * x2, z0 * x1 - z1 * x0])  # z x x
    R = np.empty((3, 3))
    R[:, 0], R[:, 1], R[:, 2] = x, y, z
    return rot_to_quat(R)
