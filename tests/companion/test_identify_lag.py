"""``companion identify-lag``: the motors' time constant from a recorded flight.

A random-trajectory flight without feedforward, flown by ``companion run``
against a lockstep flowsim (whose motors lag the command by 30 ms) and
recorded to CSV, identifies a lag of that order; the recorded multisine
flight of ``tests/data`` (its thrust hardly moves) is reported as not
identified, with exit status 3; a bad file gets one line and status 2."""
from __future__ import annotations

import json
import lzma
import subprocess
import sys
from pathlib import Path

import pytest

from harness.sitl import FlowsimProcess

DATA = Path(__file__).resolve().parents[1] / "data"


def _companion(*args, timeout=180):
    return subprocess.run([sys.executable, "-m", "companion", *args], capture_output=True, text=True, timeout=timeout)


@pytest.mark.slow
def test_a_random_flight_identifies_flowsims_motor_lag(tmp_path):
    csv = tmp_path / "random.csv"
    with FlowsimProcess("ground", lockstep=True, speed=0.0, seed=4, stderr_path=tmp_path / "fs.err") as fs:
        r = _companion("run", "--connect", fs.endpoint, "--trajectory", "random", "--duration", "15",
                       "--scene-band", "0.4:1.4", "--no-feedforward", "--dataset", str(csv))
    assert r.returncode == 0, r.stderr[-2000:]
    r = _companion("identify-lag", str(csv), "--json")
    assert r.returncode == 0, r.stderr
    out = json.loads(r.stdout)
    (fit,) = out["logs"]
    assert fit["identified"] and fit["samples"] >= 1000 and fit["contrast"] < 0.7
    assert 0.015 <= out["motor_tau_s"] <= 0.040  # flowsim's motors: 30 ms
    r = _companion("identify-lag", str(csv))
    assert r.returncode == 0 and r.stdout.strip().splitlines()[-1] == f"[vehicle] motor_tau_s = {out['motor_tau_s']:.4f}"


def test_a_multisine_flight_does_not_identify_it_and_a_bad_file_is_one_line(tmp_path):
    csv = tmp_path / "flowsim-confined.csv"
    csv.write_bytes(lzma.decompress((DATA / "flowsim-confined.csv.xz").read_bytes()))
    (tmp_path / "flowsim-confined.csv.meta.json").write_bytes((DATA / "flowsim-confined.csv.meta.json").read_bytes())
    r = _companion("identify-lag", str(csv))
    assert r.returncode == 3, r.stderr
    assert "not identified" in r.stdout and "no log identified the motors' lag" in r.stderr
    bad = tmp_path / "bad.csv"
    bad.write_bytes(b"\x00\xff" * 50)
    r = _companion("identify-lag", str(bad))
    assert r.returncode == 2 and "Traceback" not in r.stderr
    assert len(r.stderr.strip().splitlines()) == 1 and r.stderr.startswith("companion identify-lag: error:")
    r = _companion("identify-lag", str(csv), "--mass", "nan")
    assert r.returncode == 2 and "--mass nan: out of range" in r.stderr
