"""flowsim under hostile input, over loopback UDP against a real process:
hostile command parameters are denied, HEARTBEAT cannot be silenced, garbage
leaves it alive and quiet, and with a signing key an unsigned ARM is refused
while a client signing with the same key flies it."""
from __future__ import annotations

import random
import socket
import struct
import time

import pytest
from pymavlink import mavutil
from pymavlink.dialects.v20 import common as M

from harness.sitl import FlowsimProcess, wait_until
from mavclient import command, connect, recv_type

KEY = bytes(range(1, 33))  # what the companion's [link] signing_key_hex = "0102...20" holds
NAN = float("nan")
INF = float("inf")


def _flowsim(tmp_path, *extra) -> FlowsimProcess:
    """A real-time flowsim on free loopback ports; ``with`` starts and stops it."""
    return FlowsimProcess("confined", lockstep=False, speed=1.0, seed=3, extra_args=list(extra),
                          stderr_path=tmp_path / "flowsim.stderr")


def _stderr(fs: FlowsimProcess) -> str:
    return fs.stderr_path.read_text(errors="replace") if fs.stderr_path.exists() else ""


def _heartbeats(m, window_s: float) -> int:
    n = 0
    deadline = time.monotonic() + window_s
    while time.monotonic() < deadline:
        if m.recv_match(type="HEARTBEAT", blocking=True, timeout=0.1) is not None:
            n += 1
    return n


def test_nan_and_out_of_range_command_parameters_are_denied(tmp_path):
    with _flowsim(tmp_path) as fs:
        m = connect(fs.endpoint)
        for cmd, params in [
            (M.MAV_CMD_COMPONENT_ARM_DISARM, (NAN,)),
            (M.MAV_CMD_COMPONENT_ARM_DISARM, (INF, 21196)),
            (M.MAV_CMD_COMPONENT_ARM_DISARM, (7.0,)),
            (M.MAV_CMD_DO_SET_MODE, (NAN, 6, 0)),
            (M.MAV_CMD_DO_SET_MODE, (1, INF, 0)),
            (M.MAV_CMD_DO_SET_MODE, (1, 1e30, 0)),
            (M.MAV_CMD_SET_MESSAGE_INTERVAL, (NAN, 10000)),
            (M.MAV_CMD_SET_MESSAGE_INTERVAL, (M.MAVLINK_MSG_ID_ATTITUDE, INF)),
            (M.MAV_CMD_GET_MESSAGE_INTERVAL, (-INF,)),
            (M.MAV_CMD_REQUEST_MESSAGE, (NAN,)),
            (M.MAV_CMD_DO_FLIGHTTERMINATION, (NAN,)),
            (M.MAV_CMD_NAV_TAKEOFF, (0, 0, 0, 0, 0, 0, INF)),
            (M.MAV_CMD_NAV_TAKEOFF, (0, 0, 0, 0, 0, 0, 1e30)),
        ]:
            assert command(m, cmd, *params) == M.MAV_RESULT_DENIED, (cmd, params)
        # COMMAND_INT too (x, y are int32; param1..4 and z floats)
        m.mav.command_int_send(1, 1, M.MAV_FRAME_GLOBAL, M.MAV_CMD_DO_SET_MODE, 0, 0, NAN, 4, 0, 0, 0, 0, 0.0)
        ack = recv_type(m, "COMMAND_ACK", cond=lambda a: a.command == M.MAV_CMD_DO_SET_MODE)
        assert ack is not None and ack.result == M.MAV_RESULT_DENIED
        # still disarmed, still answering, heartbeat still coming
        hb = recv_type(m, "HEARTBEAT")
        assert hb is not None and not hb.base_mode & M.MAV_MODE_FLAG_SAFETY_ARMED
        assert command(m, M.MAV_CMD_REQUEST_MESSAGE, M.MAVLINK_MSG_ID_AUTOPILOT_VERSION) == M.MAV_RESULT_ACCEPTED
    err = _stderr(fs)
    assert "Traceback" not in err and "Error" not in err.replace("Errors", ""), err[-2000:]


