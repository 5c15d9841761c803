"""The bridge to an autopilot: MAVLink transport, autopilot flavours (PX4 offboard, ArduPilot
GUIDED), cell <-> geo mapping, safety gates and telemetry logs. Imports nothing else of ours."""

from bridge.errors import BridgeError
from bridge.geo import GeoFrame
from bridge.mavlink import Link, open_link, parse_url
from bridge.tlog import TlogReader, TlogRecord, TlogWriter, read_tlog

__all__ = [
    "BridgeError",
    "GeoFrame",
    "Link",
    "TlogReader",
    "TlogRecord",
    "TlogWriter",
    "open_link",
    "parse_url",
    "read_tlog",
]
