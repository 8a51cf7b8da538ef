"""A MAVLink-over-UDP link as PX4 SITL opens one.

PX4 binds a local port (18570 for the GCS link, 14580 for the offboard/API
link), sends to a default remote port on localhost (14550, 14540) and, once
a client talks to it, answers to that first client's address. Each link has its own
MAVLink sequence numbers and its own stream rates.

Malformed input never raises out of here: bad datagrams and bad CRCs are
counted (``stats``) and logged as one-line warnings, rate-limited
(:class:`Throttled`) so that a flood of garbage cannot flood the log. Each
poll reads a bounded number of datagrams, so a flood cannot hold the
simulation's clock either: what the socket buffer cannot hold is dropped by
the kernel, as bytes beyond a serial port's FIFO are.

MAVLink 2 signing (:class:`Signing`), as PX4's MavlinkSignControl does it:
with a key, every frame sent is signed and unsigned or badly signed frames
are refused, except the few PX4 lets through unsigned.
"""
from __future__ import annotations

import errno
import logging
import socket
import time
from dataclasses import dataclass, field

from pymavlink.dialects.v20 import common as mavlink

from flightcore import mavpack, mavsign
from flightcore.mavsign import parse_signing_key, signing_timestamp_now  # noqa: F401 (flowsim.cli imports them here)

#: what a client sends every tick or second, decoded without pymavlink's
#: parser when unsigned and well formed (flightcore.mavpack.decode_frames)
FAST_TYPES = mavpack.FrameLayouts((mavlink.MAVLink_set_position_target_local_ned_message,
                                   mavlink.MAVLink_heartbeat_message))
log = logging.getLogger("flowsim.link")

# A MAVLink 2 frame is at most 280 bytes; one datagram may carry a few.
# Longer datagrams are cut here (and the cut frame counted as truncated).
MAX_DATAGRAM_BYTES = 2048
# Datagrams read per link per poll: the loop polls every few milliseconds,
# so this is far above any real client's rate (about 1e5 datagrams/s).
MAX_DATAGRAMS_PER_POLL = 256
_PACKERS: dict = {}  # message class -> its mavpack.FramePacker, made on first use

# Messages PX4 accepts unsigned while signing is on, on every link: PX4-Autopilot
# src/modules/mavlink/mavlink_sign_control.cpp, `unsigned_messages` (HEARTBEAT for
# link discovery, RADIO_STATUS from radios that cannot sign). Its
# `unsigned_traffic_messages` (ADSB_VEHICLE, COLLISION) pass only on a link
# configured for a traffic receiver; flowsim has none.
UNSIGNED_ACCEPTED = frozenset({mavlink.MAVLINK_MSG_ID_HEARTBEAT, mavlink.MAVLINK_MSG_ID_RADIO_STATUS})

# a SETUP_SIGNING initial timestamp further ahead of the wall clock than this is
# taken as the wall clock (a time jump would lock every other signer out)
MAX_SIGNING_LEAD_S = 86400.0


class Throttled:
    """A warning that a flood cannot turn into a flood of log lines: the first
    ``burst`` lines, then at most one per ``period_s``, each saying how many
    were held back since the one before."""

    def __init__(self, logger: logging.Logger, burst: int = 5, period_s: float = 10.0):
        self.logger = logger
        self.burst = burst
        self.period_s = period_s
        self.count = 0
        self.held = 0
        self._last = -float("inf")

    def warning(self, fmt: str, *args) -> None:
        self.log(logging.WARNING, fmt, *args)

    def info(self, fmt: str, *args) -> None:
        self.log(logging.INFO, fmt, *args)

    def log(self, level: int, fmt: str, *args) -> None:
        self.count += 1
        now = time.monotonic()
        if self.count <= self.burst or now - self._last >= self.period_s:
            if self.held:
                fmt += f" ({self.held} more like it not logged)"
            self.logger.log(level, fmt, *args)
            self._last = now
            self.held = 0
        else:
            self.held += 1


