"""Fly the grid SITL mock (ArduPilot flavour) with a plain pymavlink GUIDED script: GUIDED, arm,
take off, send SET_POSITION_TARGET_LOCAL_NED, read the position.

    planner sitl --map missions/maps/small_demo.txt --flavour ardupilot &    # or any mission
    python examples/pymavlink_guided.py udpout:127.0.0.1:14560

The same script flies ArduPilot SITL or a real copter: give its URL (``tcp:127.0.0.1:5760`` for
SITL, ``udpin:0.0.0.0:14550`` behind MAVProxy).
"""

from __future__ import annotations

import os
import sys
import time

os.environ["MAVLINK20"] = "1"  # before pymavlink is imported, or it speaks MAVLink 1
from pymavlink import mavutil  # noqa: E402

ALTITUDE_M = 10.0
CELL_M = 10.0  # the mock's default cell size: one cell north is 10 m
POSITION_ONLY = 0xDF8  # type_mask: use x, y, z only (3576)


def ack(conn: mavutil.mavfile, command: int, timeout: float = 3.0) -> int:
    """Wait for the COMMAND_ACK of ``command``; returns its result (0 = accepted)."""
    end = time.monotonic() + timeout
    while time.monotonic() < end:
        m = conn.recv_match(type="COMMAND_ACK", blocking=True, timeout=end - time.monotonic())
        if m is not None and m.command == command:
            return m.result
    raise SystemExit(f"no COMMAND_ACK for command {command}")


def local_position(conn: mavutil.mavfile, timeout: float = 3.0) -> tuple[float, float, float]:
    m = conn.recv_match(type="LOCAL_POSITION_NED", blocking=True, timeout=timeout)
    if m is None:
        raise SystemExit("no LOCAL_POSITION_NED")
    return m.x, m.y, m.z


def main(url: str = "udpout:127.0.0.1:14560") -> tuple[float, float, float]:
    conn = mavutil.mavlink_connection(url, source_system=255, source_component=190)
    conn.mav.heartbeat_send(
        mavutil.mavlink.MAV_TYPE_GCS, mavutil.mavlink.MAV_AUTOPILOT_INVALID, 0, 0, 0
    )  # udpout: the vehicle learns our address from this
    if conn.wait_heartbeat(timeout=5) is None:
        raise SystemExit(f"no heartbeat on {url}")
    print(f"heartbeat from system {conn.target_system}, mode {conn.flightmode}")

    conn.set_mode("GUIDED")
    assert ack(conn, mavutil.mavlink.MAV_CMD_DO_SET_MODE) == 0, "GUIDED refused"
    conn.arducopter_arm()
    assert ack(conn, mavutil.mavlink.MAV_CMD_COMPONENT_ARM_DISARM) == 0, "arming refused"
    conn.mav.command_long_send(
        conn.target_system,
        conn.target_component,
        mavutil.mavlink.MAV_CMD_NAV_TAKEOFF,
        0,
        0,
        0,
        0,
        0,
        0,
        0,
        ALTITUDE_M,
    )
    assert ack(conn, mavutil.mavlink.MAV_CMD_NAV_TAKEOFF) == 0, "takeoff refused"
    while -local_position(conn)[2] < ALTITUDE_M - 0.5:  # climb (instant on the mock)
        pass

    n0, e0, _ = local_position(conn)
    print("one cell north")
    conn.mav.set_position_target_local_ned_send(
        0,
        conn.target_system,
        conn.target_component,
        mavutil.mavlink.MAV_FRAME_LOCAL_NED,
        POSITION_ONLY,
        n0 + CELL_M,
        e0,
        -ALTITUDE_M,
        0,
        0,
        0,
        0,
        0,
        0,
        0,
        0,
    )
    end = time.monotonic() + 30
    while time.monotonic() < end:
        n, e, d = local_position(conn)
        if abs(n - (n0 + CELL_M)) < 0.5 and abs(e - e0) < 0.5:
            break
    print(f"position: north {n:.1f} m, east {e:.1f} m, down {d:.1f} m, mode {conn.flightmode}")
    conn.set_mode("RTL")
    conn.close()
    return n, e, d


if __name__ == "__main__":
    main(*sys.argv[1:2])
