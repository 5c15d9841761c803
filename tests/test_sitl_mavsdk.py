"""MAVSDK (4.x, ctypes) against the ArduPilot-flavoured mock: health, action.takeoff (MAVSDK
switches ArduPilot to GUIDED itself), parameters, RTL. The PX4 offboard flow is the example
script's test (test_sitl_examples.py)."""

from __future__ import annotations

import asyncio

from mavsdk.asyncio import ComponentType, Configuration, Mavsdk
from mavsdk.asyncio.plugins.action import ActionAsync
from mavsdk.asyncio.plugins.param import ParamAsync
from mavsdk.asyncio.plugins.telemetry import TelemetryAsync

from bridge.geo import GeoFrame
from sim.sitl import MockAutopilot
from sim.textmap import parse_map


async def _fly(url: str) -> dict:
    config = Configuration.create_with_component_type(ComponentType.GROUND_STATION)
    out: dict = {}
    async with Mavsdk(config) as mavsdk:
        await mavsdk.add_any_connection(url)
        drone = await mavsdk.first_autopilot(timeout_s=5.0)
        assert drone is not None
        out["components"] = await drone.component_ids()
        t, a, p = TelemetryAsync(drone), ActionAsync(drone), ParamAsync(drone)
        async for ok in t.subscribe_health_all_ok():
            if ok:
                break
        out["armed_before"] = await t.armed()
        await a.arm()
        await a.takeoff()
        async for rel in t.subscribe_position():
            if rel.relative_altitude_m > 1.5:  # MAVSDK takes off to 2 m by default
                out["alt"] = rel.relative_altitude_m
                break
        out["mode"] = (await t.flight_mode()).name
        out["wpnav"] = await p.get_param_float("WPNAV_SPEED")
        await a.return_to_launch()
        async for armed in t.subscribe_armed():
            if not armed:
                break
    return out


def test_mavsdk_takeoff_params_and_rtl_on_the_ardupilot_mock():
    m = parse_map(".....\n.##..\n.#...\nS....\n")
    mk = MockAutopilot(m, GeoFrame(47.0, 8.0, 400.0, 10.0, m.width, m.height), flavour="ardupilot")
    port = mk.start_in_thread()
    try:
        out = asyncio.run(asyncio.wait_for(_fly(f"udpout://127.0.0.1:{port}"), 30))
    finally:
        mk.stop()
    assert out["components"] == [1]  # the detector (191) is not taken for an autopilot
    assert out["armed_before"] is False and out["alt"] > 1.5
    assert out["mode"] == "OFFBOARD"  # MAVSDK's name for ArduPilot's GUIDED
    assert out["wpnav"] == 500.0
    assert mk.autopilot.mode == "RTL" and not mk.autopilot.armed
