"""NED stops at the MAVLink adapter (companion.link) and at the log readers
(companion.retrain): what they hand on is world ENU / body FLU."""
from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest
from pymavlink.dialects.v20 import common as M

from companion import retrain
from companion.link import VehicleLink, VehicleState
from flightcore import frames
from flightcore.constants import G_M_S2
from flightcore.rotations import quat_to_rot


def _q_ned_frd(roll: float, pitch: float, yaw: float) -> np.ndarray:
    """NED/FRD quaternion of PX4's (roll, pitch, yaw), ZYX."""
    cr, sr, cp, sp, cy, sy = (f(a / 2) for a in (roll, pitch, yaw) for f in (math.cos, math.sin))
    return np.array([cr * cp * cy + sr * sp * sy, sr * cp * cy - cr * sp * sy,
                     cr * sp * cy + sr * cp * sy, cr * cp * sy - sr * sp * cy])


@pytest.fixture
def link():
    ln = VehicleLink("udpin:127.0.0.1:0")
    yield ln
    ln.close()


def test_the_vehicle_state_holds_no_ned_quantity():
    names = [f.name for f in dataclasses.fields(VehicleState)]
    assert not [n for n in names if "ned" in n or "frd" in n], names


def test_attitude_and_accelerometer_arrive_in_enu(link):
    roll, pitch, yaw = 0.1, -0.05, math.radians(30)  # heading 30 deg east of north
    q = _q_ned_frd(roll, pitch, yaw)
    assert frames.euler_ned_frd(quat_to_rot(q)) == pytest.approx((roll, pitch, yaw))
    assert link._absorb(M.MAVLink_attitude_quaternion_message(1000, *q, 0.0, 0.0, 0.0))
    s = link.state
    R_enu_flu = frames.rot_ned_frd_to_enu_flu(quat_to_rot(q))
    assert s.yaw_enu_rad == pytest.approx(math.radians(60))  # from east, counter-clockwise
    assert s.r33_enu_flu == pytest.approx(R_enu_flu[2, 2]) == pytest.approx(math.cos(roll) * math.cos(pitch))
    assert s.thrust_axis_enu == pytest.approx(R_enu_flu[:, 2])
    # hovering: the accelerometer reads g along body up (FRD -z); no kinematic acceleration
    f_frd = quat_to_rot(q).T @ np.array([0.0, 0.0, -G_M_S2])
    assert link._absorb(M.MAVLink_highres_imu_message(1_000_000, *f_frd, 0, 0, 0, 0, 0, 0, 1013.0, 0, 0, 20.0, 7))
    assert s.specific_force_enu_m_s2 == pytest.approx([0.0, 0.0, G_M_S2], abs=1e-9)
    assert s.acc_up_m_s2 == pytest.approx(0.0, abs=1e-9)
    # a later ATTITUDE (Euler) refreshes the same ENU quantities only if newer
    assert link._absorb(M.MAVLink_attitude_message(2000, 0.0, 0.0, math.radians(-90), 0, 0, 0))
    assert s.yaw_enu_rad == pytest.approx(math.pi) and s.r33_enu_flu == pytest.approx(1.0)  # facing west


def test_a_setpoint_goes_out_in_ned_from_enu_and_an_enu_heading(link):
    sent = []
    link.conn.write = sent.append  # the frames as they would go to the autopilot
    link.target_system, link.target_component = 1, 1
    link.send_setpoint(1.234, [1.0, 2.0, 3.0], [0.1, 0.2, 0.3], [0.0, 0.0, -0.5], yaw_enu_rad=math.pi / 2 - 0.3)
    (msg,) = M.MAVLink(None).parse_buffer(b"".join(sent))
    assert msg.get_type() == "SET_POSITION_TARGET_LOCAL_NED"
    assert msg.time_boot_ms == 1234 and msg.coordinate_frame == M.MAV_FRAME_LOCAL_NED
    assert (msg.target_system, msg.target_component) == (1, 1)
    assert (msg.x, msg.y, msg.z, msg.vx, msg.vy, msg.vz, msg.afx, msg.afy, msg.afz) == \
        pytest.approx((2.0, 1.0, -3.0, 0.2, 0.1, -0.3, 0.0, 0.0, 0.5))
    assert msg.yaw == pytest.approx(0.3) and msg.yaw_rate == 0.0
    with pytest.raises(ValueError, match="non-finite"):
        link.send_setpoint(0.0, [0, 0, 0], [0, 0, 0], [0, 0, 0], yaw_enu_rad=math.nan)
    with pytest.raises(ValueError, match="non-finite"):
        link.send_setpoint(0.0, [0, 0, math.inf], [0, 0, 0], [0, 0, 0], yaw_enu_rad=0.0)
    assert len(sent) == 1


def test_a_logs_ned_quantities_become_enu_in_one_function():
    q = np.array([_q_ned_frd(0.2, 0.1, 1.0), _q_ned_frd(0.0, 0.0, 0.0)])
    f_frd = np.array([quat_to_rot(q[0]).T @ [0.0, 0.0, -G_M_S2 - 1.0], [0.0, 0.0, -G_M_S2]])
    out = retrain.log_ned_to_enu(np.array([-1.5, -2.0]), np.array([0.25, -0.5]), q, specific_force=f_frd)
    assert out.z_up_m.tolist() == [1.5, 2.0] and out.vz_up_m_s.tolist() == [-0.25, 0.5]
    assert out.r33_enu_flu == pytest.approx([math.cos(0.2) * math.cos(0.1), 1.0])
    assert out.up["specific_force"] - G_M_S2 == pytest.approx([1.0, 0.0])  # 1 m/s^2 up, then none
