"""``companion daemon``: the flight loop as a systemd service.

Configured from TOML (:mod:`companion.config`), it opens the link, tells
systemd READY=1, pings the watchdog from the receive loop itself (so a
stalled loop is caught), records every tick (dataset CSV, flushed every
0.1 s and fsync'ed every second) and the raw MAVLink stream (``.tlog``) in
the log directory, and on SIGTERM does what ``[shutdown] on_sigterm`` says
(land by default), flushes and exits 0. Accepted refits are persisted to the
state directory (``readout.npz``) and reloaded on start and on SIGHUP; a
corrupt or mismatched file is refused and the readout flying is kept.
"""
from __future__ import annotations

import logging
import math
import signal
import time
from pathlib import Path

from flightcore.vehicle import P600_MASS_KG
from reservoir.predictor import OnlineLearner

from . import sdnotify
from .config import Config, configure_predictor, flight_config, link_kwargs, refit_kwargs
from .flight import Flight, Phase
from .link import VehicleLink
from .modelcheck import validate_model
from .predictors import cold_start_scaling, make_predictor
from .refit import RefitManager
from .trajectory import UNTIL_STOPPED_S, make_trajectory

log = logging.getLogger("companion.daemon")


class Watchdog:
    """Rate-limited WATCHDOG=1 at half the interval systemd asked for, and
    only while the control loop makes progress.

    Progress (:meth:`progressing`): the flight is still connecting (waiting
    for the autopilot, asking for its streams), or a tick ran within
    ``stuck_s``, or no position telemetry has been accepted within
    ``stuck_s`` (nothing to tick on: a stale link, which the loop handles).
    Telemetry arriving while no tick runs is a stuck loop: no ping, and
    systemd restarts the daemon.
    """

    def __init__(self, stuck_s: float = 1.0):
        iv = sdnotify.watchdog_interval_s()
        self.period_s = iv / 2 if iv else None
        self.stuck_s = stuck_s
        self._last = 0.0
        self._ticks = -1
        self._t_tick = time.monotonic()
        self.withheld = 0  # pings withheld because the loop made no progress

    def progressing(self, flight, link) -> bool:
        now = time.monotonic()
        if flight.ticks != self._ticks:
            self._ticks, self._t_tick = flight.ticks, now
        if flight.phase is Phase.CONNECTING or now - self._t_tick <= self.stuck_s:
            return True
        return not now - link.last_position_wall <= self.stuck_s  # (NaN: none yet)

    def ping(self, flight=None, link=None) -> None:
        if self.period_s is None:
            return
        now = time.monotonic()
        if now - self._last >= self.period_s:
            if flight is not None and link is not None and not self.progressing(flight, link):
                self.withheld += 1
                if self.withheld == 1:
                    log.error("telemetry arrives but the control loop has not ticked for %.1f s: "
                              "watchdog pings withheld", now - self._t_tick)
                return
            self._last = now
            sdnotify.watchdog_ping()


def reload_readout(pred, readout_file: Path, why: str, mass_kg: float = P600_MASS_KG, refit=None) -> bool:
    """Swap in the last accepted readout from the state directory, if it fits
    the reservoir and passes :func:`~companion.modelcheck.validate_model`; a
    corrupt, mismatched or unflyable file is refused and logged, and the
    readout flying is kept. With ``refit`` (the flight's RefitManager) its
    per-tick tracker stops on a reload, so that the reloaded readout flies."""
    if not isinstance(pred, OnlineLearner) or not readout_file.exists():
        return False
    from reservoir import Ridge

    guard_file = readout_file.with_name("guard.npz")
    try:
        readout = Ridge.load(readout_file)
        guard = Ridge.load(guard_file) if guard_file.exists() else None
        flying = pred.readout
        pred.set_readout(readout)
        try:
            validate_model(pred, mass_kg, str(readout_file))
        except ValueError:
            if flying is not None:
                pred.set_readout(flying)
            else:
                pred.clear_readout()  # back to unfitted: the refit learns it in flight
            raise
    except (OSError, ValueError) as exc:
        log.warning("%s: refused %s (%s); keeping the readout flying", why, readout_file, exc)
        return False
    if guard is not None:
        try:
            pred.set_guard(guard)
        except ValueError as exc:  # the readout fits, its guard does not: keep the guard flying
            log.warning("%s: refused %s (%s); keeping the guard flying", why, guard_file, exc)
    if refit is not None:
        refit.readout_replaced()  # the reloaded readout flies, not the tracker's weights
    log.info("%s: readout reloaded from %s", why, readout_file)
    return True


