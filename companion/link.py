"""The companion's MAVLink link to PX4: standard messages only.

Everything here works against a real PX4 (SITL or vehicle) as against
flowsim: it asks for the 100 Hz streams it needs with SET_MESSAGE_INTERVAL,
follows the vehicle's clock (``time_boot_ms`` / ``time_usec``), sends
commands as COMMAND_LONG and reads their COMMAND_ACK, and streams
SET_POSITION_TARGET_LOCAL_NED. NED is converted to ENU here, the boundary,
and nowhere else in the companion (its log readers aside,
:mod:`companion.retrain`): :class:`VehicleState` holds world-ENU / body-FLU
quantities only (the thrust axis, ``r33_enu_flu``, the specific force in the
world, an ENU heading), and :meth:`VehicleLink.send_setpoint` takes ENU
vectors and an ENU heading (``yaw_enu_rad``). The conversions are
:mod:`flightcore.frames`'.

Bad input never stops the link: undecodable bytes, messages from other
system ids, NaN fields and finite values no PX4 sends (a quaternion that is
not of unit norm, an acceleration past any IMU's range, a position or speed
no multicopter has: ``stats.rx_implausible``) are counted and dropped.

Trust: the link locks onto one autopilot, the sender of the first autopilot
HEARTBEAT (not a GCS or onboard controller; PX4 or generic autopilot; the
system id ``target_system`` when one is pinned): its system and component
ids and, on UDP, its source address. From then on telemetry from any other
address or ids is counted (``stats.rx_foreign``) and dropped, and
setpoints and commands go to that address only (pymavlink's ``udpin`` would
send to every address that ever wrote to it). Vehicle time
(``time_boot_ms``) that runs backwards, or forward by more than
``TIME_SLACK_S`` beyond the local clock's elapsed time, is rejected
(``stats.rx_time_jump``), never flown; a new time base that holds for
``RESYNC_S`` without any accepted telemetry (an autopilot reboot, with a
new heartbeat) is adopted after a log line (``time_epoch`` counts them).
After a stall only the newest telemetry is used: a backlog is drained and
the latest LOCAL_POSITION_NED (with the other state messages before it)
returned, the skipped ones counted in ``stats.rx_skipped``. The companion
sends its own HEARTBEAT (onboard controller) at 1 Hz once locked.
"""
from __future__ import annotations

import collections
import errno
import logging
import math
import select
import struct
import time
from dataclasses import dataclass, field

import os

import numpy as np

from flightcore import frames, mavsign
from flightcore.constants import G_M_S2

# PX4 speaks MAVLink 2 (and signing needs it): make pymavlink's mavutil use
# the v2 dialects; it reads this variable when a connection is made.
os.environ.setdefault("MAVLINK20", "1")

from pymavlink import mavutil  # noqa: E402
from pymavlink.dialects.v20 import common as M  # noqa: E402

from .mavfast import STATE_FIELDS, SetpointSender, StateFrames, decode_datagram  # noqa: E402

log = logging.getLogger("companion.link")
_yield_cpu = getattr(os, "sched_yield", lambda: time.sleep(0))
# M: the dialect every connection here is made with (dialect="common", MAVLink 2),
# named explicitly: mavutil.mavlink is whatever dialect the first importer of
# mavutil left (a program that imported it before this module: MAVLink 1's)

# PX4 custom mode (main << 16 | sub << 24)
PX4_OFFBOARD = 6 << 16
PX4_AUTO_LAND = (4 << 16) | (6 << 24)
PX4_MAIN_OFFBOARD = 6

# type_mask for position + velocity + acceleration + yaw (yaw rate ignored)
TYPEMASK_PVA_YAW = M.POSITION_TARGET_TYPEMASK_YAW_RATE_IGNORE

# HEARTBEATs that never make an autopilot: ground stations, companions (our
# own kind), gimbals, cameras, trackers
NOT_AUTOPILOT_TYPES = frozenset({
    M.MAV_TYPE_GCS, M.MAV_TYPE_ONBOARD_CONTROLLER, M.MAV_TYPE_GIMBAL, M.MAV_TYPE_CAMERA,
    M.MAV_TYPE_ANTENNA_TRACKER, M.MAV_TYPE_ADSB,
})
AUTOPILOTS = frozenset({M.MAV_AUTOPILOT_PX4, M.MAV_AUTOPILOT_GENERIC})

