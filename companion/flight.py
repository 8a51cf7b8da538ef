"""One flight: the offboard sequence a real PX4 needs, and the 100 Hz tick.

Sequence (vehicle time): stream setpoints for 1 s -> switch to OFFBOARD ->
arm -> climb to the trajectory's start -> settle -> track the trajectory
(feedforward on, if asked) -> land (AUTO.LAND) -> done when disarmed. With
``auto_arm`` off (the daemon's default) the companion never switches modes
or arms: its setpoints hold the vehicle where it is until the pilot (or a
ground station) arms and selects OFFBOARD, and then it climbs and flies.

Each tick is driven by a LOCAL_POSITION_NED (flowsim sends it last in its
tick; a real PX4 sends it at the requested 100 Hz). It reads the state,
closes the residual target of the previous tick, advances the predictor
with ``xi_t = [v_z, f_z, p_z]``, and sends one SET_POSITION_TARGET_LOCAL_NED
with position, velocity and acceleration, the acceleration carrying the
feedforward ``-delta_f_hat/m``. One setpoint per telemetry tick is also what
flowsim's lockstep waits for.
"""
from __future__ import annotations

import enum
import logging
import math
import os
import threading
import time
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from flightcore.dataset import COLUMNS, DatasetWriter
from flightcore.vehicle import P600_MASS_KG
from reservoir.predictor import OnlineLearner, Predictor

from .commands import CommandRequest
from .estimator import LateralResidualEstimator, ResidualEstimator, Sample
from .feedforward import (GAIN_TAU_S, GATE_FADE_OUT_S, GATE_LOWPASS_TAU_S, GATE_WARM_UP_S, HIGHPASS_TAU_S,
                          MAX_FRACTION_OF_WEIGHT, RATE_LIMIT_M_S3, STALE_RAMP_S, Feedforward, SkillGate)
from .link import M, PX4_AUTO_LAND, YAW_ENU_NORTH_RAD, VehicleLink
from .modelcheck import target_lag_mismatch
from .predictors import ZeroPredictor
from .refit import max_abs_target_N
from .ring import FloatRing
from .trajectory import Ramp, Trajectory

log = logging.getLogger("companion.flight")

DATASET_COLUMNS = tuple(COLUMNS) + ("tracking", "t_traj_s", "phase", "ff_gate_open", "ff_gain")
#: the heading held when the telemetry has none: north, as PX4 boots
YAW_ENU_UNKNOWN = YAW_ENU_NORTH_RAD
#: how far ahead of the telemetry's time the trajectory's setpoint is taken:
#: one control period. A setpoint made from the telemetry of t_k reaches the
#: autopilot after its controller has run on t_k, so it is flown from the
#: next cycle on; the reference of that cycle, not of t_k, is what it should
#: carry. (Validation flights, seeds 21-23 in four cells: the with-feedforward
#: altitude RMSE 12 % lower on average than with the setpoint of t_k; CHANGELOG.)
REFERENCE_LEAD_S = 0.01


def free_space_mb(path) -> float:
    st = os.statvfs(path)
    return st.f_bavail * st.f_frsize / 1e6


class Phase(enum.Enum):
    """Where the flight is; values read as log lines."""

    CONNECTING = "waiting for the autopilot's telemetry"
    STREAMING = "streaming setpoints before asking for OFFBOARD"
    SWITCHING = "asking PX4 for OFFBOARD"
    ARMING = "arming"
    CLIMBING = "climbing to the trajectory's start"
    SETTLING = "holding at the trajectory's start"
    TRACKING = "flying the trajectory"
    LANDING = "landing (AUTO.LAND)"
    DONE = "landed and disarmed"
    ABORTED = "aborted"


PHASE_CODES = {p: i for i, p in enumerate(Phase)}


