"""Fault injection in the mock's link (sim.sitl.faults): each fault caused and its outcome checked,
first on a manual clock (exact figures, fast), then over real UDP on 127.0.0.1."""

from __future__ import annotations

import argparse
import os
import socket
import time

import pytest

os.environ["MAVLINK20"] = "1"
from pymavlink.dialects.v20 import ardupilotmega as ml  # noqa: E402

from bridge.geo import GeoFrame  # noqa: E402
from planner.cli import sitl as cli  # noqa: E402
from sim.sitl import MockAutopilot  # noqa: E402
from sim.sitl.faults import FaultLink, FaultSettings, parse_drops  # noqa: E402
from sim.textmap import parse_map  # noqa: E402

PICTURE = """
....P
.##..
.#...
S....
"""
ADDR = ("127.0.0.1", 40000)


class _Sock:
    """Records what the link sends, with the (manual) time it was sent."""

    def __init__(self, clock: list[float]) -> None:
        self.clock = clock
        self.sent: list[tuple[float, bytes]] = []

    def sendto(self, data: bytes, addr) -> None:
        self.sent.append((self.clock[0], data))


def run_tx(settings: FaultSettings, n: int, gap_s: float = 0.001, tail_s: float = 2.0):
    """Send ``n`` numbered datagrams ``gap_s`` apart through the link on a manual clock,
    polling every 0.5 ms; returns (link, [(sent_at, delivered_at, index)])."""
    clock = [0.0]
    sock = _Sock(clock)
    link = FaultLink(sock, settings, t0=0.0)  # type: ignore[arg-type]
    sent_at = {}
    t = 0.0
    i = 0
    end = n * gap_s + tail_s
    while t <= end:
        clock[0] = t
        if i < n and t >= i * gap_s - 1e-12:
            sent_at[i] = t
            link.send(i.to_bytes(4, "little"), ADDR, t)
            i += 1
        link.poll(t)
        t = round(t + 0.0005, 7)
    out = [
        (sent_at[int.from_bytes(d, "little")], ts, int.from_bytes(d, "little"))
        for ts, d in sock.sent
    ]
    return link, out


def test_perfect_settings_are_inactive():
    assert not FaultSettings().active
    assert FaultSettings(loss=0.1).active and FaultSettings(drops=((1, 2),)).active


@pytest.mark.parametrize(
    "bad",
    [
        {"loss": 1.5},
        {"duplicate": -0.1},
        {"latency_ms": -1},
        {"jitter_ms": float("nan")},
        {"drops": ((1.0,),)},
        {"drops": ((1.0, 0.0),)},
        {"drop_every_s": 2.0, "drop_len_s": 5.0},
        {"directions": "up"},
    ],
)
def test_bad_settings_name_the_field(bad):
    with pytest.raises(ValueError, match=next(iter(bad)).split("_")[0]):
        FaultSettings(**bad)


def test_from_dict_and_unknown_keys():
    fs = FaultSettings.from_dict({"loss": 0.2, "drops": [[10, 5], [1, 2]], "seed": 3})
    assert fs.drops == ((1.0, 2.0), (10.0, 5.0)) and fs.seed == 3
    assert FaultSettings.from_dict(fs.to_dict()) == fs
    with pytest.raises(ValueError, match="lossy: unknown"):
        FaultSettings.from_dict({"lossy": 0.2})
    assert parse_drops(["20:5", "60:5"]) == ((20.0, 5.0), (60.0, 5.0))
    with pytest.raises(ValueError, match="START:DURATION"):
        parse_drops(["20"])


def test_loss_rate_within_tolerance_both_directions():
    n = 20_000
    fs = FaultSettings(loss=0.2, seed=1)
    sock = _Sock([0.0])
    link = FaultLink(sock, fs)  # type: ignore[arg-type]
    for _ in range(n):
        link.send(b"x", ADDR, 0.0)
    rate = 1 - len(sock.sent) / n
    assert abs(rate - 0.2) < 0.015, rate
    assert link.stats["tx_lost"] == n - len(sock.sent)
    # receive side: its own stream, same rate
    passed = sum(link.rx(b"x", ADDR, 0.0) is not None for _ in range(n))
    assert abs(1 - passed / n - 0.2) < 0.015
    assert link.stats["rx_lost"] == n - passed


