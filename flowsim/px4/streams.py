"""PX4's telemetry streams: which messages, how often, built from a Snapshot.

Rates are PX4's per link mode (px4-mavlink.md; PX4 mavlink_main.cpp
configure_streams): "onboard" on the API link (14540), "normal" on the GCS
link (14550), with the 50 Hz that PX4 SITL's px4-rc.mavlinksim sets for the
GCS link's attitude, position and target streams. SET_MESSAGE_INTERVAL
changes a rate per link.
:func:`fields` gives each message as its pymavlink class and constructor
arguments; the links pack them (:meth:`flowsim.px4.link.UdpLink.send_fields`).
The messages made of the vehicle's state alone (:data:`SNAPSHOT_MESSAGES`)
take their fields from the telemetry vector of :mod:`flowsim.px4.telemetry`
(NED/FRD, converted from the snapshot's ENU/FLU as :mod:`flightcore.frames`
converts), and :class:`flowsim.px4.server.Px4Face` packs those with the
compiled :mod:`flowsim.px4._frames` where a link does not sign: the same
numbers, the same bytes.
"""
from __future__ import annotations

import math
import struct
import time

import numpy as np
from pymavlink.dialects.v20 import common as mavlink

from ..sim import Snapshot
from . import telemetry as T
from ._frames import FrameTable
from .telemetry import EARTH_RADIUS_M, HOME_ALT_AMSL_M, HOME_LAT_DEG, HOME_LON_DEG  # noqa: F401 (streams.HOME_*)
from flightcore import frames

# message name -> rate in Hz (0: not streamed by default)
RATES_HZ = {
    "onboard": {
        "HEARTBEAT": 1,
        "ATTITUDE": 100,
        "HIGHRES_IMU": 50,
        "ATTITUDE_QUATERNION": 50,
        "GLOBAL_POSITION_INT": 50,
        "LOCAL_POSITION_NED": 30,
        "ODOMETRY": 30,
        "ATTITUDE_TARGET": 10,
        "POSITION_TARGET_LOCAL_NED": 10,
        "ALTITUDE": 10,
        "TIMESYNC": 10,
        "VFR_HUD": 10,
        "SYS_STATUS": 5,
        "EXTENDED_SYS_STATE": 5,
        "ESTIMATOR_STATUS": 1,
        "SYSTEM_TIME": 1,
        "BATTERY_STATUS": 0.5,
        "HOME_POSITION": 0.5,
        "GPS_RAW_INT": 5,  # every GNSS update (SITL's GPS: 5 Hz)
        "PING": 1,
        "MISSION_CURRENT": 1,  # mavlink_mission.cpp: also at once on every change
    },
    "normal": {
        "HEARTBEAT": 1,
        # px4-rc.mavlinksim raises these to 50 Hz on SITL's GCS link
        "ATTITUDE": 50,  # 15 on hardware
        "ATTITUDE_QUATERNION": 50,  # not streamed on hardware
        "GLOBAL_POSITION_INT": 50,  # 5 on hardware
        "LOCAL_POSITION_NED": 50,  # 1 on hardware
        "ATTITUDE_TARGET": 50,  # 2 on hardware
        "POSITION_TARGET_LOCAL_NED": 50,  # 1.5 on hardware
        "GPS_RAW_INT": 1,
        "PING": 0.1,
        "MISSION_CURRENT": 1,
        "ALTITUDE": 1,
        "VFR_HUD": 4,
        "SYS_STATUS": 1,
        "EXTENDED_SYS_STATE": 1,
        "ESTIMATOR_STATUS": 0.5,
        "BATTERY_STATUS": 0.5,
        "HOME_POSITION": 0.5,
    },
}

