"""MAVSDK-Python (4.x) flies flowsim as it flies PX4: arm, take off,
offboard with position+velocity+acceleration, reach the altitude, land."""
from __future__ import annotations

import asyncio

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


async def _fly(port: int) -> dict:
    out = {}
    cfg = Configuration.create_with_component_type(ComponentType.GROUND_STATION)
    async with Mavsdk(cfg) as sdk:
        await sdk.add_any_connection(f"udpin://0.0.0.0:{port}")
        system = await sdk.first_autopilot(timeout_s=15)
        assert system is not None, "MAVSDK found no autopilot"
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
