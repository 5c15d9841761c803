"""The mock over real UDP sockets on 127.0.0.1: pymavlink clients, peers and udpout, the child
process, hostile bytes, speed, and (when installed) MAVProxy."""

from __future__ import annotations

import importlib.util
import os
import select
import socket
import subprocess
import sys
import time

import pytest

os.environ["MAVLINK20"] = "1"
from pymavlink import mavutil  # noqa: E402
from pymavlink.dialects.v20 import ardupilotmega as ml  # noqa: E402

from bridge.geo import GeoFrame  # noqa: E402
from sim.sitl import Link, MockAutopilot  # noqa: E402
from sim.textmap import parse_map  # noqa: E402

PICTURE = """
....P
.##..
.#...
S....
"""


@pytest.fixture(scope="module")
def world():
    m = parse_map(PICTURE)
    return m, GeoFrame(47.0, 8.0, 400.0, 10.0, m.width, m.height)


@pytest.fixture(params=["px4", "ardupilot"])
def mock(request, world):
    mk = MockAutopilot(*world, flavour=request.param)
    mk.start_in_thread()
    yield mk
    mk.stop()


def client(port: int) -> mavutil.mavfile:
    c = mavutil.mavlink_connection(
        f"udpout:127.0.0.1:{port}", source_system=255, source_component=190
    )
    c.mav.heartbeat_send(6, 8, 0, 0, 0)  # udpout: the mock learns our address
    return c


def ack(c: mavutil.mavfile, command: int) -> int:
    end = time.monotonic() + 3
    while time.monotonic() < end:
        m = c.recv_match(type="COMMAND_ACK", blocking=True, timeout=0.5)
        if m is not None and m.command == command:
            return m.result
    raise AssertionError(f"no ack for {command}")


def test_pymavlink_sees_the_vehicle_and_its_mode(mock):
    c = client(mock.port)
    hb = c.wait_heartbeat(timeout=3)
    assert hb is not None and hb.get_srcComponent() == 1
    assert c.target_system == 1
    if mock.autopilot.flavour.name == "px4":
        assert hb.autopilot == 12 and c.flightmode == "LOITER"  # pymavlink's name for HOLD
        c.set_mode("OFFBOARD")  # refused: no setpoint stream
        assert ack(c, 176) == 1
    else:
        assert hb.autopilot == 3 and c.flightmode == "STABILIZE"
        c.set_mode("GUIDED")
        assert ack(c, 176) == 0
        assert c.flightmode == "GUIDED"  # from the heartbeat sent just before the ack
    c.arducopter_arm()
    assert ack(c, 400) == 0
    assert c.motors_armed()
    c.close()


def test_two_clients_both_get_telemetry_and_udpout(world):
    gcs = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    gcs.bind(("127.0.0.1", 0))
    gcs_port = gcs.getsockname()[1]
    mk = MockAutopilot(*world, flavour="ardupilot")
    mk.start_in_thread(out=[f"udpout:127.0.0.1:{gcs_port}"])
    try:
        # the ground station hears heartbeats without ever sending
        gcs.settimeout(2.0)
        parser = ml.MAVLink(None)
        got = []
        while not any(m.get_type() == "HEARTBEAT" for m in got):
            got += parser.parse_buffer(gcs.recv(65535)) or []
        a, b = client(mk.port), client(mk.port)
        for c in (a, b):
            assert c.wait_heartbeat(timeout=3) is not None
        a.mav.command_long_send(1, 1, 400, 0, 1, 0, 0, 0, 0, 0, 0)
        assert ack(a, 400) == 0
        assert len(mk.peers) >= 2
        a.close()
        b.close()
    finally:
        mk.stop()
        gcs.close()


