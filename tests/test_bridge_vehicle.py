"""Vehicle logic against a tiny in-process fake autopilot (the real mock is sim/sitl; see
test_bridge_mock.py): bring-up per flavour, steps, bumps without traffic, refusals, detections,
retries, the PX4 stream and its watchdog, finish, counters and the .tlog."""

import contextlib
import dataclasses
import math
import socket
import threading
import time

import pytest

from bridge import (
    BridgeError,
    BridgeSettings,
    GeoFrame,
    LinkLost,
    ModeChanged,
    SafetyLimits,
    connect_vehicle,
    read_tlog,
)
from bridge.mavlink import mavlink

CELL = 10.0
GEO = GeoFrame(45.0, 7.0, 100.0, CELL, 6, 5)
PX4_OFFBOARD = 6 << 16
PX4_RTL = (4 << 16) | (5 << 24)


class _Null:
    def write(self, b):
        pass


class FakeAutopilot(threading.Thread):
    """Instant grid vehicle: follows setpoints in its setpoint mode, refuses obstacles with
    STATUSTEXT "target blocked", reports senses, then detection and position in one datagram
    at arrival (INTERFACES.md)."""

    def __init__(
        self,
        port,
        flavour,
        obstacles=(),
        patients=None,
        drop_setpoints=0,
        local_origin=(0.0, 0.0),
        start=(0, 0),
    ):
        super().__init__(daemon=True)
        self.port, self.flavour = port, flavour
        self.obstacles = set(obstacles)
        self.patients = patients or {}
        self.drop_setpoints = drop_setpoints
        self.mav = mavlink.MAVLink(_Null(), srcSystem=1, srcComponent=1)
        self.det = mavlink.MAVLink(_Null(), srcSystem=1, srcComponent=191)
        self.parser = mavlink.MAVLink(None)
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.sock.settimeout(0.05)
        self.armed = False
        self.mode = 0 if flavour == "ardupilot" else (4 << 16) | (3 << 24)
        # pos is in the mission frame; the vehicle's local frame starts at local_origin
        self.origin = local_origin
        self.pos = [start[1] * CELL, start[0] * CELL, 0.0]
        self.stop_evt = threading.Event()
        self.setpoints = 0
        self.setpoint_cells = []  # the cell each setpoint asked for, in arrival order
        self.commands = []
        self.detect_on_arrival = True
        self.repeat_on_setpoint = False  # the detector's repeat crosses each new setpoint
        self.t0 = time.monotonic()
        self.moves = 0
        self.stamp = False  # time_boot_ms on positions and senses, as real autopilots do
        self.stale_after_arrival = 0  # old-cell senses overtaken on the link: after arrival
        self.stale_instead_of_senses = 0  # arrival senses lost, old-cell ones come instead
        self.lose_takeoff_acks = 0  # NAV_TAKEOFF accepted but its ACK lost
        self.in_air_refusals = 0  # take-offs refused because already flying (ArduPilot)

    def boot_ms(self):
        # a move takes time on a real vehicle: 100 ms of clock per cell (the fake is instant)
        t = (time.monotonic() - self.t0) * 1000 + 100 * self.moves
        return int(t) + 1 if self.stamp else 0

    def pilot_mode(self, mode):
        """A pilot flips the RC mode switch (or a second ground station sets a mode)."""
        self.mode = mode
        self.heartbeat()

    def send(self, msg, mav=None):
        mav = mav or self.mav
        self.sock.sendto(msg.pack(mav), ("127.0.0.1", self.port))

    def heartbeat(self):
        ap = 12 if self.flavour == "px4" else 3
        self.send(self.mav.heartbeat_encode(2, ap, 1 | (128 if self.armed else 0), self.mode, 4))

    def position(self):
        x, y = self.pos[0] - self.origin[0], self.pos[1] - self.origin[1]
        self.send(self.mav.local_position_ned_encode(self.boot_ms(), x, y, self.pos[2], 0, 0, 0))

    def home(self):
        lat, lon, _ = GEO.ned_to_global(self.origin[0] + 3.0, self.origin[1] + 4.0)
        self.send(
            self.mav.home_position_encode(
                int(round(lat * 1e7)),
                int(round(lon * 1e7)),
                0,
                3.0,
                4.0,
                0.0,
                [1, 0, 0, 0],
                0,
                0,
                0,
            )
        )

    def sense_msgs(self, ms=None):
        x, y = GEO.ned_to_cell(self.pos[0], self.pos[1])
        ms = self.boot_ms() if ms is None else ms
        dirs = ((0, (0, 1)), (2, (1, 0)), (4, (0, -1)), (6, (-1, 0)))
        out = []
        for sid, (orient, (dx, dy)) in enumerate(dirs):
            c = (x + dx, y + dy)
            blocked = c in self.obstacles or not GEO.in_grid(*c)
            d = int(50 * CELL) if blocked else int(150 * CELL)
            out.append(
                self.mav.distance_sensor_encode(ms, 10, int(150 * CELL), d, 0, sid, orient, 0)
            )
        return out

    def senses(self):
        for m in self.sense_msgs():
            self.send(m)

    def detect(self):
        # a real detector (its own component, its own packets) reports once above the patient
        pid = self.patients.get(GEO.ned_to_cell(self.pos[0], self.pos[1]))
        if pid is not None:
            self.send(self.det.named_value_int_encode(0, b"PATIENT", pid), self.det)

    def arrival_bundle(self):
        # like the mock: the detection and then the new position in one datagram, so the
        # bridge has both before it counts the step as arrived (separate datagrams would race)
        data = b""
        pid = self.patients.get(GEO.ned_to_cell(self.pos[0], self.pos[1]))
        if self.detect_on_arrival and pid is not None:
            data += self.det.named_value_int_encode(0, b"PATIENT", pid).pack(self.det)
        x, y = self.pos[0] - self.origin[0], self.pos[1] - self.origin[1]
        pos = self.mav.local_position_ned_encode(self.boot_ms(), x, y, self.pos[2], 0, 0, 0)
        data += pos.pack(self.mav)
        self.sock.sendto(data, ("127.0.0.1", self.port))

    def ack(self, cmd, result=0):
        self.send(self.mav.command_ack_encode(cmd, result, 0, 0, 255, 190))

    def on(self, m):
        t = m.get_type()
        if t == "COMMAND_LONG":
            self.commands.append(m.command)
            if m.command == 176:  # DO_SET_MODE
                self.mode = (
                    int(m.param2)
                    if self.flavour == "ardupilot"
                    else (int(m.param2) << 16) | (int(m.param3) << 24)
                )
                self.ack(176)
            elif m.command == 400:
                self.armed = m.param1 == 1
                self.ack(400)
            elif m.command == 22:
                ok = self.flavour == "ardupilot" and self.mode == 4 and self.armed
                if ok and self.pos[2] < -1.0:
                    self.in_air_refusals += 1
                    self.ack(22, 4)  # FAILED: ArduPilot takes off only from the ground
                elif ok:
                    if self.lose_takeoff_acks > 0:
                        self.lose_takeoff_acks -= 1  # accepted, climbing, the ACK is lost
                    else:
                        self.ack(22, 0)
                    self.pos[2] = -m.param7
                    self.position()
                else:
                    self.ack(22, 2)
            elif m.command == 512 and int(m.param1) == 242:
                self.ack(512)
                self.home()
            else:
                self.ack(m.command, 3)
            self.heartbeat()
        elif t == "SET_POSITION_TARGET_LOCAL_NED":
            self.setpoints += 1
            self.setpoint_cells.append(GEO.ned_to_cell(m.x + self.origin[0], m.y + self.origin[1]))
            following = (
                (self.mode == 4) if self.flavour == "ardupilot" else (self.mode == PX4_OFFBOARD)
            )
            if not following:
                return
            if self.drop_setpoints > 0:
                self.drop_setpoints -= 1
                return
            mx, my = m.x + self.origin[0], m.y + self.origin[1]
            c = GEO.ned_to_cell(mx, my)
            if c in self.obstacles or not GEO.in_grid(*c):
                self.send(self.mav.statustext_encode(4, b"target blocked"))
                self.position()
                return
            if self.flavour == "px4" and not self.armed:
                return
            new_cell = c != GEO.ned_to_cell(self.pos[0], self.pos[1])
            if self.repeat_on_setpoint and new_cell:
                self.detect()  # still about the cell being left
            # what the sensors said at the cell being left, made before the move
            old = self.sense_msgs()
            self.moves += new_cell
            self.pos = [mx, my, m.z]
            if self.stale_instead_of_senses and new_cell:
                self.stale_instead_of_senses -= 1
                for s in old:  # the arrival's own senses are lost; the old ones arrive late
                    self.send(s)
            else:
                self.senses()
            self.arrival_bundle()
            if self.stale_after_arrival and new_cell:
                self.stale_after_arrival -= 1
                for s in old:  # overtaken on the link: they arrive after the arrival
                    self.send(s)

    def run(self):
        last_hb = 0.0
        self.heartbeat()
        while not self.stop_evt.is_set():
            if time.monotonic() - last_hb > 0.2:
                self.heartbeat()
                self.position()
                last_hb = time.monotonic()
            try:
                data = self.sock.recv(4096)
            except TimeoutError:
                continue
            except OSError:
                continue
            for m in self.parser.parse_buffer(data) or []:
                self.on(m)

    def stop(self):
        self.stop_evt.set()
        self.join()
        self.sock.close()


