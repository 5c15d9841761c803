"""``planner sitl``: from a mission or a map picture, options, errors, and a real run that a
pymavlink client connects to."""

from __future__ import annotations

import os
import select
import subprocess
import sys
import time
from pathlib import Path

import pytest

from planner.cli import main

ROOT = Path(__file__).resolve().parent.parent


@pytest.fixture
def picture(tmp_path: Path) -> Path:
    p = tmp_path / "tiny.txt"
    p.write_text("..P\n.#.\nS..\n")
    return p


def test_map_picture_runs_and_prints_how_to_connect(picture, capsys):
    rc = main(
        [
            "sitl",
            "--map",
            str(picture),
            "--bind",
            "127.0.0.1:0",
            "--duration",
            "0.3",
            "--flavour",
            "ardupilot",
        ]
    )
    out = capsys.readouterr().out
    assert rc == 0
    assert "..P\n.#.\nD..\n" in out  # the map with the drone on its start cell
    assert "ardupilot mock (instant)" in out and "connect with udpout:127.0.0.1:" in out
    assert "stopped; 0 setpoints accepted" in out


def test_mission_file_defaults(capsys):
    rc = main(
        [
            "sitl",
            "--mission",
            str(ROOT / "missions" / "quake_a.yaml"),
            "--bind",
            "127.0.0.1:0",
            "--duration",
            "0.2",
            "--speed",
            "3",
        ]
    )
    out = capsys.readouterr().out
    assert rc == 0 and "px4 mock (3 m/s), system 1" in out
    assert out.count("\n") > 20  # the 20 x 20 truth picture


@pytest.mark.parametrize(
    "args,needle",
    [
        (["--map", "/no/such/map.txt"], "cannot read map file"),
        (["--map", "{pic}", "--bind", "localhost:x"], "bad UDP address"),
        (["--map", "{pic}", "--speed", "0"], "--speed: must be > 0"),
        (["--map", "{pic}", "--cell-m", "-1"], "cell size"),
        (["--mission", "/no/such/mission.yaml"], "mission.yaml"),
    ],
)
def test_user_errors_exit_2_with_one_line(picture, capsys, args, needle):
    args = [a.replace("{pic}", str(picture)) for a in args]
    rc = main(["sitl", *args, "--duration", "0.1"])
    err = capsys.readouterr().err
    assert rc == 2 and needle in err and err.count("\n") == 1 and "Traceback" not in err


def test_planner_sitl_process_flies_for_a_pymavlink_client(picture):
    os.environ["MAVLINK20"] = "1"
    from pymavlink import mavutil

    proc = subprocess.Popen(
        [
            sys.executable,
            "-m",
            "planner",
            "sitl",
            "--map",
            str(picture),
            "--bind",
            "127.0.0.1:0",
            "--flavour",
            "ardupilot",
            "--quiet",
            "--duration",
            "20",
        ],
        stdout=subprocess.PIPE,
        text=True,
    )
    try:
        r, _, _ = select.select([proc.stdout], [], [], 30)
        line = proc.stdout.readline() if r else ""
        assert "connect with udpout:" in line, line
        url = line.split("connect with ")[1].split()[0]
        c = mavutil.mavlink_connection(url, source_system=255, source_component=190)
        c.mav.heartbeat_send(6, 8, 0, 0, 0)
        assert c.wait_heartbeat(timeout=5) is not None and c.flightmode == "STABILIZE"
        c.set_mode("GUIDED")
        c.arducopter_arm()
        c.mav.command_long_send(1, 1, 22, 0, 0, 0, 0, 0, 0, 0, 10)
        end = time.monotonic() + 5
        while time.monotonic() < end:
            m = c.recv_match(type="COMMAND_ACK", blocking=True, timeout=1)
            if m is not None and m.command == 22:
                assert m.result == 0
                break
        else:
            raise AssertionError("no takeoff ack")
        c.mav.set_position_target_local_ned_send(
            0, 1, 1, 1, 0xDF8, 10, 0, -10, 0, 0, 0, 0, 0, 0, 0, 0
        )
        m = c.recv_match(
            type="LOCAL_POSITION_NED",
            blocking=True,
            timeout=3,
            condition="LOCAL_POSITION_NED.x > 9",
        )
        assert m is not None and m.x == 10.0
        c.close()
    finally:
        proc.terminate()
        proc.wait(5)


GCS_MISSION = """\
area:
  origin: {lat: 36.2, lon: 36.1}
  cell_m: 10
  width: 3
  height: 3
truth:
  picture: |
    ..P
    .#.
    S..
sitl: {gcs_failsafe: land, gcs_timeout_s: 3}
"""


def _sitl_mock(monkeypatch: pytest.MonkeyPatch) -> dict:
    """Run ``planner sitl`` with MockAutopilot spied on: the keyword arguments it got."""
    import sim.sitl

    seen: dict = {}
    orig = sim.sitl.MockAutopilot

    def spy(*a, **kw):
        seen.update(kw)
        return orig(*a, **kw)

    monkeypatch.setattr(sim.sitl, "MockAutopilot", spy)
    return seen


@pytest.mark.parametrize(
    "extra,want",
    [
        ([], ("land", 3.0)),  # the mission's sitl.gcs_failsafe / gcs_timeout_s apply
        (["--gcs-failsafe", "rtl"], ("rtl", 3.0)),  # the command line overrides
        (["--gcs-timeout", "7"], ("land", 7.0)),
        (["--gcs-failsafe", "hold", "--gcs-timeout", "2"], ("hold", 2.0)),
    ],
)
def test_mission_gcs_failsafe_applies_command_line_overrides(
    tmp_path, capsys, monkeypatch, extra, want
):
    m = tmp_path / "gcs.yaml"
    m.write_text(GCS_MISSION)
    seen = _sitl_mock(monkeypatch)
    rc = main(["sitl", "--mission", str(m), "--bind", "127.0.0.1:0", "--duration", "0.1", *extra])
    out = capsys.readouterr().out
    assert rc == 0
    assert (seen["gcs_failsafe"], seen["gcs_timeout_s"]) == want
    assert f"GCS-loss failsafe {want[0]} after {want[1]:g} s" in out


def test_gcs_failsafe_off_without_mission_setting(picture, capsys, monkeypatch):
    seen = _sitl_mock(monkeypatch)
    rc = main(["sitl", "--map", str(picture), "--bind", "127.0.0.1:0", "--duration", "0.1"])
    assert rc == 0 and seen["gcs_failsafe"] is None and seen["gcs_timeout_s"] == 5.0
    assert "GCS-loss failsafe" not in capsys.readouterr().out


def test_bad_gcs_timeout_on_the_command_line_is_one_line(picture, capsys):
    rc = main(["sitl", "--map", str(picture), "--gcs-timeout", "0", "--duration", "0.1"])
    err = capsys.readouterr().err
    assert rc == 2 and "--gcs-timeout: must be > 0" in err and err.count("\n") == 1
