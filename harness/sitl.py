"""Start flowsim as a child process on free loopback ports.

Used by ``prc-sitl demo`` and by the tests, so both talk to a real flowsim
over real UDP, exactly as they would to a PX4 SITL.
"""
from __future__ import annotations

import glob
import os
import signal
import socket
import subprocess
import sys
import time
from dataclasses import dataclass, field
from pathlib import Path


#: ports this process has handed out: the kernel may give a port it just
#: freed again at once, and two of a flight's ports were once the same (the
#: GCS link bound the companion's port, and the flight never connected)
_HANDED_OUT: set[int] = set()


def free_udp_port() -> int:
    """A loopback UDP port free now and not handed out before by this process."""
    for _ in range(1000):
        with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
            s.bind(("127.0.0.1", 0))
            port = s.getsockname()[1]
        if port not in _HANDED_OUT:
            _HANDED_OUT.add(port)
            return port
    raise RuntimeError("no free loopback UDP port that this process has not used already")


@dataclass
class SitlPorts:
    onboard: int = field(default_factory=free_udp_port)  # companion listens here
    onboard_local: int = field(default_factory=free_udp_port)
    gcs: int = field(default_factory=free_udp_port)
    gcs_local: int = field(default_factory=free_udp_port)
    truth: int = field(default_factory=free_udp_port)


class FlowsimProcess:
    """``flowsim`` in a child process; a context manager that stops it."""

    def __init__(
        self,
        scene: str = "confined",
        lockstep: bool = True,
        speed: float = 0.0,
        seed: int = 0,
        log_dir: str | os.PathLike | None = None,
        extra_args: list[str] | None = None,
        ports: SitlPorts | None = None,
        stderr_path: str | os.PathLike | None = None,
    ):
        self.ports = ports or SitlPorts()
        self.log_dir = Path(log_dir) if log_dir else None
        args = [
            sys.executable, "-m", "flowsim",
            "--scene", scene,
            "--speed", repr(speed),
            "--seed", str(seed),
            "--host", "127.0.0.1",
            "--bind", "127.0.0.1",
            "--onboard-port", str(self.ports.onboard),
            "--onboard-local-port", str(self.ports.onboard_local),
            "--gcs-port", str(self.ports.gcs),
            "--gcs-local-port", str(self.ports.gcs_local),
            "--truth-port", str(self.ports.truth),
        ]
        if lockstep:
            args.append("--lockstep")
        if self.log_dir is not None:
            args += ["--log-dir", str(self.log_dir)]
        else:
            args.append("--no-log")
        args += list(extra_args or [])
        self.args = args
        self.stderr_path = Path(stderr_path) if stderr_path else None
        self.proc: subprocess.Popen | None = None

    @property
    def endpoint(self) -> str:
        """The companion's pymavlink endpoint for the offboard link."""
        return f"udpin:127.0.0.1:{self.ports.onboard}"

    @property
    def gcs_endpoint(self) -> str:
        return f"udpin:127.0.0.1:{self.ports.gcs}"

    def start(self) -> "FlowsimProcess":
        err = open(self.stderr_path, "wb") if self.stderr_path else subprocess.DEVNULL
        env = dict(os.environ, PYTHONUNBUFFERED="1")
        self.proc = subprocess.Popen(self.args, stdout=subprocess.DEVNULL, stderr=err, env=env)
        return self

    def stop(self, timeout_s: float = 10.0) -> int | None:
        if self.proc is None:
            return None
        if self.proc.poll() is None:
            self.proc.send_signal(signal.SIGINT)
            try:
                self.proc.wait(timeout_s)
            except subprocess.TimeoutExpired:
                self.proc.kill()
                self.proc.wait()
        return self.proc.returncode

    def exit_report(self, lines: int = 5) -> str | None:
        """None while flowsim runs; once it has exited, its status and the
        last ``lines`` lines of its stderr (where its refusals are)."""
        if self.proc is None or self.proc.poll() is None:
            return None
        tail = ""
        if self.stderr_path is not None and self.stderr_path.exists():
            text = self.stderr_path.read_text(errors="replace").strip().splitlines()
            tail = "; ".join(text[-lines:])
        return f"flowsim exited with status {self.proc.returncode}" + (f": {tail}" if tail else "")

    def log_file(self) -> Path | None:
        """flowsim's dataset CSV of this run (after stop)."""
        if self.log_dir is None:
            return None
        files = sorted(glob.glob(str(self.log_dir / "flowsim-*.csv")), key=os.path.getmtime)
        return Path(files[-1]) if files else None

    def __enter__(self) -> "FlowsimProcess":
        return self.start()

    def __exit__(self, *exc) -> None:
        self.stop()


def wait_until(pred, timeout_s: float, poll_s: float = 0.05) -> bool:
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        if pred():
            return True
        time.sleep(poll_s)
    return False