@dataclass
class FlightConfig:
    """How one flight flies. These are the defaults of every flight: the
    daemon's configuration (:mod:`companion.config`) takes its defaults for
    the keys that feed a field from here (:func:`companion.config.flight_config`)."""

    mass_kg: float = P600_MASS_KG
    hover_thrust_norm: float | None = None  # None: read MPC_THR_HOVER from PX4
    feedforward: bool = True
    ff_max_fraction: float = MAX_FRACTION_OF_WEIGHT
    ff_rate_limit_m_s3: float = RATE_LIMIT_M_S3
    stale_s: float = STALE_RAMP_S  # telemetry older than this: the feedforward ramps to zero (over as long)
    residual_method: str = "velocity"
    # > 0: the residual subtracts the motors' lagged thrust (companion.identify finds
    # the lag from telemetry); 0: the commanded thrust, the paper's target
    motor_tau_s: float = 0.0
    stream_s: float = 1.0
    settle_s: float = 2.0  # hold at the start until settled this long
    climb_speed_m_s: float = 1.0
    # the trajectory's setpoint is its reference this long after the telemetry's time
    # (the error is still measured against the reference at that time); 0: none
    reference_lead_s: float = REFERENCE_LEAD_S
    retry_s: float = 0.5
    max_retries: int = 10
    control_rate_hz: float = 100.0
    connect_timeout_s: float = 10.0  # wait this long for PX4's heartbeat (inf: for ever)
    dataset_rotate_mb: float = 0.0  # start a new dataset file past this size (0: never)
    min_free_mb: float = 0.0  # stop recording (not flying) when the disk has less free
    keep_rows: bool = True  # also keep every row in memory (the result's columns); off for a daemon
    auto_arm: bool = True  # switch PX4 to OFFBOARD and arm it; False: wait for the pilot to
    skill_gate: bool = True  # no feedforward while the prediction does worse than the target's mean (SkillGate)
    ff_gain_tau_s: float = GAIN_TAU_S  # the gate's gain on the prediction flown (SkillGate.gain); 0: none
    ff_gate_warm_up_s: float = GATE_WARM_UP_S  # predictions scored before the gate may first open
    ff_gate_fade_out_s: float = GATE_FADE_OUT_S  # once the gate shuts, the feedforward fades out (time constant)
    ff_highpass_tau_s: float = HIGHPASS_TAU_S  # the prediction's slow mean, not flown (SkillGate.pred_mean_N); 0: off
    ff_gate_lowpass_tau_s: float = GATE_LOWPASS_TAU_S  # the skill gate scores through this low-pass; 0: none


@dataclass
class _Tick:
    """What one control tick knows, step by step (:meth:`Flight._tick`)."""

    t_s: float  # vehicle time of the LOCAL_POSITION_NED that made the tick (s)
    dt_s: float  # vehicle time since the previous tick (s)
    z_ref_up_m: float  # altitude reference (m, up)
    vz_ref_up_m_s: float = 0.0  # its climb rate (m/s)
    az_ref_up_m_s2: float = 0.0  # its acceleration (m/s^2)
    sent_ref: tuple[float, float, float] | None = None  # the setpoint's (z, vz, az) where not these (the lead)
    tracking: bool = False  # on the trajectory
    t_traj_s: float = math.nan  # time along the trajectory (s)
    thrust_norm: float = math.nan  # this tick's thrust command, normalised
    az_up_m_s2: float = math.nan  # this tick's accelerometer, world up, gravity removed
    sample: Sample | None = None
    residual_prev_N: float = math.nan  # the previous tick's vertical residual target
    thrust_xy_N: tuple[float, float] = (math.nan, math.nan)  # this tick's horizontal thrust, ENU
    lateral_prev_N: tuple[float, float] = (math.nan, math.nan)  # the previous tick's x, y residual targets
    pred_N: float = math.nan  # predicted residual (N)
    ff_gain: float = 1.0  # the skill gate's gain on it (SkillGate.gain)
    ff_acc_up_m_s2: float = 0.0  # feedforward sent (m/s^2, up)


@dataclass
class FlightResult:
    phase: Phase
    reason: str
    columns: dict[str, np.ndarray]
    dataset_path: Path | None
    ticks: int
    stats: dict = field(default_factory=dict)


