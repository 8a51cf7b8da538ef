"""Batched headless flights for sweeps: many trials per process, no MAVLink.

Each :class:`Trial` is one OFFBOARD flight of the vehicle the ``flowsim``
program flies with the same flags (:func:`flowsim.build.build_simulation`),
stepped as :func:`flowsim.headless.fly_offboard` steps it, which is the
lockstep MAVLink flight of a client answering every tick with the same
setpoints, bit for bit (``tests/flowsim/test_batch.py``). :func:`run_batch`
spreads the trials over worker processes, each flying many of them, and
gives the results back in the trials' order::

    import numpy as np
    from flowsim.batch import Trial, run_batch

    t = np.arange(6000) * 0.01                       # 60 s at 100 Hz
    z = 0.6 + 0.3 * np.sin(0.7 * t)                  # metres above home
    sp = np.column_stack([0 * t, 0 * t, z])
    trials = [Trial(sp, scene=s, seed=k) for s in ("ground", "confined") for k in range(8)]
    for r in run_batch(trials, workers=2):
        print(r.label, r.scene, r.seed, r.altitude_rmse_m)

Throughput (vehicle-seconds per wall-second) is in ``python -m
tools.bench_sitl --json`` (``batch``).
"""
from __future__ import annotations

import math
import os
import time
from concurrent.futures import ProcessPoolExecutor, as_completed
from dataclasses import dataclass, field
from multiprocessing import get_all_start_methods, get_context
from typing import Callable, Sequence

import numpy as np

from .autopilot.position_control import Setpoint
from .build import build_simulation
from .headless import fly_offboard
from .sim import CONTROL_DT_S

RECORD_COLUMNS = ("t_s", "pos_enu_m", "pos_reported_enu_m", "vel_enu_m_s", "residual_true_enu_N", "thrust_norm",
                  "armed")


@dataclass(frozen=True)
class Trial:
    """One headless OFFBOARD flight.

    ``setpoint_from_home_enu_m``: (n, 3), the position setpoint of each
    control tick from t = 0, in metres from home (world ENU, z up; what a
    LOCAL_NED setpoint is, converted); n ticks of 10 ms are flown. The other
    fields are flowsim's flags of the same names (``params``: ``--param``
    NAME=VALUE; ``scene_changes``: ``--scene-change`` TIME:SCENE).
    ``score_from_s``: the altitude RMSE counts from then on. ``record``:
    give every tick's state back (:data:`RECORD_COLUMNS`).
    """

    setpoint_from_home_enu_m: np.ndarray
    scene: str = "confined"
    seed: int = 0
    yaw_enu_rad: float = math.pi / 2
    arm_at_s: float = 1.2
    residual: str = "reduced"
    sensor_noise: float = 1.0
    params: dict = field(default_factory=dict)
    scene_changes: tuple = ()
    score_from_s: float = 5.0
    record: bool = False
    label: str = ""

    def __post_init__(self) -> None:
        sp = np.asarray(self.setpoint_from_home_enu_m, dtype=float)
        if sp.ndim != 2 or sp.shape[1] != 3 or len(sp) == 0:
            raise ValueError(f"setpoint_from_home_enu_m must be an (n, 3) array, got shape {sp.shape}")
        if not np.isfinite(sp).all():
            raise ValueError("setpoint_from_home_enu_m must be finite")
        object.__setattr__(self, "setpoint_from_home_enu_m", sp)

    @property
    def seconds(self) -> float:
        return len(self.setpoint_from_home_enu_m) * CONTROL_DT_S


@dataclass
class TrialResult:
    label: str
    scene: str
    seed: int
    ticks: int
    vehicle_s: float
    wall_s: float
    flying: bool  # armed and not landed at the end
    altitude_rmse_m: float  # true height against the setpoint's, from score_from_s on
    residual_true_z_rms_N: float  # the vertical residual that acted, same ticks
    events: list = field(default_factory=list)  # (t_s, text): the commander's mode changes and failsafes
    record: dict | None = None  # RECORD_COLUMNS -> array, one row per tick


