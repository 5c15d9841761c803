"""`planner replay`: summary, PNG map, --verify (identical, and the first differing step of a
tampered log), --to re-streaming to a local UDP listener, bare .tlog input, clear errors."""

from __future__ import annotations

import json
import shutil
import socket
import threading
from pathlib import Path

import pytest
from helpers import TEST_PICTURE_YAML

from planner.cli import main

MISSION = (
    """\
name: replay
area:
  origin: {lat: 36.2025, lon: 36.1606, alt_m: 90}
  cell_m: 10
  width: 8
  height: 6
truth:
"""
    + TEST_PICTURE_YAML
    + """\
learner: {name: sarsa_lambda, seed: 11, epsilon: 0.2}  # the default is the explorer
knowledge_base: kb.npz
search: {step_budget: 400, strategy: breadth_first, leg_steps: 50}
safety: {max_alt_m: 60}
"""
)


@pytest.fixture(scope="module")
def flight(tmp_path_factory: pytest.TempPathFactory) -> Path:
    d = tmp_path_factory.mktemp("replay")
    m = d / "m.yaml"
    m.write_text(MISSION)
    # a first (depth-first) flight fills the knowledge base, so the recorded one uses SR
    first = d / "first.yaml"
    first.write_text(
        MISSION.replace("strategy: breadth_first", "strategy: depth_first")
        .replace("seed: 11", "seed: 3")
        .replace("step_budget: 400", "step_budget: 1500")
    )
    assert main(["fly", "--quiet", "--mission", str(first), "--log-dir", str(d / "first")]) == 0
    from planner.knowledge import KnowledgeBase

    assert len(KnowledgeBase.load(d / "kb.npz")) == 1
    assert (
        main(["fly", "--quiet", "--mission", str(m), "--log-dir", str(d / "log"), "--seed", "12"])
        == 0
    )
    return d / "log"


def _copy(flight: Path, tmp_path: Path) -> Path:
    dst = tmp_path / "copy"
    shutil.copytree(flight, dst)
    return dst


