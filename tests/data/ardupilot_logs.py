"""ArduPilot logs written by the tests themselves: DataFlash and MAVLink.

No real ArduCopter log with a licence that lets it into this BSD-3
repository was found among public repositories (ArduPilot's own are GPL-3;
erlerobot/logs carries no licence), so the tests write one, from the
published format description: ArduPilot's ``libraries/AP_Logger/LogStructure.h``
("Format characters in the format string for binary log messages") and the
wiki's "Log file format". A binary log is a sequence of messages, each
``0xA3 0x95 <type id> <payload>``; type 128 is ``FMT`` (Type B, Length B,
Name n, Format N, Columns Z; Length counts the 3 header bytes), which
defines every other type before its first use. The text form (``.log``, as
``mavlogdump --format text`` and Mission Planner write it) is one line per
message: ``NAME, value, value, ...``, ``FMT`` lines first, values in
physical units.

The message layouts are ArduCopter 4.x's (``ArduCopter/Log.cpp``,
``AP_Logger/LogStructure.h``, ``AP_NavEKF3/LogStructure.h``); the flight
in them is :func:`synthetic_flight.synthetic_flight`, whose residual force
is known, so a test can check what a retrain reconstructs against the truth.
"""
from __future__ import annotations

import math
import struct
from dataclasses import dataclass, field

import numpy as np

from .synthetic_flight import Flight

HEAD = b"\xa3\x95"
FMT_TYPE = 128
# format character -> (struct code, scale applied when writing the binary integer)
CHARS = {"b": ("b", 1), "B": ("B", 1), "h": ("h", 1), "H": ("H", 1), "i": ("i", 1), "I": ("I", 1),
         "f": ("f", 1), "d": ("d", 1), "n": ("4s", 1), "N": ("16s", 1), "Z": ("64s", 1),
         "c": ("h", 100), "C": ("H", 100), "e": ("i", 100), "E": ("I", 100), "L": ("i", 1e7),
         "M": ("B", 1), "q": ("q", 1), "Q": ("Q", 1)}

# ArduCopter 4.x's layouts
FORMATS = {
    "PARM": ("QNff", "TimeUS,Name,Value,Default"),
    "MSG": ("QZ", "TimeUS,Message"),
    "EV": ("QB", "TimeUS,Id"),
    "CTUN": ("Qffffffefffhh", "TimeUS,ThI,ABst,ThO,ThH,DAlt,Alt,BAlt,DSAlt,SAlt,TAlt,DCRt,CRt"),
    "ATT": ("QccccCCCC", "TimeUS,DesRoll,Roll,DesPitch,Pitch,DesYaw,Yaw,ErrRP,ErrYaw"),
    "IMU": ("QBffffffIIfBBHH", "TimeUS,I,GyrX,GyrY,GyrZ,AccX,AccY,AccZ,EG,EA,T,GH,AH,GHz,AHz"),
    "XKF1": ("QBccCfffffffccce", "TimeUS,C,Roll,Pitch,Yaw,VN,VE,VD,dPD,PN,PE,PD,GX,GY,GZ,OH"),
    "RCOU": ("QHHHHHHHHHHHHHH", "TimeUS," + ",".join(f"C{i}" for i in range(1, 15))),
    "RFND": ("QBCBB", "TimeUS,Instance,Dist,Stat,Orient"),
    # the EKF's variances and status (AP_NavEKF3/LogStructure.h, AP_NavEKF2/LogStructure.h)
    "XKF4": ("QBHHHHHfffHBIHb", "TimeUS,C,SV,SP,SH,SM,SVT,errRP,OFN,OFE,FS,TS,SS,GPS,PI"),
    "NKF4": ("QBcccccfffHBIHb", "TimeUS,C,SV,SP,SH,SM,SVT,errRP,OFN,OFE,FS,TS,SS,GPS,PI"),
}
# nav_filter_status (AP_NavEKF/AP_Nav_Common.h): attitude, horiz_vel, vert_vel (bit 2),
# horiz_pos_rel, horiz_pos_abs, vert_pos (bit 5), using_gps (bit 13), gps_quality_good (bit 15)
SS_GOOD = 0b1010_0000_0011_1111
SS_VERT_VEL, SS_VERT_POS = 1 << 2, 1 << 5