def test_garbage_and_bad_crc_do_not_stop_it(world):
    mk = MockAutopilot(*world, flavour="px4")
    port = mk.start_in_thread()
    s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    try:
        good = ml.MAVLink_command_long_message(1, 1, 400, 0, 1, 0, 0, 0, 0, 0, 0).pack(
            ml.MAVLink(None, 255, 190)
        )
        bad = bytearray(good)
        bad[-1] ^= 0xFF
        for junk in (os.urandom(300), b"\xfd\xff\x00", bytes(bad), b"\xfe" * 40, b""):
            s.sendto(junk, ("127.0.0.1", port))
        s.sendto(os.urandom(17) + good, ("127.0.0.1", port))  # a valid frame after junk
        s.settimeout(2.0)
        parser = ml.MAVLink(None)
        end = time.monotonic() + 3
        acks = []
        while not acks and time.monotonic() < end:
            acks = [
                m for m in parser.parse_buffer(s.recv(65535)) or [] if m.get_type() == "COMMAND_ACK"
            ]
        assert acks and acks[0].result == 0
        assert mk.counters.rx_bad_crc >= 1 and mk.autopilot.armed
    finally:
        s.close()
        mk.stop()


def round_trips(port: int, n: int) -> tuple[float, float]:
    """Lock-step setpoint -> arrival round trips (ArduPilot GUIDED), raw socket + pymavlink
    parser like a fast client; returns (round trips per second, p99 latency ms)."""
    s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    s.settimeout(2.0)
    mav, parser = ml.MAVLink(None, 255, 190), ml.MAVLink(None)
    dest = ("127.0.0.1", port)

    def wait(kind: str):
        while True:
            for m in parser.parse_buffer(s.recv(65535)) or []:
                if m.get_type() == kind:
                    return m

    for cmd, p in ((176, (1, 4)), (400, (1,)), (22, (0, 0, 0, 0, 0, 0, 10))):
        pp = list(p) + [0] * (7 - len(p))
        s.sendto(ml.MAVLink_command_long_message(1, 1, cmd, 0, *pp).pack(mav), dest)
        wait("COMMAND_ACK")
    sps = [
        ml.MAVLink_set_position_target_local_ned_message(
            0, 1, 1, 1, 0xDF8, 0.0, x * 10.0, -10.0, 0, 0, 0, 0, 0, 0, 0, 0
        ).pack(mav)
        for x in (1, 0)
    ]
    lat = []
    t0 = time.perf_counter()
    for i in range(n):
        t = time.perf_counter()
        s.sendto(sps[i % 2], dest)
        wait("GLOBAL_POSITION_INT")
        lat.append(time.perf_counter() - t)
    rate = n / (time.perf_counter() - t0)
    s.close()
    lat.sort()
    return rate, lat[int(0.99 * (n - 1))] * 1e3


def test_setpoint_round_trips_are_fast(world):
    mk = MockAutopilot(*world, flavour="ardupilot")
    port = mk.start_in_thread()  # same process: client and mock share one GIL
    try:
        rate, _ = round_trips(port, 1500)
        # A periodic GLOBAL_POSITION_INT can end a wait early, so the last setpoints may still
        # be queued: give the mock a moment before counting. Speed itself is checked by the
        # benchmark below, not here (no timed unit tests).
        deadline = time.monotonic() + 5.0
        while mk.counters.moves < 1500 and time.monotonic() < deadline:
            time.sleep(0.01)
    finally:
        mk.stop()
    print(f"in-thread mock: {rate:.0f} setpoint round trips/s")
    assert mk.counters.moves == 1500


@pytest.mark.benchmark
def test_benchmark_child_process_round_trips(world):
    mk = MockAutopilot(*world, flavour="ardupilot")
    port = mk.start_in_process()
    try:
        rate, p99 = round_trips(port, 10000)
    finally:
        mk.stop()
    print(f"child-process mock: {rate:.0f} setpoint round trips/s, p99 {p99:.2f} ms")
    assert rate >= 2000 and p99 < 5.0