def fly_trial(trial: Trial) -> TrialResult:
    """Fly one trial in this process."""
    sim = build_simulation(trial.scene, seed=trial.seed, residual=trial.residual, sensor_noise=trial.sensor_noise,
                           params=trial.params)
    home = sim.commander.home_enu_m.copy()
    sp_enu = trial.setpoint_from_home_enu_m + home  # as the MAVLink face adds home to a LOCAL_NED setpoint
    nan3 = np.full(3, np.nan)
    yaw = float(trial.yaw_enu_rad)
    n = len(sp_enu)
    t_s = np.empty(n)
    pos = np.empty((n, 3))
    rep = np.empty((n, 3)) if trial.record else None
    vel = np.empty((n, 3)) if trial.record else None
    res = np.empty((n, 3))
    thrust = np.empty(n) if trial.record else None
    armed = np.empty(n, dtype=bool)
    events: list = []
    k = 0

    def setpoint(t: float) -> Setpoint:
        i = min(int(round(t / CONTROL_DT_S)), n - 1)
        return Setpoint(pos_enu_m=sp_enu[i].copy(), vel_enu_m_s=nan3.copy(), acc_enu_m_s2=nan3.copy(), yaw_rad=yaw)

    def on_tick(s, snap) -> None:
        nonlocal k
        t_s[k] = snap.t_s
        pos[k] = s.pos_enu_m
        res[k] = snap.residual_true_enu_N
        armed[k] = snap.armed
        if rep is not None:
            rep[k] = snap.pos_enu_m
            vel[k] = snap.vel_enu_m_s
            thrust[k] = snap.thrust_norm
        events.extend((e.t_s, e.text) for e in s.commander.pop_events())
        k += 1

    w0 = time.perf_counter()
    fly_offboard(sim, setpoint, n * CONTROL_DT_S, arm_at_s=trial.arm_at_s, on_tick=on_tick,
                 scene_changes=trial.scene_changes)
    wall = time.perf_counter() - w0
    score = t_s >= trial.score_from_s
    err = pos[score, 2] - sp_enu[score, 2]
    record = None
    if trial.record:
        record = dict(zip(RECORD_COLUMNS, (t_s, pos, rep, vel, res, thrust, armed)))
    return TrialResult(
        label=trial.label, scene=trial.scene, seed=trial.seed, ticks=n, vehicle_s=n * CONTROL_DT_S, wall_s=wall,
        flying=bool(sim.commander.armed and not sim.commander.landed),
        altitude_rmse_m=float(np.sqrt(np.mean(err ** 2))) if err.size else math.nan,
        residual_true_z_rms_N=float(np.sqrt(np.mean(res[score, 2] ** 2))) if err.size else math.nan,
        events=events, record=record,
    )


def run_batch(
    trials: Sequence[Trial],
    workers: int | None = None,
    progress: Callable[[int, int, TrialResult], None] | None = None,
) -> list[TrialResult]:
    """Fly ``trials`` over ``workers`` processes (default: the CPUs this
    process may use; 1 or a single trial: in this process). ``progress(done,
    total, result)`` is called as each trial ends. A trial that fails raises
    its error here, naming the trial."""
    trials = list(trials)
    if workers is None:
        workers = len(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else (os.cpu_count() or 1)
    if workers < 1:
        raise ValueError(f"workers must be >= 1, got {workers}")
    workers = min(workers, len(trials))
    results: list[TrialResult | None] = [None] * len(trials)
    if workers <= 1:
        for i, tr in enumerate(trials):
            results[i] = _fly_named(i, tr)
            if progress is not None:
                progress(i + 1, len(trials), results[i])
        return results  # type: ignore[return-value]
    # fork where there is one: the workers start warm (numba's kernels loaded)
    # and a caller's script needs no `if __name__ == "__main__"` guard
    ctx = get_context("fork" if "fork" in get_all_start_methods() else "spawn")
    with ProcessPoolExecutor(max_workers=workers, mp_context=ctx) as pool:
        futures = {pool.submit(_fly_named, i, tr): i for i, tr in enumerate(trials)}
        done = 0
        for fut in as_completed(futures):
            i = futures[fut]
            results[i] = fut.result()
            done += 1
            if progress is not None:
                progress(done, len(trials), results[i])
    return results  # type: ignore[return-value]


class TrialError(RuntimeError):
    pass


def _fly_named(i: int, trial: Trial) -> TrialResult:
    try:
        return fly_trial(trial)
    except Exception as exc:
        name = trial.label or f"#{i}"
        raise TrialError(f"trial {name} ({trial.scene}, seed {trial.seed}): {type(exc).__name__}: {exc}") from None
