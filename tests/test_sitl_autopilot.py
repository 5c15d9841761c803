"""The grid SITL mock's state machine, driven without sockets on a manual clock
(sim.sitl.testing.Harness): heartbeats, acks, modes, setpoints, grid motion, senses, failsafes."""

from __future__ import annotations

import math
import struct

import numpy as np
import pytest

from bridge.geo import GeoFrame
from sim.kernels import move_obstacles, world_arrays
from sim.rng import spawn
from sim.sitl.testing import Harness
from sim.textmap import parse_map

# y = 3 is the top row. Start (0, 0); obstacles (1, 1), (1, 2), (2, 2); patient (4, 3).
PICTURE = """
....P
.##..
.#...
S....
"""
CELL = 10.0
PX4_HOLD = 0x3040000
PX4_OFFBOARD = 0x60000


@pytest.fixture(scope="module")
def world():
    m = parse_map(PICTURE)
    geo = GeoFrame(47.0, 8.0, 400.0, CELL, m.width, m.height)
    return m, geo


def harness(world, flavour: str, **kw) -> Harness:
    m, geo = world
    return Harness(m, geo, flavour=flavour, **kw)


def fly_up(h: Harness, alt: float = 10.0) -> None:
    """Into the setpoint mode, armed and at ``alt``, the flavour's documented way."""
    h.take_off(alt)
    assert h.ap.alt == alt and h.ap.armed
    h.take()


def goto(h: Harness, x: int, y: int, alt: float = 10.0) -> list:
    h.setpoint(y * CELL, x * CELL, -alt)
    return h.take()


def hb(msgs: list, comp: int = 1):
    return [m for m in msgs if m.get_type() == "HEARTBEAT" and m.get_srcComponent() == comp]


# -------------------------------------------------------------------------------- heartbeats


def test_px4_heartbeat_fields(world):
    h = harness(world, "px4")
    h.advance(0.01)
    msgs = h.take()
    b = hb(msgs)[0]
    assert (b.type, b.autopilot, b.mavlink_version) == (2, 12, 3)
    assert b.custom_mode == PX4_HOLD and b.base_mode & 1 and not b.base_mode & 128
    assert b.get_srcSystem() == 1
    det = hb(msgs, 191)[0]
    assert (det.type, det.autopilot) == (18, 8)  # onboard controller: not a vehicle to pymavlink
    h.command(400, 1)
    msgs = h.take()
    types = Harness.types(msgs)
    # the state-change heartbeat comes before the ack, so the client never reads a stale state
    assert types.index("HEARTBEAT") < types.index("COMMAND_ACK")
    assert hb(msgs)[0].base_mode & 128 and hb(msgs)[0].system_status == 4


def test_ardupilot_heartbeat_fields(world):
    h = harness(world, "ardupilot")
    h.advance(0.01)
    b = hb(h.take())[0]
    assert (b.type, b.autopilot, b.custom_mode, b.base_mode) == (2, 3, 0, 1 | 16 | 64)
    h.command(176, 1, 4)
    b = hb(h.take())[0]
    assert (b.custom_mode, b.base_mode) == (4, 1 | 8 | 16 | 64)
    h.command(400, 1)
    assert hb(h.take())[0].base_mode == 1 | 8 | 16 | 64 | 128


def test_heartbeat_rate_is_1hz(world):
    h = harness(world, "px4")
    h.advance(3.0, step=0.05)
    assert len(hb(h.take())) in (3, 4)


# -------------------------------------------------------------------------------- commands


