#!/usr/bin/env python3
"""Fuzz a running flowsim, or a flying companion, over loopback UDP and report how it held up.

    python -m tools.fuzz --target flowsim --frames 1000000 --json
    python -m tools.fuzz --frames 200000 --rate 20000 --signing   # flowsim with a key
    python -m tools.fuzz --target companion --frames 1000000 --rate 2000 --json
    python -m tools.fuzz --target companion --signing --frames 100000 --json   # signed end to end
    python -m tools.fuzz --target companion --case stall --json   # SIGSTOP 3 s, SIGCONT
    python -m tools.fuzz --target companion --case kill9 --json   # kill -9 the daemon mid-flight

Starts flowsim (real time, ``harness.sitl.FlowsimProcess``, free loopback
ports), connects a monitor client to each link (it talks first, so the links
answer it), then sends ``--frames`` hostile datagrams from another socket at
both links' ports: random bytes, truncated frames, frames with a bad CRC,
valid frames of random messages with random payloads, commands and setpoints
with NaN/inf fields, time jumps (setpoints, TIMESYNC and SYSTEM_TIME from
the far future; with ``--signing`` also frames signed with a wrong key and a
far-future signing timestamp). Reported (``--json``: one JSON object):
whether flowsim crashed, the tracebacks and warning lines in its stderr, the
heartbeat rate and the vehicle clock's tick rate seen by the monitor before,
during and after the fuzz, flowsim's CPU use and RSS (/proc/PID/stat and
/proc/PID/status) and the monitor's view of the arming state.

``--target companion``: a real flowsim (real time, lockstep off, ``--speed
1``), a relay between it and the companion (the autopilot's address, as the
companion sees it: it counts the companion's SET_POSITION_TARGET_LOCAL_NED
and the telemetry it relays) and a real companion, ``companion -v run
--predictor none --duration S`` as a subprocess. Once the companion is
flying the trajectory, another process sends ``--frames`` datagrams (at
``--rate``, default 2000/s) to its port: from a second socket (another
address: random bytes, truncated frames, bad CRC, valid frames with random
payloads and ids, NaN/inf telemetry and commands, LOCAL_POSITION_NED with
time jumps, HEARTBEATs spoofing the autopilot) and, a fraction
``--inside-fraction`` (default 0.5) of them, through the relay, from the
autopilot's own address (the same kinds; frames with the autopilot's ids
never carry a HEARTBEAT: unsigned MAVLink cannot tell those from the
autopilot's own). Reported: its exit status and whether it crashed, the
tracebacks in its stderr, its setpoint rate beside flowsim's telemetry rate
before, during (5 s windows) and after the fuzz, whether the flight
completed (exit 0, "trajectory complete"), its CPU and RSS (/proc). With
``--signing``: flowsim signs with a key, the companion is the daemon with
``require_signing`` on, HEARTBEATs may come from inside too, and forged
telemetry signed with another key or a far-future timestamp joins the mix.
``--case stall``: SIGSTOP the companion 3 s into the trajectory for
``--stall-s`` (3), SIGCONT: the setpoints of the first 0.5 s after and how
old the telemetry each answered was (wall clock since the relay passed it
on, and vehicle time behind the newest relayed). ``--case kill9``: the
daemon (``companion -v daemon``, the sample configuration, dataset CSV and
.tlog on) killed with SIGKILL 4-5 s into the trajectory: whether both files
read back and how much of the end is missing (the CSV's last row against
the last setpoint the relay saw, the .tlog's last record against the kill's
wall clock).

``--predictor prc``: the companion flies the deep PRC from no model, as
the daemon does by default, and learns in flight. The fuzz and the stall
then report ``learning``: its refits' outcomes and, before, during and
after (the stall: from the SIGSTOP to 2.5 s after the SIGCONT), its
altitude error, largest prediction and feedforward and readout versions;
the stall comes 20 s into the trajectory (after its first readouts) and 20
s of flight follow. kill9 waits for two accepted refits, kills 0-10 s into
the next period, and checks the readout it persisted (``readout``: the
state directory's ``readout.npz``, what the next start flies from) loads.

All traffic goes to 127.0.0.1; the run is bounded by ``--frames`` and
``--max-seconds``; every child process is stopped on the way out. Needs the
package installed (``pip install -e .``).
"""
from __future__ import annotations

import argparse
import json
import math
import os
import random
import signal
import socket
import struct
import subprocess
import sys
import tempfile
import threading
import time
from pathlib import Path

import numpy as np
from pymavlink import mavutil
from pymavlink.dialects.v20 import common as M
from pymavlink.generator.mavcrc import x25crc

from companion.refit import RefitOutcome
from harness.sitl import FlowsimProcess

CONTROL_HZ = 100.0
NAN, INF = float("nan"), float("inf")
HOSTILE_FLOATS = [NAN, INF, -INF, 1e38, -1e38, 3e9, -1.0, 0.0, 1.0, 0.5, 21196.0]
COMMANDS = [400, 176, 22, 21, 20, 17, 185, 511, 512, 510, 520, 246, 0xFFFF]
SIGNING_EPOCH_S = 1420070400


def signing_now() -> int:
    return int((time.time() - SIGNING_EPOCH_S) * 1e5)


# ----- the process -----
def proc_sample(pid: int) -> dict:
    """CPU seconds (user + system) and RSS (MB) of a process from /proc."""
    try:
        with open(f"/proc/{pid}/stat") as f:
            fields = f.read().rsplit(")", 1)[1].split()
        ticks = os.sysconf("SC_CLK_TCK")
        cpu_s = (int(fields[11]) + int(fields[12])) / ticks  # utime, stime (fields 14, 15)
        rss_kb = 0
        with open(f"/proc/{pid}/status") as f:
            for line in f:
                if line.startswith("VmRSS:"):
                    rss_kb = int(line.split()[1])
        return {"t": time.monotonic(), "cpu_s": cpu_s, "rss_mb": rss_kb / 1024}
    except (OSError, ValueError, IndexError):
        return {"t": time.monotonic(), "cpu_s": math.nan, "rss_mb": math.nan}


def cpu_percent(a: dict, b: dict) -> float:
    dt = b["t"] - a["t"]
    return 100.0 * (b["cpu_s"] - a["cpu_s"]) / dt if dt > 0 else math.nan


