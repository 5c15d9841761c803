"""Autopilot flavours behind one interface: PX4 (OFFBOARD) and ArduPilot (GUIDED)."""

from __future__ import annotations

from bridge.errors import BridgeError
from bridge.flavours.ardupilot import ArduPilot
from bridge.flavours.base import Flavour, KeepAlive
from bridge.flavours.px4 import PX4

FLAVOURS: dict[str, type[Flavour]] = {"px4": PX4, "ardupilot": ArduPilot}
BY_AUTOPILOT_ID: dict[int, type[Flavour]] = {
    PX4.autopilot_id: PX4,
    ArduPilot.autopilot_id: ArduPilot,
}


def flavour_class(name: str | None, autopilot_id: int) -> type[Flavour]:
    """The flavour named (``--autopilot``) or, with no name, the one the heartbeat says."""
    if name is not None:
        key = name.strip().lower()
        if key in ("apm", "arducopter"):
            key = "ardupilot"
        if key not in FLAVOURS:
            raise BridgeError(f"unknown autopilot flavour {name!r}: use px4 or ardupilot")
        return FLAVOURS[key]
    cls = BY_AUTOPILOT_ID.get(int(autopilot_id))
    if cls is None:
        raise BridgeError(
            f"heartbeat says autopilot type {autopilot_id}, which the bridge cannot fly; "
            "pass --autopilot px4 or --autopilot ardupilot to choose one"
        )
    return cls


__all__ = [
    "ArduPilot",
    "BY_AUTOPILOT_ID",
    "FLAVOURS",
    "Flavour",
    "KeepAlive",
    "PX4",
    "flavour_class",
]
