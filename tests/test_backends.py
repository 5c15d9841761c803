"""One suite, both bridge backends (issue 6): every test runs for ``pymavlink`` and ``mavsdk``
against the built-in mock (PX4 flavour, instant, UDP loopback). What the planner relies on must
hold whichever backend flies: the flight and its finds, logs in both directions, replay
--verify, the safety gates (no traffic for a refused cell), senses, link loss, a stalled planner.
A few tests at the end are about what only the MAVSDK backend has to make up for (signing,
resuming offboard after its watchdog hold, PX4 only)."""

from __future__ import annotations

import json
import time
from collections import Counter
from pathlib import Path
from typing import Any

import pytest

pytest.importorskip("mavsdk")

from helpers import TEST_PICTURE, TEST_PICTURE_YAML  # noqa: E402

from bridge.errors import BridgeError, LinkLost  # noqa: E402
from bridge.geo import GeoFrame  # noqa: E402
from bridge.safety import SafetyLimits  # noqa: E402
from bridge.tlog import read_tlog  # noqa: E402
from bridge.vehicle import BridgeSettings, connect_vehicle  # noqa: E402
from planner.cli import main  # noqa: E402
from planner.flight.decision_log import read_decision_log  # noqa: E402
from sim.textmap import parse_map  # noqa: E402

BACKENDS = ["pymavlink", "mavsdk"]
# the instant mock takes OFFBOARD after one setpoint: a short PX4 pre-stream keeps tests fast
FAST: dict[str, Any] = {"px4_prestream_s": 0.2}

MISSION = (
    """\
name: backends
area:
  origin: {{lat: 36.2025, lon: 36.1606, alt_m: 90}}
  cell_m: 10
  width: 8
  height: 6
flight: {{altitude_m: 15, speed_mps: 5, backend: {backend}}}
truth:
"""
    + TEST_PICTURE_YAML
    + """\
  flavour: px4
learner: {{seed: 3, epsilon: 0.2}}
search: {{step_budget: 1200, strategy: depth_first, leg_steps: 60}}
safety: {{max_alt_m: 60}}
"""
)

# the same picture for direct bridge tests: start (0, 0), obstacle (1, 2) north of (1, 1)
PICTURE = TEST_PICTURE


def _connect(backend: str) -> Any:
    if backend == "mavsdk":
        from bridge.mavsdk_backend import connect_mavsdk_vehicle

        return connect_mavsdk_vehicle
    return connect_vehicle


@pytest.fixture
def mock() -> Any:
    from sim.sitl import MockAutopilot

    gm = parse_map(PICTURE)
    geo = GeoFrame(36.2025, 36.1606, 90.0, 10.0, gm.width, gm.height)
    m = MockAutopilot(gm, geo, flavour="px4", instant=True, seed=0, sysid=1)
    m.start_in_thread("127.0.0.1:0")
    m.geo = geo  # type: ignore[attr-defined]
    yield m
    m.stop()


def _vehicle(backend: str, mock: Any, tmp: Path, **kw: Any) -> Any:
    settings = kw.pop(
        "settings", BridgeSettings(speed_mps=float("inf"), arrival_base_s=0.5, **FAST)
    )
    return _connect(backend)(
        mock.url,
        mock.geo,
        kw.pop("safety", SafetyLimits(max_alt_m=60.0)),
        tlog=tmp / "v.tlog",
        heartbeat_timeout_s=5.0,
        arm=True,
        settings=settings,
        **kw,
    )


def _out_setpoints(v: Any) -> int:
    return int(v.counters["setpoints"]) + int(v.counters["stream_setpoints"])


# ----------------------------------------------------------------------------------------------
# whole flights through the CLI


def _fly(tmp: Path, backend: str, capsys: pytest.CaptureFixture[str], via: str) -> Path:
    # via "mission": flight.backend in the file; via "cli": --backend overrides the file
    m = tmp / f"m_{backend}.yaml"
    file_backend = backend if via == "mission" else "pymavlink"
    m.write_text(MISSION.format(backend=file_backend))
    logs = tmp / f"log_{backend}"
    args = ["fly", "--quiet", "--no-kb", "--mission", str(m), "--log-dir", str(logs)]
    if via == "cli":
        args += ["--backend", backend]
    rc = main(args)
    cap = capsys.readouterr()
    assert rc == 0, cap.err
    return logs


