"""The emulated autopilot's parameters, under PX4's names.

Each entry: default, MAVLink type, unit, what it does and where the default
comes from. The MAVLink parameter protocol serves exactly this table, so
QGroundControl, MAVProxy and MAVSDK read and set them as on a real PX4.
Values differ from PX4's defaults only where noted ("flowsim:").
"""
from __future__ import annotations

import math
import struct
from dataclasses import dataclass

from pymavlink.dialects.v20 import common as mavlink

REAL32 = mavlink.MAV_PARAM_TYPE_REAL32
INT32 = mavlink.MAV_PARAM_TYPE_INT32


@dataclass(frozen=True)
class ParamSpec:
    default: float
    type: int
    unit: str
    doc: str
    min: float = -math.inf
    max: float = math.inf


PARAMS: dict[str, ParamSpec] = {
    # --- multicopter position control (mc_pos_control, PX4 defaults) ---
    "MPC_Z_P": ParamSpec(1.0, REAL32, "1/s", "vertical position P gain (PX4 default)", 0.1, 1.5),
    "MPC_Z_VEL_P_ACC": ParamSpec(4.0, REAL32, "1/s", "vertical velocity P gain (PX4 default)", 2.0, 15.0),
    "MPC_Z_VEL_I_ACC": ParamSpec(2.0, REAL32, "1/s^2", "vertical velocity I gain (PX4 default)", 0.2, 3.0),
    "MPC_Z_VEL_D_ACC": ParamSpec(0.0, REAL32, "1", "vertical velocity D gain (PX4 default)", 0.0, 2.0),
    "MPC_XY_P": ParamSpec(0.95, REAL32, "1/s", "horizontal position P gain (PX4 default)", 0.0, 2.0),
    "MPC_XY_VEL_P_ACC": ParamSpec(1.8, REAL32, "1/s", "horizontal velocity P gain (PX4 default)", 1.2, 5.0),
    "MPC_XY_VEL_I_ACC": ParamSpec(0.4, REAL32, "1/s^2", "horizontal velocity I gain (PX4 default)", 0.0, 60.0),
    "MPC_XY_VEL_D_ACC": ParamSpec(0.2, REAL32, "1", "horizontal velocity D gain (PX4 default)", 0.1, 2.0),
    "MPC_XY_VEL_MAX": ParamSpec(12.0, REAL32, "m/s", "horizontal velocity limit (PX4 default)", 0.0, 20.0),
    "MPC_Z_VEL_MAX_UP": ParamSpec(
        4.0, REAL32, "m/s", "ascent velocity limit (flowsim: 4.0, PX4 3.0, for the paper's 3.4 m/s envelope)", 0.5, 8.0
    ),
    "MPC_Z_VEL_MAX_DN": ParamSpec(
        4.0, REAL32, "m/s", "descent velocity limit (flowsim: 4.0, PX4 1.5, for the paper's 3.4 m/s envelope)", 0.5, 4.0
    ),
    "MPC_TILTMAX_AIR": ParamSpec(45.0, REAL32, "deg", "maximum tilt in air (PX4 default)", 20.0, 89.0),
    "MPC_THR_HOVER": ParamSpec(0.5, REAL32, "1", "hover thrust (PX4 default; the P600 model hovers at 0.5)", 0.1, 0.8),
    "MPC_THR_MIN": ParamSpec(0.12, REAL32, "1", "minimum collective thrust in air (PX4 default)", 0.05, 1.0),
    "MPC_THR_MAX": ParamSpec(1.0, REAL32, "1", "maximum collective thrust (PX4 default)", 0.0, 1.0),
    "MPC_USE_HTE": ParamSpec(1, INT32, "", "use the hover thrust estimator (PX4 default 1)", 0, 1),
    "MPC_HTE_HT_NOISE": ParamSpec(0.0036, REAL32, "1/s", "hover thrust process noise (PX4 default)", 0.0001, 1.0),
    "MPC_HTE_ACC_GATE": ParamSpec(3.0, REAL32, "SD", "accel innovation gate (PX4 default)", 1.0, 10.0),
    "MPC_HTE_HT_ERR_I": ParamSpec(0.1, REAL32, "1", "initial hover thrust uncertainty (PX4 default)", 0.0, 0.5),
    "MPC_HTE_VXY_THR": ParamSpec(10.0, REAL32, "m/s", "HTE valid below this horizontal speed (PX4 default)", 0.0, 10.0),
    "MPC_HTE_VZ_THR": ParamSpec(2.0, REAL32, "m/s", "HTE valid below this vertical speed (PX4 default)", 0.0, 10.0),
    "MPC_LAND_SPEED": ParamSpec(0.7, REAL32, "m/s", "landing descent speed (PX4 default)", 0.6, 4.0),
    "MPC_TKO_SPEED": ParamSpec(1.5, REAL32, "m/s", "takeoff climb speed (PX4 default)", 1.0, 5.0),
    "MPC_TKO_RAMP_T": ParamSpec(3.0, REAL32, "s", "smooth takeoff ramp time (PX4 default)", 0.1, 1.0e1),
    "MIS_TAKEOFF_ALT": ParamSpec(2.5, REAL32, "m", "takeoff altitude (PX4 default)", 0.0, 80.0),
    # --- multicopter attitude and rate control (flowsim units, see dynamics) ---
    "MC_ROLL_P": ParamSpec(6.5, REAL32, "1/s", "roll attitude P (PX4 default)", 0.0, 12.0),
    "MC_PITCH_P": ParamSpec(6.5, REAL32, "1/s", "pitch attitude P (PX4 default)", 0.0, 12.0),
    "MC_YAW_P": ParamSpec(2.8, REAL32, "1/s", "yaw attitude P (PX4 default)", 0.0, 5.0),
    # --- commander ---
    "COM_OF_LOSS_T": ParamSpec(1.0, REAL32, "s", "offboard signal lost timeout (PX4 default)", 0.0, 60.0),
    "COM_OBL_RC_ACT": ParamSpec(
        0, INT32, "", "offboard loss action: 0 Position, 1 Altitude, 2 Manual, 3 Return, 4 Land, 5 Hold, 6 Terminate, 7 Disarm (PX4 default 0)", 0, 7
    ),
    "COM_DISARM_PRFLT": ParamSpec(10.0, REAL32, "s", "auto-disarm after arming without takeoff (PX4 default)", -1.0, 20.0),
    "COM_DISARM_LAND": ParamSpec(2.0, REAL32, "s", "auto-disarm after landing (PX4 default)", -1.0, 20.0),
    # --- failsafe chain (commander/failsafe/failsafe.cpp, PX4 defaults) ---
    "COM_FAIL_ACT_T": ParamSpec(
        5.0, REAL32, "s", "failsafe reaction delay: Hold this long before the failsafe action (PX4 default)", 0.0, 25.0
    ),
    "COM_POSCTL_NAVL": ParamSpec(
        0, INT32, "", "position mode without position/RC: 0 Altitude/Manual, 1 Land/Terminate (PX4 default 0)", 0, 1
    ),
    "COM_RC_IN_MODE": ParamSpec(
        3, INT32, "", "manual control input: 0 RC, 1 joystick, 2 both with fallback, 3 keep first, 4 disabled "
        "(PX4 default 3)", 0, 4
    ),
    "COM_RCL_EXCEPT": ParamSpec(0, INT32, "", "RC loss exceptions bitmask: 1 Mission, 2 Hold, 4 Offboard (PX4 default 0)", 0, 31),
    "COM_RC_LOSS_T": ParamSpec(0.5, REAL32, "s", "manual control loss timeout (PX4 default)", 0.0, 35.0),
    "NAV_RCL_ACT": ParamSpec(
        2, INT32, "", "RC loss action: 0 disabled, 1 Hold, 2 Return, 3 Land, 5 Terminate, 6 Disarm (PX4 default 2)", 0, 6
    ),
    "NAV_DLL_ACT": ParamSpec(
        0, INT32, "", "data link loss action: 0 disabled, 1 Hold, 2 Return, 3 Land, 5 Terminate, 6 Disarm "
        "(PX4 default 0)", 0, 6
    ),
    "COM_DL_LOSS_T": ParamSpec(10.0, REAL32, "s", "data link loss timeout (PX4 default)", 5.0, 300.0),
    "COM_ARM_WO_GPS": ParamSpec(1, INT32, "", "allow arming without GPS (PX4 default 1)", 0, 2),
    "COM_PREARM_MODE": ParamSpec(0, INT32, "", "prearm mode: 0 disabled (PX4 default 0)", 0, 2),
    "CBRK_SUPPLY_CHK": ParamSpec(894281, INT32, "", "supply check circuit breaker (PX4 SITL default)", 0, 894281),
    "CBRK_USB_CHK": ParamSpec(197848, INT32, "", "USB check circuit breaker (PX4 SITL default)", 0, 197848),
    "CBRK_IO_SAFETY": ParamSpec(22027, INT32, "", "safety switch circuit breaker (PX4 SITL default)", 0, 22027),
    "COM_LOW_BAT_ACT": ParamSpec(0, INT32, "", "low battery action: 0 warning (PX4 default 0)", 0, 3),
    "GF_ACTION": ParamSpec(2, INT32, "", "geofence action: 2 Hold (PX4 default 2); flowsim has no geofence", 0, 5),
    "GF_MAX_HOR_DIST": ParamSpec(0.0, REAL32, "m", "geofence horizontal limit, 0 off (PX4 default)", 0.0, 10000.0),
    "GF_MAX_VER_DIST": ParamSpec(0.0, REAL32, "m", "geofence vertical limit, 0 off (PX4 default)", 0.0, 1000.0),
    # --- navigator: return, mission, takeoff, land (PX4 defaults) ---
    "RTL_RETURN_ALT": ParamSpec(60.0, REAL32, "m", "return altitude above home (PX4 default; flowsim caps it under a "
                                "scene's roof, see flowsim.cli)", 0.0, 150.0),
    "RTL_DESCEND_ALT": ParamSpec(30.0, REAL32, "m", "return: loiter/descend altitude above home before landing "
                                 "(PX4 default; capped under a roof like RTL_RETURN_ALT)", 0.0, 100.0),
    "RTL_LAND_DELAY": ParamSpec(0.0, REAL32, "s", "return: hover time before landing, 0 land at once (PX4 default)", -1.0, 300.0),
    "RTL_TYPE": ParamSpec(0, INT32, "", "return type: 0 home (PX4 default 0; flowsim flies type 0 whatever is set)", 0, 3),
    "RTL_CONE_ANG": ParamSpec(45, INT32, "deg", "return cone half angle (PX4 default 45; flowsim flies no cone: it climbs to "
                               "RTL_RETURN_ALT wherever it is)", 0, 90),
    "NAV_ACC_RAD": ParamSpec(2.0, REAL32, "m", "waypoint acceptance radius (PX4 default; MAVSDK overrides per item)",
                             0.05, 200.0),
    "NAV_MC_ALT_RAD": ParamSpec(0.8, REAL32, "m", "multicopter altitude acceptance radius (PX4 default)", 0.05, 200.0),
    "NAV_LOITER_RAD": ParamSpec(80.0, REAL32, "m", "loiter radius, fixed wing only (PX4 default)", 25.0, 1000.0),
    "MIS_DIST_1WP": ParamSpec(10000.0, REAL32, "m", "maximum distance to the first waypoint (PX4 default)", -1.0, 10000.0),
    "MIS_TKO_LAND_REQ": ParamSpec(0, INT32, "", "mission takeoff/land item requirement: 0 none (PX4 default 0)", 0, 5),
    "MIS_YAW_TMT": ParamSpec(-1.0, REAL32, "s", "yaw timeout at waypoints, -1 off (PX4 default)", -1.0, 20.0),
    "MPC_XY_CRUISE": ParamSpec(5.0, REAL32, "m/s", "auto-mode horizontal cruise speed (PX4 default)", 3.0, 20.0),
    "MPC_Z_V_AUTO_UP": ParamSpec(3.0, REAL32, "m/s", "auto-mode climb speed (PX4 default)", 0.5, 8.0),
    "MPC_Z_V_AUTO_DN": ParamSpec(1.5, REAL32, "m/s", "auto-mode descent speed (PX4 default)", 0.5, 4.0),
    "MPC_ACC_HOR": ParamSpec(3.0, REAL32, "m/s^2", "auto-mode horizontal acceleration (PX4 default)", 2.0, 15.0),
    "MPC_LAND_ALT1": ParamSpec(10.0, REAL32, "m", "land: slow down below this height (PX4 default)", 0.0, 122.0),
    "MPC_LAND_ALT2": ParamSpec(5.0, REAL32, "m", "land: land speed below this height (PX4 default)", 0.0, 122.0),
    "MPC_TILTMAX_LND": ParamSpec(12.0, REAL32, "deg", "maximum tilt during takeoff and landing (PX4 default)", 0.0, 89.0),
    "MPC_YAWRAUTO_MAX": ParamSpec(45.0, REAL32, "deg/s", "auto-mode yaw rate limit (PX4 default)", 0.0, 360.0),
    "MPC_POS_MODE": ParamSpec(4, INT32, "", "position mode stick mapping (PX4 default 4); needs an RC", 0, 4),
    "MC_YAWRATE_MAX": ParamSpec(200.0, REAL32, "deg/s", "yaw rate limit (PX4 default)", 0.0, 1800.0),
    # --- the MAVLink module (PX4 SITL defaults) ---
    "MAV_HB_FORW_EN": ParamSpec(1, INT32, "", "forward HEARTBEATs between links (PX4 default 1)", 0, 1),
    "MAV_PROTO_VER": ParamSpec(0, INT32, "", "MAVLink protocol version: 0 default to 1, switch to 2 (PX4 default 0)", 0, 2),
    "MAV_0_FORWARD": ParamSpec(1, INT32, "", "forwarding on the first link (PX4 SITL starts both links with -f)", 0, 1),
    "MAV_1_FORWARD": ParamSpec(1, INT32, "", "forwarding on the second link (PX4 SITL starts both links with -f)", 0, 1),
    "SYS_HAS_MAG": ParamSpec(1, INT32, "", "magnetometers present (PX4 default 1)", 0, 4),
    "SYS_HAS_BARO": ParamSpec(1, INT32, "", "barometer present (PX4 default 1)", 0, 1),
    "SYS_HAS_GPS": ParamSpec(1, INT32, "", "GNSS receiver present (PX4 default 1)", 0, 1),
    "SYS_MC_EST_GROUP": ParamSpec(2, INT32, "", "estimator: 2 EKF2 (PX4 default 2)", 1, 3),
    "EKF2_HGT_REF": ParamSpec(1, INT32, "", "height reference: 1 GNSS (PX4 default 1)", 0, 3),
    "BAT1_N_CELLS": ParamSpec(4, INT32, "", "battery cells (PX4 SITL default 4)", 1, 16),
    "BAT1_V_CHARGED": ParamSpec(4.05, REAL32, "V", "full cell voltage (PX4 default)", 0.0, 5.0),
    "BAT1_V_EMPTY": ParamSpec(3.6, REAL32, "V", "empty cell voltage (PX4 default)", 0.0, 5.0),
    "CAL_ACC0_ID": ParamSpec(1310988, INT32, "", "accelerometer 0 calibration id (PX4 SITL's simulated IMU)", 0, 2**31 - 1),
    "CAL_GYRO0_ID": ParamSpec(1310988, INT32, "", "gyroscope 0 calibration id (PX4 SITL's simulated IMU)", 0, 2**31 - 1),
    "CAL_MAG0_ID": ParamSpec(197388, INT32, "", "magnetometer 0 calibration id (PX4 SITL's simulated mag)", 0, 2**31 - 1),
    "SENS_BOARD_ROT": ParamSpec(0, INT32, "", "board rotation (PX4 default 0)", 0, 40),
    "RC_MAP_THROTTLE": ParamSpec(0, INT32, "", "RC throttle channel, 0 none (PX4 default 0: no RC mapped)", 0, 18),
    "RC_MAP_ROLL": ParamSpec(0, INT32, "", "RC roll channel, 0 none (PX4 default 0)", 0, 18),
    "RC_MAP_PITCH": ParamSpec(0, INT32, "", "RC pitch channel, 0 none (PX4 default 0)", 0, 18),
    "RC_MAP_YAW": ParamSpec(0, INT32, "", "RC yaw channel, 0 none (PX4 default 0)", 0, 18),
    "RC_MAP_FLTMODE": ParamSpec(0, INT32, "", "RC flight mode channel, 0 none (PX4 default 0)", 0, 18),
    "MAV_SYS_ID": ParamSpec(1, INT32, "", "MAVLink system id (PX4 default 1)", 1, 250),
    "MAV_COMP_ID": ParamSpec(1, INT32, "", "MAVLink component id (PX4 default 1)", 1, 250),
    "MAV_TYPE": ParamSpec(2, INT32, "", "vehicle type: 2 quadrotor", 0, 40),
    "SYS_AUTOSTART": ParamSpec(4001, INT32, "", "airframe (4001 generic quadcopter in PX4 SITL)", 0, 9999999),
}


