"""End to end: the bridge flies the grid SITL mock (sim/sitl) over UDP loopback, both flavours."""

import math
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

from bridge import BridgeSettings, GeoFrame, SafetyLimits, connect_vehicle, read_tlog

pytest.importorskip("sim.sitl.server")
from sim.grid import GridMap  # noqa: E402
from sim.sitl.server import MockAutopilot  # noqa: E402

W, H, CELL = 6, 5, 10.0
MAVLOGDUMP = Path(sys.executable).parent / "mavlogdump.py"
GEO = GeoFrame(47.4, 8.5, 400.0, CELL, W, H)
FAST = BridgeSettings(
    speed_mps=math.inf, arrival_base_s=0.5, command_timeout_s=0.5, px4_prestream_s=0.3
)


def _map():
    obst = np.zeros(W * H, dtype=np.uint8)
    for x, y in [(2, 1), (0, 3), (4, 4)]:
        obst[y * W + x] = 1
    # start (1, 0); patient 0 at (1, 2)
    return GridMap(W, H, obst, starts=[0 * W + 1], patients=[2 * W + 1], name="bridge-e2e")


@pytest.fixture(params=["px4", "ardupilot"])
def mock(request):
    m = MockAutopilot(_map(), GEO, flavour=request.param, instant=True)
    m.start_in_thread()
    yield m, request.param
    m.stop()


def test_flight_against_mock(mock, tmp_path):
    m, flavour = mock
    log = tmp_path / "flight.tlog"
    v = connect_vehicle(
        m.url,
        GEO,
        SafetyLimits(max_alt_m=60.0),
        tlog=log,
        heartbeat_timeout_s=5.0,
        arm=True,
        settings=FAST,
        known_blocked={(0, 3)},
    )
    try:
        assert v.flavour_name == flavour
        v.prepare(20.0)
        assert v.armed and v.cell == (1, 0)
        assert v.mode == ("OFFBOARD" if flavour == "px4" else "GUIDED")
        assert v.position_ned[2] == pytest.approx(-20.0, abs=1.0)
        # (2,0) right of the start is free, (1,1) above too
        o = v.goto_cell(1, 1)
        assert o.moved and o.cell == (1, 1) and not o.blocked
        assert o.neighbours_blocked == [False, False, False, True]  # (2,1) is an obstacle
        # sensed-blocked neighbour: a bump without traffic
        sent = v.setpoints_sent
        o = v.goto_cell(2, 1)
        assert o.blocked and not o.moved and not o.sent and o.reason == "sensed_blocked"
        assert v.setpoints_sent == sent
        # the patient cell
        o = v.goto_cell(1, 2)
        assert o.moved and o.detections == [0]
        assert v.found == {0: (1, 2)}
        # known-blocked cell from the mission map: no traffic
        o = v.goto_cell(0, 2)
        assert o.moved
        o = v.goto_cell(0, 3)
        assert o.blocked and o.reason == "known_blocked" and not o.sent
        # the next cell: no detection carried over from the patient cell
        o = v.goto_cell(0, 1)
        assert o.moved and o.detections == []
        assert v.counters["retries"] == 0
        v.finish("rtl")
        assert v.mode == "RTL"
    finally:
        v.close()
    reader = read_tlog(log)
    recs = list(reader)
    assert reader.error is None
    assert any(r.direction == "out" and r.msg.get_type() == "COMMAND_LONG" for r in recs)
    assert any(r.direction == "in" and r.msg.get_type() == "NAMED_VALUE_INT" for r in recs)
    assert len(recs) == v.link.msgs_in + v.link.msgs_out  # every message, both directions
    if flavour == "px4" and MAVLOGDUMP.exists():
        out = subprocess.run(
            [
                sys.executable,
                str(MAVLOGDUMP),
                "--types",
                "SET_POSITION_TARGET_LOCAL_NED,NAMED_VALUE_INT",
                str(log),
            ],
            capture_output=True,
            text=True,
            timeout=60,
        )
        assert out.returncode == 0, out.stderr
        assert "PATIENT" in out.stdout and "type_mask : 2552" in out.stdout


def test_vehicle_refusal_against_mock(mock):
    # the bridge does not know (2,1) is blocked when it is not next to it... but the mock
    # sends senses at every arrival; with them ignored (fresh vehicle, no prepare senses)
    # a blocked target still ends as a bump through the mock's STATUSTEXT
    m, _ = mock
    v = connect_vehicle(m.url, GEO, heartbeat_timeout_s=5.0, arm=True, settings=FAST)
    try:
        v.prepare(15.0)
        v.sensed_blocked.clear()
        v.proximity.blocked[:] = [False] * 4
        o = v.goto_cell(2, 0)
        assert o.moved
        v.sensed_blocked.discard((2, 1))
        o = v.goto_cell(2, 1)
        assert o.blocked and o.sent and o.reason == "vehicle_refused" and o.cell == (2, 0)
        o = v.goto_cell(3, 0)
        assert o.moved and o.cell == (3, 0)
    finally:
        v.close()