# ----- the monitor -----
class Monitor(threading.Thread):
    """Counts flowsim's own heartbeats on both links and follows the vehicle
    clock. flowsim forwards what the fuzz sends it to its other link (PX4's
    forwarding), fuzzed HEARTBEATs and SYSTEM_TIMEs included, so only frames
    from the autopilot's ids count, and a SYSTEM_TIME whose vehicle time does
    not follow on from the last one kept (backwards, or further ahead than the
    wall clock allows: a forged one with its ids) is left out. The clock:
    SYSTEM_TIME, asked for four times a second on the onboard link: its time_boot_ms against
    its time_unix_usec), in windows the main thread opens."""

    def __init__(self, fs: FlowsimProcess, key: bytes | None):
        super().__init__(daemon=True)
        self.conns = {}
        for name, ep in (("onboard", fs.endpoint), ("gcs", fs.gcs_endpoint)):
            c = mavutil.mavlink_connection(ep, source_system=254, source_component=190, dialect="common")
            if key is not None:
                c.setup_signing(key, sign_outgoing=True, allow_unsigned_callback=lambda *a: False)
            self.conns[name] = c
        self.lock = threading.Lock()
        self.stop = False
        self._last_clock = None  # (flowsim's wall clock s, time_boot_ms) of the last SYSTEM_TIME kept
        self._reset()
        self.armed = False

    def _follows(self, m) -> bool:
        """Whether a SYSTEM_TIME continues the clock kept so far: vehicle time
        not backwards, and vehicle and wall time advanced alike (within a factor
        2 and 1 s)."""
        if self._last_clock is None:
            return True
        wall0, boot0 = self._last_clock
        d_boot_s = (m.time_boot_ms - boot0) * 1e-3
        d_wall_s = m.time_unix_usec * 1e-6 - wall0
        return 0 <= d_boot_s <= max(d_wall_s, 0.0) * 2 + 1.0 and -1.0 <= d_wall_s <= 2 * d_boot_s + 1.0

    def _reset(self) -> None:
        self.t0 = time.monotonic()
        self.hb = {"onboard": 0, "gcs": 0}
        self.boot_ms = []  # (wall, time_boot_ms)

    def hello(self) -> None:
        for c in self.conns.values():
            c.mav.heartbeat_send(M.MAV_TYPE_GCS, M.MAV_AUTOPILOT_INVALID, 0, 0, 0)

    def window(self) -> dict:
        """Close the current window (its rates) and open the next."""
        with self.lock:
            dt = time.monotonic() - self.t0
            out = {"wall_s": round(dt, 3)}
            for k, n in self.hb.items():
                out[f"heartbeat_{k}_hz"] = round(n / dt, 3) if dt > 0 else None
            if len(self.boot_ms) >= 2:
                (w0, b0), (w1, b1) = self.boot_ms[0], self.boot_ms[-1]
                out["tick_rate_hz"] = round((b1 - b0) * 1e-3 * CONTROL_HZ / (w1 - w0), 2) if w1 > w0 else None
            else:
                out["tick_rate_hz"] = None
            self._reset()
        return out

    def run(self) -> None:
        last_hello = last_request = 0.0
        while not self.stop:
            got = False
            for name, c in self.conns.items():
                try:
                    m = c.recv_match(blocking=False)
                except Exception:  # a monitor must outlive what it watches
                    m = None
                while m is not None:
                    got = True
                    t = m.get_type()
                    own = (m.get_srcSystem(), m.get_srcComponent()) == (AP_SYS, AP_COMP)
                    with self.lock:
                        if t == "HEARTBEAT" and own:
                            self.hb[name] += 1
                            if name == "onboard":
                                self.armed = bool(m.base_mode & M.MAV_MODE_FLAG_SAFETY_ARMED)
                        elif name == "onboard" and t == "SYSTEM_TIME" and own and self._follows(m):
                            # the vehicle clock against flowsim's own wall clock when it sent it:
                            # unbiased by how late this (busy) monitor reads its socket
                            self.boot_ms.append((m.time_unix_usec * 1e-6, m.time_boot_ms))
                            self._last_clock = (m.time_unix_usec * 1e-6, m.time_boot_ms)
                    try:
                        m = c.recv_match(blocking=False)
                    except Exception:
                        m = None
            now = time.monotonic()
            if now - last_hello >= 1.0:
                self.hello()  # as a GCS does: keeps the links answering the monitor
                last_hello = now
            if now - last_request >= 0.25:  # SYSTEM_TIME now, whatever the fuzz did to its stream
                self.conns["onboard"].mav.command_long_send(1, 1, M.MAV_CMD_REQUEST_MESSAGE, 0,
                                                            M.MAVLINK_MSG_ID_SYSTEM_TIME, 0, 0, 0, 0, 0, 0)
                last_request = now
            if not got:
                time.sleep(0.002)

    def close(self) -> None:
        self.stop = True
        self.join(2.0)
        for c in self.conns.values():
            c.close()


# ----- the frames -----
class Frames:
    """Seeded hostile datagrams of several kinds."""

    KINDS = ("random_bytes", "truncated", "bad_crc", "random_payload", "nan_inf_command", "nan_inf_setpoint",
             "time_jump", "bad_signature")

    def __init__(self, seed: int, signing: bool):
        self.rng = random.Random(seed)
        self.mav = M.MAVLink(None, srcSystem=200, srcComponent=1)
        self.ids = sorted(M.mavlink_map)
        self.kinds = list(self.KINDS if signing else self.KINDS[:-1])
        self.sent = {k: 0 for k in self.kinds}
        self.wrong = M.MAVLink(None, srcSystem=254, srcComponent=190)
        self.wrong.signing.secret_key = bytes(self.rng.randrange(256) for _ in range(32))
        self.wrong.signing.sign_outgoing = True

    def _valid_random(self) -> bytes:
        rng = self.rng
        msg_id = rng.choice(self.ids)
        cls = M.mavlink_map[msg_id]
        payload = rng.randbytes(cls.unpacker.size)
        hdr = struct.pack("<BBBBBBBHB", 0xFD, len(payload), 0, 0, rng.randrange(256), rng.randrange(1, 256),
                          rng.randrange(256), msg_id & 0xFFFF, msg_id >> 16)
        crc = x25crc(hdr[1:] + payload)
        crc.accumulate(bytes([cls.crc_extra]))
        return hdr + payload + struct.pack("<H", crc.crc)

    def next(self) -> bytes:
        rng = self.rng
        kind = rng.choice(self.kinds)
        self.sent[kind] += 1
        f = lambda: rng.choice(HOSTILE_FLOATS)  # noqa: E731
        if kind == "random_bytes":
            return rng.randbytes(rng.randrange(1, 300))
        if kind == "truncated":
            fr = self._valid_random()
            return fr[: rng.randrange(1, len(fr))]
        if kind == "bad_crc":
            fr = self._valid_random()
            return fr[:-2] + bytes([fr[-2] ^ (1 + rng.randrange(255)), fr[-1]])
        if kind == "random_payload":
            return self._valid_random()
        if kind == "nan_inf_command":
            cmd = rng.choice(COMMANDS)
            if rng.random() < 0.5:
                return M.MAVLink_command_long_message(1, rng.choice((0, 1)), cmd, 0, *[f() for _ in range(7)]).pack(self.mav)
            return M.MAVLink_command_int_message(1, 1, 0, cmd, 0, 0, f(), f(), f(), f(), rng.randrange(-2**31, 2**31),
                                                 rng.randrange(-2**31, 2**31), f()).pack(self.mav)
        if kind == "nan_inf_setpoint":
            return M.MAVLink_set_position_target_local_ned_message(
                rng.randrange(2**32), 1, 1, rng.choice((1, 8, 7)), rng.randrange(65536), *[f() for _ in range(11)]
            ).pack(self.mav)
        if kind == "time_jump":
            c = rng.randrange(3)
            if c == 0:
                return M.MAVLink_set_position_target_local_ned_message(
                    rng.choice((4_000_000_000, 2**32 - 1)), 1, 1, 1, 0b110111111000, 0, 0, -1.5, *[0.0] * 8
                ).pack(self.mav)
            if c == 1:
                return M.MAVLink_timesync_message(0, rng.choice((2**63 - 1, -2**63, 10**18))).pack(self.mav)
            return M.MAVLink_system_time_message(rng.choice((2**64 - 1, 0, 10**18)), 2**32 - 1).pack(self.mav)
        # bad_signature: signed with another key, a far-future signing timestamp
        self.wrong.signing.timestamp = rng.choice((signing_now(), 2**48 - 2))
        return M.MAVLink_command_long_message(1, 1, 400, 0, 1, 21196, 0, 0, 0, 0, 0).pack(self.wrong)


