"""PX4 ULogs written by the tests themselves, in the topic layouts of PX4's
versions, of :func:`synthetic_flight.synthetic_flight` (a known residual).

The two real ULogs in this folder are one of today's layout (SITL, flying)
and one of v1.6's (a bench, never flying); a flight in the v1.9-v1.13
layout (``actuator_controls_0``, ``vehicle_attitude_setpoint.thrust_body``,
no hover-thrust estimator) or the pre-v1.9 one (``vehicle_attitude_setpoint
.thrust``) is written here from the published format (PX4's "ULog File
Format": a 16-byte header ``ULog 01 12 35``, version, start time; flag bits;
then definitions ``F`` format, ``I`` info, ``P`` parameter; ``A``
subscriptions; ``D`` data and ``P`` parameter changes in time order; each
message ``uint16 size, uint8 type, payload``, little-endian, packed).
"""
from __future__ import annotations

import struct

import numpy as np

from .synthetic_flight import Flight

_TYPES = {"uint64_t": "Q", "int64_t": "q", "uint32_t": "I", "int32_t": "i", "uint16_t": "H", "int16_t": "h",
          "uint8_t": "B", "int8_t": "b", "bool": "?", "float": "f", "double": "d"}


class ULogWriter:
    """The smallest ULog writer: topics with scalar and array fields, info,
    parameters (initial and changed), data in time order."""

    def __init__(self, start_us: int = 0):
        self.formats: dict[str, list[tuple[str, str, int]]] = {}
        self.info: list[tuple[str, str, bytes]] = []
        self.params: dict[str, float] = {}
        self.items: list[tuple[int, int, bytes]] = []  # (time, order, message)
        self.subs: list[tuple[int, str, int]] = []  # (msg id, topic, instance)
        self.start_us = start_us

    @staticmethod
    def _msg(kind: bytes, payload: bytes) -> bytes:
        return struct.pack("<HB", len(payload), kind[0]) + payload

    def topic(self, name: str, fields: list[tuple[str, str, int]], instance: int = 0) -> int:
        """Define topic ``name`` (fields: (type, name, array size or 0); the
        first is ``uint64_t timestamp``) and subscribe one instance; its id."""
        self.formats.setdefault(name, fields)
        msg_id = len(self.subs)
        self.subs.append((msg_id, name, instance))
        return msg_id

    def add_info(self, key: str, value) -> None:
        if isinstance(value, str):
            self.info.append((f"char[{len(value)}]", key, value.encode()))
        else:
            self.info.append(("uint32_t", key, struct.pack("<I", int(value))))

    def write(self, msg_id: int, t_us: int, values: dict) -> None:
        name = self.subs[msg_id][1]
        codes, vals = "<H", [msg_id]
        for typ, field, n in self.formats[name]:
            v = t_us if field == "timestamp" else values.get(field, 0)
            if n:
                codes += _TYPES[typ] * n
                vals += [x for x in np.broadcast_to(np.asarray(v, dtype=float), (n,))]
            else:
                codes += _TYPES[typ]
                vals.append(v)
        vals = [int(x) if c not in "fd?" else (bool(x) if c == "?" else float(x))
                for c, x in zip(codes[1:], vals)]
        self.items.append((t_us, len(self.items), self._msg(b"D", struct.pack(codes, *vals))))

    def change_param(self, t_us: int, name: str, value: float) -> None:
        key = f"float {name}".encode()
        self.items.append((t_us, len(self.items), self._msg(b"P", bytes([len(key)]) + key + struct.pack("<f", value))))

    def bytes(self) -> bytes:
        out = bytearray(b"ULog\x01\x12\x35\x01" + struct.pack("<Q", self.start_us))
        out += self._msg(b"B", bytes(16) + bytes(24))
        for typ, key, value in self.info:
            k = f"{typ} {key}".encode()
            out += self._msg(b"I", bytes([len(k)]) + k + value)
        for name, fields in self.formats.items():
            desc = ";".join(f"{t}[{n}] {f}" if n else f"{t} {f}" for t, f, n in fields) + ";"
            out += self._msg(b"F", f"{name}:{desc}".encode())
        for name, value in self.params.items():
            k = f"float {name}".encode()
            out += self._msg(b"P", bytes([len(k)]) + k + struct.pack("<f", value))
        for msg_id, name, inst in self.subs:
            out += self._msg(b"A", struct.pack("<BH", inst, msg_id) + name.encode())
        for _, _, m in sorted(self.items, key=lambda x: (x[0], x[1])):
            out += m
        return bytes(out)


_T = ("uint64_t", "timestamp", 0)


