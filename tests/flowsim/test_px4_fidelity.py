"""flowsim behaves as PX4 where users meet it beyond the companion's path:
a body-frame velocity with a yaw rate turns the vehicle by the commanded
angle (mavlink_receiver.cpp BODY_NED; PositionControl's NaN yaw), an arm
refused for a reason says it in a STATUSTEXT, a companion's HEARTBEAT is
forwarded to a GCS on the other link (Mavlink::forward_message), and an
all-ignored setpoint is invalid. A real flowsim over loopback."""
from __future__ import annotations

import math
import time

from harness.sitl import FlowsimProcess
from pymavlink import mavutil

from mavclient import command, connect, recv_type

M = mavutil.mavlink

# everything but velocity and yaw rate ignored
_VEL_YAWRATE = (M.POSITION_TARGET_TYPEMASK_X_IGNORE | M.POSITION_TARGET_TYPEMASK_Y_IGNORE
                | M.POSITION_TARGET_TYPEMASK_Z_IGNORE | M.POSITION_TARGET_TYPEMASK_AX_IGNORE
                | M.POSITION_TARGET_TYPEMASK_AY_IGNORE | M.POSITION_TARGET_TYPEMASK_AZ_IGNORE
                | M.POSITION_TARGET_TYPEMASK_YAW_IGNORE)
_ALL_IGNORED = 0b110111111111


def _command(m, cmd, *params):
    """COMMAND_LONG with MAVSDK's retries (3 more after 1 s each): on a loaded
    machine pymavlink can fall behind flowsim's 600 messages/s and the socket
    drop an ACK; the commands used here are idempotent, as PX4 takes them."""
    for _ in range(4):
        try:
            return command(m, cmd, *params, timeout_s=1.0)
        except AssertionError:
            continue
    raise AssertionError(f"no COMMAND_ACK for command {cmd} after 4 tries")


def _send(m, frame, mask, vz=0.0, yaw_rate=0.0):
    m.mav.set_position_target_local_ned_send(0, 1, 1, frame, mask, 0, 0, 0, 0, 0, vz, 0, 0, 0, 0, yaw_rate)


def _pump(m, seconds, frame, mask, vz=0.0, yaw_rate=0.0) -> list[str]:
    """Stream a setpoint at 50 Hz for ``seconds``; the STATUSTEXTs seen meanwhile."""
    texts = []
    end = time.monotonic() + seconds
    while time.monotonic() < end:
        _send(m, frame, mask, vz, yaw_rate)
        stop = time.monotonic() + 0.02
        while time.monotonic() < stop:
            msg = m.recv_match(blocking=True, timeout=0.005)
            if msg is not None and msg.get_type() == "STATUSTEXT":
                texts.append(msg.text)
    return texts


def _unwrapped_yaw_change(samples):
    total = 0.0
    for a, b in zip(samples, samples[1:]):
        total += (b - a + math.pi) % (2 * math.pi) - math.pi
    return total