class Signing:
    """MAVLink 2 signing shared by every link of one flowsim.

    PX4 keeps one key for all its MAVLink instances (MavlinkSignControl,
    the key file on the SD card) and one table of signing streams for all of
    them, so that a signed frame cannot be replayed on another link; each
    instance signs with its own link id. flowsim does the same, with the key
    from ``--signing-key`` (not persisted: flowsim has no SD card).

    ``allow_setup``: accept SETUP_SIGNING from a link (``--allow-setup-signing``).
    PX4 (v1.16 on, mavlink_sign_control.cpp ``check_for_signing``) accepts it on
    any link: a key when none is provisioned, a new key or an all-zero key
    (signing off) only in a frame signed with the current key, since with a key
    the parser refuses unsigned frames. flowsim does the same when allowed, and
    ignores SETUP_SIGNING otherwise: on an open UDP port the first sender could
    otherwise provision its own key and lock every other client out.
    """

    def __init__(self, key: bytes | None = None, allow_setup: bool = False):
        if key is not None and len(key) != 32:
            raise ValueError(f"a MAVLink signing key is 32 bytes, got {len(key)}")
        self.key = key if key and any(key) else None  # an all-zero key is "no key", as in PX4
        self.allow_setup = allow_setup
        self.stream_timestamps: dict = {}
        self._links: list[UdpLink] = []
        self._timestamp = signing_timestamp_now()

    @property
    def active(self) -> bool:
        return self.key is not None

    def attach(self, link: "UdpLink") -> None:
        self._links.append(link)
        self._apply(link, len(self._links) - 1)

    def _apply(self, link: "UdpLink", link_id: int) -> None:
        s = link.mav.signing
        # the C library's order of checks, not pymavlink's; PX4's stream table is
        # not emulated (no limit on the number of streams)
        mavsign.install(link.mav, max_streams=None)
        s.link_id = link_id & 0xFF
        s.stream_timestamps = self.stream_timestamps
        if self.key is None:
            s.secret_key = None
            s.sign_outgoing = False
            s.allow_unsigned_callback = None
        else:
            s.secret_key = self.key
            s.sign_outgoing = True
            s.timestamp = max(s.timestamp, self._timestamp)
            s.allow_unsigned_callback = _accept_unsigned

    def set_key(self, key: bytes | None, initial_timestamp: int = 0) -> None:
        """A new key (None or all zero: signing off) for every link."""
        self.key = key if key and any(key) else None
        now = signing_timestamp_now()
        lead_max = now + int(MAX_SIGNING_LEAD_S * 1e5)
        self._timestamp = initial_timestamp if now <= initial_timestamp <= lead_max else now
        self.stream_timestamps.clear()
        for i, link in enumerate(self._links):
            link.mav.signing.timestamp = self._timestamp
            self._apply(link, i)


def _accept_unsigned(mav, msg_id: int) -> bool:
    """pymavlink's allow_unsigned_callback: PX4's accept_unsigned (see UNSIGNED_ACCEPTED)."""
    return msg_id in UNSIGNED_ACCEPTED


@dataclass
class LinkStats:
    rx_datagrams: int = 0
    rx_messages: int = 0
    rx_bad: int = 0  # garbage, bad CRC, unknown or truncated messages
    rx_refused: int = 0  # unsigned or badly signed while signing is on
    tx_messages: int = 0
    tx_errors: int = 0
    rx_by_type: dict = field(default_factory=dict)


