"""pymavlink client helpers for the tests."""
from __future__ import annotations

import time

from pymavlink import mavutil


def connect(endpoint: str, timeout_s: float = 15.0):
    """A pymavlink client that has seen flowsim's heartbeat."""
    m = mavutil.mavlink_connection(endpoint, source_system=255, source_component=190, dialect="common")
    hb = m.wait_heartbeat(timeout=timeout_s)
    assert hb is not None, "no heartbeat from flowsim"
    return m


def recv_type(m, types, timeout_s: float = 5.0, cond=None):
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        msg = m.recv_match(type=types, blocking=True, timeout=0.2)
        if msg is not None and (cond is None or cond(msg)):
            return msg
    return None


def command(m, cmd, *params, timeout_s: float = 3.0):
    p = list(params) + [0.0] * (7 - len(params))
    m.mav.command_long_send(1, 1, cmd, 0, *p)
    ack = recv_type(m, "COMMAND_ACK", timeout_s, cond=lambda a: a.command == cmd)
    assert ack is not None, f"no COMMAND_ACK for command {cmd}"
    return ack.result
