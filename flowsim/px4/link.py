"""A MAVLink-over-UDP link as PX4 SITL opens one.

PX4 binds a local port (18570 for the GCS link, 14580 for the offboard/API
link), sends to a default remote port on localhost (14550, 14540) and, once
a client talks to it, answers to that first client's address. Each link has its own
MAVLink sequence numbers and its own stream rates.

Malformed input never raises out of here: bad datagrams and bad CRCs are
counted (``stats``) and the first few are logged.
"""
from __future__ import annotations

import errno
import logging
import socket
from dataclasses import dataclass, field

from pymavlink.dialects.v20 import common as mavlink

log = logging.getLogger("flowsim.link")


@dataclass
class LinkStats:
    rx_datagrams: int = 0
    rx_messages: int = 0
    rx_bad: int = 0  # garbage, bad CRC, unknown or truncated messages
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

    @property
    def local_port(self) -> int:
        return self.sock.getsockname()[1]

    def fileno(self) -> int:
        return self.sock.fileno()

    def send(self, msg) -> None:
        if self.remote is not None:
            self.send_raw(msg.pack(self.mav))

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
                log.warning("%s: send failed: %s", self.name, exc)

    def _bad(self, what: str) -> None:
        self.stats.rx_bad += 1
        if self.stats.rx_bad <= 5 or self.stats.rx_bad % 1000 == 0:
            log.warning("%s: dropped malformed input (%s); %d so far", self.name, what, self.stats.rx_bad)

    def receive(self) -> list:
        """Drain the socket; return the valid messages received."""
        out = []
        while True:
            try:
                data, addr = self.sock.recvfrom(65535)
            except BlockingIOError:
                break
            except OSError as exc:
                if exc.errno in (errno.ECONNREFUSED, errno.EAGAIN):
                    continue
                log.warning("%s: receive failed: %s", self.name, exc)
                break
            self.stats.rx_datagrams += 1
            try:
                msgs = self.mav.parse_buffer(data) or []
            except Exception as exc:  # pymavlink raises on some malformed frames
                self._bad(f"{type(exc).__name__}: {exc}")
                self._reset_parser()
                continue
            good = False
            for m in msgs:
                if m.get_type() == "BAD_DATA":
                    self._bad(getattr(m, "reason", "bad data"))
                    continue
                if m.get_srcSystem() == 0:  # no valid sender has system id 0
                    self._bad(f"{m.get_type()} from system id 0")
                    continue
                good = True
                self.stats.rx_messages += 1
                t = m.get_type()
                self.stats.rx_by_type[t] = self.stats.rx_by_type.get(t, 0) + 1
                out.append(m)
            if good and self.client_sysid is None:
                # PX4 locks its UDP link onto the first client that talks to it
                self.remote = addr
                self.client_sysid = out[-1].get_srcSystem()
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