@pytest.mark.parametrize("flavour", ["px4", "ardupilot"])
def test_every_command_gets_an_ack_with_its_id(world, flavour):
    h = harness(world, flavour)
    cases = [
        (512, (242,), 0, "HOME_POSITION"),
        (512, (148,), 0, "AUTOPILOT_VERSION"),
        (410, (), 0, "HOME_POSITION"),
        (520, (1,), 0, "AUTOPILOT_VERSION"),
        (511, (33, 100000), 0, None),
        (510, (33,), 0, "MESSAGE_INTERVAL"),
        (31000, (), 3, None),  # unknown: MAV_RESULT_UNSUPPORTED
        (512, (9999,), 3, None),
        (400, (1,), 0, None),
        (400, (0,), 0, None),
    ]
    for cmd, params, result, follow in cases:
        h.command(cmd, *params)
        msgs = h.take()
        acks = Harness.of(msgs, "COMMAND_ACK")
        assert len(acks) == 1, (cmd, Harness.types(msgs))
        a = acks[0]
        assert (a.command, a.result, a.target_system, a.target_component) == (cmd, result, 255, 190)
        if follow:
            assert follow in Harness.types(msgs)
    h.command(512, 148)
    v = Harness.of(h.take(), "AUTOPILOT_VERSION")[0]
    assert v.capabilities & 0x2000  # MAVLink 2
    assert v.flight_sw_version == h.ap.flavour.flight_sw_version


def test_commands_for_other_systems_are_ignored(world):
    h = harness(world, "px4")
    h.send(h.mav.command_long_encode(7, 1, 400, 0, 1, 0, 0, 0, 0, 0, 0))
    assert Harness.of(h.take(), "COMMAND_ACK") == [] and not h.ap.armed
    h.send(h.mav.command_long_encode(0, 0, 400, 0, 1, 0, 0, 0, 0, 0, 0))  # broadcast: ours
    assert Harness.of(h.take(), "COMMAND_ACK")[0].result == 0 and h.ap.armed


def test_command_int_is_handled_like_command_long(world):
    h = harness(world, "ardupilot")
    h.send(h.mav.command_int_encode(1, 1, 0, 176, 0, 0, 1, 4, 0, 0, 0, 0, 0.0))
    a = Harness.of(h.take(), "COMMAND_ACK")[0]
    assert (a.command, a.result, h.ap.mode) == (176, 0, "GUIDED")


def test_ardupilot_takeoff_only_in_guided_armed_on_ground(world):
    h = harness(world, "ardupilot")

    def takeoff() -> int:
        h.command(22, 0, 0, 0, 0, 0, 0, 12.0)
        return Harness.of(h.take(), "COMMAND_ACK")[0].result

    assert takeoff() == 4  # STABILIZE
    h.command(176, 1, 4)
    h.take()
    assert takeoff() == 4  # disarmed
    h.command(400, 1)
    h.take()
    assert takeoff() == 0
    assert h.ap.alt == 12.0 and h.ap.landed == 2  # instant climb, MAV_LANDED_STATE_IN_AIR
    assert takeoff() == 4  # already flying


def test_ardupilot_legacy_set_mode_acked_with_message_id(world):
    h = harness(world, "ardupilot")
    h.send(h.mav.set_mode_encode(1, 1, 4))
    a = Harness.of(h.take(), "COMMAND_ACK")[0]
    assert (a.command, a.result, h.ap.mode) == (11, 0, "GUIDED")
    h.send(h.mav.set_mode_encode(1, 1, 3))  # AUTO without a mission: refused
    assert Harness.of(h.take(), "COMMAND_ACK")[0].result == 4 and h.ap.mode == "GUIDED"


def test_px4_modes_and_takeoff(world):
    h = harness(world, "px4")
    h.command(176, 1, 4, 6)  # AUTO.LAND
    assert h.ap.mode == "LAND"
    h.command(176, 1, 4, 3)  # hold
    assert h.ap.mode == "HOLD"
    h.take()
    h.command(22, 0, 0, 0, 0, math.nan, math.nan, math.nan)
    assert Harness.of(h.take(), "COMMAND_ACK")[0].result == 1  # disarmed: rejected
    h.command(400, 1)
    h.command(22, 0, 0, 0, 0, math.nan, math.nan, 400.0 + 7.0)  # param7 is AMSL on PX4
    msgs = h.take()
    assert Harness.of(msgs, "COMMAND_ACK")[-1].result == 0
    assert h.ap.alt == pytest.approx(7.0) and h.ap.mode == "HOLD"  # TAKEOFF, then hold
    assert hb(msgs)[-1].custom_mode == PX4_HOLD
    h.command(22, 0, 0, 0, 0, math.nan, math.nan, math.nan)  # NaN: MIS_TAKEOFF_ALT


