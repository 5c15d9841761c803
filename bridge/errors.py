"""Errors the bridge raises for conditions a user must fix (bad URL, silent endpoint, refused
command). The CLI prints them as one line and exits with code 2."""


class BridgeError(Exception):
    """A link or vehicle problem explained in one line."""


class LinkLost(BridgeError):
    """The vehicle stopped talking (no heartbeat or telemetry within the mission's limit)."""
