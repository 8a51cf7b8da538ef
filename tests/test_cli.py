"""The command lines: help, clear errors for bad flags, the subcommands."""
from __future__ import annotations

import json
import subprocess
import sys


def run(*args, timeout=60):
    return subprocess.run([sys.executable, "-m", *args], capture_output=True, text=True, timeout=timeout)


def test_flowsim_help_and_bad_flags():
    r = run("flowsim", "--help")
    assert r.returncode == 0 and "--lockstep" in r.stdout and "--scene" in r.stdout
    r = run("flowsim", "--scene", "cave")
    assert r.returncode == 2 and "invalid choice: 'cave'" in r.stderr
    r = run("flowsim", "--speed", "-2")
    assert r.returncode == 2 and "--speed must be >= 0" in r.stderr
    r = run("flowsim", "--param", "NOT_A_PARAM=1")
    assert r.returncode == 2 and "unknown parameter" in r.stderr
    r = run("flowsim", "--scene-change", "abc")
    assert r.returncode == 2 and "TIME:SCENE" in r.stderr
    r = run("flowsim", "validate", "no-such-case")
    assert r.returncode == 2


def test_flowsim_runs_for_a_duration_and_reports(tmp_path):
    r = run("flowsim", "--speed", "0", "--duration", "2", "--log-dir", str(tmp_path), "--truth-port", "0",
            "--onboard-local-port", "0", "--gcs-local-port", "0")
    assert r.returncode == 0, r.stderr
    assert "stopped at t=2.00 s after 200 ticks" in r.stderr
    assert list(tmp_path.glob("flowsim-*.csv")) and list(tmp_path.glob("flowsim-*.events.log"))


def test_companion_daemon_check_and_bad_config(tmp_path):
    cfg = tmp_path / "c.toml"
    cfg.write_text('[link]\nendpoint = "udpin:0.0.0.0:14540"\n')
    r = run("companion", "daemon", "--config", str(cfg), "--set", "feedforward.max_fraction_of_weight=0.2", "--check")
    assert r.returncode == 0, r.stderr
    c = json.loads(r.stdout)
    assert c["feedforward"]["max_fraction_of_weight"] == 0.2 and c["link"]["endpoint"] == "udpin:0.0.0.0:14540"
    cfg.write_text('[link]\nendpont = "udpin:0.0.0.0:14540"\n')
    r = run("companion", "daemon", "--config", str(cfg), "--check")
    assert r.returncode == 2 and "endpont" in r.stderr
    r = run("companion", "retrain", "--help")
    assert r.returncode == 0 and "--out" in r.stdout
    r = run("companion", "demo", "--duration", "-1")
    assert r.returncode == 2


def test_companion_run_flies_a_trajectory_against_flowsim_and_lands(tmp_path):
    from companion.sitl import FlowsimProcess
    from reservoir.dataset import read

    with FlowsimProcess("ground", lockstep=True, speed=0.0, seed=3, stderr_path=tmp_path / "fs.err") as fs:
        r = run("companion", "run", "--connect", fs.endpoint, "--duration", "3", "--scene-band", "0.3:1.0",
                "--dataset", str(tmp_path / "run.csv"), timeout=180)
    assert r.returncode == 0, r.stderr[-2000:]
    assert "landed and disarmed" in r.stderr
    d = read(tmp_path / "run.csv")
    m = d["tracking"] == 1
    assert m.sum() >= 290 and 0.25 < d["z_up_m"][m].min() and d["z_up_m"][m].max() < 1.05