def test_arm_refusal_body_frame_yaw_rate_and_heartbeat_forwarding(flowsim_rt):
    m = connect(flowsim_rt.endpoint)
    m.mav.heartbeat_send(M.MAV_TYPE_GCS, M.MAV_AUTOPILOT_INVALID, 0, 0, 0)  # the API link answers this client
    assert recv_type(m, "HEARTBEAT") is not None
    # a third client on the GCS link, and a "companion" HEARTBEAT on the API link
    gcs = connect(flowsim_rt.gcs_endpoint)
    companion = mavutil.mavlink_connection(f"udpout:127.0.0.1:{flowsim_rt.ports.onboard_local}",
                                           source_system=1, source_component=M.MAV_COMP_ID_ONBOARD_COMPUTER,
                                           dialect="common")
    companion.mav.heartbeat_send(M.MAV_TYPE_ONBOARD_CONTROLLER, M.MAV_AUTOPILOT_INVALID, 0, 0, M.MAV_STATE_ACTIVE)
    hb = recv_type(gcs, "HEARTBEAT", 3.0, cond=lambda h: h.get_srcComponent() == M.MAV_COMP_ID_ONBOARD_COMPUTER)
    assert hb is not None and hb.type == M.MAV_TYPE_ONBOARD_CONTROLLER, "companion HEARTBEAT not forwarded"

    # no mission: Mission is refused, with PX4's wording
    assert _command(m, M.MAV_CMD_DO_SET_MODE, 1, 4, 4) == M.MAV_RESULT_TEMPORARILY_REJECTED
    st = recv_type(m, "STATUSTEXT", cond=lambda s: "Mission" in s.text)
    assert st is not None and st.text == "Switching to Mission is currently not available\t"

    # all fields ignored: invalid for PX4, no proof of life, so OFFBOARD stays refused
    texts = _pump(m, 0.3, M.MAV_FRAME_LOCAL_NED, _ALL_IGNORED)
    assert "SET_POSITION_TARGET_LOCAL_NED invalid" in texts, texts
    assert _command(m, M.MAV_CMD_DO_SET_MODE, 1, 6, 0) == M.MAV_RESULT_TEMPORARILY_REJECTED

    # body-frame velocity: climb 0.8 m/s and turn at 0.5 rad/s (NED: positive = clockwise)
    frame = M.MAV_FRAME_BODY_NED
    _pump(m, 0.5, frame, _VEL_YAWRATE, vz=-0.8)
    t0 = time.monotonic()
    while True:
        assert time.monotonic() - t0 < 10, "could not switch to OFFBOARD and arm"
        _pump(m, 0.2, frame, _VEL_YAWRATE, vz=-0.8)
        hb = m.messages.get("HEARTBEAT")
        if hb.custom_mode != 393216:
            m.mav.command_long_send(1, 1, M.MAV_CMD_DO_SET_MODE, 0, 1, 6, 0, 0, 0, 0, 0)
        elif not hb.base_mode & M.MAV_MODE_FLAG_SAFETY_ARMED:
            m.mav.command_long_send(1, 1, M.MAV_CMD_COMPONENT_ARM_DISARM, 0, 1, 0, 0, 0, 0, 0, 0)
        else:
            break
    _pump(m, 1.0, frame, _VEL_YAWRATE, vz=-0.8)  # 2 s of vehicle time: airborne
    yaw_rate = 0.5
    yaws, times = [], []
    give_up = time.monotonic() + 15.0
    # 4 s of vehicle time, however fast the machine runs flowsim
    while not times or times[-1] - times[0] < 4.0:
        assert time.monotonic() < give_up, "flowsim's clock stalled"
        _send(m, frame, _VEL_YAWRATE, vz=-0.1, yaw_rate=yaw_rate)
        att = recv_type(m, "ATTITUDE", 0.1)
        if att is not None:
            yaws.append(att.yaw)
            times.append(att.time_boot_ms * 1e-3)
    k = next(i for i, t in enumerate(times) if t - times[0] >= 1.0)  # the turn has settled
    turned = _unwrapped_yaw_change(yaws[k:])
    span = times[-1] - times[k]
    # sustained at the commanded rate (not fought back to a fixed heading, not spun by a re-added yaw)
    assert abs(turned - yaw_rate * span) < 0.15 * yaw_rate * span, (turned, span)
    lp = recv_type(m, "LOCAL_POSITION_NED")
    assert -lp.z > 0.5, "the body-frame climb did not lift the vehicle"
    assert math.hypot(lp.x, lp.y) < 0.5, "a body-frame velocity setpoint must not move it sideways"
    # a disarm in air is refused, and PX4 says why
    assert _command(m, M.MAV_CMD_COMPONENT_ARM_DISARM, 0) == M.MAV_RESULT_TEMPORARILY_REJECTED
    st = recv_type(m, "STATUSTEXT", cond=lambda s: s.text.startswith("Disarming denied"))
    assert st is not None and st.text == "Disarming denied: not landed\t" and st.severity == M.MAV_SEVERITY_CRITICAL


def test_arm_refused_before_the_estimator_is_ready_says_why(tmp_path):
    # lockstep holds the clock at t = 0 until a setpoint comes: the estimator is not ready yet
    with FlowsimProcess("confined", lockstep=True, speed=0.0, seed=1, log_dir=None,
                        stderr_path=tmp_path / "flowsim.stderr") as fs:
        m = connect(fs.endpoint)
        assert _command(m, M.MAV_CMD_COMPONENT_ARM_DISARM, 1) == M.MAV_RESULT_TEMPORARILY_REJECTED
        st = recv_type(m, "STATUSTEXT", cond=lambda s: s.text.startswith("Arming denied"))
        assert st is not None and st.severity == M.MAV_SEVERITY_CRITICAL
        # longer than a STATUSTEXT holds: PX4 sends it in chunks sharing an id
        rest = recv_type(m, "STATUSTEXT", cond=lambda s: s.id == st.id and s.chunk_seq == 1)
        assert st.id != 0 and rest is not None
        assert st.text + rest.text == "Arming denied: Resolve system health failures first\t"
