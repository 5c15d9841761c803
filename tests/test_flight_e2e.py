"""End-to-end flights: `planner fly` against the built-in mock over real MAVLink (UDP loopback)
in both flavours; logs, the knowledge base, and the clear errors for a bad URL, a silent
endpoint and a real vehicle without --arm."""

from __future__ import annotations

import json
import socket
from pathlib import Path

import pytest
from helpers import TEST_PICTURE_YAML, mavlogdump

from planner.cli import main
from planner.flight.decision_log import read_decision_log
from planner.knowledge import KnowledgeBase

MISSION = (
    """\
name: e2e
area:
  origin: {{lat: 36.2025, lon: 36.1606, alt_m: 90}}
  cell_m: 10
  width: 8
  height: 6
flight: {{altitude_m: 15, speed_mps: 5}}
truth:
"""
    + TEST_PICTURE_YAML
    + """\
  flavour: {flavour}
learner: {{name: sarsa_lambda, seed: 3, epsilon: 0.2}}  # the default is the explorer
knowledge_base: kb.npz
search: {{step_budget: {budget}, strategy: {strategy}, leg_steps: 60}}
safety: {{max_alt_m: 60}}
"""
)


def write_mission(
    tmp: Path, flavour: str = "px4", budget: int = 1500, strategy: str = "depth_first"
) -> Path:
    p = tmp / f"m_{flavour}_{strategy}.yaml"
    p.write_text(MISSION.format(flavour=flavour, budget=budget, strategy=strategy))
    return p


def fly(args: list[str], capsys: pytest.CaptureFixture[str]) -> tuple[int, str, str]:
    rc = main(["fly", "--quiet", *args])
    cap = capsys.readouterr()
    return rc, cap.out, cap.err


@pytest.mark.parametrize("flavour", ["px4", "ardupilot"])
def test_fly_mock(tmp_path: Path, capsys: pytest.CaptureFixture[str], flavour: str) -> None:
    m = write_mission(tmp_path, flavour)
    logs = tmp_path / "log1"
    rc, out, err = fly(["--mission", str(m), "--log-dir", str(logs)], capsys)
    assert rc == 0, err
    assert "patients found" in out and "first patient" in out
    s = json.loads((logs / "summary.json").read_text())
    assert s["patients_found"] >= 1 and s["end_reason"] in ("all_found", "budget")
    assert (s["end_reason"] == "all_found") == (s["patients_found"] == 2)
    assert 0 < s["steps_to_first_patient"] <= s["steps"] <= 1500
    assert s["distance_m"] == 10 * s["cells_moved"]

    # decision log: one record per step, finds recorded, Q values and draws present
    recs = list(read_decision_log(logs / "decisions.jsonl"))
    steps = [r for r in recs if r["type"] == "step"]
    assert recs[0]["type"] == "header" and recs[-1]["type"] == "summary"
    assert len(steps) == s["steps"]
    assert sum(len(r["found"]) for r in steps) == s["patients_found"]
    assert all(r["reward"] == 2.0 for r in steps if r["found"])
    d = steps[0]["decision"]
    assert len(d["q"]) == 4 and 0.0 <= d["u_explore"] < 1.0
    # mission + settings copied
    assert (logs / "mission.yaml").read_text() == m.read_text()
    settings = json.loads((logs / "settings.json").read_text())
    assert settings["flight"]["learner_seed"] == 3 and settings["vehicle"] == "mock"
    assert settings["flavour"] == flavour

    # the tlog has both directions and mavlogdump.py reads it
    dump = mavlogdump(
        logs / "flight.tlog",
        "HEARTBEAT,SET_POSITION_TARGET_LOCAL_NED,SET_POSITION_TARGET_GLOBAL_INT,NAMED_VALUE_INT",
        timeout=60,
    )
    assert dump.returncode == 0, dump.stderr
    assert "HEARTBEAT" in dump.stdout and "NAMED_VALUE_INT" in dump.stdout
    assert "SET_POSITION_TARGET" in dump.stdout

    # the knowledge base was created with the flight's best trajectory; a second flight grows it
    kb = KnowledgeBase.load(tmp_path / "kb.npz", 8, 6)
    assert len(kb) == 1 and kb.trajectories[0].source == "flight"
    assert kb.trajectories[0].env_return == 2.0 * s["patients_found"]
    rc, out, err = fly(
        ["--mission", str(m), "--log-dir", str(tmp_path / "log2"), "--seed", "4"], capsys
    )
    assert rc == 0, err
    assert len(KnowledgeBase.load(tmp_path / "kb.npz", 8, 6)) == 2
    assert "1 -> 2 trajectories" in out