_SENSORS = (
    mavlink.MAV_SYS_STATUS_SENSOR_3D_GYRO
    | mavlink.MAV_SYS_STATUS_SENSOR_3D_ACCEL
    | mavlink.MAV_SYS_STATUS_SENSOR_3D_MAG
    | mavlink.MAV_SYS_STATUS_SENSOR_ABSOLUTE_PRESSURE
    | mavlink.MAV_SYS_STATUS_SENSOR_GPS
    | mavlink.MAV_SYS_STATUS_SENSOR_ANGULAR_RATE_CONTROL
    | mavlink.MAV_SYS_STATUS_SENSOR_ATTITUDE_STABILIZATION
    | mavlink.MAV_SYS_STATUS_SENSOR_YAW_POSITION
    | mavlink.MAV_SYS_STATUS_SENSOR_Z_ALTITUDE_CONTROL
    | mavlink.MAV_SYS_STATUS_SENSOR_XY_POSITION_CONTROL
    | mavlink.MAV_SYS_STATUS_SENSOR_MOTOR_OUTPUTS
    | mavlink.MAV_SYS_STATUS_AHRS
    | mavlink.MAV_SYS_STATUS_SENSOR_BATTERY
    | mavlink.MAV_SYS_STATUS_PREARM_CHECK
)


def geodetic_to_ned(lat_deg: float, lon_deg: float, alt_amsl_m: float) -> tuple[float, float, float]:
    """The inverse of :func:`ned_to_geodetic` (degrees in, metres NED out)."""
    n = math.radians(lat_deg - HOME_LAT_DEG) * EARTH_RADIUS_M
    e = math.radians(lon_deg - HOME_LON_DEG) * EARTH_RADIUS_M * math.cos(math.radians(HOME_LAT_DEG))
    return n, e, HOME_ALT_AMSL_M - alt_amsl_m


class ProtocolVersionMessage(mavlink.MAVLink_message):
    """PROTOCOL_VERSION (300), which PX4 sends on MAV_CMD_REQUEST_PROTOCOL_VERSION;
    pymavlink's common dialect here lacks it (it lives in standard.xml of newer
    releases), so it is defined from the XML: version, min_version,
    max_version (uint16), spec_version_hash, library_version_hash (uint8[8])."""

    id = 300
    msgname = "PROTOCOL_VERSION"
    fieldnames = ["version", "min_version", "max_version", "spec_version_hash", "library_version_hash"]
    ordered_fieldnames = fieldnames
    fieldtypes = ["uint16_t", "uint16_t", "uint16_t", "uint8_t", "uint8_t"]
    fielddisplays_by_name: dict = {}
    fieldenums_by_name: dict = {}
    fieldunits_by_name: dict = {}
    native_format = bytearray(b"<HHHBB")
    orders = [0, 1, 2, 3, 4]
    lengths = [1, 1, 1, 8, 8]
    array_lengths = [0, 0, 0, 8, 8]
    crc_extra = 217
    unpacker = struct.Struct("<HHH8s8s")
    instance_field = None
    instance_offset = -1

    def __init__(self, version: int, min_version: int, max_version: int):
        mavlink.MAVLink_message.__init__(self, ProtocolVersionMessage.id, ProtocolVersionMessage.msgname)
        self._fieldnames = ProtocolVersionMessage.fieldnames
        self._instance_field = None
        self._instance_offset = -1
        self.version, self.min_version, self.max_version = version, min_version, max_version
        self.spec_version_hash = self.library_version_hash = bytes(8)

    def pack(self, mav, force_mavlink1: bool = False) -> bytes:
        payload = self.unpacker.pack(self.version, self.min_version, self.max_version,
                                     self.spec_version_hash, self.library_version_hash)
        return self._pack(mav, self.crc_extra, payload, force_mavlink1=force_mavlink1)


_AUTO_FLAGS = mavlink.MAV_MODE_FLAG_AUTO_ENABLED | mavlink.MAV_MODE_FLAG_STABILIZE_ENABLED | mavlink.MAV_MODE_FLAG_GUIDED_ENABLED
_MANUAL_STAB = mavlink.MAV_MODE_FLAG_MANUAL_INPUT_ENABLED | mavlink.MAV_MODE_FLAG_STABILIZE_ENABLED
# PX4 get_mavlink_navigation_mode (mavlink_messages): base_mode flags by main mode
_BASE_MODE_BY_MAIN = {
    1: _MANUAL_STAB,  # MANUAL (multicopter: stabilised)
    2: _MANUAL_STAB,  # ALTCTL
    3: _MANUAL_STAB | mavlink.MAV_MODE_FLAG_GUIDED_ENABLED,  # POSCTL
    4: _AUTO_FLAGS,  # AUTO.*
    5: mavlink.MAV_MODE_FLAG_MANUAL_INPUT_ENABLED,  # ACRO
    6: _AUTO_FLAGS,  # OFFBOARD
    7: _MANUAL_STAB,  # STABILIZED
}


