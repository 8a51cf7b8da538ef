"""flowsim's PX4 face: the MAVLink protocol a real PX4 speaks, over UDP.

Commands (every one acknowledged, UNSUPPORTED where PX4 would not do it),
the parameter protocol, mission-protocol stubs that say "no mission",
SET_MESSAGE_INTERVAL / REQUEST_MESSAGE, offboard setpoints with PX4's
SET_POSITION_TARGET_LOCAL_NED semantics, and the telemetry streams of each
link. Frames are converted to ENU here and only here.

Hostile input is answered as PX4 answers it, never with a traceback: a
command parameter that is NaN, infinite or out of its range gets
MAV_RESULT_DENIED; HEARTBEAT's rate cannot be changed (PX4
mavlink_receiver.cpp ``set_message_interval`` refuses it); stream intervals
are clamped to what the 100 Hz control loop produces; a setpoint cannot
claim to answer a tick that has not happened (lockstep). Anything that still
goes wrong handling one message is one rate-limited warning line.
"""
from __future__ import annotations

import logging
import math
import struct
import time
from dataclasses import dataclass

import numpy as np
from pymavlink.dialects.v20 import common as mavlink
from pymavlink.generator.mavcrc import x25crc

from ..autopilot.commander import Mode, Result
from ..autopilot.params import INT32, PARAMS
from ..autopilot.position_control import Setpoint
from ..sim import Simulation, Snapshot
from flightcore import frames

from . import streams
from .link import Throttled, UdpLink

log = logging.getLogger("flowsim.px4")

M = mavlink
FORCE_ARM_MAGIC = 21196

# Wall time one poll may spend reading and handling input, and the datagrams
# read from a link at a time within it: under a flood the control tick still
# comes every 10 ms.
POLL_BUDGET_S = 0.003
POLL_CHUNK_DATAGRAMS = 16

# NAV_TAKEOFF: a take-off altitude further than this above home is refused
# (PX4 would bound it by its geofence, GF_MAX_VER_DIST; flowsim's scenes are metres tall)
MAX_TAKEOFF_ALT_M = 1000.0


def whole(x: float, lo: int, hi: int) -> int | None:
    """A float command parameter that encodes an integer, rounded as PX4's
    Commander rounds it (lroundf), or None when it is NaN, infinite or outside
    [lo, hi] (the caller answers MAV_RESULT_DENIED)."""
    if not math.isfinite(x):
        return None
    r = math.floor(x + 0.5) if x >= 0 else -math.floor(-x + 0.5)
    return int(r) if lo <= r <= hi else None

# SET_POSITION_TARGET_LOCAL_NED type_mask bits
_POS_BITS = (M.POSITION_TARGET_TYPEMASK_X_IGNORE, M.POSITION_TARGET_TYPEMASK_Y_IGNORE, M.POSITION_TARGET_TYPEMASK_Z_IGNORE)
_VEL_BITS = (M.POSITION_TARGET_TYPEMASK_VX_IGNORE, M.POSITION_TARGET_TYPEMASK_VY_IGNORE, M.POSITION_TARGET_TYPEMASK_VZ_IGNORE)
_ACC_BITS = (M.POSITION_TARGET_TYPEMASK_AX_IGNORE, M.POSITION_TARGET_TYPEMASK_AY_IGNORE, M.POSITION_TARGET_TYPEMASK_AZ_IGNORE)
_FORCE_BIT = M.POSITION_TARGET_TYPEMASK_FORCE_SET
_YAW_BIT = M.POSITION_TARGET_TYPEMASK_YAW_IGNORE
_YAWRATE_BIT = M.POSITION_TARGET_TYPEMASK_YAW_RATE_IGNORE


@dataclass
class FaceStats:
    setpoints_accepted: int = 0
    setpoints_dropped: int = 0
    commands: int = 0
    commands_unsupported: int = 0
    commands_denied: int = 0
    foreign_target: int = 0


