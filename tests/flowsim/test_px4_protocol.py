"""flowsim looks like PX4 to a real MAVLink client (pymavlink over UDP)."""
from __future__ import annotations

import math
import socket
import struct
import time

from pymavlink import mavutil
from pymavlink.generator.mavcrc import x25crc

from mavclient import command, connect, recv_type

M = mavutil.mavlink


def test_heartbeat_is_a_px4_quadrotor_with_named_modes(flowsim_rt):
    m = connect(flowsim_rt.endpoint)
    hb = recv_type(m, "HEARTBEAT")
    assert hb.type == M.MAV_TYPE_QUADROTOR
    assert hb.autopilot == M.MAV_AUTOPILOT_PX4
    assert hb.base_mode & M.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED
    assert hb.system_status == M.MAV_STATE_STANDBY
    # pymavlink's (and so MAVProxy's) PX4 mode mapping names the boot mode
    assert mavutil.mode_string_v10(hb) == "LOITER"
    assert hb.custom_mode == 50593792  # AUTO.LOITER as PX4 encodes it
    # the GCS link too
    g = connect(flowsim_rt.gcs_endpoint)
    assert recv_type(g, "HEARTBEAT").autopilot == M.MAV_AUTOPILOT_PX4


def test_every_frame_sent_advances_the_link_s_sequence_number(flowsim_rt):
    # PX4's MAVLink library numbers every frame it sends on a channel (mod 256); a
    # client's loss statistics (MAVSDK's, QGroundControl's, pymavlink's) count the gaps
    m = connect(flowsim_rt.endpoint)
    seqs = []
    deadline = time.monotonic() + 10.0
    while len(seqs) < 400 and time.monotonic() < deadline:
        msg = m.recv_match(blocking=True, timeout=0.2)
        if msg is not None and msg.get_srcSystem() == 1 and msg.get_srcComponent() == 1:
            seqs.append(msg.get_seq())
    assert len(seqs) == 400
    assert all((b - a) % 256 == 1 for a, b in zip(seqs, seqs[1:])), seqs[:40]


def test_mode_changes_show_in_heartbeat_with_px4_names(flowsim_rt):
    m = connect(flowsim_rt.endpoint)
    # no RC: Position needs manual control, so PX4 refuses it and says why (STATUSTEXT)
    assert command(m, M.MAV_CMD_DO_SET_MODE, M.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, 3, 0) == M.MAV_RESULT_TEMPORARILY_REJECTED
    st = recv_type(m, "STATUSTEXT", cond=lambda s: "Position" in s.text)
    assert st is not None and st.text == "Switching to Position is currently not available\t"
    assert st.severity == M.MAV_SEVERITY_CRITICAL
    # OFFBOARD without a setpoint stream is refused, as PX4 does
    assert command(m, M.MAV_CMD_DO_SET_MODE, M.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, 6, 0) == M.MAV_RESULT_TEMPORARILY_REJECTED
    # AUTO.LAND is always accepted; base_mode carries PX4's auto-mode bits
    assert command(m, M.MAV_CMD_NAV_LAND) == M.MAV_RESULT_ACCEPTED
    hb = recv_type(m, "HEARTBEAT", cond=lambda h: h.custom_mode == 100925440)
    assert hb is not None and mavutil.mode_string_v10(hb) == "LAND"
    auto = M.MAV_MODE_FLAG_AUTO_ENABLED | M.MAV_MODE_FLAG_GUIDED_ENABLED | M.MAV_MODE_FLAG_STABILIZE_ENABLED
    assert hb.base_mode & auto == auto