_INT_TYPES = (
    mavlink.MAV_PARAM_TYPE_INT32,
    mavlink.MAV_PARAM_TYPE_UINT32,
    mavlink.MAV_PARAM_TYPE_INT16,
    mavlink.MAV_PARAM_TYPE_UINT16,
    mavlink.MAV_PARAM_TYPE_INT8,
    mavlink.MAV_PARAM_TYPE_UINT8,
)


class ParamStore:
    """Current values; MAVLink-side get/set with PX4's INT32 byte packing."""

    def __init__(self, overrides: dict | None = None):
        self._values = {k: float(v.default) for k, v in PARAMS.items()}
        self._names = list(PARAMS)
        self.version = 0  # counts the values set: readers that cache derived values compare it
        for k, v in (overrides or {}).items():
            self.set(k, v)

    def __getitem__(self, name: str) -> float:
        return self._values[name]

    def names(self) -> list[str]:
        return list(self._names)

    def index(self, name: str) -> int:
        return self._names.index(name)

    def set(self, name: str, value: float) -> float:
        """Set a value (clamped to the documented range); returns what was set."""
        if name not in PARAMS:
            raise KeyError(f"unknown parameter {name!r}")
        spec = PARAMS[name]
        v = float(value)
        if not math.isfinite(v):
            raise ValueError(f"{name}: value must be finite, got {value!r}")
        v = min(max(v, spec.min), spec.max)
        if spec.type == INT32:
            v = float(int(round(v)))
        self._values[name] = v
        self.version += 1
        return v

    @staticmethod
    def from_wire_bytes(name: str, raw4: bytes, param_type: int) -> float:
        """The value from the field's four raw bytes: INT32 parameters are
        read as the integer they carry, without a float round trip (a
        denormal float flushes to zero where FTZ/DAZ is on, e.g. once any
        library built with -ffast-math is loaded)."""
        if PARAMS[name].type == INT32 and param_type in _INT_TYPES:
            return float(struct.unpack("<i", bytes(raw4))[0])
        return float(struct.unpack("<f", bytes(raw4))[0])
