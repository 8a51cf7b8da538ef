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




@pytest.hookimpl(wrapper=True)
def pytest_runtest_setup(item):
    return (yield from _skip_on_missing_extra())


@pytest.hookimpl(wrapper=True)
def pytest_runtest_call(item):
    return (yield from _skip_on_missing_extra())


def _skip_on_missing_extra():
    """A test that needs an extra the install lacks (the board's core-only
    venv) is skipped with the one line that names the extra, not failed; a
    test that checks that message catches it itself and still runs."""
    from flightcore.extras import MissingExtraError

    try:
        return (yield)
    except MissingExtraError as exc:
        pytest.skip(str(exc).split(" (")[0])
