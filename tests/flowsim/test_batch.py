"""The batched headless mode flies what the MAVLink SITL flies.

One flight is flown twice: once through the ``flowsim`` program in lockstep,
by a pymavlink client over loopback that answers every LOCAL_POSITION_NED
with a SET_POSITION_TARGET_LOCAL_NED (and asks for OFFBOARD and arming at
1.2 s); once headless through :mod:`flowsim.batch` with the same setpoints.
Every tick's reported position and velocity and the true residual must be
the same numbers, to the last bit of the float32 the MAVLink path carries.
"""
from __future__ import annotations

import math
import socket

import numpy as np
import pytest
from pymavlink import mavutil
from pymavlink.dialects.v20 import common as M

from flightcore import frames
from flowsim.batch import Trial, TrialError, fly_trial, run_batch
from harness.sitl import FlowsimProcess
from mavclient import command, connect

SEED = 5
TICKS = 700  # 7 s: 1.2 s on the ground, then OFFBOARD
T_ARM_MS = 1200
POS_ONLY = (M.POSITION_TARGET_TYPEMASK_VX_IGNORE | M.POSITION_TARGET_TYPEMASK_VY_IGNORE
            | M.POSITION_TARGET_TYPEMASK_VZ_IGNORE | M.POSITION_TARGET_TYPEMASK_AX_IGNORE
            | M.POSITION_TARGET_TYPEMASK_AY_IGNORE | M.POSITION_TARGET_TYPEMASK_AZ_IGNORE
            | M.POSITION_TARGET_TYPEMASK_YAW_RATE_IGNORE)
YAW_NED_RAD = float(np.float32(0.3))


def _setpoints_ned(n: int) -> np.ndarray:
    """A moving setpoint, metres from home, NED, as float32 (what MAVLink carries)."""
    t = np.arange(n) * 0.01
    return np.column_stack([0.2 * np.sin(0.9 * t), 0.1 * np.sin(1.3 * t), -(0.6 + 0.3 * np.sin(2.0 * t))]).astype(np.float32)


def _fly_mavlink(sp_ned: np.ndarray) -> tuple[dict, np.ndarray]:
    fs = FlowsimProcess("confined", lockstep=True, speed=0.0, seed=SEED)
    truth = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    truth.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, 1 << 20)
    truth.bind(("127.0.0.1", fs.ports.truth))
    lpn: dict[int, tuple] = {}
    with fs:
        m = connect(fs.endpoint)
        assert command(m, M.MAV_CMD_SET_MESSAGE_INTERVAL, M.MAVLINK_MSG_ID_LOCAL_POSITION_NED, 10000) == 0
        while len(lpn) < TICKS:
            msg = m.recv_match(type="LOCAL_POSITION_NED", blocking=True, timeout=5.0)
            assert msg is not None, f"lockstep stalled after {len(lpn)} ticks"
            t_ms = msg.time_boot_ms
            if t_ms in lpn:  # the held first tick, published again until answered
                continue
            k = len(lpn)
            assert t_ms == 10 * k, f"tick {k} came at {t_ms} ms: the clock ran without the client"
            lpn[t_ms] = (msg.x, msg.y, msg.z, msg.vx, msg.vy, msg.vz)
            if t_ms == T_ARM_MS:  # the answer to this tick: mode and arming first, then the setpoint
                m.mav.command_long_send(1, 1, M.MAV_CMD_DO_SET_MODE, 0, M.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, 6,
                                        0, 0, 0, 0, 0)
                m.mav.command_long_send(1, 1, M.MAV_CMD_COMPONENT_ARM_DISARM, 0, 1, 0, 0, 0, 0, 0, 0)
            x, y, z = (float(v) for v in sp_ned[k])
            m.mav.set_position_target_local_ned_send(t_ms, 1, 1, M.MAV_FRAME_LOCAL_NED, POS_ONLY, x, y, z,
                                                     0, 0, 0, 0, 0, 0, YAW_NED_RAD, 0)
        m.close()
    truth.setblocking(False)
    parser = mavutil.mavlink.MAVLink(None)
    res = {}
    while True:
        try:
            data = truth.recv(512)
        except BlockingIOError:
            break
        for msg in parser.parse_buffer(data) or []:
            res[int(round(msg.time_usec / 1000))] = (msg.x, msg.y, msg.z)
    truth.close()
    return lpn, res


