"""The bridge to an autopilot: MAVLink transport, autopilot flavours (PX4 offboard, ArduPilot
GUIDED), cell <-> geo mapping, safety gates and telemetry logs. Imports nothing else of ours."""

from bridge.errors import BridgeError, CommandRefused, LinkLost, ModeChanged
from bridge.geo import GeoFrame
from bridge.mavlink import Link, open_link, parse_url
from bridge.safety import GateResult, SafetyLimits, check_setpoint
from bridge.tlog import TlogReader, TlogRecord, TlogWriter, read_tlog
from bridge.vehicle import BridgeSettings, CellOutcome, SenseReport, Vehicle, connect_vehicle

__all__ = [
    "BridgeError",
    "BridgeSettings",
    "CellOutcome",
    "CommandRefused",
    "GateResult",
    "GeoFrame",
    "Link",
    "LinkLost",
    "ModeChanged",
    "SafetyLimits",
    "SenseReport",
    "TlogReader",
    "TlogRecord",
    "TlogWriter",
    "Vehicle",
    "check_setpoint",
    "connect_vehicle",
    "open_link",
    "parse_url",
    "read_tlog",
]
