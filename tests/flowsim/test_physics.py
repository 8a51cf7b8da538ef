"""flowsim's physics as pure parts: the proximity residual, the mixer, hover."""
from __future__ import annotations

import numpy as np
import pytest

from flightcore.scenes import get_scene
from flowsim.aero.analytic import ProximityResidual
from flowsim.aero.base import AeroInput
from flowsim.sim import Simulation
from flowsim.vehicle.dynamics import _mix_prioritised, mixer_matrix
from flowsim.vehicle.params import P600, induced_velocity_hover_m_s

# fast and extra-free: CI runs these in the board's install too (Python 3.10, core only)
pytestmark = pytest.mark.board


def _aero(z, vz=0.0, T=8.09):
    pos = np.array([0.0, 0.0, z])
    rotors = pos + np.array(P600["rotor_pos_body_m"])
    return AeroInput(0.0, pos, np.array([0.0, 0.0, vz]), np.eye(3), rotors, np.full(4, T))


def test_proximity_residual_ground_effect_and_memory():
    g = get_scene("ground")
    model = ProximityResidual(seed=0, unsteady_frac=0.0)
    f_low = model.step(_aero(0.25), g, 0.01)[2]
    model.reset(0)
    f_high = model.step(_aero(5.0), g, 0.01)[2]
    assert f_low > 1.0 and abs(f_high) < 0.5  # lift near the ground, none far from it
    # the same state after a different history gives a different residual
    a = ProximityResidual(seed=0, unsteady_frac=0.0)
    b = ProximityResidual(seed=0, unsteady_frac=0.0)
    for _ in range(100):
        a.step(_aero(0.4, vz=0.0), g, 0.01)
        b.step(_aero(0.4, vz=-1.0), g, 0.01)
    fa, fb = a.step(_aero(0.4), g, 0.01)[2], b.step(_aero(0.4), g, 0.01)[2]
    assert abs(fa - fb) > 0.3
    assert induced_velocity_hover_m_s() == pytest.approx(5.40, abs=0.01)


def test_mixer_keeps_roll_pitch_before_yaw():
    mix = mixer_matrix()
    mix_inv = np.linalg.inv(mix)
    tmax = P600["thrust_max_N"]
    cmd = _mix_prioritised(mix_inv, 32.4, np.array([0.0, 0.0, 50.0]), tmax)  # absurd yaw demand
    assert np.all(cmd >= -1e-9) and np.all(cmd <= tmax + 1e-9)
    w = mix @ cmd
    assert w[0] == pytest.approx(32.4) and abs(w[1]) < 1e-9 and abs(w[2]) < 1e-9


def test_hover_is_steady_and_thrust_matches_weight():
    sim = Simulation("open", seed=0)
    c = sim.commander
    from flowsim.autopilot.position_control import Setpoint
    from flowsim.autopilot.commander import Mode

    for _ in range(120):
        sim.step()
    sp = Setpoint.hold([0, 0, 6.0], sim.yaw_enu_rad)
    c.on_setpoint(sim.t_s, sp)
    assert c.set_mode(sim.t_s, Mode.OFFBOARD, sim.pos_enu_m, sim.yaw_enu_rad) == 0
    assert c.arm(sim.t_s, sim.pos_enu_m, sim.yaw_enu_rad) == 0
    zs, th = [], []
    for k in range(2500):
        c.on_setpoint(sim.t_s, sp)
        s = sim.step()
        if k > 1500:
            zs.append(s.pos_enu_m[2])
            th.append(s.thrust_norm)
    assert abs(np.mean(zs) - 6.0) < 0.05
    assert np.mean(th) == pytest.approx(0.5, abs=0.03)  # MPC_THR_HOVER of the P600 model
