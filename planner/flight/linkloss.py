"""Link loss in the flight loop, and putting a step in flight back on its feet (issue 5).

:class:`LinkGuard` sits between :func:`planner.flight.loop.run_steps` and the bridge's
:class:`~bridge.vehicle.Vehicle`:

- **Detect.** Before each step, ``vehicle.link_ok()`` (the vehicle's heartbeat is younger than
  ``safety.link_timeout_s``); during a step, the bridge's :class:`bridge.errors.LinkLost` (raised
  as soon as the vehicle is silent that long, or no position report at all through every
  resend).
- **Ride it out** (:meth:`LinkGuard.ride_out`). Stepping stops. The mission's link-loss action
  (``hold``, ``rtl`` or ``land``) is sent as a fire-and-forget DO_SET_MODE once a second while
  the link is down (an uplink that still works gets it through at once); when the vehicle talks
  again and its heartbeat does not show that mode yet, it is commanded properly (ACKed, checked
  on the heartbeat), so the action is always taken exactly once per loss. Then the planner takes
  the vehicle back (``vehicle.prepare``: setpoint mode, altitude, centred on its cell) and goes
  on. A link that stays down for ``give_up_s`` ends the flight with a one-line LinkLost; the
  checkpoint and the logs let ``planner fly --resume`` continue it later.
- **Re-resolve the step in flight** (:func:`resolve`). A step whose outcome was never seen
  (``goto_cell`` raised ``LinkLost``, or the planner was killed) is settled by asking the
  vehicle where it is (``vehicle.sense()`` after a short listen): at the move's target, the
  step happened and is applied once with what the vehicle senses there (a patient there is a
  find); still at the step's start cell, nothing happened and the same move is sent again (its
  decision is reused, never re-drawn, so no step is counted twice and the random stream is
  untouched); anywhere else (an RTL took it home, a hold stopped it a cell further), the vehicle
  is flown back to the step's start cell along the shortest known free path (``reposition``
  records in the decision log, not steps) and the move is sent again. A cell that refuses on
  the way is avoided; with no path left, the flight's marks are ignored (they may be stale: a
  timeout under loss, a late report) and the vehicle's gate forgets them for those cells. If the
  vehicle still cannot be brought back, the flight is not ended: the step is settled as having
  taken the vehicle where it is (``resolved: "rebased"``, counted once) and the learner goes on
  from that cell as a new segment (:class:`~planner.flight.state.FlightState`, "a jump").
- **Pump while watching.** The bridge reads its socket only when asked, so the heartbeat age
  is stale unless something pumps: :meth:`LinkGuard.healthy` pumps first, and the loop asks it
  every ``IDLE_CHECK_S`` during stretches of bumps without traffic too.

The counts go to the flight summary's ``link`` section.
"""

from __future__ import annotations

import time
from typing import Any

import numpy as np

from bridge.errors import BridgeError, LinkLost, ModeChanged
from planner.flight.state import FlightState, Move, Outcome, bfs_path

MAV_CMD_DO_SET_MODE = 176
# heartbeats come at 1 Hz: a shorter silence is a normal gap between two, not a lost link
HEARTBEAT_FLOOR_S = 1.5
# after a reconnect: long enough for the detector's 2 Hz repeat at the cell. Still needed with
# the bridge placing detections by reported position: the mock's re-sent arrival bundle (and
# a real detector between two reports) says nothing until that repeat comes
LISTEN_S = 0.6
IDLE_CHECK_S = 0.25  # how often the link is checked while the learner bumps without traffic


class RepositionFailed(BridgeError):
    """The vehicle could not be flown back to the step's start cell."""

    def __init__(self, msg: str, flown: int = 0) -> None:
        super().__init__(msg)
        self.flown = flown


class LinkGaveUp(LinkLost):
    """The link stayed down for ``give_up_s``: the flight stops (resumable)."""


