"""A hostile companion link (issue 33): spoofed datagrams, time jumps, stalls,
stops that stop, bad files.

Real processes over loopback: a flowsim, a proxy between it and the companion
(so that injected frames come from the autopilot's own address), a second
socket that spoofs the autopilot from another address, and ``companion``
subprocesses for the CLI and the daemon.
"""
from __future__ import annotations

import contextlib
import logging
import math
import os
import signal
import socket
import subprocess
import sys
import threading
import time
from pathlib import Path
from types import SimpleNamespace

import numpy as np
import pytest

os.environ.setdefault("MAVLINK20", "1")

from pymavlink.dialects.v20 import common as M  # noqa: E402

from companion import cli  # noqa: E402
from companion.flight import Flight, FlightConfig, Phase  # noqa: E402
from companion.link import VehicleLink  # noqa: E402
from companion.predictors import make_predictor  # noqa: E402
from harness.sitl import FlowsimProcess, SitlPorts, free_udp_port  # noqa: E402
from companion.trajectory import band_above_home, make_trajectory  # noqa: E402
from notifysock import NotifySocket
from udprelay import Relay

SAMPLE = Path(__file__).resolve().parents[2] / "companion" / "companion.sample.toml"
DURATION_S = 5.0


def _lpn(mav, t_ms, z_ned=-1.0, vz=0.0) -> bytes:
    return M.MAVLink_local_position_ned_message(int(t_ms), 0.0, 0.0, z_ned, 0.0, 0.0, vz).pack(mav)


def _hb(mav, armed=False, mav_type=M.MAV_TYPE_QUADROTOR, autopilot=M.MAV_AUTOPILOT_PX4) -> bytes:
    base = M.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED | (M.MAV_MODE_FLAG_SAFETY_ARMED if armed else 0)
    return M.MAVLink_heartbeat_message(mav_type, autopilot, base, 0, M.MAV_STATE_STANDBY, 3).pack(mav)


@pytest.fixture(scope="module")
def hostile_flight(tmp_path_factory):
    """One flight (6 s of multisine, flowsim at twice real time) under attack:

    1.5 s into the trajectory, from a second socket (another source port, the
    autopilot's own ids): a disarmed HEARTBEAT, LOCAL_POSITION_NED 50 m up,
    and one with time_boot_ms = 4e9; through the proxy (the autopilot's own
    address and ids): one LOCAL_POSITION_NED with time_boot_ms = 4e9 and one
    from 30 s in the past. 3 s in: the companion stalls for 0.3 s.
    """
    tmp = tmp_path_factory.mktemp("hostile")
    ports = SitlPorts()
    cport = free_udp_port()
    proxy = Relay(ports.onboard, cport)
    proxy.start()
    spoofer = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    spoofer.bind(("127.0.0.1", 0))
    spoofer.setblocking(False)
    fake = M.MAVLink(None, srcSystem=1, srcComponent=1)
    rec = {"ticks": [], "tracking_t": [], "spoofed": 0, "injected": False, "stall": None, "z": []}

    def on_tick(flight, sample, pred, a_ff):
        st = flight.link.state
        rec["ticks"].append((time.monotonic(), st.t_s))
        rec["z"].append(float(st.pos_enu_m[2]))
        if flight.phase is Phase.TRACKING:
            t_traj = st.t_s - flight._t_traj0
            rec["tracking_t"].append(t_traj)
            if t_traj > 1.5 and not rec["injected"]:
                rec["injected"] = True
                t_ms = st.t_s * 1000
                for frame in (_hb(fake, armed=False), _lpn(fake, t_ms + 20, z_ned=-50.0),
                              _lpn(fake, 4e9), _hb(fake, armed=False)):
                    spoofer.sendto(frame, ("127.0.0.1", cport))
                    rec["spoofed"] += 1
                proxy.inject(_lpn(fake, 4e9, z_ned=-50.0))
                proxy.inject(_lpn(fake, max(t_ms - 30_000, 0), z_ned=-50.0))
            if t_traj > 3.0 and rec["stall"] is None:
                rec["stall"] = (time.monotonic(), st.t_s)
                time.sleep(0.3)  # the companion stalls; telemetry queues up

    fs = FlowsimProcess("confined", lockstep=False, speed=2.0, seed=7, ports=ports, stderr_path=tmp / "fs.err")
    lo, hi = band_above_home("confined")
    # a third client, a GCS on flowsim's other link: what HEARTBEATs reach it
    gcs = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    gcs.bind(("127.0.0.1", ports.gcs))
    gcs.settimeout(0.1)
    gcs_heartbeats: list[tuple[int, int, int]] = []
    gcs_stop = threading.Event()

    def gcs_listen():
        parser = M.MAVLink(None)
        parser.robust_parsing = True
        while not gcs_stop.is_set():
            try:
                data = gcs.recv(65535)
            except (socket.timeout, OSError):
                continue
            for m in parser.parse_buffer(data) or []:
                if m.get_type() == "HEARTBEAT":
                    gcs_heartbeats.append((m.get_srcSystem(), m.get_srcComponent(), m.type))

    gcs_thread = threading.Thread(target=gcs_listen, daemon=True)
    gcs_thread.start()
    try:
        with fs:
            link = VehicleLink(f"udpin:127.0.0.1:{cport}")
            try:
                res = Flight(link, make_trajectory("multisine", lo, hi, DURATION_S), make_predictor("none"),
                             FlightConfig(feedforward=False), on_tick=on_tick).run(timeout_s=90)
            finally:
                link.close()
    finally:
        proxy.stop.set()
        proxy.join(2)
        gcs_stop.set()
        gcs_thread.join(2)
        gcs.close()
    try:
        back = spoofer.recv(65535)
    except BlockingIOError:
        back = b""
    spoofer.close()
    return SimpleNamespace(res=res, link=link, rec=rec, proxy=proxy, spoofer_got=back, fs=fs,
                           gcs_heartbeats=gcs_heartbeats)


