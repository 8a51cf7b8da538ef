"""MAVSDK-Python (4.x) flies flowsim as it flies PX4: arm, take off,
offboard with position+velocity+acceleration, reach the altitude, land."""
from __future__ import annotations

import asyncio
import contextlib

import pytest

mavsdk = pytest.importorskip("mavsdk", reason="MAVSDK-Python is in the test extra: pip install -e '.[test]'")

from mavsdk.asyncio import ComponentType, Configuration, Mavsdk  # noqa: E402
from mavsdk.asyncio.plugins.action import ActionAsync  # noqa: E402
from mavsdk.asyncio.plugins.offboard import OffboardAsync  # noqa: E402
from mavsdk.asyncio.plugins.telemetry import TelemetryAsync  # noqa: E402
from mavsdk.plugins.offboard import AccelerationNed, PositionNedYaw, VelocityNedYaw  # noqa: E402
from mavsdk.plugins.telemetry import FlightMode, LandedState  # noqa: E402


async def _first(gen, timeout_s=10.0):
    async def take():
        async for x in gen:
            return x

    return await asyncio.wait_for(take(), timeout_s)


async def _wait_for(gen_factory, pred, timeout_s):
    async def loop():
        async for x in gen_factory():
            if pred(x):
                return x

    return await asyncio.wait_for(loop(), timeout_s)


@contextlib.asynccontextmanager
async def _autopilot(port: int):
    """MAVSDK as a ground station on ``port``, with the autopilot it found."""
    cfg = Configuration.create_with_component_type(ComponentType.GROUND_STATION)
    async with Mavsdk(cfg) as sdk:
        await sdk.add_any_connection(f"udpin://0.0.0.0:{port}")
        system = await sdk.first_autopilot(timeout_s=15)
        assert system is not None, "MAVSDK found no autopilot"
        yield system


async def _fly(port: int) -> dict:
    out = {}
    async with _autopilot(port) as system:
        tel, act, off = TelemetryAsync(system), ActionAsync(system), OffboardAsync(system)
        out["mode0"] = await _first(tel.subscribe_flight_mode())
        out["armed0"] = await _first(tel.subscribe_armed())
        out["landed0"] = await _first(tel.subscribe_landed_state())
        out["position"] = await _first(tel.subscribe_position())
        out["attitude"] = await _first(tel.subscribe_attitude_euler())
        out["health"] = await _wait_for(tel.subscribe_health, lambda h: h.is_armable, 20)
        await act.arm()
        await act.set_takeoff_altitude(1.0)
        await act.takeoff()
        await _wait_for(tel.subscribe_position_velocity_ned, lambda p: -p.position.down_m > 0.8, 30)
        await off.set_position_velocity_acceleration_ned(
            PositionNedYaw(0.0, 0.0, -1.5, 0.0), VelocityNedYaw(0.0, 0.0, 0.0, 0.0), AccelerationNed(0.0, 0.0, 0.0)
        )
        await off.start()
        out["mode_offboard"] = await _wait_for(tel.subscribe_flight_mode, lambda m: m == FlightMode.OFFBOARD, 10)
        # hold 1.5 m: settle, then sample the altitude for a while
        await asyncio.sleep(4.0)
        zs = []
        for _ in range(10):
            p = await _first(tel.subscribe_position_velocity_ned())
            zs.append(-p.position.down_m)
            await asyncio.sleep(0.1)
        out["z_offboard"] = zs
        await act.land()
        out["disarmed"] = await _wait_for(tel.subscribe_armed, lambda a: not a, 40)
        out["landed_end"] = await _first(tel.subscribe_landed_state())
    return out


