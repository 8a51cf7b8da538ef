"""Headless flights: a :class:`~flowsim.sim.Simulation` flown in OFFBOARD from a setpoint function, no MAVLink.

For benchmarks, tests and sweeps (:mod:`flowsim.batch`): the same physics,
autopilot and residual that run behind the MAVLink face, stepped in the
order flowsim's lockstep clock gives a MAVLink client, so that a headless
flight is the lockstep flight of a client that answers every tick
(``tests/flowsim/test_batch.py`` checks it on one flight):

1. :meth:`~flowsim.sim.Simulation.control` at ``t_k`` (the telemetry of
   ``t_k``; ``on_tick`` sees it);
2. the client's answer to ``t_k``, handed to the commander as
   :class:`~flowsim.px4.server.Px4Face` hands it over: at ``arm_at_s`` first
   DO_SET_MODE OFFBOARD and ARM, then every tick the setpoint
   ``setpoint(t_k)`` (what a SET_POSITION_TARGET_LOCAL_NED becomes);
3. :meth:`~flowsim.sim.Simulation.advance`: the physics to ``t_k+1``.

Scene changes apply at the start of a tick, as :class:`~flowsim.runner.Runner`
applies them.
"""
from __future__ import annotations

from typing import Callable, Iterable

from .autopilot.commander import Mode
from .autopilot.position_control import Setpoint
from .sim import CONTROL_DT_S, Simulation, Snapshot


def fly_offboard(
    sim: Simulation,
    setpoint: Callable[[float], Setpoint],
    seconds: float,
    arm_at_s: float = 1.2,
    on_tick: Callable[[Simulation, Snapshot], None] | None = None,
    scene_changes: Iterable[tuple[float, str]] = (),
) -> int:
    """Fly ``sim`` for ``seconds`` of vehicle time, the setpoint
    ``setpoint(t_s)`` streamed from the first tick on, OFFBOARD and arming
    asked for at ``arm_at_s`` (PX4 refuses to arm in its first second).
    ``on_tick(sim, snapshot)`` is called after each control step. Raises
    RuntimeError if OFFBOARD or arming is refused. Returns the number of
    ticks flown."""
    c = sim.commander
    n = int(round(seconds / CONTROL_DT_S))
    k_arm = int(round(arm_at_s / CONTROL_DT_S))
    changes = sorted(scene_changes)
    for k in range(n):
        while changes and changes[0][0] <= sim.t_s + 1e-9:
            sim.set_scene(changes.pop(0)[1])
        snap = sim.control()
        if on_tick is not None:
            on_tick(sim, snap)
        t = sim.t_s
        if k == k_arm:
            pos, yaw = sim.pos_enu_m.copy(), sim.yaw_enu_rad
            if c.set_mode(t, Mode.OFFBOARD, pos, yaw) != 0:
                raise RuntimeError(f"OFFBOARD refused at t={t:.2f} s")
            if c.arm(t, pos, yaw) != 0:
                raise RuntimeError(f"arming refused at t={t:.2f} s")
        c.on_setpoint(t, setpoint(t))
        sim.advance()
    return n
