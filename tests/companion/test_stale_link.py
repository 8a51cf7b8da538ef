"""A stale link: when telemetry stops, the feedforward ramps to zero within
100 ms of the telemetry going stale (itself 100 ms), and comes back after."""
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
    during = [(t - t0, -afz) for t, afz in proxy.setpoints if t0 < t < t0 + 0.55]  # up, m/s^2
    assert during, "the companion sent no setpoints while the telemetry was stale"
    # sent while stale, 0.1 s of staleness + the 0.1 s ramp later: reference only, no feedforward
    late = [a for dt, a in during if dt > 0.21]
    assert late and all(abs(a - pause["az_ref"]) < 1e-3 for a in late), (pause, late[:5])
    assert res.stats["stale_events"] > 0
    # and the feedforward is back once the telemetry is
    after = [a_ff for t, _, a_ff in refs if t > t0 + 1.0]
    assert any(abs(a) > 0.05 for a in after)