def free_port():
    s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    s.bind(("127.0.0.1", 0))
    p = s.getsockname()[1]
    s.close()
    return p


@contextlib.contextmanager
def fake_vehicle(flavour, *args, fake=None, **kw):
    """A FakeAutopilot and a Vehicle connected to it (``args``/``kw`` after the URL and GEO go to
    connect_vehicle, ``fake`` to the FakeAutopilot), both closed afterwards."""
    port = free_port()
    ap = FakeAutopilot(port, flavour, **(fake or {}))
    ap.start()
    try:
        kw.setdefault("heartbeat_timeout_s", 3.0)
        v = connect_vehicle(f"udpin:127.0.0.1:{port}", GEO, *args, **kw)
        try:
            yield v, ap
        finally:
            v.close()
    finally:
        ap.stop()


FAST = BridgeSettings(
    speed_mps=math.inf,
    arrival_base_s=0.3,
    max_retries=2,
    command_timeout_s=0.3,
    px4_prestream_s=0.2,
)


@pytest.fixture(params=["px4", "ardupilot"])
def flight(request, tmp_path):
    port = free_port()
    ap = FakeAutopilot(port, request.param, obstacles={(2, 1)}, patients={(1, 2): 5})
    ap.start()
    log = tmp_path / "f.tlog"
    v = connect_vehicle(
        f"udpin:127.0.0.1:{port}",
        GEO,
        SafetyLimits(max_alt_m=60.0),
        tlog=log,
        heartbeat_timeout_s=3.0,
        arm=True,
        settings=FAST,
        known_blocked={(0, 2)},
    )
    yield v, ap, log
    v.close()
    ap.stop()


