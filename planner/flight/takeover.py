"""Pilot takeover and the autopilot's own failsafes: the planner never fights them.

A vehicle can leave the setpoint mode (PX4 OFFBOARD, ArduPilot GUIDED) without the planner
asking: the pilot's RC mode switch, another ground station, the autopilot's own battery,
geofence or offboard-loss failsafe. The bridge reports it (``bridge.errors.ModeChanged`` from
``goto_cell``, before or instead of completing the step; ``Vehicle.mode_left_by_vehicle``
between steps, e.g. while the learner bumps without traffic). Modes the flight commanded
itself (the link-loss action, the end action) are not takeovers: the bridge knows it asked.

:class:`TakeoverWatch` then:

- stops stepping; the step in flight is *not* counted (its outcome is settled later from where
  the vehicle really is, see below);
- logs a ``mode_changed`` record (mode, step) and prints one console line saying so;
- commands nothing (no target, no mode command; with PX4 the bridge's stream carries a hold
  where the vehicle is, which PX4 ignores outside OFFBOARD) and waits up to
  ``safety.takeover_wait_s`` for the operator to put the vehicle back into the setpoint mode,
  reading telemetry only;
- handed back: retakes the vehicle (``vehicle.prepare``: altitude, centred on the cell it is
  in), logs ``mode_back`` and settles the step in flight with the link-loss path's
  :func:`planner.flight.linkloss.resolve`, without flying the vehicle back (the operator put it
  where it is): at the move's target the step happened and counts once; still at the step's
  start cell the same move (the same decision) goes out again; anywhere else the step is
  settled as having taken the vehicle there, and the learner goes on from that cell as a new
  segment. No step is counted twice and no find is lost;
- not handed back in time, or the vehicle landed or disarmed: the flight ends cleanly
  (:attr:`TakeoverWatch.ended`); the loop saves the checkpoint, sends no end action (the pilot
  has the vehicle), the summary says ``stopped: mode_changed (MODE)`` and ``planner fly
  --resume LOG_DIR`` can continue it.

The counts go to the flight summary's ``takeover`` section.
"""

from __future__ import annotations

import time
from collections.abc import Callable
from typing import Any

from bridge.errors import ModeChanged
from planner.flight.state import FlightState, Move

POLL_S = 0.05  # telemetry is read in slices this long while paused
LANDED_M = 1.0  # below this above the origin a paused vehicle counts as landed