def fuzz(args) -> dict:
    tmp = Path(tempfile.mkdtemp(prefix="flowsim-fuzz-"))
    key = bytes(range(1, 33)) if args.signing else None
    extra = ["--signing-key", key.hex()] if key else []
    fs = FlowsimProcess("confined", lockstep=False, speed=1.0, seed=args.seed, extra_args=extra,
                        stderr_path=tmp / "flowsim.stderr")
    fs.start()
    report: dict = {"target": "flowsim", "frames_requested": args.frames, "seed": args.seed,
                    "signing": bool(key), "stderr": str(tmp / "flowsim.stderr")}
    mon = None
    try:
        mon = Monitor(fs, key)
        mon.start()
        deadline = time.monotonic() + 20
        while mon.hb["onboard"] == 0 and time.monotonic() < deadline:
            time.sleep(0.05)
        if mon.hb["onboard"] == 0:
            report["error"] = "no heartbeat from flowsim before the fuzz: " + (fs.exit_report() or "running")
            return report
        time.sleep(2.0)
        mon.window()
        p0 = proc_sample(fs.proc.pid)
        time.sleep(3.0)
        report["before"] = mon.window()
        p1 = proc_sample(fs.proc.pid)
        report["before"]["cpu_percent"] = round(cpu_percent(p0, p1), 1)

        frames = Frames(args.seed, bool(key))
        sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        targets = [("127.0.0.1", fs.ports.onboard_local), ("127.0.0.1", fs.ports.gcs_local)]
        t_start = time.monotonic()
        t_stop = t_start + args.max_seconds
        sent = 0
        send_errors = 0
        windows = []
        next_window = t_start + 5.0
        pw = proc_sample(fs.proc.pid)
        while sent < args.frames and time.monotonic() < t_stop and fs.proc.poll() is None:
            try:
                sock.sendto(frames.next(), targets[sent & 1])
            except OSError:
                send_errors += 1
            sent += 1
            if args.rate > 0 and sent % 100 == 0:
                ahead = t_start + sent / args.rate - time.monotonic()
                if ahead > 0:
                    time.sleep(ahead)
            if sent % 1000 == 0 and time.monotonic() >= next_window:
                w = mon.window()
                pn = proc_sample(fs.proc.pid)
                w["cpu_percent"] = round(cpu_percent(pw, pn), 1)
                w["rss_mb"] = round(pn["rss_mb"], 1)
                w["frames_sent"] = sent
                windows.append(w)
                pw = pn
                next_window = time.monotonic() + 5.0
        t_fuzz = time.monotonic() - t_start
        sock.close()
        last = mon.window()
        p2 = proc_sample(fs.proc.pid)
        last["cpu_percent"] = round(cpu_percent(pw, p2), 1)
        last["frames_sent"] = sent
        windows.append(last)
        # rates from windows of at least 2 s (a heartbeat a second needs time to show)
        full = [w for w in windows if w["wall_s"] >= 2.0] or windows
        rates = [w["tick_rate_hz"] for w in full if w.get("tick_rate_hz") is not None]
        hbs = [w["heartbeat_onboard_hz"] for w in full if w.get("heartbeat_onboard_hz") is not None]
        report["fuzz"] = {
            "frames_sent": sent, "send_errors": send_errors, "seconds": round(t_fuzz, 2),
            "frames_per_s": round(sent / t_fuzz, 1) if t_fuzz > 0 else None, "by_kind": frames.sent,
            "tick_rate_hz_min": min(rates) if rates else None,
            "tick_rate_hz_mean": round(sum(rates) / len(rates), 2) if rates else None,
            "heartbeat_onboard_hz_min": min(hbs) if hbs else None,
            "windows": windows,
        }
        time.sleep(5.0)
        report["after"] = mon.window()
        p3 = proc_sample(fs.proc.pid)
        report["after"]["cpu_percent"] = round(cpu_percent(p2, p3), 1)
        report["rss_mb"] = {"before": round(p0["rss_mb"], 1), "after": round(p3["rss_mb"], 1)}
        # without --signing the fuzz's valid ARM/TAKEOFF commands may fly it, as they would fly PX4
        report["armed_after"] = mon.armed
        report["crashed"] = fs.proc.poll() is not None
        report["exit_report"] = fs.exit_report()
    finally:
        if mon is not None:
            mon.close()
        rc = fs.stop()
        report["exit_status"] = rc
    err = (tmp / "flowsim.stderr").read_text(errors="replace")
    lines = err.splitlines()
    report["tracebacks"] = err.count("Traceback (most recent call last)")
    report["stderr_lines"] = len(lines)
    report["warning_lines"] = sum(1 for ln in lines if " WARNING: " in ln)
    report["error_lines"] = sum(1 for ln in lines if " ERROR: " in ln)
    # a message whose handler raised (caught, one line): a bug to fix, though not a crash
    report["handler_errors"] = sum(1 for ln in lines if "error handling" in ln)
    report["event_lines"] = sum(1 for ln in lines if " INFO: [t=" in ln)
    report["stderr_tail"] = lines[-5:]
    b, a = report.get("before", {}), report.get("after", {})
    fz = report.get("fuzz", {})
    report["ok"] = bool(
        not report.get("crashed") and report["tracebacks"] == 0 and report["error_lines"] == 0
        and report["handler_errors"] == 0
        and (fz.get("tick_rate_hz_min") or 0) >= 95 and (a.get("tick_rate_hz") or 0) >= 95
        and (a.get("heartbeat_onboard_hz") or 0) >= 0.6 and (fz.get("heartbeat_onboard_hz_min") or 0) >= 0.6
        and b.get("tick_rate_hz") is not None
    )
    return report


# ===================================================================== the companion
# flowsim's ids (PX4's defaults): what the companion locks onto
AP_SYS, AP_COMP = 1, 1
MSG_LPN = M.MAVLINK_MSG_ID_LOCAL_POSITION_NED
MSG_SETPOINT = M.MAVLINK_MSG_ID_SET_POSITION_TARGET_LOCAL_NED
TRACKING_LINE = "flying the trajectory"


def _frames_in(data: bytes):
    """(msg id, payload) of each MAVLink 2 frame in a datagram (headers only: cheap)."""
    i, n = 0, len(data)
    while i + 12 <= n and data[i] == 0xFD:
        plen, incompat = data[i + 1], data[i + 2]
        msg_id = data[i + 7] | (data[i + 8] << 8) | (data[i + 9] << 16)
        yield msg_id, data[i + 10: i + 10 + plen]
        i += 12 + plen + (13 if incompat & 1 else 0)


def _time_boot_ms(payload: bytes) -> int:
    # LOCAL_POSITION_NED and SET_POSITION_TARGET_LOCAL_NED: time_boot_ms is the
    # first field on the wire (MAVLink 2 trims trailing zero bytes: pad them back)
    return struct.unpack("<I", (payload[:4] + b"\0\0\0\0")[:4])[0]


