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
