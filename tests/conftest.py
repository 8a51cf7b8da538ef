"""Shared fixtures: a real flowsim in a child process on free loopback ports."""
from __future__ import annotations

import pytest
from harness.sitl import FlowsimProcess


@pytest.fixture
def flowsim_rt(tmp_path):
    """flowsim at real-time pace (twice real time), confined scene, logging to tmp."""
    fs = FlowsimProcess("confined", lockstep=False, speed=2.0, seed=1, log_dir=tmp_path / "fs",
                        stderr_path=tmp_path / "flowsim.stderr")
    fs.start()
    yield fs
    fs.stop()