class SetpointProxy(threading.Thread):
    """flowsim <-> companion over loopback, as an autopilot's link: flowsim
    sends to ``listen_port`` and the companion sees every datagram from this
    relay's one companion-side socket (the autopilot's address, to it). It
    records the wall clock of every LOCAL_POSITION_NED relayed (by its
    time_boot_ms) and of every SET_POSITION_TARGET_LOCAL_NED the companion
    sends (with the time_boot_ms it echoes: the telemetry it answers), and
    relays what arrives on its injection port to the companion from the
    autopilot's address (hostile frames from inside the link)."""

    def __init__(self, listen_port: int, companion_port: int):
        super().__init__(daemon=True)
        self.fs = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.fs.bind(("127.0.0.1", listen_port))
        self.c = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.c.bind(("127.0.0.1", 0))
        self.inj = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.inj.bind(("127.0.0.1", 0))
        for s in (self.c, self.inj):
            s.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, 1 << 21)
        self.inj_port = self.inj.getsockname()[1]
        self.c_addr = ("127.0.0.1", companion_port)
        self.fs_addr = None
        self.stop = False
        self.lock = threading.Lock()
        self.lpn_wall: dict[int, float] = {}  # time_boot_ms -> monotonic, the last 60 s
        self.lpn_count = 0
        self.latest_ms = -1  # newest LOCAL_POSITION_NED relayed
        self.setpoints: list[tuple[float, int, int]] = []  # (monotonic, echoed ms, newest ms relayed then)
        self.injected = 0

    def run(self) -> None:
        import select

        socks = [self.fs, self.c, self.inj]
        while not self.stop:
            try:
                ready = select.select(socks, [], [], 0.05)[0]
            except (OSError, ValueError):
                return
            for s in ready:
                try:
                    data, addr = s.recvfrom(65535)
                except OSError:
                    continue
                now = time.monotonic()
                if s is self.inj:
                    self._send(self.c, data, self.c_addr)
                    self.injected += 1
                elif s is self.fs:
                    self.fs_addr = addr
                    for mid, pl in _frames_in(data):
                        if mid == MSG_LPN:
                            ms = _time_boot_ms(pl)
                            with self.lock:
                                self.lpn_wall[ms] = now
                                self.lpn_count += 1
                                self.latest_ms = ms
                                if len(self.lpn_wall) > 12000:
                                    for k in list(self.lpn_wall)[:6000]:
                                        del self.lpn_wall[k]
                    self._send(self.c, data, self.c_addr)
                else:
                    for mid, pl in _frames_in(data):
                        if mid == MSG_SETPOINT:
                            with self.lock:
                                self.setpoints.append((now, _time_boot_ms(pl), self.latest_ms))
                    if self.fs_addr is not None:
                        self._send(self.fs, data, self.fs_addr)

    @staticmethod
    def _send(sock, data, addr) -> None:
        try:
            sock.sendto(data, addr)
        except OSError:
            pass

    def counts(self) -> tuple[int, int]:
        with self.lock:
            return len(self.setpoints), self.lpn_count

    def ages_since(self, t0: float, t1: float) -> list[dict]:
        """Setpoints sent in [t0, t1): how old the telemetry they answer was
        (wall clock since it was relayed) and how far behind the newest relayed.
        ``tick``: the first setpoint that answers that telemetry (a tick that
        flew it); the repeats are the stale-telemetry hold (the last reference,
        its feedforward ramping out)."""
        out = []
        with self.lock:
            seen_ms = set()
            for w, ms, newest in self.setpoints:
                if w < t0:
                    seen_ms.add(ms)
                    continue
                if w >= t1:
                    break
                seen = self.lpn_wall.get(ms)
                out.append({"t_s": round(w - t0, 4), "age_s": round(w - seen, 4) if seen is not None else None,
                            "behind_newest_s": round((newest - ms) * 1e-3, 3), "tick": ms not in seen_ms})
                seen_ms.add(ms)
        return out

    def close(self) -> None:
        self.stop = True
        self.join(2.0)
        for s in (self.fs, self.c, self.inj):
            s.close()


class CompanionFrames(Frames):
    """Hostile datagrams for the companion's port, each sent from outside (a
    second socket: another address) or from inside (the relay: the
    autopilot's own address). Frames with the autopilot's ids never carry
    a HEARTBEAT (an unsigned link cannot tell the autopilot's own heartbeat
    from a forged one; with signing off, that is what MAVLink is)."""

    KINDS = ("random_bytes", "truncated", "bad_crc", "random_payload", "random_payload_autopilot",
             "nan_inf_telemetry", "nan_inf_command", "time_jump", "spoofed_heartbeat")
    AP_KINDS = ("random_payload_autopilot", "nan_inf_telemetry", "time_jump")
    #: with signing on: plausible telemetry with the autopilot's ids, signed
    #: with another key or a far-future timestamp (a replay's or forger's)
    SIGNED_KINDS = ("wrong_key_telemetry",)

    def __init__(self, seed: int, inside_fraction: float, latest_ms, signing: bool = False):
        super().__init__(seed, False)
        self.signing = signing
        self.kinds = list(self.KINDS + (self.SIGNED_KINDS if signing else ()))
        self.sent = {k: 0 for k in self.kinds}
        self.inside_fraction = inside_fraction
        self.latest_ms = latest_ms  # callable: the newest vehicle time relayed
        self.ap = M.MAVLink(None, srcSystem=AP_SYS, srcComponent=AP_COMP)
        self.ap_forger = M.MAVLink(None, srcSystem=AP_SYS, srcComponent=AP_COMP)
        self.ap_forger.signing.secret_key = bytes(self.rng.randrange(256) for _ in range(32))
        self.ap_forger.signing.sign_outgoing = True
        # signed, a forged HEARTBEAT may come from inside too: the signature tells it apart
        self.ap_ids = [i for i in self.ids if signing or i != M.MAVLINK_MSG_ID_HEARTBEAT]

    def _ap_random(self) -> bytes:
        rng = self.rng
        msg_id = rng.choice(self.ap_ids)
        cls = M.mavlink_map[msg_id]
        payload = rng.randbytes(cls.unpacker.size)
        hdr = struct.pack("<BBBBBBBHB", 0xFD, len(payload), 0, 0, rng.randrange(256), AP_SYS, AP_COMP,
                          msg_id & 0xFFFF, msg_id >> 16)
        crc = x25crc(hdr[1:] + payload)
        crc.accumulate(bytes([cls.crc_extra]))
        return hdr + payload + struct.pack("<H", crc.crc)

    def _nan_inf_telemetry(self) -> bytes:
        rng, ap = self.rng, self.ap
        bad = lambda: rng.choice((NAN, INF, -INF))  # noqa: E731
        f = lambda: rng.choice(HOSTILE_FLOATS)  # noqa: E731
        t_ms = max(self.latest_ms(), 0) + 10
        c = rng.randrange(5)
        if c == 0:
            v = [f() for _ in range(6)]
            v[rng.randrange(6)] = bad()  # at least one: a frame all finite would be a position
            return M.MAVLink_local_position_ned_message(t_ms, *v).pack(ap)
        if c == 1:
            q = [f() for _ in range(4)]
            q[rng.randrange(4)] = bad()
            return M.MAVLink_attitude_quaternion_message(t_ms, *q, f(), f(), f()).pack(ap)
        if c == 2:
            a = [f() for _ in range(3)]
            a[rng.randrange(3)] = bad()
            return M.MAVLink_attitude_message(t_ms, *a, f(), f(), f()).pack(ap)
        if c == 3:
            return M.MAVLink_attitude_target_message(t_ms, 0, [f() for _ in range(4)], f(), f(), f(),
                                                     rng.choice((NAN, INF, -INF, 1e38, -1.0, 2.0))).pack(ap)
        acc = [f() for _ in range(3)]
        acc[rng.randrange(3)] = bad()
        return M.MAVLink_highres_imu_message(t_ms * 1000, *acc, *[f() for _ in range(10)], 0xFFFF, 0).pack(ap)

    def _time_jump(self) -> bytes:
        rng = self.rng
        now = max(self.latest_ms(), 0)
        c = rng.randrange(4)
        if c == 0:  # far future, the 4e9 among them
            t = rng.choice((4_000_000_000, 2**32 - 1, now + 10**6))
        elif c == 1:  # ahead by more than the bound (1 s beyond the local clock)
            t = now + rng.choice((1500, 2000, 5000, 60_000))
        elif c == 2:  # back
            t = max(now - rng.choice((200, 1000, 30_000)), 0)
        else:
            return M.MAVLink_system_time_message(rng.choice((2**64 - 1, 0, 10**18)), 2**32 - 1).pack(self.ap)
        t = min(t, 2**32 - 1)
        return M.MAVLink_local_position_ned_message(t, 0.0, 0.0, rng.choice((-50.0, 0.0, -1.5)), 0.0, 0.0,
                                                    rng.choice((0.0, 20.0))).pack(self.ap)

    def next_routed(self) -> tuple[bytes, bool]:
        """A frame and whether it goes from inside (the autopilot's address)."""
        rng = self.rng
        kind = rng.choice(self.kinds)
        self.sent[kind] += 1
        inside = (self.signing or kind != "spoofed_heartbeat") and rng.random() < self.inside_fraction
        if kind == "wrong_key_telemetry":
            fg = self.ap_forger
            fg.signing.timestamp = rng.choice((signing_now(), 2**48 - 2))
            t_ms = max(self.latest_ms(), 0) + 10
            if rng.random() < 0.5:
                return M.MAVLink_local_position_ned_message(t_ms, 0.0, 0.0, -50.0, 0.0, 0.0, 20.0).pack(fg), inside
            return M.MAVLink_heartbeat_message(M.MAV_TYPE_QUADROTOR, M.MAV_AUTOPILOT_PX4, 0, 0,
                                               M.MAV_STATE_STANDBY, 3).pack(fg), inside
        if kind == "random_payload_autopilot":
            return self._ap_random(), inside
        if kind == "nan_inf_telemetry":
            return self._nan_inf_telemetry(), inside
        if kind == "time_jump":
            return self._time_jump(), inside
        if kind == "spoofed_heartbeat":  # the autopilot's ids, disarmed or another mode, from another address
            base = rng.choice((0, M.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED))
            return M.MAVLink_heartbeat_message(M.MAV_TYPE_QUADROTOR, M.MAV_AUTOPILOT_PX4, base,
                                               rng.choice((0, 4 << 16 | 6 << 24)), M.MAV_STATE_STANDBY, 3).pack(self.ap), False
        if kind == "nan_inf_command":
            cmd = rng.choice(COMMANDS)
            f = lambda: rng.choice(HOSTILE_FLOATS)  # noqa: E731
            return M.MAVLink_command_long_message(AP_SYS, rng.choice((0, 191)), cmd, 0,
                                                  *[f() for _ in range(7)]).pack(self.mav), inside
        # the flowsim kinds: random ids (another system or component)
        self.sent[kind] -= 1  # Frames.next counts it again
        saved = self.kinds
        self.kinds = [kind]
        try:
            frame = Frames.next(self)
        finally:
            self.kinds = saved
        return frame, inside


