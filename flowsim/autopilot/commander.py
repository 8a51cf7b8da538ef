"""PX4's commander, reduced to what a companion and a GCS meet.

Arming and disarming (with PX4's auto-disarm), the flight modes with PX4's
``custom_mode`` encoding, the land detector, and the offboard proof of life
with its failsafe after COM_OF_LOSS_T. It produces the setpoint the position
controller follows in each mode; all times are vehicle time.
"""
from __future__ import annotations

import enum
import math
from dataclasses import dataclass

import numpy as np

from .position_control import Setpoint


class Mode(enum.Enum):
    """PX4 flight modes: value = (main mode, sub mode)."""

    MANUAL = (1, 0)
    ALTCTL = (2, 0)
    POSCTL = (3, 0)
    AUTO_READY = (4, 1)
    AUTO_TAKEOFF = (4, 2)
    AUTO_LOITER = (4, 3)
    AUTO_MISSION = (4, 4)
    AUTO_RTL = (4, 5)
    AUTO_LAND = (4, 6)
    ACRO = (5, 0)
    OFFBOARD = (6, 0)
    STABILIZED = (7, 0)

    @property
    def custom_mode(self) -> int:
        main, sub = self.value
        return (main << 16) | (sub << 24)

    @classmethod
    def from_main_sub(cls, main: int, sub: int) -> "Mode":
        for m in cls:
            if m.value == (main, sub):
                return m
        if main == 4 and sub == 0:
            return cls.AUTO_LOITER
        raise ValueError(f"no PX4 mode with main {main} sub {sub}")

    @property
    def label(self) -> str:
        return self.name.replace("_", ".", 1) if self.name.startswith("AUTO_") else self.name


class Failsafe(enum.Enum):
    """Why the commander took over; values read as log lines."""

    NONE = "no failsafe"
    OFFBOARD_LOST = "offboard setpoints lost for longer than COM_OF_LOSS_T"


class Result(enum.IntEnum):
    """MAV_RESULT values the commander answers with."""

    ACCEPTED = 0
    TEMPORARILY_REJECTED = 1
    DENIED = 2
    UNSUPPORTED = 3
    FAILED = 4


# Modes the commander can fly without an RC; others are refused.
_FLYABLE = {
    Mode.POSCTL,
    Mode.ALTCTL,
    Mode.AUTO_TAKEOFF,
    Mode.AUTO_LOITER,
    Mode.AUTO_RTL,
    Mode.AUTO_LAND,
    Mode.OFFBOARD,
}

_OFFBOARD_LOSS_ACTION = {
    0: Mode.POSCTL,
    1: Mode.ALTCTL,
    2: Mode.AUTO_LOITER,  # Manual: no RC here, hold instead
    3: Mode.AUTO_RTL,
    4: Mode.AUTO_LAND,
    5: Mode.AUTO_LOITER,
}  # 6 Terminate, 7 Disarm: disarm


@dataclass
class Event:
    t_s: float
    text: str