class LinkGuard:
    """Watches the link and rides out losses (see the module docstring)."""

    def __init__(
        self,
        vehicle: Any,
        action: str,
        altitude_m: float,
        timeout_s: float,
        give_up_s: float | None = None,
        log: Any = None,
    ) -> None:
        self.vehicle = vehicle
        self.action = action
        self.altitude_m = altitude_m
        self.timeout_s = max(float(timeout_s), HEARTBEAT_FLOOR_S)
        self.give_up_s = give_up_s if give_up_s is not None else max(60.0, 10.0 * timeout_s)
        self.log = log
        self.losses = 0
        self.lost_s = 0.0
        self.actions: list[dict[str, Any]] = []
        self.resolved_applied = 0  # steps in flight that had happened (applied from sense)
        self.resolved_resent = 0  # steps in flight that had not (the same move sent again)
        self.repositions = 0  # cells flown to get back to the step's start cell
        self.resumes = 0
        self.rebased = 0  # steps in flight settled where the vehicle was (no way back)
        self._checked = time.monotonic()

    def healthy(self) -> bool:
        """Heartbeat younger than the timeout, after reading what has arrived (an idle
        bridge reads nothing, so the age would only say when we last looked)."""
        from bridge.errors import BridgeError

        self._checked = time.monotonic()
        pump = getattr(self.vehicle, "pump", None)
        if pump is not None:
            try:
                pump(0.0)
            except BridgeError:
                pass  # a closed link shows as an old heartbeat
        return bool(self.vehicle.last_heartbeat_age_s < self.timeout_s)

    def due(self) -> bool:
        """Time for an idle check (see ``IDLE_CHECK_S``)."""
        return time.monotonic() - self._checked >= IDLE_CHECK_S

    # -- riding out a loss ----------------------------------------------------------------------

    def _mode_for(self, action: str) -> str:
        fl = self.vehicle.flavour
        return {"hold": fl.hold_mode, "rtl": "RTL", "land": "LAND"}[action]

    def _send_mode_nowait(self, mode: str) -> None:
        """DO_SET_MODE without waiting for the ACK: while the link is down a blocking command
        would stall the watch for seconds; the heartbeat tells us later whether it arrived.
        Sent through ``vehicle.send``, so the bridge's mode watch knows the flight asked (the
        action is no takeover)."""
        v = self.vehicle
        p1, p2, p3 = v.flavour.set_mode_params(mode)
        v.send(
            v.link.mav.command_long_encode(
                v.target_system, v.target_component, MAV_CMD_DO_SET_MODE, 0, p1, p2, p3, 0, 0, 0, 0
            )
        )

    def ride_out(self, step: int, why: str) -> None:
        """Stop stepping until the link is back; the link-loss action once; retake control."""
        from bridge.errors import BridgeError

        v = self.vehicle
        self.losses += 1
        t0 = time.monotonic()
        # without link since the last heartbeat (a step may have waited through its resends)
        t_silent = t0 - min(max(v.last_heartbeat_age_s, 0.0), 3600.0)
        mode = self._mode_for(self.action)
        want = v.flavour.modes[mode]
        entry: dict[str, Any] = {"action": self.action, "step": step, "why": why}
        self._log({"type": "link_lost", "step": step, "why": why, "action": self.action})
        next_try = 0.0
        while True:
            now = time.monotonic()
            if now - t0 > self.give_up_s:
                self.lost_s += now - t_silent
                raise LinkGaveUp(
                    f"the link to the vehicle on {v.link.url} stayed down for "
                    f"{self.give_up_s:g} s; its link-loss action was {self.action}. "
                    f"Resume later with: planner fly --resume LOG_DIR"
                )
            if now >= next_try:
                try:
                    self._send_mode_nowait(mode)
                except (OSError, BridgeError):
                    pass  # a socket error while the link is down: try again in a second
                next_try = now + 1.0
            try:
                v.pump(0.05)
            except BridgeError:
                time.sleep(0.05)  # e.g. a TCP link closed by the other end: keep watching
            if v.last_heartbeat_age_s < 1.0:
                break  # a fresh heartbeat: the vehicle talks again
        if v.custom_mode == want:
            # our fire-and-forget command got through, or the autopilot's own failsafe did it
            entry["at_s"] = round(time.monotonic() - t0, 3)
            entry["how"] = "in effect when the link returned"
        lost = time.monotonic() - t_silent
        self.lost_s += lost
        if "how" not in entry:
            # the link is back before the action was seen: command it now, ACKed
            v.finish(self.action)
            entry["at_s"] = round(time.monotonic() - t0, 3)
            entry["how"] = "commanded when the link returned"
        self.actions.append(entry)
        v.prepare(self.altitude_m)  # take the vehicle back: setpoint mode, altitude, centred
        self._log(
            {
                "type": "link_back",
                "step": step,
                "lost_s": round(lost, 3),
                "action": entry,
                "cell": list(v.sense().cell),
            }
        )

    def _log(self, rec: dict[str, Any]) -> None:
        if self.log is not None:
            self.log.write(rec)

    def stats(self) -> dict[str, Any]:
        out: dict[str, Any] = {
            "losses": self.losses,
            "time_without_link_s": round(self.lost_s, 3),
            "failsafe_actions": list(self.actions),
            "steps_in_flight_applied": self.resolved_applied,
            "steps_in_flight_resent": self.resolved_resent,
            "reposition_cells": self.repositions,
            "rebased": self.rebased,
            "resumes": self.resumes,
        }
        v = self.vehicle
        counters = getattr(v, "counters", None)
        if isinstance(counters, dict):
            out["setpoint_retries"] = counters.get("retries", 0)
            out["planner_stalls"] = counters.get("planner_stalls", 0)
            out["bad_packets"] = counters.get("bad_packets", 0)
        link = getattr(v, "link", None)
        if link is not None and getattr(getattr(link, "mav", None), "signing", None) is not None:
            try:
                sc = link.signing_counts
                if getattr(link.mav.signing, "secret_key", None) is not None:
                    out["signing"] = dict(sc)
            except Exception:  # noqa: BLE001 - counts are a report, never a failure
                pass
        return out

    def absorb(self, d: dict[str, Any] | None) -> None:
        """Carry the counts of an earlier run of the same flight (from its checkpoint)."""
        if not d:
            return
        self.losses += int(d.get("losses", 0))
        self.lost_s += float(d.get("time_without_link_s", 0.0))
        self.actions = list(d.get("failsafe_actions", [])) + self.actions
        self.resolved_applied += int(d.get("steps_in_flight_applied", 0))
        self.resolved_resent += int(d.get("steps_in_flight_resent", 0))
        self.repositions += int(d.get("reposition_cells", 0))
        self.rebased += int(d.get("rebased", 0))
        self.resumes += int(d.get("resumes", 0))


