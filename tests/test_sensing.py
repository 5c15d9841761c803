"""Proximity and detector messages -> neighbours_blocked (action order) and patient ids."""

import math

import pytest

from bridge.mavlink import mavlink
from bridge.sensing import (
    DOWN,
    LEFT,
    RIGHT,
    UP,
    Proximity,
    direction_to_action,
    parse_detection,
    parse_distance_sensor,
    parse_obstacle_distance,
)

CELL = 10.0


class _Null:
    def write(self, b):
        pass


VEH = mavlink.MAVLink(_Null(), srcSystem=1, srcComponent=1)
DET = mavlink.MAVLink(_Null(), srcSystem=1, srcComponent=191)


def _decode(mav, msg):
    return mavlink.MAVLink(None).decode(bytearray(msg.pack(mav)))


def ds(orientation, dist_cm, sid=0):
    m = VEH.distance_sensor_encode(0, 10, int(150 * CELL), dist_cm, 0, sid, orientation, 0)
    return _decode(VEH, m)


def od(distances, frame=12, inc=5, offset=0.0, inc_f=0.0):
    m = VEH.obstacle_distance_encode(
        0, 0, distances, inc, 10, int(150 * CELL), inc_f, offset, frame
    )
    return _decode(VEH, m)


def test_direction_to_action():
    assert direction_to_action(0) == UP
    assert direction_to_action(90) == RIGHT
    assert direction_to_action(180) == DOWN
    assert direction_to_action(270) == LEFT
    assert direction_to_action(-90) == LEFT
    assert direction_to_action(20) == UP
    assert direction_to_action(45) is None  # diagonal: no neighbour


@pytest.mark.parametrize("orientation,action", [(0, UP), (2, RIGHT), (4, DOWN), (6, LEFT)])
def test_distance_sensor_facing_heading(orientation, action):
    # the mock holds yaw at the mission heading: forward is grid +y
    blocked = ds(orientation, int(50 * CELL))  # half a cell: the neighbour's face
    free = ds(orientation, int(150 * CELL))  # max_distance: nothing in range
    assert parse_distance_sensor(blocked, CELL, 0.0, 0.0) == (action, True)
    assert parse_distance_sensor(free, CELL, 0.0, 0.0) == (action, False)
    # exactly one cell away is not the neighbour
    assert parse_distance_sensor(ds(orientation, int(100 * CELL)), CELL, 0.0, 0.0) == (
        action,
        False,
    )


def test_distance_sensor_heading_and_yaw():
    # mission heading 90 and the vehicle facing it: forward is still +y
    assert parse_distance_sensor(ds(0, 500), CELL, math.radians(90), 90.0) == (UP, True)
    # vehicle yawed 90 degrees right of the heading: its forward looks along +x, left along +y
    assert parse_distance_sensor(ds(0, 500), CELL, math.radians(90), 0.0) == (RIGHT, True)
    assert parse_distance_sensor(ds(6, 500), CELL, math.radians(90), 0.0) == (UP, True)
    assert parse_distance_sensor(ds(4, 500), CELL, math.radians(180), 0.0) == (UP, True)
    # yawed 45 degrees: tells nothing about a neighbour
    assert parse_distance_sensor(ds(0, 500), CELL, math.radians(45), 0.0) is None
    # downward-facing sensor (orientation 25): ignored
    assert parse_distance_sensor(ds(25, 500), CELL, 0.0, 0.0) is None


def _od_with(blocked_body_deg, dist=500, fill=int(150 * CELL) + 1):
    d = [fill] * 72
    for deg in blocked_body_deg:
        d[int(deg // 5) % 72] = dist
    return d


def test_obstacle_distance_body_frame():
    m = od(_od_with([0, 90]))  # nose and right blocked
    assert parse_obstacle_distance(m, CELL, 0.0, 0.0) == [True, False, False, True]
    m = od(_od_with([180, 270]))
    assert parse_obstacle_distance(m, CELL, 0.0, 0.0) == [False, True, True, False]
    # yaw 90 right of heading: nose points +x
    m = od(_od_with([0]))
    assert parse_obstacle_distance(m, CELL, math.radians(90), 0.0) == [False, False, False, True]


def test_obstacle_distance_unknown_and_north_frame():
    m = od([65535] * 72)
    assert parse_obstacle_distance(m, CELL, 0.0, 0.0) == [None] * 4
    # frame LOCAL_NED (1): angles from north; heading 90 means north is grid -x (left)
    m = od(_od_with([0]), frame=1)
    assert parse_obstacle_distance(m, CELL, 0.0, 90.0)[LEFT] is True
    # increment_f and angle_offset
    d = [int(150 * CELL) + 1] * 72
    d[1] = 400  # sector 1 at -5 + 1*10 = 5 degrees: forward
    m = od(d, inc=10, inc_f=10.0, offset=-5.0)
    assert parse_obstacle_distance(m, CELL, 0.0, 0.0)[UP] is True


def test_obstacle_distance_diagonal_sectors_do_not_block():
    m = od(_od_with([45, 135, 225, 315]))
    assert parse_obstacle_distance(m, CELL, 0.0, 0.0) == [False] * 4


def test_detection():
    m = _decode(DET, DET.named_value_int_encode(0, b"PATIENT", 7))
    assert parse_detection(m) == 7
    other = _decode(DET, DET.named_value_int_encode(0, b"BATTERY", 7))
    assert parse_detection(other) is None
    from_autopilot = _decode(VEH, VEH.named_value_int_encode(0, b"PATIENT", 7))
    assert parse_detection(from_autopilot) is None
    assert parse_detection(from_autopilot, detector_component=1) == 7


def test_proximity_state_and_staleness():
    p = Proximity(CELL, 0.0)
    assert p.update(ds(0, 500), 0.0, now=1.0)
    assert p.update(ds(2, 1500), 0.0, now=1.0)
    assert p.neighbours() == [True, False, False, False]
    assert p.stale(0.5) == []
    assert p.stale(2.0) == [UP, RIGHT]  # only directions that have a sensor
    p.update(od(_od_with([180])), 0.0, now=3.0)
    assert p.neighbours() == [False, True, False, False]
    assert p.stale(2.0) == []