def test_mavsdk_arms_takes_off_flies_offboard_and_lands(flowsim_rt):
    r = asyncio.run(asyncio.wait_for(_fly(flowsim_rt.ports.onboard), 120))
    assert r["mode0"] == FlightMode.HOLD
    assert r["armed0"] is False
    assert r["landed0"] == LandedState.ON_GROUND
    assert abs(r["position"].latitude_deg - 47.397742) < 1e-4
    assert abs(r["attitude"].yaw_deg) < 2.0  # boots facing north, as PX4 SITL
    assert r["health"].is_local_position_ok and r["health"].is_home_position_ok
    assert r["mode_offboard"] == FlightMode.OFFBOARD
    assert all(abs(z - 1.5) < 0.2 for z in r["z_offboard"]), r["z_offboard"]
    assert r["disarmed"] is False
    assert r["landed_end"] == LandedState.ON_GROUND


# ----- a mission, goto_location and the GPS fix, as MAVSDK users fly PX4 SITL -----

from mavsdk.asyncio.plugins.mission import MissionAsync  # noqa: E402
from mavsdk.plugins.mission import MissionItem, MissionPlan  # noqa: E402
from mavsdk.plugins.telemetry import FixType  # noqa: E402

HOME_LAT, HOME_LON, HOME_AMSL = 47.397742, 8.545594, 488.0
_M_PER_DEG_LAT = 111194.9  # flowsim's flat earth (6371 km), as PX4 SITL's home


def _offset(north_m: float, east_m: float) -> tuple[float, float]:
    import math

    return (HOME_LAT + north_m / _M_PER_DEG_LAT,
            HOME_LON + east_m / (_M_PER_DEG_LAT * math.cos(math.radians(HOME_LAT))))


def _waypoint(north_m: float, east_m: float, alt_m: float) -> MissionItem:
    lat, lon = _offset(north_m, east_m)
    return MissionItem(lat, lon, alt_m, 2.0, True, float("nan"), float("nan"), MissionItem.CameraAction.NONE,
                       float("nan"), float("nan"), 0.3, float("nan"), float("nan"), MissionItem.VehicleAction.NONE)


async def _mission_and_goto(port: int) -> dict:
    out = {}
    async with _autopilot(port) as system:
        tel, act, mis = TelemetryAsync(system), ActionAsync(system), MissionAsync(system)
        out["gps"] = await _first(tel.subscribe_gps_info())
        square = [(1.5, 0.0), (1.5, 1.5), (0.0, 1.5), (0.0, 0.0)]
        await mis.upload_mission(MissionPlan([_waypoint(n, e, 1.5) for n, e in square]))
        out["downloaded"] = await mis.download_mission()
        await _wait_for(tel.subscribe_health, lambda h: h.is_armable, 20)
        await act.arm()
        await mis.start_mission()
        out["progress"] = await _wait_for(mis.subscribe_mission_progress, lambda p: p.current == p.total, 30)
        out["finished"] = await mis.is_mission_finished()
        lat, lon = _offset(1.0, 0.5)
        await act.goto_location(lat, lon, HOME_AMSL + 1.2, 0.0)
        p = await _wait_for(tel.subscribe_position_velocity_ned,
                            lambda p: abs(p.position.north_m - 1.0) < 0.15 and abs(p.position.east_m - 0.5) < 0.15
                            and abs(-p.position.down_m - 1.2) < 0.15, 20)
        out["goto"] = p.position
        out["mode_goto"] = await _first(tel.subscribe_flight_mode())
    return out


def test_mavsdk_flies_a_mission_and_goto_location_with_a_gps_fix(flowsim_rt):
    r = asyncio.run(asyncio.wait_for(_mission_and_goto(flowsim_rt.ports.onboard), 90))
    assert r["gps"].fix_type == FixType.FIX_3D and r["gps"].num_satellites >= 6
    assert len(r["downloaded"].mission_items) == 4
    assert abs(r["downloaded"].mission_items[1].longitude_deg - _offset(1.5, 1.5)[1]) < 1e-6
    assert r["progress"].total == 4 and r["finished"] is True
    assert r["mode_goto"] == FlightMode.HOLD  # DO_REPOSITION: PX4 flies there in Hold