def test_spoofed_frames_from_another_address_change_nothing(hostile_flight):
    h = hostile_flight
    assert h.rec["injected"], "the flight never reached the attack"
    # the flight went on: no landing before the trajectory's end, no abort
    assert h.res.phase is Phase.DONE, h.res.reason
    assert h.res.reason == "trajectory complete"
    assert max(h.rec["tracking_t"]) >= DURATION_S - 0.1
    # the state never took the spoofed position (50 m up)
    assert max(h.rec["z"]) < 5.0
    # the kernel kept them out (the socket is connected to the autopilot's
    # address), and nothing was sent back to the spoofer's address
    assert h.link.peer_filtered_in_kernel
    assert h.spoofer_got == b""
    assert h.link.peer is not None and h.link.peer[1] != 0


def test_a_time_jump_from_the_autopilots_own_address_is_rejected(hostile_flight):
    h = hostile_flight
    assert h.link.stats.rx_time_jump >= 2  # 4e9 ahead, 30 s back
    assert h.link.time_epoch == 0  # never adopted as a new time base
    ts = np.array([t for _, t in h.rec["ticks"]])
    assert np.all(np.diff(ts) > 0) and ts.max() < 1000  # never flown


def test_after_a_stall_only_the_newest_telemetry_is_flown(hostile_flight):
    h = hostile_flight
    wall0, t0 = h.rec["stall"]
    after = [(w, t) for w, t in h.rec["ticks"] if w > wall0 + 0.25]
    assert after
    # the first tick after the stall flies the newest telemetry (0.3 s of wall
    # clock later: 0.3 to 0.6 s of vehicle time on a loaded machine), not the
    # next one queued (t0 + 0.01 s): the queued ones are skipped, not flown one
    # tick each
    assert after[0][1] - t0 > 0.15, after[:3]
    assert h.link.stats.rx_skipped >= 15