def test_flight(flight):
    v, ap, log = flight
    assert v.flavour_name == ap.flavour
    v.prepare(20.0)
    assert v.armed and v.cell == (0, 0)
    assert v.mode == ("OFFBOARD" if ap.flavour == "px4" else "GUIDED")
    assert ap.pos[2] == pytest.approx(-20.0)
    # a free neighbour
    o = v.goto_cell(1, 0)
    assert o.moved and not o.blocked and o.cell == (1, 0) and o.sent and o.retries == 0
    assert o.neighbours_blocked == [False, True, False, False]  # (1,1) free, (1,-1) off grid
    # known blocked: a bump without traffic
    v.goto_cell(0, 0)
    out_before = v.link.msgs_out - v.keepalive.sent_setpoints
    o = v.goto_cell(0, 1)
    assert o.moved
    o = v.goto_cell(0, 2)
    assert o.blocked and not o.moved and not o.sent and o.reason == "known_blocked"
    assert o.cell == (0, 1)
    # sensed blocked at (1,1): (2,1) is an obstacle, seen by the right-hand sensor
    o = v.goto_cell(1, 1)
    assert o.moved and o.neighbours_blocked[3]
    o = v.goto_cell(2, 1)
    assert o.blocked and not o.sent and o.reason == "sensed_blocked"
    # a patient
    o = v.goto_cell(1, 2)
    assert o.moved and o.detections == [5]
    assert v.found == {5: (1, 2)}
    assert v.sense().detections == [5] and v.sense().cell == (1, 2)
    o = v.goto_cell(2, 2)
    assert o.detections == []
    # off the grid: gate, no traffic
    o = v.goto_cell(2, 5)
    assert o.reason == "off_grid" and not o.sent
    assert v.gate_refusals == {"known_blocked": 1, "sensed_blocked": 1, "off_grid": 1}
    assert v.link.msgs_out - v.keepalive.sent_setpoints >= out_before
    v.finish("rtl")
    assert v.mode == "RTL"
    c = v.counters
    assert c["msgs_in"] > 0 and c["setpoints"] >= 6 and c["retries"] == 0
    v.close()
    recs = list(read_tlog(log))
    kinds_out = {r.msg.get_type() for r in recs if r.direction == "out"}
    kinds_in = {r.msg.get_type() for r in recs if r.direction == "in"}
    assert {"HEARTBEAT", "COMMAND_LONG", "SET_POSITION_TARGET_LOCAL_NED"} <= kinds_out
    assert {
        "HEARTBEAT",
        "LOCAL_POSITION_NED",
        "DISTANCE_SENSOR",
        "NAMED_VALUE_INT",
        "COMMAND_ACK",
    } <= kinds_in
    sp = [r.msg for r in recs if r.msg.get_type() == "SET_POSITION_TARGET_LOCAL_NED"]
    assert {m.type_mask for m in sp} == {0x9F8 if ap.flavour == "px4" else 0xDF8}
    assert {m.coordinate_frame for m in sp} == {1}


