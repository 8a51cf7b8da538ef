#!/usr/bin/env python3
"""Fuzz a running flowsim over loopback UDP and report how it held up.

    python tools/fuzz.py --target flowsim --frames 1000000 --json
    python tools/fuzz.py --frames 200000 --rate 20000 --signing   # flowsim with a key

Starts flowsim (real time, ``companion.sitl.FlowsimProcess``, free loopback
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

All traffic goes to 127.0.0.1; the run is bounded by ``--frames`` and
``--max-seconds``. Needs the package installed (``pip install -e .``).
"""
from __future__ import annotations

import argparse
import json
import math
import os
import random
import socket
import struct
import sys
import tempfile
import threading
import time
from pathlib import Path

from pymavlink import mavutil
from pymavlink.dialects.v20 import common as M
from pymavlink.generator.mavcrc import x25crc

from companion.sitl import FlowsimProcess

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
    """Counts heartbeats on both links and follows the vehicle clock (SYSTEM_TIME,
    asked for four times a second on the onboard link: its time_boot_ms against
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
        self._reset()
        self.armed = False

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
                    with self.lock:
                        if t == "HEARTBEAT":
                            self.hb[name] += 1
                            if name == "onboard":
                                self.armed = bool(m.base_mode & M.MAV_MODE_FLAG_SAFETY_ARMED)
                        elif name == "onboard" and t == "SYSTEM_TIME":
                            # the vehicle clock against flowsim's own wall clock when it sent it:
                            # unbiased by how late this (busy) monitor reads its socket
                            self.boot_ms.append((m.time_unix_usec * 1e-6, m.time_boot_ms))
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


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="fuzz.py", description=__doc__.split("\n\n")[0])
    ap.add_argument("--target", choices=["flowsim"], default="flowsim",
                    help="what to fuzz (flowsim; the companion's harness is not here yet)")
    ap.add_argument("--frames", type=int, default=100000, help="datagrams to send (default 100000)")
    ap.add_argument("--rate", type=float, default=0.0,
                    help="datagrams per second (default 0: as fast as this process sends)")
    ap.add_argument("--max-seconds", type=float, default=600.0, help="stop sending after this long (default 600)")
    ap.add_argument("--seed", type=int, default=1, help="seed of the frames (default 1)")
    ap.add_argument("--signing", action="store_true", help="start flowsim with a signing key; the monitor signs")
    ap.add_argument("--json", action="store_true", help="print one JSON object")
    args = ap.parse_args(argv)
    if args.frames < 0 or not (args.max_seconds > 0) or args.rate < 0:
        print("fuzz.py: --frames, --rate must be >= 0 and --max-seconds > 0", file=sys.stderr)
        return 2
    try:
        report = fuzz(args)
    except KeyboardInterrupt:
        print("fuzz.py: interrupted", file=sys.stderr)
        return 130
    if args.json:
        print(json.dumps(report, indent=1))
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
