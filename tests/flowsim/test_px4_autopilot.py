"""flowsim's autopilot in its own process (the real Simulation, no sockets):
the default take-off in the confined scene completes under its roof (PX4's
NAV_MC_ALT_RAD acceptance), Return climbs to RTL_RETURN_ALT, lands and keeps
its mode after the disarm, and a lost ground station triggers NAV_DLL_ACT
after COM_DL_LOSS_T, with COM_FAIL_ACT_T's hold first."""
from __future__ import annotations

import math

from flightcore.scenes import get_scene
from flowsim.autopilot.commander import Mode, Result
from flowsim.autopilot.params import ParamStore
from flowsim.build import scene_fitted_params
from flowsim.sim import Simulation


def _sim(scene: str, **params) -> Simulation:
    sc = get_scene(scene)
    return Simulation(sc, params=ParamStore({**scene_fitted_params(sc, set(params)), **params}), seed=0)


def _run(sim: Simulation, seconds: float, until=None) -> None:
    for _ in range(int(round(seconds / 0.01))):
        sim.step()
        if until is not None and until():
            return


def _arm_and_take_off(sim: Simulation) -> None:
    c = sim.commander
    _run(sim, 1.1)
    assert c.arm(sim.t_s, sim.pos_enu_m, sim.yaw_enu_rad) == Result.ACCEPTED
    assert c.takeoff(sim.t_s, math.nan, sim.pos_enu_m, sim.yaw_enu_rad) == Result.ACCEPTED


def test_default_takeoff_in_the_confined_scene_completes_under_the_roof():
    sim = _sim("confined")
    c = sim.commander
    roof_z = sim.roof_z_m()
    _arm_and_take_off(sim)
    _run(sim, 8.0, until=lambda: c.mode is Mode.AUTO_LOITER)
    assert c.mode is Mode.AUTO_LOITER, "the take-off never completed"
    _run(sim, 3.0)
    assert abs(sim.pos_enu_m[2] - get_scene("confined").z_max_m) < 0.1
    assert sim.pos_enu_m[2] < roof_z - 0.3
    assert (6, "Takeoff detected\t") in c.pop_statustexts()  # PX4 keeps the tab of its event-backed texts


def test_return_climbs_to_rtl_return_alt_lands_and_keeps_its_mode():
    sim = _sim("open", RTL_RETURN_ALT=3.0, MIS_TAKEOFF_ALT=1.0)
    c = sim.commander
    _arm_and_take_off(sim)
    _run(sim, 5.0, until=lambda: c.mode is Mode.AUTO_LOITER)
    assert c.mode is Mode.AUTO_LOITER
    assert c.set_mode(sim.t_s, Mode.AUTO_RTL, sim.pos_enu_m, sim.yaw_enu_rad) == Result.ACCEPTED
    top = [sim.pos_enu_m[2]]
    _run(sim, 25.0, until=lambda: top.append(sim.pos_enu_m[2]) or not c.armed)
    home_z = c.home_enu_m[2]
    assert max(top) - home_z > 3.0 - 0.8, "Return did not climb to RTL_RETURN_ALT"
    assert not c.armed and c.landed
    assert c.mode is Mode.AUTO_RTL  # PX4 keeps Return after the auto-disarm


def test_lost_ground_station_holds_then_lands_per_nav_dll_act():
    sim = _sim("open", NAV_DLL_ACT=3, COM_DL_LOSS_T=5.0, COM_FAIL_ACT_T=1.0, MIS_TAKEOFF_ALT=1.0)
    c = sim.commander
    _run(sim, 1.1)
    assert c.arm(sim.t_s, sim.pos_enu_m, sim.yaw_enu_rad) == Result.TEMPORARILY_REJECTED  # no GCS yet
    texts = c.pop_statustexts()
    assert texts == [(2, "Arming denied: Resolve system health failures first\t"),
                     (4, "Preflight Fail: No connection to the ground control station\t")], texts
    c.on_gcs_heartbeat(sim.t_s)
    t_last_gcs = sim.t_s
    assert c.arm(sim.t_s, sim.pos_enu_m, sim.yaw_enu_rad) == Result.ACCEPTED
    assert c.takeoff(sim.t_s, math.nan, sim.pos_enu_m, sim.yaw_enu_rad) == Result.ACCEPTED
    _run(sim, 8.0, until=lambda: c.in_failsafe)
    assert c.mode is Mode.AUTO_LOITER and 5.0 <= sim.t_s - t_last_gcs <= 5.1
    _run(sim, 2.0, until=lambda: c.mode is Mode.AUTO_LAND)
    assert c.mode is Mode.AUTO_LAND and 6.0 <= sim.t_s - t_last_gcs <= 6.1
    texts = [t for _, t in c.pop_statustexts()]
    assert texts[:3] == ["Armed by external command\t", "Takeoff detected\t", "Connection to ground station lost\t"]
    assert texts[3:] == ["Failsafe activated: entering Hold for 1 seconds\t", "Failsafe activated\t"], texts