class Flight:
    def __init__(
        self,
        link: VehicleLink,
        trajectory: Trajectory,
        predictor: Predictor | None = None,
        config: FlightConfig | None = None,
        dataset_path: str | Path | None = None,
        meta: dict | None = None,
        on_tick=None,
        refit=None,
    ):
        self.link = link
        self.traj = trajectory
        self.pred = predictor or ZeroPredictor()
        self.cfg = config or FlightConfig()
        self.dataset_path = Path(dataset_path) if dataset_path else None
        self.meta = dict(meta or {})
        self.on_tick = on_tick
        self.refit = refit  # a RefitManager (in-flight readout refit), or None
        self.phase = Phase.CONNECTING
        self.reason = ""
        self._stop = threading.Event()
        self._abort_reason = ""
        self._rows: list[dict] = []
        self._pending: dict | None = None
        self.ff: Feedforward | None = None
        self.est: ResidualEstimator | None = None
        self.writer: DatasetWriter | None = None
        self.dataset_files: list[Path] = []
        self._closed_row: dict | None = None  # closed this tick, written after its setpoint
        self._dataset_failed = False  # a write failed: no more recording this flight
        self._sent_wall = math.nan  # wall time this tick's setpoint went out
        self._part = 0
        self._t_phase = math.nan
        self._tries = 0
        self._cmd: CommandRequest | None = None  # the command this phase waits on
        self._hold_xy_enu_m = np.zeros(2)  # the horizontal position held (world ENU x, y)
        self._yaw_enu_rad = YAW_ENU_UNKNOWN
        self._ramp: Ramp | None = None
        self._t_traj0 = math.nan
        self._t_unsettled = math.nan
        self._last_ref = (0.0, 0.0, 0.0)  # the last setpoint's (z_up_m, vz_up_m_s, az_up_m_s2)
        self._t_prev = math.nan
        self._wall_last_tick = math.nan
        self._wall_last_decay = math.nan  # last stale-decay step (or tick), wall clock
        self.ticks = 0
        self.predict_errors = 0
        self.stale_events = 0
        self.duplicate_ticks = 0
        self._time_epoch = 0  # the link's time base this flight's ticks are on
        # every tick's latency, wall clock (s), the last hour's at 100 Hz: a fixed array
        self.tick_latency_s = FloatRing(360_000)

    def stop(self) -> None:
        """Ask for a landing (from a signal handler or another thread)."""
        self._stop.set()

    def abort(self, reason: str) -> None:
        """Stop at once without landing: PX4 keeps (or fails safe to) its own mode."""
        self._abort_reason = reason

    # ----- phase bookkeeping -----
    def _enter(self, phase: Phase, t_s: float, why: str = "") -> None:
        log.info("[t=%.2f] %s%s", t_s, phase.value, f": {why}" if why else "")
        self.phase = phase
        self._t_phase = t_s
        self._tries = 0
        self._cmd = None
        if why:
            self.reason = why

    def _command(self, t_s: float, name: str, command_id: int, send, limited: bool = True) -> bool:
        """Ask PX4 for ``name`` (one COMMAND_LONG, its ACK awaited, resent only
        per the command protocol: :class:`companion.commands.CommandRequest`);
        False once ``max_retries`` transmissions got nowhere."""
        if self._cmd is None or self._cmd.command_id != command_id:
            self._cmd = CommandRequest(name, command_id, send, retry_s=self.cfg.retry_s,
                                       max_transmissions=self.cfg.max_retries if limited else None)
        if self._cmd.poll(t_s, self.link.acks):
            self._tries += 1
        return not self._cmd.gave_up

    # ----- main loop -----
    def run(self, timeout_s: float | None = None) -> FlightResult:
        link, cfg = self.link, self.cfg
        # a stop (SIGTERM) or an abort ends the link's waits at once, the
        # heartbeat wait included (which may be for ever: a daemon)
        link.stop_requested = lambda: self._stop.is_set() or bool(self._abort_reason)
        locked = link.wait_heartbeat(cfg.connect_timeout_s, link.stop_requested)
        if locked:
            link.request_control_streams(cfg.control_rate_hz)
        else:
            self._enter(Phase.ABORTED, math.nan, self._abort_reason or "stop requested before take-off")
        hover = cfg.hover_thrust_norm
        if hover is None and not locked:
            hover = 0.5  # never flown: the estimator exists only for the result's counters
        if hover is None:
            hover = link.read_param("MPC_THR_HOVER")
            if hover is None or not 0.05 < hover < 0.95:
                log.warning("could not read MPC_THR_HOVER (%s); assuming 0.5", hover)
                hover = 0.5
        self.hover_thrust_norm = float(hover)
        self.est = ResidualEstimator(cfg.mass_kg, self.hover_thrust_norm, cfg.residual_method,
                                     motor_tau_s=cfg.motor_tau_s)
        self.lat_est = LateralResidualEstimator(cfg.mass_kg, self.hover_thrust_norm, motor_tau_s=cfg.motor_tau_s)
        mismatch = target_lag_mismatch(self.pred, cfg.motor_tau_s)
        if mismatch:
            log.warning("%s", mismatch)
        self.ff = Feedforward(cfg.mass_kg, cfg.ff_max_fraction, cfg.ff_rate_limit_m_s3, cfg.stale_s)
        # not for a predictor that says so (Predictor.gate_feedforward): "none"
        # (nothing to gate), the oracle (the truth itself: the target it would be
        # scored on carries the hover-thrust scaling's offset)
        gate = cfg.skill_gate and self.pred.gate_feedforward
        self.gate = SkillGate(warm_up_s=cfg.ff_gate_warm_up_s, dt_s=1.0 / cfg.control_rate_hz,
                              gain_tau_s=cfg.ff_gain_tau_s, highpass_tau_s=cfg.ff_highpass_tau_s,
                              lowpass_tau_s=cfg.ff_gate_lowpass_tau_s) if gate else None
        self._p_hist = [math.nan, math.nan]  # predictions of ticks k-1 and k-2, for the gate
        self._max_target_N = max_abs_target_N(cfg.mass_kg)
        meta = {
            "source": "companion",
            "mass_kg": cfg.mass_kg,
            "hover_thrust_norm": self.hover_thrust_norm,
            "residual_method": cfg.residual_method,
            "motor_tau_s": cfg.motor_tau_s,
            "predictor": self.pred.name,
            "feedforward": cfg.feedforward,
            "control_dt_s": 1.0 / cfg.control_rate_hz,
        }
        meta.update(self.meta)
        self._meta = meta
        if self.dataset_path is not None:
            self._open_writer()
        self.pred.reset()
        wall0 = time.monotonic()
        try:
            while self.phase not in (Phase.DONE, Phase.ABORTED):
                if self._abort_reason:
                    self._enter(Phase.ABORTED, link.state.t_s, self._abort_reason)
                    break
                if timeout_s is not None and time.monotonic() - wall0 > timeout_s:
                    self._enter(Phase.ABORTED, link.state.t_s, f"no completion within {timeout_s:g} s of wall clock")
                    break
                if self._stop.is_set() and not time.monotonic() - self._wall_last_tick < 1.0:
                    # stopped with no telemetry to tick on (none yet, or the link is
                    # down): a tick would decide; without one, do it here, now
                    flying = self.phase in (Phase.CLIMBING, Phase.SETTLING, Phase.TRACKING, Phase.LANDING)
                    if flying:
                        link.land()
                    self._enter(Phase.ABORTED, link.state.t_s,
                                "stop requested; no telemetry: AUTO.LAND sent" if flying
                                else "stop requested before take-off")
                    break
                # flying: wake at least every control period, so the stale-link
                # ramp (below) runs on time when the telemetry stops
                flying = self.phase in (Phase.SETTLING, Phase.TRACKING)
                msg = link.recv(1.0 / cfg.control_rate_hz if flying else 0.05, position_only=True)
                if link.time_epoch != self._time_epoch:
                    # the autopilot's clock restarted (a reboot): a new time base
                    self._time_epoch = link.time_epoch
                    self._t_prev = math.nan
                    if self.phase in (Phase.STREAMING, Phase.SWITCHING, Phase.ARMING):
                        self._enter(Phase.CONNECTING, link.state.t_s, "the autopilot's clock restarted")
                if msg is not None:  # a LOCAL_POSITION_NED (everything else went into link.state)
                    if math.isfinite(self._t_prev) and link.state.t_s <= self._t_prev:
                        self.duplicate_ticks += 1  # repeated or out-of-order telemetry
                        continue
                    self._sent_wall = math.nan
                    self._tick()
                    # telemetry in (parsed) -> setpoint out, wall clock (the tick's end if none went out)
                    sent = self._sent_wall if math.isfinite(self._sent_wall) else time.time()
                    self.tick_latency_s.append(sent - getattr(msg, "_timestamp", sent))
                else:
                    self._check_stale()
        finally:
            self._flush_pending()
            self._close_writer(wait=True)
            if self.refit is not None:
                self.refit.close()
        cols = {k: np.array([r.get(k, math.nan) for r in self._rows], dtype=float) for k in DATASET_COLUMNS}
        return FlightResult(
            self.phase, self.reason, cols, self.dataset_path, self.ticks,
            {
                "rx_bad": link.stats.rx_bad,
                "rx_foreign": link.stats.rx_foreign,
                "rx_nan": link.stats.rx_nan,
                "rx_implausible": link.stats.rx_implausible,
                "setpoints_sent": link.stats.tx_setpoints,
                "ff_clamped": self.ff.clamped,
                "ff_rejected": self.ff.rejected,
                "ff_gate_closed_ticks": self.gate.closed_ticks if self.gate is not None else 0,
                "predict_errors": self.predict_errors,
                # ticks the PRC's guard readout stood in
                "guard_hits": int(self.pred.guard_hits) if isinstance(self.pred, OnlineLearner) else 0,
                "stale_events": self.stale_events,
                "estimator_gaps": self.est.gaps,
                "duplicate_ticks": self.duplicate_ticks,
                # (vehicle time, outcome, held-out RMSE new / flying (N), solve ms, to-flying ms, trigger)
                "refit_offset_N": float(self.refit.offset_N) if self.refit is not None else 0.0,
                "refits": [(e.t_s, e.outcome.name, e.rmse_new_N, e.rmse_old_N, e.solve_ms, e.refit_ms, e.trigger)
                           for e in self.refit.events]
                if self.refit is not None else [],
            },
        )

    def _check_stale(self) -> None:
        """No telemetry for longer than stale_s: ramp the feedforward out and
        keep the setpoint stream alive with the last reference."""
        if self.phase not in (Phase.SETTLING, Phase.TRACKING) or not math.isfinite(self._wall_last_tick):
            return
        now = time.monotonic()
        gap = now - self._wall_last_tick
        if gap < self.cfg.stale_s or now - self._wall_last_decay < 1.0 / self.cfg.control_rate_hz:
            return  # (at most one setpoint a control period: any other message arriving calls this)
        if self.ff.acc_up_m_s2 != 0.0:
            if self.stale_events == 0 or gap < self.cfg.stale_s + 0.06:
                log.warning("telemetry stale for %.0f ms: feedforward ramps to zero", gap * 1e3)
            self.stale_events += 1
        # the ramp starts when the telemetry went stale (not at the last tick):
        # from the clamp to zero over stale_s, so the feedforward is gone
        # 2 x stale_s after the last telemetry, plus at most one control period
        a_ff = self.ff.decay(now - max(self._wall_last_decay, self._wall_last_tick + self.cfg.stale_s))
        self._wall_last_decay = now
        st = self.link.state
        z_up_m, vz_up_m_s, az_up_m_s2 = self._last_ref
        x_m, y_m = self._hold_xy_enu_m
        self.link.send_setpoint(st.t_s, [x_m, y_m, z_up_m], [0, 0, vz_up_m_s], [0, 0, az_up_m_s2 + a_ff],
                                self._yaw_enu_rad)

    def _tick(self) -> None:
        """One control tick, on a new LOCAL_POSITION_NED: the steps below, in
        this order (each reads what the ones before it left in the tick's
        :class:`_Tick`)."""
        k = self._begin_tick()
        self._read_telemetry(k)
        self._update_estimates(k)
        self._close_previous_row(k)
        self._advance_sequence(k)
        self._follow_reference(k)
        self._predict(k)
        self._feed_forward(k)
        self._send_tick_setpoint(k)
        self._write_closed_row()
        self._record_row(k)
        if self.on_tick is not None:
            self.on_tick(self, k.sample, k.pred_N, k.ff_acc_up_m_s2)
        if self.refit is not None:
            self.refit.loop_idle()  # a background refit may run until the next telemetry

    def _begin_tick(self) -> "_Tick":
        """Count the tick, note its wall time (the stale-link watch) and the
        vehicle time since the last one (one control period for the first)."""
        t = self.link.state.t_s
        self.ticks += 1
        self._wall_last_tick = time.monotonic()
        self._wall_last_decay = self._wall_last_tick
        dt = t - self._t_prev if math.isfinite(self._t_prev) else 1.0 / self.cfg.control_rate_hz
        self._t_prev = t
        # until the sequence says otherwise: hold the altitude the vehicle is at
        return _Tick(t_s=t, dt_s=dt, z_ref_up_m=float(self.link.state.pos_enu_m[2]))

    def _read_telemetry(self, k: "_Tick") -> None:
        """The thrust command and the accelerometer's world-up acceleration of
        this tick: NaN when the message is not from this tick (50 ms tolerance
        for a real PX4)."""
        st = self.link.state
        k.thrust_norm = st.thrust_norm if abs(st.t_thrust_s - k.t_s) <= 0.05 else math.nan
        k.az_up_m_s2 = st.acc_up_m_s2 if abs(st.t_imu_s - k.t_s) <= 0.05 else math.nan

    def _update_estimates(self, k: "_Tick") -> None:
        """This tick's sample, and the residual targets of the previous tick
        that it closes: vertical (the paper's) and, with an attitude from this
        tick, across the flow (beyond the paper)."""
        st = self.link.state
        # the thrust of this tick was computed from the setpoint sent last tick
        # (Python floats, not numpy's scalars: the estimator's arithmetic is then
        # plain float arithmetic, the same numbers at a quarter of the cost)
        k.sample = self.est.sample(k.t_s, float(st.pos_enu_m[2]), float(st.vel_enu_m_s[2]), k.az_up_m_s2,
                                   k.thrust_norm, st.r33_enu_flu, self.ff.acc_up_m_s2)
        k.residual_prev_N = self.est.update(k.sample)
        k.thrust_xy_N = self.lat_est.thrust_xy_N(k.thrust_norm, st.thrust_axis_enu) \
            if abs(st.t_att_s - k.t_s) <= 0.05 else (math.nan, math.nan)
        vel = st.vel_enu_m_s
        k.lateral_prev_N = self.lat_est.update(k.t_s, float(vel[0]), float(vel[1]), k.thrust_norm, k.thrust_xy_N)

    def _close_previous_row(self, k: "_Tick") -> None:
        """The previous tick's row, now that its residual targets are known:
        kept, and written once this tick's setpoint is out (:meth:`_write_closed_row`)."""
        if self._pending is not None:
            self._pending["residual_N"] = k.residual_prev_N
            self._pending["residual_x_N"], self._pending["residual_y_N"] = k.lateral_prev_N
            if self.cfg.keep_rows:
                self._rows.append(self._pending)
            self._closed_row = self._pending
            self._pending = None

    def _write_closed_row(self) -> None:
        """After the setpoint went out: the row closed this tick to the dataset
        and, once a second, the dataset's storage checked. Nothing here can
        hold the next tick long: the fsyncs are the writer's thread's."""
        if self._closed_row is not None:
            self._write(self._closed_row)
            self._closed_row = None
        if self.ticks % 100 == 0 and self.dataset_path is not None:
            try:
                self._check_storage()
            except OSError as exc:  # the storage itself gone (statvfs, stat)
                if not self._dataset_failed:
                    self._recording_failed(exc)

    def _write(self, row: dict) -> None:
        if self.writer is not None:
            try:
                self.writer.write(row)
            except OSError as exc:
                self._recording_failed(exc)

    def _recording_failed(self, exc: OSError) -> None:
        """A write, flush or fsync of the dataset failed (disk full, storage
        gone): one line, the recording stops for the rest of the flight, the
        flight goes on. What was written before stays readable."""
        path = self.writer.path if self.writer is not None else self.dataset_path
        log.warning("cannot write the dataset %s (%s): recording stopped, the flight goes on", path,
                    exc.strerror or exc)
        self._dataset_failed = True  # (before the close, whose flush fails the same way: one line)
        self._close_writer(wait=False)

    def _close_writer(self, wait: bool) -> None:
        w, self.writer = self.writer, None
        if w is not None:
            try:
                w.close(wait=wait)
            except OSError as exc:
                if not self._dataset_failed:
                    log.warning("closing the dataset %s: %s (rows may be missing at its end)", w.path,
                                exc.strerror or exc)

    def _advance_sequence(self, k: "_Tick") -> None:
        """The offboard sequence up to the vehicle being the companion's:
        connecting, a stop, streaming, OFFBOARD, arming (retried, or waiting
        for the pilot), and the failsafe check once it flies."""
        link, cfg, st, t = self.link, self.cfg, self.link.state, k.t_s
        if self.phase is Phase.CONNECTING:
            self._hold_xy_enu_m = st.pos_enu_m[:2].copy()
            self._yaw_enu_rad = st.yaw_enu_rad if math.isfinite(st.yaw_enu_rad) else YAW_ENU_UNKNOWN
            self._enter(Phase.STREAMING, t)
        if self._stop.is_set() and self.phase not in (Phase.LANDING, Phase.DONE, Phase.ABORTED):
            if st.armed:
                self._enter(Phase.LANDING, t, "stop requested")
            else:
                self._enter(Phase.ABORTED, t, "stop requested before take-off")
        ph = self.phase
        if ph in (Phase.STREAMING, Phase.SWITCHING, Phase.ARMING) and not (st.in_offboard and st.armed):
            # until the companion has the vehicle, the setpoint holds it where
            # it is: a pilot may select OFFBOARD while hovering
            self._hold_xy_enu_m = st.pos_enu_m[:2].copy()
            if math.isfinite(st.yaw_enu_rad):
                self._yaw_enu_rad = st.yaw_enu_rad
        if ph is Phase.STREAMING:
            if t - self._t_phase >= cfg.stream_s:
                self._enter(Phase.SWITCHING, t, "" if cfg.auto_arm else "waiting for the pilot to select OFFBOARD")
        elif ph is Phase.SWITCHING:
            if st.in_offboard:
                self._enter(Phase.ARMING, t, "" if cfg.auto_arm else "waiting for the pilot to arm")
            elif not cfg.auto_arm:
                pass
            elif not self._command(t, "OFFBOARD", M.MAV_CMD_DO_SET_MODE, link.set_mode_offboard):
                self._enter(Phase.ABORTED, t, f"PX4 refused OFFBOARD {cfg.max_retries} times "
                                              f"({self._cmd.describe_outcome()})")
        elif ph is Phase.ARMING:
            if not st.in_offboard and not cfg.auto_arm:
                self._enter(Phase.SWITCHING, t, "the pilot left OFFBOARD before arming")
            elif st.armed:
                self._ramp = Ramp(st.pos_enu_m[2], self.traj.start_z_m(), cfg.climb_speed_m_s)
                self._enter(Phase.CLIMBING, t)
            elif not cfg.auto_arm:
                pass
            elif not self._command(t, "ARM", M.MAV_CMD_COMPONENT_ARM_DISARM, link.arm):
                self._enter(Phase.ABORTED, t, f"PX4 refused to arm {cfg.max_retries} times "
                                              f"({self._cmd.describe_outcome()})")
        if self.phase in (Phase.CLIMBING, Phase.SETTLING, Phase.TRACKING):
            if not st.armed or not st.in_offboard:
                self._enter(Phase.ABORTED, t, "the vehicle left OFFBOARD or disarmed (failsafe or pilot)")

    def _follow_reference(self, k: "_Tick") -> None:
        """The altitude reference of the phase the vehicle flies in (the climb's
        ramp, the trajectory's start, the trajectory, the landing's hold), and
        the phase changes it decides: settled, trajectory complete, landed."""
        link, cfg, st, t = self.link, self.cfg, self.link.state, k.t_s
        ph = self.phase
        if ph is Phase.CLIMBING:
            r = self._ramp.at(t - self._t_phase)
            k.z_ref_up_m, k.vz_ref_up_m_s, k.az_ref_up_m_s2 = r.z_up_m, r.vz_up_m_s, r.az_up_m_s2
            if t - self._t_phase >= self._ramp.duration_s:
                self._t_unsettled = t
                self._enter(Phase.SETTLING, t)
        elif ph is Phase.SETTLING:
            r = self.traj.at(0.0)
            k.z_ref_up_m = r.z_up_m
            # settled: within 2 cm and 5 cm/s of the start for settle_s (at most 4x that)
            if abs(st.pos_enu_m[2] - k.z_ref_up_m) > 0.02 or abs(st.vel_enu_m_s[2]) > 0.05:
                self._t_unsettled = t
            waited = t - self._t_phase
            if (waited >= cfg.settle_s and t - self._t_unsettled >= cfg.settle_s) or waited >= 4 * cfg.settle_s:
                self._t_traj0 = t
                self._enter(Phase.TRACKING, t)
        if self.phase is Phase.TRACKING:
            k.t_traj_s = t - self._t_traj0
            if k.t_traj_s >= self.traj.duration_s:
                self._enter(Phase.LANDING, t, "trajectory complete")
            else:
                r = self.traj.at(k.t_traj_s)
                k.z_ref_up_m, k.vz_ref_up_m_s, k.az_ref_up_m_s2 = r.z_up_m, r.vz_up_m_s, r.az_up_m_s2
                k.tracking = True
                if cfg.reference_lead_s > 0:
                    a = self.traj.at(min(k.t_traj_s + cfg.reference_lead_s, self.traj.duration_s))
                    k.sent_ref = (a.z_up_m, a.vz_up_m_s, a.az_up_m_s2)
        if self.phase is Phase.LANDING:
            k.z_ref_up_m = float(st.pos_enu_m[2])
            if not st.armed and self._tries > 0:
                self._enter(Phase.DONE, t)
            elif st.custom_mode != PX4_AUTO_LAND:
                self._command(t, "AUTO.LAND", M.MAV_CMD_NAV_LAND, link.land, limited=False)
            elif self._tries == 0:
                self._tries = 1

    def _predict(self, k: "_Tick") -> None:
        """The predicted residual (N) over the interval this tick's setpoint
        acts on, from this tick's sample; with an in-flight refit, the features
        go to it (with the target that just became known) and its offset is
        added. NaN when there is none (no finite sample, no readout yet, or the
        predictor failed: counted, logged the first five times)."""
        sample = k.sample
        if not sample.finite():
            return
        try:
            u = np.array(sample.u)
            if self.refit is not None:
                r = self.pred.features_one(u)
                # the tracker's or the readout's; none yet (a cold start): NaN until the first refit
                k.pred_N = self.refit.predict(r)
                self._refit_step(k, r)
                k.pred_N += self.refit.offset_N
            else:
                k.pred_N = float(self.pred.predict_one(u))
        except Exception as exc:
            self.predict_errors += 1
            if self.predict_errors <= 5:
                log.warning("predictor failed (%s); no feedforward this tick", exc)

    def _refit_step(self, k: "_Tick", features: np.ndarray) -> None:
        """Refit bookkeeping, in the air only: this tick's features and the
        prediction flown from them, and the target that just became known."""
        if self.phase in (Phase.SETTLING, Phase.TRACKING):
            self.refit.on_tick(k.t_s, features, k.residual_prev_N, k.pred_N)

    def _feed_forward(self, k: "_Tick") -> None:
        """The feedforward acceleration to send (m/s^2, up): on in the air when
        asked for and while the skill gate is open, clamped and rate-limited
        by :class:`Feedforward`. The gate scores the prediction of two ticks
        ago against the residual it predicted, in the air only: on the ground
        the "residual" is the floor holding the weight up (the same bound as
        the refit's)."""
        airborne = self.phase in (Phase.SETTLING, Phase.TRACKING)
        ff_on = self.cfg.feedforward and airborne
        if self.gate is not None:
            if airborne and abs(k.residual_prev_N) <= self._max_target_N:
                self.gate.update(k.residual_prev_N, self._p_hist[1])
            self._p_hist[1], self._p_hist[0] = self._p_hist[0], k.pred_N
            k.ff_gain = self.gate.gain
            if ff_on and not self.gate.open:  # shut by the gate alone: faded out, not stepped
                k.ff_acc_up_m_s2 = self.ff.fade(k.dt_s, self.cfg.ff_gate_fade_out_s)
                return
        # less the prediction's slow mean (SkillGate.pred_mean_N): what PX4's integrators absorb
        pred_N = k.pred_N - self.gate.pred_mean_N if self.gate is not None else k.pred_N
        k.ff_acc_up_m_s2 = self.ff.update(pred_N * k.ff_gain, k.dt_s, enabled=ff_on)

    def _send_tick_setpoint(self, k: "_Tick") -> None:
        """This tick's setpoint (none once landed and disarmed): the held
        horizontal position and heading, the altitude reference, and the
        feedforward added to the reference's acceleration (on the trajectory,
        the reference ``reference_lead_s`` ahead). Kept for the stale-link
        watch, which repeats it."""
        ref = k.sent_ref if k.sent_ref is not None else (k.z_ref_up_m, k.vz_ref_up_m_s, k.az_ref_up_m_s2)
        self._last_ref = ref
        if self.phase is not Phase.DONE:
            x_m, y_m = self._hold_xy_enu_m
            self.link.send_setpoint(k.t_s, [x_m, y_m, ref[0]], [0.0, 0.0, ref[1]],
                                    [0.0, 0.0, ref[2] + k.ff_acc_up_m_s2], self._yaw_enu_rad)
            self._sent_wall = time.time()

    def _record_row(self, k: "_Tick") -> None:
        """This tick's dataset row, pending until the next tick closes its
        residual targets (:meth:`_close_previous_row`)."""
        st, sample = self.link.state, k.sample
        # (Python floats throughout: the dataset's writer formats those fastest)
        x_m, y_m, _ = st.pos_enu_m.tolist()
        vx_m_s, vy_m_s, _ = st.vel_enu_m_s.tolist()
        self._pending = {
            "t_s": k.t_s,
            "x_enu_m": x_m,
            "y_enu_m": y_m,
            "vx_enu_m_s": vx_m_s,
            "vy_enu_m_s": vy_m_s,
            "thrust_x_N": k.thrust_xy_N[0],
            "thrust_y_N": k.thrust_xy_N[1],
            "residual_x_N": math.nan,
            "residual_y_N": math.nan,
            "z_up_m": sample.z_up_m,
            "vz_up_m_s": sample.vz_up_m_s,
            "az_up_m_s2": sample.az_up_m_s2,
            "thrust_norm": sample.thrust_norm,
            "thrust_up_N": sample.thrust_up_N,
            "thrust_fb_up_N": sample.thrust_fb_up_N,
            "z_ref_up_m": float(k.z_ref_up_m),  # (a trajectory's may be numpy's)
            "vz_ref_up_m_s": float(k.vz_ref_up_m_s),
            "az_ref_up_m_s2": float(k.az_ref_up_m_s2),
            "residual_N": math.nan,
            "residual_true_N": math.nan,
            "prediction_N": k.pred_N,
            "ff_acc_up_m_s2": k.ff_acc_up_m_s2,
            "readout_version": float(self.refit.version if self.refit is not None else getattr(self.pred, "readout_version", 0)),
            "tracking": 1 if k.tracking else 0,
            "t_traj_s": k.t_traj_s,
            "phase": PHASE_CODES[self.phase],
            "ff_gate_open": float(self.gate.open) if self.gate is not None else 1.0,
            "ff_gain": k.ff_gain,
        }

    def _check_storage(self) -> None:
        """Once a second: rotate the dataset past its size limit; pause the
        recording (dataset and tlog) below the free-space floor, resume above."""
        cfg = self.cfg
        if self._dataset_failed:
            return
        free_mb = free_space_mb(self.dataset_path.parent)
        low = cfg.min_free_mb > 0 and free_mb < cfg.min_free_mb
        if low and self.writer is not None:
            log.warning("only %.0f MB free (floor %.0f MB): recording paused, flight goes on", free_mb, cfg.min_free_mb)
            self._close_writer(wait=False)
            self.link.pause_tlog(True)
        elif not low and self.writer is None:
            self._open_writer()
            self.link.pause_tlog(False)
        elif self.writer is not None and cfg.dataset_rotate_mb > 0:
            if self.writer.path.stat().st_size > cfg.dataset_rotate_mb * 1e6:
                self._close_writer(wait=False)
                self._open_writer()

    def _open_writer(self) -> None:
        """The next dataset file: the configured path, then ``stem.1.csv``, ..."""
        p = self.dataset_path if self._part == 0 else self.dataset_path.with_suffix(f".{self._part}.csv")
        self._part += 1
        try:
            self.writer = DatasetWriter(p, meta=self._meta, columns=DATASET_COLUMNS, fsync_in_thread=True)
        except OSError as exc:
            if self._part == 1:
                raise  # at the start: the caller says it and does not fly
            self._recording_failed(exc)
            return
        self.dataset_files.append(p)

    def _flush_pending(self) -> None:
        """The last row, whose residual target never became known."""
        if self._closed_row is not None:
            self._write(self._closed_row)
            self._closed_row = None
        if self._pending is not None:
            if self.cfg.keep_rows:
                self._rows.append(self._pending)
            self._write(self._pending)
            self._pending = None