def test_requests_intervals_and_unsupported_commands(flowsim_rt):
    m = connect(flowsim_rt.endpoint)
    # REQUEST_MESSAGE: ACCEPTED, then the message
    assert command(m, M.MAV_CMD_REQUEST_MESSAGE, M.MAVLINK_MSG_ID_AUTOPILOT_VERSION) == M.MAV_RESULT_ACCEPTED
    av = recv_type(m, "AUTOPILOT_VERSION")
    assert av is not None
    assert av.capabilities & M.MAV_PROTOCOL_CAPABILITY_SET_POSITION_TARGET_LOCAL_NED
    assert av.capabilities & M.MAV_PROTOCOL_CAPABILITY_MAVLINK2
    assert not av.capabilities & M.MAV_PROTOCOL_CAPABILITY_FTP
    assert command(m, M.MAV_CMD_REQUEST_MESSAGE, M.MAVLINK_MSG_ID_HOME_POSITION) == M.MAV_RESULT_ACCEPTED
    assert recv_type(m, "HOME_POSITION") is not None
    # an unknown command is answered, not ignored
    assert command(m, M.MAV_CMD_DO_SET_SERVO, 1, 1500) == M.MAV_RESULT_UNSUPPORTED
    # PROTOCOL_VERSION (300; not in pymavlink's common dialect: it arrives as an unknown id)
    assert command(m, M.MAV_CMD_REQUEST_PROTOCOL_VERSION) == M.MAV_RESULT_ACCEPTED
    pv = recv_type(m, "UNKNOWN_300")
    assert pv is not None and pv.get_msgbuf()[10:12] == (200).to_bytes(2, "little")
    # speed, home and mission commands PX4 takes; a NaN speed or no mission is refused
    assert command(m, M.MAV_CMD_DO_CHANGE_SPEED, 1, 2.0, -1) == M.MAV_RESULT_ACCEPTED
    assert command(m, M.MAV_CMD_DO_CHANGE_SPEED, 1, math.nan, -1) == M.MAV_RESULT_DENIED
    assert command(m, M.MAV_CMD_DO_SET_HOME, 0, 0, 0, 0, 47.397751, 8.545594, 488.5) == M.MAV_RESULT_ACCEPTED
    assert command(m, M.MAV_CMD_REQUEST_MESSAGE, M.MAVLINK_MSG_ID_HOME_POSITION) == M.MAV_RESULT_ACCEPTED
    home = recv_type(m, "HOME_POSITION", cond=lambda h: abs(h.x - 1.0) < 0.05)
    assert home is not None and abs(home.z + 0.5) < 0.01 and abs(home.latitude - 473977510) <= 1
    assert command(m, M.MAV_CMD_MISSION_START) == M.MAV_RESULT_TEMPORARILY_REJECTED
    st = m.messages.get("STATUSTEXT")  # sent just before the COMMAND_ACK (Commander.cpp)
    assert st is not None and st.text == "Mission start denied! No valid mission\t"
    # hostile mission uploads end in PX4's MISSION_ACK errors, and the mission stays empty
    def upload(count, *item):
        m.mav.mission_count_send(1, 1, count, 0)
        if item:
            assert recv_type(m, "MISSION_REQUEST_INT", cond=lambda r: r.seq == 0) is not None
            m.mav.mission_item_int_send(1, 1, 0, M.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT, *item)
        return recv_type(m, "MISSION_ACK").type
    assert upload(65535) == M.MAV_MISSION_NO_SPACE
    assert upload(1, M.MAV_CMD_NAV_LOITER_TO_ALT, 0, 1, 0, 0, 0, 0, 473977420, 85455940, 2.0) == M.MAV_MISSION_UNSUPPORTED
    st = m.messages.get("STATUSTEXT")  # sent just before the MISSION_ACK (mavlink_mission.cpp)
    assert st is not None and st.text == "IGN MISSION_ITEM: Invalid item\t" and st.severity == M.MAV_SEVERITY_CRITICAL
    assert upload(1, M.MAV_CMD_NAV_WAYPOINT, 0, 1, 0, 0, 0, 0, 950000000, 85455940, 2.0) == M.MAV_MISSION_INVALID_PARAM5_X
    assert upload(1, M.MAV_CMD_NAV_WAYPOINT, 0, 1, 0, 0, 0, 0, 473977420, 85455940, math.nan) == M.MAV_MISSION_INVALID_PARAM7
    m.mav.mission_request_list_send(1, 1, 0)
    assert recv_type(m, "MISSION_COUNT").count == 0
    # SET_MESSAGE_INTERVAL: LOCAL_POSITION_NED from 30 Hz to 100 Hz (vehicle time)
    def rate(name, n=40):
        first = recv_type(m, name)
        t0 = first.time_boot_ms
        for _ in range(n):
            last = recv_type(m, name)
        return n / ((last.time_boot_ms - t0) * 1e-3)
    assert 25 < rate("LOCAL_POSITION_NED") < 35
    assert command(m, M.MAV_CMD_SET_MESSAGE_INTERVAL, M.MAVLINK_MSG_ID_LOCAL_POSITION_NED, 10000) == M.MAV_RESULT_ACCEPTED
    assert 95 < rate("LOCAL_POSITION_NED", 100) < 105


