"""companion.sdnotify over a real Unix datagram socket; systemd-analyze verify on the units.

systemd-analyze comes with Debian/Ubuntu's ``systemd`` package
(``apt-get install -y systemd``); without it the verify tests skip.
"""
from __future__ import annotations

import os
import re
import shutil
import socket
import subprocess
import sys
import tempfile
from pathlib import Path

import pytest

from companion import sdnotify

UNITS = Path(__file__).resolve().parents[2] / "systemd"


# --------------------------------------------------------------------------- sd_notify

@pytest.fixture
def notify_socket(monkeypatch):
    # a short directory: AF_UNIX paths are limited to 107 bytes, pytest's tmp_path can be longer
    with tempfile.TemporaryDirectory(prefix="sdn-", dir="/tmp") as d:
        path = os.path.join(d, "notify.sock")
        with socket.socket(socket.AF_UNIX, socket.SOCK_DGRAM) as sock:
            sock.bind(path)
            sock.settimeout(2.0)
            monkeypatch.setenv("NOTIFY_SOCKET", path)
            yield sock


def _recv(sock) -> str:
    return sock.recv(4096).decode()


def test_sdnotify_sends_to_socket(notify_socket):
    assert sdnotify.ready("flying")
    assert _recv(notify_socket) == "READY=1\nSTATUS=flying"
    assert sdnotify.ready()
    assert _recv(notify_socket) == "READY=1"
    assert sdnotify.watchdog_ping()
    assert _recv(notify_socket) == "WATCHDOG=1"
    assert sdnotify.status("refit 3: rmse 1.2 cm")
    assert _recv(notify_socket) == "STATUS=refit 3: rmse 1.2 cm"
    assert sdnotify.stopping()
    assert _recv(notify_socket) == "STOPPING=1"


def test_sdnotify_abstract_socket(monkeypatch):
    name = f"prc-companion-test-{os.getpid()}"
    with socket.socket(socket.AF_UNIX, socket.SOCK_DGRAM) as sock:
        sock.bind("\0" + name)
        sock.settimeout(2.0)
        monkeypatch.setenv("NOTIFY_SOCKET", "@" + name)
        assert sdnotify.watchdog_ping()
        assert _recv(sock) == "WATCHDOG=1"


def test_sdnotify_noop_outside_systemd(monkeypatch):
    monkeypatch.delenv("NOTIFY_SOCKET", raising=False)
    assert sdnotify.ready("x") is False
    assert sdnotify.watchdog_ping() is False and sdnotify.stopping() is False


def test_watchdog_interval():
    pid = str(os.getpid())
    assert sdnotify.watchdog_interval_s(env={}) is None
    assert sdnotify.watchdog_interval_s(env={"WATCHDOG_USEC": "2000000"}) == 2.0
    assert sdnotify.watchdog_interval_s(env={"WATCHDOG_USEC": "2000000", "WATCHDOG_PID": pid}) == 2.0
    assert sdnotify.watchdog_interval_s(env={"WATCHDOG_USEC": "2000000", "WATCHDOG_PID": "1"}) is None
    assert sdnotify.watchdog_interval_s(env={"WATCHDOG_USEC": "0"}) is None
    assert sdnotify.watchdog_interval_s(env={"WATCHDOG_USEC": "soon"}) is None


# --------------------------------------------------------------------------- the units

SYSTEMD_ANALYZE = shutil.which("systemd-analyze")
needs_analyze = pytest.mark.skipif(
    SYSTEMD_ANALYZE is None,
    reason="systemd-analyze not found: install the 'systemd' apt package (apt-get install -y systemd)",
)

# Lines of `systemd-analyze verify` output that are about the test machine,
# not about the units. Besides these, two adaptations keep the environment out:
# --man=no (verify otherwise runs `man` for Documentation= and fails where man
# pages are absent) and ExecStart pointed at the installed executable (verify
# fails on a missing binary). On Debian 12 (systemd 252, in a container without
# systemd as PID 1, users prc-companion/flowsim absent) verify prints nothing
# for these units; the pattern below is a precaution for a CI container whose
# systemd-analyze tries the system bus. Filter nothing broader: a filtered line
# is a unit error that goes unseen.
ENVIRONMENT_ONLY = [
    re.compile(r"System has not been booted with systemd|Failed to connect to (system scope )?bus"),
]