def test_disarm_in_the_air_needs_force(world):
    h = harness(world, "ardupilot")
    fly_up(h)
    h.command(400, 0)
    assert Harness.of(h.take(), "COMMAND_ACK")[0].result == 4 and h.ap.armed
    h.command(400, 0, 21196)
    assert Harness.of(h.take(), "COMMAND_ACK")[0].result == 0 and not h.ap.armed


@pytest.mark.parametrize("flavour", ["px4", "ardupilot"])
def test_land_and_rtl(world, flavour):
    h = harness(world, flavour)
    fly_up(h)
    goto(h, 0, 2)
    h.command(20)  # RTL: home, land, disarm
    msgs = h.take()
    assert Harness.of(msgs, "COMMAND_ACK")[0].result == 0
    assert h.ap.cell() == (0, 0) and h.ap.alt == 0 and not h.ap.armed
    assert Harness.of(msgs, "EXTENDED_SYS_STATE")[-1].landed_state == 1
    fly_up(h)
    goto(h, 0, 1)
    h.command(21)
    h.take()
    assert h.ap.cell() == (0, 1) and h.ap.alt == 0 and not h.ap.armed and h.ap.mode == "LAND"


# -------------------------------------------------------------------------------- setpoints


@pytest.mark.parametrize("flavour", ["px4", "ardupilot"])
def test_arrival_messages_in_documented_order(world, flavour):
    h = harness(world, flavour)
    fly_up(h)
    msgs = goto(h, 0, 1)
    assert Harness.types(msgs) == ["DISTANCE_SENSOR"] * 4 + [
        "OBSTACLE_DISTANCE",
        "LOCAL_POSITION_NED",
        "GLOBAL_POSITION_INT",
    ]
    ds = msgs[:4]
    assert [(d.id, d.orientation) for d in ds] == [(0, 0), (1, 2), (2, 4), (3, 6)]
    assert all(d.max_distance == 150 * CELL for d in ds)
    # at (0, 1): the right neighbour (1, 1) is an obstacle, its face half a cell away
    assert [d.current_distance for d in ds] == [1500, 500, 1500, 1500]
    od = msgs[4]
    assert (od.frame, od.increment, od.angle_offset) == (12, 5, 0)
    assert od.distances[18] == 500 and od.distances[0] == 1501 and od.distances[1] == 65535
    lp, gp = msgs[5], msgs[6]
    assert (lp.x, lp.y, lp.z) == (pytest.approx(10.0), pytest.approx(0.0), pytest.approx(-10))
    lat, lon = world[1].cell_to_global(0, 1)
    assert (gp.lat, gp.lon) == (round(lat * 1e7), round(lon * 1e7))
    assert (gp.relative_alt, gp.alt) == (10000, 410000)


def test_patient_detected_at_arrival_and_at_2hz(world):
    h = harness(world, "ardupilot")
    fly_up(h)
    msgs = goto(h, 4, 3)  # seven cells: moves cell by cell, an arrival at each
    assert h.ap.counters.setpoints_accepted == 1 and h.ap.counters.moves == 7
    assert Harness.types(msgs).count("GLOBAL_POSITION_INT") == 7
    last = msgs[-8:]
    assert Harness.types(last) == ["DISTANCE_SENSOR"] * 4 + [
        "OBSTACLE_DISTANCE",
        "NAMED_VALUE_INT",
        "LOCAL_POSITION_NED",
        "GLOBAL_POSITION_INT",
    ]
    nvi = last[5]
    assert (nvi.name, nvi.value, nvi.get_srcSystem(), nvi.get_srcComponent()) == (
        "PATIENT",
        0,
        1,
        191,
    )
    h.advance(1.2, step=0.05)
    assert len(Harness.of(h.take(), "NAMED_VALUE_INT")) == 2  # 2 Hz while it stays


