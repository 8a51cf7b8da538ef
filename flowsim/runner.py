"""The SITL main loop: clock modes, the truth channel and flowsim's own log.

Clock modes
-----------
- real time: one 10 ms control tick per 10 ms of wall clock;
- ``speed`` X: X times real time (``speed=0``: as fast as the CPU allows).
  Paced (real time or ``speed`` X), flowsim sleeps until each tick and then
  reads its links: what came in meanwhile is handled at the tick, where a
  setpoint takes effect anyway (PX4's controllers take the latest offboard
  setpoint at their next cycle), and no datagram wakes it between ticks
  (each wake-up is paid by the sender's ``sendto``: the companion's, on a
  shared host);
- lockstep: the clock holds at t = 0 (telemetry repeated at 10 Hz of wall
  clock) until the first setpoint comes; then each control tick waits for
  the SET_POSITION_TARGET_LOCAL_NED that answers the last tick, recognised
  by its ``time_boot_ms`` echoing the tick's vehicle time (a companion that
  follows vehicle time does this naturally; a real PX4 ignores the field).
  A flight is then a deterministic function of the seeds. If no answer
  comes within ``lockstep_timeout_s`` of wall clock, the clock runs on at
  the ``speed`` pace until answers resume, so a dead companion still meets
  the offboard-loss failsafe in vehicle time. Ask for LOCAL_POSITION_NED at
  100 Hz and answer each one.

The truth channel
-----------------
The residual force flowsim really applies is sent, for evaluation only, as
DEBUG_VECT ``RES_ENU`` (x, y, z in N, world ENU, ``time_usec`` = vehicle
time of the tick it acts over) to a separate UDP port that no PX4 link
uses. The companion's control path never reads it; only its ``oracle``
evaluation predictor does. It is also in flowsim's log.
"""
from __future__ import annotations

import logging
import math
import os
import select
import socket
import time
from dataclasses import dataclass, field
from pathlib import Path

from pymavlink.dialects.v20 import common as mavlink

from flightcore import mavpack
from flightcore.dataset import DatasetWriter
from flightcore.residual import residual_velocity_difference, thrust_up_from_norm
from flightcore.constants import G_M_S2

from .px4.link import Throttled
from .px4.server import Px4Face
from .sim import CONTROL_DT_S, Simulation, Snapshot

log = logging.getLogger("flowsim")

TRUTH_NAME = b"RES_ENU"
# Lockstep: how long to poll for the companion's answer before sleeping in
# select (a wake-up from select costs more than a tick's work on a VM's vCPU)
LOCKSTEP_SPIN_S = 0.002
PACED_SLEEP_MAX_S = 0.05  # paced: at most this long asleep before the stop flag is checked again
_yield_cpu = getattr(os, "sched_yield", lambda: time.sleep(0))


@dataclass
class Clock:
    speed: float = 1.0  # multiple of real time; 0 = as fast as possible
    lockstep: bool = False
    lockstep_timeout_s: float = 1.0

    def __post_init__(self) -> None:
        if not (self.speed >= 0 and math.isfinite(self.speed)):
            raise ValueError(f"speed must be a finite number >= 0, got {self.speed}")
        if self.lockstep_timeout_s <= 0:
            raise ValueError("lockstep timeout must be > 0 s")


class TruthPublisher:
    """DEBUG_VECT 'RES_ENU' to an evaluation-only UDP port."""

    def __init__(self, host: str, port: int, sysid: int = 1, bind: str = "127.0.0.1"):
        self.addr = (host, port)
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        # bound, so that its (never read) receive side is no more open than the links
        self.sock.bind((bind, 0))
        self.mav = mavlink.MAVLink(None, srcSystem=sysid, srcComponent=mavlink.MAV_COMP_ID_AUTOPILOT1)
        self._packer = mavpack.FramePacker(mavlink.MAVLink_debug_vect_message)  # pymavlink's bytes, faster

    def publish(self, snap: Snapshot) -> None:
        fx, fy, fz = snap.residual_true_enu_N.tolist()
        buf = self._packer.frame(self.mav, (TRUTH_NAME, int(round(snap.t_s * 1e6)), fx, fy, fz))
        mavpack.advance(self.mav, buf)
        try:
            self.sock.sendto(buf, self.addr)
        except OSError:
            pass

    def close(self) -> None:
        self.sock.close()


FLOWSIM_COLUMNS = (
    "t_s", "z_up_m", "vz_up_m_s", "az_up_m_s2", "thrust_norm", "thrust_up_N",
    "residual_N", "residual_true_N",
    "x_enu_m", "y_enu_m", "residual_true_x_N", "residual_true_y_N",
    "hover_thrust", "armed", "mode", "floor_z_m",
)