class Commander:
    """Mode and arming state machine, in vehicle time."""

    def __init__(self, params, home_enu_m=(0.0, 0.0, 0.0)):
        self.p = params
        self.armed = False
        self.mode = Mode.AUTO_LOITER  # PX4 boots into Hold without an RC
        self.landed = True
        self.failsafe = Failsafe.NONE
        self.home_enu_m = np.array(home_enu_m, dtype=float)
        self.hold_enu_m = self.home_enu_m.copy()
        self.hold_yaw_rad = 0.0
        self.t_armed = -math.inf
        self.t_mode = 0.0
        self.t_landed = 0.0
        self.takeoff_alt_m = math.nan  # absolute ENU z target of AUTO.TAKEOFF
        self.ever_airborne_since_arm = False
        self.offboard_sp: Setpoint | None = None
        self._sp_last_t = -math.inf
        self._contact_since: float | None = 0.0
        self.events: list[Event] = []

    # ----- events -----
    def _log(self, t_s: float, text: str) -> None:
        self.events.append(Event(t_s, text))

    def pop_events(self) -> list[Event]:
        ev, self.events = self.events, []
        return ev

    # ----- offboard proof of life -----
    def on_setpoint(self, t_s: float, sp: Setpoint | None) -> None:
        """Every valid setpoint message counts as proof of life; it reaches the
        controller (via :meth:`active_setpoint`) only in OFFBOARD."""
        self._sp_last_t = t_s
        if sp is not None:
            self.offboard_sp = sp

    def offboard_available(self, t_s: float) -> bool:
        """PX4 accepts OFFBOARD while the setpoint stream is alive (> 2 Hz).
        Its docs ask for about 1 s of stream first, and the companion does
        that; clients that send one setpoint and switch at once (MAVSDK,
        MAVROS examples) are accepted as PX4 accepts them."""
        return t_s - self._sp_last_t <= 0.5

    # ----- commands -----
    def arm(self, t_s: float, pos_enu_m, yaw_rad: float, force: bool = False) -> Result:
        if self.armed:
            return Result.ACCEPTED
        if not self.landed and not force:
            self._log(t_s, "arming refused: not landed")
            return Result.TEMPORARILY_REJECTED
        if t_s < 1.0 and not force:
            self._log(t_s, "arming refused: estimator not ready yet")
            return Result.TEMPORARILY_REJECTED
        self.armed = True
        self.t_armed = t_s
        self.ever_airborne_since_arm = False
        self.hold_enu_m = np.array(pos_enu_m, dtype=float)
        self.hold_yaw_rad = yaw_rad
        self._log(t_s, f"armed in {self.mode.label}")
        return Result.ACCEPTED

    def disarm(self, t_s: float, reason: str, force: bool = False) -> Result:
        if not self.armed:
            return Result.ACCEPTED
        if not self.landed and not force:
            self._log(t_s, "disarming refused: in air")
            return Result.TEMPORARILY_REJECTED
        self.armed = False
        self._log(t_s, f"disarmed: {reason}")
        return Result.ACCEPTED

    def set_mode(self, t_s: float, mode: Mode, pos_enu_m, yaw_rad: float) -> Result:
        if mode not in _FLYABLE:
            self._log(t_s, f"mode {mode.label} refused: needs an RC")
            return Result.TEMPORARILY_REJECTED
        if mode is Mode.OFFBOARD and not self.offboard_available(t_s):
            self._log(t_s, "OFFBOARD refused: no setpoint stream (send setpoints first)")
            return Result.TEMPORARILY_REJECTED
        if mode is Mode.AUTO_TAKEOFF:
            return self.takeoff(t_s, math.nan, pos_enu_m, yaw_rad)
        self._enter(t_s, mode, pos_enu_m, yaw_rad)
        return Result.ACCEPTED

    def takeoff(self, t_s: float, alt_above_home_m: float, pos_enu_m, yaw_rad: float) -> Result:
        if not math.isfinite(alt_above_home_m) or alt_above_home_m <= 0:
            alt_above_home_m = self.p["MIS_TAKEOFF_ALT"]
        self.takeoff_alt_m = self.home_enu_m[2] + alt_above_home_m
        self._enter(t_s, Mode.AUTO_TAKEOFF, pos_enu_m, yaw_rad)
        return Result.ACCEPTED

    def _enter(self, t_s: float, mode: Mode, pos_enu_m, yaw_rad: float) -> None:
        if mode is not self.mode:
            self._log(t_s, f"mode {self.mode.label} -> {mode.label}")
        self.mode = mode
        self.t_mode = t_s
        self.failsafe = Failsafe.NONE
        self.hold_enu_m = np.array(pos_enu_m, dtype=float)
        self.hold_yaw_rad = yaw_rad

    # ----- per-tick update -----
    def _update_land_detector(self, t_s: float, contact: bool) -> None:
        """Landed after 0.3 s on the floor; airborne as soon as it leaves it."""
        if contact:
            if self._contact_since is None:
                self._contact_since = t_s
            if not self.landed and t_s - self._contact_since >= 0.3:
                self.landed = True
                self.t_landed = t_s
                self._log(t_s, "landed")
        else:
            self._contact_since = None
            if self.landed:
                self.landed = False
                if self.armed:
                    self.ever_airborne_since_arm = True
                self._log(t_s, "took off")

    def update(self, t_s: float, contact: bool, pos_enu_m, vel_enu_m_s, yaw_rad: float) -> None:
        self._update_land_detector(t_s, contact)
        if not self.armed:
            return
        # auto-disarm (COM_DISARM_PRFLT before takeoff, COM_DISARM_LAND after)
        if self.landed and not self._wants_to_climb():
            if not self.ever_airborne_since_arm:
                limit, since, name = self.p["COM_DISARM_PRFLT"], self.t_armed, "COM_DISARM_PRFLT"
            else:
                limit, since, name = self.p["COM_DISARM_LAND"], self.t_landed, "COM_DISARM_LAND"
            if limit > 0 and t_s - since > limit:
                self.disarm(t_s, f"landed for {name}={limit:g} s")
                if self.mode in (Mode.AUTO_LAND, Mode.AUTO_RTL):
                    self._enter(t_s, Mode.AUTO_LOITER, pos_enu_m, yaw_rad)
                return
        # offboard loss failsafe
        if self.mode is Mode.OFFBOARD and t_s - self._sp_last_t > self.p["COM_OF_LOSS_T"]:
            action = int(self.p["COM_OBL_RC_ACT"])
            self._log(t_s, f"failsafe: {Failsafe.OFFBOARD_LOST.value}, action {action}")
            target = _OFFBOARD_LOSS_ACTION.get(action)
            self._enter(t_s, target or Mode.AUTO_LOITER, pos_enu_m, yaw_rad)
            if target is None:
                self.disarm(t_s, "failsafe action terminate/disarm", force=True)
            self.failsafe = Failsafe.OFFBOARD_LOST
        # takeoff complete -> Hold
        if self.mode is Mode.AUTO_TAKEOFF and pos_enu_m[2] >= self.takeoff_alt_m - 0.1:
            self._enter(t_s, Mode.AUTO_LOITER, [pos_enu_m[0], pos_enu_m[1], self.takeoff_alt_m], yaw_rad)
        # RTL: home reached horizontally -> land
        if self.mode is Mode.AUTO_RTL:
            if math.hypot(pos_enu_m[0] - self.home_enu_m[0], pos_enu_m[1] - self.home_enu_m[1]) < 0.5:
                self._enter(t_s, Mode.AUTO_LAND, pos_enu_m, yaw_rad)

    def _wants_to_climb(self) -> bool:
        if self.mode is Mode.AUTO_TAKEOFF:
            return True
        if self.mode is Mode.OFFBOARD and self.offboard_sp is not None:
            sp = self.offboard_sp
            return bool(
                (np.isfinite(sp.pos_enu_m[2]) and sp.pos_enu_m[2] > self.hold_enu_m[2] + 0.05)
                or (np.isfinite(sp.vel_enu_m_s[2]) and sp.vel_enu_m_s[2] > 0.05)
            )
        return False

    def idle(self) -> bool:
        """True while armed on the floor with nothing asking to climb: PX4
        keeps the motors at idle instead of running the position loop."""
        return self.landed and not self._wants_to_climb()

    def active_setpoint(self, pos_enu_m, t_s: float) -> Setpoint:
        m = self.mode
        if m is Mode.OFFBOARD and self.offboard_sp is not None:
            return self.offboard_sp
        if m is Mode.AUTO_TAKEOFF:
            sp = Setpoint.hold([self.hold_enu_m[0], self.hold_enu_m[1], self.takeoff_alt_m], self.hold_yaw_rad)
            if pos_enu_m[2] < self.takeoff_alt_m - 0.5:
                # PX4's smooth takeoff: the climb rate ramps up over MPC_TKO_RAMP_T
                ramp = max(self.p["MPC_TKO_RAMP_T"], 1e-3)
                sp.pos_enu_m[2] = math.nan
                sp.vel_enu_m_s[2] = self.p["MPC_TKO_SPEED"] * min(1.0, (t_s - self.t_mode) / ramp)
            return sp
        if m is Mode.AUTO_LAND:
            sp = Setpoint.hold(self.hold_enu_m, self.hold_yaw_rad)
            sp.pos_enu_m[2] = math.nan
            sp.vel_enu_m_s[2] = -self.p["MPC_LAND_SPEED"]
            return sp
        if m is Mode.AUTO_RTL:
            sp = Setpoint.hold([self.home_enu_m[0], self.home_enu_m[1], self.hold_enu_m[2]], self.hold_yaw_rad)
            d = np.asarray(pos_enu_m[:2]) - self.home_enu_m[:2]
            n = float(np.linalg.norm(d))
            if n > 1.0:  # fly home at 2 m/s
                sp.pos_enu_m[:2] = math.nan
                sp.vel_enu_m_s[:2] = -2.0 * d / n
            return sp
        return Setpoint.hold(self.hold_enu_m, self.hold_yaw_rad)

    @property
    def in_failsafe(self) -> bool:
        return self.failsafe is not Failsafe.NONE
