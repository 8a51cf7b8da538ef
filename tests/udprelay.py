"""A UDP relay between a real flowsim and a real companion, for the tests
that need to stand on the wire: it forwards both ways over loopback, can
drop flowsim -> companion while ``paused`` is set, ``inject`` sends a frame
from its companion-side socket (the autopilot's own address, as the
companion sees it), and it records what the companion sends: setpoints
(wall time, afz NED), heartbeats (wall time, type, autopilot) and commands
(wall time, COMMAND_LONG id, confirmation)."""
from __future__ import annotations

import select
import socket
import threading
import time

from pymavlink.dialects.v20 import common as M


class Relay(threading.Thread):
    def __init__(self, listen_port: int, companion_port: int):
        super().__init__(daemon=True)
        self.fs = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.fs.bind(("127.0.0.1", listen_port))
        self.c = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.c_addr = ("127.0.0.1", companion_port)
        self.fs_addr = None
        self.paused = threading.Event()
        self.stop = threading.Event()
        self.parser = M.MAVLink(None)
        self.parser.robust_parsing = True
        self.setpoints: list[tuple[float, float]] = []
        self.heartbeats: list[tuple[float, int, int]] = []
        self.commands: list[tuple[float, int, int]] = []

    def inject(self, frame: bytes) -> None:
        self.c.sendto(frame, self.c_addr)

    def run(self):
        while not self.stop.is_set():
            for s in select.select([self.fs, self.c], [], [], 0.02)[0]:
                data, addr = s.recvfrom(65535)
                if s is self.fs:
                    self.fs_addr = addr
                    if not self.paused.is_set():
                        self.c.sendto(data, self.c_addr)
                    continue
                for m in self.parser.parse_buffer(data) or []:
                    if m.get_type() == "SET_POSITION_TARGET_LOCAL_NED":
                        self.setpoints.append((time.monotonic(), m.afz))
                    elif m.get_type() == "HEARTBEAT":
                        self.heartbeats.append((time.monotonic(), m.type, m.autopilot))
                    elif m.get_type() == "COMMAND_LONG":
                        self.commands.append((time.monotonic(), m.command, m.confirmation))
                if self.fs_addr:
                    self.fs.sendto(data, self.fs_addr)

    def close(self) -> None:
        self.stop.set()
        self.join(2)