def test_latency_and_jitter_distribution():
    fs = FaultSettings(latency_ms=50, jitter_ms=30, keep_order=False, seed=2)
    _, out = run_tx(fs, 2000, gap_s=0.002)
    delays = sorted((d - s) * 1000 for s, d, _ in out)
    assert len(delays) == 2000
    assert delays[0] >= 20 - 0.01 and delays[-1] <= 80 + 0.51  # 0.5 ms polling granularity
    mean = sum(delays) / len(delays)
    assert abs(mean - 50.25) < 1.5, mean  # uniform 20..80 ms (+ half a poll step)
    # uniform: each 10 ms bin of 20..80 holds about a sixth
    for lo in range(20, 80, 10):
        frac = sum(lo <= d < lo + 10 for d in delays) / len(delays)
        assert abs(frac - 1 / 6) < 0.04, (lo, frac)
    # jitter alone reorders only when asked to
    idx = [i for _, _, i in out]
    assert idx != sorted(idx)


def test_jitter_keeps_fifo_order_by_default():
    fs = FaultSettings(latency_ms=50, jitter_ms=30, seed=2)
    _, out = run_tx(fs, 2000, gap_s=0.002)
    idx = [i for _, _, i in out]
    assert idx == sorted(idx) and len(idx) == 2000
    assert min(d - s for s, d, _ in out) >= 0.020 - 1e-9


def test_duplication_and_reordering_happen_and_are_seeded():
    fs = FaultSettings(latency_ms=5, duplicate=0.1, reorder=0.1, reorder_ms=20, seed=5)
    link, out = run_tx(fs, 3000, gap_s=0.001)
    idx = [i for _, _, i in out]
    dups = len(idx) - len(set(idx))
    assert abs(dups / 3000 - 0.1) < 0.02 and dups == link.stats["tx_duplicated"]
    overtaken = sum(1 for a, b in zip(idx, idx[1:], strict=False) if b < a)
    assert overtaken > 100 and link.stats["tx_reordered"] > 200
    assert set(idx) == set(range(3000))  # nothing lost: loss is 0
    # the same seed: the same fates; another seed: others
    _, again = run_tx(fs, 3000, gap_s=0.001)
    assert again == out
    _, other = run_tx(FaultSettings(**{**fs.to_dict(), "seed": 6, "drops": ()}), 3000, 0.001)
    assert [i for _, _, i in other] != idx


def test_link_drop_silences_traffic_for_its_duration_then_resumes():
    fs = FaultSettings(drops=((1.0, 0.5),), latency_ms=10)
    link, out = run_tx(fs, 3000, gap_s=0.001)
    got = {i for _, _, i in out}
    for i in range(3000):
        t = i * 0.001
        if 0.990 <= t < 1.5:  # sent inside, or in flight when it went down: lost
            assert i not in got, i
        elif t < 0.989 or t >= 1.5:
            assert i in got, i
    assert link.stats["tx_dropped"] == 3000 - len(got)
    # nothing delivered during the window
    assert not [d for _, d, _ in out if 1.0 <= d < 1.5]


def test_periodic_drops_and_drop_for():
    fs = FaultSettings(drop_every_s=10.0, drop_len_s=2.0)
    link = FaultLink(None, fs, t0=100.0)  # type: ignore[arg-type]
    assert not link.down(105.0) and link.down(110.5) and not link.down(112.5)
    assert link.down(120.0) and not link.down(119.9)
    link.drop_for(1.0, now=113.0)
    assert link.down(113.5) and not link.down(114.0)


def test_receive_side_holds_then_releases():
    fs = FaultSettings(latency_ms=50, seed=0)
    link = FaultLink(None, fs, t0=0.0)  # type: ignore[arg-type]
    assert link.rx(b"a", ADDR, 0.0) is None  # held
    assert link.due_rx(0.049) == []
    assert link.next_deadline() == pytest.approx(0.05)
    assert link.due_rx(0.05) == [(b"a", ADDR)]
    assert link.next_deadline() == float("inf")


def test_directions_option():
    fs = FaultSettings(loss=1.0, directions="tx")
    link = FaultLink(None, fs)  # type: ignore[arg-type]
    assert link.rx(b"a", ADDR, 0.0) == b"a"


