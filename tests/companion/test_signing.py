"""MAVLink 2 signing: with a key configured, unsigned traffic is refused, and
a forged frame cannot lock the real autopilot's signed stream out."""
from __future__ import annotations

import socket
import time

from pymavlink.dialects.v20 import common as M

from companion.link import VehicleLink
from harness.sitl import FlowsimProcess, SitlPorts, free_udp_port
from udprelay import Relay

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


# ------------------------------------------- a forged far-future timestamp

FS_KEY = bytes(range(1, 33))


def _accepted_within(link: VehicleLink, seconds: float) -> tuple[int, int]:
    """(messages, LOCAL_POSITION_NED) accepted from the autopilot within ``seconds``."""
    n0 = link.stats.rx_messages
    pos = 0
    deadline = time.monotonic() + seconds
    while time.monotonic() < deadline:
        m = link.recv(0.1)
        if m is not None and m.get_type() == "LOCAL_POSITION_NED":
            pos += 1
    return link.stats.rx_messages - n0, pos


def test_a_forged_far_future_signing_timestamp_does_not_lock_the_autopilot_out(tmp_path):
    """pymavlink's check_signature stores a stream's timestamp before checking
    the signature: one badly signed frame with the autopilot's ids and link id
    and a timestamp far in the future would make every genuine frame after it
    'old'. The companion checks in the C library's order (signature first)."""
    ports = SitlPorts()
    cport = free_udp_port()
    relay = Relay(ports.onboard, cport)
    relay.start()
    fs = FlowsimProcess("confined", lockstep=False, speed=1.0, seed=4, ports=ports,
                        extra_args=["--signing-key", FS_KEY.hex()], stderr_path=tmp_path / "fs.err")
    try:
        with fs:
            link = VehicleLink(f"udpin:127.0.0.1:{cport}", signing_key=FS_KEY, allow_unsigned=False)
            try:
                assert link.wait_heartbeat(20.0)
                link.request_control_streams(50.0)
                n, pos = _accepted_within(link, 1.0)
                assert n > 20 and pos > 10, (n, pos)
                streams = link.conn.mav.signing.stream_timestamps
                key = next(k for k in streams if k[1:] == (link.target_system, link.target_component))
                genuine_ts = streams[key]
                # forged: the autopilot's system, component and link id, another
                # key, a timestamp ~2.8 years ahead of the autopilot's clock
                forger = M.MAVLink(None, srcSystem=link.target_system, srcComponent=link.target_component)
                forger.signing.secret_key = bytes(32)[:-1] + b"\x01"
                forger.signing.sign_outgoing = True
                forger.signing.link_id = key[0]
                forger.signing.timestamp = 2**48 - 2
                bad0 = link.stats.rx_bad
                for frame in (M.MAVLink_heartbeat_message(2, 12, 1, 0, 3, 3).pack(forger),
                              M.MAVLink_local_position_ned_message(4_000_000, 0, 0, -50, 0, 0, 0).pack(forger)):
                    relay.inject(frame)
                n, pos = _accepted_within(link, 1.5)
                assert link.stats.rx_bad > bad0, "the forged frames never reached the link"
                assert streams[key] < 2**48 - 100, "a badly signed frame moved the stream's timestamp"
                assert streams[key] > genuine_ts  # the genuine stream goes on
                assert n > 20 and pos > 10, f"the autopilot's signed telemetry is locked out: {n} messages, {pos} positions"
                assert link.state.pos_enu_m[2] < 5.0  # the forged 50 m never flown
            finally:
                link.close()
    finally:
        relay.stop.set()
        relay.join(2)
    err = (tmp_path / "fs.err").read_text(errors="replace")
    assert "Traceback" not in err, err[-2000:]
