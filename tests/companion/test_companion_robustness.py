"""Bad input into the companion: garbage, NaN telemetry, a foreign system.

A man-in-the-middle on loopback sits between a real flowsim and the
companion, corrupts part of flowsim's telemetry and checks every setpoint
the companion sends back.
"""
from __future__ import annotations

import math
import select
import socket
import threading

from pymavlink.dialects.v20 import common as M

from companion.flight import Flight, FlightConfig, Phase
from companion.link import VehicleLink
from companion.predictors import make_predictor
from harness.sitl import FlowsimProcess, SitlPorts, free_udp_port
from companion.trajectory import band_above_home, make_trajectory


class Corruptor(threading.Thread):
    def __init__(self, listen_port: int, companion_port: int):
        super().__init__(daemon=True)
        self.fs_sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.fs_sock.bind(("127.0.0.1", listen_port))
        self.c_sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.c_addr = ("127.0.0.1", companion_port)
        self.fs_addr = None
        self.stop = threading.Event()
        self.parse_in = M.MAVLink(None)
        self.parse_in.robust_parsing = True
        self.parse_out = M.MAVLink(None)
        self.parse_out.robust_parsing = True
        self.fake = M.MAVLink(None, srcSystem=1, srcComponent=1)
        self.foreign = M.MAVLink(None, srcSystem=9, srcComponent=1)
        self.n = {"garbage": 0, "nan": 0, "foreign": 0, "setpoints": 0, "bad_setpoints": 0}
        self.k = 0

    def run(self):
        while not self.stop.is_set():
            r, _, _ = select.select([self.fs_sock, self.c_sock], [], [], 0.05)
            for s in r:
                data, addr = s.recvfrom(65535)
                if s is self.fs_sock:
                    self.fs_addr = addr
                    self._from_flowsim(data)
                else:
                    self._from_companion(data)

    def _from_flowsim(self, data: bytes):
        self.k += 1
        msgs = self.parse_in.parse_buffer(data) or []
        if self.k % 37 == 0:
            self.c_sock.sendto(b"\xfd\x09garbage-not-mavlink" + bytes(range(40)), self.c_addr)
            self.n["garbage"] += 1
        replaced = False
        for m in msgs:
            if m.get_type() == "LOCAL_POSITION_NED" and self.k % 11 == 0:
                nan = M.MAVLink_local_position_ned_message(m.time_boot_ms, math.nan, m.y, m.z, m.vx, m.vy, math.nan)
                self.c_sock.sendto(nan.pack(self.fake), self.c_addr)
                self.n["nan"] += 1
                replaced = True  # the real one is lost: the companion sees only the NaN version
                continue
            if m.get_type() == "LOCAL_POSITION_NED" and self.k % 13 == 0:
                bogus = M.MAVLink_local_position_ned_message(m.time_boot_ms + 1, 0, 0, -100.0, 0, 0, -50.0)
                self.c_sock.sendto(bogus.pack(self.foreign), self.c_addr)
                self.n["foreign"] += 1
        if not replaced:
            self.c_sock.sendto(data, self.c_addr)

    def _from_companion(self, data: bytes):
        for m in self.parse_out.parse_buffer(data) or []:
            if m.get_type() == "SET_POSITION_TARGET_LOCAL_NED":
                self.n["setpoints"] += 1
                vals = (m.x, m.y, m.z, m.vx, m.vy, m.vz, m.afx, m.afy, m.afz, m.yaw)
                if not all(math.isfinite(v) for v in vals) or abs(m.z) > 5 or abs(m.afz) > 4:
                    self.n["bad_setpoints"] += 1
        if self.fs_addr is not None:
            self.fs_sock.sendto(data, self.fs_addr)


def test_garbage_nan_and_foreign_telemetry_never_reach_a_setpoint(tmp_path):
    ports = SitlPorts()
    companion_port = free_udp_port()
    mitm = Corruptor(ports.onboard, companion_port)
    mitm.start()
    fs = FlowsimProcess("confined", lockstep=False, speed=2.0, seed=2, ports=ports,
                        stderr_path=tmp_path / "fs.stderr")
    lo, hi = band_above_home("confined")
    try:
        with fs:
            link = VehicleLink(f"udpin:127.0.0.1:{companion_port}")
            try:
                res = Flight(link, make_trajectory("multisine", lo, hi, 6.0), make_predictor("none"),
                             FlightConfig(feedforward=False)).run(timeout_s=120)
            finally:
                link.close()
    finally:
        mitm.stop.set()
        mitm.join(2)
    assert res.phase is Phase.DONE, res.reason
    n = mitm.n
    assert n["garbage"] > 10 and n["nan"] > 10 and n["foreign"] > 10
    assert n["setpoints"] > 500 and n["bad_setpoints"] == 0
    # counted, not silently swallowed
    assert res.stats["rx_bad"] >= 10
    assert res.stats["rx_nan"] >= 10
    assert res.stats["rx_foreign"] >= 10
