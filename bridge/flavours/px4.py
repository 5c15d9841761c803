"""PX4: OFFBOARD control with a position setpoint stream.

Bring-up, as PX4's offboard documentation asks: stream SET_POSITION_TARGET_LOCAL_NED (frame
LOCAL_NED = 1, type_mask 0x9F8 = position + yaw) above 2 Hz *before* switching mode (PX4 refuses
OFFBOARD without a live stream) and keep streaming *during* OFFBOARD (PX4 runs its offboard-loss
failsafe when the stream stops for COM_OF_LOSS_T; it enables offboard only after more than a
second of stream: ``px4_prestream_s``, default 1.2 s); then MAV_CMD_DO_SET_MODE (param1 =
CUSTOM_MODE_ENABLED, param2 = main mode 6), arm, and climb by holding a setpoint at the search
altitude above the current position. The stream is a background thread at ``stream_hz``
(20 Hz like MAVSDK) holding the latest target; ``goto_cell`` updates it.

Modes: heartbeat ``custom_mode = main << 16 | sub << 24`` (OFFBOARD 0x60000, HOLD =
AUTO.LOITER 0x3040000, RTL 0x5040000, LAND 0x6040000).
"""

from __future__ import annotations

import time
from typing import Any, ClassVar

from bridge.errors import BridgeError
from bridge.flavours.base import (
    MAV_MODE_FLAG_CUSTOM_MODE_ENABLED,
    MAV_MODE_FLAG_SAFETY_ARMED,
    NOT_ARMED_MESSAGE,
    Flavour,
    KeepAlive,
    climb_timeout_s,
)
from bridge.mavlink import mavlink

TYPE_MASK_POS_YAW = 0x9F8  # ignore velocity, acceleration, yaw rate (2552)


def px4_mode(main: int, sub: int = 0) -> int:
    return (main << 16) | (sub << 24)


class PX4(Flavour):
    name: ClassVar[str] = "px4"
    autopilot_id: ClassVar[int] = 12  # MAV_AUTOPILOT_PX4
    modes: ClassVar[dict[str, int]] = {
        "MANUAL": px4_mode(1),
        "ALTCTL": px4_mode(2),
        "POSCTL": px4_mode(3),
        "READY": px4_mode(4, 1),
        "TAKEOFF": px4_mode(4, 2),
        "HOLD": px4_mode(4, 3),
        "MISSION": px4_mode(4, 4),
        "RTL": px4_mode(4, 5),
        "LAND": px4_mode(4, 6),
        "ACRO": px4_mode(5),
        "OFFBOARD": px4_mode(6),
        "STABILIZED": px4_mode(7),
    }
    setpoint_mode: ClassVar[str] = "OFFBOARD"
    streams_setpoints: ClassVar[bool] = True  # the 20 Hz offboard stream
    hold_mode: ClassVar[str] = "HOLD"

    def __init__(self, host: Any) -> None:
        super().__init__(host)
        self.stream: KeepAlive = host.keepalive

    def set_mode_params(self, mode: str) -> tuple[float, float, float]:
        cm = self.modes[mode]
        # as MAVSDK does with PX4: the armed bit mirrors the current state, never changes it
        base = MAV_MODE_FLAG_CUSTOM_MODE_ENABLED | (
            MAV_MODE_FLAG_SAFETY_ARMED if self.host.armed else 0
        )
        return (float(base), float((cm >> 16) & 0xFF), float((cm >> 24) & 0xFF))

    def custom_mode_of(self, param1: float, param2: float, param3: float) -> int:
        return px4_mode(int(param2), int(param3))

    def setpoint_message(self, north: float, east: float, down: float, yaw_rad: float) -> Any:
        h = self.host
        ln, le = h.to_vehicle_ne(north, east)  # mission frame -> vehicle's local frame
        return h.link.mav.set_position_target_local_ned_encode(
            h.time_boot_ms(),
            h.target_system,
            h.target_component,
            mavlink.MAV_FRAME_LOCAL_NED,
            TYPE_MASK_POS_YAW,
            ln,
            le,
            down,
            0.0,
            0.0,
            0.0,
            0.0,
            0.0,
            0.0,
            yaw_rad,
            0.0,
        )

    def send_setpoint(self, north: float, east: float, down: float, yaw_rad: float) -> None:
        # the stream holds it until the next one; sent now too, not up to 50 ms later
        self.stream.send_target(self.setpoint_message(north, east, down, yaw_rad))

    def standby_setpoint(self) -> Any:
        # a hold at the position the vehicle reports now, not the planner's last target: once
        # the pilot switches back to OFFBOARD the vehicle stays where the pilot left it
        p = self.host.position_ned
        if p is None:
            return None
        return self.setpoint_message(p[0], p[1], p[2], self.host.geo.yaw_rad)

    def prepare(self, altitude_m: float, arm: bool) -> None:
        h = self.host
        if not h.armed and not arm:
            raise BridgeError(NOT_ARMED_MESSAGE)  # before touching modes or streams
        n, e, _d = h.wait_position()
        yaw = h.geo.yaw_rad
        # hold the current horizontal position at the search altitude: the climb target
        self.stream.set_target(self.setpoint_message(n, e, -altitude_m, yaw))
        h.keepalive.kick()
        # PX4 enables offboard only after the stream has run for more than a second (PX4
        # user guide, Offboard mode): stream for px4_prestream_s before asking for the mode
        start = self.stream.sent_setpoints
        t_end = time.monotonic() + h.settings.px4_prestream_s
        h.wait_until(
            lambda: self.stream.sent_setpoints - start >= 3 and time.monotonic() >= t_end,
            h.settings.px4_prestream_s + 2.0,
            "the setpoint stream to start",
        )
        self.set_mode("OFFBOARD")
        self.ensure_armed(arm)
        h.wait_altitude(
            altitude_m, climb_timeout_s(altitude_m, h.settings.climb_mps, h.settings.arrival_base_s)
        )

    def finish(self, action: str) -> None:
        try:
            super().finish(action)
        finally:
            # out of OFFBOARD the stream is useless; in it, stopping lets PX4's failsafe act
            self.stream.clear_target()

    def close(self) -> None:
        self.stream.clear_target()
