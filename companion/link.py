"""The companion's MAVLink link to PX4: standard messages only.

Everything here works against a real PX4 (SITL or vehicle) as against
flowsim: it asks for the 100 Hz streams it needs with SET_MESSAGE_INTERVAL,
follows the vehicle's clock (``time_boot_ms`` / ``time_usec``), sends
commands as COMMAND_LONG and reads their COMMAND_ACK, and streams
SET_POSITION_TARGET_LOCAL_NED. NED is converted to ENU here, the boundary,
and nowhere else in the companion.

Bad input never stops the link: undecodable bytes, messages from other
system ids and NaN fields are counted and dropped.
"""
from __future__ import annotations

import logging
import math
import struct
import time
from dataclasses import dataclass, field

import os

import numpy as np

# PX4 speaks MAVLink 2 (and signing needs it): make pymavlink's mavutil use
# the v2 dialects; it reads this variable when a connection is made.
os.environ.setdefault("MAVLINK20", "1")

from pymavlink import mavutil  # noqa: E402

log = logging.getLogger("companion.link")

M = mavutil.mavlink

# PX4 custom mode (main << 16 | sub << 24)
PX4_OFFBOARD = 6 << 16
PX4_AUTO_LAND = (4 << 16) | (6 << 24)
PX4_MAIN_OFFBOARD = 6

# type_mask for position + velocity + acceleration + yaw (yaw rate ignored)
TYPEMASK_PVA_YAW = M.POSITION_TARGET_TYPEMASK_YAW_RATE_IGNORE


def ned_to_enu(v) -> np.ndarray:
    return np.array([v[1], v[0], -v[2]], dtype=float)


def quat_ned_frd_r33_enu(q) -> float:
    """World-z component of body z (ENU/FLU), i.e. cos(tilt), from a NED/FRD
    quaternion: the same number in both conventions."""
    w, x, y, z = q
    return 1.0 - 2.0 * (x * x + y * y)


@dataclass
class VehicleState:
    """The latest telemetry, world ENU, SI units, vehicle time."""

    t_s: float = math.nan  # time of the LOCAL_POSITION_NED that made this tick
    pos_enu_m: np.ndarray = field(default_factory=lambda: np.full(3, np.nan))
    vel_enu_m_s: np.ndarray = field(default_factory=lambda: np.full(3, np.nan))
    r33: float = math.nan  # cos(tilt) from ATTITUDE_QUATERNION/ATTITUDE
    yaw_ned_rad: float = math.nan
    q_ned_frd: np.ndarray = field(default_factory=lambda: np.array([1.0, 0.0, 0.0, 0.0]))
    specific_force_frd_m_s2: np.ndarray = field(default_factory=lambda: np.full(3, np.nan))
    thrust_norm: float = math.nan  # ATTITUDE_TARGET.thrust
    armed: bool = False
    custom_mode: int = 0
    system_status: int = 0
    landed_state: int = 0
    t_thrust_s: float = math.nan
    t_imu_s: float = math.nan
    t_att_s: float = math.nan

    @property
    def in_offboard(self) -> bool:
        return (self.custom_mode >> 16) & 0xFF == PX4_MAIN_OFFBOARD

    def accel_up_m_s2(self) -> float:
        """World-z kinematic acceleration from the accelerometer (gravity removed)."""
        w, x, y, z = self.q_ned_frd
        # third row of R_ned_frd gives the down component
        r31 = 2 * (x * z - w * y)
        r32 = 2 * (y * z + w * x)
        r33 = 1 - 2 * (x * x + y * y)
        f = self.specific_force_frd_m_s2
        down = r31 * f[0] + r32 * f[1] + r33 * f[2]
        return -down - 9.80665


@dataclass
class LinkStats:
    rx_messages: int = 0
    rx_bad: int = 0
    rx_foreign: int = 0
    rx_nan: int = 0
    tx_setpoints: int = 0