TIME_SLACK_S = 1.0  # vehicle time may run ahead of the local clock's elapsed time by this much
#: streams PX4's onboard link sends at 10 Hz or more that the companion does
#: not read (their decoding was about a third of its receive work; the 10 Hz
#: ones, through pymavlink's parser, 30 more messages a second), turned off
#: on its own link (interval -1) once the one it reads instead is at the
#: control rate: name -> (message id, the stream that must have been accepted
#: first). TIMESYNC stays: it is a time-sync protocol, not telemetry.
UNREAD_STREAMS = {
    "ATTITUDE": (M.MAVLINK_MSG_ID_ATTITUDE, "ATTITUDE_QUATERNION"),  # the fallback without quaternions
    "GLOBAL_POSITION_INT": (M.MAVLINK_MSG_ID_GLOBAL_POSITION_INT, None),
    "ODOMETRY": (M.MAVLINK_MSG_ID_ODOMETRY, None),
    "POSITION_TARGET_LOCAL_NED": (M.MAVLINK_MSG_ID_POSITION_TARGET_LOCAL_NED, None),
    "ALTITUDE": (M.MAVLINK_MSG_ID_ALTITUDE, None),
    "VFR_HUD": (M.MAVLINK_MSG_ID_VFR_HUD, None),
}
#: finite telemetry no PX4 sends, rejected as implausible
#: (``stats.rx_implausible``): a normalised thrust outside 0..1; an attitude
#: quaternion whose squared norm is off 1 by more than this (PX4 normalises its
#: estimate, float32 rounding leaves ~1e-7; by any other, the thrust axis and
#: the accelerometer would be turned by no rotation at all) ...
QUAT_NORM2_TOL = 1e-3
#: ... an accelerometer reading past the +-40 g of the widest-range IMU PX4
#: drives (ADIS16470), which no sensor can report ...
ACC_MAX_M_S2 = 40.0 * G_M_S2
#: ... and a local position more than 100 km from its origin or a speed
#: past 100 m/s, which no multicopter flies (PX4's MPC_XY_VEL_MAX stops at 20 m/s)
POS_MAX_M = 1.0e5
VEL_MAX_M_S = 100.0
RESYNC_S = 0.5  # a consistent new time base, with nothing accepted for this long, is adopted
RESYNC_FRAMES = 10  # ... after at least this many frames of it
PEER_SILENT_S = 5.0  # the locked autopilot silent this long: a heartbeat from its ids elsewhere re-locks
HEARTBEAT_PERIOD_S = 1.0  # the companion's own HEARTBEAT
DRAIN_MAX = 2000  # datagrams read at most per backlog drain (a flood cannot hold the loop)
FOLD_MAX = 64  # state datagrams folded at most per read before the loop gets control back
LOG_EVERY_S = 5.0  # rate limit of the warnings about hostile or stale input


#: the thrust axis of a level vehicle, world ENU (before any attitude is heard)
LEVEL_THRUST_AXIS_ENU = frames.thrust_axis_enu((1.0, 0.0, 0.0, 0.0))
#: facing north (PX4's heading 0) as an ENU heading
YAW_ENU_NORTH_RAD = frames.yaw_ned_to_enu(0.0)


@dataclass
class VehicleState:
    """The latest telemetry, world ENU / body FLU, SI units, vehicle time."""

    t_s: float = math.nan  # time of the LOCAL_POSITION_NED that made this tick
    pos_enu_m: np.ndarray = field(default_factory=lambda: np.full(3, np.nan))
    vel_enu_m_s: np.ndarray = field(default_factory=lambda: np.full(3, np.nan))
    r33_enu_flu: float = math.nan  # R_enu<-flu[2, 2], cos(tilt), from ATTITUDE_QUATERNION/ATTITUDE
    yaw_enu_rad: float = math.nan  # heading: body x from east, counter-clockwise
    # body up (FLU z, where the rotors push) in world ENU, from ATTITUDE_QUATERNION
    thrust_axis_enu: tuple[float, float, float] = LEVEL_THRUST_AXIS_ENU
    # the accelerometer's specific force in world ENU (HIGHRES_IMU by the latest ATTITUDE_QUATERNION)
    specific_force_enu_m_s2: tuple[float, float, float] = (math.nan, math.nan, math.nan)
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

    @property
    def acc_up_m_s2(self) -> float:
        """World-up kinematic acceleration from the accelerometer (gravity removed)."""
        return self.specific_force_enu_m_s2[2] - G_M_S2


@dataclass
class LinkStats:
    rx_messages: int = 0
    rx_bad: int = 0
    rx_foreign: int = 0
    rx_nan: int = 0
    rx_implausible: int = 0  # finite values no PX4 sends (thrust outside 0..1, QUAT_NORM2_TOL, ACC_MAX_M_S2, ...)
    rx_time_jump: int = 0  # telemetry whose vehicle time jumped (forward past the bound, or back)
    rx_skipped: int = 0  # queued LOCAL_POSITION_NED skipped after a stall (only the newest flown)
    tx_setpoints: int = 0
    tx_heartbeats: int = 0
    relocks: int = 0  # time-base changes (autopilot reboots) and address changes adopted