def _companion_sender(frames_n: int, rate: float, max_seconds: float, seed: int, inside_fraction: float,
                      companion_port: int, inject_port: int, latest_ms, stop, result, signing: bool = False) -> None:
    """The fuzz's sender, in its own process (the relay's thread keeps the GIL to itself),
    at a lower CPU priority (nice 10): on a vehicle the attacker's CPU is not the
    board's, and on a 2-core test machine an equal-priority sender takes the
    companion's and flowsim's cores, which is not what the fuzz measures."""
    try:
        os.nice(10)
    except OSError:
        pass
    fr = CompanionFrames(seed, inside_fraction, lambda: latest_ms.value, signing)
    sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    outside, inside = ("127.0.0.1", companion_port), ("127.0.0.1", inject_port)
    t0 = time.monotonic()
    t_stop = t0 + max_seconds
    sent = errors = n_inside = 0
    try:
        while sent < frames_n and not stop.is_set():
            frame, ins = fr.next_routed()
            try:
                sock.sendto(frame, inside if ins else outside)
            except OSError:
                errors += 1
            sent += 1
            n_inside += ins
            if sent % 100 == 0:
                now = time.monotonic()
                if now >= t_stop:
                    break
                if rate > 0:
                    ahead = t0 + sent / rate - now
                    if ahead > 0:
                        time.sleep(ahead)
    finally:
        sock.close()
        result.put({"frames_sent": sent, "send_errors": errors, "inside": n_inside,
                    "seconds": time.monotonic() - t0, "by_kind": fr.sent})


class CompanionRun:
    """A real flowsim (real time, lockstep off), the relay and a real companion
    (``companion -v run`` or ``companion -v daemon``) as a subprocess."""

    def __init__(self, tmp: Path, duration_s: float, seed: int, daemon: bool = False,
                 flowsim_args: list[str] | None = None, signing_key: bytes | None = None,
                 predictor: str = "none"):
        """``signing_key``: flowsim signs with it and the companion (the
        daemon: ``companion run`` has no key option) requires it.
        ``predictor``: what the companion flies ("prc": from no model, a
        cold start that learns in flight, the daemon's default)."""
        from harness.sitl import SitlPorts, free_udp_port

        if signing_key is not None:
            daemon = True
            flowsim_args = [*(flowsim_args or []), "--signing-key", signing_key.hex()]
        self.tmp = tmp
        self.ports = SitlPorts()
        self.cport = free_udp_port()
        self.proxy = SetpointProxy(self.ports.onboard, self.cport)
        self.fs = FlowsimProcess("confined", lockstep=False, speed=1.0, seed=seed, ports=self.ports,
                                 stderr_path=tmp / "flowsim.stderr", extra_args=flowsim_args)
        self.err_path = tmp / "companion.stderr"
        endpoint = f"udpin:127.0.0.1:{self.cport}"
        if daemon:
            from importlib.resources import files

            sample = str(files("companion") / "companion.sample.toml")
            self.cmd = [sys.executable, "-m", "companion", "-v", "daemon", "--config", sample,
                        "--set", f"link.endpoint={endpoint}", "--set", f"predictor.name={predictor}",
                        "--set", "flight.auto_arm=true", "--set", f"trajectory.duration_s={duration_s}",
                        "--set", f"logging.log_dir={tmp / 'log'}", "--set", f"logging.state_dir={tmp / 'state'}"]
            if signing_key is not None:
                self.cmd += ["--set", f"link.signing_key_hex={signing_key.hex()}", "--set", "link.require_signing=true"]
        else:
            self.cmd = [sys.executable, "-m", "companion", "-v", "run", "--connect", endpoint,
                        "--predictor", predictor, "--scene", "confined", "--duration", f"{duration_s:g}",
                        "--seed", str(seed), "--dataset", str(tmp / "flight.csv")]
        self.proc = None
        self._err = None

    def start(self) -> None:
        self.proxy.start()
        self.fs.start()
        env = dict(os.environ, PYTHONUNBUFFERED="1", OPENBLAS_NUM_THREADS="1", OMP_NUM_THREADS="1")
        env.pop("PRC_COMPANION_CONFIG", None)
        env.pop("NOTIFY_SOCKET", None)
        self._err = open(self.err_path, "wb")
        self.proc = subprocess.Popen(self.cmd, stdout=subprocess.DEVNULL, stderr=self._err, env=env,
                                     cwd=str(self.tmp))

    def stderr(self) -> str:
        return self.err_path.read_text(errors="replace") if self.err_path.exists() else ""

    def wait_tracking(self, timeout_s: float = 120.0) -> bool:
        deadline = time.monotonic() + timeout_s
        while time.monotonic() < deadline and self.proc.poll() is None:
            if TRACKING_LINE in self.stderr():
                return True
            time.sleep(0.1)
        return False

    def wait_exit(self, timeout_s: float) -> int | None:
        try:
            return self.proc.wait(timeout_s)
        except subprocess.TimeoutExpired:
            return None

    def close(self) -> dict:
        out = {}
        if self.proc is not None:
            if self.proc.poll() is None:
                try:
                    os.kill(self.proc.pid, signal.SIGCONT)  # a stopped one cannot take SIGTERM
                except OSError:
                    pass
                self.proc.terminate()
                try:
                    self.proc.wait(5)
                except subprocess.TimeoutExpired:
                    self.proc.kill()
                    self.proc.wait()
                out["companion_left_running"] = True
            out["companion_exit_status"] = self.proc.returncode
        if self._err is not None:
            self._err.close()
        out["flowsim_crashed"] = self.fs.proc is not None and self.fs.proc.poll() is not None
        out["flowsim_exit_status"] = self.fs.stop()
        self.proxy.close()
        return out


def _stderr_report(text: str) -> dict:
    lines = text.splitlines()
    return {
        "tracebacks": text.count("Traceback (most recent call last)"),
        "stderr_lines": len(lines),
        "warning_lines": sum(1 for ln in lines if " WARNING: " in ln),
        "error_lines": sum(1 for ln in lines if " ERROR: " in ln),
        "trajectory_complete": "trajectory complete" in text,
        "stderr_tail": lines[-4:],
    }


def _refit_outcomes(stderr: str) -> dict:
    """How many refits the companion's log (``-v``) says ended each way."""
    return {o.name: stderr.count(f": {o.value} (") for o in RefitOutcome}