class TakeoverWatch:
    """Notices a takeover and pauses the flight until it is handed back (module docstring)."""

    def __init__(
        self,
        vehicle: Any,
        wait_s: float,
        altitude_m: float,
        log: Any = None,
        say: Callable[[str], None] | None = None,
    ) -> None:
        self.vehicle = vehicle
        self.wait_s = float(wait_s)
        self.altitude_m = float(altitude_m)
        self.log = log
        self.say = say
        self.count = 0  # times the vehicle left the setpoint mode on its own
        self.handed_back = 0
        self.paused_s = 0.0
        self.events: list[dict[str, Any]] = []
        self.ended: dict[str, Any] | None = None  # why the flight stopped (None: it did not)

    def left(self) -> str | None:
        """The mode the vehicle went to on its own since the bridge last put it in the setpoint
        mode, or None. A backend without the property reports takeovers only by ModeChanged."""
        mode = getattr(self.vehicle, "mode_left_by_vehicle", None)
        return str(mode) if mode else None

    def _setpoint_mode(self) -> str:
        fl = getattr(self.vehicle, "flavour", None)
        return str(getattr(fl, "setpoint_mode", "") or "the setpoint mode")

    def _mode_now(self, fallback: str) -> str:
        try:
            return str(self.vehicle.mode)
        except Exception:  # noqa: BLE001 - a name for a message, never a failure
            return fallback

    def _back(self) -> bool:
        """The operator put it back in the setpoint mode. The bridge's ``in_setpoint_mode``
        stays False after a takeover until ``prepare()``, so the heartbeat's mode decides."""
        v = self.vehicle
        if bool(getattr(v, "in_setpoint_mode", False)):
            return True
        sp = getattr(getattr(v, "flavour", None), "setpoint_mode", None)
        return sp is not None and self._mode_now("") == sp

    def _down(self) -> str | None:
        """Why the vehicle's flight is over (disarmed, landed), or None."""
        v = self.vehicle
        if not bool(getattr(v, "armed", True)):
            return "disarmed"
        airborne = getattr(v, "airborne", None)
        if airborne is not None:
            return None if airborne() else "landed"  # EXTENDED_SYS_STATE, else altitude
        p = getattr(v, "position_ned", None)
        if p is not None and -float(p[2]) < LANDED_M:
            return "landed"
        return None

    def _pump(self, seconds: float) -> None:
        from bridge.errors import BridgeError

        pump = getattr(self.vehicle, "pump", None)
        if pump is None:
            time.sleep(seconds)
            return
        try:
            pump(seconds)
        except BridgeError:
            time.sleep(seconds)  # a closed link shows as a wait that expires

    def pause(self, state: FlightState, move: Move, mode: str, why: str) -> dict[str, Any] | None:
        """Wait for the vehicle to be handed back, then settle ``move`` (not yet counted).
        Returns its decision-log record if it happened (applied), None if it is to be sent
        again, or None with :attr:`ended` set when the flight stops here."""
        from planner.flight.linkloss import listen, resolve

        sp = self._setpoint_mode()
        while True:
            mode = mode or self._mode_now("another mode")
            self.count += 1
            t0 = time.monotonic()
            entry = {"step": state.step, "mode": mode, "why": why}
            self._log({"type": "mode_changed", **entry, "wait_s": self.wait_s})
            self._say(
                f"vehicle left {sp} (now {mode}): planner paused, waiting up to "
                f"{self.wait_s:g} s for the operator to hand back control"
            )
            stop = self._wait()
            waited = time.monotonic() - t0
            self.paused_s += waited
            if stop is not None:
                mode = self._mode_now(mode) if stop != "wait expired" else mode
                self.ended = {**entry, "mode": mode, "how": stop, "paused_s": round(waited, 3)}
                self.events.append(self.ended)
                self._log({"type": "mode_end", **self.ended})
                self._say(f"vehicle not handed back ({stop}): flight stopped, mode_changed "
                          f"({mode}); continue with planner fly --resume LOG_DIR")  # fmt: skip
                return None
            try:
                # retake it where the operator left it: altitude, centred on its cell (the
                # bridge's own cell follows the reported position)
                self.vehicle.prepare(self.altitude_m)
            except ModeChanged as exc:
                self.events.append({**entry, "how": "left again", "paused_s": round(waited, 3)})
                mode, why = exc.mode, "retake"
                continue  # switched away again while being retaken: a new pause
            self.handed_back += 1
            listen(self.vehicle)  # the detector's 2 Hz repeat, if it sits on a patient
            cell = list(self.vehicle.sense().cell)
            self.events.append({**entry, "how": "handed back", "paused_s": round(waited, 3)})
            self._log({"type": "mode_back", **entry, "paused_s": round(waited, 3), "cell": cell})
            self._say(f"vehicle back in {sp} at cell ({cell[0]}, {cell[1]}): planner resumes")
            return resolve(state, self.vehicle, move, self.log, None, why="mode_changed",
                           fly_back=False)  # fmt: skip

    def _wait(self) -> str | None:
        """None once the vehicle is back in the setpoint mode; else why the flight stops."""
        end = time.monotonic() + self.wait_s
        while True:
            if self._back():
                return None
            down = self._down()
            if down is not None:
                return down
            now = time.monotonic()
            if now >= end:
                return "wait expired"
            self._pump(min(POLL_S, end - now))

    def _log(self, rec: dict[str, Any]) -> None:
        if self.log is not None:
            self.log.write(rec)

    def _say(self, line: str) -> None:
        if self.say is not None:
            self.say(line)

    def stats(self) -> dict[str, Any]:
        return {
            "takeovers": self.count,
            "handed_back": self.handed_back,
            "paused_s": round(self.paused_s, 3),
            "events": list(self.events),
        }

    def absorb(self, d: dict[str, Any] | None) -> None:
        """Carry the counts of an earlier run of the same flight (from its checkpoint)."""
        if not d:
            return
        self.count += int(d.get("takeovers", 0))
        self.handed_back += int(d.get("handed_back", 0))
        self.paused_s += float(d.get("paused_s", 0.0))
        self.events = list(d.get("events", [])) + self.events