def px4_ulog(path, flight: Flight, *, layout: str = "v1.13", mpc_thr_hover: float | None = None,
             hover_change: tuple[float, float] | None = None, vtol_fw_instance: bool = False,
             nan_z: tuple[float, float] | None = None) -> None:
    """Write the flight as a PX4 of ``layout`` logs it:

    - "v1.13": ``actuator_controls_0`` (control[3]) at 100 Hz and
      ``vehicle_attitude_setpoint.thrust_body``, no ``vehicle_thrust_setpoint``
      nor ``hover_thrust_estimate``;
    - "v1.8": only ``vehicle_attitude_setpoint.thrust`` (a scalar);
    - "none": no thrust topic at all.

    Always ``vehicle_local_position`` (z, vz, z_valid, v_z_valid; 50 Hz),
    ``vehicle_attitude`` (q, 100 Hz), ``sensor_combined`` (accelerometer,
    200 Hz), ``vehicle_land_detected``, ``vehicle_status``, the parameter
    ``MPC_THR_HOVER`` (``mpc_thr_hover``, default the flight's hover thrust),
    optionally changed at ``hover_change = (time s, value)``.
    ``vtol_fw_instance``: a second ``vehicle_attitude_setpoint`` instance
    (a VTOL's fixed-wing one) with another thrust. ``nan_z``: z is NaN over
    that time span (s).
    """
    w = ULogWriter()
    w.add_info("sys_name", "PX4")
    w.add_info("ver_hw", "PX4_FMU_V5")
    w.add_info("ver_sw", "9b3a1c2d4e5f60718293a4b5c6d7e8f901234567")
    w.add_info("ver_sw_release", {"v1.13": 0x010D03FF, "v1.8": 0x010802FF}.get(layout, 0x010C00FF))
    w.params["MPC_THR_HOVER"] = flight.hover if mpc_thr_hover is None else mpc_thr_hover
    w.params["MPC_USE_HTE"] = 0.0
    lp = w.topic("vehicle_local_position", [_T, ("float", "z", 0), ("float", "vz", 0), ("bool", "z_valid", 0),
                                            ("bool", "v_z_valid", 0), ("float", "dist_bottom", 0),
                                            ("bool", "dist_bottom_valid", 0)])
    att = w.topic("vehicle_attitude", [_T, ("float", "q", 4)])
    sc = w.topic("sensor_combined", [_T, ("float", "gyro_rad", 3), ("float", "accelerometer_m_s2", 3),
                                     ("int32_t", "accelerometer_timestamp_relative", 0)])
    ld = w.topic("vehicle_land_detected", [_T, ("bool", "landed", 0), ("bool", "maybe_landed", 0),
                                           ("bool", "ground_contact", 0)])
    vs = w.topic("vehicle_status", [_T, ("uint8_t", "arming_state", 0), ("uint8_t", "nav_state", 0)])
    sp_fields = [_T, ("float", "q_d", 4)] + ([("float", "thrust_body", 3)] if layout == "v1.13" else
                                              [("float", "thrust", 0)])
    sp = w.topic("vehicle_attitude_setpoint", sp_fields) if layout != "none" else None
    sp_fw = w.topic("vehicle_attitude_setpoint", sp_fields, instance=1) if vtol_fw_instance and sp is not None else None
    ac = w.topic("actuator_controls_0", [_T, ("uint64_t", "timestamp_sample", 0), ("float", "control", 8)]) \
        if layout == "v1.13" else None
    last_landed = None
    for k, tk in enumerate(flight.t_s):
        us = int(round(tk * 1e6))
        if k % 4 == 0:  # 100 Hz
            w.write(att, us, {"q": flight.q_ned_frd[k]})
            thr = float(flight.throttle[k])
            if ac is not None:
                w.write(ac, us, {"timestamp_sample": us, "control": [0, 0, 0, thr, 0, 0, 0, 0]})
            if sp is not None:
                vals = {"q_d": flight.q_ned_frd[k], "thrust_body": [0.0, 0.0, -thr], "thrust": thr}
                w.write(sp, us, vals)
                if sp_fw is not None:
                    w.write(sp_fw, us, {"q_d": flight.q_ned_frd[k], "thrust_body": [0.3, 0.0, 0.0], "thrust": 0.3})
        if k % 2 == 0:  # 200 Hz
            w.write(sc, us, {"accelerometer_m_s2": flight.specific_force_frd[k], "accelerometer_timestamp_relative": 0})
        if k % 8 == 0:  # 50 Hz
            z = float(flight.z_up_m[k])
            if nan_z is not None and nan_z[0] <= tk <= nan_z[1]:
                z = float("nan")
            w.write(lp, us, {"z": -z, "vz": -float(flight.vz_up_m_s[k]), "z_valid": True, "v_z_valid": True,
                             "dist_bottom": z + 0.1, "dist_bottom_valid": False})
        landed = int(flight.landed_state[k] == 1)
        if k % 80 == 0 or landed != last_landed:  # 5 Hz and on a change
            maybe = landed or flight.maybe_landed_s <= tk < flight.landed_s
            w.write(ld, us, {"landed": landed, "maybe_landed": maybe, "ground_contact": landed})
            w.write(vs, us, {"arming_state": 2 if flight.armed[k] else 1, "nav_state": 2})
            last_landed = landed
    if hover_change is not None:
        w.change_param(int(hover_change[0] * 1e6), "MPC_THR_HOVER", hover_change[1])
    with open(path, "wb") as fh:
        fh.write(w.bytes())