@pytest.mark.parametrize("interval_us", [-1.0, 0.0, 1.0, 3e9, NAN, -INF])
def test_set_message_interval_cannot_silence_or_speed_up_heartbeat(tmp_path, interval_us):
    with _flowsim(tmp_path) as fs:
        m = connect(fs.endpoint)
        res = command(m, M.MAV_CMD_SET_MESSAGE_INTERVAL, M.MAVLINK_MSG_ID_HEARTBEAT, interval_us)
        assert res in (M.MAV_RESULT_FAILED, M.MAV_RESULT_DENIED)
        # a fuzzed interval on another stream is clamped to the control rate, not more
        assert command(m, M.MAV_CMD_SET_MESSAGE_INTERVAL, M.MAVLINK_MSG_ID_ATTITUDE, 1.0) == M.MAV_RESULT_ACCEPTED
        m.mav.command_long_send(1, 1, M.MAV_CMD_GET_MESSAGE_INTERVAL, 0, M.MAVLINK_MSG_ID_ATTITUDE, 0, 0, 0, 0, 0, 0)
        iv = recv_type(m, "MESSAGE_INTERVAL", cond=lambda x: x.message_id == M.MAVLINK_MSG_ID_ATTITUDE)
        assert iv is not None and iv.interval_us == 10000
        # the longest interval still fits MESSAGE_INTERVAL's int32 (us)
        assert command(m, M.MAV_CMD_SET_MESSAGE_INTERVAL, M.MAVLINK_MSG_ID_ALTITUDE, 3e12) == M.MAV_RESULT_ACCEPTED
        m.mav.command_long_send(1, 1, M.MAV_CMD_GET_MESSAGE_INTERVAL, 0, M.MAVLINK_MSG_ID_ALTITUDE, 0, 0, 0, 0, 0, 0)
        iv = recv_type(m, "MESSAGE_INTERVAL", cond=lambda x: x.message_id == M.MAVLINK_MSG_ID_ALTITUDE)
        assert iv is not None and iv.interval_us == 2**31 - 1
        n = _heartbeats(m, 3.2)
        assert 2 <= n <= 5, f"{n} heartbeats in 3.2 s after SET_MESSAGE_INTERVAL(HEARTBEAT, {interval_us})"


def _frame(rng: random.Random, mav: M.MAVLink) -> bytes:
    """One hostile datagram: random bytes, a truncated or CRC-broken frame, a
    valid frame of a random message with random payload bytes, or a command
    with NaN/inf parameters."""
    kind = rng.randrange(5)
    if kind == 0:
        return rng.randbytes(rng.randrange(1, 300))
    ids = list(M.mavlink_map)
    if kind == 4:
        bad = [NAN, INF, -INF, 1e38, -1.0, 0.0, 3e9]
        cmd = rng.choice([400, 176, 511, 512, 520, 185, 22, 21, 20, 17, rng.randrange(65536)])
        msg = M.MAVLink_command_long_message(1, rng.choice([0, 1]), cmd, 0, *[rng.choice(bad) for _ in range(7)])
        return msg.pack(mav)
    # a valid frame whose payload bytes are random, CRC recomputed
    msg_id = rng.choice(ids)
    cls = M.mavlink_map[msg_id]
    payload = rng.randbytes(cls.unpacker.size)
    hdr = struct.pack("<BBBBBBBHB", 0xFD, len(payload), 0, 0, rng.randrange(256), rng.randrange(256), rng.randrange(256),
                      msg_id & 0xFFFF, msg_id >> 16)
    from pymavlink.generator.mavcrc import x25crc
    crc = x25crc(hdr[1:] + payload)
    crc.accumulate(bytes([cls.crc_extra]))
    frame = hdr + payload + struct.pack("<H", crc.crc)
    if kind == 1:
        return frame[: rng.randrange(1, len(frame))]  # truncated
    if kind == 2:
        return frame[:-2] + bytes([frame[-2] ^ 0x5A, frame[-1]])  # bad CRC
    return frame