def parse_setpoint(msg, sim: Simulation, home_enu_m: np.ndarray) -> tuple[Setpoint | None, str]:
    """PX4's reading of SET_POSITION_TARGET_LOCAL_NED, in ENU.

    Returns (setpoint, "") or (None, why it was dropped).
    """
    frame = msg.coordinate_frame
    if frame not in (M.MAV_FRAME_LOCAL_NED, M.MAV_FRAME_BODY_NED):
        return None, f"frame {frame} not accepted (only LOCAL_NED 1 and BODY_NED 8)"
    mask = msg.type_mask
    acc_set = any(not (mask & b) for b in _ACC_BITS)
    if acc_set and mask & _FORCE_BIT:
        return None, "FORCE bit with acceleration: PX4 drops the whole message"

    def vec(values, bits):
        return np.array([v if not (mask & b) else math.nan for v, b in zip(values, bits)], dtype=float)

    p_ned = vec((msg.x, msg.y, msg.z), _POS_BITS)
    v_ned = vec((msg.vx, msg.vy, msg.vz), _VEL_BITS)
    a_ned = vec((msg.afx, msg.afy, msg.afz), _ACC_BITS)
    for name, arr in (("position", p_ned), ("velocity", v_ned), ("acceleration", a_ned)):
        if np.any(np.isinf(arr)):
            return None, f"infinite {name}"
    yaw_ned = msg.yaw if not (mask & _YAW_BIT) and math.isfinite(msg.yaw) else math.nan
    yawrate_ned = msg.yaw_rate if not (mask & _YAWRATE_BIT) and math.isfinite(msg.yaw_rate) else math.nan
    if frame == M.MAV_FRAME_BODY_NED:
        # vectors given in the heading-aligned frame; position relative to the vehicle
        psi = frames.yaw_enu_to_ned(sim.yaw_enu_rad)
        c, s = math.cos(psi), math.sin(psi)
        Rz = np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])
        cur_ned = frames.enu_to_ned(sim.pos_enu_m - home_enu_m)
        p_ned = Rz @ np.nan_to_num(p_ned, nan=0.0) + cur_ned if np.any(np.isfinite(p_ned)) else p_ned
        v_ned = np.where(np.isfinite(v_ned), Rz @ np.nan_to_num(v_ned), np.nan)
        a_ned = np.where(np.isfinite(a_ned), Rz @ np.nan_to_num(a_ned), np.nan)
        if math.isfinite(yaw_ned):
            yaw_ned += psi
    sp = Setpoint(
        pos_enu_m=frames.ned_to_enu(p_ned) + home_enu_m,
        vel_enu_m_s=frames.ned_to_enu(v_ned),
        acc_enu_m_s2=frames.ned_to_enu(a_ned),
        yaw_rad=frames.yaw_ned_to_enu(yaw_ned) if math.isfinite(yaw_ned) else math.nan,
        yawrate_rad_s=-yawrate_ned if math.isfinite(yawrate_ned) else math.nan,
    )
    return sp, ""


