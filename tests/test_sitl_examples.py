"""The two example scripts fly the mock unchanged: MAVSDK offboard (PX4 flavour) and a plain
pymavlink GUIDED script (ArduPilot flavour)."""

from __future__ import annotations

import importlib.util
import subprocess
import sys
from pathlib import Path

import pytest

from bridge.geo import GeoFrame
from sim.sitl import MockAutopilot
from sim.textmap import parse_map

EXAMPLES = Path(__file__).resolve().parent.parent / "examples"
PICTURE = """
.....
.##..
.#...
S....
"""


def load(name: str):
    spec = importlib.util.spec_from_file_location(name, EXAMPLES / f"{name}.py")
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod


@pytest.fixture
def world():
    m = parse_map(PICTURE)
    return m, GeoFrame(47.0, 8.0, 400.0, 10.0, m.width, m.height)


def test_mavsdk_offboard_example_flies_the_px4_mock(world):
    mk = MockAutopilot(*world, flavour="px4")
    port = mk.start_in_thread()
    try:
        n, e, d = load("mavsdk_offboard").main(f"udpout://127.0.0.1:{port}")
    finally:
        mk.stop()
    assert (round(n, 3), round(e, 3), round(d, 3)) == (10.0, 0.0, -10.0)
    c = mk.counters
    assert c.setpoints_accepted >= 1 and c.moves == 1 and c.failsafes == 0
    assert mk.autopilot.cell() == (0, 1) and not mk.autopilot.armed  # it landed at the end


def test_pymavlink_guided_example_flies_the_ardupilot_mock(world):
    mk = MockAutopilot(*world, flavour="ardupilot")
    port = mk.start_in_thread()
    try:
        # as a user runs it: its own process, MAVLINK20 set inside the script
        out = subprocess.run(
            [sys.executable, str(EXAMPLES / "pymavlink_guided.py"), f"udpout:127.0.0.1:{port}"],
            capture_output=True,
            text=True,
            timeout=60,
        )
    finally:
        mk.stop()
    assert out.returncode == 0, out.stderr
    assert "mode STABILIZE" in out.stdout
    assert "position: north 10.0 m, east 0.0 m, down -10.0 m, mode GUIDED" in out.stdout
    assert mk.counters.moves == 1 and mk.autopilot.mode == "RTL"
