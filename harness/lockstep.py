"""One flight against a flowsim started for it, in lockstep.

Every experiment in this project (``prc-sitl demo``, the evidence stages,
the laser sweep, the live-LBM flight) does the same thing: start flowsim on
its own loopback ports in lockstep, fly one :class:`~companion.flight.Flight`
over MAVLink, stop flowsim, and merge flowsim's true residual into the
flight's columns on vehicle time. This module is that, once.

Lockstep makes the flight repeat exactly: flowsim waits for each setpoint,
so a wall-clock gap between telemetry messages is this machine's load (or a
slow lattice), not a stale link, and the flight ignores it (``stale_s=inf``).
"""
from __future__ import annotations

import math
import time
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from flightcore.dataset import read as read_dataset

from companion.flight import Flight, FlightConfig, Phase
from companion.link import VehicleLink
from .metrics import merge_truth_columns, tracking_metrics
from .sitl import FlowsimProcess, SitlPorts
from companion.trajectory import Trajectory

# the companion polls this long for flowsim's next telemetry before sleeping
# (VehicleLink.spin_s): in lockstep the answer comes within tens of microseconds
LOCKSTEP_SPIN_S = 0.002


@dataclass
class LockstepFlight:
    """What one lockstep flight left: its columns (with ``residual_true_N``
    merged in where flowsim logged it), the files, and its timing."""

    label: str
    columns: dict[str, np.ndarray]
    stats: dict
    dataset: Path
    flowsim_log: Path | None
    flowsim_args: list[str]
    wall_s: float
    metrics: dict = field(default_factory=dict)

    @property
    def vehicle_s(self) -> float:
        t = self.columns["t_s"]
        return float(t[-1] - t[0]) if len(t) else 0.0

    def summary(self) -> dict:
        """Tracking metrics plus where the data went (JSON-ready)."""
        out = dict(self.metrics)
        out.update({"wall_s": self.wall_s, "vehicle_s": self.vehicle_s, "dataset": str(self.dataset),
                    "flowsim_log": str(self.flowsim_log) if self.flowsim_log else None, "link": self.stats})
        if "refits" in self.stats:
            out["refits"] = self.stats["refits"]
        return out


def fly_lockstep(
    scene: str,
    trajectory: Trajectory,
    predictor,
    *,
    out_dir: str | Path,
    label: str,
    seed: int,
    feedforward: bool = True,
    flowsim_args: list[str] | None = None,
    refit=None,
    on_tick=None,
    meta: dict | None = None,
    timeout_s: float | None = None,
    flight_kw: dict | None = None,
) -> LockstepFlight:
    """Fly ``trajectory`` in ``scene`` against a flowsim of its own.

    ``predictor`` is a predictor, or a callable that receives flowsim's
    :class:`SitlPorts` and returns one (the oracle reads flowsim's truth
    port). ``refit`` is a :class:`~companion.refit.RefitManager` or None.
    ``timeout_s`` bounds the wall time of the flight (default: 20 s per
    second of trajectory, at least 600 s); ``flight_kw`` sets other
    :class:`FlightConfig` fields (``motor_tau_s``; ``connect_timeout_s``,
    for a flowsim that builds its lattice before its first heartbeat). Writes ``companion-LABEL.csv``,
    ``flowsim-LABEL/`` (flowsim's log) and ``flowsim-LABEL.stderr`` into
    ``out_dir``. Raises RuntimeError, naming the files, if the flight does
    not end landed and disarmed, and with flowsim's own message if flowsim
    exited under it (a bad flag, a corrupt model file).
    """
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    fs = FlowsimProcess(scene, lockstep=True, speed=0.0, seed=seed, log_dir=out / f"flowsim-{label}",
                        stderr_path=out / f"flowsim-{label}.stderr", extra_args=flowsim_args)
    if callable(predictor) and not hasattr(predictor, "predict_one"):
        predictor = predictor(fs.ports)
    dataset = out / f"companion-{label}.csv"
    if timeout_s is None:
        timeout_s = max(600.0, 20.0 * trajectory.duration_s)
    info = {"scene": scene, "label": label, "seed": seed, "flowsim_args": list(flowsim_args or [])}
    info.update(meta or {})
    t0 = time.monotonic()
    with fs:
        link = VehicleLink(fs.endpoint, spin_s=LOCKSTEP_SPIN_S)
        try:
            cfg = FlightConfig(**{**(flight_kw or {}), "feedforward": feedforward, "stale_s": math.inf})
            flight = Flight(link, trajectory, predictor, cfg,
                            dataset_path=dataset, meta=info, on_tick=on_tick, refit=refit)
            res = flight.run(timeout_s=timeout_s)
        except Exception as exc:
            report = fs.exit_report()
            if report is None:
                raise
            raise RuntimeError(f"{label}: {report} (see {fs.stderr_path})") from exc
        finally:
            link.close()
            if hasattr(predictor, "close"):
                predictor.close()
    wall = time.monotonic() - t0
    if res.phase is not Phase.DONE:
        raise RuntimeError(f"{label}: the flight did not complete: {res.phase.value} ({res.reason}); "
                           f"see {dataset} and {fs.stderr_path}")
    truth_file = fs.log_file()
    cols = res.columns
    if truth_file is not None:
        t = read_dataset(truth_file)
        merge_truth_columns(cols, t.columns)
    return LockstepFlight(label=label, columns=cols, stats=res.stats, dataset=dataset, flowsim_log=truth_file,
                          flowsim_args=fs.args, wall_s=wall, metrics=tracking_metrics(cols))


__all__ = ["LockstepFlight", "SitlPorts", "fly_lockstep"]
