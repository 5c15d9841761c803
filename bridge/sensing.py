"""What the vehicle senses, in grid terms: blocked neighbours and patient detections.

Conventions (docs/INTERFACES.md "MAVLink conventions"):

* ``neighbours_blocked`` is in action order: 0 up (+y), 1 down (-y), 2 left (-x), 3 right (+x).
* ``DISTANCE_SENSOR``: ``orientation`` 0/2/4/6 = forward/right/back/left in the body frame
  (MAV_SENSOR_ROTATION_NONE / YAW_90 / YAW_180 / YAW_270). A body direction becomes a grid
  direction through the vehicle yaw relative to the mission heading (the vehicle facing the
  heading means forward = +y). A reading whose direction is more than ``ANGLE_TOLERANCE_DEG`` off
  every grid axis (a vehicle yawed diagonally) tells nothing about a neighbour and is ignored.
  A neighbour is blocked when ``current_distance < 100 * cell_m`` cm (closer than one cell).
  ``current_distance >= max_distance`` means nothing in range (free).
* ``OBSTACLE_DISTANCE``: sectors of ``increment_f`` (or ``increment``) degrees from
  ``angle_offset``; ``frame`` MAV_FRAME_BODY_FRD (12, or the deprecated BODY_OFFSET_NED 9) is
  relative to the vehicle's nose, any other frame (spec default GLOBAL = 0, LOCAL_NED...) to north.
  65535 = no reading for that sector; ``max_distance + 1`` = nothing there. For each grid direction
  the sectors whose centres lie within ``ANGLE_TOLERANCE_DEG`` of it count; any one reading closer
  than one cell blocks the neighbour (inside that cone a ray can only be stopped that close by
  the neighbour cell itself, never by a diagonal one).
* Stamps: each reading keeps its receive time and the vehicle's own clock (``time_boot_ms``;
  OBSTACLE_DISTANCE ``time_usec`` / 1000, unless it is a UNIX time). A reading older by the
  vehicle's clock than the one held for a direction (reordered on the link) is dropped; the
  bridge takes a reading as a sense of a new cell only if it was made at or after the arrival
  position (:meth:`Proximity.fresh`), by the vehicle's clock when both are stamped.
* Detector: ``NAMED_VALUE_INT`` with ``name == "PATIENT"`` from the vehicle's component 191
  (MAV_COMP_ID_ONBOARD_COMPUTER); ``value`` is the patient id.
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass, field
from typing import Any

UP, DOWN, LEFT, RIGHT = 0, 1, 2, 3
N_DIRECTIONS = 4
DX = (0, 0, -1, 1)
DY = (1, -1, 0, 0)
ANGLE_TOLERANCE_DEG = 22.5
DETECTOR_COMPONENT_ID = 191
DETECTION_NAME = "PATIENT"
UNKNOWN_DISTANCE = 65535
# OBSTACLE_DISTANCE.time_usec may be a UNIX time (spec): above ~3 years it is no boot clock
_BOOT_US_MAX = 10**14
# a reading this much older than the one held is a reboot or a wrap of the vehicle's clock,
# not a reordered packet: take it
_REBOOT_MS = 10_000

# grid quadrant clockwise from +y (0 = +y, 1 = +x, 2 = -y, 3 = -x) -> action index
_QUADRANT_TO_ACTION = (UP, RIGHT, DOWN, LEFT)
# DISTANCE_SENSOR orientation (MAV_SENSOR_ORIENTATION) -> body angle, degrees clockwise from nose
_ORIENTATION_DEG = {0: 0.0, 1: 45.0, 2: 90.0, 3: 135.0, 4: 180.0, 5: 225.0, 6: 270.0, 7: 315.0}
_BODY_FRAMES = frozenset({9, 12})  # MAV_FRAME_BODY_OFFSET_NED (deprecated), MAV_FRAME_BODY_FRD


def direction_to_action(bearing_rel_deg: float) -> int | None:
    """An angle clockwise from grid +y (degrees) -> action index, or None if it is diagonal."""
    a = bearing_rel_deg % 360.0
    q = math.floor(a / 90.0 + 0.5) % 4
    off = abs(((a - q * 90.0) + 180.0) % 360.0 - 180.0)
    if off > ANGLE_TOLERANCE_DEG:
        return None
    return _QUADRANT_TO_ACTION[q]


def body_to_grid_deg(body_deg: float, yaw_rad: float, heading_deg: float) -> float:
    """Body angle (clockwise from the nose) -> angle clockwise from grid +y."""
    return body_deg + math.degrees(yaw_rad) - heading_deg


def parse_distance_sensor(
    msg: Any, cell_m: float, yaw_rad: float, heading_deg: float
) -> tuple[int, bool] | None:
    """One DISTANCE_SENSOR -> (action index, blocked) or None if it says nothing about a
    neighbour (unknown orientation, diagonal direction)."""
    body = _ORIENTATION_DEG.get(int(msg.orientation))
    if body is None or not math.isfinite(yaw_rad):  # up/down/pitch: not a horizontal neighbour
        return None
    action = direction_to_action(body_to_grid_deg(body, yaw_rad, heading_deg))
    if action is None:
        return None
    d = int(msg.current_distance)
    if d >= int(msg.max_distance) > 0:
        return (action, False)  # nothing in range
    return (action, d < 100.0 * cell_m)


def parse_obstacle_distance(
    msg: Any, cell_m: float, yaw_rad: float, heading_deg: float
) -> list[bool | None]:
    """One OBSTACLE_DISTANCE -> blocked per action (None where no sector covers a direction)."""
    inc_f = float(getattr(msg, "increment_f", 0.0))
    inc = inc_f if math.isfinite(inc_f) and inc_f > 0 else float(msg.increment)
    out: list[bool | None] = [None] * N_DIRECTIONS
    if inc <= 0 or not math.isfinite(yaw_rad):
        return out
    offset = float(getattr(msg, "angle_offset", 0.0))
    if not math.isfinite(offset):
        return out  # no usable geometry: says nothing
    body = int(getattr(msg, "frame", 12)) in _BODY_FRAMES
    rot = body_to_grid_deg(0.0, yaw_rad, heading_deg) if body else -heading_deg
    max_d = int(msg.max_distance)
    limit = 100.0 * cell_m
    for i, d in enumerate(msg.distances):
        if d == UNKNOWN_DISTANCE:
            continue
        rel = (offset + i * inc + rot) % 360.0
        action = direction_to_action(rel)
        if action is None:
            continue
        blocked = d <= max_d and d < limit
        out[action] = bool(out[action]) or blocked
    return out


def boot_ms_of(msg: Any) -> int:
    """The vehicle's clock (ms since boot) of a proximity message; 0 when it is not stamped."""
    if msg.get_type() == "OBSTACLE_DISTANCE":
        us = int(getattr(msg, "time_usec", 0))
        return us // 1000 if 0 < us < _BOOT_US_MAX else 0
    return max(0, int(getattr(msg, "time_boot_ms", 0)))


