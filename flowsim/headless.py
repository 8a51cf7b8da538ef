"""Headless flights: a :class:`~flowsim.sim.Simulation` flown in OFFBOARD from a setpoint function, no MAVLink.

For benchmarks, tests and sweeps: the same physics, autopilot and residual
that run behind the MAVLink face, the setpoints handed to the commander
directly (what :class:`~flowsim.px4.server.Px4Face` does with each
SET_POSITION_TARGET_LOCAL_NED), one control tick at a time: control at
``t_k``, then the physics to ``t_k+1``.
"""
from __future__ import annotations

from typing import Callable

from .autopilot.commander import Mode
from .autopilot.position_control import Setpoint
from .sim import CONTROL_DT_S, Simulation, Snapshot


def fly_offboard(
    sim: Simulation,
    setpoint: Callable[[float], Setpoint],
    seconds: float,
    arm_at_s: float = 1.2,
    on_tick: Callable[[Simulation, Snapshot], None] | None = None,
) -> int:
    """Fly ``sim`` for ``seconds`` of vehicle time: from ``arm_at_s`` on
    (PX4 refuses to arm in its first second) the setpoint ``setpoint(t_s)``
    streams every tick, and at ``arm_at_s`` the vehicle switches to OFFBOARD
    and arms. ``on_tick(sim, snapshot)`` is called after each control step,
    before the physics. Returns the number of ticks flown."""
    c = sim.commander
    n = int(round(seconds / CONTROL_DT_S))
    k_arm = int(round(arm_at_s / CONTROL_DT_S))
    for k in range(n):
        t = sim.t_s
        if k >= k_arm:
            c.on_setpoint(t, setpoint(t))
            if k == k_arm:
                if c.set_mode(t, Mode.OFFBOARD, sim.pos_enu_m, sim.yaw_enu_rad) != 0:
                    raise RuntimeError(f"OFFBOARD refused at t={t:.2f} s")
                if c.arm(t, sim.pos_enu_m, sim.yaw_enu_rad) != 0:
                    raise RuntimeError(f"arming refused at t={t:.2f} s")
        snap = sim.control()
        if on_tick is not None:
            on_tick(sim, snap)
        sim.advance()
    return n