def ned_to_geodetic(pos_ned_m) -> tuple[int, int, float]:
    """Flat-earth local NED -> (lat 1e7 deg, lon 1e7 deg, alt AMSL m)."""
    lat, lon, alt = T.geodetic_from_ned(float(pos_ned_m[0]), float(pos_ned_m[1]), float(pos_ned_m[2]))
    return int(round(lat * 1e7)), int(round(lon * 1e7)), alt


# The messages made of the vehicle's state alone: message name -> (pymavlink
# class, constructor arguments), each a telemetry slot (flowsim.px4.telemetry.SLOTS),
# a constant, or for an array a list of those; fields left off take the
# constructor's defaults (MAVLink 2 extensions).
_NAN21 = [math.nan] + [0.0] * 20  # ODOMETRY's covariances: unknown
SNAPSHOT_MESSAGES = {
    "ATTITUDE": (mavlink.MAVLink_attitude_message, ("t_ms", "roll", "pitch", "yaw", "p", "q", "r")),
    "ATTITUDE_QUATERNION": (mavlink.MAVLink_attitude_quaternion_message, (
        "t_ms", "qw", "qx", "qy", "qz", "p", "q", "r", [1.0, 0.0, 0.0, 0.0])),
    "HIGHRES_IMU": (mavlink.MAVLink_highres_imu_message, (
        "t_us", "ax", "ay", "az", "p", "q", "r", 0.21, 0.0, 0.42,
        "pressure_hpa", 0.0, "alt_amsl", 25.0, 0b111111111111, 0)),
    "LOCAL_POSITION_NED": (mavlink.MAVLink_local_position_ned_message, ("t_ms", "pn", "pe", "pd", "vn", "ve", "vd")),
    "ODOMETRY": (mavlink.MAVLink_odometry_message, (
        "t_us", mavlink.MAV_FRAME_LOCAL_NED, mavlink.MAV_FRAME_BODY_FRD, "pn", "pe", "pd",
        ["qw", "qx", "qy", "qz"], "vbx", "vby", "vbz", "p", "q", "r", _NAN21, _NAN21,
        0, mavlink.MAV_ESTIMATOR_TYPE_NAIVE, 100)),
    "GLOBAL_POSITION_INT": (mavlink.MAVLink_global_position_int_message, (
        "t_ms", "lat_e7", "lon_e7", "alt_amsl_mm", "rel_alt_mm", "vn_cm", "ve_cm", "vd_cm", "hdg_cdeg")),
    "ATTITUDE_TARGET": (mavlink.MAVLink_attitude_target_message, (
        "t_ms", 0, ["qsw", "qsx", "qsy", "qsz"], 0.0, 0.0, 0.0, "thrust")),
    "POSITION_TARGET_LOCAL_NED": (mavlink.MAVLink_position_target_local_ned_message, (
        "t_ms", mavlink.MAV_FRAME_LOCAL_NED, "sp_mask", "sp_pn", "sp_pe", "sp_pd", "sp_vn", "sp_ve", "sp_vd",
        "sp_an", "sp_ae", "sp_ad", "sp_yaw", 0.0)),
    "ALTITUDE": (mavlink.MAVLink_altitude_message, (
        "t_us", "alt_amsl", "alt_amsl", "rel_alt", "rel_alt", math.nan, "bottom_clearance")),
    "VFR_HUD": (mavlink.MAVLink_vfr_hud_message, ("gs", "gs", "hdg_deg", "throttle_pct", "alt_amsl", "climb")),
    # PX4 SITL's simulated receiver: a 3D fix, 10 satellites, about 0.3 m accuracy
    "GPS_RAW_INT": (mavlink.MAVLink_gps_raw_int_message, (
        "t_us", mavlink.GPS_FIX_TYPE_3D_FIX, "lat_e7", "lon_e7", "alt_amsl_mm", 70, 100, "gs_cm", "cog_cdeg", 10,
        "alt_amsl_mm", 300, 400, 100, 0, 0)),
    "TIMESYNC": (mavlink.MAVLink_timesync_message, (0, "t_ns")),
}
FRAMES = FrameTable(SNAPSHOT_MESSAGES, T.SLOT, T.N_SLOTS)