def test_vehicle_refusal_is_a_bump(flight):
    v, ap, _ = flight
    v.prepare(20.0)
    ap.obstacles.add((0, 1))  # an obstacle the bridge has not sensed yet (it moved in)
    o = v.goto_cell(0, 1)
    assert o.blocked and not o.moved and o.sent and o.reason == "vehicle_refused"
    assert (0, 1) in v.sensed_blocked and v.vehicle_refusals == 1


def test_retry_on_lost_setpoint(flight):
    v, ap, _ = flight
    v.prepare(20.0)
    ap.drop_setpoints = 1
    t = time.monotonic()
    o = v.goto_cell(1, 0)
    took = time.monotonic() - t
    # PX4's 20 Hz stream, ArduPilot's keep-alive repeat (every 0.1 s here) re-send the target
    # long before the 0.3 s timeout
    assert o.moved and o.retries == 0 and took < FAST.arrival_base_s
    if ap.flavour == "ardupilot":
        assert v.counters["setpoint_keepalives"] >= 1


def test_retry_on_lost_setpoint_without_keepalives(tmp_path):
    s = dataclasses.replace(FAST, keepalive_s=0.0)
    with fake_vehicle("ardupilot", arm=True, settings=s) as (v, ap):
        v.prepare(20.0)
        ap.drop_setpoints = 1
        t = time.monotonic()
        o = v.goto_cell(1, 0)
        took = time.monotonic() - t
        assert o.moved and o.retries == 1 and v.retries == 1
        assert took >= FAST.arrival_base_s * 0.9 and v.counters["setpoint_keepalives"] == 0


def test_timeout_is_no_obstacle(flight):
    """Every setpoint lost (packet loss): the step did not happen, but the free target is not
    taken for an obstacle (only a refusal or a sensor says that)."""
    v, ap, _ = flight
    v.prepare(20.0)
    ap.drop_setpoints = 10**6
    o = v.goto_cell(1, 0)
    assert not o.moved and not o.blocked and o.reason == "no_progress" and o.sent
    assert (1, 0) not in v.sensed_blocked and not o.neighbours_blocked[3]
    ap.drop_setpoints = 0
    assert v.goto_cell(1, 0).moved  # and the gate lets the next try through