def _verify(unit: str, tmp_path: Path, text: str | None = None) -> tuple[int, list[str]]:
    """Copy the unit (or ``text``) into tmp with ExecStart rewritten to this
    environment's real executable, run verify, return (rc, output lines that matter)."""
    text = (UNITS / unit).read_text() if text is None else text
    prog = {"companion.service": "companion", "flowsim.service": "flowsim"}[unit]
    exe = shutil.which(prog) or shutil.which(prog, path=str(Path(sys.executable).parent))
    assert exe, f"{prog} is not installed in this environment (pip install -e .)"
    # verify checks that ExecStart's binary exists and is executable; /usr/bin/env
    # does, but the units must also run the right program, so point at it directly.
    text, n = re.subn(rf"^ExecStart=/usr/bin/env {prog} ", f"ExecStart={exe} ", text, flags=re.M)
    assert n == 1, f"{unit}: expected one 'ExecStart=/usr/bin/env {prog} ...' line"
    copy = tmp_path / unit
    copy.write_text(text)
    proc = subprocess.run(
        [SYSTEMD_ANALYZE, "verify", "--man=no", str(copy)],  # --man=no: man pages are not installed in CI
        capture_output=True, text=True, timeout=30,
    )
    lines = [ln for ln in (proc.stdout + proc.stderr).splitlines() if ln.strip()]
    relevant = [ln for ln in lines if not any(p.search(ln) for p in ENVIRONMENT_ONLY)]
    return proc.returncode, relevant


@needs_analyze
@pytest.mark.parametrize("unit", ["companion.service", "flowsim.service"])
def test_unit_verifies(unit, tmp_path):
    rc, lines = _verify(unit, tmp_path)
    # verify prints unknown keys, bad values and unsafe settings as warnings with rc 0,
    # so any remaining line is a failure, not only a non-zero exit status.
    assert rc == 0 and not lines, "\n".join([f"systemd-analyze verify {unit}: rc={rc}", *lines])


@needs_analyze
@pytest.mark.parametrize("bad, word", [("Restartt=always", "Restartt"), ("WatchdogSec=soon", "Failed to parse")])
def test_verify_catches_a_broken_unit(tmp_path, bad, word):
    """The filter above lets real errors through."""
    text = (UNITS / "companion.service").read_text().replace("[Service]\n", f"[Service]\n{bad}\n", 1)
    rc, lines = _verify("companion.service", tmp_path, text)
    assert any(word in ln for ln in lines), lines


def test_companion_unit_settings():
    """What the daemon relies on, stated once more than verify can check it."""
    text = (UNITS / "companion.service").read_text()
    settings = {}
    for line in text.splitlines():
        if "=" in line and not line.startswith(("#", ";")):
            k, _, v = line.partition("=")
            settings.setdefault(k.strip(), []).append(v.strip())
    one = {k: v[-1] for k, v in settings.items()}
    assert one["Type"] == "notify" and one["NotifyAccess"] == "main"
    assert one["ExecStart"].startswith("/usr/bin/env companion daemon --config /etc/prc-companion/companion.toml")
    assert one["WatchdogSec"] == "2s" and one["Restart"] == "on-failure"
    assert one["KillSignal"] == "SIGTERM" and int(one["TimeoutStopSec"].rstrip("s")) >= 60
    assert one["User"] == "prc-companion" and "dialout" in one["SupplementaryGroups"]
    assert "/dev/ttyTHS1 rw" in settings["DeviceAllow"]
    env = " ".join(settings["Environment"])
    assert "OPENBLAS_NUM_THREADS=1" in env and "OMP_NUM_THREADS=1" in env
    for d in ("StateDirectory", "LogsDirectory", "ConfigurationDirectory"):
        assert one[d] == "prc-companion"