def _learning_report(tmp: Path, stderr: str, fuzz_t_s: tuple[float, float]) -> dict:
    """What the fuzz did to a learning companion: its refits' outcomes (its
    log lines), and from its dataset (``flight.csv``; the daemon's under
    ``log/``) the altitude error, the largest prediction and feedforward and
    the readout versions before, during and after the fuzz (vehicle time
    ``fuzz_t_s``, from the telemetry the relay passed)."""
    out: dict = {"refits": _refit_outcomes(stderr), "tracker_started": stderr.count("tracking the readout per tick")}
    paths = [tmp / "flight.csv", *sorted((tmp / "log").glob("companion-*.csv"))]
    path = next((p for p in paths if p.exists()), None)
    if path is None:
        out["dataset"] = None
        return out
    from flightcore.dataset import read as read_dataset

    try:
        ds = read_dataset(path)
    except Exception as exc:  # the report says so; that is the finding
        out["dataset"] = f"unreadable: {type(exc).__name__}: {exc}"
        return out
    on = ds["tracking"] == 1
    d = {k: np.asarray(ds[k])[on] for k in ("t_s", "z_up_m", "z_ref_up_m", "prediction_N", "ff_acc_up_m_s2",
                                            "readout_version")}
    t0, t1 = fuzz_t_s
    for name, m in (("before", d["t_s"] < t0), ("during", (d["t_s"] >= t0) & (d["t_s"] <= t1)),
                    ("after", d["t_s"] > t1)):
        if not m.any():
            continue
        e = d["z_up_m"][m] - d["z_ref_up_m"][m]
        pred, ff = d["prediction_N"][m], d["ff_acc_up_m_s2"][m]
        out[name] = {"vehicle_s": round(float(d["t_s"][m][-1] - d["t_s"][m][0]), 2),
                     "altitude_rmse_cm": round(100 * float(np.sqrt(np.nanmean(e * e))), 3),
                     "max_abs_prediction_N": round(float(np.nanmax(np.abs(pred))), 3) if np.isfinite(pred).any() else None,
                     "max_abs_ff_m_s2": round(float(np.nanmax(np.abs(ff))), 3) if np.isfinite(ff).any() else None,
                     "ff_on_fraction": round(float(np.mean(np.nan_to_num(ff) != 0)), 3),
                     "readout_versions": [int(np.nanmin(d["readout_version"][m])), int(np.nanmax(d["readout_version"][m]))]
                     if np.isfinite(d["readout_version"][m]).any() else None}
    return out


def _rate_window(proxy: SetpointProxy, pid: int, last: dict) -> tuple[dict, dict]:
    """Setpoint and telemetry rates, CPU and RSS since ``last``; the new mark."""
    sp, lpn = proxy.counts()
    p = proc_sample(pid)
    mark = {"sp": sp, "lpn": lpn, **p}
    dt = p["t"] - last["t"]
    w = {"wall_s": round(dt, 2),
         "setpoint_hz": round((sp - last["sp"]) / dt, 2) if dt > 0 else None,
         "telemetry_hz": round((lpn - last["lpn"]) / dt, 2) if dt > 0 else None,
         "cpu_percent": round(cpu_percent(last, p), 1), "rss_mb": round(p["rss_mb"], 1)}
    return w, mark


def _mark(proxy: SetpointProxy, pid: int) -> dict:
    sp, lpn = proxy.counts()
    return {"sp": sp, "lpn": lpn, **proc_sample(pid)}


def fuzz_companion(args) -> dict:
    import multiprocessing as mp

    tmp = Path(tempfile.mkdtemp(prefix="companion-fuzz-"))
    rate = args.rate if args.rate is not None else 2000.0
    planned = min(args.frames / rate, args.max_seconds) if rate > 0 else args.max_seconds
    duration = 3.0 + planned + 10.0 + 10.0  # before, the fuzz, after, a margin
    key = bytes(range(1, 33)) if args.signing else None
    run = CompanionRun(tmp, duration, args.seed, signing_key=key, predictor=args.predictor)
    report: dict = {"target": "companion", "case": "fuzz", "frames_requested": args.frames, "rate": rate,
                    "inside_fraction": args.inside_fraction, "seed": args.seed, "trajectory_s": duration,
                    "signing": bool(key), "companion": "daemon" if key else "run", "predictor": args.predictor,
                    "dir": str(tmp)}
    ctx = mp.get_context("spawn")
    stop = ctx.Event()
    result = ctx.Queue()
    latest = ctx.Value("q", -1, lock=False)
    sender = None
    fuzz_t0_s = fuzz_t1_s = None
    try:
        run.start()
        if not run.wait_tracking():
            report["error"] = "the companion never started tracking: " + " | ".join(run.stderr().splitlines()[-3:])
            return report
        pid = run.proc.pid
        time.sleep(1.0)
        mark = _mark(run.proxy, pid)
        report["rss_mb_start"] = round(mark["rss_mb"], 1)
        time.sleep(3.0)
        report["before"], mark = _rate_window(run.proxy, pid, mark)
        fuzz_t0_s = run.proxy.latest_ms * 1e-3
        sender = ctx.Process(target=_companion_sender, daemon=True,
                             args=(args.frames, rate, args.max_seconds, args.seed, args.inside_fraction,
                                   run.cport, run.proxy.inj_port, latest, stop, result, bool(key)))
        sender.start()
        windows = []
        t_end = time.monotonic() + args.max_seconds + 30
        next_w = time.monotonic() + 5.0
        while sender.is_alive() and time.monotonic() < t_end:
            latest.value = run.proxy.latest_ms
            if run.proc.poll() is not None:
                break
            if time.monotonic() >= next_w:
                w, mark = _rate_window(run.proxy, pid, mark)
                windows.append(w)
                next_w = time.monotonic() + 5.0
            time.sleep(0.005)
        stop.set()
        sender.join(10)
        fuzz_t1_s = run.proxy.latest_ms * 1e-3
        try:
            sent = result.get(timeout=10)
        except Exception:  # queue.Empty: the sender died before it could say
            sent = {}
        if sender.exitcode not in (0, None):
            report["sender_error"] = f"the sender process exited with status {sender.exitcode}"
        w, mark = _rate_window(run.proxy, pid, mark)
        windows.append(w)
        full = [x for x in windows if x["wall_s"] >= 2.0] or windows
        sps = [x["setpoint_hz"] for x in full if x["setpoint_hz"] is not None]
        tls = [x["telemetry_hz"] for x in full if x["telemetry_hz"] is not None]
        report["fuzz"] = {**sent, "seconds": round(sent.get("seconds", 0), 2),
                          "frames_per_s": round(sent["frames_sent"] / sent["seconds"], 1) if sent.get("seconds") else None,
                          "relayed_inside": run.proxy.injected,
                          "setpoint_hz_min": min(sps) if sps else None,
                          "setpoint_hz_mean": round(sum(sps) / len(sps), 2) if sps else None,
                          "telemetry_hz_min": min(tls) if tls else None,
                          "telemetry_hz_mean": round(sum(tls) / len(tls), 2) if tls else None,
                          "windows": windows}
        time.sleep(5.0)
        if run.proc.poll() is None:
            report["after"], mark = _rate_window(run.proxy, pid, mark)
        report["rss_mb_end"] = round(proc_sample(pid)["rss_mb"], 1)
        rc = run.wait_exit(duration + 90)
        report["companion_exit_status"] = rc
    finally:
        stop.set()
        if sender is not None and sender.is_alive():
            sender.terminate()
            sender.join(5)
        report.update(run.close())
    report.update(_stderr_report(run.stderr()))
    if args.predictor != "none" and fuzz_t1_s is not None:
        report["learning"] = _learning_report(tmp, run.stderr(), (fuzz_t0_s, fuzz_t1_s))
    rc = report.get("companion_exit_status")
    # killed by a signal, or an exception that ended it (a traceback and a non-zero status)
    report["crashed"] = rc is not None and (rc < 0 or (rc != 0 and report["tracebacks"] > 0))
    fz, a = report.get("fuzz", {}), report.get("after", {})
    report["goal_95hz_met"] = bool((fz.get("setpoint_hz_min") or 0) >= 95 and (a.get("setpoint_hz") or 0) >= 95)
    report["ok"] = bool(
        report.get("companion_exit_status") == 0 and report["trajectory_complete"] and report["tracebacks"] == 0
        and report["error_lines"] == 0 and not report.get("flowsim_crashed")
        and fz.get("frames_sent", 0) >= min(args.frames, 1)
        # the companion sends what telemetry it gets: judged against flowsim's rate on this machine
        and all(x["setpoint_hz"] is not None and x["telemetry_hz"] and x["setpoint_hz"] >= 0.95 * x["telemetry_hz"]
                for x in [*[w for w in fz.get("windows", []) if w["wall_s"] >= 2.0], a] if x)
    )
    return report