def test_link_lost_as_soon_as_the_heartbeat_is_stale(tmp_path):
    """A vehicle gone silent mid-step: LinkLost once the heartbeat is older than
    safety.link_timeout_s (floor 1.5 s), not after every arrival retry (here 3 x 2 s)."""
    s = dataclasses.replace(FAST, arrival_base_s=2.0, max_retries=3)
    limits = SafetyLimits(link_timeout_s=1.5)
    with fake_vehicle("ardupilot", limits, arm=True, settings=s) as (v, ap):
        v.prepare(20.0)
        ap.stop()  # the vehicle falls silent
        t = time.monotonic()
        with pytest.raises(LinkLost, match="no heartbeat"):
            v.goto_cell(1, 0)
        took = time.monotonic() - t
        assert took < 1.8, took  # heartbeat age 1.5 s at most, not 4 x 2 s of resends
        assert v.counters["link_lost_in_step"] == 1


def test_px4_stream_runs_before_offboard_and_watchdog(tmp_path):
    s = BridgeSettings(speed_mps=math.inf, arrival_base_s=0.3, watchdog_s=0.3, px4_prestream_s=0.3)
    with fake_vehicle("px4", tlog=tmp_path / "p.tlog", arm=True, settings=s) as (v, ap):
        v.prepare(15.0)
        v.goto_cell(1, 0)
        n0 = v.keepalive.sent_setpoints
        time.sleep(0.2)
        assert v.keepalive.sent_setpoints > n0  # streaming while the planner is healthy
        time.sleep(0.5)
        n1 = v.keepalive.sent_setpoints
        time.sleep(0.3)
        assert v.keepalive.sent_setpoints == n1  # planner silent: stream paused
        assert v.keepalive.paused_by_watchdog > 0
    recs = list(read_tlog(tmp_path / "p.tlog"))
    first_mode_cmd = next(
        i for i, r in enumerate(recs) if r.msg.get_type() == "COMMAND_LONG" and r.msg.command == 176
    )
    before = [
        r for r in recs[:first_mode_cmd] if r.msg.get_type() == "SET_POSITION_TARGET_LOCAL_NED"
    ]
    assert len(before) >= 5  # setpoints streamed before OFFBOARD was asked for


def test_ardupilot_takeoff_command(tmp_path):
    with fake_vehicle("ardupilot", arm=True, settings=FAST) as (v, ap):
        v.prepare(12.0)
        cmds = [c for c in ap.commands if c != 512]  # 512: REQUEST_MESSAGE HOME_POSITION
        assert cmds[:3] == [176, 400, 22]  # GUIDED, arm, NAV_TAKEOFF
        v.finish("land")
        assert v.mode == "LAND"


def test_refused_command_is_clear(tmp_path):
    with fake_vehicle("ardupilot", settings=FAST) as (v, ap):
        v.wait_position()
        with pytest.raises(BridgeError, match="refused MAV_CMD_NAV_TAKEOFF: DENIED"):
            v.command(22, 0, 0, 0, 0, 0, 0, 10.0)  # not armed, not GUIDED


@pytest.mark.parametrize("flavour", ["px4", "ardupilot"])
def test_local_frame_placed_by_home_position(flavour):
    # a real vehicle's local origin is where its EKF started: here 23 m north, 31 m east of
    # the mission origin, the vehicle standing in cell (3, 2)
    with fake_vehicle(
        flavour, fake=dict(local_origin=(23.0, 31.0), start=(3, 2)), arm=True, settings=FAST
    ) as (v, ap):
        v.prepare(10.0)
        assert v.local_offset == pytest.approx((23.0, 31.0), abs=0.02)
        assert v.local_offset_source == "HOME_POSITION"
        assert v.cell == (3, 2)
        o = v.goto_cell(4, 2)
        assert o.moved and o.cell == (4, 2)
        assert ap.pos[:2] == pytest.approx([20.0, 40.0], abs=0.05)  # mission frame, as asked


