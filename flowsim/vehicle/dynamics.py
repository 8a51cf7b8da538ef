"""6-DOF rigid-body quadrotor with motor lag and PX4-like inner loops.

Pure functions, no I/O. The paper's eq. (1): world ENU position and
velocity, unit quaternion attitude (body FLU -> world ENU, scalar first) and
body angular rate, driven by the rotor thrusts (first-order lag towards the
mixer's commands, limited to [0, thrust_max]) plus an external force (the
residual) and quadratic body drag.

One call of :func:`integrate` advances ``n_steps`` physics steps of ``dt_s``
(1 kHz by default) with the attitude and rate controllers running at the
physics rate, as PX4's run on the flight controller's fast loop. The 100 Hz
position controller lives in :mod:`flowsim.autopilot`.

State vector layout (float64, length 17):
``[0:3] pos_enu_m, [3:6] vel_enu_m_s, [6:10] q_wxyz (body FLU -> ENU),
[10:13] omega_flu_rad_s, [13:17] rotor_thrust_N``.
"""
from __future__ import annotations

import math

import numba as nb
import numpy as np

from .params import G_M_S2, P600

IX_POS = slice(0, 3)
IX_VEL = slice(3, 6)
IX_Q = slice(6, 10)
IX_OMEGA = slice(10, 13)
IX_ROTOR = slice(13, 17)
STATE_LEN = 17

# Distance from the centre of mass to the top of the propeller guards (m).
ROOF_CLEARANCE_M = 0.12

# Controller/integrator memory passed between calls (float64, length 6):
# [0:3] rate-loop integrator (rad/s^2 * s), [3:6] previous rate error.
CTRL_LEN = 6


def initial_state(pos_enu_m=(0.0, 0.0, 0.15), yaw_rad: float = 0.0) -> np.ndarray:
    s = np.zeros(STATE_LEN)
    s[IX_POS] = pos_enu_m
    s[IX_Q] = (math.cos(yaw_rad / 2), 0.0, 0.0, math.sin(yaw_rad / 2))
    return s


def mixer_matrix(params: dict = P600) -> np.ndarray:
    """Map rotor thrusts (4,) to [F_z_N, tau_x, tau_y, tau_z] (body FLU, N m)."""
    p = params["rotor_pos_body_m"]
    km = params["torque_per_thrust_m"]
    d = params["rotor_dir"]
    return np.vstack([np.ones(4), p[:, 1], -p[:, 0], -d * km])


class VehicleModel:
    """The P600 parameters packed for the compiled integrator."""

    def __init__(self, params: dict = P600, attitude_gains: dict | None = None):
        self.params = dict(params)
        self.mass_kg = float(params["mass_kg"])
        self.J = np.asarray(params["inertia_kg_m2"], dtype=np.float64)
        self.J_inv = np.linalg.inv(self.J)
        self.mix = mixer_matrix(params)
        self.mix_inv = np.linalg.inv(self.mix)
        self.thrust_max_N = float(params["thrust_max_N"])
        self.motor_tau_s = float(params["motor_tau_s"])
        self.drag = float(params["drag_quadratic_N_s2_m2"])
        self.landed_h_m = float(params["landed_com_height_m"])
        self.rotor_pos_body_m = np.asarray(params["rotor_pos_body_m"], dtype=np.float64)
        g = attitude_gains or {}
        # PX4 names; attitude P in 1/s, rate gains in (rad/s^2) per (rad/s)
        # (PX4's rate gains are in normalised torque; these are physical).
        self.gains = np.array(
            [
                g.get("MC_ROLL_P", 6.5),
                g.get("MC_PITCH_P", 6.5),
                g.get("MC_YAW_P", 2.8),
                g.get("MC_ROLLRATE_P", 18.0),
                g.get("MC_PITCHRATE_P", 18.0),
                g.get("MC_YAWRATE_P", 8.0),
                g.get("MC_ROLLRATE_I", 8.0),
                g.get("MC_PITCHRATE_I", 8.0),
                g.get("MC_YAWRATE_I", 2.0),
                g.get("MC_ROLLRATE_D", 0.3),
                g.get("MC_PITCHRATE_D", 0.3),
                g.get("MC_YAWRATE_D", 0.0),
                g.get("MC_ROLLRATE_MAX", math.radians(220.0)),
                g.get("MC_YAWRATE_MAX", math.radians(200.0)),
            ]
        )

    def scalars(self) -> np.ndarray:
        return np.array(
            [self.mass_kg, self.thrust_max_N, self.motor_tau_s, self.drag, self.landed_h_m]
        )


