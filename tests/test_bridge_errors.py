"""Clear, fast BridgeErrors: malformed URLs, endpoints that cannot open, silent endpoints."""

import socket
import threading
import time

import pytest

from bridge import BridgeError, GeoFrame, connect_vehicle
from bridge.mavlink import Link, mavlink, parse_url

GEO = GeoFrame(45.0, 7.0, 100.0, 10.0, 5, 5)


def free_port(kind=socket.SOCK_DGRAM) -> int:
    s = socket.socket(socket.AF_INET, kind)
    s.bind(("127.0.0.1", 0))
    port = s.getsockname()[1]
    s.close()
    return port


@pytest.mark.parametrize(
    "url",
    [
        "",
        "   ",
        "foo",
        "udpin:",
        "udpin:127.0.0.1",
        "udpin:127.0.0.1:0",
        "udpin:127.0.0.1:70000",
        "udpout:127.0.0.1:x",
        "tcp:127.0.0.1",
        "tcpin::5760",
        "http://127.0.0.1:80",
    ],
)
def test_malformed_urls(url):
    with pytest.raises(BridgeError) as e:
        parse_url(url)
    assert "\n" not in str(e.value)


def test_url_kinds():
    assert parse_url("udpin:127.0.0.1:14550").kind == "udpin"
    assert parse_url("udp:127.0.0.1:14550").device == "udpin:127.0.0.1:14550"
    assert parse_url("127.0.0.1:14550").kind == "udpin"
    assert parse_url("udpout:127.0.0.1:14550").kind == "udpout"
    assert parse_url("tcp:127.0.0.1:5760").kind == "tcp"
    assert parse_url("tcpin:127.0.0.1:5760").kind == "tcpin"
    a = parse_url("/dev/ttyUSB0:921600")
    assert (a.kind, a.device, a.baud) == ("serial", "/dev/ttyUSB0", 921600)
    a = parse_url("/dev/ttyACM0,57600")
    assert (a.kind, a.device, a.baud) == ("serial", "/dev/ttyACM0", 57600)
    assert parse_url("/dev/ttyS1").baud == 57600


def test_cannot_open():
    port = free_port(socket.SOCK_STREAM)
    t = time.monotonic()
    with pytest.raises(BridgeError, match=f"tcp:127.0.0.1:{port}.*refused"):
        Link(f"tcp:127.0.0.1:{port}")
    assert time.monotonic() - t < 2.0
    with pytest.raises(BridgeError, match="no such serial device"):
        Link("/dev/does-not-exist-quake:57600")
    busy = socket.socket(socket.AF_INET, socket.SOCK_STREAM)
    busy.bind(("127.0.0.1", 0))
    busy.listen(1)
    try:  # tcpin on a port someone listens on
        with pytest.raises(BridgeError, match="cannot open"):
            Link(f"tcpin:127.0.0.1:{busy.getsockname()[1]}")
    finally:
        busy.close()


def test_silent_endpoint_is_fast_and_clear():
    url = f"udpin:127.0.0.1:{free_port()}"
    t = time.monotonic()
    with pytest.raises(BridgeError) as e:
        connect_vehicle(url, GEO, heartbeat_timeout_s=0.5)
    took = time.monotonic() - t
    assert 0.45 <= took < 1.5
    msg = str(e.value)
    assert url in msg and "0.5 s" in msg and "no MAVLink traffic" in msg and "\n" not in msg


def _sender(port, stop, autopilot=12, sysid=1, comp=1, mav_type=2):
    class _Null:
        def write(self, b):
            pass

    mav = mavlink.MAVLink(_Null(), srcSystem=sysid, srcComponent=comp)
    s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    while not stop.is_set():
        s.sendto(mav.heartbeat_encode(mav_type, autopilot, 1, 0, 3).pack(mav), ("127.0.0.1", port))
        stop.wait(0.05)
    s.close()