def test_the_companion_sends_its_own_heartbeat_at_1_hz(hostile_flight):
    hb = hostile_flight.proxy.heartbeats
    assert hb, "no HEARTBEAT from the companion"
    assert all(t == M.MAV_TYPE_ONBOARD_CONTROLLER and a == M.MAV_AUTOPILOT_INVALID for _, t, a in hb)
    walls = [w for w, _, _ in hb]
    span = walls[-1] - walls[0]
    assert span > 3 and abs(len(walls) - 1 - span) <= 2  # 1 Hz
    gaps = np.diff(walls)
    assert gaps.max() < 1.6  # (the 0.3 s stall included)
    # and flowsim forwards it to its GCS link, as PX4's mavlink module does
    # (MAV_HB_FORW_EN): a ground station sees the companion beside the autopilot
    gcs = hostile_flight.gcs_heartbeats
    assert any(t == M.MAV_TYPE_ONBOARD_CONTROLLER and c == M.MAV_COMP_ID_ONBOARD_COMPUTER for _, c, t in gcs), gcs[:5]
    assert any(t == M.MAV_TYPE_QUADROTOR for _, _, t in gcs)


def test_each_command_is_sent_once_and_its_ack_awaited(hostile_flight):
    """OFFBOARD, ARM and AUTO.LAND go out once each, unrepeated after PX4
    ACCEPTED them (the HEARTBEAT shows the change up to a second later)."""
    sent = [(cmd, conf) for _, cmd, conf in hostile_flight.proxy.commands
            if cmd in (M.MAV_CMD_DO_SET_MODE, M.MAV_CMD_COMPONENT_ARM_DISARM, M.MAV_CMD_NAV_LAND)]
    assert hostile_flight.res.phase is Phase.DONE, hostile_flight.res.reason
    assert sent == [(M.MAV_CMD_DO_SET_MODE, 0), (M.MAV_CMD_COMPONENT_ARM_DISARM, 0), (M.MAV_CMD_NAV_LAND, 0)], sent
    assert hostile_flight.link.acks[M.MAV_CMD_COMPONENT_ARM_DISARM] == M.MAV_RESULT_ACCEPTED


# ------------------------------------------------------------- link alone

def _feed(port, frames, sock=None):
    s = sock or socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    for f in frames:
        s.sendto(f, ("127.0.0.1", port))
    return s


@contextlib.contextmanager
def _link_and_two_senders(**link_kw):
    """(port, a VehicleLink on it, the autopilot's MAVLink (ids 1/1), two
    sending sockets: the autopilot's address and another), closed after."""
    port = free_udp_port()
    link = VehicleLink(f"udpin:127.0.0.1:{port}", **link_kw)
    a = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    b = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    try:
        yield port, link, M.MAVLink(None, srcSystem=1, srcComponent=1), a, b
    finally:
        link.close()
        a.close()
        b.close()


def test_lock_pin_and_reboot_without_a_flowsim(caplog):
    port = free_udp_port()
    link = VehicleLink(f"udpin:127.0.0.1:{port}", target_system=3)
    ap3 = M.MAVLink(None, srcSystem=3, srcComponent=1)
    ap1 = M.MAVLink(None, srcSystem=1, srcComponent=1)
    gcs = M.MAVLink(None, srcSystem=3, srcComponent=1)
    s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    try:
        # a GCS heartbeat and another system's autopilot do not lock (target_system = 3 is pinned)
        _feed(port, [_hb(gcs, mav_type=M.MAV_TYPE_GCS, autopilot=M.MAV_AUTOPILOT_INVALID), _hb(ap1)], s)
        with pytest.raises(TimeoutError):
            link.wait_heartbeat(0.4)
        _feed(port, [_hb(ap3)], s)
        assert link.wait_heartbeat(2.0) and link.target_system == 3 and link.peer[1] == s.getsockname()[1]
        # a backlog: only the newest position is returned; queued before the first one
        # read (the companion starting up) it is said at INFO, later it is a stall's WARNING
        for n, level in ((50, logging.INFO), (20, logging.WARNING)):
            t0 = 100_000 if n == 50 else 101_000
            _feed(port, [_lpn(ap3, t0 + 10 * k) for k in range(n)], s)
            time.sleep(0.1)
            caplog.clear()
            with caplog.at_level(logging.INFO, logger="companion.link"):
                m = link.recv(0.5)
            assert m.get_type() == "LOCAL_POSITION_NED" and m.time_boot_ms == t0 + 10 * (n - 1)
            said = [r for r in caplog.records if "queued" in r.getMessage()]
            assert len(said) == 1 and said[0].levelno == level, [r.getMessage() for r in said]
        assert link.stats.rx_skipped == 49 + 19
        # a reboot: the clock restarts at 0 with a new heartbeat: adopted after a while, with a log line
        t_end = time.monotonic() + 1.5
        k = 0
        while time.monotonic() < t_end and link.time_epoch == 0:
            frames = [_lpn(ap3, 10 * k)] + ([_hb(ap3)] if k % 20 == 0 else [])
            _feed(port, frames, s)
            link.recv(0.02)
            k += 1
        assert link.time_epoch == 1 and link.state.t_s < 2.0
    finally:
        link.close()
        s.close()