class FlowsimLog:
    """flowsim's dataset (one row per tick, the shared format) and events."""

    def __init__(self, directory: str | os.PathLike, meta: dict, mass_kg: float, hover_thrust: float):
        self.dir = Path(directory)
        self.dir.mkdir(parents=True, exist_ok=True)
        stamp = time.strftime("%Y%m%d-%H%M%S")
        base = self.dir / f"flowsim-{stamp}-{os.getpid()}"
        self.path = base.with_suffix(".csv")
        # its fsyncs in a thread of their own: a slow disk never holds the simulation's clock
        self.writer = DatasetWriter(self.path, meta=meta, columns=FLOWSIM_COLUMNS, fsync_in_thread=True)
        self.events_path = base.with_suffix(".events.log")
        self._events = open(self.events_path, "a", buffering=1)
        self.mass_kg = mass_kg
        self.hover_thrust = hover_thrust
        self._prev: dict | None = None

    def event(self, t_s: float, text: str) -> None:
        self._events.write(f"{t_s:10.3f} {text}\n")

    def write(self, snap: Snapshot, az_up: float) -> None:
        # Python floats throughout (numpy's scalars take the writer's slow path)
        qx, qy = snap.q_enu_flu[1:3].tolist()
        x, y, z = snap.pos_enu_m.tolist()
        fx, fy, fz = snap.residual_true_enu_N.tolist()
        R33 = 1 - 2 * (qx ** 2 + qy ** 2)
        row = {
            "t_s": float(snap.t_s),
            "z_up_m": z,
            "vz_up_m_s": float(snap.vel_enu_m_s[2]),
            "az_up_m_s2": float(az_up),
            "thrust_norm": float(snap.thrust_norm),
            "thrust_up_N": float(thrust_up_from_norm(snap.thrust_norm, self.hover_thrust, self.mass_kg, R33)),
            "residual_true_N": fz,
            "x_enu_m": x,
            "y_enu_m": y,
            "residual_true_x_N": fx,
            "residual_true_y_N": fy,
            "hover_thrust": float(snap.hover_thrust),
            "armed": int(snap.armed),
            "mode": int(snap.mode_custom),
            "floor_z_m": float(snap.floor_z_m),
        }
        # residual_N of the previous row is known now (one tick late)
        if self._prev is not None:
            p = self._prev
            p["residual_N"] = float(
                residual_velocity_difference(p["vz_up_m_s"], row["vz_up_m_s"], p["thrust_up_N"], self.mass_kg, CONTROL_DT_S)
            )
            self.writer.write(p)
        self._prev = row

    def close(self) -> None:
        if self._prev is not None:
            self.writer.write(self._prev)
            self._prev = None
        self.writer.close()
        self._events.close()


@dataclass
class RunStats:
    ticks: int = 0
    wall_s: float = 0.0
    lockstep_timeouts: int = 0
    late_ticks: int = 0
    extra: dict = field(default_factory=dict)

    @property
    def real_time_factor(self) -> float:
        return self.ticks * CONTROL_DT_S / self.wall_s if self.wall_s > 0 else math.nan