def test_cli_options_make_settings():
    p = argparse.ArgumentParser()
    sub = p.add_subparsers()
    cli.add_parser(sub)
    a = p.parse_args(
        "sitl --map m.txt --loss 0.2 --latency 50 --jitter 30 --duplicate 0.05 --reorder 0.05 "
        "--drop 20:5 --drop 60:5 --fault-seed 9".split()
    )
    fs = cli.fault_settings(a, seed=1)
    assert (fs.loss, fs.latency_ms, fs.jitter_ms, fs.duplicate, fs.reorder) == (
        0.2,
        50,
        30,
        0.05,
        0.05,
    )
    assert fs.drops == ((20.0, 5.0), (60.0, 5.0)) and fs.seed == 9
    assert cli.fault_settings(p.parse_args(["sitl", "--map", "m.txt"])) is None
    # over a mission's settings: the command line wins, the rest stays
    base = FaultSettings(loss=0.1, latency_ms=20, seed=4)
    fs2 = cli.fault_settings(p.parse_args("sitl --map m --loss 0.3".split()), base)
    assert (fs2.loss, fs2.latency_ms, fs2.seed) == (0.3, 20, 4)


# ------------------------------------------------------------------------------ over UDP


@pytest.fixture(scope="module")
def world():
    m = parse_map(PICTURE)
    return m, GeoFrame(47.0, 8.0, 400.0, 10.0, m.width, m.height)


def _client(port: int) -> tuple[socket.socket, ml.MAVLink]:
    s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    s.bind(("127.0.0.1", 0))
    s.connect(("127.0.0.1", port))
    return s, ml.MAVLink(None, srcSystem=255, srcComponent=190)


def _ping(s: socket.socket, mav: ml.MAVLink, timeout: float = 1.0) -> float | None:
    """COMMAND_LONG GET_MESSAGE_INTERVAL -> its ACK; round-trip seconds or None."""
    parser = ml.MAVLink(None)
    parser.robust_parsing = True
    t0 = time.monotonic()
    s.send(mav.command_long_encode(1, 1, 510, 0, 0, 0, 0, 0, 0, 0, 0).pack(mav))
    end = t0 + timeout
    while (left := end - time.monotonic()) > 0:
        s.settimeout(left)
        try:
            data = s.recv(65535)
        except TimeoutError:
            break
        for m in parser.parse_buffer(data) or []:
            if m.get_type() == "COMMAND_ACK" and m.command == 510:
                return time.monotonic() - t0
    return None


def test_udp_latency_both_directions(world):
    mk = MockAutopilot(*world, flavour="ardupilot", faults=FaultSettings(latency_ms=40))
    mk.start_in_thread()
    s, mav = _client(mk.port)
    try:
        rtts = [r for r in (_ping(s, mav) for _ in range(5)) if r is not None]
        assert len(rtts) == 5
        assert min(rtts) >= 0.079 and max(rtts) < 0.2, rtts  # 40 ms each way
        assert mk.counters.fault_rx_delayed >= 5 and mk.counters.fault_tx_delayed >= 5
    finally:
        s.close()
        mk.stop()


def test_udp_link_drop_silences_then_resumes(world):
    mk = MockAutopilot(*world, flavour="ardupilot", faults=FaultSettings(drops=((0.6, 0.8),)))
    mk.start_in_thread()
    s, mav = _client(mk.port)
    try:
        assert _ping(s, mav) is not None  # link up
        while time.monotonic() - mk.link.t0 < 0.65:  # type: ignore[union-attr]
            time.sleep(0.01)
        s.setblocking(False)
        try:
            while True:
                s.recv(65535)  # what arrived before the drop
        except BlockingIOError:
            pass
        s.setblocking(True)
        assert _ping(s, mav, timeout=0.3) is None  # down: nothing comes back
        s.settimeout(0.2)
        got = 0
        try:
            while True:
                s.recv(65535)  # not even telemetry
                got += 1
        except TimeoutError:
            pass
        assert got == 0
        while time.monotonic() - mk.link.t0 < 1.45:  # type: ignore[union-attr]
            time.sleep(0.01)
        assert _ping(s, mav) is not None  # back up
        c = mk.counters
        assert c.fault_rx_dropped >= 1
    finally:
        s.close()
        mk.stop()