def test_obstacle_and_edge_refusal(world):
    h = harness(world, "ardupilot")
    fly_up(h)
    goto(h, 0, 1)
    msgs = goto(h, 1, 1)  # an obstacle
    st = Harness.of(msgs, "STATUSTEXT")
    assert len(st) == 1 and st[0].text == "target blocked" and st[0].severity == 4
    assert (
        Harness.types(msgs)[0] == "STATUSTEXT" and Harness.types(msgs)[-1] == "GLOBAL_POSITION_INT"
    )
    lp = Harness.of(msgs, "LOCAL_POSITION_NED")[0]
    assert (lp.x, lp.y) == (10.0, 0.0) and h.ap.cell() == (0, 1)
    assert h.ap.counters.bumps == 1
    msgs = goto(h, 1, 1)  # the stream repeating the refused target: no second bump
    assert Harness.of(msgs, "STATUSTEXT") == [] and h.ap.counters.bumps == 1
    msgs = goto(h, -1, 1)  # off the grid
    assert "target blocked" in Harness.of(msgs, "STATUSTEXT")[0].text and h.ap.cell() == (0, 1)
    assert h.ap.counters.bumps == 2


def test_multi_cell_target_stops_before_obstacle(world):
    h = harness(world, "ardupilot")
    fly_up(h)
    goto(h, 4, 2)
    moves = h.ap.counters.moves
    msgs = goto(h, 0, 2)  # west along y = 2: (3, 2) free, (2, 2) blocked
    assert h.ap.cell() == (3, 2) and h.ap.counters.moves == moves + 1
    assert len(Harness.of(msgs, "STATUSTEXT")) == 1


def test_repeat_of_current_cell_resends_senses_without_detector(world):
    h = harness(world, "px4")
    fly_up(h)
    goto(h, 4, 3)
    h.advance(0.2)  # (before the 2 Hz detector repeat)
    h.take()
    msgs = goto(h, 4, 3)
    assert Harness.types(msgs) == ["DISTANCE_SENSOR"] * 4 + [
        "OBSTACLE_DISTANCE",
        "LOCAL_POSITION_NED",
        "GLOBAL_POSITION_INT",
    ]
    assert h.ap.counters.keepalives >= 1 and h.ap.counters.setpoints_accepted == 1


@pytest.mark.parametrize("flavour", ["px4", "ardupilot"])
def test_setpoints_ignored_outside_the_setpoint_mode(world, flavour):
    h = harness(world, flavour)
    h.command(400, 1)
    h.take()
    assert goto(h, 0, 1) == [] and h.ap.cell() == (0, 0)
    assert h.ap.counters.setpoints_ignored == 1


def test_ardupilot_guided_ignores_targets_on_the_ground(world):
    h = harness(world, "ardupilot")
    h.command(176, 1, 4)
    h.command(400, 1)
    h.take()
    assert goto(h, 0, 1) == [] and h.ap.cell() == (0, 0) and h.ap.alt == 0


def test_ardupilot_global_int_setpoint(world):
    m, geo = world
    h = harness(world, "ardupilot")
    fly_up(h)
    lat, lon = geo.cell_to_global(1, 0)
    h.send(
        h.mav.set_position_target_global_int_encode(
            0, 1, 1, 6, 0xDF8, round(lat * 1e7), round(lon * 1e7), 10.0, 0, 0, 0, 0, 0, 0, 0, 0
        )
    )
    h.take()
    assert h.ap.cell() == (1, 0)
    h.advance(0.2)
    tg = Harness.of(h.take(), "POSITION_TARGET_GLOBAL_INT")
    assert tg and tg[-1].lat_int == round(lat * 1e7)


