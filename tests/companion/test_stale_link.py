"""A stale link: when telemetry stops, the feedforward ramps to zero within
100 ms of the last telemetry (stale after 45 ms, then a 45 ms ramp), the
setpoint stream goes on, and the feedforward comes back after."""
from __future__ import annotations

import threading
import time


from companion.flight import Flight, FlightConfig, Phase
from companion.link import VehicleLink
from harness.sitl import FlowsimProcess, SitlPorts, free_udp_port
from harness.oracle import OraclePredictor
from companion.trajectory import band_above_home, make_trajectory
from udprelay import Relay


def test_stale_telemetry_ramps_the_feedforward_to_zero(tmp_path):
    ports = SitlPorts()
    cport = free_udp_port()
    proxy = Relay(ports.onboard, cport)
    proxy.start()
    fs = FlowsimProcess("confined", lockstep=False, speed=1.0, seed=6, ports=ports, stderr_path=tmp_path / "fs.err")
    lo, hi = band_above_home("confined")
    refs = []
    pause = {}

    def on_tick(flight, sample, pred, a_ff):
        refs.append((time.monotonic(), flight._last_ref[2], a_ff))
        # pause the telemetry once, 3 s into the trajectory, for 0.6 s
        if flight.phase is Phase.TRACKING and "t0" not in pause and sample.t_s - flight._t_traj0 > 3.0:
            pause["t0"] = time.monotonic()
            pause["a_ff"] = a_ff
            pause["az_ref"] = flight._last_ref[2]
            proxy.paused.set()
            threading.Timer(0.6, proxy.paused.clear).start()

    try:
        with fs:
            link = VehicleLink(f"udpin:127.0.0.1:{cport}")
            pred = OraclePredictor(ports.truth)
            try:
                res = Flight(link, make_trajectory("multisine", lo, hi, 6.0), pred, FlightConfig(), on_tick=on_tick).run(timeout_s=120)
            finally:
                link.close()
                pred.close()
    finally:
        proxy.stop.set()
        proxy.join(2)
    assert res.phase is Phase.DONE, res.reason
    assert "t0" in pause and abs(pause["a_ff"]) > 0.05, "the feedforward was not active before the pause"
    t0 = pause["t0"]
    # t0: the tick on the last telemetry relayed before the pause
    during = [(t - t0, -afz - pause["az_ref"]) for t, afz in proxy.setpoints if t0 < t < t0 + 0.55]  # ff up, m/s^2
    assert during, "the companion sent no setpoints while the telemetry was stale"
    gone = next((dt for dt, ff in during if abs(ff) < 1e-3), None)
    assert gone is not None and gone <= 0.100, during[:12]
    assert all(abs(ff) < 1e-3 for dt, ff in during if dt >= gone), during[:12]
    # a ramp, not a step: what was sent before it reached zero shrank toward it
    ramp = [abs(ff) for dt, ff in during if dt < gone]
    assert all(b <= a + 1e-9 for a, b in zip(ramp, ramp[1:])) and all(a <= abs(pause["a_ff"]) + 1e-6 for a in ramp)
    # and the stream held on: after the last tick's own setpoint, one within
    # 60 ms (stale at 45 ms), then one a control period (a loaded machine: < 50 ms)
    walls = [dt for dt, _ in during if dt > 0.01]
    assert walls[0] < 0.06 and max(b - a for a, b in zip(walls, walls[1:])) < 0.05, walls[:12]
    assert res.stats["stale_events"] > 0
    # and the feedforward is back once the telemetry is
    after = [a_ff for t, _, a_ff in refs if t > t0 + 1.0]
    assert any(abs(a) > 0.05 for a in after)