class Px4Face:
    """All links of one emulated PX4 and the protocol logic behind them."""

    def __init__(self, sim: Simulation, links: list[UdpLink], sysid: int = 1, compid: int = 1):
        self.sim = sim
        self.links = links
        self.sysid = sysid
        self.compid = compid
        self.schedules = {id(l): streams.StreamSchedule(l.mode) for l in links}
        self.stats = FaceStats()
        self.home_enu_m = sim.commander.home_enu_m.copy()
        self.last_snapshot: Snapshot | None = None
        # lockstep: the vehicle time (ms) a setpoint's time_boot_ms echoed last
        self.last_setpoint_time_ms = -1
        self._pending_once: list[tuple[UdpLink, str]] = []
        self._error_log = Throttled(log)
        self._denied_log = Throttled(log)
        self._setup_signing_log = Throttled(log)

    # ----- inbound -----
    def poll(self, budget_s: float = POLL_BUDGET_S) -> int:
        """Read and handle what is waiting on every link, for at most about
        ``budget_s`` of wall clock; returns the messages handled. The budget
        keeps a flood from holding the 100 Hz loop: once it is spent no further
        chunk is read, and what is not read stays in the socket's buffer (the
        kernel drops what overflows it). A message already parsed is always
        handled: dropping one (a lockstep setpoint, on a machine that
        preempted the poll for a few ms) stalled the lockstep for its 1 s
        timeout and then let the clock run free."""
        deadline = time.monotonic() + budget_s
        n = 0
        busy = list(self.links)
        while busy:
            for link in list(busy):
                msgs = link.receive(POLL_CHUNK_DATAGRAMS)
                if not link.more_waiting:
                    busy.remove(link)
                for msg in msgs:
                    n += 1
                    try:
                        self.handle(link, msg)
                    except Exception as exc:  # a protocol bug must not take the vehicle down
                        self._error_log.warning("error handling %s from %s (dropped): %s: %s",
                                                msg.get_type(), link.name, type(exc).__name__, exc)
            if time.monotonic() > deadline:
                break
        return n

    def _for_us(self, msg) -> bool:
        ts = getattr(msg, "target_system", 0)
        tc = getattr(msg, "target_component", 0)
        ok = ts in (0, self.sysid) and tc in (0, self.compid)
        if not ok:
            self.stats.foreign_target += 1
        return ok

    def handle(self, link: UdpLink, msg) -> None:
        t = msg.get_type()
        sim = self.sim
        if t == "SET_POSITION_TARGET_LOCAL_NED":
            if not self._for_us(msg):
                return
            sp, why = parse_setpoint(msg, sim, self.home_enu_m)
            if sp is None:
                self.stats.setpoints_dropped += 1
                if self.stats.setpoints_dropped <= 5:
                    log.warning("setpoint dropped: %s", why)
                return
            self.stats.setpoints_accepted += 1
            sim.commander.on_setpoint(sim.t_s, sp)
            # lockstep: an echo counts only for a tick already published (a
            # time_boot_ms from the future would release every tick to come)
            published_ms = int(round(self.last_snapshot.t_s * 1000)) if self.last_snapshot is not None else -1
            if msg.time_boot_ms <= published_ms:
                self.last_setpoint_time_ms = max(self.last_setpoint_time_ms, int(msg.time_boot_ms))
        elif t == "COMMAND_LONG":
            if self._for_us(msg):
                self._command(link, msg, msg.command, [msg.param1, msg.param2, msg.param3, msg.param4, msg.param5, msg.param6, msg.param7])
        elif t == "COMMAND_INT":
            if self._for_us(msg):
                self._command(link, msg, msg.command, [msg.param1, msg.param2, msg.param3, msg.param4, msg.x, msg.y, msg.z])
        elif t == "PARAM_REQUEST_LIST":
            if self._for_us(msg):
                for i, name in enumerate(sim.params.names()):
                    self._send_param(link, name, i)
        elif t == "PARAM_REQUEST_READ":
            if self._for_us(msg):
                names = sim.params.names()
                name = msg.param_id if msg.param_index < 0 else (names[msg.param_index] if msg.param_index < len(names) else None)
                if name in PARAMS:
                    self._send_param(link, name)
        elif t == "PARAM_SET":
            if self._for_us(msg) and msg.param_id in PARAMS:
                try:
                    buf = msg.get_msgbuf()
                    hdr = 10 if buf[0] == 0xFD else 6  # MAVLink 2 / 1 header; param_value leads the payload
                    value = sim.params.from_wire_bytes(msg.param_id, buf[hdr:hdr + 4], msg.param_type)
                    sim.params.set(msg.param_id, value)
                except ValueError as exc:
                    log.warning("PARAM_SET %s refused: %s", msg.param_id, exc)
                self._send_param(link, msg.param_id)
        elif t == "MISSION_REQUEST_LIST":
            if self._for_us(msg):
                link.send(M.MAVLink_mission_count_message(msg.get_srcSystem(), msg.get_srcComponent(), 0, msg.mission_type))
        elif t == "MISSION_CLEAR_ALL":
            if self._for_us(msg):
                link.send(M.MAVLink_mission_ack_message(msg.get_srcSystem(), msg.get_srcComponent(), M.MAV_MISSION_ACCEPTED, msg.mission_type))
        elif t == "PING":
            if msg.target_system == 0 and msg.target_component == 0:
                link.send(M.MAVLink_ping_message(msg.time_usec, msg.seq, msg.get_srcSystem(), msg.get_srcComponent()))
        elif t == "TIMESYNC":
            if msg.tc1 == 0:
                link.send(M.MAVLink_timesync_message(int(sim.t_s * 1e9), msg.ts1))
        elif t == "FILE_TRANSFER_PROTOCOL":
            # no MAVFTP here: NAK "unknown command" so clients fall back at once
            if msg.target_system in (0, self.sysid):
                req = bytes(msg.payload)
                seq = (int.from_bytes(req[0:2], "little") + 1) & 0xFFFF
                payload = bytearray(251)
                payload[0:2] = seq.to_bytes(2, "little")
                payload[2] = req[2]
                payload[3] = 129  # NAK
                payload[4] = 1
                payload[5] = req[3]
                payload[12] = 9  # kErrUnknownCommand
                link.send(M.MAVLink_file_transfer_protocol_message(0, msg.get_srcSystem(), msg.get_srcComponent(), list(payload)))
        elif t == "SETUP_SIGNING":
            if self._for_us(msg):
                self._setup_signing(link, msg)
        # HEARTBEAT, REQUEST_DATA_STREAM, RC_CHANNELS_OVERRIDE...: nothing to do

    def _setup_signing(self, link: UdpLink, msg) -> None:
        """SETUP_SIGNING as PX4 (mavlink_sign_control.cpp check_for_signing)
        takes it, when flowsim was started with --allow-setup-signing; with a
        key already on, only a frame signed with it gets this far (the parser
        refused the others). No answer is sent: PX4 sends none."""
        signing = link.signing
        if signing is None or not signing.allow_setup:
            self._setup_signing_log.warning(
                "%s: SETUP_SIGNING ignored: start flowsim with --allow-setup-signing to accept a key "
                "from a link, or give it one with --signing-key", link.name)
            return
        key = bytes(msg.secret_key)
        if len(key) != 32:
            key = key.ljust(32, b"\0")[:32]
        blank = not any(key) and msg.initial_timestamp == 0
        if blank:
            if signing.active:
                signing.set_key(None)
                log.warning("%s: MAVLink signing turned off by a signed SETUP_SIGNING from system %d",
                            link.name, msg.get_srcSystem())
            return
        signing.set_key(key, msg.initial_timestamp)
        log.warning("%s: MAVLink signing key set by SETUP_SIGNING from system %d: every link now signs and "
                    "refuses unsigned frames", link.name, msg.get_srcSystem())

    def _send_param(self, link: UdpLink, name: str, index: int | None = None) -> None:
        p = self.sim.params
        spec = PARAMS[name]
        msg = M.MAVLink_param_value_message(
            name.encode(), 0.0 if spec.type == INT32 else p[name], spec.type, len(p.names()),
            p.index(name) if index is None else index,
        )
        if spec.type != INT32:
            link.send(msg)
            return
        # PX4 sends an INT32 as its four bytes in the float field. Written as
        # bytes, not through a float: small integers are denormal floats, which
        # a process with FTZ/DAZ on (any -ffast-math library loaded, e.g. the
        # LBM's kernels) would flush to zero.
        buf = bytearray(msg.pack(link.mav))
        hdr = 10 if buf[0] == 0xFD else 6
        buf[hdr:hdr + 4] = struct.pack("<i", int(p[name]))
        crc = x25crc(bytes(buf[1:-2]))
        crc.accumulate(bytes([M.MAVLink_param_value_message.crc_extra]))
        buf[-2:] = struct.pack("<H", crc.crc)
        link.send_raw(bytes(buf))

    def _ack(self, link: UdpLink, msg, command: int, result: int) -> None:
        link.send(M.MAVLink_command_ack_message(command, int(result), 0, 0, msg.get_srcSystem(), msg.get_srcComponent()))

    def _command(self, link: UdpLink, msg, cmd: int, p: list[float]) -> None:
        self.stats.commands += 1
        sim = self.sim
        c = sim.commander
        pos = sim.pos_enu_m.copy()
        yaw = sim.yaw_enu_rad
        t = sim.t_s

        def deny(why: str) -> None:
            self.stats.commands_denied += 1
            self._denied_log.warning("%s: command %d denied: %s", link.name, cmd, why)
            self._ack(link, msg, cmd, Result.DENIED)

        if cmd == M.MAV_CMD_COMPONENT_ARM_DISARM:
            # PX4 Commander: param1 rounds to 0 (disarm) or 1 (arm), anything else is
            # refused ("Unsupported ARM_DISARM param"); param2 21196 forces it
            action = whole(p[0], 0, 1)
            if action is None:
                deny(f"ARM_DISARM param1 {p[0]!r} is neither 0 nor 1")
                return
            force = whole(p[1], FORCE_ARM_MAGIC, FORCE_ARM_MAGIC) is not None
            res = c.arm(t, pos, yaw, force) if action == 1 else c.disarm(t, "commanded", force)
            self._ack(link, msg, cmd, res)
        elif cmd == M.MAV_CMD_DO_SET_MODE:
            base = whole(p[0], 0, 255)
            main = whole(p[1], 0, 255)
            sub = 0 if math.isnan(p[2]) else whole(p[2], 0, 255)
            if base is None or main is None or sub is None:
                deny(f"DO_SET_MODE parameters {p[0]!r}, {p[1]!r}, {p[2]!r} are not a base mode and a custom mode")
                return
            if not (base & M.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED):
                self._ack(link, msg, cmd, Result.UNSUPPORTED)
                return
            try:
                mode = Mode.from_main_sub(main, sub)
            except ValueError:
                self._ack(link, msg, cmd, Result.DENIED)
                return
            self._ack(link, msg, cmd, c.set_mode(t, mode, pos, yaw))
        elif cmd == M.MAV_CMD_NAV_TAKEOFF:
            # param7 NaN: PX4's default take-off altitude (MIS_TAKEOFF_ALT)
            alt_amsl = p[6]
            if math.isinf(alt_amsl) or abs(alt_amsl - streams.HOME_ALT_AMSL_M) > MAX_TAKEOFF_ALT_M:
                deny(f"take-off altitude {alt_amsl!r} m AMSL is out of range")
                return
            rel = alt_amsl - streams.HOME_ALT_AMSL_M if math.isfinite(alt_amsl) else math.nan
            self._ack(link, msg, cmd, c.takeoff(t, rel, pos, yaw))
        elif cmd == M.MAV_CMD_NAV_LAND:
            self._ack(link, msg, cmd, c.set_mode(t, Mode.AUTO_LAND, pos, yaw))
        elif cmd == M.MAV_CMD_NAV_RETURN_TO_LAUNCH:
            self._ack(link, msg, cmd, c.set_mode(t, Mode.AUTO_RTL, pos, yaw))
        elif cmd == M.MAV_CMD_NAV_LOITER_UNLIM:
            self._ack(link, msg, cmd, c.set_mode(t, Mode.AUTO_LOITER, pos, yaw))
        elif cmd == M.MAV_CMD_DO_FLIGHTTERMINATION:
            terminate = whole(p[0], 0, 1)
            if terminate is None:
                deny(f"FLIGHTTERMINATION param1 {p[0]!r} is neither 0 nor 1")
                return
            if terminate:
                c.disarm(t, "flight termination", force=True)
            self._ack(link, msg, cmd, Result.ACCEPTED)
        elif cmd == M.MAV_CMD_SET_MESSAGE_INTERVAL:
            msg_id = whole(p[0], 0, 0xFFFFFF)
            if msg_id is None or not math.isfinite(p[1]):
                deny(f"SET_MESSAGE_INTERVAL message id {p[0]!r}, interval {p[1]!r} us")
                return
            if msg_id == M.MAVLINK_MSG_ID_HEARTBEAT:
                # PX4 mavlink_receiver.cpp set_message_interval: HEARTBEAT stays at 1 Hz (FAILED)
                self._ack(link, msg, cmd, Result.FAILED)
                return
            name = streams.MSG_IDS.get(msg_id)
            if name not in streams.STREAMABLE:
                self._ack(link, msg, cmd, Result.UNSUPPORTED)
                return
            self.schedules[id(link)].set_interval(name, p[1])
            self._ack(link, msg, cmd, Result.ACCEPTED)
        elif cmd == M.MAV_CMD_GET_MESSAGE_INTERVAL:
            msg_id = whole(p[0], 0, 0xFFFFFF)
            if msg_id is None:
                deny(f"GET_MESSAGE_INTERVAL message id {p[0]!r}")
                return
            name = streams.MSG_IDS.get(msg_id)
            if name not in streams.STREAMABLE:
                self._ack(link, msg, cmd, Result.UNSUPPORTED)
                return
            iv = self.schedules[id(link)].interval_s[name]
            self._ack(link, msg, cmd, Result.ACCEPTED)
            # interval_us is an int32: at most 2147 s on the wire
            link.send(M.MAVLink_message_interval_message(msg_id, min(int(round(iv * 1e6)), 2**31 - 1) if iv > 0 else -1))
        elif cmd in (M.MAV_CMD_REQUEST_MESSAGE, M.MAV_CMD_REQUEST_AUTOPILOT_CAPABILITIES):
            if cmd == M.MAV_CMD_REQUEST_MESSAGE:
                msg_id = whole(p[0], 0, 0xFFFFFF)
                if msg_id is None:
                    deny(f"REQUEST_MESSAGE message id {p[0]!r}")
                    return
                name = streams.MSG_IDS.get(msg_id)
            else:
                name = "AUTOPILOT_VERSION"
            if name is None:
                self._ack(link, msg, cmd, Result.UNSUPPORTED)
                return
            self._ack(link, msg, cmd, Result.ACCEPTED)
            if (link, name) not in self._pending_once:  # a flood of requests is one answer each
                self._pending_once.append((link, name))
            self._flush_once()
        else:
            self.stats.commands_unsupported += 1
            self._ack(link, msg, cmd, Result.UNSUPPORTED)

    def _flush_once(self) -> None:
        if self.last_snapshot is None:
            return
        tm = streams.Telemetry(self.last_snapshot, self.home_enu_m)
        for link, name in self._pending_once:
            m = streams.build(name, tm, link.mav, self._status(link))
            if m is not None:
                link.send(m)
        self._pending_once.clear()

    def _status(self, link: UdpLink) -> dict:
        return {"rx_bad": link.stats.rx_bad}

    # ----- outbound -----
    def publish(self, snap: Snapshot) -> None:
        """Send every stream that is due at the snapshot's vehicle time."""
        self.last_snapshot = snap
        tm = streams.Telemetry(snap, self.home_enu_m)
        for link in self.links:
            status = self._status(link)
            for name in self.schedules[id(link)].due(snap.t_s):
                m = streams.build(name, tm, link.mav, status)
                if m is not None:
                    link.send(m)
        self._flush_once()

    def republish(self, everything: bool = False) -> None:
        """While the vehicle clock is held (lockstep): the heartbeat, or with
        ``everything`` every active stream once, from the last snapshot."""
        if self.last_snapshot is None:
            return
        tm = streams.Telemetry(self.last_snapshot, self.home_enu_m)
        for link in self.links:
            sched = self.schedules[id(link)]
            names = sorted(n for n, iv in sched.interval_s.items() if iv > 0) if everything else ["HEARTBEAT"]
            names.sort(key=lambda n: (n != "HEARTBEAT", n == "LOCAL_POSITION_NED"))
            status = self._status(link)
            for name in names:
                m = streams.build(name, tm, link.mav, status)
                if m is not None:
                    link.send(m)

    def close(self) -> None:
        for l in self.links:
            l.close()