@pytest.mark.parametrize("backend", BACKENDS)
def test_flight_logs_and_replay(
    tmp_path: Path, capsys: pytest.CaptureFixture[str], backend: str
) -> None:
    logs = _fly(tmp_path, backend, capsys, via="cli")
    s = json.loads((logs / "summary.json").read_text())
    assert s["patients_found"] >= 1 and s["end_reason"] in ("all_found", "budget")
    steps = [r for r in read_decision_log(logs / "decisions.jsonl") if r["type"] == "step"]
    assert len(steps) == s["steps"]
    settings = json.loads((logs / "settings.json").read_text())
    assert settings["options"]["backend"] == backend
    # the tlog holds both directions, including what MAVSDK itself sent
    reader = read_tlog(logs / "flight.tlog")
    seen = Counter((r.direction, r.msg.get_type()) for r in reader)
    assert reader.error is None
    assert seen[("out", "SET_POSITION_TARGET_LOCAL_NED")] >= s["setpoints"]
    assert seen[("out", "COMMAND_LONG")] >= 2 and seen[("out", "HEARTBEAT")] >= 1
    assert seen[("in", "NAMED_VALUE_INT")] >= 1 and seen[("in", "DISTANCE_SENSOR")] > 0
    # replay --verify rebuilds the same decisions from the directory alone
    rc = main(["replay", str(logs), "--verify"])
    out = capsys.readouterr().out
    assert rc == 0 and "identical" in out


@pytest.mark.parametrize("backend", BACKENDS)
def test_signed_mission_flies(
    tmp_path: Path, capsys: pytest.CaptureFixture[str], monkeypatch: Any, backend: str
) -> None:
    # the mission's sitl.signing key: the mock signs and checks, the bridge signs (the mavsdk
    # backend in its transport, saying so)
    monkeypatch.setenv("QUAKE_TEST_KEY", "our team passphrase")
    m = tmp_path / "signed.yaml"
    text = MISSION.format(backend=backend).replace("step_budget: 1200", "step_budget: 200")
    m.write_text(text + "sitl: {signing: {key_env: QUAKE_TEST_KEY}}\n")
    logs = tmp_path / "signed"
    rc = main(["fly", "--quiet", "--no-kb", "--mission", str(m), "--log-dir", str(logs)])
    cap = capsys.readouterr()
    assert rc == 0, cap.err
    assert ("MAVSDK has no MAVLink signing" in cap.err) == (backend == "mavsdk")
    raw = (logs / "flight.tlog").read_bytes()
    outs = [r for r in read_tlog(logs / "flight.tlog") if r.direction == "out"]
    assert len(outs) > 10 and all(raw[r.offset + 8 + 2] & 0x01 for r in outs)