def test_a_burst_of_garbage_leaves_flowsim_alive_and_quiet(tmp_path):
    with _flowsim(tmp_path) as fs:
        m = connect(fs.endpoint)
        g = connect(fs.gcs_endpoint)
        for c in (m, g):  # talk first: PX4 (and flowsim) answer the first client that talks
            c.mav.heartbeat_send(M.MAV_TYPE_GCS, M.MAV_AUTOPILOT_INVALID, 0, 0, 0)
        time.sleep(0.2)
        rng = random.Random(33)
        mav = M.MAVLink(None, srcSystem=200, srcComponent=1)
        s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        targets = [("127.0.0.1", fs.ports.onboard_local), ("127.0.0.1", fs.ports.gcs_local)]
        t0 = time.monotonic()
        for i in range(4000):
            s.sendto(_frame(rng, mav), targets[i % 2])
            if i % 200 == 199:
                time.sleep(0.01)  # within the socket buffers: flowsim must read all of it
                m.recv_match(blocking=False)  # keep the client sockets drained
                g.recv_match(blocking=False)
        s.close()
        assert fs.proc.poll() is None, fs.exit_report()
        # heartbeat at ~1 Hz on both links right after; the vehicle clock at real time
        n = _heartbeats(m, 3.2)
        assert 2 <= n <= 5, n
        assert recv_type(g, "HEARTBEAT") is not None
        a = recv_type(m, "ATTITUDE")
        time.sleep(1.0)
        b = recv_type(m, "ATTITUDE", cond=lambda x: x.time_boot_ms > a.time_boot_ms + 900)
        assert b is not None, "the vehicle clock fell behind real time"
        assert time.monotonic() - t0 < 30
    err = _stderr(fs)
    assert "Traceback" not in err and "error handling" not in err, err[-3000:]
    # rate-limited: a few warning lines, not one per bad frame (the INFO lines
    # are the vehicle's events: the fuzz's valid LAND/TAKEOFF/RTL commands)
    warnings = [ln for ln in err.splitlines() if " WARNING: " in ln]
    assert 0 < len(warnings) < 60, "\n".join(warnings[-60:])


def _signed_client(endpoint: str, key: bytes):
    m = mavutil.mavlink_connection(endpoint, source_system=255, source_component=190, dialect="common")
    m.setup_signing(key, sign_outgoing=True, allow_unsigned_callback=lambda *a: False)
    return m


def _arm_and_watch(m, timeout_s: float = 3.0):
    m.mav.command_long_send(1, 1, M.MAV_CMD_COMPONENT_ARM_DISARM, 0, 1, 0, 0, 0, 0, 0, 0)
    return recv_type(m, "COMMAND_ACK", timeout_s, cond=lambda a: a.command == M.MAV_CMD_COMPONENT_ARM_DISARM)


def test_with_a_signing_key_unsigned_arm_is_refused_and_signed_arm_flies(tmp_path):
    with _flowsim(tmp_path, "--signing-key", KEY.hex()) as fs:
        # an unsigned client sees the (signed) heartbeat, but its ARM is dropped
        # without an answer, as PX4 drops unsigned messages
        u = connect(fs.endpoint)
        hb = recv_type(u, "HEARTBEAT")
        assert hb is not None and hb.get_signed() is False  # pymavlink without the key cannot check it
        assert _arm_and_watch(u, 2.0) is None
        # a spoofed MAVLink 1 ARM and one signed with another key: dropped too
        s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        v1 = M.MAVLink(None, srcSystem=255, srcComponent=190)
        v1.WIRE_PROTOCOL_VERSION = "1.0"
        frames = [M.MAVLink_command_long_message(1, 1, 400, 0, 1, 21196, 0, 0, 0, 0, 0).pack(v1, force_mavlink1=True)]
        other = M.MAVLink(None, srcSystem=255, srcComponent=190)
        other.signing.secret_key = bytes(32)[:-1] + b"\x01"
        other.signing.sign_outgoing = True
        other.signing.timestamp = int((time.time() - 1420070400) * 1e5)
        frames.append(M.MAVLink_command_long_message(1, 1, 400, 0, 1, 21196, 0, 0, 0, 0, 0).pack(other))
        for f in frames:
            s.sendto(f, ("127.0.0.1", fs.ports.onboard_local))
        s.close()
        hb = recv_type(u, "HEARTBEAT")
        time.sleep(0.5)
        hb = recv_type(u, "HEARTBEAT")
        assert hb is not None and not hb.base_mode & M.MAV_MODE_FLAG_SAFETY_ARMED
        u.close()

        # the GCS link with the key: its heartbeat verifies, and its ARM is obeyed
        g = _signed_client(fs.gcs_endpoint, KEY)
        hb = recv_type(g, "HEARTBEAT", 5.0)
        assert hb is not None and hb.get_signed(), "flowsim's heartbeat is not signed with the key"
        ack = _arm_and_watch(g)
        assert ack is not None and ack.result == M.MAV_RESULT_ACCEPTED
        assert recv_type(g, "HEARTBEAT", cond=lambda h: h.base_mode & M.MAV_MODE_FLAG_SAFETY_ARMED) is not None
    err = _stderr(fs)
    assert "Traceback" not in err and "signing on" in err, err[-2000:]


