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
    """Latest proximity reading per grid direction, with receive times (monotonic).

    ``seen[a]`` says a sensor has ever covered direction ``a``: the bridge waits for fresh
    readings only from directions that have sensors, so a vehicle without any is not slowed.
    """

    cell_m: float
    heading_deg: float
    blocked: list[bool] = field(default_factory=lambda: [False] * N_DIRECTIONS)
    stamp: list[float] = field(default_factory=lambda: [0.0] * N_DIRECTIONS)
    seen: list[bool] = field(default_factory=lambda: [False] * N_DIRECTIONS)

    def update(self, msg: Any, yaw_rad: float, now: float | None = None) -> bool:
        """Feed a DISTANCE_SENSOR or OBSTACLE_DISTANCE; returns whether it told anything."""
        t = time.monotonic() if now is None else now
        kind = msg.get_type()
        if kind == "DISTANCE_SENSOR":
            r = parse_distance_sensor(msg, self.cell_m, yaw_rad, self.heading_deg)
            if r is None:
                return False
            a, b = r
            self.blocked[a] = b
            self.stamp[a] = t
            self.seen[a] = True
            return True
        if kind == "OBSTACLE_DISTANCE":
            told = False
            for a, b in enumerate(
                parse_obstacle_distance(msg, self.cell_m, yaw_rad, self.heading_deg)
            ):
                if b is None:
                    continue
                self.blocked[a] = b
                self.stamp[a] = t
                self.seen[a] = True
                told = True
            return told
        return False

    def stale(self, since: float) -> list[int]:
        """Directions with a sensor whose latest reading is older than ``since``."""
        return [a for a in range(N_DIRECTIONS) if self.seen[a] and self.stamp[a] < since]

    def neighbours(self) -> list[bool]:
        return list(self.blocked)


def neighbour_cell(x: int, y: int, action: int) -> tuple[int, int]:
    """The cell one step from ``(x, y)`` in an action's direction."""
    return (x + DX[action], y + DY[action])
