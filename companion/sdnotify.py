"""sd_notify(3) without a dependency (after nobodd's ``systemd.py``).

A no-op outside systemd (``NOTIFY_SOCKET`` unset). Ping the watchdog from the
control loop itself, and only while it makes progress (the daemon's
``Watchdog``: a tick ran recently, or it is legitimately waiting for the
autopilot), so that a stalled or stuck loop is what systemd catches::

    from companion import sdnotify
    sdnotify.ready("flying multisine")       # Type=notify: start-up done
    every = sdnotify.watchdog_interval_s()   # None when no watchdog; ping at half of it
    sdnotify.watchdog_ping()                 # from the tick
    sdnotify.stopping()                      # on SIGTERM, before landing
"""
from __future__ import annotations

import os
import socket

__all__ = ["notify", "ready", "stopping", "status", "watchdog_ping", "watchdog_interval_s"]


def notify(*fields: str, env=os.environ) -> bool:
    """Send ``KEY=VALUE`` fields as one datagram; False when not under systemd."""
    addr = env.get("NOTIFY_SOCKET")
    if not addr:
        return False
    if addr[0] == "@":  # abstract namespace socket
        addr = "\0" + addr[1:]
    try:
        with socket.socket(socket.AF_UNIX, socket.SOCK_DGRAM | socket.SOCK_CLOEXEC) as sock:
            sock.sendto("\n".join(fields).encode(), addr)
    except OSError:  # systemd went away: never let a notification stop the flight
        return False
    return True


def ready(status: str | None = None) -> bool:
    return notify("READY=1", *([f"STATUS={status}"] if status else []))


def stopping() -> bool:
    return notify("STOPPING=1")


def status(text: str) -> bool:
    return notify(f"STATUS={text}")


def watchdog_ping() -> bool:
    return notify("WATCHDOG=1")


def watchdog_interval_s(env=os.environ) -> float | None:
    """systemd's WatchdogSec for this process (WATCHDOG_USEC, if WATCHDOG_PID is us), or None."""
    try:
        usec = int(env.get("WATCHDOG_USEC", ""))
    except ValueError:
        return None
    pid = env.get("WATCHDOG_PID")
    if usec <= 0 or (pid and pid != str(os.getpid())):
        return None
    return usec / 1e6
