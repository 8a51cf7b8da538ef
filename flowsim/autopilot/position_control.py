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

Steps 1-3 are :func:`control_law`, compiled (numba; checked against the
numpy form in ``tests/flowsim/test_speed_equivalence.py``); the estimator
and the parameters stay in Python.
"""
from __future__ import annotations

import math
from dataclasses import dataclass, field

import numba as nb
import numpy as np

from flowsim._kernels import rot_to_quat_into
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
        self.p = params  # ParamStore-like mapping, read every step (live tuning; cached while its version holds)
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
        self._law_out = np.zeros(LAW_OUT_LEN)
        self._law_par = np.zeros(len(LAW_PARAMS))
        self._law_version: object = object()  # never a ParamStore's version: the first tick builds the vector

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

    def _law_params(self) -> np.ndarray:
        """The MPC_* gains and limits the compiled law reads (:data:`LAW_PARAMS`),
        rebuilt only when a parameter was set since the last tick."""
        p = self.p
        version = getattr(p, "version", None)
        if version is None or version != self._law_version:
            self._law_par = np.array([p[k] for k in LAW_PARAMS[:-1]] + [math.radians(p["MPC_TILTMAX_AIR"])])
            self._law_version = version
        return self._law_par

    def update(self, sp: Setpoint, pos: np.ndarray, vel: np.ndarray, dt_s: float, landed: bool,
               yaw_rad: float = math.nan) -> ControlOutput:
        """One step; ``yaw_rad`` is the current heading, the yaw setpoint
        when the setpoint leaves yaw unset."""
        out = self._law_out
        control_law(np.asarray(sp.pos_enu_m, dtype=float), np.asarray(sp.vel_enu_m_s, dtype=float),
                    np.asarray(sp.acc_enu_m_s2, dtype=float), float(sp.yaw_rad), float(sp.yawrate_rad_s),
                    np.asarray(pos, dtype=float), np.asarray(vel, dtype=float), float(dt_s), bool(landed),
                    float(yaw_rad), self.hover_thrust, self._law_params(), self.vel_int, self.prev_vel, out)
        self._acc_sp = out[LAW_ACC:LAW_ACC + 3].copy()
        return ControlOutput(float(out[LAW_THRUST]), out[LAW_Q:LAW_Q + 4].copy(), float(out[LAW_YAWRATE]),
                             self._acc_sp.copy(), out[LAW_VEL:LAW_VEL + 3].copy())


# The parameters control_law() reads, in the order of its `par` vector (the
# last one in radians: MPC_TILTMAX_AIR converted once).
LAW_PARAMS = ("MPC_XY_P", "MPC_Z_P", "MPC_XY_VEL_P_ACC", "MPC_Z_VEL_P_ACC", "MPC_XY_VEL_I_ACC", "MPC_Z_VEL_I_ACC",
              "MPC_XY_VEL_D_ACC", "MPC_Z_VEL_D_ACC", "MPC_XY_VEL_MAX", "MPC_Z_VEL_MAX_DN", "MPC_Z_VEL_MAX_UP",
              "MPC_THR_MIN", "MPC_THR_MAX", "MPC_TILTMAX_AIR")
# the slots of control_law()'s `out` vector
LAW_THRUST, LAW_Q, LAW_YAWRATE, LAW_ACC, LAW_VEL, LAW_OUT_LEN = 0, 1, 5, 6, 9, 12


@nb.njit(cache=True)
def _norm3(a0, a1, a2):
    # the Euclidean norm as a sum of squares, left to right: the same
    # arithmetic in Python floats (the tests' reference) and here
    return math.sqrt(a0 * a0 + a1 * a1 + a2 * a2)


@nb.njit(cache=True)
def _clamp(x, lo, hi):
    # min(max(x, lo), hi) with Python's min/max: the bound only where it is strictly past
    if lo > x:
        x = lo
    if hi < x:
        x = hi
    return x


@nb.njit(cache=True)
def control_law(sp_pos, sp_vel, sp_acc, sp_yaw, sp_yawrate, pos, vel, dt_s, landed, yaw_now, hover_thrust, par,
                vel_int, prev_vel, out):
    """One step of PX4's position, velocity and acceleration control
    (PositionControl.cpp, ENU) as :class:`PositionController` runs it.

    ``par``: :data:`LAW_PARAMS`; ``vel_int`` (the velocity integrator) and
    ``prev_vel`` (the last tick's velocity, for the derivative) are updated
    in place; ``out`` (:data:`LAW_OUT_LEN`) receives the collective thrust,
    the attitude setpoint (w, x, y, z; body FLU to ENU), the yaw-rate
    feedforward, the acceleration and the velocity setpoints."""
    g = G_M_S2
    pos_gain = (par[0], par[0], par[1])
    vp = (par[2], par[2], par[3])
    vi = (par[4], par[4], par[5])
    vd = (par[6], par[6], par[7])
    vmax_xy, vmax_dn, vmax_up = par[8], par[9], par[10]
    thr_min, thr_max, tilt_max = par[11], par[12], par[13]

    # 1. position -> velocity (NaN position: pure velocity control)
    vel_sp = np.empty(3)
    has_vel = np.empty(3)  # 1.0 where the axis has a position or velocity setpoint
    for i in range(3):
        fin_p = np.isfinite(sp_pos[i])
        fin_v = np.isfinite(sp_vel[i])
        vel_ff = sp_vel[i] if fin_v else 0.0
        pos_err = sp_pos[i] - pos[i] if fin_p else 0.0
        vel_sp[i] = vel_ff + pos_gain[i] * pos_err
        has_vel[i] = 1.0 if (fin_p or fin_v) else 0.0
    xy = math.sqrt(vel_sp[0] * vel_sp[0] + vel_sp[1] * vel_sp[1])
    if xy > vmax_xy:
        k = vmax_xy / xy
        vel_sp[0] = vel_sp[0] * k
        vel_sp[1] = vel_sp[1] * k
    vel_sp[2] = _clamp(vel_sp[2], -vmax_dn, vmax_up)

    # 2. velocity -> acceleration, with the acceleration feedforward
    vel_err = np.empty(3)
    acc_sp = np.empty(3)
    for i in range(3):
        acc_ff = sp_acc[i] if np.isfinite(sp_acc[i]) else 0.0
        vel_dot = (vel[i] - prev_vel[i]) / dt_s
        prev_vel[i] = vel[i]
        vel_err[i] = vel_sp[i] - vel[i] if has_vel[i] != 0.0 else 0.0
        acc_sp[i] = acc_ff + vp[i] * vel_err[i] + vel_int[i] - vd[i] * vel_dot * has_vel[i]

    # 3. acceleration -> thrust vector (PX4 _accelerationControl, ENU)
    n = _norm3(acc_sp[0], acc_sp[1], g)
    bz0, bz1, bz2 = acc_sp[0] / n, acc_sp[1] / n, g / n
    cos_tilt = bz2
    if math.acos(cos_tilt if cos_tilt < 1.0 else 1.0) > tilt_max:
        h = math.sqrt(bz0 * bz0 + bz1 * bz1)
        k = math.sin(tilt_max) / h
        bz0, bz1 = bz0 * k, bz1 * k
        bz2 = math.cos(tilt_max)
        cos_tilt = bz2
    thrust = hover_thrust * (1.0 + acc_sp[2] / g) / cos_tilt
    thrust_c = _clamp(thrust, thr_min, thr_max)

    # anti-windup in z (PX4: stop integrating into the saturated side)
    if (thrust_c <= thr_min and vel_err[2] <= 0.0) or (thrust_c >= thr_max and vel_err[2] >= 0.0):
        vel_err[2] = 0.0
    if landed:
        for i in range(3):
            vel_int[i] = 0.0
    else:
        for i in range(3):
            vel_int[i] = vel_int[i] + vel_err[i] * vi[i] * dt_s
        # PX4 limits the vertical integrator so it alone cannot exceed g
        vel_int[2] = _clamp(vel_int[2], -g, g)

    # PositionControl.cpp: a NaN yaw setpoint is the current yaw (no yaw
    # correction), so a yaw-rate feed-forward alone turns the vehicle
    yaw = sp_yaw if np.isfinite(sp_yaw) else (yaw_now if np.isfinite(yaw_now) else 0.0)
    attitude_from_body_z(bz0, bz1, bz2, yaw, out[LAW_Q:LAW_Q + 4])
    out[LAW_THRUST] = thrust_c
    out[LAW_YAWRATE] = sp_yawrate if np.isfinite(sp_yawrate) else 0.0
    for i in range(3):
        out[LAW_ACC + i] = acc_sp[i]
        out[LAW_VEL + i] = vel_sp[i]


@nb.njit(cache=True)
def attitude_from_body_z(bz0, bz1, bz2, yaw_rad, q_out):
    """PX4 ControlMath::bodyzToAttitude in ENU/FLU: the quaternion (w, x, y,
    z; into ``q_out``) whose body z is ``(bz0, bz1, bz2)`` and whose heading
    is ``yaw_rad`` (from world x, CCW)."""
    n = _norm3(bz0, bz1, bz2)
    z0, z1, z2 = bz0 / n, bz1 / n, bz2 / n
    y0, y1 = -math.sin(yaw_rad), math.cos(yaw_rad)
    # x = y_c x z with y_c = (y0, y1, 0), the terms in np.cross's order
    x0, x1, x2 = y1 * z2 - 0.0 * z1, 0.0 * z0 - y0 * z2, y0 * z1 - y1 * z0
    n = _norm3(x0, x1, x2)
    if n < 1e-6:
        x0, x1, x2 = math.cos(yaw_rad), math.sin(yaw_rad), 0.0
    else:
        x0, x1, x2 = x0 / n, x1 / n, x2 / n
    # y = z x x
    yy0, yy1, yy2 = z1 * x2 - z2 * x1, z2 * x0 - z0 * x2, z0 * x1 - z1 * x0
    # the matrix with columns (x, y, z), to the quaternion (w >= 0)
    R = np.empty((3, 3))
    R[0, 0], R[0, 1], R[0, 2] = x0, yy0, z0
    R[1, 0], R[1, 1], R[1, 2] = x1, yy1, z1
    R[2, 0], R[2, 1], R[2, 2] = x2, yy2, z2
    rot_to_quat_into(R, q_out)
