"""Drive the mock's state machine without sockets, on a clock you set (for tests).

::

    h = Harness(gridmap, geo, flavour="ardupilot")
    h.send(h.mav.command_long_encode(1, 1, 400, 0, 1, 0, 0, 0, 0, 0, 0))
    msgs = h.take()            # pymavlink message objects the mock sent, in order
    h.advance(1.0)             # the clock moves; due heartbeats, streams, failsafes run

Messages are encoded and decoded with pymavlink's own ``MAVLink`` objects, so these tests also
check the mock's fast codec against the reference implementation.
"""

from __future__ import annotations

import os
from typing import Any

os.environ.setdefault("MAVLINK20", "1")

from pymavlink.dialects.v20 import ardupilotmega as mavlink  # noqa: E402

from sim.sitl.autopilot import Autopilot  # noqa: E402


class Harness:
    """An :class:`Autopilot` on a manual clock with a pymavlink client (system 255/190)."""

    def __init__(self, gridmap: Any, geo: Any, t0: float = 1000.0, **kw: Any) -> None:
        self.t = t0
        self.ap = Autopilot(gridmap, geo, clock=lambda: self.t, **kw)
        self.mav = mavlink.MAVLink(None, srcSystem=255, srcComponent=190)
        self._parser = mavlink.MAVLink(None)
        self.dests: list[Any] = []

    def send(self, msg: Any, src: Any = ("127.0.0.1", 40000)) -> None:
        self.ap.receive(msg.pack(self.mav), src, self.t)

    def command(self, cmd: int, *params: float, target: int = 1) -> None:
        p = list(params) + [0.0] * (7 - len(params))
        self.send(self.mav.command_long_encode(1, target, cmd, 0, *p))

    def setpoint(
        self, north: float, east: float, down: float, mask: int = 0xDF8, frame: int = 1
    ) -> None:
        self.send(
            self.mav.set_position_target_local_ned_encode(
                0, 1, 1, frame, mask, north, east, down, 0, 0, 0, 0, 0, 0, 0, 0
            )
        )

    def take_off(self, alt: float = 10.0) -> None:
        """Into the setpoint mode, armed, climbing to ``alt``, the flavour's documented way:
        ArduPilot GUIDED, arm, NAV_TAKEOFF; PX4 the stream first, then OFFBOARD, arm and the
        climb setpoint (the bridge's order). The instant mock is there at once."""
        if self.ap.flavour.name == "ardupilot":
            self.command(176, 1, 4)
            self.command(400, 1)
            self.command(22, 0, 0, 0, 0, 0, 0, alt)
            return
        n, e = self.ap.n, self.ap.e
        for _ in range(3):
            self.setpoint(n, e, -alt)
            self.advance(0.1)
        self.command(176, 1, 6)
        self.command(400, 1)
        self.setpoint(n, e, -alt)

    def advance(self, dt: float, step: float = 0.01) -> None:
        """Move the clock by ``dt``, ticking every ``step`` seconds."""
        end = self.t + dt
        while self.t < end - 1e-12:
            self.t = min(end, self.t + step)
            self.ap.tick(self.t)

    def take(self) -> list[Any]:
        """Everything sent since the last call, decoded by pymavlink (order kept)."""
        out = []
        box, self.ap.outbox = self.ap.outbox, []
        self.dests = [d for _, d in box]
        for frame, _dest in box:
            got = self._parser.parse_buffer(frame)
            assert got is not None and len(got) == 1, "one frame per outbox entry"
            out.extend(got)
        return out

    @staticmethod
    def types(msgs: list[Any]) -> list[str]:
        return [m.get_type() for m in msgs]

    @staticmethod
    def of(msgs: list[Any], name: str) -> list[Any]:
        return [m for m in msgs if m.get_type() == name]