def parse_detection(msg: Any, detector_component: int = DETECTOR_COMPONENT_ID) -> int | None:
    """NAMED_VALUE_INT "PATIENT" from the detector component -> patient id, else None."""
    if msg.get_srcComponent() != detector_component:
        return None
    name = msg.name
    if isinstance(name, bytes | bytearray):
        name = name.decode("ascii", "replace")
    if name.rstrip("\x00").strip().upper() != DETECTION_NAME:
        return None
    pid = int(msg.value)
    return pid if pid >= 0 else None  # patient ids are indices: a negative one is garbage


@dataclass
class Proximity:
    """Latest proximity reading per grid direction, with receive times (monotonic) and the
    vehicle's clock (``boot_ms``, 0 when the vehicle does not stamp).

    ``seen[a]`` says a sensor has ever covered direction ``a``: the bridge waits for fresh
    readings only from directions that have sensors, so a vehicle without any is not slowed.
    """

    cell_m: float
    heading_deg: float
    blocked: list[bool] = field(default_factory=lambda: [False] * N_DIRECTIONS)
    stamp: list[float] = field(default_factory=lambda: [0.0] * N_DIRECTIONS)
    seen: list[bool] = field(default_factory=lambda: [False] * N_DIRECTIONS)
    boot_ms: list[int] = field(default_factory=lambda: [0] * N_DIRECTIONS)
    reordered: int = 0  # readings dropped as older than the one held (by the vehicle's clock)

    def _take(self, a: int, blocked: bool, t: float, ms: int) -> bool:
        held = self.boot_ms[a]
        if 0 < ms < held and held - ms < _REBOOT_MS:
            self.reordered += 1  # a late packet: what the vehicle saw before the held reading
            return False
        self.blocked[a] = blocked
        self.stamp[a] = t
        self.seen[a] = True
        self.boot_ms[a] = ms
        return True

    def update(
        self, msg: Any, yaw_rad: float, now: float | None = None, clock: bool = True
    ) -> bool:
        """Feed a DISTANCE_SENSOR or OBSTACLE_DISTANCE; returns whether it told anything.
        ``clock=False``: its stamp is not on the clock the positions use (a companion
        computer's sensor has its own boot time), so only the receive time counts."""
        t = time.monotonic() if now is None else now
        kind = msg.get_type()
        ms = boot_ms_of(msg) if clock else 0
        if kind == "DISTANCE_SENSOR":
            r = parse_distance_sensor(msg, self.cell_m, yaw_rad, self.heading_deg)
            if r is None:
                return False
            return self._take(r[0], r[1], t, ms)
        if kind == "OBSTACLE_DISTANCE":
            told = False
            for a, b in enumerate(
                parse_obstacle_distance(msg, self.cell_m, yaw_rad, self.heading_deg)
            ):
                if b is not None and self._take(a, b, t, ms):
                    told = True
            return told
        return False

    def fresh(self, a: int, since: float, since_ms: int = 0) -> bool:
        """Whether direction ``a``'s reading was made at or after ``since_ms`` by the vehicle's
        clock (both stamped), else received at or after ``since`` (monotonic). Under latency a
        reading made at the old cell can be received after the setpoint: only the vehicle's
        clock tells it apart."""
        ms = self.boot_ms[a]
        if since_ms > 0 and ms > 0:
            return ms >= since_ms
        return self.stamp[a] >= since

    def stale(self, since: float, since_ms: int = 0) -> list[int]:
        """Directions with a sensor whose latest reading is not :meth:`fresh`."""
        return [
            a for a in range(N_DIRECTIONS) if self.seen[a] and not self.fresh(a, since, since_ms)
        ]

    def neighbours(self) -> list[bool]:
        return list(self.blocked)


def neighbour_cell(x: int, y: int, action: int) -> tuple[int, int]:
    """The cell one step from ``(x, y)`` in an action's direction."""
    return (x + DX[action], y + DY[action])