def telemetry_vector(s: Snapshot, home_enu_m: np.ndarray, tv: np.ndarray | None = None) -> np.ndarray:
    """The snapshot's telemetry vector (:mod:`flowsim.px4.telemetry`), with
    :data:`FRAMES`' constants after it; into ``tv`` if given."""
    if tv is None:
        tv = FRAMES.vector()
    sp = s.setpoint
    T.telemetry_into(tv, float(s.t_s), s.pos_enu_m, s.vel_enu_m_s, s.q_enu_flu, s.q_sp_enu_flu, s.omega_flu_rad_s,
                     s.specific_force_flu_m_s2, float(s.thrust_norm), float(s.floor_z_m), home_enu_m,
                     sp.pos_enu_m, sp.vel_enu_m_s, sp.acc_enu_m_s2, float(sp.yaw_rad))
    return tv


def _resolver(args):
    """``args`` of :data:`SNAPSHOT_MESSAGES` -> a function of the vector's
    values (a list, integer slots as ints) giving the constructor's arguments."""
    def one(a):
        if isinstance(a, str):
            return T.SLOT[a]
        return None
    idx = [[one(e) for e in a] if isinstance(a, list) else one(a) for a in args]

    def resolve(v):
        out = []
        for a, i in zip(args, idx):
            if isinstance(i, list):
                out.append([e if k is None else v[k] for e, k in zip(a, i)])
            else:
                out.append(a if i is None else v[i])
        return tuple(out)
    return resolve


_RESOLVE = {name: _resolver(args) for name, (_, args) in SNAPSHOT_MESSAGES.items()}
_INT_IDX = sorted(T.SLOT[n] for n in T.INT_SLOTS)


class Telemetry:
    """One snapshot's telemetry vector as Python numbers, shared by all links
    (the Python path of :func:`fields`)."""

    def __init__(self, s: Snapshot, home_enu_m: np.ndarray, tv: np.ndarray | None = None):
        self.s = s
        self.home_enu_m = home_enu_m
        v = (telemetry_vector(s, home_enu_m) if tv is None else tv)[:T.N_SLOTS].tolist()
        for i in _INT_IDX:
            v[i] = int(v[i])
        self.values = v
        self.time_boot_ms = v[T.SLOT["t_ms"]]
        self.time_usec = v[T.SLOT["t_us"]]