def _raw_value(msg) -> bytes:
    """The four bytes of PARAM_VALUE.param_value as they came on the wire."""
    buf = msg.get_msgbuf()
    hdr = 10 if buf[0] == 0xFD else 6
    return bytes(buf[hdr:hdr + 4])


def _param_set_int(m, name: bytes, value: int) -> None:
    """PARAM_SET with an INT32 packed bytewise, built from bytes: a float
    round trip would flush the denormal to zero in a process with FTZ on
    (pytest has it once a -ffast-math kernel, e.g. lbmpy's, is loaded)."""
    msg = M.MAVLink_param_set_message(1, 1, name, 0.0, M.MAV_PARAM_TYPE_INT32)
    buf = bytearray(msg.pack(m.mav))
    hdr = 10 if buf[0] == 0xFD else 6  # MAVLink 2 or 1 framing, whichever the client speaks
    buf[hdr:hdr + 4] = struct.pack("<i", value)
    crc = x25crc(bytes(buf[1:-2]))
    crc.accumulate(bytes([M.MAVLink_param_set_message.crc_extra]))
    buf[-2:] = struct.pack("<H", crc.crc)
    m.write(bytes(buf))


def test_parameter_protocol_with_px4_int_packing(flowsim_rt):
    m = connect(flowsim_rt.endpoint)
    m.mav.param_request_read_send(1, 1, b"MPC_THR_HOVER", -1)
    pv = recv_type(m, "PARAM_VALUE", cond=lambda p: p.param_id == "MPC_THR_HOVER")
    assert pv is not None and abs(pv.param_value - 0.5) < 1e-6 and pv.param_type == M.MAV_PARAM_TYPE_REAL32
    # INT32 values travel bytewise in the float field, as PX4 sends them
    m.mav.param_request_read_send(1, 1, b"SYS_AUTOSTART", -1)
    pv = recv_type(m, "PARAM_VALUE", cond=lambda p: p.param_id == "SYS_AUTOSTART")
    assert pv.param_type == M.MAV_PARAM_TYPE_INT32
    assert struct.unpack("<i", _raw_value(pv))[0] == 4001
    _param_set_int(m, b"COM_OBL_RC_ACT", 4)
    pv = recv_type(m, "PARAM_VALUE", cond=lambda p: p.param_id == "COM_OBL_RC_ACT" and _raw_value(p) == struct.pack("<i", 4))
    assert pv is not None, "PARAM_SET was not applied or not echoed"
    m.mav.param_request_read_send(1, 1, b"COM_OBL_RC_ACT", -1)
    pv = recv_type(m, "PARAM_VALUE", cond=lambda p: p.param_id == "COM_OBL_RC_ACT")
    assert struct.unpack("<i", _raw_value(pv))[0] == 4
    # the whole list, with count and indices
    m.mav.param_request_list_send(1, 1)
    seen = {}
    deadline = time.monotonic() + 5
    while time.monotonic() < deadline:
        p = recv_type(m, "PARAM_VALUE", 1.0)
        if p is None:
            break
        seen[p.param_index] = p
        if len(seen) == p.param_count:
            break
    assert seen and len(seen) == next(iter(seen.values())).param_count
    assert "MPC_Z_VEL_P_ACC" in {p.param_id for p in seen.values()}


def test_garbage_datagrams_are_counted_and_flowsim_keeps_answering(flowsim_rt):
    m = connect(flowsim_rt.endpoint)
    s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    target = ("127.0.0.1", flowsim_rt.ports.onboard_local)
    good = M.MAVLink_heartbeat_message(6, 8, 0, 0, 0, 3).pack(M.MAVLink(None, 255, 190))
    bad_crc = good[:-1] + bytes([good[-1] ^ 0xFF])
    junk = [b"", b"\x00" * 300, b"\xfd" + b"\xff" * 40, good[:-3], bad_crc, bytes(range(256))]
    for _ in range(20):
        for j in junk:
            s.sendto(j, target)
    time.sleep(0.5)
    st = recv_type(m, "SYS_STATUS", cond=lambda x: x.errors_comm > 0)
    assert st is not None, "malformed input was not counted (SYS_STATUS.errors_comm)"
    assert st.errors_comm >= 20
    # still alive and answering commands
    assert command(m, M.MAV_CMD_REQUEST_MESSAGE, M.MAVLINK_MSG_ID_AUTOPILOT_VERSION) == M.MAV_RESULT_ACCEPTED
    assert flowsim_rt.proc.poll() is None