def test_breadth_first_and_overrides(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    m = write_mission(tmp_path, "px4", budget=5000, strategy="breadth_first")
    logs = tmp_path / "bf"
    rc, out, err = fly(
        ["--mission", str(m), "--log-dir", str(logs), "--steps", "300", "--no-kb"], capsys
    )
    assert rc == 0, err
    s = json.loads((logs / "summary.json").read_text())
    assert s["steps"] <= 300 and s["kb"] is None
    if s["end_reason"] == "budget":
        assert s["steps"] == 300
    assert s["legs"] >= 2 and s["return_steps"] > 0
    assert not (tmp_path / "kb.npz").exists()


def test_log_dir_reuse_refused(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    m = write_mission(tmp_path)
    logs = tmp_path / "once"
    assert fly(["--mission", str(m), "--log-dir", str(logs), "--no-kb"], capsys)[0] == 0
    rc, _, err = fly(["--mission", str(m), "--log-dir", str(logs), "--no-kb"], capsys)
    assert rc == 2 and "already holds a flight" in err


def _one_line(err: str) -> str:
    lines = [ln for ln in err.splitlines() if ln.strip()]
    assert len(lines) == 1, lines
    return lines[0]


def test_wrong_url(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    m = write_mission(tmp_path)
    rc, _, err = fly(
        ["--mission", str(m), "--log-dir", str(tmp_path / "x"), "--connect", "bogus://nowhere"],
        capsys,
    )
    assert rc == 2
    line = _one_line(err)
    assert "bogus://nowhere" in line and "udpin:" in line


def test_silent_endpoint(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    m = write_mission(tmp_path)
    quiet = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)  # receives, never answers
    quiet.bind(("127.0.0.1", 0))
    port = quiet.getsockname()[1]
    try:
        url = f"udpout:127.0.0.1:{port}"
        rc, _, err = fly(
            [
                "--mission",
                str(m),
                "--log-dir",
                str(tmp_path / "x"),
                "--connect",
                url,
                "--heartbeat-timeout",
                "0.5",
            ],
            capsys,
        )
    finally:
        quiet.close()
    assert rc == 2
    line = _one_line(err)
    assert "no heartbeat" in line and str(port) in line
    # nothing flew: the directory can be used again
    assert not (tmp_path / "x" / "decisions.jsonl").exists()


def test_real_vehicle_needs_arm(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    from planner.mission import load_mission
    from sim.sitl import MockAutopilot

    m = write_mission(tmp_path)
    mission = load_mission(m)
    mock = MockAutopilot(mission.truth_map(), mission.geo_frame(), flavour="px4")
    mock.start_in_thread("127.0.0.1:0")
    try:
        rc, _, err = fly(
            [
                "--mission",
                str(m),
                "--log-dir",
                str(tmp_path / "x"),
                "--no-kb",
                "--connect",
                mock.url,
            ],
            capsys,
        )
        assert rc == 2
        assert "--arm" in _one_line(err)
        rc, out, err = fly(
            [
                "--mission",
                str(m),
                "--log-dir",
                str(tmp_path / "y"),
                "--no-kb",
                "--connect",
                mock.url,
                "--arm",
                "--steps",
                "50",
            ],
            capsys,
        )
        assert rc == 0, err
        settings = json.loads((tmp_path / "y" / "settings.json").read_text())
        assert settings["vehicle"] == mock.url
    finally:
        mock.stop()


def test_flight_benchmark_smoke() -> None:
    from planner.flight.bench import flight_benchmark, format_benchmark

    r = flight_benchmark(steps=300, mock="thread", log=False)
    assert r["steps"] == 300 and r["setpoints"] + r["bumps_without_traffic"] == 300
    assert r["steps_per_s"] > 0 and r["arrival_ms"]["p99"] >= r["arrival_ms"]["p50"] > 0
    assert "steps/s" in format_benchmark(r)


def test_progress_line_on_a_tty(tmp_path: Path) -> None:
    import io

    from planner.flight.loop import FlyOptions, fly
    from planner.mission import load_mission

    class Tty(io.StringIO):
        def isatty(self) -> bool:
            return True

    out = Tty()
    fly(
        load_mission(write_mission(tmp_path)),
        FlyOptions(log_dir=str(tmp_path / "p"), no_kb=True, steps=200, stream=out),
    )
    text = out.getvalue()
    assert "\rstep " in text and "found " in text and "steps/s" in text
    assert "\n" not in text.split("flight e2e")[0].rstrip("\n")  # one updating line


def test_option_conflicts_and_missing_truth(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    m = write_mission(tmp_path)
    rc, _, err = fly(
        ["--mission", str(m), "--connect", "udpout:127.0.0.1:9", "--flavour", "px4"], capsys
    )
    assert rc == 2 and "--flavour" in _one_line(err)
    nt = tmp_path / "no_truth.yaml"
    nt.write_text("area: {origin: {lat: 1, lon: 2}, cell_m: 5, width: 4, height: 4}\n")
    rc, _, err = fly(["--mission", str(nt), "--log-dir", str(tmp_path / "nt")], capsys)
    assert rc == 2 and "truth" in _one_line(err) and not (tmp_path / "nt").exists()
    rc, _, err = fly(["--mission", str(m), "--steps", "0"], capsys)
    assert rc == 2 and "--steps" in _one_line(err)


@pytest.mark.parametrize("name", ["quake_a", "quake_dynamic", "quake_large"])
def test_shipped_missions_fly(
    tmp_path: Path, capsys: pytest.CaptureFixture[str], name: str
) -> None:
    root = Path(__file__).resolve().parents[1]
    logs = tmp_path / name
    rc, out, err = fly(
        [
            "--mission",
            str(root / "missions" / f"{name}.yaml"),
            "--log-dir",
            str(logs),
            "--steps",
            "120",
            "--kb",
            str(tmp_path / "kb.npz"),
        ],
        capsys,
    )
    assert rc == 0, err
    s = json.loads((logs / "summary.json").read_text())
    assert s["steps"] == 120 or s["end_reason"] == "all_found"
    assert main(["replay", str(logs), "--verify", "--no-png"]) == 0


def test_explorer_flight_and_kb(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    m = tmp_path / "explorer.yaml"
    m.write_text(
        MISSION.format(flavour="ardupilot", budget=1500, strategy="depth_first").replace(
            "learner: {name: sarsa_lambda, seed: 3, epsilon: 0.2}",
            "learner: {name: explorer, seed: 3}",
        )
    )
    logs = tmp_path / "ex"
    rc, out, err = fly(["--mission", str(m), "--log-dir", str(logs)], capsys)
    assert rc == 0, err
    s = json.loads((logs / "summary.json").read_text())
    assert s["end_reason"] == "all_found" and s["patients_found"] == 2
    kb = KnowledgeBase.load(tmp_path / "kb.npz", 8, 6)
    assert len(kb) == 1 and kb.trajectories[0].protocol == "paper"
    assert kb.trajectories[0].env_return == 4.0
    assert main(["replay", str(logs), "--verify", "--no-png"]) == 0
    assert "identical" in capsys.readouterr().out


def test_signed_flight_from_the_mission(
    tmp_path: Path, capsys: pytest.CaptureFixture[str], monkeypatch: pytest.MonkeyPatch
) -> None:
    """``sitl.signing`` keys the built-in mock and the bridge alike; the summary reports the
    signing counts (the key itself is never written anywhere in the logs)."""
    secret = "correct horse battery staple"
    monkeypatch.setenv("QUAKE_TEST_SIGNING_KEY", secret)
    m = write_mission(tmp_path, "ardupilot", budget=300)
    m.write_text(m.read_text() + "sitl: {signing: {key_env: QUAKE_TEST_SIGNING_KEY}}\n")
    logs = tmp_path / "signed"
    rc, out, err = fly(["--mission", str(m), "--log-dir", str(logs), "--no-kb"], capsys)
    assert rc == 0, err
    s = json.loads((logs / "summary.json").read_text())
    sg = s["link"]["signing"]
    assert sg["good"] > 100 and sg["unsigned_accepted"] == 0
    assert "signing" in out
    for f in logs.iterdir():
        if f.is_file():
            assert secret.encode() not in f.read_bytes(), f
