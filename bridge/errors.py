"""Errors the bridge raises for conditions a user must fix (bad URL, silent endpoint, refused
command). The CLI prints them as one line and exits with code 2."""


class BridgeError(Exception):
    """A link or vehicle problem explained in one line."""


class LinkLost(BridgeError):
    """The vehicle stopped talking (no heartbeat or telemetry within the mission's limit)."""


class ModeChanged(BridgeError):
    """The vehicle left the setpoint mode (OFFBOARD/GUIDED) without the bridge asking: a pilot
    took over or the autopilot's own failsafe fired. Never fought: the planner pauses."""

    def __init__(self, msg: str, mode: str = "") -> None:
        super().__init__(msg)
        self.mode = mode


class CommandRefused(BridgeError):
    """The autopilot answered a COMMAND_LONG with DENIED, UNSUPPORTED, FAILED or CANCELLED
    (``result``, MAV_RESULT) on try ``attempt`` (0 = the first send)."""

    def __init__(self, msg: str, command: int = 0, result: int = 0, attempt: int = 0) -> None:
        super().__init__(msg)
        self.command = command
        self.result = result
        self.attempt = attempt