class VehicleLink:
    """One MAVLink connection to one PX4 autopilot (system ``target_system``)."""

    def __init__(
        self,
        endpoint: str = "udpin:0.0.0.0:14540",
        source_system: int = 1,
        source_component: int = M.MAV_COMP_ID_ONBOARD_COMPUTER,
        target_system: int | None = None,
        baud: int = 921600,
        signing_key: bytes | None = None,
        allow_unsigned: bool = False,
        tlog_path: str | None = None,
    ):
        self.endpoint = endpoint
        try:
            self.conn = mavutil.mavlink_connection(
                endpoint, source_system=source_system, source_component=source_component,
                baud=baud, autoreconnect=True, dialect="common",
            )
        except Exception as exc:
            raise ConnectionError(f"cannot open MAVLink endpoint {endpoint!r}: {exc}") from None
        self._tlog_flushed = time.monotonic()
        self._tlog = None
        self._tlog_paused = False
        if tlog_path:
            # a .tlog as pymavlink's tools read it: both directions, wall-clock
            # stamped (written here: mavutil's UDP class logs nothing itself)
            self._tlog = open(tlog_path, "wb")
            self.conn.mav.set_send_callback(self._log)
        self.conn.mav.robust_parsing = True
        if signing_key is not None:
            # MAVLink 2 signing: sign what we send; refuse unsigned input unless allowed
            self.conn.setup_signing(signing_key, sign_outgoing=True,
                                    allow_unsigned_callback=lambda *a: allow_unsigned)
        self.target_system = target_system
        self.target_component = 1
        self.state = VehicleState()
        self.stats = LinkStats()
        self.acks: dict[int, int] = {}
        self.last_rx_wall = math.nan
        self.params: dict[str, float] = {}
        self.on_poll = None  # called on every receive poll (the daemon's watchdog ping)

    def pause_tlog(self, paused: bool) -> None:
        """Stop (or resume) writing the .tlog, e.g. below the disk-space floor."""
        self._tlog_paused = paused
        if paused and self._tlog is not None:
            self._tlog.flush()

    def _log(self, msg) -> None:
        if self._tlog is not None and not self._tlog_paused:
            self._tlog.write(struct.pack(">Q", int(time.time() * 1e6)) + msg.get_msgbuf())

    def _flush_tlog(self) -> None:
        f = self._tlog
        if f is not None and time.monotonic() - self._tlog_flushed >= 1.0:
            f.flush()  # kill -9 loses at most about a second
            self._tlog_flushed = time.monotonic()

    # ----- receive -----
    def recv(self, timeout_s: float = 0.1):
        """Next valid message from our autopilot, or None on timeout."""
        deadline = time.monotonic() + timeout_s
        while True:
            if self.on_poll is not None:
                self.on_poll()
            self._flush_tlog()
            try:
                msg = self.conn.recv_match(blocking=True, timeout=max(deadline - time.monotonic(), 0.0))
            except Exception as exc:  # pymavlink can raise on malformed frames
                self.stats.rx_bad += 1
                if self.stats.rx_bad <= 5:
                    log.warning("dropped malformed MAVLink input: %s", exc)
                msg = None
                if time.monotonic() < deadline:
                    continue
            if msg is None:
                return None
            t = msg.get_type()
            if t != "BAD_DATA":
                self._log(msg)
            if t == "BAD_DATA":
                self.stats.rx_bad += 1
                if self.stats.rx_bad <= 5 or self.stats.rx_bad % 1000 == 0:
                    log.warning("dropped malformed MAVLink input (%d so far)", self.stats.rx_bad)
                continue
            src = msg.get_srcSystem()
            if self.target_system is None:
                if t == "HEARTBEAT" and msg.get_srcComponent() == 1 and msg.type != M.MAV_TYPE_GCS:
                    self.target_system = src
                    log.info("autopilot found: system %d", src)
                else:
                    continue
            if src != self.target_system or msg.get_srcComponent() != self.target_component:
                self.stats.rx_foreign += 1
                continue
            self.stats.rx_messages += 1
            self.last_rx_wall = time.monotonic()
            if self._absorb(msg):
                return msg
            if time.monotonic() >= deadline:
                return None

    @staticmethod
    def _finite(*values) -> bool:
        return all(math.isfinite(v) for v in values)

    def _absorb(self, msg) -> bool:
        """Fold a message into :attr:`state`; False if it was rejected."""
        s = self.state
        t = msg.get_type()
        if t == "HEARTBEAT":
            s.armed = bool(msg.base_mode & M.MAV_MODE_FLAG_SAFETY_ARMED)
            s.custom_mode = msg.custom_mode
            s.system_status = msg.system_status
        elif t == "LOCAL_POSITION_NED":
            if not self._finite(msg.x, msg.y, msg.z, msg.vx, msg.vy, msg.vz):
                self.stats.rx_nan += 1
                return False
            s.t_s = msg.time_boot_ms * 1e-3
            s.pos_enu_m = ned_to_enu((msg.x, msg.y, msg.z))
            s.vel_enu_m_s = ned_to_enu((msg.vx, msg.vy, msg.vz))
        elif t == "ATTITUDE_QUATERNION":
            q = (msg.q1, msg.q2, msg.q3, msg.q4)
            if not self._finite(*q):
                self.stats.rx_nan += 1
                return False
            s.q_ned_frd = np.array(q)
            s.r33 = quat_ned_frd_r33_enu(q)
            w, x, y, z = q
            s.yaw_ned_rad = math.atan2(2 * (w * z + x * y), 1 - 2 * (y * y + z * z))
            s.t_att_s = msg.time_boot_ms * 1e-3
        elif t == "ATTITUDE":
            if not self._finite(msg.roll, msg.pitch, msg.yaw):
                self.stats.rx_nan += 1
                return False
            if not math.isfinite(s.t_att_s) or msg.time_boot_ms * 1e-3 > s.t_att_s:
                s.r33 = math.cos(msg.roll) * math.cos(msg.pitch)
                s.yaw_ned_rad = msg.yaw
        elif t == "ATTITUDE_TARGET":
            if not self._finite(msg.thrust) or not 0.0 <= msg.thrust <= 1.0:
                self.stats.rx_nan += 1
                return False
            s.thrust_norm = msg.thrust
            s.t_thrust_s = msg.time_boot_ms * 1e-3
        elif t == "HIGHRES_IMU":
            a = (msg.xacc, msg.yacc, msg.zacc)
            if not self._finite(*a):
                self.stats.rx_nan += 1
                return False
            s.specific_force_frd_m_s2 = np.array(a)
            s.t_imu_s = msg.time_usec * 1e-6
        elif t == "EXTENDED_SYS_STATE":
            s.landed_state = msg.landed_state
        elif t == "COMMAND_ACK":
            self.acks[msg.command] = msg.result
        elif t == "PARAM_VALUE":
            name = msg.param_id if isinstance(msg.param_id, str) else msg.param_id.decode()
            self.params[name.rstrip("\x00")] = msg.param_value
        return True

    # ----- waits -----
    def wait_heartbeat(self, timeout_s: float = 10.0) -> None:
        deadline = time.monotonic() + timeout_s
        while time.monotonic() < deadline:
            m = self.recv(0.2)
            if m is not None and self.target_system is not None:
                return
        raise TimeoutError(f"no PX4 heartbeat on {self.endpoint} within {timeout_s:g} s")

    def read_param(self, name: str, timeout_s: float = 3.0) -> float | None:
        """PARAM_REQUEST_READ, retried; the float value or None."""
        self.params.pop(name, None)
        deadline = time.monotonic() + timeout_s
        next_send = 0.0
        while time.monotonic() < deadline:
            if time.monotonic() >= next_send:
                self.conn.mav.param_request_read_send(self.target_system, self.target_component, name.encode(), -1)
                next_send = time.monotonic() + 0.5
            self.recv(0.1)
            if name in self.params:
                return self.params[name]
        return None

    # ----- send -----
    def command(self, command: int, *params: float) -> None:
        p = list(params) + [0.0] * (7 - len(params))
        self.acks.pop(command, None)
        self.conn.mav.command_long_send(self.target_system, self.target_component, command, 0, *p)

    def request_interval(self, msg_id: int, rate_hz: float) -> None:
        self.command(M.MAV_CMD_SET_MESSAGE_INTERVAL, msg_id, 1e6 / rate_hz)

    def request_control_streams(self, rate_hz: float = 100.0, wait_s: float = 3.0) -> dict[str, int]:
        """Ask PX4 for the state at the control rate; returns the ACK results."""
        wanted = {
            "LOCAL_POSITION_NED": M.MAVLINK_MSG_ID_LOCAL_POSITION_NED,
            "ATTITUDE_TARGET": M.MAVLINK_MSG_ID_ATTITUDE_TARGET,
            "HIGHRES_IMU": M.MAVLINK_MSG_ID_HIGHRES_IMU,
            "ATTITUDE_QUATERNION": M.MAVLINK_MSG_ID_ATTITUDE_QUATERNION,
        }
        results = {}
        for name, mid in wanted.items():
            for _ in range(3):
                self.request_interval(mid, rate_hz)
                deadline = time.monotonic() + wait_s / 3
                while M.MAV_CMD_SET_MESSAGE_INTERVAL not in self.acks and time.monotonic() < deadline:
                    self.recv(0.05)
                if M.MAV_CMD_SET_MESSAGE_INTERVAL in self.acks:
                    break
            results[name] = self.acks.get(M.MAV_CMD_SET_MESSAGE_INTERVAL, -1)
            if results[name] != M.MAV_RESULT_ACCEPTED:
                log.warning("PX4 did not accept %s at %g Hz (result %s)", name, rate_hz, results[name])
        return results

    def send_setpoint(
        self,
        t_s: float,
        pos_enu_m,
        vel_enu_m_s,
        acc_enu_m_s2,
        yaw_ned_rad: float,
    ) -> None:
        """SET_POSITION_TARGET_LOCAL_NED with position, velocity, acceleration.

        PX4 adds the acceleration to its velocity loop's output as a
        feedforward; up in ENU is negative z in NED. ``time_boot_ms`` echoes
        the vehicle time of the telemetry this answers (flowsim's lockstep
        matches on it; PX4 ignores it).
        """
        p = np.asarray(pos_enu_m, dtype=float)
        v = np.asarray(vel_enu_m_s, dtype=float)
        a = np.asarray(acc_enu_m_s2, dtype=float)
        if not (np.all(np.isfinite(p)) and np.all(np.isfinite(v)) and np.all(np.isfinite(a)) and math.isfinite(yaw_ned_rad)):
            raise ValueError(f"refusing to send a non-finite setpoint: p={p} v={v} a={a} yaw={yaw_ned_rad}")
        self.conn.mav.set_position_target_local_ned_send(
            int(round(t_s * 1000)) & 0xFFFFFFFF,
            self.target_system,
            self.target_component,
            M.MAV_FRAME_LOCAL_NED,
            TYPEMASK_PVA_YAW,
            p[1], p[0], -p[2],
            v[1], v[0], -v[2],
            a[1], a[0], -a[2],
            yaw_ned_rad,
            0.0,
        )
        self.stats.tx_setpoints += 1

    def set_mode_offboard(self) -> None:
        self.command(M.MAV_CMD_DO_SET_MODE, M.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, PX4_MAIN_OFFBOARD, 0)

    def arm(self) -> None:
        self.command(M.MAV_CMD_COMPONENT_ARM_DISARM, 1)

    def land(self) -> None:
        self.command(M.MAV_CMD_NAV_LAND, 0, 0, 0, math.nan, math.nan, math.nan, math.nan)

    def close(self) -> None:
        if self._tlog is not None:
            self._tlog.close()
            self._tlog = None
        try:
            self.conn.close()
        except Exception:
            pass