def _payload(fmt: str, values: list) -> bytes:
    codes, out = "<", []
    for ch, v in zip(fmt, values):
        code, scale = CHARS[ch]
        codes += code
        if code.endswith("s"):
            out.append(v.encode() if isinstance(v, str) else v)
        elif code in "fd":
            out.append(float(v))
        else:
            out.append(int(round(v * scale)))
    return struct.pack(codes, *out)


@dataclass
class DataFlashLog:
    """Messages (name, fields) in the order written; serialised as binary or text."""

    messages: list = field(default_factory=list)

    def add(self, name: str, **fields) -> None:
        self.messages.append((name, fields))

    def binary(self) -> bytes:
        ids, out = {}, bytearray()
        fmt_fmt = "BBnNZ"
        for name, fields in self.messages:
            if name not in ids:
                ids[name] = 129 + len(ids) if len(ids) < 100 else None
                fmt, cols = FORMATS[name]
                length = 3 + struct.calcsize("<" + "".join(CHARS[c][0] for c in fmt))
                out += HEAD + bytes([FMT_TYPE]) + _payload(fmt_fmt, [ids[name], length, name, fmt, cols])
            fmt, cols = FORMATS[name]
            out += HEAD + bytes([ids[name]]) + _payload(fmt, [fields.get(c, 0) for c in cols.split(",")])
        return bytes(HEAD + bytes([FMT_TYPE]) + _payload(fmt_fmt, [FMT_TYPE, 89, "FMT", fmt_fmt,
                                                                    "Type,Length,Name,Format,Columns"]) + out)

    def text(self) -> str:
        ids, lines = {}, ["FMT, 128, 89, FMT, BBnNZ, Type,Length,Name,Format,Columns"]
        for name, fields in self.messages:
            fmt, cols = FORMATS[name]
            if name not in ids:
                ids[name] = 129 + len(ids)
                length = 3 + struct.calcsize("<" + "".join(CHARS[c][0] for c in fmt))
                lines.append(f"FMT, {ids[name]}, {length}, {name}, {fmt}, {cols}")
            vals = []
            for ch, c in zip(fmt, cols.split(",")):
                v = fields.get(c, 0)
                vals.append(str(v) if isinstance(v, str) else repr(float(v)) if CHARS[ch][0] in "fd" or
                            CHARS[ch][1] != 1 else str(int(round(v))))
            lines.append(", ".join([name] + vals))
        return "\n".join(lines) + "\n"


