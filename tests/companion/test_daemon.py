"""`companion daemon` against a real flowsim: sd_notify READY and WATCHDOG
from the loop, SIGTERM lands, flushes and exits 0, logs readable."""
from __future__ import annotations

import os
import signal
import subprocess
import sys
import time

import numpy as np

from harness.sitl import FlowsimProcess
from flightcore.dataset import read
from notifysock import NotifySocket


def test_daemon_notifies_pings_the_watchdog_and_lands_on_sigterm(tmp_path):
    fs = FlowsimProcess("confined", lockstep=False, speed=2.0, seed=4, stderr_path=tmp_path / "fs.stderr")
    logs = tmp_path / "logs"
    cfg = tmp_path / "companion.toml"
    cfg.write_text(
        f"""
[link]
endpoint = "{fs.endpoint}"
[predictor]
name = "none"
[refit]
enabled = false
[flight]
auto_arm = true
[trajectory]
band_min_m = 0.3
band_max_m = 1.5
[logging]
log_dir = "{logs}"
state_dir = "{tmp_path / 'state'}"
"""
    )
    (tmp_path / "companion.toml.d").mkdir()
    (tmp_path / "companion.toml.d" / "10-ff.toml").write_text("[feedforward]\nenabled = false\n")
    ns = NotifySocket(tmp_path)
    env = ns.env()
    got = ns.got
    drain = ns.drain

    with fs:
        # a bad configuration is refused before anything starts
        bad = subprocess.run([sys.executable, "-m", "companion", "daemon", "--config", str(cfg), "--set", "link.baud=fast"],
                             capture_output=True, text=True, env=env, timeout=60)
        assert bad.returncode == 2 and "link" in bad.stderr and "baud" in bad.stderr
        p = subprocess.Popen([sys.executable, "-m", "companion", "daemon", "--config", str(cfg)],
                             stdout=subprocess.PIPE, stderr=subprocess.PIPE, env=env)
        try:
            assert ns.wait_for("READY=1", 40), got
            before = got.count("WATCHDOG=1")
            drain(8.0)  # connect, stream, OFFBOARD, arm, climb, track a little
            n_ping = got.count("WATCHDOG=1") - before
            assert n_ping >= 8, f"only {n_ping} watchdog pings in 8 s (WatchdogSec 1 s: every 0.5 s)"
            p.send_signal(signal.SIGTERM)
            deadline = time.monotonic() + 3.0  # a shared 2-core CI box answered in just over 1 s once
            while "STOPPING=1" not in got and time.monotonic() < deadline:
                drain(0.1)
            assert "STOPPING=1" in got
            out, err = p.communicate(timeout=60)
        finally:
            if p.poll() is None:
                p.kill()
    assert p.returncode == 0, err.decode()[-2000:]
    # it landed (AUTO.LAND) and left a readable dataset and a tlog
    datasets = list(logs.glob("companion-*.csv"))
    tlogs = list(logs.glob("companion-*.tlog"))
    assert len(datasets) == 1 and len(tlogs) == 1 and tlogs[0].stat().st_size > 10_000
    d = read(datasets[0])
    assert len(d) > 500 and np.nanmax(d["z_up_m"]) > 0.25
    assert d["phase"][-1] in (8, 9)  # DONE, or ABORTED after the landing
    from pymavlink import mavutil

    mlog = mavutil.mavlink_connection(str(tlogs[0]))
    types = set()
    while True:
        m = mlog.recv_match()
        if m is None:
            break
        types.add(m.get_type())
    assert {"HEARTBEAT", "LOCAL_POSITION_NED", "SET_POSITION_TARGET_LOCAL_NED"} <= types


def test_kill_9_mid_flight_leaves_readable_logs(tmp_path):
    fs = FlowsimProcess("confined", lockstep=False, speed=1.0, seed=8, stderr_path=tmp_path / "fs.stderr")
    logs = tmp_path / "logs"
    cfg = tmp_path / "c.toml"
    cfg.write_text(f'[link]\nendpoint = "{fs.endpoint}"\n[predictor]\nname = "none"\n[refit]\nenabled = false\n[flight]\nauto_arm = true\n'
                   f'[logging]\nlog_dir = "{logs}"\nstate_dir = "{tmp_path / "state"}"\n')
    env = dict(os.environ, PYTHONUNBUFFERED="1")
    env.pop("NOTIFY_SOCKET", None)
    with fs:
        p = subprocess.Popen([sys.executable, "-m", "companion", "daemon", "--config", str(cfg)],
                             stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL, env=env)
        # wait until it is flying (its dataset has a few seconds), then kill it
        deadline = time.monotonic() + 60
        while time.monotonic() < deadline:
            csvs = list(logs.glob("companion-*.csv")) if logs.exists() else []
            if csvs and csvs[0].stat().st_size > 150_000:
                break
            time.sleep(0.2)
        t_kill = time.time()
        p.kill()  # SIGKILL: no handler, no flush
        p.wait(10)
    d = read(next(logs.glob("companion-*.csv")))
    # at 100 Hz for a few seconds of flight; at most about a second lost
    assert len(d) > 300
    from pymavlink import mavutil

    mlog = mavutil.mavlink_connection(str(next(logs.glob("companion-*.tlog"))))
    last = None
    n = 0
    while True:
        m = mlog.recv_match()
        if m is None:
            break
        n += 1
        last = m._timestamp
    assert n > 1000 and t_kill - last < 1.6, (n, t_kill - last)