@nb.njit(cache=True, fastmath=False)
def _quat_mul(a, b):
    return np.array(
        [
            a[0] * b[0] - a[1] * b[1] - a[2] * b[2] - a[3] * b[3],
            a[0] * b[1] + a[1] * b[0] + a[2] * b[3] - a[3] * b[2],
            a[0] * b[2] - a[1] * b[3] + a[2] * b[0] + a[3] * b[1],
            a[0] * b[3] + a[1] * b[2] - a[2] * b[1] + a[3] * b[0],
        ]
    )


@nb.njit(cache=True)
def quat_to_rot(q):
    """Rotation matrix of a unit quaternion (w, x, y, z)."""
    w, x, y, z = q[0], q[1], q[2], q[3]
    R = np.empty((3, 3))
    R[0, 0] = 1 - 2 * (y * y + z * z)
    R[0, 1] = 2 * (x * y - w * z)
    R[0, 2] = 2 * (x * z + w * y)
    R[1, 0] = 2 * (x * y + w * z)
    R[1, 1] = 1 - 2 * (x * x + z * z)
    R[1, 2] = 2 * (y * z - w * x)
    R[2, 0] = 2 * (x * z - w * y)
    R[2, 1] = 2 * (y * z + w * x)
    R[2, 2] = 1 - 2 * (x * x + y * y)
    return R


@nb.njit(cache=True)
def body_to_enu_points(pos_enu_m, R_body_to_enu, points_body_m):
    """``pos + points @ R.T``: body-frame points (n, 3) in world ENU, each
    entry summed left to right."""
    n = points_body_m.shape[0]
    out = np.empty((n, 3))
    for i in range(n):
        for j in range(3):
            s = 0.0
            for k in range(3):
                s += points_body_m[i, k] * R_body_to_enu[j, k]
            out[i, j] = pos_enu_m[j] + s
    return out


@nb.njit(cache=True)
def specific_force_flu(R_body_to_enu, acc_enu_m_s2, g_m_s2):
    """What an accelerometer reads in body FLU: ``R.T @ (a + g e_z)``."""
    out = np.empty(3)
    a0, a1, a2 = acc_enu_m_s2[0], acc_enu_m_s2[1], acc_enu_m_s2[2] + g_m_s2
    for j in range(3):
        out[j] = R_body_to_enu[0, j] * a0 + R_body_to_enu[1, j] * a1 + R_body_to_enu[2, j] * a2
    return out


@nb.njit(cache=True)
def _mix_prioritised(mix_inv, thrust_N, torque, tmax):
    """Rotor thrust commands for a wrench, keeping roll/pitch before yaw.

    Roll and pitch are met first (the collective shifted, then the
    roll/pitch part scaled down if it does not fit in [0, tmax]); yaw gets
    whatever headroom is left, as PX4's mixer does.
    """
    rp = mix_inv @ np.array([thrust_N, torque[0], torque[1], 0.0])
    yw = mix_inv @ np.array([0.0, 0.0, 0.0, torque[2]])
    lo = rp.min()
    hi = rp.max()
    if hi - lo > tmax:
        mean = rp.mean()
        k = tmax / (hi - lo)
        for i in range(4):
            rp[i] = mean + (rp[i] - mean) * k
        lo = rp.min()
        hi = rp.max()
    if lo < 0.0:
        rp -= lo
    elif hi > tmax:
        rp -= hi - tmax
    s = 1.0
    for i in range(4):
        if yw[i] > 1e-12:
            s = min(s, (tmax - rp[i]) / yw[i])
        elif yw[i] < -1e-12:
            s = min(s, -rp[i] / yw[i])
    s = max(s, 0.0)
    return rp + s * yw