def test_ardupilot_hold_when_planner_stalls():
    s = BridgeSettings(speed_mps=math.inf, arrival_base_s=0.3, watchdog_s=0.3)
    with fake_vehicle("ardupilot", arm=True, settings=s) as (v, ap):
        v.prepare(15.0)
        v.goto_cell(1, 0)
        n0 = ap.setpoints
        time.sleep(0.8)  # the planner "stalls"
        assert v.keepalive.stalls == 1 and v.flavour.stall_holds == 1
        assert ap.setpoints == n0 + 1  # one hold at the current position, not a stream
        assert ap.pos[:2] == pytest.approx([0.0, 10.0])
        o = v.goto_cell(2, 0)  # the planner is back
        assert o.moved


def test_hostile_values_do_not_break_the_vehicle(flight):
    v, ap, _ = flight
    v.prepare(20.0)
    nan = float("nan")
    m = ap.mav
    ap.send(m.local_position_ned_encode(0, nan, nan, nan, 0, 0, 0))
    ap.send(m.attitude_encode(0, 0, 0, nan, 0, 0, 0))
    ap.send(m.home_position_encode(0, 0, 0, nan, nan, 0, [1, 0, 0, 0], 0, 0, 0))
    ap.send(m.obstacle_distance_encode(0, 0, [100] * 72, 5, 10, 1500, nan, nan, 12))
    ap.send(m.obstacle_distance_encode(0, 0, [100] * 72, 0, 10, 1500, 0.0, 0.0, 12))
    ap.send(m.distance_sensor_encode(0, 10, 1500, 100, 0, 9, 200, 0))  # unknown orientation
    ap.send(m.statustext_encode(4, bytes(range(1, 50))))
    ap.send(m.command_ack_encode(176, 0, 0, 0, 42, 1))  # for another GCS
    ap.send(ap.det.named_value_int_encode(0, b"PATIENT", -5), ap.det)
    time.sleep(0.1)
    v.sense()
    assert v.position_ned is not None and all(math.isfinite(c) for c in v.position_ned)
    assert v.local_offset == (0.0, 0.0) and v.found == {}
    o = v.goto_cell(1, 0)
    assert o.moved and o.cell == (1, 0)


def test_late_repeat_stays_with_the_cell_being_left(flight):
    """The detector's repeat for the cell being left arrives after the next setpoint went out
    (and the arrival's own detection was lost): it belongs where the vehicle reported itself,
    not to the target."""
    v, ap, _ = flight
    v.prepare(20.0)
    assert v.goto_cell(0, 1).moved
    ap.detect_on_arrival = False  # the arrival bundle's detection is lost
    o = v.goto_cell(1, 1)
    o = v.goto_cell(1, 2)  # the patient's cell: nothing heard yet
    assert o.moved and o.detections == []
    ap.detect_on_arrival, ap.repeat_on_setpoint = True, True
    o = v.goto_cell(2, 2)  # the repeat for (1, 2) arrives after this setpoint
    assert o.moved and o.detections == []
    assert v.found == {5: (1, 2)}
    assert v.sense().detections == [] and v.counters["detection_msgs"] >= 1


def test_detection_during_prepare_goes_to_the_reported_cell(flight):
    """After a link loss the vehicle may be elsewhere (an RTL, a hold a cell further): what
    the detector says while prepare() takes it back belongs to where it reports itself."""
    v, ap, _ = flight
    if ap.flavour == "px4":
        pytest.skip("the fake follows PX4's 20 Hz stream back to its target at once")
    v.prepare(20.0)
    assert v.goto_cell(0, 1).moved and v.cell == (0, 1)
    ap.pos = [2 * CELL, 1 * CELL, -20.0]  # it drifted to the patient's cell (1, 2)
    ap.position()
    ap.detect()
    v.wait_quietly(0.1)  # the flight's ride-out listens like this before it takes it back
    v.prepare(20.0)
    assert v.cell == (1, 2) and v.found == {5: (1, 2)}
    assert v.sense().detections == [5]


