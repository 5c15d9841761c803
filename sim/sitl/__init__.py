"""The grid SITL mock: a MAVLink 2 autopilot on UDP that flies a truth map's grid like a PX4 or
ArduPilot copter (see :mod:`sim.sitl.autopilot` for the behaviour, :mod:`sim.sitl.flavours` for
what differs between the two, :mod:`sim.sitl.server` for the UDP side)."""

import os

os.environ.setdefault("MAVLINK20", "1")  # MAVLink 2 for any pymavlink imported after us

from sim.sitl.autopilot import Autopilot, Counters  # noqa: E402
from sim.sitl.server import Link, MockAutopilot, parse_address  # noqa: E402

__all__ = ["Autopilot", "Counters", "Link", "MockAutopilot", "parse_address"]