# ----------------------------------------------------------------------------------------------
# The step in flight


def listen(vehicle: Any, seconds: float = LISTEN_S) -> None:
    """Let telemetry in for a moment (the detector repeats a patient at 2 Hz)."""
    if hasattr(vehicle, "pump"):
        end = time.monotonic() + seconds
        while (now := time.monotonic()) < end:
            vehicle.pump(end - now)


def sensed(vehicle: Any) -> tuple[tuple[int, int], list[bool] | None, list[int]]:
    rep = vehicle.sense()
    cell = (int(rep.cell[0]), int(rep.cell[1]))
    nb = getattr(rep, "neighbours_blocked", None)
    dets = [int(d) for d in (getattr(rep, "detections", None) or [])]
    return cell, (None if nb is None else [bool(b) for b in nb]), dets


def resolve(
    state: FlightState,
    vehicle: Any,
    move: Move,
    log: Any = None,
    guard: LinkGuard | None = None,
    why: str = "link",
    fly_back: bool = True,
) -> dict[str, Any] | None:
    """Settle ``move``, whose outcome was never seen (see the module docstring). Returns the
    step's decision-log record if the step had happened (it is then applied; the caller logs
    it), else None (the caller sends ``move`` again). ``log`` gets the reposition records.
    ``fly_back=False`` (a pilot handed the vehicle back, :mod:`planner.flight.takeover`): a
    vehicle elsewhere is not flown back, the step is settled where it is (a new segment)."""
    cell, nb, dets = sensed(vehicle)
    s_v = state.state_of(*cell) if state.in_grid(*cell) else -1
    if tuple(cell) == tuple(move.target) and s_v != state.s:
        out = Outcome(cell=cell, moved=True, blocked=False, detections=dets, neighbours_blocked=nb)
        rec = state.apply(move, out)
        rec["resolved"] = why  # the outcome came from sense(), after the fact (the caller logs)
        if guard is not None:
            guard.resolved_applied += 1
        return rec
    if guard is not None:
        guard.resolved_resent += 1
    if s_v != state.s:
        if not fly_back:
            return _rebase(state, vehicle, move, log, guard, f"{why}: vehicle at {cell}")
        try:
            n = reposition(state, vehicle, log, why)
        except RepositionFailed as exc:
            if guard is not None:
                guard.repositions += exc.flown
            return _rebase(state, vehicle, move, log, guard, str(exc))
        if guard is not None:
            guard.repositions += n
    return None