@nb.njit(cache=True)
def integrate(
    state,  # (17,) in/out
    ctrl,  # (6,) rate-loop memory, in/out
    thrust_norm_sp,  # collective thrust setpoint, normalised 0..1
    q_sp,  # (4,) attitude setpoint, body FLU -> ENU
    yawrate_ff,  # rad/s, yaw-rate feedforward
    armed,  # bool: rotors spin only when armed
    f_ext_enu,  # (3,) residual force, N, held over the call
    floor_z_m,  # height of the floor under the vehicle (ENU z) or -inf
    roof_z_m,  # height of the roof over it (ceiling, duct top) or +inf
    J, J_inv, mix, mix_inv, gains, scal, dt_s, n_steps,
    out_acc_enu,  # (3,) out: kinematic acceleration of the last step
):
    """Advance ``n_steps`` of ``dt_s``. Returns True if the vehicle touches the floor."""
    mass = scal[0]
    tmax = scal[1]
    tau_m = scal[2]
    drag = scal[3]
    landed_h = scal[4]
    alpha = dt_s / (tau_m + dt_s)
    contact = False
    for _ in range(n_steps):
        q = state[6:10]
        om = state[10:13]
        # --- attitude controller (PX4 AttitudeControl, quaternion error) ---
        qc = np.array([q[0], -q[1], -q[2], -q[3]])
        qe = _quat_mul(qc, q_sp)
        if qe[0] < 0.0:
            qe = -qe
        rate_sp = np.empty(3)
        rate_sp[0] = 2.0 * qe[1] * gains[0]
        rate_sp[1] = 2.0 * qe[2] * gains[1]
        rate_sp[2] = 2.0 * qe[3] * gains[2] + yawrate_ff
        for i in range(2):
            rate_sp[i] = min(max(rate_sp[i], -gains[12]), gains[12])
        rate_sp[2] = min(max(rate_sp[2], -gains[13]), gains[13])
        # --- rate controller: PID on angular acceleration, times inertia ---
        err = rate_sp - om
        ang_acc = np.empty(3)
        for i in range(3):
            if armed:
                ctrl[i] += gains[6 + i] * err[i] * dt_s
                ctrl[i] = min(max(ctrl[i], -5.0), 5.0)
            else:
                ctrl[i] = 0.0
            derr = (err[i] - ctrl[3 + i]) / dt_s
            ctrl[3 + i] = err[i]
            ang_acc[i] = gains[3 + i] * err[i] + ctrl[i] + gains[9 + i] * derr
        Jom = J @ om
        torque = J @ ang_acc + np.cross(om, Jom)
        # --- mixer (yaw has the lowest priority, as in PX4) and motors ---
        cmd = _mix_prioritised(mix_inv, thrust_norm_sp * 4.0 * tmax, torque, tmax)
        for i in range(4):
            c = cmd[i] if armed else 0.0
            c = min(max(c, 0.0), tmax)
            state[13 + i] += alpha * (c - state[13 + i])
        rotor = state[13:17]
        thrust = rotor[0] + rotor[1] + rotor[2] + rotor[3]
        tau_act = np.empty(3)
        # body torque from actual rotor thrusts (rows 1..3 of the mixer)
        for r in range(3):
            acc = 0.0
            for i in range(4):
                acc += mix[r + 1, i] * rotor[i]
            tau_act[r] = acc
        R = quat_to_rot(q)
        v = state[3:6]
        speed = math.sqrt(v[0] * v[0] + v[1] * v[1] + v[2] * v[2])
        f = np.empty(3)
        for i in range(3):
            f[i] = R[i, 2] * thrust + f_ext_enu[i] - drag * speed * v[i]
        f[2] -= mass * G_M_S2
        acc_w = f / mass
        # --- floor contact: landing gear as a unilateral constraint ---
        on_floor = state[2] <= floor_z_m + landed_h + 1e-6
        if on_floor and acc_w[2] <= 0.0:
            contact = True
            acc_w[:] = 0.0
            state[3:6] = 0.0
            state[2] = floor_z_m + landed_h
            # the gear holds the airframe level and still
            yaw = math.atan2(2 * (q[0] * q[3] + q[1] * q[2]), 1 - 2 * (q[2] * q[2] + q[3] * q[3]))
            state[6] = math.cos(yaw / 2)
            state[7] = 0.0
            state[8] = 0.0
            state[9] = math.sin(yaw / 2)
            state[10:13] = 0.0
            for i in range(3):
                ctrl[i] = 0.0
            out_acc_enu[:] = acc_w
            continue
        # --- semi-implicit Euler ---
        for i in range(3):
            state[3 + i] += acc_w[i] * dt_s
            state[i] += state[3 + i] * dt_s
        if state[2] < floor_z_m + landed_h:
            # touchdown: the gear stops the descent (inelastic impact)
            state[2] = floor_z_m + landed_h
            if state[5] < 0.0:
                state[5] = 0.0
            contact = True
        if state[2] > roof_z_m - ROOF_CLEARANCE_M:
            # the propeller guards hit the roof: the climb stops there
            state[2] = roof_z_m - ROOF_CLEARANCE_M
            if state[5] > 0.0:
                state[5] = 0.0
        om_dot = J_inv @ (tau_act - np.cross(om, Jom))
        for i in range(3):
            state[10 + i] += om_dot[i] * dt_s
        om = state[10:13]
        dq = _quat_mul(state[6:10], np.array([0.0, om[0], om[1], om[2]]))
        for i in range(4):
            state[6 + i] += 0.5 * dq[i] * dt_s
        nq = math.sqrt(state[6] ** 2 + state[7] ** 2 + state[8] ** 2 + state[9] ** 2)
        for i in range(4):
            state[6 + i] /= nq
        out_acc_enu[:] = acc_w
    return contact