def test_both_backends_fly_the_same_flight(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    runs = {}
    for backend in BACKENDS:
        logs = _fly(tmp_path, backend, capsys, via="mission")
        steps = [r for r in read_decision_log(logs / "decisions.jsonl") if r["type"] == "step"]
        runs[backend] = [
            (r["cell"], r["action"], r["found"])
            + tuple(sorted((k, str(v)) for k, v in r["outcome"].items() if k != "elapsed_s"))
            for r in steps
        ]
        settings = json.loads((logs / "settings.json").read_text())
        assert settings["mission"]["flight"]["backend"] == backend
    # the instant mock and a seeded learner: the backend changes nothing the learner sees
    assert runs["pymavlink"] == runs["mavsdk"]


class _Cut:
    """Cuts the mock's link both ways for ``seconds`` once it has accepted ``after`` setpoints
    (right after a setpoint is acted on, before its arrival goes out)."""

    def __init__(self, after: int, seconds: float) -> None:
        self.after, self.seconds, self.until = after, seconds, -1.0
        self.mock: Any = None
        self.dropped = 0

    def active(self, now: float) -> bool:
        if self.until < 0 and self.mock.counters.setpoints_accepted >= self.after:
            self.until = now + self.seconds
        return 0 <= now < self.until

    def factory(self, sock: Any) -> Any:
        from sim.sitl.server import Link

        cut = self

        class CutLink(Link):
            def send(self, data: bytes, addr: Any, now: float) -> None:
                if cut.active(now):
                    cut.dropped += 1
                    return
                super().send(data, addr, now)

        return CutLink(sock)

    def rx(self, data: bytes, addr: Any, now: float) -> bytes | None:
        return None if self.active(now) else data


def _fly_cut(tmp: Path, backend: str, name: str, monkeypatch: Any, cut: _Cut | None) -> Any:
    from planner.flight import connect as fc
    from planner.flight.loop import FlyOptions, fly
    from planner.mission import parse_mission
    from sim.sitl import MockAutopilot

    text = MISSION.format(backend=backend).replace(
        "safety: {max_alt_m: 60}",
        "safety: {max_alt_m: 60, link_timeout_s: 0.5, link_loss_action: hold}",
    )
    text = text.replace("step_budget: 1200", "step_budget: 500")
    mission = parse_mission(text, source="cut.yaml")

    def start_mock(m: Any, flavour: Any = None, mode: Any = None, in_process: bool = False):
        mk = MockAutopilot(
            m.truth_map(),
            m.geo_frame(),
            flavour="px4",
            instant=True,
            sysid=1,
            link_factory=None if cut is None else cut.factory,
        )
        if cut is not None:
            cut.mock = mk
            mk.rx_filter = cut.rx
        mk.start_in_thread("127.0.0.1:0")
        return mk, mk.url

    monkeypatch.setattr(fc, "start_mock", start_mock)
    res = fly(mission, FlyOptions(log_dir=str(tmp / name), quiet=True, no_kb=True))
    steps = [r for r in read_decision_log(tmp / name / "decisions.jsonl") if r["type"] == "step"]
    keys = [(r["step"], r["action"], tuple(r["outcome"]["cell"]), tuple(r["found"])) for r in steps]
    return res, keys


@pytest.mark.parametrize("backend", BACKENDS)
def test_link_loss_mid_flight(tmp_path: Path, monkeypatch: Any, backend: str) -> None:
    from planner.flight.replay import load_flight, verify

    ref, ref_keys = _fly_cut(tmp_path, backend, "ref", monkeypatch, None)
    cut = _Cut(after=8, seconds=2.0)  # the flight takes about 22 steps
    res, keys = _fly_cut(tmp_path, backend, "cut", monkeypatch, cut)
    assert cut.dropped > 0
    assert keys == ref_keys  # no step twice, none lost, the same decisions and finds
    link = res.summary["link"]
    assert link["losses"] == 1 and link["time_without_link_s"] > 0.2
    assert [a["action"] for a in link["failsafe_actions"]] == ["hold"]
    v = verify(load_flight(tmp_path / "cut"))
    assert v.identical, v.message()


@pytest.mark.parametrize("backend,resume_backend", [("pymavlink", "mavsdk"), ("mavsdk", "mavsdk")])
def test_kill_9_then_resume(tmp_path: Path, backend: str, resume_backend: str) -> None:
    """The planner is killed mid-flight and resumed on the still-flying mock (in its own
    process), also with the other backend: steps 1..N once each, the tlog reads across, and the
    whole flight verifies."""
    import os
    import signal
    import subprocess
    import sys

    from planner.flight.connect import start_mock
    from planner.flight.replay import load_flight, verify
    from planner.mission import load_mission

    mfile = tmp_path / "m.yaml"
    text = MISSION.format(backend="pymavlink").replace("step_budget: 1200", "step_budget: 2000")
    mfile.write_text(text.replace("learner: {seed: 3", "learner: {name: sarsa_lambda, seed: 3"))
    mission = load_mission(mfile)
    mock, url = start_mock(mission, in_process=True)  # outlives the planner it serves
    logs = tmp_path / "flight"
    dlog = logs / "decisions.jsonl"
    env = {**os.environ, "PYTHONUNBUFFERED": "1"}
    fly_cmd = [sys.executable, "-m", "planner", "fly", "--quiet", "--arm"]

    def steps_logged() -> int:
        try:
            return dlog.read_bytes().count(b'{"type":"step"')
        except FileNotFoundError:
            return 0

    try:
        first = [*fly_cmd, "--mission", str(mfile), "--connect", url, "--log-dir", str(logs)]
        first.append("--no-kb")
        proc = subprocess.Popen(
            [*first, "--backend", backend], stdout=subprocess.PIPE, stderr=subprocess.PIPE, env=env
        )
        deadline = time.monotonic() + 60
        while steps_logged() < 200:
            assert proc.poll() is None, proc.communicate()[1].decode()[-2000:]
            assert time.monotonic() < deadline, "the flight did not get going"
            time.sleep(0.002)
        os.kill(proc.pid, signal.SIGKILL)
        proc.wait()
        n1 = steps_logged()
        res = subprocess.run(
            [*fly_cmd, "--resume", str(logs), "--backend", resume_backend],
            capture_output=True,
            text=True,
            env=env,
            timeout=120,
        )
        assert res.returncode == 0, res.stderr[-3000:]
    finally:
        mock.stop()
    recs = list(read_decision_log(dlog))
    steps = [r for r in recs if r["type"] == "step"]
    assert [r["step"] for r in steps] == list(range(1, len(steps) + 1)) and len(steps) > n1
    assert [r["after_step"] for r in recs if r["type"] == "resume"] == [n1]
    reader = read_tlog(logs / "flight.tlog")
    seen = Counter(r.direction for r in reader)
    assert reader.error is None and seen["in"] > 100 and seen["out"] > 100
    v = verify(load_flight(logs))
    assert v.identical, v.message()


# ----------------------------------------------------------------------------------------------
# the bridge contract, one vehicle at a time


@pytest.mark.parametrize("backend", BACKENDS)
def test_gates_refuse_without_traffic(tmp_path: Path, mock: Any, backend: str) -> None:
    v = _vehicle(backend, mock, tmp_path, known_blocked=[(1, 0)])
    try:
        v.prepare(15.0)
        assert v.cell == (0, 0)
        before = v.counters["setpoints"]
        for target, reason in (
            ((-1, 0), "off_grid"),
            ((0, -1), "off_grid"),
            ((1, 0), "known_blocked"),
            ((0, 1), ""),  # allowed: a move
        ):
            out = v.goto_cell(*target)
            assert out.reason == reason, (target, out)
            if reason:
                assert out.blocked and not out.moved and not out.sent
        assert v.counters["setpoints"] == before + 1  # only the allowed move sent anything
        assert v.counters["gate_refusals"] == {"off_grid": 2, "known_blocked": 1}
        # the mock's obstacle north of (1, 1) is sensed at the arrival, then gated
        out = v.goto_cell(1, 1)
        assert out.moved and out.neighbours_blocked[0] and (1, 2) in v.sensed_blocked
        out = v.goto_cell(1, 2)
        assert out.reason == "sensed_blocked" and not out.sent
        # above the ceiling: never sent either
        v.safety = SafetyLimits(max_alt_m=10.0)
        out = v.goto_cell(0, 1)
        assert out.reason == "above_max_alt" and not out.sent
        assert v.counters["setpoints"] == before + 2
    finally:
        v.close()


@pytest.mark.parametrize("backend", BACKENDS)
def test_detection_reaches_the_planner(tmp_path: Path, mock: Any, backend: str) -> None:
    v = _vehicle(backend, mock, tmp_path)
    try:
        v.prepare(15.0)
        path = [(0, 1), (1, 1), (2, 1), (2, 2), (2, 3), (3, 3)]  # to the patient at (3, 3)
        for c in path:
            out = v.goto_cell(*c)
            assert out.moved and out.cell == c, out
        assert out.detections and v.found == {out.detections[0]: (3, 3)}
        assert v.sense().cell == (3, 3) and v.sense().detections == out.detections
        assert v.counters["detection_msgs"] >= 1
    finally:
        v.close()


@pytest.mark.parametrize("backend", BACKENDS)
def test_link_loss(tmp_path: Path, mock: Any, backend: str) -> None:
    s = BridgeSettings(speed_mps=float("inf"), arrival_base_s=0.2, max_retries=0, **FAST)
    v = _vehicle(backend, mock, tmp_path, settings=s, safety=SafetyLimits(link_timeout_s=1.0))
    try:
        v.prepare(15.0)
        assert v.link_ok() and v.last_heartbeat_age_s < 1.5
        mock.stop()
        time.sleep(0.3)  # what was already on its way has arrived: the link is silent now
        with pytest.raises(LinkLost):
            v.goto_cell(1, 1)
        time.sleep(1.1)
        assert not v.link_ok() and v.last_heartbeat_age_s >= 1.0
    finally:
        v.close()


@pytest.mark.parametrize("backend", BACKENDS)
def test_stalled_planner_ends_in_hold(tmp_path: Path, mock: Any, backend: str) -> None:
    s = BridgeSettings(speed_mps=float("inf"), arrival_base_s=0.5, watchdog_s=0.3, **FAST)
    v = _vehicle(backend, mock, tmp_path, settings=s)
    try:
        v.prepare(15.0)
        v.goto_cell(1, 1)
        assert mock.autopilot.mode == "OFFBOARD"
        time.sleep(1.2)  # the planner is silent: no setpoint may keep the vehicle in offboard
        assert v.counters["planner_stalls"] == 1
        assert mock.autopilot.mode == "HOLD"
        n = _out_setpoints(v)
        time.sleep(0.3)
        assert _out_setpoints(v) == n  # and nothing is streamed for the stalled planner
    finally:
        v.close()


# ----------------------------------------------------------------------------------------------
# what only the MAVSDK backend has to make up for


def test_mavsdk_resumes_offboard_after_a_stall(tmp_path: Path, mock: Any) -> None:
    s = BridgeSettings(speed_mps=float("inf"), arrival_base_s=0.5, watchdog_s=0.3, **FAST)
    v = _vehicle("mavsdk", mock, tmp_path, settings=s)
    try:
        v.prepare(15.0)
        time.sleep(0.8)
        assert mock.autopilot.mode == "HOLD" and v.counters["watchdog_pauses"] == 1
        out = v.goto_cell(1, 1)  # the planner is back: offboard again, from the HOLD we left
        assert out.moved and out.cell == (1, 1)
        assert mock.autopilot.mode == "OFFBOARD" and v.counters["offboard_resumes"] == 1
    finally:
        v.close()


def test_mavsdk_does_not_take_control_back(tmp_path: Path, mock: Any) -> None:
    s = BridgeSettings(speed_mps=float("inf"), arrival_base_s=0.5, watchdog_s=0.3, **FAST)
    v = _vehicle("mavsdk", mock, tmp_path, settings=s)
    try:
        v.prepare(15.0)
        time.sleep(0.8)
        v.action.return_to_launch()  # someone else commands RTL during the stall
        v.wait_until(lambda: v.mode == "RTL", 3.0, "RTL")
        with pytest.raises(BridgeError, match="someone else has control"):
            v.goto_cell(1, 1)
    finally:
        v.close()


@pytest.mark.parametrize("backend", BACKENDS)
def test_signed_link(tmp_path: Path, backend: str, capsys: pytest.CaptureFixture[str]) -> None:
    # a mock that drops every unsigned or wrongly signed frame: only a signed client can fly
    from sim.sitl import MockAutopilot

    key = bytes(range(32))
    gm = parse_map(PICTURE)
    geo = GeoFrame(36.2025, 36.1606, 90.0, 10.0, gm.width, gm.height)
    m = MockAutopilot(gm, geo, flavour="px4", instant=True, seed=0, sysid=1, signing_key=key)
    m.start_in_thread("127.0.0.1:0")
    m.geo = geo  # type: ignore[attr-defined]
    try:
        v = _vehicle(backend, m, tmp_path, signing_key=key)
        try:
            v.prepare(15.0)
            assert v.goto_cell(0, 1).moved
            assert v.link.signing_counts["good"] > 0  # what came in was checked
        finally:
            v.close()
        assert m.counters.sig_good > 0 and m.counters.sig_unsigned == 0
        assert m.counters.sig_bad == 0 and m.counters.sig_replay == 0
        if backend == "mavsdk":  # said at start, never silently
            assert "MAVSDK has no MAVLink signing" in capsys.readouterr().err
        # every packet we sent is signed, MAVSDK's too (incompat flag 0x01 in the .tlog)
        raw = (tmp_path / "v.tlog").read_bytes()
        outs = [r for r in read_tlog(tmp_path / "v.tlog") if r.direction == "out"]
        assert outs and all(raw[r.offset + 8 + 2] & 0x01 for r in outs)
        # a wrong key: the vehicle never answers, a clear error
        with pytest.raises(BridgeError, match="no heartbeat"):
            _connect(backend)(m.url, geo, signing_key=bytes(32), heartbeat_timeout_s=1.5)
    finally:
        m.stop()


def test_mavsdk_is_px4_only(tmp_path: Path) -> None:
    from bridge.mavsdk_backend import connect_mavsdk_vehicle
    from sim.sitl import MockAutopilot

    gm = parse_map(PICTURE)
    geo = GeoFrame(36.2025, 36.1606, 90.0, 10.0, gm.width, gm.height)
    with pytest.raises(BridgeError, match="PX4 only"):
        connect_mavsdk_vehicle("udpout:127.0.0.1:9", geo, flavour="ardupilot")
    m = MockAutopilot(gm, geo, flavour="ardupilot", instant=True, seed=0, sysid=1)
    m.start_in_thread("127.0.0.1:0")
    try:
        with pytest.raises(BridgeError, match="PX4 only"):
            connect_mavsdk_vehicle(m.url, geo, heartbeat_timeout_s=2)
    finally:
        m.stop()


def test_split_packets() -> None:
    from bridge.mavlink import Link, mavlink  # noqa: F401
    from bridge.mavsdk_backend import split_packets

    mav = mavlink.MAVLink(None, srcSystem=255, srcComponent=190)
    a = mav.heartbeat_encode(6, 8, 0, 0, 4).pack(mav)
    b = mav.command_long_encode(1, 1, 400, 0, 1, 0, 0, 0, 0, 0, 0).pack(mav)
    got = split_packets(bytes(a + b) + b"\x01\x02")
    assert [m for m, _ in got] == [0, 76, -1]
    assert got[0][1] == bytes(a) and got[1][1] == bytes(b)


def test_mavsdk_url_spellings() -> None:
    from bridge.mavsdk_backend import to_link_url

    assert to_link_url("udpin://0.0.0.0:14540") == "udpin:0.0.0.0:14540"
    assert to_link_url("udp://:14540") == "udpin:0.0.0.0:14540"
    assert to_link_url("udpout://127.0.0.1:14560") == "udpout:127.0.0.1:14560"
    assert to_link_url("tcpout://10.0.0.2:5760") == "tcp:10.0.0.2:5760"
    assert to_link_url("serial:///dev/ttyUSB0:57600") == "/dev/ttyUSB0:57600"
    assert to_link_url("udpout:127.0.0.1:14560") == "udpout:127.0.0.1:14560"


def test_mavsdk_flies_a_mavsdk_style_url(tmp_path: Path, mock: Any) -> None:
    from bridge.mavsdk_backend import connect_mavsdk_vehicle

    url = mock.url.replace("udpout:", "udpout://")
    v = connect_mavsdk_vehicle(url, mock.geo, arm=True, heartbeat_timeout_s=2)
    try:
        v.prepare(15.0)
        assert v.goto_cell(0, 1).moved
    finally:
        v.close()


# ----------------------------------------------------------------------------------------------
# parity: restore, tlog append, detections by reported position, the mode watch


@pytest.mark.parametrize("backend", BACKENDS)
def test_restore_and_a_find_reported_elsewhere(tmp_path: Path, mock: Any, backend: str) -> None:
    """``restore`` (a resumed flight): the sensed cells gate without traffic, and a patient
    found before at another cell stays there: its report at (3, 3) is ignored and counted."""
    v = _vehicle(backend, mock, tmp_path)
    try:
        v.prepare(15.0)
        pid = int(mock.autopilot.patient_of[3 * mock.geo.width + 3])
        assert pid >= 0
        v.restore(sensed_blocked=[(1, 0)], detections=[((0, 1), pid)])
        out = v.goto_cell(1, 0)
        assert out.reason == "sensed_blocked" and not out.sent
        for c in [(0, 1), (1, 1), (2, 1), (2, 2), (2, 3), (3, 3)]:
            out = v.goto_cell(*c)
            assert out.moved and out.cell == c, out
        assert out.detections == [] and v.found == {pid: (0, 1)}
        assert v.counters["detections_elsewhere"] >= 1
        assert v.sense().detections == []
    finally:
        v.close()


@pytest.mark.parametrize("backend", BACKENDS)
def test_tlog_append(tmp_path: Path, mock: Any, backend: str) -> None:
    log = tmp_path / "a.tlog"
    counts = []
    for append in (False, True):
        v = _connect(backend)(
            mock.url, mock.geo, tlog=log, tlog_append=append, heartbeat_timeout_s=5.0
        )
        time.sleep(0.3)
        v.close()
        counts.append([r.timestamp_us for r in read_tlog(log)])
    first, both = counts
    assert len(both) > len(first) > 0 and both[: len(first)] == first


def _other_gcs_hold(url: str, main: int = 4, sub: int = 3) -> None:
    """A second ground station (system 254, its own socket) puts the vehicle in HOLD (PX4 main
    mode 4, sub 3; OFFBOARD is main 6)."""
    from pymavlink import mavutil

    gcs = mavutil.mavlink_connection(url, source_system=254, source_component=190)
    try:
        for _ in range(3):
            gcs.mav.command_long_send(1, 1, 176, 0, 1 | 128, main, sub, 0, 0, 0, 0)
            time.sleep(0.05)
    finally:
        gcs.close()


def _pump_until(v: Any, pred: Any, seconds: float) -> bool:
    end = time.monotonic() + seconds
    while not pred() and time.monotonic() < end:
        v.pump(0.1)
    return bool(pred())


@pytest.mark.parametrize("backend", BACKENDS)
def test_pilot_hands_back_with_the_mode_switch(tmp_path: Path, mock: Any, backend: str) -> None:
    """PX4 takes OFFBOARD only with a live setpoint stream: while the other GCS has the vehicle
    the bridge keeps one, holding where the vehicle is, so switching back to OFFBOARD works and
    the vehicle stays put (longer than the watchdog: a flight waiting for the hand-back pumps)."""
    v = _vehicle(backend, mock, tmp_path)
    try:
        v.prepare(15.0)
        assert v.goto_cell(0, 1).moved and v.goto_cell(1, 1).moved
        _other_gcs_hold(mock.url)
        assert _pump_until(v, lambda: v.mode_left_by_vehicle == "HOLD", 3.0)
        wd = v.settings.watchdog_s or 0.0
        _pump_until(v, lambda: False, wd + 0.5)  # the operator takes a while
        assert v.counters["stream_standby_setpoints"] > 0
        _other_gcs_hold(mock.url, main=6, sub=0)  # the pilot's switch back to OFFBOARD
        assert _pump_until(v, lambda: mock.autopilot.mode == "OFFBOARD", 3.0), mock.autopilot.mode
        assert v.sense().cell == (1, 1)  # held where the pilot left it
        v.prepare(15.0)  # the flight takes it back (TakeoverWatch does this on the hand-back)
        assert v.in_setpoint_mode and v.goto_cell(2, 1).moved
    finally:
        v.close()


@pytest.mark.parametrize("backend", BACKENDS)
def test_mode_changed_by_another_gcs(tmp_path: Path, mock: Any, backend: str) -> None:
    from bridge.errors import ModeChanged

    v = _vehicle(backend, mock, tmp_path)
    try:
        v.prepare(15.0)
        assert v.goto_cell(0, 1).moved and v.in_setpoint_mode
        _other_gcs_hold(mock.url)
        end = time.monotonic() + 3.0
        while v.mode_left_by_vehicle is None and time.monotonic() < end:
            v.pump(0.1)
        assert v.mode_left_by_vehicle == "HOLD" and not v.in_setpoint_mode
        time.sleep(0.2)  # MAVSDK's own stream ends when the heartbeat leaves offboard
        n = _out_setpoints(v)
        with pytest.raises(ModeChanged) as ei:
            v.goto_cell(1, 1)
        assert ei.value.mode == "HOLD"
        time.sleep(0.4)
        assert _out_setpoints(v) == n  # nothing streamed or sent over the other GCS's HOLD
        assert mock.autopilot.mode == "HOLD" and v.counters["mode_changes_by_vehicle"] == 1
        v.prepare(15.0)  # the operator hands control back
        assert v.in_setpoint_mode and v.goto_cell(1, 1).moved
    finally:
        v.close()