@pytest.mark.slow
def test_headless_flight_is_the_lockstep_mavlink_flight():
    sp_ned = _setpoints_ned(TICKS)
    lpn, res_truth = _fly_mavlink(sp_ned)
    sp_enu = np.array([frames.ned_to_enu(p) for p in sp_ned.astype(float)])
    trial = Trial(sp_enu, scene="confined", seed=SEED,
                  yaw_enu_rad=frames.yaw_ned_to_enu(YAW_NED_RAD), record=True)
    out = fly_trial(trial)
    assert out.flying and ("armed in OFFBOARD" in " ".join(text for _, text in out.events))
    rec = out.record
    from flowsim.build import build_simulation

    home = build_simulation("confined", seed=SEED).commander.home_enu_m
    n = TICKS - 1
    got = np.array([lpn[10 * k] for k in range(n)], dtype=np.float32)
    want_pos = np.array([frames.enu_to_ned(p - home) for p in rec["pos_reported_enu_m"][:n]], dtype=np.float32)
    want_vel = np.array([frames.enu_to_ned(v) for v in rec["vel_enu_m_s"][:n]], dtype=np.float32)
    assert np.ptp(got[:, 2]) > 0.5, "the vehicle did not fly"
    np.testing.assert_array_equal(got[:, :3], want_pos)
    np.testing.assert_array_equal(got[:, 3:], want_vel)
    ticks = [k for k in range(n) if 10 * k in res_truth]
    assert len(ticks) > 0.95 * n
    truth = np.array([res_truth[10 * k] for k in ticks], dtype=np.float32)
    assert np.abs(truth[:, 2]).max() > 0.1, "no residual acted"
    np.testing.assert_array_equal(truth, rec["residual_true_enu_N"][ticks].astype(np.float32))


def _hover(n: int, z_m: float = 0.6) -> np.ndarray:
    return np.column_stack([np.zeros(n), np.zeros(n), np.full(n, z_m)])


def test_batch_over_workers_is_the_batch_in_one_process():
    trials = [Trial(_hover(700), scene=s, seed=k, label=f"{s}-{k}") for s in ("ground", "duct") for k in (0, 1)]
    seen = []
    pooled = run_batch(trials, workers=2, progress=lambda done, total, r: seen.append((done, total, r.label)))
    alone = run_batch(trials, workers=1)
    assert [r.label for r in pooled] == [t.label for t in trials]  # the trials' order, whatever ends first
    assert sorted(d for d, _, _ in seen) == [1, 2, 3, 4] and all(t == 4 for _, t, _ in seen)
    for a, b in zip(pooled, alone):
        assert a.flying and a.altitude_rmse_m == b.altitude_rmse_m and a.residual_true_z_rms_N == b.residual_true_z_rms_N
    assert pooled[0].altitude_rmse_m != pooled[1].altitude_rmse_m  # seeds matter
    assert pooled[0].residual_true_z_rms_N != pooled[2].residual_true_z_rms_N  # scenes matter


def test_a_bad_trial_is_refused_by_name():
    with pytest.raises(ValueError, match=r"\(n, 3\)"):
        Trial(np.zeros((10, 2)))
    with pytest.raises(ValueError, match="finite"):
        Trial(np.full((10, 3), math.nan))
    with pytest.raises(TrialError, match=r"trial bad \(nowhere, seed 0\): .*nowhere"):
        run_batch([Trial(_hover(10), scene="nowhere", label="bad")], workers=1)
