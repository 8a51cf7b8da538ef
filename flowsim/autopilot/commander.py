"""PX4's commander, reduced to what a companion and a GCS meet.

Arming and disarming (with PX4's auto-disarm), the flight modes with PX4's
``custom_mode`` encoding, the land detector, the offboard proof of life and
the failsafe chain after its loss, and the auto modes' setpoints (takeoff,
hold with reposition, mission via :mod:`.navigator`, return, land). It
produces the setpoint the position controller follows in each mode; all
times are vehicle time.

Mirrors PX4 src/modules/commander: Commander.cpp (arming, mode changes and
their refusal, "Switching to ... is currently not available"; AUTO.LAND always
accepted), failsafe/failsafe.cpp (fromOffboardLossActParam, checkModeFallback:
COM_OBL_RC_ACT, COM_POSCTL_NAVL, a mode that cannot run -> Return) and
failsafe/framework.cpp (Hold for COM_FAIL_ACT_T before the action). flowsim
has no RC: modes that need manual control (Manual, Altitude, Position,
Stabilized, Acro) are refused, and the RC-loss check never fires because
there was no RC at arming (failsafe.cpp ``_rc_lost_at_arming``).

What a user is told goes out as STATUSTEXT (:attr:`Commander.statustexts`):
the legacy ``mavlink_log_*`` string PX4 publishes beside each ``events::send``
(that string, not the event's ``{1}`` template, is what a MAVLink GCS gets as
STATUSTEXT), with its severity (mavlink_log.h: critical 2, warning 4, info 6)
and its trailing tab: PX4 ends the strings that also go out as events with
``\t`` and the STATUSTEXT stream (mavlink streams/STATUSTEXT.hpp) copies the
text as it is. Each text names the PX4 file and function it mirrors; the few
PX4 has no counterpart for start with "flowsim: ".
"""
from __future__ import annotations

import enum
import math
from dataclasses import dataclass

import numpy as np

from . import navigator as nav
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
    DATALINK_LOST = "no ground station HEARTBEAT for longer than COM_DL_LOSS_T"


# MAV_SEVERITY values (common.xml) of the STATUSTEXTs the commander sends
SEV_CRITICAL = 2
SEV_WARNING = 4
SEV_INFO = 6

# PX4's names of the modes (ModeUtil mode_util::nav_state_names), as printRejectMode uses them
MODE_NAMES = {
    "MANUAL": "Manual", "ALTCTL": "Altitude", "POSCTL": "Position", "AUTO_READY": "Ready",
    "AUTO_TAKEOFF": "Takeoff", "AUTO_LOITER": "Hold", "AUTO_MISSION": "Mission", "AUTO_RTL": "Return",
    "AUTO_LAND": "Land", "ACRO": "Acro", "OFFBOARD": "Offboard", "STABILIZED": "Stabilized",
}


class Result(enum.IntEnum):
    """MAV_RESULT values the commander answers with."""

    ACCEPTED = 0
    TEMPORARILY_REJECTED = 1
    DENIED = 2
    UNSUPPORTED = 3
    FAILED = 4


# Modes that need manual control (PX4 mode_req_manual_control): refused
# without an RC, and a failsafe that would end in one falls back further.
NEEDS_RC = frozenset({Mode.MANUAL, Mode.ALTCTL, Mode.POSCTL, Mode.STABILIZED, Mode.ACRO})
# Modes the commander flies (AUTO.READY is PX4-internal and refused)
_FLYABLE = frozenset({Mode.AUTO_TAKEOFF, Mode.AUTO_LOITER, Mode.AUTO_MISSION, Mode.AUTO_RTL, Mode.AUTO_LAND,
                      Mode.OFFBOARD})

# failsafe.cpp fromOffboardLossActParam: COM_OBL_RC_ACT -> the mode it asks for
# (6 Terminate and 7 Disarm are handled apart)
_OFFBOARD_LOSS_ACTION = {
    0: Mode.POSCTL,
    1: Mode.ALTCTL,
    2: Mode.STABILIZED,
    3: Mode.AUTO_RTL,
    4: Mode.AUTO_LAND,
    5: Mode.AUTO_LOITER,
}