def test_summary_and_png(flight: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    png = tmp_path / "map.png"
    assert main(["replay", str(flight), "--png", str(png)]) == 0
    out = capsys.readouterr().out
    s = json.loads((flight / "summary.json").read_text())
    assert f"patients found   {s['patients_found']}" in out
    assert f"steps            {s['steps']} " in out
    assert "telemetry" in out and "SET_POSITION_TARGET_LOCAL_NED" in out
    assert png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n" and png.stat().st_size > 10_000
    assert main(["replay", str(flight), "--json", "--no-png"]) == 0
    js = json.loads(capsys.readouterr().out)
    assert js["steps"] == s["steps"] and js["tlog"]["to_vehicle"] > 0


def test_bare_tlog(flight: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    t = tmp_path / "alone.tlog"
    shutil.copy(flight / "flight.tlog", t)
    assert main(["replay", str(t)]) == 0
    out = capsys.readouterr().out
    assert "telemetry" in out and (tmp_path / "flight.png").exists()


def test_verify_identical(flight: Path, capsys: pytest.CaptureFixture[str]) -> None:
    settings = json.loads((flight / "settings.json").read_text())
    assert settings["kb_before"] == "kb_before.npz"  # the SR table came from a non-empty KB
    assert main(["replay", str(flight), "--verify", "--no-png"]) == 0
    assert "verify: identical" in capsys.readouterr().out


def _tamper(log: Path, step: int, field: str, fn) -> None:
    p = log / "decisions.jsonl"
    lines = p.read_text().splitlines()
    for i, ln in enumerate(lines):
        rec = json.loads(ln)
        if rec.get("type") == "step" and rec["step"] == step:
            fn(rec)
            lines[i] = json.dumps(rec)
            break
    else:
        raise AssertionError(f"no step {step}")
    p.write_text("\n".join(lines) + "\n")
    del field


def test_verify_tampered_action(
    flight: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    log = _copy(flight, tmp_path)
    _tamper(log, 77, "action", lambda r: r.update(action=(r["action"] + 1) % 4))
    assert main(["replay", str(log), "--verify", "--no-png"]) == 1
    assert "verify: differs at step 77:" in capsys.readouterr().out


def test_verify_tampered_observation(
    flight: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    # a different reward at step 30 changes the Q values behind a later decision
    log = _copy(flight, tmp_path)
    _tamper(log, 30, "outcome", lambda r: r["outcome"].update(detections=[5]))
    assert main(["replay", str(log), "--verify", "--no-png"]) == 1
    out = capsys.readouterr().out
    step = int(out.split("differs at step ")[1].split(":")[0])
    assert step > 30


def test_verify_other_kb_differs(
    flight: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    log = _copy(flight, tmp_path)
    from planner.knowledge import KnowledgeBase

    KnowledgeBase(8, 6).save(log / "kb_before.npz")  # an empty KB: no SR term
    assert main(["replay", str(log), "--verify", "--no-png"]) == 1
    assert "differs at step" in capsys.readouterr().out


def test_restream_to_udp_listener(flight: Path, capsys: pytest.CaptureFixture[str]) -> None:
    from bridge.mavlink import mavlink
    from bridge.tlog import IN, read_tlog

    want = sum(1 for r in read_tlog(flight / "flight.tlog") if r.direction == IN)
    sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    sock.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, 1 << 22)
    sock.bind(("127.0.0.1", 0))
    sock.settimeout(0.5)
    port = sock.getsockname()[1]
    got: list[object] = []

    def listen() -> None:
        parser = mavlink.MAVLink(None)
        parser.robust_parsing = True
        while True:
            try:
                data = sock.recv(65536)
            except TimeoutError:
                return
            got.extend(m for m in parser.parse_buffer(data) or [] if m.get_type() != "BAD_DATA")

    th = threading.Thread(target=listen)
    th.start()
    try:
        # 20x the recorded pace (a fraction of a second for this flight)
        assert (
            main(["replay", str(flight), "--no-png", "--to", f"127.0.0.1:{port}", "--speed", "20"])
            == 0
        )
    finally:
        th.join()
        sock.close()
    out = capsys.readouterr().out
    assert f"re-streamed {want} vehicle messages" in out
    assert len(got) >= 0.99 * want  # loopback UDP: nothing should be lost
    types = {m.get_type() for m in got}
    assert {"HEARTBEAT", "LOCAL_POSITION_NED"} <= types
    assert all(m.get_srcSystem() != 255 for m in got)  # only the vehicle's side


@pytest.mark.parametrize(
    "args, fragment",
    [
        (["/nonexistent/flight"], "no such flight log"),
        (["--speed", "-1", "--to", "127.0.0.1:9"], "--speed"),
        (["--to", "bogus://x"], "bogus://x"),
    ],
)
def test_replay_errors(
    flight: Path, capsys: pytest.CaptureFixture[str], args: list[str], fragment: str
) -> None:
    argv = (
        ["replay", "--no-png", *args]
        if args[0].startswith("/")
        else ["replay", str(flight), "--no-png", *args]
    )
    assert main(argv) == 2
    err = [ln for ln in capsys.readouterr().err.splitlines() if ln.strip()]
    assert len(err) == 1 and fragment in err[0], err


def test_killed_flight_log(
    flight: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    # as after kill -9: no summary, the last line torn mid-write
    log = _copy(flight, tmp_path)
    (log / "summary.json").unlink()
    lines = (log / "decisions.jsonl").read_text().splitlines()[:101]
    (log / "decisions.jsonl").write_text("\n".join(lines) + "\n" + lines[-1][:25])
    assert main(["replay", str(log), "--verify", "--no-png"]) == 0
    out = capsys.readouterr().out
    assert "steps            100 " in out and "interrupted" in out
    assert "identical: all 100 recorded decisions" in out and "log ends before" in out


def test_verify_final_q(flight: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    import numpy as np

    assert main(["replay", str(flight), "--verify", "--no-png"]) == 0
    assert "final Q-table identical" in capsys.readouterr().out
    log = _copy(flight, tmp_path)
    q = np.load(log / "q_final.npy")
    q[3, 1] += 1e-12
    np.save(log / "q_final.npy", q)
    assert main(["replay", str(log), "--verify", "--no-png"]) == 1
    assert "final Q-table differs" in capsys.readouterr().out