def run_daemon(cfg: Config) -> int:
    stamp = time.strftime("%Y%m%d-%H%M%S")
    log_dir = Path(cfg.logging.log_dir)
    try:
        log_dir.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        log.error("cannot create the log directory %s: %s", log_dir, exc)
        return 1
    wd = Watchdog()
    link = VehicleLink(**link_kwargs(
        cfg, tlog_path=str(log_dir / f"companion-{stamp}.tlog") if cfg.logging.tlog else None))
    link.on_poll = lambda: wd.ping(flight, link)  # flight: assigned below, before the first poll
    try:
        pred = make_predictor(cfg.predictor.name, cfg.predictor.model_path or None, mass_kg=cfg.vehicle.mass_kg)
    # a corrupt, mismatched or unflyable model file, or a predictor whose extra
    # is not installed (MissingExtraError names it): refuse to start, in one line
    except (OSError, ValueError, ImportError) as exc:
        log.error("%s", exc)
        link.close()
        return 1
    configure_predictor(pred, cfg)
    readout_file = Path(cfg.logging.state_dir) / "readout.npz"

    # no model file: the input ranges from what the configuration knows, before
    # the reload (a readout refitted on an earlier flight was fitted to them)
    cold_start_scaling(pred, cfg.vehicle.mass_kg, (cfg.trajectory.band_min_m, cfg.trajectory.band_max_m))
    reload_readout(pred, readout_file, "start", cfg.vehicle.mass_kg)
    refit = None
    if cfg.refit.enabled and isinstance(pred, OnlineLearner):
        # with or without a readout: without one it flies with no feedforward
        # until the first window is in, then fits, validates and swaps
        refit = RefitManager(pred, **refit_kwargs(cfg, state_dir=cfg.logging.state_dir,
                                                  events_path=log_dir / f"companion-{stamp}.refits.jsonl"))
    duration_s = cfg.trajectory.duration_s or UNTIL_STOPPED_S
    traj = make_trajectory(cfg.trajectory.name, cfg.trajectory.band_min_m, cfg.trajectory.band_max_m, duration_s)
    fcfg = flight_config(
        cfg,
        connect_timeout_s=math.inf,  # a daemon waits for the vehicle to power up
        keep_rows=False,  # hours at 100 Hz: the rows go to the dataset file only
    )
    dataset = log_dir / f"companion-{stamp}.csv"
    flight = Flight(link, traj, pred, fcfg, dataset_path=dataset, meta={"config_files": [str(p) for p in cfg.files]},
                    refit=refit)
    action = cfg.shutdown.on_sigterm

    def on_term(signum, frame):
        log.info("signal %d: %s", signum, action)
        sdnotify.stopping()
        if action == "land":
            flight.stop()
        else:
            if action == "hold" and link.locked:
                link.command(176, 1, 4, 3)  # DO_SET_MODE AUTO.LOITER (Hold)
            flight.abort(f"stopped by signal {signum}: {action}")

    signal.signal(signal.SIGTERM, on_term)
    signal.signal(signal.SIGINT, on_term)
    signal.signal(signal.SIGHUP, lambda signum, frame: reload_readout(pred, readout_file, "SIGHUP",
                                                                      cfg.vehicle.mass_kg, refit))
    sdnotify.ready(f"link {cfg.link.endpoint}, predictor {pred.name}")
    try:
        res = flight.run()
    except TimeoutError as exc:
        log.error("%s", exc)
        return 1
    finally:
        link.close()
    log.info("%s%s; %d ticks; dataset %s", res.phase.value, f": {res.reason}" if res.reason else "", res.ticks, dataset)
    stopped = res.reason.startswith(("stopped by signal", "stop requested"))
    return 0 if res.phase is Phase.DONE or stopped else 1