class Runner:
    """Drive a :class:`Simulation` and its :class:`Px4Face` in one clock mode."""

    def __init__(
        self,
        sim: Simulation,
        face: Px4Face,
        clock: Clock,
        truth: TruthPublisher | None = None,
        flog: FlowsimLog | None = None,
        scene_changes: list[tuple[float, str]] | None = None,
    ):
        self.sim = sim
        self.face = face
        self.clock = clock
        self.truth = truth
        self.flog = flog
        self.scene_changes = sorted(scene_changes or [])
        # a flight has a handful of events; 20 at once, then one a second with a count of the rest
        self._event_log = Throttled(log, burst=20, period_s=1.0)
        self.stats = RunStats()
        self._stop = False
        self._lockstep_engaged = False
        self._ever_engaged = False

    def stop(self) -> None:
        self._stop = True

    def _wait(self, timeout_s: float) -> None:
        if timeout_s <= 0:
            return
        fds = [l.fileno() for l in self.face.links]
        try:
            select.select(fds, [], [], timeout_s)
        except (OSError, ValueError):
            time.sleep(min(timeout_s, 0.01))

    def _wait_for_answer(self, t_ms: int, timeout_s: float | None) -> bool:
        """Lockstep: poll until a setpoint answering the tick at ``t_ms`` came
        (its time_boot_ms echoes the telemetry's); False on timeout. With no
        timeout (the start), keep republishing the held telemetry so that a
        client can find the vehicle and answer."""
        start = time.monotonic()
        last_pub = start
        while not self._stop:
            self.face.poll()
            if self.face.last_setpoint_time_ms >= t_ms:
                return True
            now = time.monotonic()
            if timeout_s is not None and now - start >= timeout_s:
                return False
            if timeout_s is None and now - last_pub >= 0.1:
                self.face.republish(everything=True)
                last_pub = now
            elif now - last_pub >= 1.0:
                self.face.republish()
                last_pub = now
            if timeout_s is not None and now - start < LOCKSTEP_SPIN_S:
                # the answer comes within tens of microseconds: a sleep's wake-up costs
                # more; whoever else is runnable on this core (the companion) goes first
                _yield_cpu()
                continue
            self._wait(0.05 if timeout_s is None else min(start + timeout_s - now, 0.05))
        return False

    def run(self, duration_s: float | None = None) -> RunStats:
        sim, face, clock = self.sim, self.face, self.clock
        t_wall0 = time.monotonic()
        pace_t0 = t_wall0
        pace_tick0 = sim.tick
        end_tick = None if duration_s is None else sim.tick + int(round(duration_s / CONTROL_DT_S))
        last_t_ms = None  # vehicle time of the last published tick
        try:
            while not self._stop and (end_tick is None or sim.tick < end_tick):
                # ---- wait for the tick ----
                if clock.lockstep and last_t_ms is not None:
                    if not self._ever_engaged:
                        # hold the clock at the first tick until the companion answers it
                        if not self._wait_for_answer(last_t_ms, None):
                            break
                        self._ever_engaged = self._lockstep_engaged = True
                        log.info("lockstep engaged at t=%.2f s", sim.t_s)
                    elif self._lockstep_engaged:
                        if not self._wait_for_answer(last_t_ms, clock.lockstep_timeout_s):
                            if self._stop:
                                break
                            self.stats.lockstep_timeouts += 1
                            log.warning("lockstep: no answer to t=%.2f s within %.1f s; the clock runs on "
                                        "until setpoints echo the vehicle time again", sim.t_s, clock.lockstep_timeout_s)
                            self._lockstep_engaged = False
                            pace_t0, pace_tick0 = time.monotonic(), sim.tick
                    elif face.last_setpoint_time_ms >= last_t_ms:
                        self._lockstep_engaged = True
                        log.info("lockstep re-engaged at t=%.2f s", sim.t_s)
                if not (clock.lockstep and self._lockstep_engaged):
                    if clock.speed > 0:
                        target = pace_t0 + (sim.tick - pace_tick0) * CONTROL_DT_S / clock.speed
                        while not self._stop:
                            now = time.monotonic()
                            if now >= target:
                                break
                            time.sleep(min(target - now, PACED_SLEEP_MAX_S))
                        face.poll()
                        if time.monotonic() - target > 0.5:
                            self.stats.late_ticks += 1
                            pace_t0, pace_tick0 = time.monotonic(), sim.tick  # don't try to catch up
                    else:
                        face.poll()
                if self._stop:
                    break
                if last_t_ms is not None:
                    sim.advance()
                    self.stats.ticks += 1
                # ---- scene changes ----
                while self.scene_changes and self.scene_changes[0][0] <= sim.t_s + 1e-9:
                    _, name = self.scene_changes.pop(0)
                    sim.set_scene(name)
                    self._event(f"scene -> {name}")
                # ---- the tick: control and telemetry at t_k; physics at the next wait ----
                snap = sim.control()
                for ev in sim.commander.pop_events():
                    self._event(ev.text, ev.t_s)
                if self.truth is not None:  # before the telemetry: an oracle finds it in time
                    self.truth.publish(snap)
                face.publish(snap)
                if self.flog is not None:
                    R = sim.R_body_to_enu
                    az_up = float((R @ snap.specific_force_flu_m_s2)[2] - G_M_S2)
                    self.flog.write(snap, az_up)
                last_t_ms = int(round(snap.t_s * 1000))
                # the next tick's physics needs nothing the companion will send: in
                # lockstep it is computed now, in the time the wait would otherwise
                # idle (advance() takes it if no command changed what it read);
                # running free or paced there is no wait to fill
                if clock.lockstep and self._lockstep_engaged:
                    sim.prepare_advance()
        finally:
            self.stats.wall_s = time.monotonic() - t_wall0
        return self.stats

    def _event(self, text: str, t_s: float | None = None) -> None:
        """An event (mode change, failsafe, scene change): always into the
        log's events file, and onto stderr unless a flood of them (fuzzed
        valid commands) would bury everything else there."""
        t = self.sim.t_s if t_s is None else t_s
        self._event_log.info("[t=%.2f] %s", t, text)
        if self.flog is not None:
            self.flog.event(t, text)

    def close(self) -> None:
        self.face.close()
        if self.truth is not None:
            self.truth.close()
        if self.flog is not None:
            self.flog.close()
