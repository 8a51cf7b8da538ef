"""MAVLink 2 signing: with a key configured, unsigned traffic is refused."""
from __future__ import annotations

import socket
import time

from pymavlink.dialects.v20 import common as M

from companion.link import VehicleLink
from companion.sitl import free_udp_port

KEY = bytes(range(32))


def _heartbeat(sign_key: bytes | None) -> bytes:
    mav = M.MAVLink(None, srcSystem=1, srcComponent=1)
    if sign_key is not None:
        mav.signing.secret_key = sign_key
        mav.signing.sign_outgoing = True
        mav.signing.link_id = 0
        mav.signing.timestamp = int(time.time() * 1e5)
    return M.MAVLink_heartbeat_message(2, 12, 1, 0, 3, 3).pack(mav)


def _seen_autopilot(key_on_link, frame) -> bool:
    port = free_udp_port()
    link = VehicleLink(f"udpin:127.0.0.1:{port}", signing_key=key_on_link)
    s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    try:
        for _ in range(5):
            s.sendto(frame, ("127.0.0.1", port))
        deadline = time.monotonic() + 1.0
        while time.monotonic() < deadline and link.target_system is None:
            link.recv(0.1)
        return link.target_system is not None
    finally:
        link.close()
        s.close()


def test_signed_link_refuses_unsigned_and_wrongly_signed_traffic():
    assert _seen_autopilot(None, _heartbeat(None))  # no signing: accepted
    assert _seen_autopilot(KEY, _heartbeat(KEY))  # signed with our key: accepted
    assert not _seen_autopilot(KEY, _heartbeat(None))  # unsigned: refused
    assert not _seen_autopilot(KEY, _heartbeat(bytes(32)))  # another key: refused