def _rebase(
    state: FlightState, vehicle: Any, move: Move, log: Any, guard: LinkGuard | None, why: str
) -> dict[str, Any]:
    """No way back: the step in flight took the vehicle where it is (a jump, FlightState)."""
    cell, nb, dets = sensed(vehicle)
    if guard is not None:
        guard.resolved_resent -= 1  # counted above, but it is applied, not sent again
        guard.rebased += 1
    if log is not None:
        log.write({"type": "rebase", "after_step": state.step, "cell": list(cell), "why": why})
    out = Outcome(cell=cell, moved=cell != state.xy(state.s), blocked=False, detections=dets,
                  neighbours_blocked=nb)  # fmt: skip
    rec = state.apply(move, out)
    rec["resolved"] = "rebased"
    return rec


def reposition(state: FlightState, vehicle: Any, log: Any = None, why: str = "link") -> int:
    """Fly the vehicle back to ``state.s`` along the shortest known free path; these flights
    are not steps (the learner did not choose them). Cells that refuse are avoided; with no
    path left the flight's marks are ignored once (see the module docstring). Returns the
    cells flown; :class:`RepositionFailed` when the vehicle cannot be brought back."""
    from bridge.errors import BridgeError

    flown = 0
    avoid = np.zeros(state.cfg.n_states, dtype=bool)  # refused on the way (this call only)
    ignore_marks = False
    for _attempt in range(4 * state.cfg.n_states):
        cell, _nb, _d = sensed(vehicle)
        if not state.in_grid(*cell):
            raise BridgeError(f"the vehicle is at cell {cell}, off the search grid")
        here = state.state_of(*cell)
        if here == state.s:
            return flown
        free = state.mission_known == 0
        if not ignore_marks:
            free = free & (state.sensed == 0)
        free = free & ~avoid
        path = bfs_path(free & (state.visited == 1), state.w, state.h, here, state.s)
        if not path:
            path = bfs_path(free, state.w, state.h, here, state.s)
        if not path:
            if ignore_marks:
                break
            ignore_marks = True  # marks may be stale: try through them, refusals anew
            avoid[:] = False
            continue
        nx, ny = state.xy(path[0])
        sb = getattr(vehicle, "sensed_blocked", None)
        if ignore_marks and isinstance(sb, set):
            sb.discard((nx, ny))  # else the gate refuses the re-test without traffic
        try:
            o = vehicle.goto_cell(nx, ny)
        except (LinkLost, ModeChanged):
            raise  # the flight's to handle: a lost link, or a pilot who took over
        except BridgeError:
            continue  # it ended somewhere unexpected: look again where it is
        if bool(o.moved):
            flown += 1
        elif bool(o.blocked):
            avoid[path[0]] = True
        if log is not None:
            log.write(
                {
                    "type": "reposition",
                    "after_step": state.step,
                    "why": why,
                    "target": [nx, ny],
                    "cell": [int(o.cell[0]), int(o.cell[1])],
                    "moved": bool(o.moved),
                }
            )
    raise RepositionFailed(
        f"could not fly the vehicle back to cell {state.xy(state.s)}", flown=flown
    )