def test_position_target_echo_in_guided(world):
    h = harness(world, "ardupilot")
    fly_up(h)
    goto(h, 0, 1)
    h.advance(0.2)
    t = Harness.of(h.take(), "POSITION_TARGET_LOCAL_NED")
    assert t and (t[-1].x, t[-1].y, t[-1].z) == (10.0, 0.0, -10.0)


# -------------------------------------------------------------------------------- PX4 offboard


def test_px4_offboard_refused_without_a_stream(world):
    h = harness(world, "px4")
    h.command(400, 1)
    h.command(176, 1, 6)
    a = Harness.of(h.take(), "COMMAND_ACK")[-1]
    assert (a.command, a.result, h.ap.mode) == (176, 1, "HOLD")  # TEMPORARILY_REJECTED
    h.setpoint(0, 0, -10)
    h.advance(0.6)  # a stale setpoint is no stream (COM_OF_LOSS_T 0.5 s)
    h.command(176, 1, 6)
    assert Harness.of(h.take(), "COMMAND_ACK")[-1].result == 1
    h.setpoint(0, 0, -10)  # a fresh one is enough, as on PX4 (MAVSDK sets one, then starts)
    h.command(176, 1, 6)
    msgs = h.take()
    assert Harness.of(msgs, "COMMAND_ACK")[-1].result == 0 and h.ap.mode == "OFFBOARD"
    assert hb(msgs)[-1].custom_mode == PX4_OFFBOARD


def test_px4_offboard_loss_failsafe_holds(world):
    h = harness(world, "px4")
    fly_up(h)
    for _ in range(10):  # a 10 Hz stream keeps OFFBOARD
        goto(h, 0, 1)
        h.advance(0.1)
    assert h.ap.mode == "OFFBOARD" and h.ap.counters.failsafes == 0
    h.advance(0.35)
    assert h.ap.mode == "OFFBOARD"
    h.advance(0.2)  # > COM_OF_LOSS_T (0.5 s) since the last setpoint
    msgs = h.take()
    assert h.ap.mode == "HOLD" and h.ap.counters.failsafes == 1
    assert hb(msgs)[-1].custom_mode == PX4_HOLD
    assert any("Failsafe" in s.text for s in Harness.of(msgs, "STATUSTEXT"))
    assert h.ap.cell() == (0, 1) and h.ap.alt == 10.0  # holds where it was


def test_ardupilot_guided_target_never_times_out(world):
    h = harness(world, "ardupilot")
    fly_up(h)
    goto(h, 0, 1)
    h.advance(10.0, step=0.1)
    assert h.ap.mode == "GUIDED" and h.ap.cell() == (0, 1) and h.ap.counters.failsafes == 0


# -------------------------------------------------------------------------------- streams, params


def test_telemetry_streams_and_health(world):
    h = harness(world, "px4", telemetry_hz=10.0)
    h.advance(1.0, step=0.01)
    msgs = h.take()
    n = len(Harness.of(msgs, "GLOBAL_POSITION_INT"))
    assert 9 <= n <= 12
    for name in (
        "SYS_STATUS",
        "BATTERY_STATUS",
        "EXTENDED_SYS_STATE",
        "GPS_RAW_INT",
        "HOME_POSITION",
        "ATTITUDE",
        "LOCAL_POSITION_NED",
        "VFR_HUD",
    ):
        assert Harness.of(msgs, name), name
    ss = Harness.of(msgs, "SYS_STATUS")[0]
    for bit in (0x1, 0x2, 0x4, 0x20, 0x100000, 0x10000000):  # gyro accel mag GPS fence prearm
        assert ss.onboard_control_sensors_present & bit
        assert ss.onboard_control_sensors_enabled & bit
        assert ss.onboard_control_sensors_health & bit
    assert Harness.of(msgs, "GPS_RAW_INT")[0].fix_type == 3
    assert Harness.of(msgs, "EXTENDED_SYS_STATE")[0].landed_state == 1


