"""The residual target, reconstructed from telemetry as the paper does.

``f_net(k) = m ((vz[k+1] - vz[k]) / Ts + g)`` and ``delta_f(k) = f_net(k) -
f_u(k)``, with ``f_u`` the world-z thrust commanded at tick ``k``
(ATTITUDE_TARGET.thrust scaled by the free-air hover thrust MPC_THR_HOVER,
projected by the attitude). The accelerometer variant ``m (a_z + g) - f_u``
is less noisy. Both are pure functions in :mod:`flightcore.dataset`; this
module holds the one tick of memory they need and refuses bad samples.

With ``motor_tau_s > 0`` the thrust subtracted is what the motors deliver
over the tick (first-order lag behind the command, :func:`motor_lag_step`),
not the command: on flowsim's random trajectories (motor lag 30 ms) the
paper's target correlates 0.65 with the true residual and this one 0.91,
and a PRC trained on it predicts the true residual with NRMSE 0.156 instead
of 0.735 (ground, random; 0.103 vs 0.156 on the multisine).

:class:`LateralResidualEstimator` (beyond the paper) does the same across
world ENU x and y: ``m (v[k+1] - v[k]) / Ts - T[k] b[k]``, with ``T`` the
thrust magnitude (the same free-air scaling, the same motor lag) and ``b``
the horizontal part of the thrust axis (world ENU, from ATTITUDE_QUATERNION).

Everything here is world ENU / body FLU: the MAVLink adapter
(:mod:`companion.link`) hands over the tilt as ``r33_enu_flu`` (``R_enu<-flu[2, 2]``)
and the thrust axis in world ENU.
"""
from __future__ import annotations

import math
from dataclasses import dataclass

from flightcore.residual import motor_lag_step, residual_accelerometer, residual_velocity_difference, thrust_up_from_norm
from flightcore.constants import G_M_S2

METHODS = ("velocity", "accel")


@dataclass(frozen=True)
class Sample:
    """One control tick's inputs, world ENU, SI (the dataset's row k)."""

    t_s: float
    z_up_m: float
    vz_up_m_s: float
    az_up_m_s2: float
    thrust_norm: float
    thrust_up_N: float
    thrust_fb_up_N: float  # thrust_up_N less the feedforward's share

    @property
    def u(self) -> tuple[float, float, float]:
        """The reservoir input xi = [v_z, f_z, p_z], f_z the feedback's thrust."""
        return (self.vz_up_m_s, self.thrust_fb_up_N, self.z_up_m)

    def finite(self) -> bool:
        isfinite = math.isfinite
        return isfinite(self.t_s) and isfinite(self.z_up_m) and isfinite(self.vz_up_m_s) and isfinite(self.thrust_up_N)


def _check_vehicle(mass_kg: float, hover_thrust_norm: float, motor_tau_s: float) -> None:
    if not (mass_kg > 0 and 0 < hover_thrust_norm < 1):
        raise ValueError("mass must be > 0 and the hover thrust in (0, 1)")
    if not motor_tau_s >= 0:
        raise ValueError(f"the motor time constant must be >= 0 s (0: the commanded thrust), got {motor_tau_s}")


