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