def test_attitude_yaw_is_the_mission_heading():
    m = parse_map(PICTURE)
    geo = GeoFrame(47.0, 8.0, 400.0, CELL, m.width, m.height, heading_deg=30.0)
    h = Harness(m, geo, flavour="ardupilot")
    h.advance(0.2)
    att = Harness.of(h.take(), "ATTITUDE")[0]
    assert att.yaw == pytest.approx(math.radians(30.0), abs=1e-6)
    fly_up(h)
    n, e, _ = geo.cell_to_ned(0, 1, 10.0)
    h.setpoint(n, e, -10.0)  # forward is grid +y along the heading
    assert h.ap.cell() == (0, 1)


def test_message_interval_and_data_stream(world):
    h = harness(world, "ardupilot")
    h.command(511, 33, 500000)  # GLOBAL_POSITION_INT at 2 Hz
    h.advance(2.0, step=0.01)
    assert 3 <= len(Harness.of(h.take(), "GLOBAL_POSITION_INT")) <= 5
    h.send(h.mav.request_data_stream_encode(1, 1, 6, 0, 0))  # POSITION off
    h.advance(1.0, step=0.05)
    assert Harness.of(h.take(), "GLOBAL_POSITION_INT") == []
    h.command(511, 33, -1)
    h.send(h.mav.request_data_stream_encode(1, 1, 6, 4, 1))  # on at 4 Hz
    h.advance(1.0, step=0.01)
    assert 3 <= len(Harness.of(h.take(), "GLOBAL_POSITION_INT")) <= 5


@pytest.mark.parametrize("flavour", ["px4", "ardupilot"])
def test_parameters(world, flavour):
    h = harness(world, flavour)
    h.send(h.mav.param_request_list_encode(1, 1))
    vals = Harness.of(h.take(), "PARAM_VALUE")
    assert len(vals) == vals[0].param_count >= 8
    assert sorted(v.param_index for v in vals) == list(range(len(vals)))
    assert all(d == ("127.0.0.1", 40000) for d in h.dests)  # to the requester only
    sysid_name = "MAV_SYS_ID" if flavour == "px4" else "SYSID_THISMAV"
    v = {x.param_id: x for x in vals}[sysid_name]
    assert v.param_type == 6
    if flavour == "px4":  # PX4 sends int32 parameters byte-wise
        assert struct.unpack("<i", struct.pack("<f", v.param_value))[0] == 1
    else:  # ArduPilot casts
        assert v.param_value == 1.0
    h.send(h.mav.param_request_read_encode(1, 1, sysid_name.encode(), -1))
    assert Harness.of(h.take(), "PARAM_VALUE")[0].param_id == sysid_name
    name = "COM_OF_LOSS_T" if flavour == "px4" else "WPNAV_SPEED"
    h.send(h.mav.param_set_encode(1, 1, name.encode(), 1.5, 9))
    v = Harness.of(h.take(), "PARAM_VALUE")[0]
    assert (v.param_id, v.param_value) == (name, 1.5)


def test_mission_list_and_timesync(world):
    h = harness(world, "ardupilot")
    h.send(h.mav.mission_request_list_encode(1, 1))
    assert Harness.of(h.take(), "MISSION_COUNT")[0].count == 0
    h.send(h.mav.timesync_encode(0, 12345))
    ts = Harness.of(h.take(), "TIMESYNC")[0]
    assert ts.ts1 == 12345 and ts.tc1 > 0


# -------------------------------------------------------------------------------- dynamics


DYNAMIC = """
..........
.#..#..#..
..........
...#..#...
S.........
"""