def failsafe_target(obl_rc_act: int, posctl_navl: int) -> Mode | None:
    """Where PX4 ends up after an offboard loss with no RC (failsafe.cpp
    checkModeFallback): COM_OBL_RC_ACT's mode; Position without RC goes to
    Land with COM_POSCTL_NAVL 1, else on to Altitude and Stabilized, which
    cannot run either, so to Return. None: terminate/disarm."""
    target = _OFFBOARD_LOSS_ACTION.get(int(obl_rc_act), None if int(obl_rc_act) in (6, 7) else Mode.POSCTL)
    if target is Mode.POSCTL and int(posctl_navl) == 1:
        return Mode.AUTO_LAND
    if target in NEEDS_RC:
        return Mode.AUTO_RTL
    return target


class RtlPhase(enum.Enum):
    """PX4 navigator rtl_direct.cpp phases (climb, return, descend, land)."""

    CLIMB = "climb"
    RETURN = "return"
    DESCEND = "descend"
    LAND = "land"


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
        self.statustexts: list[tuple[int, str]] = []  # (MAV_SEVERITY, text) for the MAVLink face
        self.mission = nav.Mission()
        self.reposition_enu_m: np.ndarray | None = None  # Hold's DO_REPOSITION target
        self.cruise_speed_m_s = math.nan  # DO_CHANGE_SPEED; NaN: MPC_XY_CRUISE
        self.rtl_phase = RtlPhase.CLIMB
        self.rtl_alt_m = math.nan  # absolute ENU z of the return leg
        self._failsafe_pending: Mode | None = None  # action after the COM_FAIL_ACT_T hold
        self._failsafe_due_t = math.inf
        self._last_reject_t = -math.inf
        self._mission_done_said = False
        self._failsafe_kind = Failsafe.NONE
        self._gcs_last_t = -math.inf  # vehicle time of the last ground-station HEARTBEAT
        self._gcs_lost = False

    # ----- events -----
    def _log(self, t_s: float, text: str) -> None:
        self.events.append(Event(t_s, text))

    def _say(self, t_s: float, severity: int, text: str) -> None:
        """An event a user is told: logged (without PX4's trailing tab), and
        sent as STATUSTEXT exactly as given."""
        self._log(t_s, text.rstrip("\t"))
        self.statustexts.append((severity, text))

    def pop_events(self) -> list[Event]:
        ev, self.events = self.events, []
        return ev

    def pop_statustexts(self) -> list[tuple[int, str]]:
        st, self.statustexts = self.statustexts, []
        return st

    def _reject_mode(self, t_s: float, mode: Mode) -> Result:
        """Commander::printRejectMode: one line a second at most, the mode
        named as mode_util::nav_state_names names it (ModeUtil/conversions.hpp).
        "... is currently not possible" is only the event's wording; the
        mavlink_log_critical string says "not available".

        Differences from PX4 that are not about wording: PX4 accepts any mode
        change while disarmed (UserModeIntention::change: "Always allow mode
        change while disarmed"; the arming checks refuse later), and for
        DO_SET_MODE it prints this line only when the command comes from
        Mission Planner (source component 190); flowsim refuses and tells
        every client."""
        if t_s - self._last_reject_t >= 1.0:
            self._last_reject_t = t_s
            self._say(t_s, SEV_CRITICAL, f"Switching to {MODE_NAMES[mode.name]} is currently not available\t")
        return Result.TEMPORARILY_REJECTED

    @property
    def cruise_m_s(self) -> float:
        """Auto-mode horizontal speed: DO_CHANGE_SPEED's, else MPC_XY_CRUISE."""
        return self.cruise_speed_m_s if math.isfinite(self.cruise_speed_m_s) else self.p["MPC_XY_CRUISE"]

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
        # Commander::arm: a failed health and arming check is told with one
        # line, whatever failed ("Arming denied: Resolve system health failures
        # first"); the reason itself goes out as an event (which flowsim does
        # not send), and as a "Preflight Fail: ..." STATUSTEXT only for the
        # checks that have a legacy mavlink_log line
        resolve_first = "Arming denied: Resolve system health failures first\t"
        if not self.landed and not force:
            # PX4 has no such refusal (Commander::arm does not look at the land
            # detector); flowsim's own, for a vehicle disarmed in the air
            self._say(t_s, SEV_CRITICAL, "flowsim: Arming denied: vehicle not landed")
            return Result.TEMPORARILY_REJECTED
        if t_s < 1.0 and not force:
            # the estimator is not ready yet (PX4 says why in its health events)
            self._say(t_s, SEV_CRITICAL, resolve_first)
            return Result.TEMPORARILY_REJECTED
        if int(self.p["NAV_DLL_ACT"]) != 0 and not self.gcs_connected(t_s) and not force:
            # checks/rcAndDataLinkCheck.cpp: with a data-link failsafe set, a GCS must be
            # connected; its legacy line is a mavlink_log_warning, and PX4 SITL shows it
            # after Commander's refusal
            self._say(t_s, SEV_CRITICAL, resolve_first)
            self._say(t_s, SEV_WARNING, "Preflight Fail: No connection to the ground control station\t")
            return Result.TEMPORARILY_REJECTED
        if self.mode is Mode.AUTO_MISSION and not self.mission.valid and not force:
            # checks/modeCheck.cpp "No mission available": an event only, no legacy line
            self._say(t_s, SEV_CRITICAL, resolve_first)
            return Result.TEMPORARILY_REJECTED
        self.armed = True
        self.t_armed = t_s
        self.ever_airborne_since_arm = False
        self.hold_enu_m = np.array(pos_enu_m, dtype=float)
        self.hold_yaw_rad = yaw_rad
        self._log(t_s, f"armed in {self.mode.label}")
        # Commander::arm, arm_disarm_reason_str: every arm here is a MAVLink command
        self._say(t_s, SEV_INFO, "Armed by external command\t")
        return Result.ACCEPTED

    def disarm(self, t_s: float, reason: str, force: bool = False, by: str = "external command") -> Result:
        """``by``: PX4's arm_disarm_reason_str for "Disarmed by ..." ("external
        command", "landing", "auto preflight disarming", "failsafe",
        "lockdown"); ``reason`` is flowsim's log line."""
        if not self.armed:
            return Result.ACCEPTED
        if not self.landed and not force:
            self._say(t_s, SEV_CRITICAL, "Disarming denied: not landed\t")  # Commander::disarm
            return Result.TEMPORARILY_REJECTED
        self.armed = False
        self._log(t_s, f"disarmed: {reason}")
        self._say(t_s, SEV_INFO, f"Disarmed by {by}\t")  # Commander::disarm
        self._failsafe_pending = None
        return Result.ACCEPTED

    def set_mode(self, t_s: float, mode: Mode, pos_enu_m, yaw_rad: float) -> Result:
        if mode is self.mode and self._failsafe_pending is None and not self.in_failsafe:
            return Result.ACCEPTED  # PX4: already in the mode
        if mode not in _FLYABLE:
            # no RC here: a mode that needs manual control cannot run (mode_req_manual_control)
            return self._reject_mode(t_s, mode)
        if mode is Mode.OFFBOARD and not self.offboard_available(t_s):
            return self._reject_mode(t_s, mode)
        if mode is Mode.AUTO_MISSION and not self.mission.valid:
            return self._reject_mode(t_s, mode)
        if mode is Mode.AUTO_TAKEOFF:
            return self.takeoff(t_s, math.nan, pos_enu_m, yaw_rad)
        self._enter(t_s, mode, pos_enu_m, yaw_rad)
        return Result.ACCEPTED

    def reposition(self, t_s: float, target_enu_m, pos_enu_m, yaw_rad: float, speed_m_s: float) -> Result:
        """DO_REPOSITION with MAV_DO_REPOSITION_FLAGS_CHANGE_MODE: Hold, flying
        to the target (Commander.cpp switches to AUTO.LOITER, navigator
        loiter.cpp flies there). NaN coordinates keep the current ones."""
        res = self.set_mode(t_s, Mode.AUTO_LOITER, pos_enu_m, yaw_rad)
        if res != Result.ACCEPTED:
            return res
        if self.mode is not Mode.AUTO_LOITER:
            self._enter(t_s, Mode.AUTO_LOITER, pos_enu_m, yaw_rad)
        if math.isfinite(speed_m_s) and speed_m_s > 0:
            self.cruise_speed_m_s = speed_m_s
        if self.landed:
            # flowsim flies a reposition only in air. PX4 has no such message:
            # navigator_main.cpp takes a DO_REPOSITION whenever armed (disarmed it
            # is dropped silently); what it does with one on the ground is not
            # emulated, so flowsim says so in its own words
            self._say(t_s, SEV_WARNING, "flowsim: Reposition ignored: not flying")
            return Result.ACCEPTED
        tgt = np.array(target_enu_m, dtype=float)
        cur = np.asarray(pos_enu_m, dtype=float)
        self.reposition_enu_m = np.where(np.isfinite(tgt), tgt, cur)
        self.hold_enu_m = self.reposition_enu_m.copy()
        return Result.ACCEPTED

    def change_speed(self, speed_m_s: float) -> Result:
        """DO_CHANGE_SPEED (param2 m/s; -1 or 0: back to MPC_XY_CRUISE)."""
        self.cruise_speed_m_s = speed_m_s if speed_m_s > 0 else math.nan
        return Result.ACCEPTED

    def set_home(self, t_s: float, home_enu_m) -> Result:
        """DO_SET_HOME: Return and Land go here from now on."""
        self.home_enu_m = np.array(home_enu_m, dtype=float)
        self._log(t_s, f"home set to {np.round(self.home_enu_m, 2).tolist()} (ENU)")
        return Result.ACCEPTED

    def takeoff(self, t_s: float, alt_above_home_m: float, pos_enu_m, yaw_rad: float) -> Result:
        if not math.isfinite(alt_above_home_m) or alt_above_home_m <= 0:
            alt_above_home_m = self.p["MIS_TAKEOFF_ALT"]
        self.takeoff_alt_m = self.home_enu_m[2] + alt_above_home_m
        self._enter(t_s, Mode.AUTO_TAKEOFF, pos_enu_m, yaw_rad)
        return Result.ACCEPTED

    def _takeoff_reached(self, z_m: float) -> bool:
        """navigator mission_block.cpp, NAV_CMD_TAKEOFF for multicopters: the
        altitude within NAV_MC_ALT_RAD (half the takeoff height if that is
        smaller)."""
        above_home = self.takeoff_alt_m - self.home_enu_m[2]
        rad = self.p["NAV_MC_ALT_RAD"]
        if 0 < above_home < rad:
            rad = above_home / 2.0
        return z_m > self.takeoff_alt_m - rad

    def _enter(self, t_s: float, mode: Mode, pos_enu_m, yaw_rad: float) -> None:
        if mode is not self.mode:
            self._log(t_s, f"mode {self.mode.label} -> {mode.label}")
        self.mode = mode
        self.t_mode = t_s
        self.failsafe = Failsafe.NONE
        self._failsafe_pending = None
        self.hold_enu_m = np.array(pos_enu_m, dtype=float)
        self.hold_yaw_rad = yaw_rad
        self.reposition_enu_m = None
        if mode is Mode.AUTO_RTL:
            # rtl_direct.cpp: climb to RTL_RETURN_ALT above home (never down), fly home, descend, land
            self.rtl_alt_m = max(float(pos_enu_m[2]), self.home_enu_m[2] + self.p["RTL_RETURN_ALT"])
            self.rtl_phase = RtlPhase.CLIMB
        if mode is Mode.AUTO_MISSION:
            self.mission.set_current(self.mission.current if not self.mission.finished else 0)

    # ----- per-tick update -----
    def _update_land_detector(self, t_s: float, contact: bool) -> None:
        """Landed after 0.3 s on the floor; airborne as soon as it leaves it."""
        if contact:
            if self._contact_since is None:
                self._contact_since = t_s
            if not self.landed and t_s - self._contact_since >= 0.3:
                self.landed = True
                self.t_landed = t_s
                if self.armed:
                    self._say(t_s, SEV_INFO, "Landing detected\t")  # Commander::landDetectorUpdate
                else:
                    self._log(t_s, "landed")
        else:
            self._contact_since = None
            if self.landed:
                self.landed = False
                if self.armed:
                    self.ever_airborne_since_arm = True
                    self._say(t_s, SEV_INFO, "Takeoff detected\t")  # Commander::landDetectorUpdate
                else:
                    self._log(t_s, "took off")

    def update(self, t_s: float, contact: bool, pos_enu_m, vel_enu_m_s, yaw_rad: float) -> None:
        self._update_land_detector(t_s, contact)
        if not self.armed:
            return
        # auto-disarm (COM_DISARM_PRFLT before takeoff, COM_DISARM_LAND after); the
        # mode stays what it was (PX4 shows Land, Return or Mission after landing)
        if self.landed and not self._wants_to_climb():
            if not self.ever_airborne_since_arm:
                limit, since, name = self.p["COM_DISARM_PRFLT"], self.t_armed, "COM_DISARM_PRFLT"
                by = "auto preflight disarming"
            else:
                limit, since, name = self.p["COM_DISARM_LAND"], self.t_landed, "COM_DISARM_LAND"
                by = "landing"
            if limit > 0 and t_s - since > limit:
                self.disarm(t_s, f"landed for {name}={limit:g} s", by=by)
                return
        # offboard loss failsafe (failsafe.cpp checkModeFallback, framework.cpp's hold delay)
        if self.mode is Mode.OFFBOARD and t_s - self._sp_last_t > self.p["COM_OF_LOSS_T"]:
            self._offboard_lost(t_s, pos_enu_m, yaw_rad)
        self._check_data_link(t_s, pos_enu_m, yaw_rad)
        if self._failsafe_pending is not None and t_s >= self._failsafe_due_t:
            target, self._failsafe_pending = self._failsafe_pending, None
            # framework.cpp FailsafeBase::notifyUser, no delay: the STATUSTEXT is just
            # "Failsafe activated" ("{cause}: switching to {action}" is the event's)
            self._say(t_s, SEV_CRITICAL, "Failsafe activated\t")
            self._enter(t_s, target, pos_enu_m, yaw_rad)
            self.failsafe = self._failsafe_kind
        # takeoff complete -> Hold at the takeoff setpoint (takeoff.cpp: loiter item
        # from the current position setpoint)
        if self.mode is Mode.AUTO_TAKEOFF and self._takeoff_reached(pos_enu_m[2]):
            self._log(t_s, "takeoff complete")  # navigator mode_completed -> Hold
            self._enter(t_s, Mode.AUTO_LOITER, [self.hold_enu_m[0], self.hold_enu_m[1], self.takeoff_alt_m], yaw_rad)
        if self.mode is Mode.AUTO_RTL:
            self._update_rtl(pos_enu_m)

    def _offboard_lost(self, t_s: float, pos_enu_m, yaw_rad: float) -> None:
        target = failsafe_target(self.p["COM_OBL_RC_ACT"], self.p["COM_POSCTL_NAVL"])
        self._log(t_s, f"failsafe: {Failsafe.OFFBOARD_LOST.value}, COM_OBL_RC_ACT "
                       f"{int(self.p['COM_OBL_RC_ACT'])} -> {target.label if target else 'disarm'}")
        self._fail(t_s, Failsafe.OFFBOARD_LOST, "No offboard signal", target, pos_enu_m, yaw_rad)

    def _fail(self, t_s: float, kind: Failsafe, cause: str, target: Mode | None, pos_enu_m, yaw_rad: float) -> None:
        """Start a failsafe (framework.cpp): terminate/disarm at once; an action
        past Hold in air after holding COM_FAIL_ACT_T (the user may take over
        meanwhile with a mode change); told as STATUSTEXT with
        FailsafeBase::notifyUser's legacy strings, which name neither the
        cause nor the action (those are in the events, e.g. "{cause}:
        switching to {action} in {n} seconds"): ``cause`` is only logged."""
        self._log(t_s, f"failsafe: {cause}")
        if target is None:
            self._say(t_s, SEV_CRITICAL, "Failsafe activated\t")
            # Commander::handleModeIntentionAndFailsafe: Action::Disarm -> disarm(failsafe)
            self.disarm(t_s, "failsafe action terminate/disarm", force=True, by="failsafe")
            self.failsafe = kind
            return
        delay = self.p["COM_FAIL_ACT_T"]
        if target is self.mode:
            # already doing what the failsafe asks: framework.cpp getSelectedAction turns it
            # into Action::Warn, and notifyUser sends no STATUSTEXT for a warning
            self.failsafe = kind
            return
        self._enter(t_s, Mode.AUTO_LOITER, pos_enu_m, yaw_rad)
        self.failsafe = kind
        self._failsafe_kind = kind
        if target is Mode.AUTO_LOITER:
            self._say(t_s, SEV_CRITICAL, "Failsafe activated\t")
        elif delay > 0 and not self.landed:
            # notifyUser, Hold with a delayed action: delay_s = (_current_delay + 500 ms) / 1 s
            delay_s = int(delay + 0.5)
            self._say(t_s, SEV_CRITICAL, f"Failsafe activated: entering Hold for {delay_s} seconds\t")
            self._failsafe_pending, self._failsafe_due_t = target, t_s + delay
        else:
            self._failsafe_pending, self._failsafe_due_t = target, t_s

    # ----- data link (Commander dataLinkCheck, failsafe.cpp NAV_DLL_ACT) -----
    def on_gcs_heartbeat(self, t_s: float) -> None:
        """A HEARTBEAT from a ground station (MAV_TYPE_GCS) on any link."""
        if self._gcs_lost and self._gcs_last_t > -math.inf:
            self._say(t_s, SEV_INFO, "GCS connection regained\t")  # Commander::dataLinkCheck
        self._gcs_last_t = t_s
        self._gcs_lost = False

    def gcs_connected(self, t_s: float) -> bool:
        return t_s - self._gcs_last_t <= self.p["COM_DL_LOSS_T"]

    def _check_data_link(self, t_s: float, pos_enu_m, yaw_rad: float) -> None:
        action = int(self.p["NAV_DLL_ACT"])
        if self._gcs_lost or self.gcs_connected(t_s) or self._gcs_last_t == -math.inf:
            return
        self._gcs_lost = True
        # Commander::dataLinkCheck: a mavlink_log_info (the event says "... ground control station lost")
        self._say(t_s, SEV_INFO, "Connection to ground station lost\t")
        if action == 0 or self.mode is Mode.AUTO_LAND:  # disabled; Land ignores the loss (failsafe.cpp)
            return
        # fromNavDllOrRclActParam: 1 Hold, 2 Return, 3 Land, 5 Terminate, 6 Disarm
        target = {1: Mode.AUTO_LOITER, 2: Mode.AUTO_RTL, 3: Mode.AUTO_LAND}.get(action)
        self._fail(t_s, Failsafe.DATALINK_LOST, "No connection to the ground control station", target,
                   pos_enu_m, yaw_rad)

    def _update_rtl(self, pos_enu_m) -> None:
        home = self.home_enu_m
        horiz = math.hypot(pos_enu_m[0] - home[0], pos_enu_m[1] - home[1])
        ph = self.rtl_phase
        if ph is RtlPhase.CLIMB and pos_enu_m[2] > self.rtl_alt_m - self.p["NAV_MC_ALT_RAD"]:
            self.rtl_phase = ph = RtlPhase.RETURN
        if ph is RtlPhase.RETURN and horiz < self.p["NAV_ACC_RAD"]:
            self.rtl_phase = ph = RtlPhase.DESCEND
        descend_alt = min(self.rtl_alt_m, home[2] + self.p["RTL_DESCEND_ALT"])
        if ph is RtlPhase.DESCEND and pos_enu_m[2] < descend_alt + self.p["NAV_MC_ALT_RAD"]:
            self.rtl_phase = RtlPhase.LAND

    def _wants_to_climb(self) -> bool:
        if self.mode is Mode.AUTO_TAKEOFF:
            return True
        if self.mode is Mode.AUTO_MISSION and self.mission.valid and not self.mission.finished:
            it = self.mission.items[self.mission.current]
            return it.command != nav.NAV_LAND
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
            return self._land_setpoint(self.hold_enu_m)
        if m is Mode.AUTO_RTL:
            return self._rtl_setpoint(pos_enu_m)
        if m is Mode.AUTO_MISSION:
            return self._mission_setpoint(pos_enu_m, t_s)
        if m is Mode.AUTO_LOITER and self.reposition_enu_m is not None:
            return nav.goto_setpoint(pos_enu_m, self.reposition_enu_m, self.cruise_m_s, self.p["MPC_ACC_HOR"],
                                     self.hold_yaw_rad)
        return Setpoint.hold(self.hold_enu_m, self.hold_yaw_rad)

    def _land_setpoint(self, xy_enu_m) -> Setpoint:
        sp = Setpoint.hold([xy_enu_m[0], xy_enu_m[1], 0.0], self.hold_yaw_rad)
        sp.pos_enu_m[2] = math.nan
        sp.vel_enu_m_s[2] = -self.p["MPC_LAND_SPEED"]
        return sp

    def _rtl_setpoint(self, pos_enu_m) -> Setpoint:
        home = self.home_enu_m
        ph = self.rtl_phase
        if ph is RtlPhase.CLIMB:
            return Setpoint.hold([self.hold_enu_m[0], self.hold_enu_m[1], self.rtl_alt_m], self.hold_yaw_rad)
        if ph is RtlPhase.RETURN:
            return nav.goto_setpoint(pos_enu_m, [home[0], home[1], self.rtl_alt_m], self.cruise_m_s,
                                     self.p["MPC_ACC_HOR"], self.hold_yaw_rad)
        if ph is RtlPhase.DESCEND:
            descend_alt = min(self.rtl_alt_m, home[2] + self.p["RTL_DESCEND_ALT"])
            return Setpoint.hold([home[0], home[1], descend_alt], self.hold_yaw_rad)
        return self._land_setpoint(home)

    def _mission_setpoint(self, pos_enu_m, t_s: float) -> Setpoint:
        if not self.armed or not self.mission.valid:
            return Setpoint.hold(self.hold_enu_m, self.hold_yaw_rad)
        cruise = self.cruise_m_s
        sp, request, new_cruise = self.mission.step(
            t_s, pos_enu_m, self.landed, self.p, self.home_enu_m, self.hold_enu_m, self.hold_yaw_rad, cruise)
        if new_cruise != cruise:  # a DO_CHANGE_SPEED item
            self.cruise_speed_m_s = new_cruise
        if request == "rtl":
            self._log(t_s, "mission: return to launch item")
            self._enter(t_s, Mode.AUTO_RTL, pos_enu_m, self.hold_yaw_rad)
            return self._rtl_setpoint(pos_enu_m)
        if request == "done":
            if not self._mission_done_said:
                self._mission_done_said = True
                # navigator mission_base.cpp MissionBase::advance_mission
                self._say(t_s, SEV_INFO, "Mission finished, landed\t" if self.landed
                          else "Mission finished, loitering\t")
            if np.all(np.isfinite(sp.pos_enu_m)):
                self.hold_enu_m = sp.pos_enu_m.copy()
        else:
            self._mission_done_said = False
        return sp

    @property
    def in_failsafe(self) -> bool:
        return self.failsafe is not Failsafe.NONE