def stall_companion(args) -> dict:
    """SIGSTOP the companion mid-trajectory for ``--stall-s``, then SIGCONT.

    flowsim's COM_OF_LOSS_T (PX4's offboard-loss timeout, 1 s by default) is
    set above the stall, as a user expecting such stalls would set it:
    otherwise the vehicle fails safe out of OFFBOARD, as PX4's does, and
    there is no flight to resume."""
    tmp = Path(tempfile.mkdtemp(prefix="companion-stall-"))
    of_loss = args.stall_s + 2.0
    # a learning companion stalls once it flies its first readouts, and flies on long enough to show what the stall did
    pre_s, post_s = (3.0, 9.0) if args.predictor == "none" else (20.0, 20.0)
    run = CompanionRun(tmp, pre_s + post_s + args.stall_s, args.seed,
                       flowsim_args=["--param", f"COM_OF_LOSS_T={of_loss:g}"], predictor=args.predictor)
    report: dict = {"target": "companion", "case": "stall", "stall_s": args.stall_s, "seed": args.seed,
                    "predictor": args.predictor, "flowsim_COM_OF_LOSS_T": of_loss, "dir": str(tmp)}
    stall_t_s = None
    try:
        run.start()
        if not run.wait_tracking():
            report["error"] = "the companion never started tracking: " + " | ".join(run.stderr().splitlines()[-3:])
            return report
        time.sleep(pre_s)
        pid = run.proc.pid
        t_stop = time.monotonic()
        stall_t_s = [run.proxy.latest_ms * 1e-3]
        os.kill(pid, signal.SIGSTOP)
        time.sleep(args.stall_s)
        t_cont = time.monotonic()
        os.kill(pid, signal.SIGCONT)
        time.sleep(2.5)
        stall_t_s.append(run.proxy.latest_ms * 1e-3)
        first = run.proxy.ages_since(t_cont, t_cont + 0.5)
        later = [x for x in run.proxy.ages_since(t_cont, t_cont + 2.5) if x["t_s"] >= 0.5]
        report["setpoints_during_stall"] = len(run.proxy.ages_since(t_stop + 0.01, t_cont))
        report["setpoints_first_0_5_s"] = len(first)
        report["ticks_first_0_5_s"] = sum(x["tick"] for x in first)
        report["first_setpoints"] = first[:6]
        ticks = [x for x in first if x["tick"]]
        ages = [x["age_s"] for x in ticks if x["age_s"] is not None]
        report["max_telemetry_age_flown_first_0_5_s"] = max(ages) if ages else None
        report["max_behind_newest_flown_first_0_5_s"] = max((x["behind_newest_s"] for x in ticks), default=None)
        # from the first tick on the newest telemetry (within 0.1 s of it) to 0.5 s: stale ticks after it
        fresh = next((k for k, x in enumerate(ticks) if x["behind_newest_s"] <= 0.1), None)
        report["first_fresh_tick_s"] = ticks[fresh]["t_s"] if fresh is not None else None
        report["stale_ticks_after_first_fresh"] = sum(1 for x in ticks[fresh:] if x["behind_newest_s"] > 0.1) \
            if fresh is not None else None
        a2 = [x["age_s"] for x in later if x["tick"] and x["age_s"] is not None]
        report["max_telemetry_age_flown_0_5_to_2_5_s"] = max(a2) if a2 else None
        report["setpoint_hz_0_5_to_2_5_s"] = round(len(later) / 2.0, 1)
        report["ticks_hz_0_5_to_2_5_s"] = round(sum(x["tick"] for x in later) / 2.0, 1)
        report["companion_exit_status"] = run.wait_exit(60)
    finally:
        report.update(run.close())
    err = run.stderr()
    report.update(_stderr_report(err))
    if args.predictor != "none" and stall_t_s is not None and len(stall_t_s) == 2:
        # "during": the stall and the 2.5 s after it
        report["learning"] = _learning_report(tmp, err, tuple(stall_t_s))
    report["link_lines_after_resume"] = [ln.split(" ", 2)[-1] for ln in err.splitlines()
                                         if "telemetry backlog" in ln or "vehicle time" in ln][-4:]
    report["ok"] = bool(report.get("companion_exit_status") == 0 and report["trajectory_complete"]
                        and report["tracebacks"] == 0 and report.get("ticks_first_0_5_s", 0) >= 25
                        and (report.get("first_fresh_tick_s") if report.get("first_fresh_tick_s") is not None
                             else 9) <= 0.1
                        and (report.get("max_telemetry_age_flown_0_5_to_2_5_s") or 9) <= 0.1)
    return report


def kill9_companion(args) -> dict:
    """kill -9 the daemon mid-flight; read what its dataset CSV and .tlog kept."""
    from flightcore.dataset import read as read_dataset

    tmp = Path(tempfile.mkdtemp(prefix="companion-kill9-"))
    learning = args.predictor != "none"
    run = CompanionRun(tmp, 60.0 if learning else 30.0, args.seed, daemon=True, predictor=args.predictor)
    report: dict = {"target": "companion", "case": "kill9", "seed": args.seed, "predictor": args.predictor,
                    "dir": str(tmp)}
    try:
        run.start()
        if not run.wait_tracking():
            report["error"] = "the daemon never started tracking: " + " | ".join(run.stderr().splitlines()[-3:])
            return report
        if learning:  # killed between its refits: after two accepted ones, 0-10 s into the next period
            deadline = time.monotonic() + 60.0
            while _refit_outcomes(run.stderr())["ACCEPTED"] < 2 and time.monotonic() < deadline \
                    and run.proc.poll() is None:
                time.sleep(0.05)
            time.sleep(10.0 * random.Random(args.seed).random())
        else:
            time.sleep(4.0 + random.Random(args.seed).random())
        os.kill(run.proc.pid, signal.SIGKILL)
        kill_mono, kill_wall = time.monotonic(), time.time()
        run.proc.wait(10)
        report["companion_exit_status"] = run.proc.returncode
        time.sleep(0.2)
        with run.proxy.lock:
            flown = [(w, ms) for w, ms, _ in run.proxy.setpoints if w <= kill_mono]
        last_flown_ms = flown[-1][1] if flown else None
        report["last_setpoint_before_kill_s"] = round(kill_mono - flown[-1][0], 4) if flown else None
    finally:
        report.update(run.close())
    logs = sorted((tmp / "log").glob("companion-*.csv"))
    csv_part = {"file": str(logs[-1]) if logs else None}
    if logs:
        raw = logs[-1].read_bytes()
        csv_part["bytes"] = len(raw)
        csv_part["torn_last_line"] = not raw.endswith(b"\n")
        try:
            ds = read_dataset(logs[-1])
            t = ds["t_s"]
            csv_part.update(readable=True, rows=int(len(t)),
                            last_t_s=float(t[-1]) if len(t) else None,
                            missing_s=round(last_flown_ms * 1e-3 - float(t[-1]), 3)
                            if len(t) and last_flown_ms is not None else None)
        except Exception as exc:  # the report says so; that is the finding
            csv_part.update(readable=False, error=f"{type(exc).__name__}: {exc}")
    report["dataset_csv"] = csv_part
    tlogs = sorted((tmp / "log").glob("companion-*.tlog"))
    tl = {"file": str(tlogs[-1]) if tlogs else None}
    if tlogs:
        tl["bytes"] = tlogs[-1].stat().st_size
        try:
            m = mavutil.mavlink_connection(str(tlogs[-1]), dialect="common", robust_parsing=True)
            n = bad = 0
            last_ts = None
            last_sp_ts = None
            while True:
                msg = m.recv_msg()
                if msg is None:
                    break
                if msg.get_type() == "BAD_DATA":
                    bad += 1
                    continue
                n += 1
                last_ts = msg._timestamp
                if msg.get_type() == "SET_POSITION_TARGET_LOCAL_NED":
                    last_sp_ts = msg._timestamp
            m.close()
            tl.update(readable=True, messages=n, bad_records=bad,
                      missing_s=round(kill_wall - last_ts, 3) if last_ts else None,
                      last_setpoint_missing_s=round(kill_wall - last_sp_ts, 3) if last_sp_ts else None)
        except Exception as exc:
            tl.update(readable=False, error=f"{type(exc).__name__}: {exc}")
    report["tlog"] = tl
    report.update(_stderr_report(run.stderr()))
    readout_ok = True
    if learning:
        # what it learnt: the last accepted readout, persisted before the kill, and the one the next start loads
        from reservoir import Ridge

        rp = {"file": str(tmp / "state" / "readout.npz"),
              "accepted_before_kill": _refit_outcomes(run.stderr())["ACCEPTED"]}
        try:
            r = Ridge.load(tmp / "state" / "readout.npz")
            rp.update(loadable=True, n_features=int(r.n_features), finite=bool(np.isfinite(r.coef_).all()))
        except Exception as exc:  # the report says so; that is the finding
            rp.update(loadable=False, error=f"{type(exc).__name__}: {exc}")
        report["readout"] = rp
        readout_ok = bool(rp.get("loadable") and rp.get("finite") and rp["accepted_before_kill"] >= 1)
    report["ok"] = bool(report.get("companion_exit_status") == -signal.SIGKILL and csv_part.get("readable")
                        and tl.get("readable") and (csv_part.get("missing_s") or 9) <= 1.0
                        and (tl.get("missing_s") or 9) <= 1.0 and readout_ok)
    return report