def fields(name: str, tm: Telemetry, status: dict) -> tuple | None:
    """One message of the named type from the telemetry, as its pymavlink
    class and the class's constructor arguments (what the links pack), or None."""
    resolve = _RESOLVE.get(name)
    if resolve is not None:
        return SNAPSHOT_MESSAGES[name][0], resolve(tm.values)
    s = tm.s
    m = mavlink
    if name == "HEARTBEAT":
        base = m.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED | _BASE_MODE_BY_MAIN.get((s.mode_custom >> 16) & 0xFF, 0)
        if s.armed:
            base |= m.MAV_MODE_FLAG_SAFETY_ARMED
        if s.failsafe:
            sys_status = m.MAV_STATE_CRITICAL
        else:
            sys_status = m.MAV_STATE_ACTIVE if s.armed else m.MAV_STATE_STANDBY
        return m.MAVLink_heartbeat_message, (
            m.MAV_TYPE_QUADROTOR, m.MAV_AUTOPILOT_PX4, base, s.mode_custom, sys_status, 3
        )
    if name == "SYS_STATUS":
        return m.MAVLink_sys_status_message, (
            _SENSORS, _SENSORS, _SENSORS, status.get("load_permille", 100), 24000, 1500, 95,
            status.get("drop_rate", 0), status.get("rx_bad", 0) % 65536, 0, 0, 0, 0,
        )
    if name == "EXTENDED_SYS_STATE":
        if s.landed:
            landed = m.MAV_LANDED_STATE_ON_GROUND
        elif (s.mode_custom >> 16) & 0xFF == 4 and (s.mode_custom >> 24) == 6:
            landed = m.MAV_LANDED_STATE_LANDING
        elif (s.mode_custom >> 16) & 0xFF == 4 and (s.mode_custom >> 24) == 2:
            landed = m.MAV_LANDED_STATE_TAKEOFF
        else:
            landed = m.MAV_LANDED_STATE_IN_AIR
        return m.MAVLink_extended_sys_state_message, (m.MAV_VTOL_STATE_MC, landed)
    if name == "ESTIMATOR_STATUS":
        flags = (
            m.ESTIMATOR_ATTITUDE | m.ESTIMATOR_VELOCITY_HORIZ | m.ESTIMATOR_VELOCITY_VERT
            | m.ESTIMATOR_POS_HORIZ_REL | m.ESTIMATOR_POS_HORIZ_ABS | m.ESTIMATOR_POS_VERT_ABS
            | m.ESTIMATOR_PRED_POS_HORIZ_REL | m.ESTIMATOR_PRED_POS_HORIZ_ABS
        )
        return m.MAVLink_estimator_status_message, (tm.time_usec, flags, 0.1, 0.1, 0.1, 0.1, 0.1, 0.1, 0.5, 0.5)
    if name == "SYSTEM_TIME":
        return m.MAVLink_system_time_message, (int(time.time() * 1e6), tm.time_boot_ms)
    if name == "BATTERY_STATUS":
        cells = [4000] * 6 + [65535] * 4
        return m.MAVLink_battery_status_message, (
            0, m.MAV_BATTERY_FUNCTION_ALL, m.MAV_BATTERY_TYPE_LIPO, 2500, cells, 1500, -1, -1, 95
        )
    if name == "HOME_POSITION":
        # the commander's home (DO_SET_HOME moves it) in the local frame and as WGS84
        home_ned = frames.enu_to_ned(np.asarray(status.get("home_enu_m", tm.home_enu_m)) - tm.home_enu_m)
        lat, lon, alt = ned_to_geodetic(home_ned)
        return m.MAVLink_home_position_message, (
            lat, lon, int(round(alt * 1000)), *map(float, home_ned), [1.0, 0.0, 0.0, 0.0], 0.0, 0.0, 0.0, tm.time_usec,
        )
    if name == "PING":
        # PX4 MavlinkStreamPing: a ping request to every system; answers only measure the link
        seq = status.get("ping_seq", 0)
        return m.MAVLink_ping_message, (tm.time_usec, seq & 0xFFFFFFFF, 0, 0)
    if name == "MISSION_CURRENT":
        ms = status.get("mission")
        if ms is None:
            return None
        return m.MAVLink_mission_current_message, tuple(ms)
    if name == "AUTOPILOT_VERSION":
        caps = (
            m.MAV_PROTOCOL_CAPABILITY_MISSION_INT
            | m.MAV_PROTOCOL_CAPABILITY_PARAM_FLOAT
            | m.MAV_PROTOCOL_CAPABILITY_COMMAND_INT
            | m.MAV_PROTOCOL_CAPABILITY_PARAM_ENCODE_BYTEWISE
            | m.MAV_PROTOCOL_CAPABILITY_SET_ATTITUDE_TARGET
            | m.MAV_PROTOCOL_CAPABILITY_SET_POSITION_TARGET_LOCAL_NED
            | m.MAV_PROTOCOL_CAPABILITY_MAVLINK2
        )
        # flight_sw_version 1.15.0 release (0xFF type), as PX4 encodes it
        return m.MAVLink_autopilot_version_message, (
            caps, (1 << 24) | (15 << 16) | (0 << 8) | 0xFF, 0, 0, 0,
            [0] * 8, [0] * 8, [0] * 8, 0x26AC, 0x0600, 0x600600, [0] * 18,
        )
    return None