class UdpLink:
    """One UDP MAVLink endpoint with PX4's answer-to-sender behaviour."""

    def __init__(
        self,
        name: str,
        bind: tuple[str, int],
        remote: tuple[str, int] | None,
        mode: str,
        sysid: int = 1,
        compid: int = 1,
        signing: Signing | None = None,
    ):
        self.name = name
        self.mode = mode  # "onboard" or "normal" stream set
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.sock.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
        self.sock.bind(bind)
        self.sock.setblocking(False)
        self.remote = remote
        self.mav = mavlink.MAVLink(None, srcSystem=sysid, srcComponent=compid)
        self.mav.robust_parsing = True
        self.stats = LinkStats()
        self.client_sysid: int | None = None
        self.more_waiting = False  # the last receive() stopped at its limit
        self._bad_log = Throttled(log)
        self._refused_log = Throttled(log)
        self._send_log = Throttled(log)
        self.signing = signing
        if signing is not None:
            signing.attach(self)

    @property
    def local_port(self) -> int:
        return self.sock.getsockname()[1]

    def fileno(self) -> int:
        return self.sock.fileno()

    def send(self, msg) -> None:
        """Pack (pymavlink) and send one message, advancing the link's
        sequence number as PX4 does for every message it sends."""
        if self.remote is not None:
            buf = msg.pack(self.mav)
            mavpack.advance(self.mav, buf)
            self.send_raw(buf)

    def send_fields(self, cls, fields: tuple) -> None:
        """:meth:`send` of ``cls(*fields)``, packed by
        :class:`flightcore.mavpack.FramePacker` (the same bytes, a third of
        the time) where the link does not sign."""
        if self.remote is None:
            return
        mav = self.mav
        if mavpack.can_pack(mav):
            packer = _PACKERS.get(cls)
            if packer is None:
                packer = _PACKERS[cls] = mavpack.FramePacker(cls)
            buf = packer.frame(mav, fields)
        else:
            buf = cls(*fields).pack(mav)
        mavpack.advance(mav, buf)
        self.send_raw(buf)

    def send_packed(self, buf, ends: list[int], n: int) -> None:
        """``n`` frames packed with this link's next ``n`` sequence numbers,
        frame j at ``buf[ends[j]:ends[j + 1]]`` (``buf`` a memoryview), one
        datagram each, counted as :meth:`send` counts them."""
        if self.remote is None:
            return
        mav = self.mav
        mav.seq = (mav.seq + n) % 256
        mav.total_packets_sent += n
        mav.total_bytes_sent += ends[n] - ends[0]
        for j in range(n):
            self.send_raw(buf[ends[j]:ends[j + 1]])

    def send_raw(self, buf: bytes) -> None:
        """A frame already packed with this link's sequence numbers."""
        if self.remote is None:
            return
        try:
            self.sock.sendto(buf, self.remote)
            self.stats.tx_messages += 1
        except OSError as exc:
            # nobody listening yet (ECONNREFUSED) is normal for UDP
            self.stats.tx_errors += 1
            if exc.errno not in (errno.ECONNREFUSED, errno.EAGAIN):
                self._send_log.warning("%s: send failed: %s", self.name, exc)

    def _bad(self, what: str) -> None:
        self.stats.rx_bad += 1
        self._bad_log.warning("%s: dropped malformed input (%s); %d so far", self.name, what, self.stats.rx_bad)

    def _refused(self, addr) -> None:
        self.stats.rx_refused += 1
        self._refused_log.warning("%s: refused an unsigned or badly signed frame from %s:%d (signing is on); "
                                  "%d so far", self.name, addr[0], addr[1], self.stats.rx_refused)

    def receive(self, max_datagrams: int = MAX_DATAGRAMS_PER_POLL) -> list:
        """Read what is waiting, at most ``max_datagrams`` datagrams (then
        ``more_waiting`` is True); return the valid messages received."""
        out = []
        self.more_waiting = True
        for _ in range(max_datagrams):
            try:
                data, addr = self.sock.recvfrom(MAX_DATAGRAM_BYTES)
            except BlockingIOError:
                self.more_waiting = False
                break
            except OSError as exc:
                if exc.errno in (errno.ECONNREFUSED, errno.EAGAIN):
                    continue
                self._send_log.warning("%s: receive failed: %s", self.name, exc)
                self.more_waiting = False
                break
            self.stats.rx_datagrams += 1
            # a companion's setpoint stream and heartbeat, unsigned and well formed,
            # without pymavlink's byte-stream parser (the same messages); the rest through it
            msgs = mavpack.decode_frames(self.mav, data, FAST_TYPES)
            if msgs is None:
                try:
                    msgs = self.mav.parse_buffer(data) or []
                except Exception as exc:  # pymavlink raises on some malformed frames
                    self._bad(f"{type(exc).__name__}: {exc}")
                    self._reset_parser()
                    continue
            trusted = None
            for m in msgs:
                if m.get_type() == "BAD_DATA":
                    if "signature" in str(getattr(m, "reason", "")).lower():
                        self._refused(addr)
                    else:
                        self._bad(getattr(m, "reason", "bad data"))
                    continue
                if m.get_srcSystem() == 0:  # no valid sender has system id 0
                    self._bad(f"{m.get_type()} from system id 0")
                    continue
                self.stats.rx_messages += 1
                t = m.get_type()
                self.stats.rx_by_type[t] = self.stats.rx_by_type.get(t, 0) + 1
                out.append(m)
                # with signing on, only a signed frame may pick the client (an
                # unsigned HEARTBEAT passes, but must not divert the telemetry)
                if self.signing is None or not self.signing.active or getattr(m, "_signed", False):
                    trusted = m
            if trusted is not None and self.client_sysid is None:
                # PX4 locks its UDP link onto the first client that talks to it
                self.remote = addr
                self.client_sysid = trusted.get_srcSystem()
                log.info("%s: client system %d at %s:%d", self.name, self.client_sysid, *addr)
            # drop any half frame left over: UDP datagrams carry whole frames
            if self.mav.buf_len() > 0:
                self._bad("truncated frame")
                self._reset_parser()
        return out

    def _reset_parser(self) -> None:
        self.mav.buf = bytearray()
        self.mav.buf_index = 0
        self.mav.expected_length = mavlink.HEADER_LEN_V1 + 2

    def close(self) -> None:
        self.sock.close()