def _stream_setpoint(m, z_up, t_ms=0, type_mask=M.POSITION_TARGET_TYPEMASK_YAW_RATE_IGNORE, frame=M.MAV_FRAME_LOCAL_NED, afz=0.0):
    m.mav.set_position_target_local_ned_send(t_ms, 1, 1, frame, type_mask, 0, 0, -z_up, 0, 0, 0, 0, 0, afz, 0, 0)


def _drain(m, seconds):
    end = time.monotonic() + seconds
    while time.monotonic() < end:
        m.recv_match(blocking=True, timeout=max(end - time.monotonic(), 0.001))


def _fly_offboard(m, z_up, seconds, period_s=0.02):
    """Stream setpoints at 50 Hz (wall); switch to OFFBOARD and arm (retrying
    as a client must: PX4 refuses to arm before its estimator is ready);
    then hold for `seconds` more."""
    t0 = time.monotonic()
    t_last_cmd = t0
    t_armed = None
    while t_armed is None or time.monotonic() - t_armed < seconds:
        assert time.monotonic() - t0 < 20, "could not switch to OFFBOARD and arm"
        _stream_setpoint(m, z_up)
        hb = m.messages.get("HEARTBEAT")
        now = time.monotonic()
        if t_armed is None and now - t0 > 0.6 and now - t_last_cmd > 0.3:
            t_last_cmd = now
            if hb is None or hb.custom_mode != 393216:
                m.mav.command_long_send(1, 1, M.MAV_CMD_DO_SET_MODE, 0, 1, 6, 0, 0, 0, 0, 0)
            elif not hb.base_mode & M.MAV_MODE_FLAG_SAFETY_ARMED:
                m.mav.command_long_send(1, 1, M.MAV_CMD_COMPONENT_ARM_DISARM, 0, 1, 0, 0, 0, 0, 0, 0)
            else:
                t_armed = now
        _drain(m, period_s)


def _set_real_param(m, name: str, value: float) -> None:
    """PARAM_SET of a REAL32, waiting for PX4's echo."""
    m.mav.param_set_send(1, 1, name.encode(), value, M.MAV_PARAM_TYPE_REAL32)
    pv = recv_type(m, "PARAM_VALUE", cond=lambda p: p.param_id == name and abs(p.param_value - value) < 1e-6)
    assert pv is not None, f"PARAM_SET {name}={value} was not applied or not echoed"


# The tests below stream setpoints from this process at 50 Hz of wall time to
# flowsim running at twice real time. PX4's default COM_OF_LOSS_T (1 s) is
# 0.5 s of wall time: on a loaded two-core machine the test process can stall
# that long, and the failsafe then fires while the test still streams. They
# set a longer timeout through the parameter protocol, as a user would.
OF_LOSS_T_S = 3.0