def test_setup_signing_is_ignored_unless_allowed(tmp_path):
    with _flowsim(tmp_path) as fs:
        m = connect(fs.endpoint)
        m.mav.setup_signing_send(1, 1, list(KEY), int((time.time() - 1420070400) * 1e5))
        time.sleep(0.3)
        # unsigned still obeyed. Sent as the command protocol has a client send it: again,
        # with confirmation + 1, when no COMMAND_ACK came (pymavlink's client here has been
        # seen to miss the first one; a raw socket always gets it)
        results = []
        for confirmation in range(3):
            m.mav.command_long_send(1, 1, M.MAV_CMD_COMPONENT_ARM_DISARM, confirmation, 0, 0, 0, 0, 0, 0, 0)
            ack = recv_type(m, "COMMAND_ACK", 1.5, cond=lambda a: a.command == M.MAV_CMD_COMPONENT_ARM_DISARM)
            if ack is not None:
                results.append(ack.result)
                break
        assert results == [M.MAV_RESULT_ACCEPTED]
    assert "SETUP_SIGNING ignored" in _stderr(fs)

    with _flowsim(tmp_path, "--allow-setup-signing") as fs:
        m = connect(fs.endpoint)
        m.mav.setup_signing_send(1, 1, list(KEY), int((time.time() - 1420070400) * 1e5))
        assert wait_until(lambda: "signing key set" in _stderr(fs), 3.0)
        # from now on an unsigned command goes unanswered; a signed one is obeyed
        m.mav.command_long_send(1, 1, M.MAV_CMD_COMPONENT_ARM_DISARM, 0, 0, 0, 0, 0, 0, 0, 0)
        assert recv_type(m, "COMMAND_ACK", 1.5) is None
        m.close()
        s = _signed_client(fs.endpoint, KEY)
        assert recv_type(s, "HEARTBEAT", 5.0, cond=lambda h: h.get_signed()) is not None
        s.mav.command_long_send(1, 1, M.MAV_CMD_COMPONENT_ARM_DISARM, 0, 0, 0, 0, 0, 0, 0, 0)
        ack = recv_type(s, "COMMAND_ACK", 3.0)
        assert ack is not None and ack.result == M.MAV_RESULT_ACCEPTED


def test_signing_key_flag_refuses_bad_keys_with_one_line(tmp_path):
    import subprocess
    import sys

    bad = tmp_path / "key.txt"
    bad.write_text("not a key\n")
    for arg in ["abc", "zz" * 32, str(bad), str(tmp_path / "missing")]:
        p = subprocess.run([sys.executable, "-m", "flowsim", "--signing-key", arg, "--no-log", "--duration", "0.1"],
                           capture_output=True, text=True, timeout=60)
        assert p.returncode == 2 and "Traceback" not in p.stderr and "--signing-key" in p.stderr, (arg, p.stderr)
    good = tmp_path / "key.hex"
    good.write_text(KEY.hex() + "\n")
    from flowsim.cli import _signing_key

    assert _signing_key(str(good)) == KEY == _signing_key(KEY.hex())