def test_ardupilot_global_frame_against_mock():
    m = MockAutopilot(_map(), GEO, flavour="ardupilot", instant=True)
    m.start_in_thread()
    s = BridgeSettings(speed_mps=math.inf, arrival_base_s=0.5, setpoint_frame="global")
    v = connect_vehicle(m.url, GEO, heartbeat_timeout_s=5.0, arm=True, settings=s)
    try:
        v.prepare(20.0)
        assert v.cell == (1, 0)
        o = v.goto_cell(1, 1)
        assert o.moved and o.cell == (1, 1)
        o = v.goto_cell(1, 2)
        assert o.moved and o.detections == [0]
        assert m.counters.as_dict()["setpoints_accepted"] >= 2
    finally:
        v.close()
        m.stop()


@pytest.mark.parametrize("flavour", ["px4", "ardupilot"])
def test_real_time_mock(flavour):
    # the mock flies at 25 m/s between 10 m cells (0.4 s a cell) and climbs at 10 m/s
    m = MockAutopilot(_map(), GEO, flavour=flavour, instant=False, speed_mps=25.0, climb_mps=10.0)
    m.start_in_thread()
    # a moving vehicle is "arrived" inside the acceptance radius, before the cell centre where
    # the mock's detector and sensors report: the bridge waits for the centre (no dwell needed)
    s = BridgeSettings(speed_mps=25.0, arrival_base_s=0.5, climb_mps=10.0, px4_prestream_s=0.3)
    v = connect_vehicle(m.url, GEO, heartbeat_timeout_s=5.0, arm=True, settings=s)
    try:
        v.prepare(10.0)
        assert v.cell == (1, 0)
        o = v.goto_cell(1, 1)
        assert o.moved and o.retries == 0 and 0.3 < o.elapsed_s < 2.0
        assert o.neighbours_blocked == [False, False, False, True]  # (2, 1), not (1, 0)'s
        o = v.goto_cell(1, 2)
        assert o.moved and o.detections == [0]
        time.sleep(0.7)  # the detector repeats at 2 Hz while the vehicle stays
        o = v.goto_cell(0, 2)  # leaving the patient: its repeats stay with (1, 2)
        assert o.moved and o.detections == []
        assert v.found == {0: (1, 2)}
    finally:
        v.close()
        m.stop()


def _dropping_link(drop: dict):
    """A mock link that loses the next ``drop["n"]`` datagrams carrying DISTANCE_SENSOR (an
    arrival bundle: senses, detection and position together, as a radio loses them)."""
    from sim.sitl.codec import parse_frames
    from sim.sitl.server import Link

    class Dropping(Link):
        def send(self, data, addr, now):
            if drop["n"] > 0 and any(f.msgid == 132 for f in parse_frames(data)):
                drop["n"] -= 1
                drop["dropped"] += 1
                return
            super().send(data, addr, now)

    return Dropping


@pytest.mark.parametrize("flavour", ["px4", "ardupilot"])
def test_lost_arrival_bundle_recovers_fast(flavour):
    """A lost arrival bundle costs a repeat of the setpoint (the instant mock re-sends it), not
    an arrival timeout and a sense timeout (0.5 s each here)."""
    drop = {"n": 0, "dropped": 0}
    m = MockAutopilot(_map(), GEO, flavour=flavour, instant=True, link_factory=_dropping_link(drop))
    m.start_in_thread()
    v = connect_vehicle(m.url, GEO, heartbeat_timeout_s=5.0, arm=True, settings=FAST)
    try:
        v.prepare(20.0)
        drop["n"] = 1
        o = v.goto_cell(1, 1)
        assert drop["dropped"] == 1
        assert o.moved and o.retries == 0 and o.neighbours_blocked[3]  # (2, 1) seen blocked
        assert o.elapsed_s < 0.25, o.elapsed_s
        c = v.counters
        assert c["setpoint_keepalives"] + c["sense_requests"] + c["stream_setpoints"] >= 1
    finally:
        v.close()
        m.stop()