def dataflash_log(flight: Flight, *, param_hover: float = 0.42, thrust_from: str = "ctun",
                  curve=(0.65, 0.15, 0.95, 1000.0, 2000.0), nan_thrust: tuple[float, float] | None = None,
                  rangefinder: bool = False, ekf_status: str | None = None,
                  status_lost: dict | None = None, status_gap: tuple[float, float] | None = None,
                  primary: int = 0) -> DataFlashLog:
    """The flight as ArduCopter 4.5 logs it: MSG, PARM, EV (armed, not
    landed, maybe landed, landed, disarmed), IMU at 50 Hz (two instances,
    the second biased), ATT and XKF1 (two cores, the second offset) at 50 Hz,
    and at 50 Hz either CTUN (``thrust_from="ctun"``: ThO, ThH learned at the
    flight's hover thrust) or the motors' PWMs RCOU through the thrust curve
    ``curve`` (expo, spin min, spin max, PWM min, max), no CTUN, or
    (``"none"``) neither. The parameter MOT_THST_HOVER is ``param_hover``;
    ``nan_thrust``: ThO is NaN over that span (s). ``rangefinder``: RFND
    facing down, 0.1 m above the ground when landed, at 50 Hz.

    ``ekf_status``: the EKF's status ``"XKF4"`` (EKF3) or ``"NKF4"`` (EKF2)
    with XKF1, both cores, ``SS`` = ``SS_GOOD`` and ``PI`` = ``primary``;
    ``status_lost``: {(core, t0, t1): bits cleared from SS over that span (s)};
    ``status_gap``: no status message over that span (s)."""
    expo, smin, smax, pmin, pmax = curve
    log = DataFlashLog()
    log.add("MSG", TimeUS=1000, Message="ArduCopter V4.5.7 (2a3dc4b7)")
    log.add("MSG", TimeUS=1100, Message="Frame: QUAD/X")
    params = {"MOT_THST_HOVER": param_hover, "MOT_HOVER_LEARN": 2, "MOT_THST_EXPO": expo, "MOT_SPIN_MIN": smin,
              "MOT_SPIN_MAX": smax, "MOT_PWM_MIN": pmin, "MOT_PWM_MAX": pmax, "SERVO1_FUNCTION": 33,
              "SERVO2_FUNCTION": 34, "SERVO3_FUNCTION": 35, "SERVO4_FUNCTION": 36, "SERVO9_FUNCTION": 0}
    for k, v in params.items():
        log.add("PARM", TimeUS=1200, Name=k, Value=v, Default=v)
    events = [(flight.arm_s, 10)]
    if flight.airborne.any():
        events += [(flight.takeoff_s, 28), (flight.maybe_landed_s, 17), (flight.landed_s, 18)]
    events += [(flight.disarm_s, 11)]
    ev_i = 0
    deg = np.degrees
    for k, tk in enumerate(flight.t_s):
        us = int(round(tk * 1e6))
        while ev_i < len(events) and events[ev_i][0] <= tk:
            log.add("EV", TimeUS=us, Id=events[ev_i][1])
            ev_i += 1
        if k % 8 == 0:  # 50 Hz
            f = flight.specific_force_frd[k]
            for inst, bias in ((0, 0.0), (1, 0.3)):
                log.add("IMU", TimeUS=us, I=inst, AccX=f[0] + bias, AccY=f[1], AccZ=f[2], T=35.0)
        if k % 8:
            continue
        r, p, y = deg(flight.roll_rad[k]), deg(flight.pitch_rad[k]), deg(flight.yaw_rad[k]) % 360
        log.add("ATT", TimeUS=us, DesRoll=r, Roll=r, DesPitch=p, Pitch=p, DesYaw=y, Yaw=y)
        for core, off in ((0, 0.0), (1, 0.5)):
            log.add("XKF1", TimeUS=us, C=core, Roll=r, Pitch=p, Yaw=y, VD=-flight.vz_up_m_s[k] + off,
                    PD=-flight.z_up_m[k] + off)
        if ekf_status and not (status_gap and status_gap[0] <= tk <= status_gap[1]):
            for core in (0, 1):
                ss = SS_GOOD
                for (c, a, b), bits in (status_lost or {}).items():
                    if c == core and a <= tk <= b:
                        ss &= ~bits
                log.add(ekf_status, TimeUS=us, C=core, SS=ss, PI=primary)
        if rangefinder:
            log.add("RFND", TimeUS=us, Instance=0, Dist=flight.z_up_m[k] + 0.1, Stat=4, Orient=25)
        tho = float(flight.throttle[k])
        if nan_thrust is not None and nan_thrust[0] <= tk <= nan_thrust[1]:
            tho = float("nan")
        if thrust_from == "ctun":
            log.add("CTUN", TimeUS=us, ThI=tho, ThO=tho, ThH=flight.hover, Alt=flight.z_up_m[k],
                    CRt=flight.vz_up_m_s[k] * 100)
        elif thrust_from == "rcou":
            log.add("RCOU", TimeUS=us, **{f"C{c}": pwm for c, pwm in zip((1, 2, 3, 4), [motor_pwm(
                tho, flight.armed[k], curve)] * 4)}, C5=1500, C9=1200)
    return log


def motor_pwm(thrust: float, armed: bool, curve) -> float:
    """ArduCopter's thrust_to_actuator then output_to_pwm (lift_max 1):
    the PWM a motor gets for a thrust demand (AP_Motors_Thrust_Linearization.cpp)."""
    expo, smin, smax, pmin, pmax = curve
    if not armed:
        return pmin
    thrust = min(max(thrust, 0.0), 1.0)
    r = ((expo - 1) + math.sqrt((1 - expo) ** 2 + 4 * expo * thrust)) / (2 * expo) if expo else thrust
    return pmin + (pmax - pmin) * (smin + (smax - smin) * r)