class ResidualEstimator:
    """Turns consecutive samples into the residual over the previous tick."""

    def __init__(self, mass_kg: float, hover_thrust_norm: float, method: str = "velocity",
                 nominal_dt_s: float = 0.01, max_gap_s: float = 0.05, motor_tau_s: float = 0.0):
        if method not in METHODS:
            raise ValueError(f"residual method must be one of {METHODS}, not {method!r}")
        _check_vehicle(mass_kg, hover_thrust_norm, motor_tau_s)
        self.motor_tau_s = float(motor_tau_s)
        self._thrust_now = math.nan  # what the motors deliver at the start of the tick (motor_tau_s > 0)
        self.mass_kg = mass_kg
        self.hover_thrust_norm = hover_thrust_norm
        self.method = method
        self.nominal_dt_s = nominal_dt_s
        self.max_gap_s = max_gap_s
        self._prev: Sample | None = None
        self.gaps = 0

    def sample(self, t_s: float, z_up_m: float, vz_up_m_s: float, az_up_m_s2: float,
               thrust_norm: float, r33_enu_flu: float, ff_acc_up_m_s2: float = 0.0) -> Sample:
        """``r33_enu_flu``: the world-up component of body up (cos of the
        tilt); ``ff_acc_up_m_s2``: the feedforward in the setpoint PX4 flew this
        tick with (sent the tick before); PX4 turns it into ``m a_ff`` of thrust."""
        f_up = float(thrust_up_from_norm(thrust_norm, self.hover_thrust_norm, self.mass_kg, r33_enu_flu))
        return Sample(t_s, z_up_m, vz_up_m_s, az_up_m_s2, thrust_norm, f_up, f_up - self.mass_kg * ff_acc_up_m_s2)

    def update(self, s: Sample) -> float:
        """Feed tick k+1; return the residual over [t_k, t_k+1] (N), NaN if unknown."""
        prev, self._prev = self._prev, (s if s.finite() else None)
        if prev is None or not s.finite():
            self._thrust_now = math.nan  # the motors' state is unknown across the hole: settled on the next command
            return math.nan
        dt = s.t_s - prev.t_s
        if not (0 < dt <= self.max_gap_s):
            self.gaps += 1
            self._thrust_now = math.nan
            return math.nan
        thrust = prev.thrust_up_N
        if self.motor_tau_s > 0:
            now = self._thrust_now if math.isfinite(self._thrust_now) else thrust  # after a gap: settled
            thrust, self._thrust_now = motor_lag_step(thrust, now, self.motor_tau_s, dt)
        if self.method == "velocity":
            return float(residual_velocity_difference(prev.vz_up_m_s, s.vz_up_m_s, thrust, self.mass_kg, dt))
        if not math.isfinite(prev.az_up_m_s2):
            return math.nan
        return float(residual_accelerometer(prev.az_up_m_s2, thrust, self.mass_kg))

    def reset(self) -> None:
        self._prev = None
        self._thrust_now = math.nan


class LateralResidualEstimator:
    """The residual force across world ENU x and y over the previous tick
    (beyond the paper, which models z only): velocity difference less the
    horizontal part of the thrust, the thrust magnitude scaled from the
    command as for z and lagged by ``motor_tau_s`` as for z."""

    def __init__(self, mass_kg: float, hover_thrust_norm: float, max_gap_s: float = 0.05,
                 motor_tau_s: float = 0.0):
        _check_vehicle(mass_kg, hover_thrust_norm, motor_tau_s)
        self.mass_kg = float(mass_kg)
        self.hover_thrust_norm = float(hover_thrust_norm)
        self.max_gap_s = float(max_gap_s)
        self.motor_tau_s = float(motor_tau_s)
        self.reset()

    def reset(self) -> None:
        self._prev: tuple | None = None  # t, vx, vy, thrust_norm, commanded thrust x, y
        self._norm_now = math.nan  # what the motors deliver at the start of the tick, normalised

    def thrust_xy_N(self, thrust_norm: float, thrust_axis_enu) -> tuple[float, float]:
        """Commanded horizontal thrust (N, ENU x, y) of one tick, along
        ``thrust_axis_enu`` (body up in world ENU, a unit 3-vector)."""
        mag = thrust_norm / self.hover_thrust_norm * self.mass_kg * G_M_S2
        bx, by, _ = thrust_axis_enu
        return mag * bx, mag * by

    def update(self, t_s: float, vx_enu_m_s: float, vy_enu_m_s: float, thrust_norm: float,
               thrust_xy_N: tuple[float, float]) -> tuple[float, float]:
        """Feed tick k+1 (its velocity, its command and that command's
        horizontal thrust, :meth:`thrust_xy_N`); returns the (x, y) residual
        over [t_k, t_k+1] (N), NaN if unknown."""
        fx, fy = thrust_xy_N
        fin = math.isfinite
        ok = fin(t_s) and fin(vx_enu_m_s) and fin(vy_enu_m_s) and fin(thrust_norm) and fin(fx) and fin(fy)
        prev = self._prev
        self._prev = (t_s, vx_enu_m_s, vy_enu_m_s, thrust_norm, fx, fy) if ok else None
        if prev is None or not ok:
            self._norm_now = math.nan
            return (math.nan, math.nan)
        t0, vx0, vy0, norm0, fx0, fy0 = prev
        dt = t_s - t0
        if not 0 < dt <= self.max_gap_s:
            self._norm_now = math.nan
            return (math.nan, math.nan)
        scale = 1.0
        if self.motor_tau_s > 0 and norm0 > 0:
            now = self._norm_now if math.isfinite(self._norm_now) else norm0
            delivered, self._norm_now = motor_lag_step(norm0, now, self.motor_tau_s, dt)
            scale = delivered / norm0
        m = self.mass_kg
        return (m * (vx_enu_m_s - vx0) / dt - scale * fx0, m * (vy_enu_m_s - vy0) / dt - scale * fy0)