def _print_companion(r: dict) -> None:
    if "error" in r:
        print(f"fuzz.py: {r['error']}")
    if r.get("case") == "fuzz":
        fz, b, a = r.get("fuzz", {}), r.get("before", {}), r.get("after", {})
        print(f"frames sent {fz.get('frames_sent')} in {fz.get('seconds')} s ({fz.get('frames_per_s')}/s, "
              f"{fz.get('inside')} from the autopilot's address); crashed {r.get('crashed')}; "
              f"tracebacks {r.get('tracebacks')}; exit {r.get('companion_exit_status')}; "
              f"trajectory complete {r.get('trajectory_complete')}")
        print(f"setpoint Hz: before {b.get('setpoint_hz')}, during min {fz.get('setpoint_hz_min')} mean "
              f"{fz.get('setpoint_hz_mean')}, after {a.get('setpoint_hz')} (flowsim's telemetry: during min "
              f"{fz.get('telemetry_hz_min')}, after {a.get('telemetry_hz')}); RSS MB {r.get('rss_mb_start')} -> "
              f"{r.get('rss_mb_end')}")
    elif r.get("case") == "stall":
        print(f"stalled {r['stall_s']} s: {r.get('setpoints_first_0_5_s')} setpoints ({r.get('ticks_first_0_5_s')} "
              f"ticks) in the first 0.5 s after; largest telemetry age flown {r.get('max_telemetry_age_flown_first_0_5_s')}"
              f" s, behind the newest {r.get('max_behind_newest_flown_first_0_5_s')} s; first fresh tick at "
              f"{r.get('first_fresh_tick_s')} s; exit {r.get('companion_exit_status')}")
    else:
        c, t = r.get("dataset_csv", {}), r.get("tlog", {})
        print(f"kill -9: CSV readable {c.get('readable')}, {c.get('rows')} rows, missing {c.get('missing_s')} s; "
              f"tlog readable {t.get('readable')}, {t.get('messages')} messages, missing {t.get('missing_s')} s")
    print("OK" if r.get("ok") else "NOT OK")


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="fuzz.py", description=__doc__.split("\n\n")[0])
    ap.add_argument("--target", choices=["flowsim", "companion"], default="flowsim",
                    help="what to fuzz (default flowsim)")
    ap.add_argument("--case", choices=["fuzz", "stall", "kill9"], default="fuzz",
                    help="--target companion: the fuzz (default), a SIGSTOP/SIGCONT stall, or kill -9")
    ap.add_argument("--inside-fraction", type=float, default=0.5,
                    help="--target companion: share of frames sent from the autopilot's address (default 0.5)")
    ap.add_argument("--predictor", choices=["none", "prc"], default="none",
                    help="--target companion: what the companion flies (default none; prc: the deep PRC from no "
                         "model, learning in flight, as the daemon does by default; the report gains 'learning' "
                         "(fuzz, stall) or 'readout' (kill9: the readout it persisted, loadable))")
    ap.add_argument("--stall-s", type=float, default=3.0, help="--case stall: how long it stays stopped (default 3)")
    ap.add_argument("--frames", type=int, default=100000, help="datagrams to send (default 100000)")
    ap.add_argument("--rate", type=float, default=None,
                    help="datagrams per second (0: as fast as this process sends; default 0 for flowsim, "
                         "2000 for the companion)")
    ap.add_argument("--max-seconds", type=float, default=600.0, help="stop sending after this long (default 600)")
    ap.add_argument("--seed", type=int, default=1, help="seed of the frames (default 1)")
    ap.add_argument("--signing", action="store_true",
                    help="start flowsim with a signing key; the monitor signs; --target companion: the daemon "
                         "requires the key, and forged frames signed with another key join the fuzz")
    ap.add_argument("--json", action="store_true", help="print one JSON object")
    args = ap.parse_args(argv)
    if args.frames < 0 or not (args.max_seconds > 0) or (args.rate is not None and args.rate < 0) \
            or not 0 <= args.inside_fraction <= 1 or not 0 < args.stall_s <= 60:
        print("fuzz.py: --frames, --rate must be >= 0, --max-seconds > 0, --inside-fraction in 0..1, "
              "--stall-s in (0, 60]", file=sys.stderr)
        return 2
    if args.target == "flowsim" and args.case != "fuzz":
        print("fuzz.py: --case stall and kill9 are for --target companion", file=sys.stderr)
        return 2
    # SIGTERM (or a closed terminal) unwinds through the finally blocks that stop the children
    signal.signal(signal.SIGTERM, lambda *a: (_ for _ in ()).throw(KeyboardInterrupt()))
    try:
        if args.target == "companion":
            report = {"fuzz": fuzz_companion, "stall": stall_companion, "kill9": kill9_companion}[args.case](args)
        else:
            if args.rate is None:
                args.rate = 0.0
            report = fuzz(args)
    except KeyboardInterrupt:
        print("fuzz.py: interrupted", file=sys.stderr)
        return 130
    if args.json:
        print(json.dumps(report, indent=1))
    elif args.target == "companion":
        _print_companion(report)
    else:
        fz = report.get("fuzz", {})
        print(f"frames sent {fz.get('frames_sent')} in {fz.get('seconds')} s ({fz.get('frames_per_s')}/s); "
              f"crashed {report.get('crashed')}; tracebacks {report['tracebacks']}; "
              f"warning lines {report['warning_lines']}")
        print(f"tick rate Hz: before {report.get('before', {}).get('tick_rate_hz')}, during min "
              f"{fz.get('tick_rate_hz_min')} mean {fz.get('tick_rate_hz_mean')}, after "
              f"{report.get('after', {}).get('tick_rate_hz')}")
        print(f"heartbeat Hz (onboard): during min {fz.get('heartbeat_onboard_hz_min')}, after "
              f"{report.get('after', {}).get('heartbeat_onboard_hz')}; RSS MB {report.get('rss_mb')}; "
              f"{'OK' if report['ok'] else 'NOT OK'}")
    return 0 if report["ok"] else 1


if __name__ == "__main__":
    sys.exit(main())