def test_udp_loss_is_seeded_and_counted_in_a_child_process(world):
    fs = FaultSettings(loss=0.5, directions="rx", seed=11)
    mk = MockAutopilot(*world, flavour="ardupilot", faults=fs)
    mk.start_in_process()
    s, mav = _client(mk.port)
    try:
        answered = sum(_ping(s, mav, timeout=0.15) is not None for _ in range(40))
    finally:
        s.close()
        mk.stop()
    c = mk.counters  # the child's, handed back at stop
    assert c.fault_rx_lost + answered == 40 and 8 <= answered <= 32
    # the same 40 datagrams through a fresh link with the same seed meet the same fate
    link = FaultLink(None, fs)  # type: ignore[arg-type]
    assert sum(link.rx(b"x", ADDR, 0.0) is not None for _ in range(40)) == answered


# ------------------------------------------------------------------------------ GCS-loss failsafe


@pytest.mark.parametrize(
    ("flavour", "action", "mode"),
    [("ardupilot", "rtl", "RTL"), ("px4", "land", "LAND"), ("ardupilot", "hold", "LOITER")],
)
def test_gcs_heartbeat_loss_failsafe(world, flavour, action, mode):
    from sim.sitl.testing import Harness

    h = Harness(*world, flavour=flavour, gcs_failsafe=action, gcs_timeout_s=2.0, instant=False)
    gcs_hb = h.mav.heartbeat_encode(6, 8, 0, 0, 0)
    h.send(gcs_hb)
    h.take_off(10.0)
    for _ in range(12):  # climbing, the GCS still there (and the PX4 stream alive)
        h.send(gcs_hb)
        h.setpoint(h.ap.n, h.ap.e, -10.0)
        h.advance(0.5, step=0.05)
    assert h.ap.alt > 5 and h.ap.counters.gcs_failsafes == 0
    h.take()
    if flavour == "px4":  # keep the offboard stream alive: only the heartbeats go
        for _ in range(25):
            h.setpoint(h.ap.n, h.ap.e, -10.0)
            h.advance(0.1, step=0.05)
    else:
        h.advance(2.5, step=0.05)
    msgs = h.take()
    assert h.ap.counters.gcs_failsafes == 1 and h.ap.mode == mode
    assert any("GCS lost" in m.text for m in h.of(msgs, "STATUSTEXT"))
    h.send(gcs_hb)  # back: the failsafe clears, the mode stays until the GCS changes it
    h.advance(3.0, step=0.05)
    assert h.ap.counters.gcs_failsafes == 1


def test_gcs_failsafe_off_by_default_and_validated(world):
    from sim.sitl.testing import Harness

    assert Harness(*world, flavour="px4").ap.gcs_failsafe is None
    with pytest.raises(ValueError, match="gcs_failsafe"):
        Harness(*world, flavour="px4", gcs_failsafe="panic")


def test_planner_sitl_takes_the_missions_sitl_section(tmp_path, monkeypatch):
    (tmp_path / "m.yaml").write_text(
        "version: 1\nname: t\n"
        "area: {origin: {lat: 36.2, lon: 36.1, alt_m: 90}, cell_m: 10, width: 5, height: 4}\n"
        "flight: {altitude_m: 15}\n"
        "truth:\n  picture: |\n    ....P\n    .##..\n    .#...\n    S....\n"
        "sitl:\n  faults: {loss: 0.2, latency_ms: 50, drops: [[20, 5]]}\n"
        "  battery: {capacity_m: 3000}\n  signing: {key_env: QUAKE_TEST_KEY}\n"
    )
    monkeypatch.setenv("QUAKE_TEST_KEY", "a passphrase")
    p = argparse.ArgumentParser()
    cli.add_parser(p.add_subparsers())
    a = p.parse_args(["sitl", "--mission", str(tmp_path / "m.yaml"), "--latency", "10"])
    _gm, _geo, d = cli._source(a)
    fs = cli.fault_settings(a, d["faults"])
    assert (fs.loss, fs.latency_ms, fs.drops) == (0.2, 10, ((20.0, 5.0),))  # option wins
    assert cli.battery_settings(a, d["battery"]).capacity_m == 3000
    assert len(d["signing_key"]) == 32