# MAVLink message id -> name for the messages `fields` knows
MSG_IDS = {
    getattr(mavlink, f"MAVLINK_MSG_ID_{n}"): n
    for n in (
        "HEARTBEAT ATTITUDE ATTITUDE_QUATERNION HIGHRES_IMU LOCAL_POSITION_NED ODOMETRY "
        "GLOBAL_POSITION_INT ATTITUDE_TARGET POSITION_TARGET_LOCAL_NED ALTITUDE VFR_HUD "
        "SYS_STATUS EXTENDED_SYS_STATE ESTIMATOR_STATUS SYSTEM_TIME BATTERY_STATUS "
        "HOME_POSITION TIMESYNC AUTOPILOT_VERSION GPS_RAW_INT PING MISSION_CURRENT"
    ).split()
}
STREAMABLE = set(MSG_IDS.values()) - {"AUTOPILOT_VERSION"}


# Stream interval bounds: telemetry is made once per 10 ms control tick, so a
# shorter interval cannot be served (PX4, too, sends a stream at most once per
# pass of its MAVLink main loop); longer than an hour counts as an hour.
MIN_INTERVAL_S = 0.01
MAX_INTERVAL_S = 3600.0


# The order a tick's messages go out in: the heartbeat first, as PX4 sends it
# at the start of a cycle; then what is built in Python, then the messages of
# the telemetry vector (packed in one compiled call); the position last, so a
# client that ticks on LOCAL_POSITION_NED has already read the attitude, IMU
# and thrust setpoint of the same tick.
SEND_ORDER = tuple(sorted(STREAMABLE, key=lambda n: (n != "HEARTBEAT", n in SNAPSHOT_MESSAGES,
                                                       n == "LOCAL_POSITION_NED", n)))


class StreamSchedule:
    """Per-link stream rates and due times, in vehicle time."""

    def __init__(self, mode: str):
        self.interval_s: dict[str, float] = {}
        self.default_s: dict[str, float] = {}
        for n in STREAMABLE:
            hz = RATES_HZ[mode].get(n, 0)
            self.default_s[n] = 1.0 / hz if hz > 0 else 0.0
        self.interval_s = dict(self.default_s)
        self.next_t: dict[str, float] = {n: 0.0 for n in STREAMABLE}
        self._order = SEND_ORDER

    def set_interval(self, name: str, interval_us: float) -> None:
        """MAVLink semantics: < 0 disable, 0 default, else microseconds, read
        as PX4's mavlink_receiver.cpp ``set_message_interval`` reads it (within
        1e-5 us of 0 is the default) and clamped to [MIN_INTERVAL_S,
        MAX_INTERVAL_S]. HEARTBEAT's rate cannot be changed (PX4 refuses it
        too); a NaN interval changes nothing."""
        if name == "HEARTBEAT" or math.isnan(interval_us):
            return
        if interval_us < -1e-5:
            self.interval_s[name] = 0.0
        elif interval_us <= 1e-5:
            self.interval_s[name] = self.default_s[name]
        else:
            self.interval_s[name] = min(max(interval_us * 1e-6, MIN_INTERVAL_S), MAX_INTERVAL_S)
        self.next_t[name] = 0.0

    def due(self, t_s: float) -> list[str]:
        """The streams due at ``t_s``, in :data:`SEND_ORDER`, their next due
        times advanced."""
        out = []
        eps = 1e-9
        interval, next_t = self.interval_s, self.next_t
        for n in self._order:
            iv = interval[n]
            if iv <= 0.0:
                continue
            if t_s + eps >= next_t[n]:
                out.append(n)
                nt = next_t[n] + iv
                # never fall behind by more than one interval
                next_t[n] = nt if nt > t_s else t_s + iv
        return out