def test_child_process_mock(world):
    mk = MockAutopilot(*world, flavour="px4", sysid=7)
    port = mk.start_in_process()
    try:
        c = client(port)
        hb = c.wait_heartbeat(timeout=10)
        assert hb is not None and hb.get_srcSystem() == 7 and hb.autopilot == 12
        c.close()
    finally:
        mk.stop()
    assert mk._proc is None
    assert mk.counters.rx_frames >= 1  # the child's counters, adopted at stop()


def test_bind_error_is_clear(world):
    mk = MockAutopilot(*world)
    port = mk.serve("127.0.0.1:0")
    try:
        with pytest.raises(OSError, match="cannot bind the mock"):
            MockAutopilot(*world).serve(f"127.0.0.1:{port}")
    finally:
        mk.stop()


def _mavproxy_env() -> dict[str, str] | None:
    """MAVProxy in this environment, or in a directory named by $QP_MAVPROXY_SITE (it is
    not a dependency of the project)."""
    env = dict(os.environ, MAVLINK20="1")
    extra = os.environ.get("QP_MAVPROXY_SITE")
    if extra:
        env["PYTHONPATH"] = extra + os.pathsep + env.get("PYTHONPATH", "")
        return env if os.path.isdir(os.path.join(extra, "MAVProxy")) else None
    return env if importlib.util.find_spec("MAVProxy") is not None else None


@pytest.mark.skipif(_mavproxy_env() is None, reason="MAVProxy is not installed")
@pytest.mark.parametrize("flavour,mode", [("ardupilot", "STABILIZE"), ("px4", "LOITER")])
def test_mavproxy_connects_shows_mode_and_loads_parameters(world, tmp_path, flavour, mode):
    mk = MockAutopilot(*world, flavour=flavour)
    port = mk.start_in_thread()
    proc = subprocess.Popen(
        [
            sys.executable,
            "-m",
            "MAVProxy.mavproxy",
            f"--master=udpout:127.0.0.1:{port}",
            "--non-interactive",
            "--daemon",
        ],
        stdout=subprocess.PIPE,
        stderr=subprocess.STDOUT,
        cwd=tmp_path,
        env=_mavproxy_env(),
    )
    out = b""
    try:
        end = time.monotonic() + 25
        while time.monotonic() < end and b"parameters" not in out:
            r, _, _ = select.select([proc.stdout], [], [], 0.5)
            if r:
                out += os.read(proc.stdout.fileno(), 65536)
    finally:
        proc.terminate()
        proc.wait(5)
        mk.stop()
    text = out.decode(errors="replace")
    assert "Detected vehicle 1:1" in text and f"Mode {mode}" in text, text
    assert "Received 12 parameters" in text, text


class DelayLink(Link):
    """Holds every datagram back 80 ms: the fault-injection hook (issue 5 builds on it)."""

    def __init__(self, sock: socket.socket) -> None:
        super().__init__(sock)
        self.held: list[tuple[float, bytes, tuple[str, int]]] = []

    def send(self, data: bytes, addr: tuple[str, int], now: float) -> None:
        self.held.append((now + 0.08, data, addr))

    def poll(self, now: float) -> None:
        while self.held and self.held[0][0] <= now:
            _, data, addr = self.held.pop(0)
            super().send(data, addr, now)

    def next_deadline(self) -> float:
        return self.held[0][0] if self.held else float("inf")


def test_link_hook_delays_datagrams(world):
    mk = MockAutopilot(*world, flavour="ardupilot", link_factory=DelayLink)
    port = mk.start_in_thread()
    try:
        c = client(port)
        assert c.wait_heartbeat(timeout=3) is not None
        t = time.monotonic()
        c.mav.command_long_send(1, 1, 400, 0, 1, 0, 0, 0, 0, 0, 0)
        assert ack(c, 400) == 0
        assert 0.07 <= time.monotonic() - t < 0.5
        c.close()
    finally:
        mk.stop()