def test_dynamic_obstacles_move_by_the_kernel_once_per_accepted_setpoint():
    m = parse_map(DYNAMIC, dynamic=True, move_prob=0.5)
    geo = GeoFrame(47.0, 8.0, 400.0, CELL, m.width, m.height)

    def run(seed: int) -> tuple[Harness, np.ndarray]:
        h = Harness(m, geo, flavour="ardupilot", seed=seed)
        fly_up(h)
        for i in range(30):
            goto(h, 0, (i + 1) % 2)  # (0,0) <-> (0,1)
            goto(h, 0, (i + 1) % 2)  # a repeat: not a new setpoint, nothing moves
        return h, h.ap.obst.copy()

    h, obst = run(seed=5)
    assert h.ap.counters.setpoints_accepted == 30 and h.ap.counters.obstacle_updates == 30
    assert not np.array_equal(obst, m.obstacles) and obst.sum() == m.obstacles.sum()
    # the same transition model, step for step: sim.kernels.move_obstacles on spawn(seed, 3, 0)
    w = world_arrays(m)
    rng = spawn(5, 3, 0)
    for i in range(30):
        move_obstacles(
            w["obst"],
            w["dyn_pos"],
            w["no_go"],
            (i + 1) % 2 * m.width,
            m.move_prob,
            m.width,
            m.height,
            rng,
        )
    assert np.array_equal(w["obst"], obst)
    assert np.array_equal(run(seed=5)[1], obst)  # seeded: reproducible
    assert not np.array_equal(run(seed=6)[1], obst)
    assert not obst[h.ap.s]  # never onto the drone
    # the senses follow the moved obstacles
    d4, _ = h.ap._senses()
    x, y = h.ap.cell()
    up_blocked = y + 1 < m.height and obst[(y + 1) * m.width + x]
    assert (d4[0] < 100 * CELL) == bool(up_blocked)


# -------------------------------------------------------------------------------- real time


def test_real_time_motion_at_speed(world):
    h = harness(world, "ardupilot", instant=False, speed_mps=10.0, climb_mps=5.0)
    h.command(176, 1, 4)
    h.command(400, 1)
    h.command(22, 0, 0, 0, 0, 0, 0, 10.0)
    h.advance(1.0)
    assert 4.0 <= h.ap.alt <= 6.0 and h.ap.landed == 3  # climbing (MAV_LANDED_STATE_TAKEOFF)
    h.advance(1.2)
    assert h.ap.alt == 10.0 and h.ap.landed == 2
    h.take()
    h.setpoint(20.0, 0.0, -10.0)  # two cells north: 2 s at 10 m/s
    h.advance(0.5)
    assert 4.0 <= h.ap.n <= 6.0 and h.ap.cell() == (0, 0)
    h.advance(0.6)
    assert h.ap.cell() == (0, 1)
    h.advance(1.0)
    assert h.ap.cell() == (0, 2) and h.ap.n == 20.0
    msgs = h.take()
    assert h.ap.counters.arrivals == 2 and len(Harness.of(msgs, "OBSTACLE_DISTANCE")) >= 2
    h.command(20)  # RTL: climbs to RTL_ALT (15 m), flies home, lands, disarms
    h.advance(12.0, step=0.02)
    assert h.ap.cell() == (0, 0) and h.ap.alt == 0.0 and not h.ap.armed


def test_ardupilot_guided_mode_waypoint(world):
    m, geo = world
    h = harness(world, "ardupilot")
    fly_up(h)
    lat, lon = geo.cell_to_global(0, 2)
    h.send(
        h.mav.mission_item_int_encode(
            1, 1, 0, 6, 16, 2, 1, 0, 0, 0, 0, round(lat * 1e7), round(lon * 1e7), 10.0
        )
    )
    msgs = h.take()
    assert Harness.of(msgs, "MISSION_ACK")[0].type == 0 and h.ap.cell() == (0, 2)
    h.send(h.mav.mission_item_int_encode(1, 1, 0, 6, 16, 0, 1, 0, 0, 0, 0, 0, 0, 10.0))
    assert Harness.of(h.take(), "MISSION_ACK")[0].type == 3  # no missions on the mock
