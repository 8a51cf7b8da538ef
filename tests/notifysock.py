"""systemd's notify socket, played by a test: a Unix datagram socket whose
path goes to the daemon as NOTIFY_SOCKET (with a 1 s WatchdogSec), and what
the daemon tells it (READY=1, WATCHDOG=1, STOPPING=1, STATUS=...) as lines."""
from __future__ import annotations

import os
import socket
import time
from pathlib import Path


class NotifySocket:
    def __init__(self, folder: Path, timeout_s: float = 0.2):
        self.path = str(Path(folder) / "notify.sock")
        self.sock = socket.socket(socket.AF_UNIX, socket.SOCK_DGRAM)
        self.sock.bind(self.path)
        self.sock.settimeout(timeout_s)
        self.got: list[str] = []

    def env(self, **extra: str) -> dict:
        """The environment a systemd unit with WatchdogSec=1 gives its service."""
        env = dict(os.environ, NOTIFY_SOCKET=self.path, WATCHDOG_USEC="1000000", PYTHONUNBUFFERED="1", **extra)
        env.pop("WATCHDOG_PID", None)
        env.pop("PRC_COMPANION_CONFIG", None)
        return env

    def drain(self, seconds: float) -> list[str]:
        """Collect what arrives for ``seconds``; all lines so far."""
        end = time.monotonic() + seconds
        while time.monotonic() < end:
            try:
                self.got.extend(self.sock.recv(4096).decode().split("\n"))
            except socket.timeout:
                pass
        return self.got

    def wait_for(self, line: str, timeout_s: float) -> bool:
        deadline = time.monotonic() + timeout_s
        while line not in self.got and time.monotonic() < deadline:
            self.drain(0.2)
        return line in self.got

    def close(self) -> None:
        self.sock.close()
