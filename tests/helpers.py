"""Helpers shared by the flight tests (pytest puts tests/ on the path: ``from helpers import``)."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

# the soak script's test map: one truth for the soak and the flight tests
from planner.flight.soak import TEST_PICTURE, TEST_PICTURE_YAML

__all__ = ["MAVLOGDUMP", "TEST_PICTURE", "TEST_PICTURE_YAML", "mavlogdump"]

MAVLOGDUMP = Path(sys.executable).parent / "mavlogdump.py"


def mavlogdump(tlog: Path, types: str, timeout: float) -> subprocess.CompletedProcess[str]:
    """pymavlink's ``mavlogdump.py --types TYPES`` over a .tlog (``types`` comma-separated)."""
    return subprocess.run(
        [sys.executable, str(MAVLOGDUMP), "--types", types, str(tlog)],
        capture_output=True,
        text=True,
        timeout=timeout,
    )


# A small instant-mock flight with two patients, shared by the link-loss and takeover tests.
_SMALL_FLIGHT = """\
name: {name}
area:
  origin: {{lat: 36.2025, lon: 36.1606, alt_m: 90}}
  cell_m: 10
  width: 8
  height: 6
flight: {{altitude_m: 15}}
truth:
  picture: |
    ......P.
    .##.###.
    ...P....
    .#.###.#
    S.......
    SS...#..
  flavour: {flavour}
learner: {{name: sarsa_lambda, seed: 3, epsilon: 0.2}}
search: {search}
safety: {safety}
"""


def small_flight(name: str, flavour: str, search: str, safety: str) -> str:
    """The mission text of that flight; ``search`` and ``safety`` are YAML flow mappings."""
    return _SMALL_FLIGHT.format(name=name, flavour=flavour, search=search, safety=safety)