def test_only_the_autopilots_address_is_read_until_it_falls_silent(monkeypatch):
    import companion.link as cl

    monkeypatch.setattr(cl, "PEER_SILENT_S", 0.3)
    with _link_and_two_senders() as (port, link, ap, a, b):
        _feed(port, [_hb(ap)], a)
        assert link.wait_heartbeat(2.0) and link.peer == ("127.0.0.1", a.getsockname()[1])
        assert link.peer_filtered_in_kernel
        # the autopilot's own ids from another address, while it talks: never read
        for k in range(20):
            _feed(port, [_hb(ap), _lpn(ap, 1000 + 10 * k, z_ned=-50.0)], b)
            _feed(port, [_lpn(ap, 1000 + 10 * k)], a)
            m = link.recv(0.05)
            assert m is None or m.z > -10.0
        assert link.peer[1] == a.getsockname()[1] and link.stats.relocks == 0
        # silent past PEER_SILENT_S: the socket listens to everyone again; the
        # autopilot heard again from its address: only it again, no re-lock
        time.sleep(0.4)
        link.recv(0.05)
        assert not link.peer_filtered_in_kernel
        _feed(port, [_lpn(ap, 2000)], a)
        assert link.recv(0.5) is not None and link.peer_filtered_in_kernel and link.stats.relocks == 0
        # silent again, and its heartbeat from a new address re-locks onto that one
        time.sleep(0.4)
        t_end = time.monotonic() + 2.0
        while time.monotonic() < t_end and link.stats.relocks == 0:
            _feed(port, [_hb(ap)], b)
            link.recv(0.05)
        assert link.stats.relocks == 1 and link.peer == ("127.0.0.1", b.getsockname()[1])
        assert link.peer_filtered_in_kernel


def test_wait_heartbeat_returns_at_once_when_stopped():
    link = VehicleLink(f"udpin:127.0.0.1:{free_udp_port()}")
    stop = threading.Event()
    threading.Timer(0.3, stop.set).start()
    t0 = time.monotonic()
    try:
        assert link.wait_heartbeat(float("inf"), stop) is False
    finally:
        link.close()
    assert time.monotonic() - t0 < 0.8


def test_watchdog_pings_only_while_the_loop_makes_progress():
    from companion.daemon import Watchdog

    wd = Watchdog(stuck_s=0.2)
    flight = SimpleNamespace(ticks=0, phase=Phase.CONNECTING)
    link = SimpleNamespace(last_position_wall=math.nan)
    assert wd.progressing(flight, link)  # connecting
    flight.phase = Phase.TRACKING
    time.sleep(0.25)
    assert wd.progressing(flight, link)  # no telemetry at all: a stale link, handled
    link.last_position_wall = time.monotonic()
    assert not wd.progressing(flight, link)  # telemetry arrives, no tick for 0.25 s: stuck
    flight.ticks = 1
    assert wd.progressing(flight, link)  # ticking again


