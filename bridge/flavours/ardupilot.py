"""ArduPilot Copter: GUIDED mode.

Bring-up, as ArduPilot's GUIDED-mode documentation asks: mode GUIDED (MAV_CMD_DO_SET_MODE,
param1 = CUSTOM_MODE_ENABLED, param2 = 4), arm (MAV_CMD_COMPONENT_ARM_DISARM), then
MAV_CMD_NAV_TAKEOFF with param7 = altitude above home (accepted only in GUIDED, armed, on the
ground) and wait until the altitude is reached. Position targets are never ACKed and never time
out (a vehicle holds its last one).

Setpoints: ``setpoint_frame="local"`` (default) sends SET_POSITION_TARGET_LOCAL_NED, frame
LOCAL_NED (1, an offset from the EKF origin, which the bridge places in the mission frame by
HOME_POSITION), type_mask 0xDF8 (position only; ArduPilot then yaws as WP_YAW_BEHAVIOR says, and
the bridge follows the real yaw from ATTITUDE when it maps proximity sensors).
``setpoint_frame="global"`` sends SET_POSITION_TARGET_GLOBAL_INT, frame GLOBAL_RELATIVE_ALT_INT
(6: lat/lon in degE7, altitude relative to home) and reads GLOBAL_POSITION_INT for arrival.

Modes: heartbeat ``custom_mode`` is the Copter mode number (GUIDED 4, LOITER 5, RTL 6, LAND 9).
"""

from __future__ import annotations

import math
import time
from typing import Any, ClassVar

from bridge.errors import BridgeError, CommandRefused
from bridge.flavours.base import NOT_ARMED_MESSAGE, Flavour, climb_timeout_s
from bridge.mavlink import mavlink

TYPE_MASK_POS = 0xDF8  # position only (3576)
MAV_FRAME_LOCAL_NED = 1
MAV_FRAME_GLOBAL_RELATIVE_ALT_INT = 6
ON_GROUND_M = 1.0  # below this the vehicle counts as landed: takeoff, not a climb setpoint


class ArduPilot(Flavour):
    name: ClassVar[str] = "ardupilot"
    autopilot_id: ClassVar[int] = 3  # MAV_AUTOPILOT_ARDUPILOTMEGA
    modes: ClassVar[dict[str, int]] = {
        "STABILIZE": 0,
        "ACRO": 1,
        "ALT_HOLD": 2,
        "AUTO": 3,
        "GUIDED": 4,
        "LOITER": 5,
        "RTL": 6,
        "CIRCLE": 7,
        "LAND": 9,
        "DRIFT": 11,
        "SPORT": 13,
        "FLIP": 14,
        "AUTOTUNE": 15,
        "POSHOLD": 16,
        "BRAKE": 17,
        "THROW": 18,
        "SMART_RTL": 21,
    }
    setpoint_mode: ClassVar[str] = "GUIDED"
    hold_mode: ClassVar[str] = "LOITER"

    def setpoint_message(self, north: float, east: float, down: float, yaw_rad: float) -> Any:
        h = self.host
        if h.settings.setpoint_frame == "global":
            lat, lon, _ = h.geo.ned_to_global(north, east, down)
            return h.link.mav.set_position_target_global_int_encode(
                h.time_boot_ms(),
                h.target_system,
                h.target_component,
                MAV_FRAME_GLOBAL_RELATIVE_ALT_INT,
                TYPE_MASK_POS,
                int(round(lat * 1e7)),
                int(round(lon * 1e7)),
                -down,
                0.0,
                0.0,
                0.0,
                0.0,
                0.0,
                0.0,
                0.0,
                0.0,
            )
        ln, le = h.to_vehicle_ne(north, east)  # mission frame -> vehicle's local frame
        return h.link.mav.set_position_target_local_ned_encode(
            h.time_boot_ms(),
            h.target_system,
            h.target_component,
            MAV_FRAME_LOCAL_NED,
            TYPE_MASK_POS,
            ln,
            le,
            down,
            0.0,
            0.0,
            0.0,
            0.0,
            0.0,
            0.0,
            0.0,
            0.0,
        )

    def on_planner_stall(self) -> None:
        # position targets never time out: replace the last one by the current position
        h = self.host
        p = h.position_ned
        if p is None or h.altitude_m is None or not h.in_setpoint_mode:
            return  # not in the GUIDED the bridge set (a pilot took over): leave it alone
        self.stall_holds += 1
        self.send_setpoint(p[0], p[1], -h.altitude_m, h.geo.yaw_rad)

    stall_holds = 0
    takeoff_refusals_in_air = 0  # refused resends of a take-off already under way

    def _takeoff(self, altitude_m: float, alt_now: float) -> None:
        """MAV_CMD_NAV_TAKEOFF. ArduPilot takes off only from the ground: when the first ACK is
        lost, the resend is refused (FAILED) because the vehicle already climbs. A refusal
        with the vehicle airborne (EXTENDED_SYS_STATE, or climbing since) is that case."""
        h = self.host
        try:
            h.command(
                mavlink.MAV_CMD_NAV_TAKEOFF, 0.0, 0.0, 0.0, math.nan, 0.0, 0.0, float(altitude_m)
            )
        except CommandRefused:
            # the climb may show only a moment later: give it one command timeout
            end = time.monotonic() + max(h.settings.command_timeout_s, 0.5)
            while not h.airborne(alt_now) and (now := time.monotonic()) < end:
                h.pump(end - now)
            if not h.airborne(alt_now):
                raise
            self.takeoff_refusals_in_air += 1

    def prepare(self, altitude_m: float, arm: bool) -> None:
        h = self.host
        if not h.armed and not arm:
            raise BridgeError(NOT_ARMED_MESSAGE)
        n, e, d = h.wait_position()
        self.set_mode("GUIDED")
        self.ensure_armed(arm)
        alt_now = -d
        tol = h.altitude_tolerance(altitude_m)
        if abs(alt_now - altitude_m) <= tol:
            return
        if alt_now < ON_GROUND_M:
            self._takeoff(altitude_m, alt_now)
        else:
            # already flying: takeoff would be refused; climb or descend with a setpoint
            self.send_setpoint(n, e, -altitude_m, h.geo.yaw_rad)
        h.wait_altitude(
            altitude_m, climb_timeout_s(altitude_m, h.settings.climb_mps, h.settings.arrival_base_s)
        )
