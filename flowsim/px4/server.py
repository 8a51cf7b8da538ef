"""flowsim's PX4 face: the MAVLink protocol a real PX4 speaks, over UDP.

Commands (every one acknowledged, UNSUPPORTED where PX4 would not do it),
the parameter protocol, the mission protocol (:mod:`.mission`),
SET_MESSAGE_INTERVAL / REQUEST_MESSAGE, offboard setpoints with PX4's
SET_POSITION_TARGET_LOCAL_NED semantics, STATUSTEXT for what the commander
tells a user, forwarding between links as PX4 SITL's ``mavlink start -f``
does (Mavlink::forward_message), and the telemetry streams of each link.
Frames are converted to ENU here and only here.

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

from ..autopilot.commander import SEV_CRITICAL, SEV_INFO, Mode, Result
from ..autopilot.params import INT32, PARAMS
from ..autopilot.position_control import Setpoint
from ..sim import Simulation, Snapshot
from flightcore import frames, mavpack

from . import streams
from ._frames import encode_frames
from .link import Throttled, UdpLink
from .mission import MissionProtocol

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
    """PX4's reading of SET_POSITION_TARGET_LOCAL_NED, in ENU (mavlink_receiver.cpp
    handle_message_set_position_target_local_ned).

    MAV_FRAME_LOCAL_NED: each field as given, an ignored one NaN.
    MAV_FRAME_BODY_NED: the velocity is rotated by the current heading and the
    acceleration by the current attitude (any ignore bit of a vector drops the
    whole vector); the position is not used; yaw and yaw rate are taken as they
    are (an absolute NED heading: not added to the current one).
    A setpoint with no position, velocity or acceleration left is invalid: PX4
    neither counts it as proof of life nor uses it.

    Returns (setpoint, "") or (None, why it was dropped).
    """
    frame = msg.coordinate_frame
    if frame not in (M.MAV_FRAME_LOCAL_NED, M.MAV_FRAME_BODY_NED):
        # mavlink_receiver.cpp handle_message_set_position_target_local_ned (this and the
        # two below: mavlink_log_critical, no trailing tab)
        return None, f"SET_POSITION_TARGET_LOCAL_NED coordinate frame {frame} unsupported"
    mask = msg.type_mask

    def vec(values, bits):
        # Python floats, not arrays: this runs on every setpoint (100 Hz)
        return [float(v) if not (mask & b) else math.nan for v, b in zip(values, bits)]

    def any_finite(vals):
        return any(math.isfinite(x) for x in vals)

    p_ned = vec((msg.x, msg.y, msg.z), _POS_BITS)
    v_ned = vec((msg.vx, msg.vy, msg.vz), _VEL_BITS)
    a_ned = vec((msg.afx, msg.afy, msg.afz), _ACC_BITS)
    for name, vals in (("position", p_ned), ("velocity", v_ned), ("acceleration", a_ned)):
        if any(math.isinf(x) for x in vals):
            # PX4 has no such message (mavlink_receiver.cpp takes an infinite value as
            # not set: PX4_ISFINITE); flowsim drops the setpoint and says so
            return None, f"flowsim: SET_POSITION_TARGET_LOCAL_NED infinite {name}"
    if frame == M.MAV_FRAME_BODY_NED:
        p_ned = [math.nan] * 3
        if any(mask & b for b in _VEL_BITS):
            v_ned = [math.nan] * 3
        else:
            psi = frames.yaw_enu_to_ned(sim.yaw_enu_rad)
            c, s_ = math.cos(psi), math.sin(psi)
            v_ned = [c * v_ned[0] - s_ * v_ned[1], s_ * v_ned[0] + c * v_ned[1], v_ned[2]]
        if any(mask & b for b in _ACC_BITS):
            a_ned = [math.nan] * 3
        else:
            R_ned_frd = frames.rot_enu_flu_to_ned_frd(sim.R_body_to_enu)
            a_ned = (R_ned_frd @ np.array(a_ned)).tolist()
    if any_finite(a_ned) and mask & _FORCE_BIT:
        return None, "SET_POSITION_TARGET_LOCAL_NED force not supported"
    if not (any_finite(p_ned) or any_finite(v_ned) or any_finite(a_ned)):
        return None, "SET_POSITION_TARGET_LOCAL_NED invalid"
    yaw_ned = msg.yaw if not (mask & _YAW_BIT) and math.isfinite(msg.yaw) else math.nan
    yawrate_ned = msg.yaw_rate if not (mask & _YAWRATE_BIT) and math.isfinite(msg.yaw_rate) else math.nan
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
        self.missions = MissionProtocol(self)
        self._ping_seq = 0
        self._statustext_id = 0
        self._invalid_sp_t = -math.inf  # last "setpoint invalid" STATUSTEXT (wall clock)
        # the compiled publish path (flowsim.px4._frames): the last published
        # snapshot's telemetry vector and room for a tick's frames on one link
        self._tv = streams.FRAMES.vector()
        n = len(streams.STREAMABLE)
        self._codes = np.zeros(n, dtype=np.int64)
        self._seqs = np.zeros(n, dtype=np.int64)
        self._ends = np.zeros(n + 1, dtype=np.int64)
        self._out = streams.FRAMES.out_buffer(n)
        self._out_mv = memoryview(self._out)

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
        self.missions.tick()
        if n:
            self._tell()  # a refusal's STATUSTEXT goes out with its ACK, even while lockstep holds the clock
            self._flush_once()
        return n

    def _for_us(self, msg) -> bool:
        ts = getattr(msg, "target_system", 0)
        tc = getattr(msg, "target_component", 0)
        ok = ts in (0, self.sysid) and tc in (0, self.compid)
        if not ok:
            self.stats.foreign_target += 1
        return ok

    def _forward(self, link: UdpLink, msg) -> None:
        """PX4 Mavlink::forward_message (SITL starts both links with -f): a
        message not addressed to this autopilot alone goes out unchanged on
        the other links; HEARTBEATs too while MAV_HB_FORW_EN is 1. So a GCS
        sees the companion's HEARTBEAT and the companion the GCS's."""
        ts = getattr(msg, "target_system", 0)
        tc = getattr(msg, "target_component", 0)
        if ts == self.sysid and tc == self.compid:
            return
        if msg.get_msgId() == M.MAVLINK_MSG_ID_HEARTBEAT and not int(self.sim.params["MAV_HB_FORW_EN"]):
            return
        buf = bytes(msg.get_msgbuf())
        for other in self.links:
            if other is not link and other.client_sysid != msg.get_srcSystem():
                other.send_raw(buf)

    def statustext(self, link: UdpLink | None, severity: int, text: str) -> None:
        """STATUSTEXT to one link, or to every link (PX4's mavlink_log goes to all)."""
        raw = text.encode()[:250]
        if len(raw) <= 50:
            msgs = [M.MAVLink_statustext_message(severity, raw)]
        else:  # PX4's STATUSTEXT stream: a longer text in 50-byte chunks sharing an id
            self._statustext_id = self._statustext_id % 0xFFFF + 1
            msgs = [M.MAVLink_statustext_message(severity, raw[i:i + 50], self._statustext_id, i // 50)
                    for i in range(0, len(raw), 50)]
        for l in ([link] if link is not None else self.links):
            for m in msgs:
                l.send(m)

    def handle(self, link: UdpLink, msg) -> None:
        t = msg.get_type()
        sim = self.sim
        self._forward(link, msg)
        if t == "SET_POSITION_TARGET_LOCAL_NED":
            if not self._for_us(msg):
                return
            sp, why = parse_setpoint(msg, sim, self.home_enu_m)
            if sp is None:
                self.stats.setpoints_dropped += 1
                if self.stats.setpoints_dropped <= 5:
                    log.warning("setpoint dropped: %s", why)
                now = time.monotonic()
                # mavlink_log_critical; PX4 sends one per message, flowsim one per 2 s
                if now - self._invalid_sp_t > 2.0:
                    self._invalid_sp_t = now
                    self.statustext(link, SEV_CRITICAL, why)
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
            # x, y: degrees * 1e7 (PX4 handle_message_command_int divides them)
            if self._for_us(msg):
                self._command(link, msg, msg.command, [msg.param1, msg.param2, msg.param3, msg.param4,
                                                       msg.x / 1e7, msg.y / 1e7, msg.z], frame=msg.frame)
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
        elif t.startswith("MISSION_"):
            if self._for_us(msg):
                self.missions.handle(link, msg)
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
        elif t == "HEARTBEAT":
            if msg.type == M.MAV_TYPE_GCS:  # Commander's data link: ground-station heartbeats
                sim.commander.on_gcs_heartbeat(sim.t_s)
        # REQUEST_DATA_STREAM, RC_CHANNELS_OVERRIDE...: nothing to do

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
        # LBM's kernels) would flush to zero. The payload goes through
        # pymavlink's framing, so a signing link signs it as it is sent.
        payload = struct.pack("<i", int(p[name])) + msg.unpacker.pack(
            0.0, msg.param_count, msg.param_index, msg.param_id.encode(), msg.param_type)[4:]
        buf = msg._pack(link.mav, msg.crc_extra, payload)
        mavpack.advance(link.mav, buf)
        link.send_raw(buf)

    def _ack(self, link: UdpLink, msg, command: int, result: int) -> None:
        link.send(M.MAVLink_command_ack_message(command, int(result), 0, 0, msg.get_srcSystem(), msg.get_srcComponent()))

    def _global_to_enu(self, lat_deg: float, lon_deg: float, alt_m: float, frame: int) -> np.ndarray | None:
        """A command's latitude/longitude/altitude (NaN: keep) in world ENU, or
        None when a value is not a coordinate. ``frame``: GLOBAL(_INT) is AMSL,
        GLOBAL_RELATIVE_ALT(_INT) above home (PX4 commander)."""
        out = np.full(3, np.nan)
        if math.isfinite(lat_deg) or math.isfinite(lon_deg):
            if not (math.isfinite(lat_deg) and math.isfinite(lon_deg)) or abs(lat_deg) > 90 or abs(lon_deg) > 180:
                return None
            n, e, _ = streams.geodetic_to_ned(lat_deg, lon_deg, streams.HOME_ALT_AMSL_M)
            out[:2] = (frames.ned_to_enu(np.array([n, e, 0.0])) + self.home_enu_m)[:2]
        if math.isinf(alt_m) or (math.isfinite(alt_m) and abs(alt_m) > 10000):
            return None
        if math.isfinite(alt_m):
            if frame in (M.MAV_FRAME_GLOBAL_RELATIVE_ALT, M.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT):
                out[2] = self.sim.commander.home_enu_m[2] + alt_m
            else:
                out[2] = self.home_enu_m[2] + (alt_m - streams.HOME_ALT_AMSL_M)
        return out

    def _command(self, link: UdpLink, msg, cmd: int, p: list[float], frame: int = M.MAV_FRAME_GLOBAL) -> None:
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
            res = c.set_mode(t, Mode.AUTO_LAND, pos, yaw)
            if res == Result.ACCEPTED:  # Commander::handle_command, VEHICLE_CMD_NAV_LAND
                self.statustext(None, SEV_INFO, "Landing at current position\t")
            self._ack(link, msg, cmd, res)
        elif cmd == M.MAV_CMD_NAV_RETURN_TO_LAUNCH:
            res = c.set_mode(t, Mode.AUTO_RTL, pos, yaw)
            if res == Result.ACCEPTED:  # Commander::handle_command, VEHICLE_CMD_NAV_RETURN_TO_LAUNCH
                self.statustext(None, SEV_INFO, "Returning to launch\t")
            self._ack(link, msg, cmd, res)
        elif cmd == M.MAV_CMD_NAV_LOITER_UNLIM:
            self._ack(link, msg, cmd, c.set_mode(t, Mode.AUTO_LOITER, pos, yaw))
        elif cmd == M.MAV_CMD_MISSION_START:
            # param1: first item (NaN or 0: the current one, PX4 Commander)
            first = 0 if not math.isfinite(p[0]) else whole(p[0], 0, 0xFFFF)
            if first is None or (first and not c.mission.set_current(first)):
                deny(f"MISSION_START first item {p[0]!r} is not in the mission")
                return
            if not c.mission.valid:
                # Commander::handle_command, VEHICLE_CMD_MISSION_START with auto_mission_missing
                # (PX4 answers DENIED there; flowsim keeps TEMPORARILY_REJECTED)
                self.statustext(None, SEV_CRITICAL, "Mission start denied! No valid mission\t")
                self._ack(link, msg, cmd, Result.TEMPORARILY_REJECTED)
                return
            self._ack(link, msg, cmd, c.set_mode(t, Mode.AUTO_MISSION, pos, yaw))
        elif cmd == M.MAV_CMD_DO_SET_MISSION_CURRENT:
            seq = whole(p[0], 0, 0xFFFF)
            if seq is None or not c.mission.set_current(seq):
                deny(f"DO_SET_MISSION_CURRENT item {p[0]!r} is not in the mission")
                return
            self._ack(link, msg, cmd, Result.ACCEPTED)
        elif cmd == M.MAV_CMD_DO_REPOSITION:
            # Commander.cpp: only with MAV_DO_REPOSITION_FLAGS_CHANGE_MODE (bit 0) and no other
            # bit; it switches to Hold, and navigator flies to the point (speed param1, -1 default)
            flags = whole(p[1], 0, 0xFFFFFFFF) if math.isfinite(p[1]) else 0
            if flags is None:
                deny(f"DO_REPOSITION flags {p[1]!r}")
                return
            if not flags & 1 or flags & ~1:
                self._ack(link, msg, cmd, Result.UNSUPPORTED)
                return
            tgt = self._global_to_enu(p[4], p[5], p[6], frame)
            if tgt is None or math.isinf(p[0]):
                deny(f"DO_REPOSITION to {p[4]!r}, {p[5]!r}, {p[6]!r} (frame {frame})")
                return
            self._ack(link, msg, cmd, c.reposition(t, tgt, pos, yaw, p[0] if math.isfinite(p[0]) else math.nan))
        elif cmd == M.MAV_CMD_DO_CHANGE_SPEED:
            # param2: speed in m/s (-1: default); PX4 applies it to the auto modes' cruise speed
            if not math.isfinite(p[1]) or p[1] > 100.0:
                deny(f"DO_CHANGE_SPEED speed {p[1]!r} m/s")
                return
            self._ack(link, msg, cmd, c.change_speed(p[1]))
        elif cmd == M.MAV_CMD_DO_SET_HOME:
            # param1 1: here; else param5..7 (PX4 Commander handle_command)
            use_current = whole(p[0], 0, 1) if math.isfinite(p[0]) else 0
            if use_current is None:
                deny(f"DO_SET_HOME param1 {p[0]!r} is neither 0 nor 1")
                return
            if use_current:
                home = pos.copy()
            else:
                home = self._global_to_enu(p[4], p[5], p[6], M.MAV_FRAME_GLOBAL if frame not in (
                    M.MAV_FRAME_GLOBAL_RELATIVE_ALT, M.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT) else frame)
                if home is None or not np.all(np.isfinite(home)):
                    deny(f"DO_SET_HOME to {p[4]!r}, {p[5]!r}, {p[6]!r}")
                    return
            self._ack(link, msg, cmd, c.set_home(t, home))
        elif cmd == M.MAV_CMD_REQUEST_PROTOCOL_VERSION:
            # mavlink_receiver.cpp: ACCEPTED, then PROTOCOL_VERSION (MAVLink 2: 200, from 100)
            self._ack(link, msg, cmd, Result.ACCEPTED)
            link.send(streams.ProtocolVersionMessage(200, 100, 200))
        elif cmd == M.MAV_CMD_DO_FLIGHTTERMINATION:
            terminate = whole(p[0], 0, 1)
            if terminate is None:
                deny(f"FLIGHTTERMINATION param1 {p[0]!r} is neither 0 nor 1")
                return
            if terminate:
                # PX4 enters Termination and the lockdown disarms it later ("Disarmed by lockdown")
                c.disarm(t, "flight termination", force=True, by="lockdown")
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

    def _telemetry(self) -> streams.Telemetry:
        """The last published snapshot's telemetry (its vector, computed by
        :meth:`publish`), for the Python path of :func:`streams.fields`."""
        return streams.Telemetry(self.last_snapshot, self.home_enu_m, self._tv)

    def _flush_once(self) -> None:
        if self.last_snapshot is None or not self._pending_once:
            return
        tm = self._telemetry()
        for link, name in self._pending_once:
            f = streams.fields(name, tm, self._status(link))
            if f is not None:
                link.send_fields(*f)
        self._pending_once.clear()

    def _status(self, link: UdpLink) -> dict:
        c = self.sim.commander
        ms = c.mission
        if not ms.valid:
            state = M.MISSION_STATE_NO_MISSION
        elif ms.finished:
            state = M.MISSION_STATE_COMPLETE
        elif c.mode is Mode.AUTO_MISSION:
            state = M.MISSION_STATE_ACTIVE
        else:
            state = M.MISSION_STATE_NOT_STARTED if ms.current == 0 else M.MISSION_STATE_PAUSED
        # MISSION_CURRENT: seq, total, mission_state, mission_mode (1: in a mission mode)
        mission = (ms.current, len(ms.items), state, int(c.mode is Mode.AUTO_MISSION))
        return {"rx_bad": link.stats.rx_bad, "home_enu_m": c.home_enu_m, "mission": mission,
                "ping_seq": self._ping_seq}

    def _tell(self) -> None:
        """What the commander has to say and the mission's progress, to every link."""
        c = self.sim.commander
        for severity, text in c.pop_statustexts():
            self.statustext(None, severity, text)
        for seq in c.mission.pop_reached():
            for l in self.links:
                l.send(M.MAVLink_mission_item_reached_message(seq))
        if c.mission.current_changed:
            c.mission.current_changed = False
            for l in self.links:
                if (l, "MISSION_CURRENT") not in self._pending_once:
                    self._pending_once.append((l, "MISSION_CURRENT"))

    # ----- outbound -----
    def publish(self, snap: Snapshot) -> None:
        """Send every stream that is due at the snapshot's vehicle time.

        The snapshot's telemetry vector is computed once; on a link that does
        not sign, the messages made of it alone (``streams.SNAPSHOT_MESSAGES``)
        are packed by one compiled call with the sequence numbers they are
        sent with, and the rest (heartbeat, status, mission, ...) through
        :func:`streams.fields`; in :data:`streams.SEND_ORDER` (the heartbeat
        and the Python-built ones first, the position last)."""
        self.last_snapshot = snap
        self._tell()
        tv = streams.telemetry_vector(snap, self.home_enu_m, self._tv)
        code = streams.FRAMES.code
        tm = None
        for link in self.links:
            due = self.schedules[id(link)].due(snap.t_s)
            if not due:
                continue
            fast = link.remote is not None and mavpack.can_pack(link.mav)
            n_py = len(due)
            if fast:  # streams.SEND_ORDER: the compiled ones come last
                while n_py and due[n_py - 1] in code:
                    n_py -= 1
            status = None
            for name in due[:n_py]:
                if tm is None:
                    tm = streams.Telemetry(snap, self.home_enu_m, tv)
                if status is None:
                    status = self._status(link)
                f = streams.fields(name, tm, status)
                if f is not None:
                    link.send_fields(*f)
            k = len(due) - n_py
            if k:
                codes, seqs, seq0 = self._codes, self._seqs, link.mav.seq
                for i in range(k):
                    codes[i] = code[due[n_py + i]]
                    seqs[i] = seq0 + i
                encode_frames(tv, codes, seqs, k, link.mav.srcSystem, link.mav.srcComponent,
                              *streams.FRAMES.packed, self._out, self._ends)
                link.send_packed(self._out_mv, self._ends.tolist(), k)
            if "PING" in due:
                self._ping_seq += 1
        self._flush_once()

    def republish(self, everything: bool = False) -> None:
        """While the vehicle clock is held (lockstep): the heartbeat, or with
        ``everything`` every active stream once, from the last snapshot."""
        if self.last_snapshot is None:
            return
        tm = self._telemetry()
        for link in self.links:
            sched = self.schedules[id(link)]
            names = [n for n in streams.SEND_ORDER if sched.interval_s[n] > 0] if everything else ["HEARTBEAT"]
            status = self._status(link)
            for name in names:
                f = streams.fields(name, tm, status)
                if f is not None:
                    link.send_fields(*f)

    def close(self) -> None:
        for l in self.links:
            l.close()