def _with_sender(**kw):
    port = free_port()
    stop = threading.Event()
    th = threading.Thread(target=_sender, args=(port, stop), kwargs=kw, daemon=True)
    th.start()
    return port, stop, th


def test_gcs_heartbeats_are_not_a_vehicle():
    port, stop, th = _with_sender(sysid=255, comp=190, mav_type=6, autopilot=8)
    try:
        with pytest.raises(BridgeError, match=r"heard only 255/190 \(heartbeat\)"):
            connect_vehicle(f"udpin:127.0.0.1:{port}", GEO, heartbeat_timeout_s=0.5)
    finally:
        stop.set()
        th.join()


def test_mavsdk_and_wrong_component_ignored():
    port, stop, th = _with_sender(sysid=245, comp=190)
    try:
        with pytest.raises(BridgeError, match="no heartbeat"):
            connect_vehicle(f"udpin:127.0.0.1:{port}", GEO, heartbeat_timeout_s=0.4)
    finally:
        stop.set()
        th.join()
    port, stop, th = _with_sender(sysid=1, comp=191)
    try:
        with pytest.raises(BridgeError, match="no heartbeat"):
            connect_vehicle(f"udpin:127.0.0.1:{port}", GEO, heartbeat_timeout_s=0.4)
    finally:
        stop.set()
        th.join()


def test_unsupported_autopilot_and_override():
    port, stop, th = _with_sender(autopilot=0)  # MAV_AUTOPILOT_GENERIC
    try:
        with pytest.raises(BridgeError, match="--autopilot"):
            connect_vehicle(f"udpin:127.0.0.1:{port}", GEO, heartbeat_timeout_s=2.0)
        with pytest.raises(BridgeError, match="unknown autopilot flavour"):
            connect_vehicle(
                f"udpin:127.0.0.1:{port}", GEO, heartbeat_timeout_s=2.0, flavour="betaflight"
            )
        v = connect_vehicle(
            f"udpin:127.0.0.1:{port}", GEO, heartbeat_timeout_s=2.0, flavour="ardupilot"
        )
        try:
            assert v.flavour_name == "ardupilot" and v.sysid == 1
        finally:
            v.close()
    finally:
        stop.set()
        th.join()


def test_not_armed_without_arm():
    port, stop, th = _with_sender(autopilot=3)
    try:
        v = connect_vehicle(f"udpin:127.0.0.1:{port}", GEO, heartbeat_timeout_s=2.0)
        try:
            with pytest.raises(BridgeError, match="vehicle is not armed; pass --arm to arm it"):
                v.prepare(20.0)
            with pytest.raises(BridgeError, match="above the mission's maximum"):
                v.prepare(500.0)
            with pytest.raises(BridgeError, match="prepare"):
                v.goto_cell(1, 1)
        finally:
            v.close()
    finally:
        stop.set()
        th.join()


def test_unwritable_tlog(tmp_path):
    blocker = tmp_path / "file"
    blocker.write_text("x")
    with pytest.raises(BridgeError, match="cannot write the telemetry log"):
        connect_vehicle(
            f"udpin:127.0.0.1:{free_port()}", GEO, tlog=blocker / "f.tlog", heartbeat_timeout_s=0.1
        )


def test_error_kinds_the_flight_catches():
    """The flight catches these by name: ModeChanged (with .mode) and CommandRefused (with the
    MAV_RESULT) are BridgeErrors, so the CLI still prints them as one line."""
    from bridge import CommandRefused, LinkLost, ModeChanged

    e = ModeChanged("the vehicle left OFFBOARD for POSCTL", mode="POSCTL")
    assert isinstance(e, BridgeError) and not isinstance(e, LinkLost)
    assert e.mode == "POSCTL" and str(e).startswith("the vehicle left")
    r = CommandRefused("autopilot refused MAV_CMD_NAV_TAKEOFF: FAILED", 22, 4, 1)
    assert isinstance(r, BridgeError) and (r.command, r.result, r.attempt) == (22, 4, 1)