def test_restore_public_api(flight):
    v, ap, _ = flight
    v.prepare(20.0)
    v.restore(sensed_blocked=[(1, 1)], detections=[((1, 2), 5)])
    assert (1, 1) in v.sensed_blocked and v.found == {5: (1, 2)}
    o = v.goto_cell(1, 1)
    assert o.reason == "sensed_blocked" and not o.sent


def test_tlog_append(tmp_path):
    """A resumed flight continues its .tlog (connect_vehicle(tlog=path, tlog_append=True)),
    closed with the vehicle like any log it opened itself."""
    port = free_port()
    ap = FakeAutopilot(port, "ardupilot")
    ap.start()
    log = tmp_path / "a.tlog"
    counts = []
    try:
        for append in (False, True):
            v = connect_vehicle(
                f"udpin:127.0.0.1:{port}", GEO, tlog=log, tlog_append=append, heartbeat_timeout_s=3
            )
            v.wait_quietly(0.3)
            v.close()
            counts.append([r.timestamp_us for r in read_tlog(log)])
    finally:
        ap.stop()
    first, both = counts
    assert len(both) > len(first) > 0 and both[: len(first)] == first


# -- stale senses (task: senses dated by the vehicle's clock) -----------------------------------


@pytest.mark.parametrize("how", ["after_arrival", "instead_of_senses"])
def test_stale_sense_from_the_old_cell_does_not_block_a_free_neighbour(flight, how):
    """Under latency a DISTANCE_SENSOR made at the cell being left can reach the bridge after
    the setpoint (even after the arrival): by the vehicle's clock it is older than the arrival
    position, so it is no sense of the new cell. At (1, 1) the right-hand neighbour (2, 1) is an
    obstacle; at (1, 2) the right-hand neighbour (2, 2) is free."""
    v, ap, _ = flight
    ap.stamp = True
    v.prepare(20.0)
    assert v.goto_cell(0, 1).moved
    o = v.goto_cell(1, 1)
    assert o.moved and o.neighbours_blocked[3] and (2, 1) in v.sensed_blocked
    asked = v.sense_requests
    if how == "after_arrival":
        ap.stale_after_arrival = 1
    else:
        ap.stale_instead_of_senses = 1
    o = v.goto_cell(1, 2)
    v.wait_quietly(0.1)  # the late old-cell readings are in
    assert o.moved and o.cell == (1, 2)
    assert not o.neighbours_blocked[3] and (2, 2) not in v.sensed_blocked
    assert not v.sense().neighbours_blocked[3]
    if how == "instead_of_senses":
        # only stale readings came: the bridge asked again and waited for real ones
        assert v.sense_requests > asked
    else:
        assert v.proximity.reordered >= 1  # dropped: older than the reading held
    assert v.goto_cell(2, 2).moved  # the gate lets the free cell through


def test_unstamped_senses_keep_the_receive_time_rule(flight):
    """A vehicle that does not stamp (time_boot_ms 0): senses received after the setpoint
    count, as before."""
    v, ap, _ = flight
    v.prepare(20.0)
    assert v.goto_cell(0, 1).moved
    o = v.goto_cell(1, 1)
    assert o.neighbours_blocked[3] and v.proximity.boot_ms == [0, 0, 0, 0]


# -- ArduPilot: take-off ACK lost, the resend refused in the air ----------------------------------


def test_ardupilot_takeoff_ack_lost_and_resend_refused_while_climbing():
    with fake_vehicle("ardupilot", arm=True, settings=FAST) as (v, ap):
        ap.lose_takeoff_acks = 1
        v.prepare(12.0)  # no "autopilot refused MAV_CMD_NAV_TAKEOFF: FAILED"
        assert ap.in_air_refusals == 1 and v.flavour.takeoff_refusals_in_air == 1
        assert v.cell == (0, 0) and v.position_ned[2] == pytest.approx(-12.0)
        assert v.goto_cell(1, 0).moved


