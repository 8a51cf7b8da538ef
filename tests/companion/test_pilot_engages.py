"""With auto_arm off (the daemon's default) the companion never arms or
switches modes itself: it holds the vehicle where it is until the pilot (a
ground station on flowsim's GCS link here) arms and selects OFFBOARD."""
from __future__ import annotations

import threading
import time

from pymavlink import mavutil

from companion.flight import Flight, FlightConfig, Phase
from companion.link import VehicleLink
from companion.predictors import make_predictor
from harness.sitl import FlowsimProcess
from companion.trajectory import band_above_home, make_trajectory
from mavclient import command, connect

M = mavutil.mavlink


def test_companion_waits_for_the_pilot_then_flies(tmp_path):
    fs = FlowsimProcess("confined", lockstep=False, speed=2.0, seed=9, stderr_path=tmp_path / "fs.stderr")
    lo, hi = band_above_home("confined")
    phases = []
    with fs:
        link = VehicleLink(fs.endpoint, tlog_path=str(tmp_path / "c.tlog"))
        flight = Flight(link, make_trajectory("multisine", lo, hi, 4.0), make_predictor("none"),
                        FlightConfig(feedforward=False, auto_arm=False),
                        on_tick=lambda f, *a: phases.append((time.monotonic(), f.phase)))
        result = {}
        th = threading.Thread(target=lambda: result.setdefault("r", flight.run(timeout_s=120)), daemon=True)
        th.start()
        gcs = connect(fs.gcs_endpoint)
        # the companion streams and waits; nothing must happen. The ground station reads its
        # link meanwhile, as a real one does: one that sleeps lets its socket's buffer fill
        # with the GCS streams' 300 frames a second, and the kernel then drops the
        # COMMAND_ACK that answers its command
        end = time.monotonic() + 4.0
        while time.monotonic() < end:
            gcs.recv_match(blocking=True, timeout=0.1)
        hb = gcs.recv_match(type="HEARTBEAT", blocking=True, timeout=3)
        assert not hb.base_mode & M.MAV_MODE_FLAG_SAFETY_ARMED and hb.custom_mode != 393216
        assert phases and phases[-1][1] is Phase.SWITCHING
        # the pilot selects OFFBOARD and arms
        assert command(gcs, M.MAV_CMD_DO_SET_MODE, M.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, 6, 0) == M.MAV_RESULT_ACCEPTED
        assert command(gcs, M.MAV_CMD_COMPONENT_ARM_DISARM, 1) == M.MAV_RESULT_ACCEPTED
        th.join(120)
        link.close()
    r = result["r"]
    assert r.phase is Phase.DONE, r.reason
    assert (r.columns["tracking"] == 1).sum() > 300
    # the companion's own traffic: not one arm or mode command (its land at the end aside)
    log = mavutil.mavlink_connection(str(tmp_path / "c.tlog"))
    own = []
    while True:
        m = log.recv_match(type="COMMAND_LONG")
        if m is None:
            break
        own.append(m.command)
    assert M.MAV_CMD_COMPONENT_ARM_DISARM not in own and M.MAV_CMD_DO_SET_MODE not in own
    assert M.MAV_CMD_NAV_LAND in own