# ------------------------------------------------------------- the daemon

def test_sigterm_during_the_heartbeat_wait_exits_within_2_s(tmp_path):
    port = free_udp_port()
    ns = NotifySocket(tmp_path, timeout_s=0.1)
    p = subprocess.Popen(
        [sys.executable, "-m", "companion", "daemon", "--config", str(SAMPLE),
         "--set", f"link.endpoint=udpin:127.0.0.1:{port}", "--set", "predictor.name=none",
         "--set", f"logging.log_dir={tmp_path / 'log'}", "--set", f"logging.state_dir={tmp_path / 'state'}"],
        stdout=subprocess.PIPE, stderr=subprocess.PIPE, env=ns.env())
    try:
        assert ns.wait_for("READY=1", 40), ns.got
        got = ns.drain(5.6)  # past the first "still waiting" line
        assert got.count("WATCHDOG=1") >= 8  # waiting for the autopilot is progress
        t0 = time.monotonic()
        p.send_signal(signal.SIGTERM)
        out, err = p.communicate(timeout=10)
        dt = time.monotonic() - t0
    finally:
        if p.poll() is None:
            p.kill()
        ns.close()
    err = err.decode()
    assert dt < 2.0, f"exit took {dt:.2f} s"
    assert p.returncode == 0, err[-2000:]
    assert f"no heartbeat from the autopilot on udpin:127.0.0.1:{port} for 5 s; still waiting" in err
    assert "Traceback" not in err


# ------------------------------------------------------------- bad files

def _good_model(tmp: Path) -> Path:
    from companion import retrain as rt
    from flightcore.dataset import DatasetWriter
    from flightcore.constants import G_M_S2

    rng = np.random.default_rng(3)
    n, m = 2000, 3.3
    vz = np.convolve(rng.normal(0, 1, n + 50), np.ones(50) / 50 * 4, "valid")[:n]
    z = 0.3 + 1.5 * (np.sin(np.arange(n) / 150) + 1) / 2
    thrust = m * G_M_S2 + rng.normal(0, 2, n)
    res = np.full(n, np.nan)
    res[2:] = 4.0 * np.exp(-z[1:-1] / 0.4) + 1.5 * vz[:-2]
    csv = tmp / "good.csv"
    with DatasetWriter(csv, meta={"mass_kg": m}) as w:
        for k in range(n):
            w.write({"t_s": 0.01 * k, "z_up_m": z[k], "vz_up_m_s": vz[k], "thrust_norm": 0.5,
                     "thrust_up_N": thrust[k], "residual_N": res[k]})
    rt.retrain([csv], tmp / "good.npz")
    return tmp / "good.npz"