def test_ardupilot_takeoff_refused_on_the_ground_still_raises():
    with fake_vehicle("ardupilot", arm=True, settings=FAST) as (v, ap):
        v.prepare(12.0)
        ap.pos[2] = 0.0  # landed again, then a take-off the vehicle refuses on the ground
        ap.mode = 5
        ap.position()
        v.wait_quietly(0.1)
        v._forget_mode()
        with pytest.raises(BridgeError, match="refused MAV_CMD_NAV_TAKEOFF: DENIED"):
            v.flavour._takeoff(12.0, 0.0)


# -- the mode watch: a pilot (or a failsafe) takes over, the bridge never fights it ------------


def _pilot_mode(flavour):
    return (4 << 16) | (3 << 24) if flavour == "px4" else 5  # PX4 HOLD, ArduPilot LOITER


def _only_holds_since(ap: FakeAutopilot, n: int) -> None:
    """Since setpoint ``n``: ArduPilot got none; PX4 a live stream (it takes OFFBOARD back
    only with one) that asks for nothing but the cell the vehicle is in."""
    later = ap.setpoint_cells[n:]
    if ap.flavour == "ardupilot":
        assert later == []
    else:
        assert len(later) >= 3
        assert set(later) == {GEO.ned_to_cell(ap.pos[0], ap.pos[1])}


def test_mode_change_by_the_pilot_is_never_fought(flight):
    v, ap, _ = flight
    v.prepare(20.0)
    assert v.in_setpoint_mode and v.mode_left_by_vehicle is None
    assert v.goto_cell(1, 0).moved
    ap.pilot_mode(_pilot_mode(ap.flavour))  # the RC switch
    v.wait_quietly(0.1)
    assert not v.in_setpoint_mode
    want = "HOLD" if ap.flavour == "px4" else "LOITER"
    assert v.mode_left_by_vehicle == want
    n = ap.setpoints
    with pytest.raises(ModeChanged) as ei:
        v.goto_cell(2, 0)
    assert ei.value.mode == want
    time.sleep(0.3)  # neither the PX4 stream nor a stall hold re-commands the vehicle
    _only_holds_since(ap, n)
    assert v.counters["mode_changes_by_vehicle"] == 1
    # the operator hands control back: prepare() retakes the setpoint mode deliberately
    v.prepare(20.0)
    assert v.in_setpoint_mode and v.mode_left_by_vehicle is None
    o = v.goto_cell(2, 0)
    assert o.moved and o.cell == (2, 0)


def test_mode_change_during_a_step_ends_it(flight):
    """The pilot flips the switch while a step waits for its arrival: ModeChanged as soon as
    the heartbeat shows it, not a resend or a timeout."""
    v, ap, _ = flight
    v.prepare(20.0)
    ap.drop_setpoints = 10**6  # the step cannot arrive
    threading.Timer(0.1, ap.pilot_mode, args=(_pilot_mode(ap.flavour),)).start()
    t = time.monotonic()
    with pytest.raises(ModeChanged):
        v.goto_cell(1, 0)
    assert time.monotonic() - t < FAST.arrival_base_s
    assert v.retries == 0
    n = ap.setpoints
    time.sleep(0.3)
    _only_holds_since(ap, n)


def test_modes_the_bridge_sets_are_no_mode_change(flight):
    """finish() and the flight's link-loss action (a DO_SET_MODE sent through vehicle.send,
    as planner/flight/linkloss.py does) are the bridge's own: no ModeChanged, no latch."""
    v, ap, _ = flight
    v.prepare(20.0)
    hold = v.flavour.hold_mode
    p1, p2, p3 = v.flavour.set_mode_params(hold)
    v.send(
        v.link.mav.command_long_encode(
            v.target_system, v.target_component, 176, 0, p1, p2, p3, 0, 0, 0, 0
        )
    )
    v.wait_until(lambda: v.mode == hold, 2.0, "hold")
    assert v.mode_left_by_vehicle is None and not v.in_setpoint_mode
    v.prepare(20.0)  # the guard takes the vehicle back
    assert v.in_setpoint_mode and v.goto_cell(1, 0).moved
    v.finish("rtl")
    v.wait_quietly(0.1)
    assert v.mode == "RTL" and v.mode_left_by_vehicle is None
    assert v.counters["mode_changes_by_vehicle"] == 0