class VehicleLink:
    """One MAVLink connection to one PX4 autopilot (system ``target_system``)."""

    def __init__(
        self,
        endpoint: str = "udpin:127.0.0.1:14540",
        source_system: int = 1,
        source_component: int = M.MAV_COMP_ID_ONBOARD_COMPUTER,
        target_system: int | None = None,
        baud: int = 921600,
        signing_key: bytes | None = None,
        allow_unsigned: bool = False,
        tlog_path: str | None = None,
        spin_s: float = 0.0,
    ):
        self.endpoint = endpoint
        # UDP: poll this long for the next datagram before sleeping in select.
        # For lockstep simulation only, where the answer comes within tens of
        # microseconds and a sleep's wake-up costs more than the tick's work;
        # a companion at 100 Hz (the daemon) leaves it at 0: spinning would
        # take a core.
        self.spin_s = float(spin_s)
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
        self._setpoint_tx = SetpointSender(self.conn.mav)
        if signing_key is not None:
            # MAVLink 2 signing: sign what we send; refuse unsigned input unless allowed
            self.conn.setup_signing(signing_key, sign_outgoing=True,
                                    allow_unsigned_callback=lambda *a: allow_unsigned)
            # the C library's order of checks, not pymavlink's (see flightcore.mavsign)
            mavsign.install(self.conn.mav, mavsign.MAX_SIGNING_STREAMS)
        # UDP: read datagrams here (to know who sent each) and send to the
        # locked autopilot only; mavutil's udpin sends to every address that
        # ever wrote to it
        self._udp = isinstance(self.conn, mavutil.mavudp)
        if self._udp:
            self.conn.first_byte = False  # MAVLink 2 from the start (MAVLINK20 above)
            if self.conn.udp_server:
                self.conn.write = self._write_udp_peer
        self.pinned_system = target_system  # from the configuration: lock onto this system only
        self.target_system = target_system
        self.target_component = 1
        self.locked = False  # an autopilot heartbeat has been heard and locked onto
        self.peer: tuple | None = None  # its UDP source address (None: not UDP, or not locked)
        # udpin, once locked: the socket connect()ed to the autopilot's address,
        # so that the kernel drops every other sender's datagram unread (a flood
        # from elsewhere costs this process nothing); undone while it is silent
        self.peer_filtered_in_kernel = False
        self._can_filter = self._udp and self.conn.udp_server
        self.state = VehicleState()
        # the attitude and the accelerometer as MAVLink has them (NED/FRD): here only
        # (plain float tuples: the 100 Hz path reads them)
        self._q_ned_frd = (1.0, 0.0, 0.0, 0.0)
        self._specific_force_frd_m_s2 = (math.nan, math.nan, math.nan)
        self.stats = LinkStats()
        self._flown_any_position = False  # a backlog before the first is the start, not a stall
        self.acks: dict[int, int] = {}
        self.last_rx_wall = math.nan  # monotonic time of the last message from the autopilot
        self.last_position_wall = math.nan  # ... of the last LOCAL_POSITION_NED accepted
        self.time_epoch = 0  # incremented when a new vehicle time base is adopted (reboot)
        self.params: dict[str, float] = {}
        self._params_wanted: set[str] = set()  # names read_param asked for
        self.on_poll = None  # called on every receive poll (the daemon's watchdog)
        self.stop_requested = None  # callable: True ends the link's waits early (SIGTERM)
        self._inbox: collections.deque = collections.deque()
        # the control loop's wait (recv with position_only): a datagram that is
        # one state frame of our autopilot is folded into the state as it is
        # read, without a message object (mavfast.StateFrames); not on a link
        # that signs, whose every frame pymavlink checks
        self._state_frames = StateFrames()
        self._fold_by_id = {
            M.MAVLINK_MSG_ID_ATTITUDE_QUATERNION: self._fold_attitude_quaternion,
            M.MAVLINK_MSG_ID_ATTITUDE_TARGET: self._fold_attitude_target,
            M.MAVLINK_MSG_ID_HIGHRES_IMU: self._fold_highres_imu,
        }
        assert set(self._fold_by_id) == {cls.id for cls in STATE_FIELDS}
        self._can_fold = self._udp and signing_key is None
        self._folding = False
        self._t_pos = math.nan  # vehicle time of the last accepted LOCAL_POSITION_NED (s)
        self._wall_pos = math.nan
        self._resync: list | None = None  # [first t, last t, frames, wall of first, heartbeat seen]
        self._next_heartbeat = 0.0
        self._warned: dict[str, float] = {}

    def pause_tlog(self, paused: bool) -> None:
        """Stop (or resume) writing the .tlog, e.g. below the disk-space floor."""
        self._tlog_paused = paused
        if paused and self._tlog is not None:
            try:
                self._tlog.flush()
            except OSError as exc:
                self._tlog_failed(exc)

    def _log(self, msg) -> None:
        if self._tlog is not None:  # (the frame's bytes only when there is a log to write them to)
            self._log_frame(msg.get_msgbuf())

    def _log_frame(self, buf) -> None:
        if self._tlog is not None and not self._tlog_paused:
            try:
                self._tlog.write(struct.pack(">Q", int(time.time() * 1e6)) + buf)
            except OSError as exc:
                self._tlog_failed(exc)

    def _flush_tlog(self) -> None:
        f = self._tlog
        if f is not None and time.monotonic() - self._tlog_flushed >= 1.0:
            self._tlog_flushed = time.monotonic()
            try:
                f.flush()  # kill -9 loses at most about a second
            except OSError as exc:
                self._tlog_failed(exc)

    def _tlog_failed(self, exc: OSError) -> None:
        """The .tlog cannot be written (disk full, storage gone): one line, no
        more .tlog this run, the link goes on."""
        f, self._tlog = self._tlog, None
        log.warning("cannot write the .tlog %s (%s): telemetry log stopped, the flight goes on",
                    getattr(f, "name", "?"), exc.strerror or exc)
        try:
            f.close()
        except OSError:
            pass

    def _warn(self, key: str, fmt: str, *args) -> None:
        """A warning at most once per LOG_EVERY_S per kind (hostile input must not flood the log)."""
        now = time.monotonic()
        if now - self._warned.get(key, -math.inf) >= LOG_EVERY_S:
            self._warned[key] = now
            log.warning(fmt, *args)

    def _write_udp_peer(self, buf) -> None:
        """mavudp.write for udpin: to the locked autopilot's address only."""
        if self.peer is None:
            return  # no autopilot yet: nobody to talk to
        try:
            self.conn.port.sendto(buf, self.peer)
        except OSError:
            pass

    def _stopping(self, stop=None) -> bool:
        stop = stop if stop is not None else self.stop_requested
        if stop is None:
            return False
        return bool(stop.is_set() if hasattr(stop, "is_set") else stop())

    # ----- receive -----
    def _filter_in_kernel(self, addr) -> None:
        """connect() the udpin socket to ``addr``: the kernel then queues only
        that address's datagrams (the check in :meth:`_read` stays, for a
        socket that cannot be connected)."""
        if not self._can_filter or addr is None:
            return
        try:
            self.conn.port.connect(addr)
        except OSError as exc:
            self._can_filter = False  # not tried again
            log.warning("cannot restrict the UDP socket to the autopilot at %s:%d (%s); other senders are "
                        "dropped after they are read", addr[0], addr[1], exc)
            return
        self.peer_filtered_in_kernel = True

    def _unfilter(self) -> None:
        """Undo :meth:`_filter_in_kernel` (connect to AF_UNSPEC, POSIX's way
        to dissolve a UDP association), so that an autopilot that comes back
        from another address can be heard and re-locked."""
        sock = self.conn.port
        try:
            import ctypes

            libc = ctypes.CDLL(None, use_errno=True)
            unspec = (ctypes.c_ubyte * 16)()  # sockaddr with sa_family = AF_UNSPEC (0), either layout
            if libc.connect(sock.fileno(), unspec, ctypes.sizeof(unspec)) != 0:
                raise OSError(ctypes.get_errno(), os.strerror(ctypes.get_errno()))
        except (OSError, AttributeError) as exc:
            self._warn("disconnect", "cannot reopen the UDP socket to other senders (%s): an autopilot that "
                       "comes back from another address will not be heard", exc)
            return
        self.peer_filtered_in_kernel = False

    def _read(self, timeout_s: float) -> bool:
        """Read what arrives within ``timeout_s`` into the inbox; False if nothing did."""
        if self.peer_filtered_in_kernel and self._peer_silent():
            self._unfilter()
        if not self._udp:
            try:
                msg = self.conn.recv_match(blocking=timeout_s > 0, timeout=timeout_s)
            except Exception as exc:  # pymavlink can raise on malformed frames
                self._bad(exc)
                return True
            if msg is None:
                return False
            self._inbox.append(msg)
            return True
        sock = self.conn.port
        # the socket does not block: a tick's telemetry comes as a burst of
        # datagrams, and after its first every read finds the next one there
        # (one system call, not a select and a read); select only when none is
        folded = 0
        waited = False
        while True:
            try:
                data, addr = sock.recvfrom(65535)
            except (BlockingIOError, InterruptedError):
                if folded or waited or timeout_s <= 0:
                    return folded > 0
                waited = True
                got = self._spin(sock, min(self.spin_s, timeout_s)) if self.spin_s > 0 else None
                if got is None:
                    try:
                        ready, _, _ = select.select([sock], [], [], timeout_s)
                    except (OSError, ValueError):
                        return False
                    if not ready:
                        return False
                    continue
                data, addr = got  # (read while spinning: handled below, as a read)
            except OSError as exc:
                return self._recv_failed(exc) or folded > 0
            if folded < FOLD_MAX and self._fold(data, addr):
                folded += 1
                continue
            return self._take(data, addr)

    def _fold(self, data: bytes, addr) -> bool:
        """While the control loop waits, a datagram from the locked autopilot's
        address that is exactly one of its attitude, thrust or accelerometer
        frames (:class:`~companion.mavfast.StateFrames`), with nothing queued
        before it: folded into :attr:`state` here, with the checks and counts
        of :meth:`_accept`; True if it was (the datagram is then consumed,
        rejected or not), False to take it the general way."""
        if not (self._folding and addr == self.peer and not self._inbox):
            return False
        mav = self.conn.mav
        if mav.buf_len() != 0 or mav.callback is not None:
            return False
        got = self._state_frames.decode(data)
        if got is None:
            return False
        msgid, src, comp, values = got
        if src != self.target_system or comp != self.target_component:
            return False  # (counted and warned about the general way)
        mav.total_bytes_received += len(data)
        mav.total_packets_received += 1
        if self._tlog is not None:
            self._log_frame(data)  # (the datagram is the frame)
        if self._fold_by_id[msgid](*values):
            self._accepted()
        return True

    @staticmethod
    def _spin(sock, for_s: float):
        """(data, addr) of the first datagram within ``for_s``, read by polling; None if none came."""
        t_end = time.monotonic() + for_s
        while time.monotonic() < t_end:
            try:
                return sock.recvfrom(65535)
            except (BlockingIOError, InterruptedError):
                _yield_cpu()  # whoever else is runnable on this core (the simulator, on a shared one) goes first
            except OSError:
                return None
        return None

    def _take(self, data: bytes, addr) -> bool:
        """One datagram read: dropped if not our autopilot's, else parsed into the inbox."""
        if self.peer is not None and addr != self.peer and not self._peer_silent():
            # not our autopilot's address: dropped before parsing
            self.stats.rx_foreign += 1
            self._warn("foreign-addr", "ignoring MAVLink from %s:%d, not the autopilot at %s:%d (%d so far)",
                       addr[0], addr[1], self.peer[0], self.peer[1], self.stats.rx_foreign)
            return True
        # the loop's own telemetry, unsigned and well formed, without pymavlink's
        # byte-stream parser (the same messages); anything else through it
        msgs = decode_datagram(self.conn.mav, data)
        if msgs is None:
            try:
                msgs = self.conn.mav.parse_buffer(data) or []
            except Exception as exc:
                self._bad(exc)
                return True
        now = time.time()
        for m in msgs:
            # the wall-clock stamp the tick latency is measured from; not
            # mavutil's post_message, whose per-system tables would grow with
            # every system id and parameter name hostile input makes up
            m._addr = addr
            m._timestamp = now
            self._inbox.append(m)
        return True

    def _recv_failed(self, exc: OSError) -> bool:
        if exc.errno not in (errno.ECONNREFUSED, errno.EAGAIN):
            self._warn("udp", "UDP receive failed on %s: %s", self.endpoint, exc)
        return False

    def _peer_silent(self) -> bool:
        return not time.monotonic() - self.last_rx_wall < PEER_SILENT_S

    def _bad(self, exc) -> None:
        self.stats.rx_bad += 1
        if self.stats.rx_bad <= 5:
            log.warning("dropped malformed MAVLink input: %s", exc)

    def _next(self, timeout_s: float):
        if not self._inbox:
            self._read(timeout_s)
        return self._inbox.popleft() if self._inbox else None

    def recv(self, timeout_s: float = 0.1, position_only: bool = False):
        """Next valid message from our autopilot, or None on timeout.

        When a backlog has built up (the companion stalled), it is read at
        once and only the newest LOCAL_POSITION_NED is returned, with every
        state message before it folded into :attr:`state`. With
        ``position_only`` (the control loop, which ticks on positions alone)
        every other message is folded into :attr:`state` and the wait goes
        on: the next LOCAL_POSITION_NED, or None at the timeout.
        """
        deadline = time.monotonic() + timeout_s
        while True:
            if self.on_poll is not None:
                self.on_poll()
            self._flush_tlog()
            self._send_heartbeat()
            self._folding = position_only and self._can_fold and self.locked
            try:
                msg = self._next(max(deadline - time.monotonic(), 0.0))
            finally:
                self._folding = False
            if msg is not None and self._accept(msg):
                if msg.get_type() == "LOCAL_POSITION_NED":
                    return self._newest_position(msg)
                if not position_only:
                    return msg
            if time.monotonic() >= deadline:
                return None

    def _accept(self, msg) -> bool:
        """Filter, lock, check and absorb one message; True if it is the autopilot's and valid."""
        t = msg.get_type()
        if t == "BAD_DATA":
            self.stats.rx_bad += 1
            if self.stats.rx_bad <= 5 or self.stats.rx_bad % 1000 == 0:
                log.warning("dropped malformed MAVLink input (%d so far)", self.stats.rx_bad)
            return False
        self._log(msg)
        src, comp = msg.get_srcSystem(), msg.get_srcComponent()
        addr = getattr(msg, "_addr", None)
        if not self.locked or (self._udp and addr != self.peer):
            if not (t == "HEARTBEAT" and self._is_autopilot(msg)):
                self.stats.rx_foreign += 1
                return False
            if self.locked and (src, comp) != (self.target_system, self.target_component):
                self.stats.rx_foreign += 1  # another autopilot while ours is silent
                return False
            self._lock(src, comp, addr)
        elif src != self.target_system or comp != self.target_component:
            self.stats.rx_foreign += 1
            self._warn("foreign-id", "ignoring MAVLink from system %d component %d, not the autopilot %d/%d "
                       "(%d so far)", src, comp, self.target_system, self.target_component, self.stats.rx_foreign)
            return False
        if not self._absorb(msg):
            return False
        self._accepted()
        return True

    def _accepted(self) -> None:
        """A message of the autopilot's, valid, absorbed: counted, and its link trusted again."""
        self.stats.rx_messages += 1
        self.last_rx_wall = time.monotonic()
        if self._can_filter and not self.peer_filtered_in_kernel and self.peer is not None:
            self._filter_in_kernel(self.peer)  # heard again after a silence: only it, again

    def _is_autopilot(self, msg) -> bool:
        return (msg.type not in NOT_AUTOPILOT_TYPES and msg.autopilot in AUTOPILOTS
                and (self.pinned_system is None or msg.get_srcSystem() == self.pinned_system))

    def _lock(self, src: int, comp: int, addr) -> None:
        where = f" at {addr[0]}:{addr[1]}" if addr else ""
        if self.locked:
            self.stats.relocks += 1
            log.warning("autopilot %d/%d silent for %.0f s, now heard%s: re-locked onto that address",
                        src, comp, time.monotonic() - self.last_rx_wall, where)
        else:
            log.info("autopilot found: system %d component %d%s on %s", src, comp, where, self.endpoint)
        self.target_system, self.target_component = src, comp
        self.peer = addr if self._udp else None
        self.locked = True
        self.last_rx_wall = time.monotonic()  # heard now: not "silent" before its first message is absorbed
        self._filter_in_kernel(self.peer)
        self._next_heartbeat = 0.0  # introduce ourselves at once

    def _newest_position(self, msg):
        """``msg`` or, if more telemetry is already queued, the newest accepted
        LOCAL_POSITION_NED (everything queued before it absorbed in order)."""
        for _ in range(DRAIN_MAX):
            if not self._read(0.0):
                break
        if not self._inbox:
            self._flown_any_position = True
            return msg
        last = max((i for i, m in enumerate(self._inbox) if m.get_type() == "LOCAL_POSITION_NED"), default=-1)
        skipped = 0
        for _ in range(last + 1):
            m = self._inbox.popleft()
            if self._accept(m) and m.get_type() == "LOCAL_POSITION_NED":
                msg = m
                skipped += 1
        if skipped:
            self.stats.rx_skipped += skipped
            if not self._flown_any_position:
                # PX4 streams from its start: what queued while the companion started up is no stall
                log.info("%d positions queued before the first one read: flying the newest (t=%.2f s)",
                         skipped, msg.time_boot_ms * 1e-3)
            else:
                self._warn("backlog", "telemetry backlog (the companion fell behind): skipped %d queued "
                           "positions, flying the newest (t=%.2f s); %d skipped so far",
                           skipped, msg.time_boot_ms * 1e-3, self.stats.rx_skipped)
        self._flown_any_position = True
        return msg

    def _send_heartbeat(self) -> None:
        """Our own HEARTBEAT at 1 Hz, as PX4 and ground stations expect of a companion."""
        now = time.monotonic()
        if now < self._next_heartbeat or not self.locked:
            return
        self._next_heartbeat = now + HEARTBEAT_PERIOD_S
        try:
            self.conn.mav.heartbeat_send(M.MAV_TYPE_ONBOARD_CONTROLLER, M.MAV_AUTOPILOT_INVALID, 0, 0,
                                         M.MAV_STATE_ACTIVE)
            self.stats.tx_heartbeats += 1
        except Exception as exc:  # a serial port gone away: the receive side reports it
            self._warn("tx", "cannot send HEARTBEAT: %s", exc)

    def _vehicle_time_ok(self, t_s: float) -> bool:
        """Whether a LOCAL_POSITION_NED's vehicle time may be flown (see the module's doc)."""
        now = time.monotonic()
        if not math.isfinite(self._t_pos):
            self._t_pos, self._wall_pos = t_s, now
            return True
        ahead = t_s - self._t_pos
        if 0.0 <= ahead <= (now - self._wall_pos) + TIME_SLACK_S:
            # the local time this vehicle time stands for moves on by the vehicle
            # time, never past now: a backlog read after a stall (stale telemetry,
            # read late) must not make the fresh telemetry behind it look like a jump
            self._t_pos, self._wall_pos = t_s, min(now, self._wall_pos + ahead)
            self._resync = None
            return True
        self.stats.rx_time_jump += 1
        self._warn("time", "rejected telemetry whose vehicle time jumped from %.3f s to %.3f s "
                   "(%d rejected so far)", self._t_pos, t_s, self.stats.rx_time_jump)
        # a new time base (a reboot) that holds, with nothing accepted meanwhile
        r = self._resync
        if r is None or not 0.0 <= t_s - r[1] <= (now - r[5]) + TIME_SLACK_S:
            self._resync = [t_s, t_s, 1, now, False, now]
            return False
        r[1], r[2], r[5] = t_s, r[2] + 1, now
        backwards = t_s < self._t_pos
        if r[2] >= RESYNC_FRAMES and now - r[3] >= RESYNC_S and now - self._wall_pos >= RESYNC_S \
                and (r[4] or not backwards):
            log.warning("autopilot's vehicle time restarted at %.3f s (was %.3f s)%s: adopting the new time base",
                        r[0], self._t_pos, ", after a new heartbeat: a reboot" if r[4] else "")
            self._t_pos, self._wall_pos = t_s, now
            self._resync = None
            self.time_epoch += 1
            self.stats.relocks += 1
            return True
        return False

    @staticmethod
    def _finite(*values) -> bool:
        isfinite = math.isfinite
        for v in values:  # (a loop: all() over a generator costs the 100 Hz path a microsecond a message)
            if not isfinite(v):
                return False
        return True

    def _absorb(self, msg) -> bool:
        """Fold a message into :attr:`state`; False if it was rejected."""
        s = self.state
        t = msg.get_type()
        if t == "HEARTBEAT":
            s.armed = bool(msg.base_mode & M.MAV_MODE_FLAG_SAFETY_ARMED)
            s.custom_mode = msg.custom_mode
            s.system_status = msg.system_status
            if self._resync is not None:
                self._resync[4] = True
        elif t == "LOCAL_POSITION_NED":
            if not self._finite(msg.x, msg.y, msg.z, msg.vx, msg.vy, msg.vz):
                self.stats.rx_nan += 1
                return False
            if not (abs(msg.x) <= POS_MAX_M and abs(msg.y) <= POS_MAX_M and abs(msg.z) <= POS_MAX_M
                    and abs(msg.vx) <= VEL_MAX_M_S and abs(msg.vy) <= VEL_MAX_M_S and abs(msg.vz) <= VEL_MAX_M_S):
                return self._implausible("LOCAL_POSITION_NED", "position (%.3g, %.3g, %.3g) m, velocity "
                                         "(%.3g, %.3g, %.3g) m/s", msg.x, msg.y, msg.z, msg.vx, msg.vy, msg.vz)
            if not self._vehicle_time_ok(msg.time_boot_ms * 1e-3):
                return False
            s.t_s = msg.time_boot_ms * 1e-3
            s.pos_enu_m = frames.ned_to_enu((msg.x, msg.y, msg.z))
            s.vel_enu_m_s = frames.ned_to_enu((msg.vx, msg.vy, msg.vz))
            self.last_position_wall = time.monotonic()
        elif t == "ATTITUDE_QUATERNION":
            return self._fold_attitude_quaternion(msg.time_boot_ms, msg.q1, msg.q2, msg.q3, msg.q4)
        elif t == "ATTITUDE":
            if not self._finite(msg.roll, msg.pitch, msg.yaw):
                self.stats.rx_nan += 1
                return False
            if not math.isfinite(s.t_att_s) or msg.time_boot_ms * 1e-3 > s.t_att_s:
                s.r33_enu_flu = math.cos(msg.roll) * math.cos(msg.pitch)
                s.yaw_enu_rad = frames.yaw_ned_to_enu(msg.yaw)
        elif t == "ATTITUDE_TARGET":
            return self._fold_attitude_target(msg.time_boot_ms, msg.thrust)
        elif t == "HIGHRES_IMU":
            return self._fold_highres_imu(msg.time_usec, msg.xacc, msg.yacc, msg.zacc)
        elif t == "EXTENDED_SYS_STATE":
            s.landed_state = msg.landed_state
        elif t == "COMMAND_ACK":
            self.acks[msg.command] = msg.result
        elif t == "PARAM_VALUE":
            name = msg.param_id if isinstance(msg.param_id, str) else msg.param_id.decode(errors="replace")
            name = name.rstrip("\x00")
            if name in self._params_wanted:  # only what was asked for: the table cannot grow
                self.params[name] = msg.param_value
        return True

    # the state messages, from a message object (_absorb) or straight from the
    # frame (_fold): the fields of mavfast.STATE_FIELDS; False if rejected
    def _fold_attitude_quaternion(self, time_boot_ms: int, q1: float, q2: float, q3: float, q4: float) -> bool:
        q = (q1, q2, q3, q4)
        if not self._finite(q1, q2, q3, q4):
            self.stats.rx_nan += 1
            return False
        if not abs(q1 * q1 + q2 * q2 + q3 * q3 + q4 * q4 - 1.0) <= QUAT_NORM2_TOL:
            return self._implausible("ATTITUDE_QUATERNION", "a quaternion of norm %.6g", math.sqrt(
                q1 * q1 + q2 * q2 + q3 * q3 + q4 * q4))
        s = self.state
        self._q_ned_frd = q
        s.r33_enu_flu = frames.r33_enu_flu(q)
        s.thrust_axis_enu = frames.thrust_axis_enu(q)
        s.yaw_enu_rad = frames.yaw_ned_to_enu(frames.yaw_ned_from_quat_ned_frd(q))
        self._update_specific_force()
        s.t_att_s = time_boot_ms * 1e-3
        return True

    def _fold_attitude_target(self, time_boot_ms: int, thrust: float) -> bool:
        if not math.isfinite(thrust):
            self.stats.rx_nan += 1
            return False
        if not 0.0 <= thrust <= 1.0:
            return self._implausible("ATTITUDE_TARGET", "normalised thrust %.6g", thrust)
        self.state.thrust_norm = thrust
        self.state.t_thrust_s = time_boot_ms * 1e-3
        return True

    def _fold_highres_imu(self, time_usec: int, xacc: float, yacc: float, zacc: float) -> bool:
        if not self._finite(xacc, yacc, zacc):
            self.stats.rx_nan += 1
            return False
        if not (abs(xacc) <= ACC_MAX_M_S2 and abs(yacc) <= ACC_MAX_M_S2 and abs(zacc) <= ACC_MAX_M_S2):
            return self._implausible("HIGHRES_IMU", "acceleration (%.3g, %.3g, %.3g) m/s^2", xacc, yacc, zacc)
        self._specific_force_frd_m_s2 = (xacc, yacc, zacc)
        self._update_specific_force()
        self.state.t_imu_s = time_usec * 1e-6
        return True

    def _implausible(self, what: str, fmt: str, *values) -> bool:
        """Count and (rate-limited) log a message with finite values no PX4
        sends; False (rejected)."""
        self.stats.rx_implausible += 1
        self._warn("implausible", "rejected an implausible %s from the autopilot: " + fmt
                   + " (%d rejected so far)", what, *values, self.stats.rx_implausible)
        return False

    def _update_specific_force(self) -> None:
        """The accelerometer's specific force in the world, by the latest attitude."""
        self.state.specific_force_enu_m_s2 = frames.frd_to_enu_one(self._q_ned_frd, self._specific_force_frd_m_s2)

    # ----- waits -----
    def wait_heartbeat(self, timeout_s: float = 10.0, stop=None, retry_s: float = 5.0) -> bool:
        """Wait for an autopilot's HEARTBEAT and lock onto it: True once locked,
        False as soon as ``stop`` (an Event, or a callable; default
        :attr:`stop_requested`) says so; TimeoutError after ``timeout_s``
        (``inf``: for ever). Logs every ``retry_s`` (then less often) while it waits."""
        t0 = time.monotonic()
        deadline = t0 + timeout_s
        next_log = t0 + retry_s
        while not self.locked:
            if self._stopping(stop):
                return False
            now = time.monotonic()
            if now >= deadline:
                raise TimeoutError(f"no PX4 heartbeat on {self.endpoint} within {timeout_s:g} s")
            if now >= next_log:
                log.warning("no heartbeat from the autopilot on %s for %.0f s; still waiting", self.endpoint, now - t0)
                next_log = now + min(max(retry_s, now - t0), 60.0)
            self.recv(min(0.2, max(deadline - now, 0.0)))
        return True

    def read_param(self, name: str, timeout_s: float = 3.0) -> float | None:
        """PARAM_REQUEST_READ, retried; the float value or None."""
        self.params.pop(name, None)
        self._params_wanted.add(name)
        deadline = time.monotonic() + timeout_s
        next_send = 0.0
        while time.monotonic() < deadline and not self._stopping():
            if time.monotonic() >= next_send:
                self.conn.mav.param_request_read_send(self.target_system, self.target_component, name.encode(), -1)
                next_send = time.monotonic() + 0.5
            self.recv(0.1)
            if name in self.params:
                return self.params[name]
        return None

    # ----- send -----
    def command(self, command: int, *params: float, confirmation: int = 0) -> None:
        """COMMAND_LONG to the locked autopilot; its COMMAND_ACK lands in
        :attr:`acks` (cleared here). ``confirmation`` counts retransmissions
        (:mod:`companion.commands`)."""
        p = list(params) + [0.0] * (7 - len(params))
        self.acks.pop(command, None)
        self.conn.mav.command_long_send(self.target_system, self.target_component, command, confirmation, *p)

    def _set_interval_acked(self, msg_id: int, interval_us: float, wait_s: float) -> int:
        """SET_MESSAGE_INTERVAL, up to three tries within ``wait_s``; the
        MAV_RESULT (-1: no answer, or stopped)."""
        for _ in range(3):
            if self._stopping():
                return -1
            self.command(M.MAV_CMD_SET_MESSAGE_INTERVAL, msg_id, interval_us)
            deadline = time.monotonic() + wait_s / 3
            while M.MAV_CMD_SET_MESSAGE_INTERVAL not in self.acks and time.monotonic() < deadline \
                    and not self._stopping():
                self.recv(0.05)
            if M.MAV_CMD_SET_MESSAGE_INTERVAL in self.acks:
                break
        return self.acks.get(M.MAV_CMD_SET_MESSAGE_INTERVAL, -1)

    def request_control_streams(self, rate_hz: float = 100.0, wait_s: float = 3.0) -> dict[str, int]:
        """Ask PX4 for the state at the control rate, and to stop the
        high-rate streams of this link that the companion does not read
        (:data:`UNREAD_STREAMS`, on this MAVLink instance only: PX4 keeps a
        stream set per instance); returns the ACK results by message name."""
        wanted = {
            "LOCAL_POSITION_NED": M.MAVLINK_MSG_ID_LOCAL_POSITION_NED,
            "ATTITUDE_TARGET": M.MAVLINK_MSG_ID_ATTITUDE_TARGET,
            "HIGHRES_IMU": M.MAVLINK_MSG_ID_HIGHRES_IMU,
            "ATTITUDE_QUATERNION": M.MAVLINK_MSG_ID_ATTITUDE_QUATERNION,
        }
        results = {}
        for name, mid in wanted.items():
            results[name] = self._set_interval_acked(mid, 1e6 / rate_hz, wait_s)
            if self._stopping():
                return results
            if results[name] != M.MAV_RESULT_ACCEPTED:
                log.warning("PX4 did not accept %s at %g Hz (result %s)", name, rate_hz, results[name])
        for name, (mid, needs) in UNREAD_STREAMS.items():
            if needs is not None and results.get(needs) != M.MAV_RESULT_ACCEPTED:
                continue  # the fallback for a stream PX4 would not give at the control rate
            results[name] = self._set_interval_acked(mid, -1, wait_s)
            if self._stopping():
                return results
            if results[name] != M.MAV_RESULT_ACCEPTED:
                log.info("PX4 keeps sending %s on this link (result %s)", name, results[name])
        return results

    def send_setpoint(
        self,
        t_s: float,
        pos_enu_m,
        vel_enu_m_s,
        acc_enu_m_s2,
        yaw_enu_rad: float,
    ) -> None:
        """SET_POSITION_TARGET_LOCAL_NED with position, velocity, acceleration
        and heading, all given in world ENU (``yaw_enu_rad``: body x from
        east, counter-clockwise), sent in NED.

        PX4 adds the acceleration to its velocity loop's output as a
        feedforward; up in ENU is negative z in NED. ``time_boot_ms`` echoes
        the vehicle time of the telemetry this answers (flowsim's lockstep
        matches on it; PX4 ignores it).
        """
        # Python floats, not arrays: this runs every tick
        try:
            (px, py, pz), (vx, vy, vz), (ax, ay, az) = pos_enu_m, vel_enu_m_s, acc_enu_m_s2
        except (TypeError, ValueError):
            raise ValueError(f"a setpoint's position, velocity and acceleration have 3 components: "
                             f"p={pos_enu_m} v={vel_enu_m_s} a={acc_enu_m_s2}") from None
        p, v, a = (float(px), float(py), float(pz)), (float(vx), float(vy), float(vz)), (float(ax), float(ay), float(az))
        yaw = float(yaw_enu_rad)
        if not (self._finite(*p, *v, *a) and math.isfinite(yaw)):
            raise ValueError(f"refusing to send a non-finite setpoint: p={p} v={v} a={a} yaw={yaw_enu_rad}")
        fields = (int(round(t_s * 1000)) & 0xFFFFFFFF, self.target_system, self.target_component,
                  M.MAV_FRAME_LOCAL_NED, TYPEMASK_PVA_YAW, *frames.enu_to_ned_floats(*p),
                  *frames.enu_to_ned_floats(*v), *frames.enu_to_ned_floats(*a), frames.yaw_enu_to_ned(yaw), 0.0)
        if self._setpoint_tx.usable():
            self._log_frame(self._setpoint_tx.send(*fields))  # as pymavlink packs it, without its overhead
        else:  # a signing link
            self.conn.mav.set_position_target_local_ned_send(*fields)
        self.stats.tx_setpoints += 1

    def set_mode_offboard(self, confirmation: int = 0) -> None:
        self.command(M.MAV_CMD_DO_SET_MODE, M.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, PX4_MAIN_OFFBOARD, 0,
                     confirmation=confirmation)

    def arm(self, confirmation: int = 0) -> None:
        self.command(M.MAV_CMD_COMPONENT_ARM_DISARM, 1, confirmation=confirmation)

    def land(self, confirmation: int = 0) -> None:
        self.command(M.MAV_CMD_NAV_LAND, 0, 0, 0, math.nan, math.nan, math.nan, math.nan,
                     confirmation=confirmation)

    def close(self) -> None:
        if self._tlog is not None:
            try:
                self._tlog.close()
            except OSError as exc:
                log.warning("closing the .tlog: %s (frames may be missing at its end)", exc.strerror or exc)
            self._tlog = None
        try:
            self.conn.close()
        except Exception:
            pass