def ardupilot_tlog(path, flight: Flight, *, rate_hz=25.0, with_vfr_hud=True, with_servo=True, hover_param=True,
                   curve=(0.65, 0.15, 0.95, 1000.0, 2000.0), distance_sensor=False, ekf_status=False,
                   status_lost: tuple[float, float] | None = None) -> None:
    """The flight as a ground station records an ArduCopter's telemetry:
    HEARTBEAT (autopilot ArduPilot), PARAM_VALUE (MOT_THST_HOVER at the
    flight's hover thrust, the thrust curve, the motors' SERVOn_FUNCTION),
    ATTITUDE and LOCAL_POSITION_NED at ``rate_hz``, VFR_HUD at half that
    (throttle in whole percent, truncated as ArduCopter sends it),
    SERVO_OUTPUT_RAW (the motors' PWM through the thrust curve) and
    EXTENDED_SYS_STATE at 5 Hz, optionally DISTANCE_SENSOR (facing down,
    0.1 m when landed), each frame behind its 8-byte wall-clock stamp (a .tlog).
    ``ekf_status``: EKF_STATUS_REPORT at 5 Hz (flags ``SS_GOOD``, less
    EKF_VELOCITY_VERT over the span ``status_lost``, s)."""
    import os

    os.environ.setdefault("MAVLINK20", "1")
    from pymavlink.dialects.v20 import ardupilotmega as mav2  # common and EKF_STATUS_REPORT

    expo, smin, smax, pmin, pmax = curve
    params = {"MOT_THST_EXPO": expo, "MOT_SPIN_MIN": smin, "MOT_SPIN_MAX": smax, "MOT_PWM_MIN": pmin,
              "MOT_PWM_MAX": pmax, "SERVO1_FUNCTION": 33, "SERVO2_FUNCTION": 34, "SERVO3_FUNCTION": 35,
              "SERVO4_FUNCTION": 36}
    if hover_param:
        params["MOT_THST_HOVER"] = flight.hover
    with open(path, "wb") as fh:
        mav = mav2.MAVLink(fh, srcSystem=1, srcComponent=1)
        gcs = mav2.MAVLink(fh, srcSystem=255, srcComponent=190)

        def put(link, msg, t_s):
            fh.write(struct.pack(">Q", int(1.7e15 + t_s * 1e6)) + msg.pack(link))

        step = int(round(1.0 / rate_hz / 0.0025))
        for k in range(0, len(flight.t_s), step):
            tk = float(flight.t_s[k])
            ms = int(round(tk * 1000))
            if k % (step * 25) == 0:  # 1 Hz
                put(mav, mav.heartbeat_encode(2, 3, 128 if flight.armed[k] else 0, 5, 4), tk)
                put(gcs, gcs.heartbeat_encode(6, 8, 0, 0, 4), tk)
            put(mav, mav.attitude_encode(ms, flight.roll_rad[k], flight.pitch_rad[k], flight.yaw_rad[k], 0, 0, 0), tk)
            put(mav, mav.local_position_ned_encode(ms, 0.0, 0.0, -flight.z_up_m[k], 0.0, 0.0, -flight.vz_up_m_s[k]),
                tk)
            if k == 0:  # the parameters, as a ground station fetches them on connecting
                for name, v in params.items():
                    put(mav, mav.param_value_encode(name.encode(), float(v), 9, len(params), 0), tk)
            if with_vfr_hud and k % (step * 2) == 0:  # no vehicle time in it
                put(mav, mav.vfr_hud_encode(0.0, 0.0, 0, int(flight.throttle[k] * 100), flight.z_up_m[k],
                                            flight.vz_up_m_s[k]), tk)
            if with_servo:
                pwm = int(round(motor_pwm(float(flight.throttle[k]), bool(flight.armed[k]), curve)))
                put(mav, mav.servo_output_raw_encode(int(tk * 1e6) % 2 ** 32, 0, pwm, pwm, pwm, pwm, 1500, 0, 0, 0),
                    tk)
            if k % (step * 5) == 0:  # 5 Hz
                put(mav, mav.extended_sys_state_encode(0, int(flight.landed_state[k])), tk)
            if ekf_status and k % (step * 5) == 0:  # no vehicle time in it
                lost = status_lost is not None and status_lost[0] <= tk <= status_lost[1]
                put(mav, mav.ekf_status_report_encode(SS_GOOD & ~SS_VERT_VEL if lost else SS_GOOD,
                                                      0.1, 0.1, 0.1, 0.1, 0.0), tk)
            if distance_sensor:
                cm = int(round((flight.z_up_m[k] + 0.1) * 100))
                put(mav, mav.distance_sensor_encode(ms, 5, 4000, cm, 0, 0, 25, 0), tk)