def test_signed_flight_counts_no_bad_signatures():
    """Signing on, nobody attacking: every packet of the flight checks out on both sides (a
    reply signed before the ACK that precedes it would fail pymavlink's timestamp order)."""
    import hashlib

    key = hashlib.sha256(b"quake bridge test").digest()
    m = MockAutopilot(_map(), GEO, flavour="ardupilot", instant=True, signing_key=key)
    m.start_in_thread()
    v = connect_vehicle(
        m.url, GEO, heartbeat_timeout_s=5.0, arm=True, settings=FAST, signing_key=key
    )
    try:
        v.prepare(20.0)  # asks for HOME_POSITION (MAV_CMD_REQUEST_MESSAGE)
        for x, y in [(1, 1), (1, 2), (1, 1), (1, 0)]:
            assert v.goto_cell(x, y).moved
        v.finish("rtl")
        sc = v.link.signing_counts
        assert sc["good"] > 20
        assert sc["bad"] == 0 and sc["rejected"] == 0 and sc["unsigned_accepted"] == 0, sc
    finally:
        v.close()
        m.stop()
    c = m.counters
    assert c.sig_good > 5 and c.sig_bad == c.sig_unsigned == c.sig_replay == c.sig_stale == 0


def _second_gcs_sets_mode(url: str, flavour: str) -> None:
    """Another ground station (its own socket, system 254) switches the vehicle to its hold
    mode, as an operator at a second console would."""
    from pymavlink import mavutil

    gcs = mavutil.mavlink_connection(url, source_system=254, source_component=190)
    try:
        if flavour == "px4":
            p = (1 | 128, 4, 3)  # custom mode on, armed; AUTO.LOITER (HOLD)
        else:
            p = (1, 5, 0)  # LOITER
        for _ in range(3):  # UDP: a spare copy or two
            gcs.mav.command_long_send(1, 1, 176, 0, *p, 0, 0, 0, 0)
            time.sleep(0.05)
    finally:
        gcs.close()


def test_mode_changed_by_another_ground_station(mock):
    """The real mock: a second GCS sets the hold mode mid-flight; the bridge raises
    ModeChanged, sends no setpoint while the vehicle is in a mode it did not set, and
    prepare() takes control back."""
    from bridge import ModeChanged

    m, flavour = mock
    v = connect_vehicle(m.url, GEO, heartbeat_timeout_s=5.0, arm=True, settings=FAST)
    try:
        v.prepare(15.0)
        assert v.goto_cell(1, 1).moved and v.in_setpoint_mode
        _second_gcs_sets_mode(m.url, flavour)
        hold = "HOLD" if flavour == "px4" else "LOITER"
        end = time.monotonic() + 3.0
        while v.mode_left_by_vehicle is None and time.monotonic() < end:
            v.pump(0.1)
        assert v.mode_left_by_vehicle == hold and m.autopilot.mode == hold
        sp = v.setpoints_sent + v.keepalive.sent_setpoints
        with pytest.raises(ModeChanged) as ei:
            v.goto_cell(1, 2)
        assert ei.value.mode == hold
        time.sleep(0.3)
        assert v.setpoints_sent + v.keepalive.sent_setpoints == sp and m.autopilot.mode == hold
        v.prepare(15.0)  # the operator hands control back
        assert v.in_setpoint_mode
        o = v.goto_cell(1, 2)
        assert o.moved and o.detections == [0]
    finally:
        v.close()


def test_stale_senses_under_latency(tmp_path):
    """50 +/- 30 ms each way, jitter reordering allowed: a free neighbour is never taken for
    an obstacle from readings made at the cell being left (the mock stamps time_boot_ms)."""
    from sim.sitl.faults import FaultSettings

    faults = FaultSettings(latency_ms=50, jitter_ms=30, keep_order=False, loss=0.05)
    # senses streamed at 50 Hz besides the arrival bundle: some made at the old cell are
    # always on their way when the setpoint goes out
    m = MockAutopilot(
        _map(), GEO, flavour="ardupilot", instant=True, faults=faults, seed=1, sense_hz=50.0
    )
    m.start_in_thread()
    s = BridgeSettings(speed_mps=math.inf, arrival_base_s=1.0, command_timeout_s=0.5)
    v = connect_vehicle(m.url, GEO, heartbeat_timeout_s=5.0, arm=True, settings=s)
    truth = {(2, 1), (0, 3), (4, 4)}
    try:
        v.prepare(15.0)
        path = [(2, 0), (3, 0), (3, 1), (3, 2), (2, 2), (1, 2), (1, 1), (1, 0)] * 3
        for c in path:
            if v.cell is not None and abs(c[0] - v.cell[0]) + abs(c[1] - v.cell[1]) != 1:
                continue  # a step was lost: go on from where the vehicle is
            o = v.goto_cell(*c)
            if not o.moved:  # a lost setpoint through every resend: no obstacle either
                assert o.reason == "no_progress", o
                continue
            assert o.cell == c, o
            assert v.sensed_blocked <= truth, (c, v.sensed_blocked - truth)
    finally:
        v.close()
        m.stop()
