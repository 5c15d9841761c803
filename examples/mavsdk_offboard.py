"""Fly the grid SITL mock (PX4 flavour) with MAVSDK's offboard API: connect, arm, set a position
setpoint, start offboard, read the position.

    planner sitl --map missions/maps/small_demo.txt --flavour px4 &    # or any mission, see --help
    python examples/mavsdk_offboard.py udpout://127.0.0.1:14560

MAVSDK 4.x (the ctypes binding: ``from mavsdk.asyncio import ...``). The same script flies a
PX4 SITL or a real PX4 vehicle: give its URL (for PX4 SITL usually ``udpin://0.0.0.0:14540``).
"""

from __future__ import annotations

import asyncio
import sys

from mavsdk.asyncio import ComponentType, Configuration, Mavsdk
from mavsdk.asyncio.plugins.action import ActionAsync
from mavsdk.asyncio.plugins.offboard import OffboardAsync, PositionNedYaw
from mavsdk.asyncio.plugins.telemetry import TelemetryAsync

ALTITUDE_M = 10.0
CELL_M = 10.0  # the mock's default cell size: one cell north is 10 m


async def fly(url: str) -> tuple[float, float, float]:
    """Returns the local position (north, east, down) after the offboard move."""
    config = Configuration.create_with_component_type(ComponentType.GROUND_STATION)
    async with Mavsdk(config) as mavsdk:
        await mavsdk.add_any_connection(url)
        drone = await mavsdk.first_autopilot(timeout_s=10.0)
        if drone is None:
            raise SystemExit(f"no autopilot on {url}")
        action, offboard = ActionAsync(drone), OffboardAsync(drone)
        telemetry = TelemetryAsync(drone)

        print("waiting for a position estimate and home")
        async for health in telemetry.subscribe_health():
            if health.is_global_position_ok and health.is_home_position_ok:
                break
        start = await telemetry.position_velocity_ned()
        n0, e0 = start.position.north_m, start.position.east_m

        print("arming")
        await action.arm()
        # PX4 accepts OFFBOARD only once setpoints stream: set one first (MAVSDK repeats it)
        await offboard.set_position_ned(PositionNedYaw(n0, e0, -ALTITUDE_M, 0.0))
        print("starting offboard")
        await offboard.start()
        await asyncio.sleep(0.5)  # climb (instant on the mock)

        print("one cell north")
        await offboard.set_position_ned(PositionNedYaw(n0 + CELL_M, e0, -ALTITUDE_M, 0.0))
        for _ in range(50):
            await asyncio.sleep(0.1)
            p = (await telemetry.position_velocity_ned()).position
            if abs(p.north_m - (n0 + CELL_M)) < 0.5:
                break
        print(f"position: north {p.north_m:.1f} m, east {p.east_m:.1f} m, down {p.down_m:.1f} m")
        mode = await telemetry.flight_mode()
        print(f"flight mode: {getattr(mode, 'name', mode)}")
        await offboard.stop()
        await action.land()
        return p.north_m, p.east_m, p.down_m


def main(url: str = "udpout://127.0.0.1:14560") -> tuple[float, float, float]:
    return asyncio.run(fly(url))


if __name__ == "__main__":
    main(*sys.argv[1:2])