def _bad_models(good: Path, d: Path) -> dict[str, Path]:
    import io
    import json
    import zipfile

    raw = good.read_bytes()
    out: dict[str, Path] = {}

    def put(name, data):
        out[name] = d / name
        out[name].write_bytes(data)

    def npz(name, arrays):
        out[name] = d / name
        with open(out[name], "wb") as f:
            np.savez(f, **arrays)

    put("truncated.npz", raw[: len(raw) // 2])
    put("random.npz", np.random.default_rng(0).bytes(5000))
    put("empty.npz", b"")
    buf = io.BytesIO()
    with zipfile.ZipFile(buf, "w") as z:
        z.writestr("hello.txt", "a zip, not an npz")
    put("plainzip.npz", buf.getvalue())
    z = dict(np.load(good, allow_pickle=False))
    npz("nomasks.npz", {k: v for k, v in z.items() if k != "masks"})
    npz("noreadout.npz", {k: v for k, v in z.items() if not k.startswith("readout/")})
    npz("weights1e30.npz", {**z, "readout/coef": z["readout/coef"] * 1e30})
    npz("guard1e30.npz", {**z, "guard/coef": z["guard/coef"] * 1e30})
    npz("nan.npz", {**z, "readout/coef": np.full_like(z["readout/coef"], np.nan)})
    npz("pickle.npz", {**z, "masks": np.array([{"x": 1}], dtype=object)})
    npz("badheader.npz", {**z, "header": np.array("{not json")})
    head = json.loads(str(z["header"][()]))
    head["reservoir_config"] = {"x": 1}
    npz("badconfig.npz", {**z, "header": np.array(json.dumps(head))})
    return out


@pytest.fixture(scope="module")
def models(tmp_path_factory):
    d = tmp_path_factory.mktemp("models")
    good = _good_model(d)
    return good, _bad_models(good, d)


def test_companion_run_refuses_every_bad_model_with_one_line(models, capsys):
    good, bad = models
    port = free_udp_port()
    for name, path in bad.items():
        rc = cli.main(["run", "--predictor", "prc", "--model", str(path), "--connect", f"udpin:127.0.0.1:{port}"])
        err = capsys.readouterr().err.strip()
        assert rc == 2, (name, err)
        assert err.startswith(f"companion: cannot load model {path}: ") and "\n" not in err, (name, err)
    # the good one loads (and is checked) before anything flies
    from companion.modelcheck import load_model

    assert load_model("prc", good).readout is not None


def test_bad_files_in_real_subprocesses_answer_one_line(models, tmp_path):
    _, bad = models
    env = dict(os.environ, PYTHONUNBUFFERED="1")
    env.pop("PRC_COMPANION_CONFIG", None)

    def run(*args):
        r = subprocess.run([sys.executable, "-m", "companion", *args], capture_output=True, text=True,
                           env=env, timeout=60)
        lines = [ln for ln in r.stderr.splitlines() if ln.strip()]
        assert r.returncode != 0 and "Traceback" not in r.stderr and len(lines) == 1, (args, r.stderr)
        return r.returncode, lines[0]

    rc, line = run("run", "--predictor", "prc", "--model", str(bad["random.npz"]),
                   "--connect", f"udpin:127.0.0.1:{free_udp_port()}")
    assert rc == 2 and "cannot load model" in line
    # the daemon refuses weights of 1e30 (finite, but predicting beyond the vehicle's weight)
    rc, line = run("daemon", "--config", str(SAMPLE), "--set", f"predictor.model_path={bad['weights1e30.npz']}",
                   "--set", f"link.endpoint=udpin:127.0.0.1:{free_udp_port()}",
                   "--set", f"logging.log_dir={tmp_path / 'log'}", "--set", f"logging.state_dir={tmp_path / 'st'}")
    assert "cannot load" in line and "weight" in line
    binary = tmp_path / "bin.toml"
    binary.write_bytes(b"[link]\nendpoint = \"\xff\xfe\"\n")
    rc, line = run("daemon", "--config", str(binary), "--check")
    assert rc == 2 and "not a UTF-8 text file" in line
    rc, line = run("daemon", "--config", str(SAMPLE), "--check", "--set", "link.endpoint=udpin:999.1.1.1:14540")
    assert rc == 2 and "not an IPv4 address" in line
    csv = tmp_path / "bin.csv"
    csv.write_bytes(np.random.default_rng(1).bytes(3000))
    rc, line = run("retrain", str(csv), "--out", str(tmp_path / "m.npz"))
    assert rc == 2 and "not a dataset CSV" in line


def test_retrain_refuses_bad_logs_and_a_model_that_fails_validation(models, tmp_path, capsys):
    from flightcore.dataset import DatasetWriter

    good_csv = models[0].parent / "good.csv"
    huge = tmp_path / "huge.csv"
    lines = good_csv.read_text().splitlines()
    huge.write_text("\n".join(ln if not ln[:1].isdigit() else ",".join("1e308" for _ in ln.split(","))
                              for ln in lines) + "\n")
    empty = tmp_path / "empty.csv"
    empty.write_text("")
    for f in (huge, empty):
        rc = cli.main(["retrain", str(f), "--out", str(tmp_path / "m.npz")])
        err = capsys.readouterr().err.strip()
        assert rc == 2 and "\n" not in err and err.startswith("companion retrain: error:"), (f, err)
    rng = np.random.default_rng(1)
    noise = tmp_path / "noise.csv"
    with DatasetWriter(noise, meta={"mass_kg": 3.3}) as w:
        for k in range(1500):
            w.write({"t_s": 0.01 * k, "z_up_m": 1.0 + 0.3 * math.sin(k / 50), "vz_up_m_s": rng.normal(0, 0.3),
                     "thrust_norm": 0.5, "thrust_up_N": 32 + rng.normal(0, 1), "residual_N": rng.normal(0, 1)})
    out = tmp_path / "noise.npz"
    assert cli.main(["retrain", str(noise), "--out", str(out)]) == 3
    assert "fails its validation" in capsys.readouterr().err and not out.exists()
    assert cli.main(["retrain", str(noise), "--out", str(out), "--force"]) == 0
    assert "written with --force" in capsys.readouterr().err and out.exists()


def test_a_spinning_link_reads_the_same_and_still_refuses_other_senders():
    # lockstep's poll before select (VehicleLink.spin_s) is a faster wait, not another reader
    with _link_and_two_senders(spin_s=0.2) as (port, link, ap, a, b):
        _feed(port, [_hb(ap)], a)
        assert link.wait_heartbeat(2.0)
        # a position that comes while the link polls, 50 ms into its 200 ms spin
        threading.Timer(0.05, _feed, (port, [_lpn(ap, 500, z_ned=-2.0)], a)).start()
        m = link.recv(1.0, position_only=True)
        assert m is not None and m.time_boot_ms == 500 and m.z == -2.0
        # nothing comes: the spin gives way to the wait, which ends at its timeout
        t0 = time.monotonic()
        assert link.recv(0.3, position_only=True) is None
        assert 0.29 < time.monotonic() - t0 < 1.0
        # another sender during the spin: not read, as without it
        threading.Timer(0.05, _feed, (port, [_lpn(ap, 600, z_ned=-50.0)], b)).start()
        assert link.recv(0.3, position_only=True) is None
        _feed(port, [_lpn(ap, 700, z_ned=-3.0)], a)
        m = link.recv(1.0, position_only=True)
        assert m is not None and m.time_boot_ms == 700 and m.z == -3.0


def test_what_queued_behind_the_lock_from_another_sender_is_still_refused():
    # once locked the socket is connected to the autopilot, and the kernel
    # drops other senders' datagrams; one another sender queued before that
    # connect() is still in the queue, and must be dropped as theirs
    with _link_and_two_senders() as (port, link, ap, a, b):
        _feed(port, [_hb(ap)], a)
        _feed(port, [_lpn(ap, 400, z_ned=-50.0)], b)  # queued behind the heartbeat, the autopilot's ids
        time.sleep(0.05)
        assert link.wait_heartbeat(2.0) and link.peer_filtered_in_kernel
        for t_ms in (500, 510, 520):
            _feed(port, [_lpn(ap, t_ms, z_ned=-2.0)], a)
            m = link.recv(1.0, position_only=True)
            assert m is not None and m.time_boot_ms == t_ms and m.z == -2.0
        assert link.state.pos_enu_m[2] == 2.0
        assert link.stats.rx_foreign == 1


def test_the_loops_wait_folds_state_frames_as_the_general_path_absorbs_them(tmp_path):
    # the control loop folds attitude, thrust and accelerometer datagrams into
    # the state as it reads them (no message object); the same datagrams read
    # the general way leave the same state, counts and .tlog
    ap = M.MAVLink(None, srcSystem=1, srcComponent=1)
    other = M.MAVLink(None, srcSystem=1, srcComponent=7)  # the autopilot's address, another component
    q = (0.9659258, 0.0, 0.258819, 0.0)  # 30 degrees of pitch
    burst = [
        M.MAVLink_attitude_quaternion_message(480, *q, 0.0, 0.0, 0.0).pack(ap),
        M.MAVLink_attitude_target_message(480, 0, [1.0, 0.0, 0.0, 0.0], 0.0, 0.0, 0.0, 0.61).pack(ap),
        M.MAVLink_highres_imu_message(480_000, 0.5, -0.25, -9.5, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0).pack(ap),
        M.MAVLink_attitude_target_message(490, 0, [1.0, 0.0, 0.0, 0.0], 0.0, 0.0, 0.0, math.nan).pack(ap),
        M.MAVLink_attitude_target_message(490, 0, [1.0, 0.0, 0.0, 0.0], 0.0, 0.0, 0.0, 1.5).pack(ap),
        M.MAVLink_highres_imu_message(490_000, math.inf, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0).pack(ap),
        M.MAVLink_attitude_target_message(490, 0, [1.0, 0.0, 0.0, 0.0], 0.0, 0.0, 0.0, 0.99).pack(other),
        # finite, from the autopilot, but nothing PX4 sends: no rotation, past any IMU, 2000 km up
        M.MAVLink_attitude_quaternion_message(490, 2.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0).pack(ap),
        M.MAVLink_highres_imu_message(490_000, 0.0, 0.0, -1e6, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0).pack(ap),
        _lpn(ap, 495, z_ned=-2e6),
        _lpn(ap, 500, z_ned=-2.0),
    ]
    seen = {}
    for name, position_only in (("folded", True), ("general", False)):
        port = free_udp_port()
        tlog = tmp_path / f"{name}.tlog"
        link = VehicleLink(f"udpin:127.0.0.1:{port}", tlog_path=str(tlog))
        sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        try:
            _feed(port, [_hb(ap)], sock)
            assert link.wait_heartbeat(2.0)
            _feed(port, burst, sock)
            deadline = time.monotonic() + 2.0
            while time.monotonic() < deadline:
                m = link.recv(0.2, position_only=position_only)
                if m is not None and m.get_type() == "LOCAL_POSITION_NED":
                    break
            assert m is not None and m.time_boot_ms == 500
            st, s = link.state, link.stats
            seen[name] = (st.thrust_norm, st.t_thrust_s, st.r33_enu_flu, st.yaw_enu_rad, st.thrust_axis_enu,
                          st.specific_force_enu_m_s2, st.t_imu_s, st.t_att_s,
                          s.rx_messages, s.rx_nan, s.rx_foreign, link.conn.mav.total_packets_received,
                          s.rx_implausible)
        finally:
            link.close()
            sock.close()
        seen[name + " tlog"] = [f for f in _tlog_frames(tlog.read_bytes()) if f[6] != link.conn.mav.srcComponent]
    assert seen["folded"] == seen["general"]
    thrust, t_thrust, r33 = seen["folded"][:3]
    assert thrust == pytest.approx(0.61) and t_thrust == pytest.approx(0.48)  # NaN, 1.5, another component: refused
    assert r33 == pytest.approx(math.cos(math.radians(30)), abs=1e-6)
    assert seen["folded"][6] == pytest.approx(0.48)  # the accelerometer's, not the implausible one's
    assert seen["folded"][5][2] == pytest.approx(seen["general"][5][2]) and abs(seen["folded"][5][2]) < 20
    assert seen["folded"][9] == 2 and seen["folded"][10] >= 1  # two NaN/inf; one foreign
    assert seen["folded"][12] == 4  # the thrust of 1.5, the quaternion, the IMU, the position
    assert seen["folded tlog"] == seen["general tlog"] == [bytes(f) for f in [_hb(ap)] + burst]  # all, in order


def _tlog_frames(data: bytes) -> list[bytes]:
    """The frames of a .tlog (each after its 8-byte time stamp; unsigned MAVLink 2)."""
    out, i = [], 0
    while i < len(data):
        n = 12 + data[i + 9]
        out.append(data[i + 8:i + 8 + n])
        i += 8 + n
    return out