def test_offboard_loss_without_rc_holds_then_lands_per_the_parameters(flowsim_rt):
    m = connect(flowsim_rt.endpoint)
    _set_real_param(m, "COM_OF_LOSS_T", OF_LOSS_T_S)
    _set_real_param(m, "COM_FAIL_ACT_T", 2.0)
    _param_set_int(m, b"COM_POSCTL_NAVL", 1)  # Position without RC -> Land (failsafe.cpp checkModeFallback)
    assert recv_type(m, "PARAM_VALUE", cond=lambda p: p.param_id == "COM_POSCTL_NAVL" and _raw_value(p) == struct.pack("<i", 1))
    _fly_offboard(m, 1.0, 3.0)  # 6 s of vehicle time at 2x
    # the stop, in vehicle time: the last position drained alongside the last setpoint
    # (waiting for the next heartbeat first would put it up to a period late)
    t_stop_ms = m.messages["LOCAL_POSITION_NED"].time_boot_ms
    hb = recv_type(m, "HEARTBEAT")
    assert hb.custom_mode == 393216 and hb.base_mode & M.MAV_MODE_FLAG_SAFETY_ARMED
    lp = recv_type(m, "LOCAL_POSITION_NED")
    assert -lp.z > 0.6, "the offboard setpoint did not lift the vehicle"
    # stop streaming: COM_OBL_RC_ACT 0 asks for Position, which cannot run without RC; PX4
    # holds for COM_FAIL_ACT_T, telling why, then lands
    hb = recv_type(m, "HEARTBEAT", 8.0, cond=lambda h: h.custom_mode != 393216)
    assert hb is not None, "no failsafe after the setpoints stopped"
    assert hb.custom_mode == 50593792  # AUTO.LOITER (Hold)
    assert hb.system_status == M.MAV_STATE_CRITICAL
    lp2 = recv_type(m, "LOCAL_POSITION_NED")
    elapsed = (lp2.time_boot_ms - t_stop_ms) * 1e-3
    # the failsafe is seen at the next heartbeat (1 Hz), so up to a period late; a
    # timeout that were still PX4's 1 s would show as 1-2 s
    assert OF_LOSS_T_S - 0.5 < elapsed <= OF_LOSS_T_S + 1.5, f"failsafe after {elapsed:.2f} s of vehicle time"
    assert -lp2.z > 0.6, "the vehicle should hold, not fall"
    hb = recv_type(m, "HEARTBEAT", 5.0, cond=lambda h: h.custom_mode == 100925440)  # AUTO.LAND
    assert hb is not None, "Hold did not end in Land after COM_FAIL_ACT_T"
    lp3 = recv_type(m, "LOCAL_POSITION_NED")
    assert 1.0 < (lp3.time_boot_ms - lp2.time_boot_ms) * 1e-3 < 4.0
    st = m.messages.get("STATUSTEXT")  # the last one pymavlink saw
    assert st is not None and st.text == "Failsafe activated\t", st


def test_setpoint_semantics_force_frame_and_acceleration_feedforward(flowsim_rt):
    m = connect(flowsim_rt.endpoint)
    _set_real_param(m, "COM_OF_LOSS_T", OF_LOSS_T_S)
    command(m, M.MAV_CMD_SET_MESSAGE_INTERVAL, M.MAVLINK_MSG_ID_POSITION_TARGET_LOCAL_NED, 20000)
    _fly_offboard(m, 1.0, 1.5)
    # a valid setpoint with an acceleration feedforward shows up in PX4's target
    for _ in range(10):
        _stream_setpoint(m, 1.2, afz=-0.5)
        _drain(m, 0.02)
    tgt = recv_type(m, "POSITION_TARGET_LOCAL_NED", cond=lambda t: abs(t.z + 1.2) < 0.05)
    assert tgt is not None and abs(tgt.afz + 0.5) < 1e-3
    # acceleration with the FORCE bit: PX4 drops the whole message (target unchanged)
    for _ in range(10):
        _stream_setpoint(m, 1.6, type_mask=M.POSITION_TARGET_TYPEMASK_YAW_RATE_IGNORE | M.POSITION_TARGET_TYPEMASK_FORCE_SET)
        _stream_setpoint(m, 1.2, frame=M.MAV_FRAME_GLOBAL_INT)  # wrong frame: dropped too
        _stream_setpoint(m, 1.2, afz=-0.5)
        _drain(m, 0.02)
    for _ in range(5):
        tgt = recv_type(m, "POSITION_TARGET_LOCAL_NED")
        assert abs(tgt.z + 1.2) < 0.05, "a FORCE+acceleration or wrong-frame setpoint was applied"
    # ignore bits become "not set" (NaN in the target)
    mask = M.POSITION_TARGET_TYPEMASK_YAW_RATE_IGNORE | M.POSITION_TARGET_TYPEMASK_AX_IGNORE | M.POSITION_TARGET_TYPEMASK_AY_IGNORE | M.POSITION_TARGET_TYPEMASK_AZ_IGNORE
    for _ in range(10):
        _stream_setpoint(m, 1.3, type_mask=mask)
        _drain(m, 0.02)
    tgt = recv_type(m, "POSITION_TARGET_LOCAL_NED", cond=lambda t: abs(t.z + 1.3) < 0.05)
    assert tgt is not None and tgt.type_mask & M.POSITION_TARGET_TYPEMASK_AZ_IGNORE and math.isnan(tgt.afz)
