"""The planner's vehicle flown through MAVSDK: the interface of :class:`bridge.vehicle.Vehicle`.

What goes through which MAVSDK plugin (docs/BACKENDS.md has the table):

* arming and take-off: ``Action.arm``, ``Action.set_takeoff_altitude`` + ``Action.takeoff``;
  end of flight: ``Action.return_to_launch`` / ``Action.land`` / ``Offboard.stop`` (hold);
* position setpoints: ``Offboard.set_position_ned(PositionNedYaw)``, ``Offboard.start``; MAVSDK
  sends each setpoint at once and then repeats it at 20 Hz (what PX4 needs);
* position: ``Telemetry.subscribe_position_velocity_ned`` (LOCAL_POSITION_NED);
* what MAVSDK does not expose - the detector (NAMED_VALUE_INT "PATIENT" from component 191),
  proximity (DISTANCE_SENSOR, OBSTACLE_DISTANCE), the mock's "target blocked" STATUSTEXT, the
  vehicle's local frame (HOME_POSITION / GPS_GLOBAL_ORIGIN), yaw and the heartbeat mode - is read
  by our tap on the same byte stream (:mod:`bridge.mavsdk_backend.link`), before MAVSDK gets it.

Step semantics, safety gates, detections (by the reported position: the tap's position packet),
senses (dated by the vehicle's clock), ``restore`` and the mode watch (``ModeChanged``) are those
of the pymavlink backend, in the shared :class:`bridge.vehicle.VehicleTelemetry` (see
:mod:`bridge.vehicle`): the gate (:func:`bridge.safety.check_setpoint`) refuses a cell without
any traffic; an arrival is a position report newer than the setpoint inside the acceptance
radius. MAVSDK's setpoints of the old target are withheld by the transport once PX4 left
OFFBOARD on its own (``Offboard.stop`` would command HOLD over the pilot); meanwhile the
watchdog thread streams a hold where the vehicle reports itself, on our own link, so the pilot
can switch back to OFFBOARD (PX4 takes it only with a live stream).

Where MAVSDK differs, the backend makes up for it:

* **no MAVLink signing**: with a signing key the transport signs every packet MAVSDK hands it
  and pymavlink checks every packet in before the tap or MAVSDK sees it (unsigned or forged ones
  are dropped); :func:`connect_mavsdk_vehicle` says so at start, ``signing`` reads
  :data:`SIGNED_BY_TRANSPORT` and ``counters["signing"]`` has pymavlink's counts;
* **MAVSDK keeps streaming the last setpoint** whatever the Python side does: a watchdog thread
  calls ``Offboard.stop_async()`` (PX4 HOLD, stream ends) when no planner call has come for
  ``settings.watchdog_s``. The next ``goto_cell`` re-enters offboard at the current cell, but
  only if the vehicle is still in the HOLD we left it in (a pilot who took over keeps control:
  ``ModeChanged``).
"""

from __future__ import annotations

import math
import os
import sys
import threading
import time
from collections.abc import Iterable
from typing import Any

from bridge.errors import BridgeError, ModeChanged
from bridge.flavours.base import climb_timeout_s
from bridge.flavours.px4 import PX4, TYPE_MASK_POS_YAW
from bridge.geo import GeoFrame
from bridge.mavlink import AUTOPILOT_COMPONENT_ID
from bridge.mavsdk_backend.link import MavsdkLink
from bridge.safety import SafetyLimits
from bridge.tlog import TlogWriter
from bridge.vehicle import (
    COMMAND_LONG_ID,
    MAV_CMD_DO_SET_MODE,
    BridgeSettings,
    CellOutcome,
    SenseReport,
    VehicleTelemetry,
    open_tlog,
    signing_key_from,
)

SET_POSITION_TARGET_LOCAL_NED = 84
SIGNED_BY_TRANSPORT = "signed by the transport (MAVSDK has no signing)"
SIGNING_NOTICE = (
    "planner: note: MAVSDK has no MAVLink signing; the mavsdk backend checks incoming "
    "signatures and signs every packet MAVSDK sends in its own transport"
)
_SENSES = frozenset({"DISTANCE_SENSOR", "OBSTACLE_DISTANCE"})
_QUIET = _SENSES | {"NAMED_VALUE_INT", "ATTITUDE", "SYS_STATUS", "LOCAL_POSITION_NED"}
_AUTOPILOT_ONLY = frozenset(
    {
        "HEARTBEAT",
        "ATTITUDE",
        "HOME_POSITION",
        "GPS_GLOBAL_ORIGIN",
        "SYS_STATUS",
        "EXTENDED_SYS_STATE",
        "LOCAL_POSITION_NED",
    }
)
# the PX4 modes MAVSDK's calls ask for (the mode watch must know the bridge's own)
_OFFBOARD, _HOLD, _RTL, _LAND = (PX4.modes[m] for m in ("OFFBOARD", "HOLD", "RTL", "LAND"))


class MavsdkFlavour:
    """PX4's mode table for callers that speak modes (the flight loop's link-loss guard:
    ``hold_mode``, ``modes``, ``set_mode_params``); flying itself goes through MAVSDK."""

    name = PX4.name
    autopilot_id = PX4.autopilot_id
    modes = PX4.modes
    setpoint_mode = PX4.setpoint_mode
    hold_mode = PX4.hold_mode

    def __init__(self, host: MavsdkVehicle) -> None:
        self.host = host
        self._names = {v: k for k, v in self.modes.items()}

    def mode_name(self, custom_mode: int) -> str:
        return self._names.get(int(custom_mode), f"mode {int(custom_mode):#x}")

    def set_mode_params(self, mode: str) -> tuple[float, float, float]:
        return PX4.set_mode_params(self, mode)  # type: ignore[arg-type]  # reads modes, host.armed

    def custom_mode_of(self, param1: float, param2: float, param3: float) -> int:
        return PX4.custom_mode_of(self, param1, param2, param3)  # type: ignore[arg-type]


def _mavsdk_error(what: str, exc: BaseException, hint: str = "") -> BridgeError:
    res = getattr(exc, "_result", None) or getattr(exc, "result", None)
    name = getattr(res, "name", None) or str(exc).strip().splitlines()[0]
    return BridgeError(f"MAVSDK {what} failed: {name}{hint}")


def _ignore_result(*_args: Any) -> None:
    """Callback of the watchdog's Offboard.stop_async: the heartbeat tells the outcome."""


class MavsdkVehicle(VehicleTelemetry):
    """A PX4 vehicle flown through MAVSDK (module docstring); same API as ``Vehicle``."""

    flavour_name = "px4"
    backend = "mavsdk"

    def __init__(
        self,
        mlink: MavsdkLink,
        system: Any,
        geo: GeoFrame,
        safety: SafetyLimits,
        *,
        settings: BridgeSettings | None = None,
        arm: bool = False,
        known_blocked: Iterable[tuple[int, int]] = (),
        tlog: TlogWriter | None = None,
        owns_tlog: bool = False,
        signing: str = "off",
    ) -> None:
        from mavsdk.plugins.action import Action
        from mavsdk.plugins.offboard import Offboard, PositionNedYaw
        from mavsdk.plugins.telemetry import Telemetry

        self.mlink = mlink
        self.link = mlink.link
        self.system = system
        self.geo = geo
        self.safety = safety
        self.settings = settings or BridgeSettings()
        self.arm = arm
        self.tlog = tlog
        self._owns_tlog = owns_tlog
        self.signing = signing
        self.sysid = int(self.link.vehicle_sysid or system.get_system_id())
        self.target_system = self.sysid
        self.target_component = AUTOPILOT_COMPONENT_ID
        self.flavour = MavsdkFlavour(self)
        self._PositionNedYaw = PositionNedYaw
        self.action = Action(system)
        self.offboard = Offboard(system)
        self.telemetry = Telemetry(system)
        self._cond = threading.Condition()
        hb = self.link.vehicle_heartbeat
        self.custom_mode: int = int(hb.custom_mode) if hb is not None else 0
        self.base_mode: int = int(hb.base_mode) if hb is not None else 0
        self._init_telemetry(known_blocked)
        # tap state (reader thread), read under _cond
        self._want_senses = False  # the planner waits for proximity (tap: wake it for those)
        self._tap_pos_time = 0.0  # receive time of the latest LOCAL_POSITION_NED on the wire
        self._wire_ned: tuple[float, float, float] | None = None  # its position, mission frame
        self._pos_wire = 0.0  # the wire time of MAVSDK's latest position callback
        # counters (the shared ones are in _init_telemetry)
        self.watchdog_holds = 0
        self.standby_setpoints = 0  # holds where it is, sent while a pilot has the vehicle
        self._t_start = time.monotonic()  # our messages' time_boot_ms
        self.offboard_resumes = 0
        # offboard control: one planner call or the watchdog at a time
        self._ctl = threading.RLock()
        self._offboard_on = False
        self._held_by_watchdog = False
        self._last_kick = time.monotonic()
        self._closed = False
        self._dispatch = {
            "HEARTBEAT": self._on_heartbeat,
            "ATTITUDE": self._on_attitude,
            "DISTANCE_SENSOR": self._on_proximity,
            "OBSTACLE_DISTANCE": self._on_proximity,
            "NAMED_VALUE_INT": self._on_named_value_int,
            "STATUSTEXT": self._on_statustext,
            "SYS_STATUS": self._on_sys_status,
            "HOME_POSITION": self._on_home_position,
            "GPS_GLOBAL_ORIGIN": self._on_global_origin,
            "LOCAL_POSITION_NED": self._on_tap_local_position,
            "EXTENDED_SYS_STATE": self._on_extended_sys_state,
        }
        mlink.on_message = self._on_message
        self.link.on_datagram_end = self._on_datagram_end_locked
        # the vehicle left OFFBOARD on its own: MAVSDK's setpoint stream must not go on
        mlink.withhold = lambda msgid: self._mode_left and msgid == SET_POSITION_TARGET_LOCAL_NED
        self._pos_sub = self.telemetry.subscribe_position_velocity_ned(self._on_position)
        self._watchdog = threading.Thread(target=self._watch, name="mavsdk-watchdog", daemon=True)
        self._watchdog.start()

    # -- properties ---------------------------------------------------------------------------

    @property
    def counters(self) -> dict[str, Any]:
        ln, ml = self.link, self.mlink
        sp_out = ml.out_by_id.get(SET_POSITION_TARGET_LOCAL_NED, 0)
        return {
            "msgs_in": ln.msgs_in,
            "msgs_out": ln.msgs_out + ml.msgs_out,
            "bytes_in": ln.bytes_in,
            "bytes_out": ln.bytes_out + ml.bytes_out,
            "bad_packets": ln.bad_packets,
            "setpoints": self.setpoints_sent,
            "retries": self.retries,
            "gate_refusals": dict(self.gate_refusals),
            "vehicle_refusals": self.vehicle_refusals,
            # MAVSDK's own repeats of the current setpoint (its 20 Hz offboard stream)
            "stream_setpoints": max(0, sp_out - self.setpoints_sent),
            "watchdog_pauses": self.watchdog_holds,
            "planner_stalls": self.watchdog_holds,
            "offboard_resumes": self.offboard_resumes,
            "stream_paused_by_mode": ml.withheld,
            "stream_standby_setpoints": self.standby_setpoints,
            "ignored_msgs": self.ignored_msgs + ml.not_fed,
            "detection_msgs": self.detection_msgs,
            "detections_elsewhere": self.detections_elsewhere,
            "mode_changes_by_vehicle": self.mode_changes_by_vehicle,
            "reordered_senses": self.proximity.reordered,
            **(
                {"signing": ml.signing_counts, "unsigned_dropped": ml.unsigned_dropped}
                if self.signing != "off"
                else {}
            ),
        }

    def _kick(self) -> None:
        self._last_kick = time.monotonic()

    # -- the tap (reader thread) --------------------------------------------------------------

    def _on_message(self, msg: Any) -> None:
        if msg.get_srcSystem() != self.sysid:
            self.ignored_msgs += 1
            return
        t = msg.get_type()
        h = self._dispatch.get(t)
        if h is None:
            return
        if t in _AUTOPILOT_ONLY and msg.get_srcComponent() != AUTOPILOT_COMPONENT_ID:
            self.ignored_msgs += 1
            return
        with self._cond:
            h(msg)
            # wake the planner only for what it may be waiting on: a step waits for MAVSDK's
            # position callback, so waking it for each sense packet before it would only cost
            # GIL hand-overs (proximity wakes it only while it waits for senses)
            if t not in _QUIET or (self._want_senses and t in _SENSES):
                self._cond.notify_all()

    def _on_tap_local_position(self, msg: Any) -> None:
        # the wire's own position (MAVSDK's callback lags it): dates MAVSDK's reports, places
        # detections (the cell of the datagram's last position), and dates the arrival by the
        # vehicle's clock (stale senses)
        self._tap_pos_time = self.link.batch_time
        if math.isfinite(msg.x) and math.isfinite(msg.y) and math.isfinite(msg.z):
            dn, de = self.local_offset
            self._wire_ned = (msg.x + dn, msg.y + de, msg.z)
            self._note_position(msg.x + dn, msg.y + de, int(msg.time_boot_ms))
            if self._pending_dets:
                # placed now, not at the datagram's end: MAVSDK gets this position next and
                # may answer the step with it before the datagram is done
                self._on_datagram_end()

    def _on_datagram_end_locked(self) -> None:
        if self._pending_dets:
            with self._cond:
                self._on_datagram_end()

    def _reported_ned(self) -> tuple[float, float, float] | None:
        return self._wire_ned

    # -- MAVSDK telemetry (MAVSDK's callback thread) ------------------------------------------

    def _on_position(self, pv: Any, _user_data: Any = None) -> None:
        p = pv.position
        x, y, z = p.north_m, p.east_m, p.down_m
        if not (math.isfinite(x) and math.isfinite(y) and math.isfinite(z)):
            return  # no estimate (or hostile input): no position at all
        with self._cond:
            dn, de = self.local_offset
            self._raw_local = (x, y, z)
            self.position_ned = (x + dn, y + de, z)
            self._pos_count += 1
            self._pos_time = time.monotonic()
            # MAVSDK's callbacks lag the wire: date the report by the tap's latest position
            # (never older than this one), so a late callback of a position sent before a
            # setpoint does not count as an answer to it
            self._pos_wire = self._tap_pos_time
            self._cond.notify_all()

    # -- waiting ------------------------------------------------------------------------------

    def _wait(self, pred: Any, deadline: float) -> bool:
        """Wait (kicking the watchdog) until ``pred()`` holds under the lock or ``deadline``."""
        with self._cond:
            while not pred():
                now = time.monotonic()
                if now >= deadline:
                    return False
                self._last_kick = now
                self._cond.wait(min(deadline - now, 0.25))
            return True

    def wait_until(self, pred: Any, timeout_s: float, what: str) -> None:
        ok = self._wait(lambda: self._mode_left or pred(), time.monotonic() + timeout_s)
        self._check_mode(f"waiting for {what}")
        if not ok:
            raise BridgeError(
                f"timed out after {timeout_s:g} s waiting for {what} on {self.link.url}"
                + self._recent_text_hint()
            )

    def wait_position(self) -> tuple[float, float, float]:
        self.wait_until(
            lambda: self.position_ned is not None,
            self.settings.position_timeout_s,
            "a position report (MAVSDK telemetry, LOCAL_POSITION_NED)",
        )
        assert self.position_ned is not None
        return self.position_ned

    def pump(self, timeout: float = 0.0) -> int:
        """Let telemetry in for up to ``timeout`` s (the reader thread receives all the time;
        this only waits, and does not count as planner activity for the watchdog, except while
        a pilot has the vehicle: a flight waiting for the hand-back keeps the standby stream)."""
        if self._mode_left:
            self._kick()
        if timeout > 0:
            with self._cond:
                self._cond.wait(timeout)
        return 0

    def send(self, msg: Any) -> None:
        """A pymavlink message on the same socket, beside MAVSDK (fire-and-forget commands of
        the link-loss guard); it is in the ``.tlog`` like everything else. A DO_SET_MODE tells
        the mode watch which mode the bridge asked for."""
        if msg.get_msgId() == COMMAND_LONG_ID and msg.command == MAV_CMD_DO_SET_MODE:
            self._expect(self.flavour.custom_mode_of(msg.param1, msg.param2, msg.param3))
        self.mlink.send_pymavlink(msg)

    def _expect(self, custom_mode: int) -> None:
        with self._cond:  # the tap's heartbeat handler reads the same state
            self.expect_mode(custom_mode)

    # -- commands through MAVSDK --------------------------------------------------------------

    def _call(self, what: str, fn: Any, *args: Any) -> Any:
        from mavsdk import MavsdkError

        self._kick()
        try:
            return fn(*args)
        except MavsdkError as e:
            raise _mavsdk_error(what, e, self._recent_text_hint()) from None
        finally:
            self._kick()

    def _setpoint(self, north: float, east: float, down: float) -> None:
        ln, le = self.to_vehicle_ne(north, east)
        yaw_deg = math.degrees(self.geo.yaw_rad)
        self._call(
            "Offboard.set_position_ned",
            self.offboard.set_position_ned,
            self._PositionNedYaw(ln, le, down, yaw_deg),
        )

    # -- the planner's API --------------------------------------------------------------------

    def prepare(self, altitude_m: float) -> None:
        """Arm (``Action.arm``), take off (``Action.takeoff``), enter offboard at ``altitude_m``
        above the current position (``Offboard.start``) and centre on the current cell."""
        self._check_prepare(altitude_m)
        s = self.settings
        with self._ctl:
            self.altitude_m = float(altitude_m)
            self._kick()
            with self._cond:
                self._forget_mode()  # taking control (back) deliberately, from any mode
            n, e, _ = self.wait_position()
            if s.use_home_offset and self.local_offset_source is None:
                # MAVSDK asks for HOME_POSITION itself; the tap places the local frame with it
                self._wait(
                    lambda: self.local_offset_source is not None,
                    time.monotonic() + s.home_timeout_s,
                )
                assert self.position_ned is not None
                n, e, _ = self.position_ned
            climb_s = climb_timeout_s(altitude_m, s.climb_mps, s.arrival_base_s)
            in_air = self.armed and self.position_ned is not None and -self.position_ned[2] > 0.5
            if not self.armed:
                self._call("Action.arm", self.action.arm)
                self.wait_until(lambda: self.armed, 5.0, "the heartbeat to show armed")
            if not in_air:
                self._call(
                    "Action.set_takeoff_altitude", self.action.set_takeoff_altitude, altitude_m
                )
                self._call("Action.takeoff", self.action.takeoff)
                tol = max(0.5, 0.05 * altitude_m)
                self.wait_until(
                    lambda: (
                        self.position_ned is not None and -self.position_ned[2] >= altitude_m - tol
                    ),
                    climb_s,
                    f"the take-off to {altitude_m:g} m",
                )
            # PX4 takes OFFBOARD only with a live stream: set one (MAVSDK repeats it), then start
            self._setpoint(n, e, -altitude_m)
            self._start_offboard()
            self.wait_until(
                lambda: (
                    self.position_ned is not None
                    and abs(-self.position_ned[2] - altitude_m) <= max(0.5, 0.05 * altitude_m)
                ),
                climb_s,
                f"the vehicle to reach {altitude_m:g} m altitude",
            )
            cell = self._cell_after_prepare()
            self.cell = cell
            self._fly(cell, from_cell=cell)

    def _start_offboard(self) -> None:
        self._expect(_OFFBOARD)
        self._call("Offboard.start", self.offboard.start)
        self.wait_until(
            lambda: self.custom_mode == _OFFBOARD, 3.0, "the heartbeat to show OFFBOARD"
        )
        self._offboard_on = True
        self._held_by_watchdog = False

    def _resume_after_stall(self) -> None:
        """The watchdog stopped offboard (HOLD): take control back only if nobody else did."""
        if self.custom_mode != _HOLD:
            raise ModeChanged(
                f"the vehicle left HOLD (now {self.mode}) while the planner was stalled: someone "
                "else has control, the planner does not take it back (prepare() does)",
                mode=self.mode,
            )
        assert self.cell is not None and self.altitude_m is not None
        n, e, d = self.geo.cell_to_ned(self.cell[0], self.cell[1], self.altitude_m)
        self._setpoint(n, e, d)
        self._start_offboard()
        self.offboard_resumes += 1

    def goto_cell(self, x: int, y: int) -> CellOutcome:
        """One grid step: the safety gate, then a setpoint and the wait for arrival."""
        t0 = time.perf_counter()
        if self.cell is None or self.altitude_m is None:
            raise BridgeError("call prepare() before goto_cell()")
        with self._ctl:
            self._kick()
            if not self._held_by_watchdog:  # a HOLD of our own watchdog is resumed below
                self._check_mode_before_step()
            bump = self._gate(x, y, t0)
            if bump is not None:
                return bump
            if self._held_by_watchdog:
                self._resume_after_stall()
            out = self._fly((int(x), int(y)), from_cell=self.cell)
            out.elapsed_s = time.perf_counter() - t0
            return out

    def _fly(self, target: tuple[int, int], from_cell: tuple[int, int]) -> CellOutcome:
        s = self.settings
        assert self.altitude_m is not None
        n, e, d = self.geo.cell_to_ned(target[0], target[1], self.altitude_m)
        radius2 = (s.acceptance_frac * self.geo.cell_m) ** 2
        timeout = s.arrival_timeout_s(self.geo.cell_m)
        retries = 0
        with self._cond:
            blocked_before = self._blocked_events
            self._arrive_at, self._arrive_ms = (n, e, radius2), None
        t_send = time.monotonic()

        def arrived() -> bool:
            p = self.position_ned
            return (
                self._pos_wire >= t_send
                and p is not None
                and (p[0] - n) ** 2 + (p[1] - e) ** 2 <= radius2
            )

        def done() -> bool:  # arrived, refused, or the vehicle left offboard on its own
            return self._blocked_events != blocked_before or self._mode_left or arrived()

        try:
            self._setpoint(n, e, d)
            self.setpoints_sent += 1
            while not self._wait(done, time.monotonic() + timeout):
                if retries >= s.max_retries:
                    break
                retries += 1
                self.retries += 1
                self._setpoint(n, e, d)
                self.setpoints_sent += 1
            with self._cond:
                self._check_mode(f"flying to cell {target}")
                refused = self._blocked_events != blocked_before
                reached = not refused and arrived()
                moved_pos = self._pos_wire >= t_send
                since_ms = (self._arrive_ms or 0) if reached else 0
        finally:
            with self._cond:
                self._arrive_at = None
        if refused:
            self.vehicle_refusals += 1
            self.sensed_blocked.add(target)
            return self._stay(from_cell, retries, "vehicle_refused")
        if not reached:
            early = self._no_arrival(target, from_cell, retries, timeout, moved_pos)
            if early is not None:
                return early
        since = t_send
        if reached and not math.isinf(s.speed_mps):
            since, since_ms = self._wait_centre(n, e)
        if s.settle_s > 0:
            self._wait(lambda: self._mode_left, time.monotonic() + s.settle_s)
        if self.proximity.stale(since, since_ms):
            self._want_senses = True
            try:
                self._wait(
                    lambda: self._mode_left or not self.proximity.stale(since, since_ms),
                    time.monotonic() + s.sense_timeout_s,
                )
            finally:
                self._want_senses = False
        with self._cond:
            self._check_mode(f"taking the senses of cell {target}")
            self.cell = target
            self._take_senses(target, since, since_ms)
            return self._arrived_outcome(target, from_cell, retries)

    def _wait_centre(self, n: float, e: float) -> tuple[float, int]:
        """Moving vehicle: wait (at most approach_s) for a position near the centre; the senses
        count from the wire time (and the vehicle's clock) of the position that showed it."""
        s = self.settings
        r2 = (s.centre_frac * self.geo.cell_m) ** 2

        def at_centre() -> bool:
            p = self.position_ned
            return p is not None and (p[0] - n) ** 2 + (p[1] - e) ** 2 <= r2

        if self._wait(at_centre, time.monotonic() + s.approach_s(self.geo.cell_m)):
            return min(self._tap_pos_time, self._pos_time), self._pos_boot_ms
        return time.monotonic(), self._pos_boot_ms

    def sense(self) -> SenseReport:
        """Current cell, blocked neighbours and the patients detected there so far."""
        if self.cell is None:
            raise BridgeError("call prepare() before sense()")
        self._kick()
        with self._cond:
            dets = list(self._dets_by_cell.get(self.cell, ()))
            pos = self.position_ned
        return SenseReport(self.cell, self._neighbours(self.cell), dets, pos)

    def finish(self, action: str = "rtl") -> None:
        """End the flight: ``rtl`` (Action.return_to_launch), ``land`` (Action.land) or
        ``hold`` (Offboard.stop: PX4 HOLD)."""
        act = action.strip().lower()
        if act not in ("rtl", "land", "hold"):
            raise BridgeError(f"finish action {action!r} must be rtl or land")
        with self._ctl:
            self._kick()
            # MAVSDK would keep streaming the last setpoint through RTL or LAND: stop offboard
            # first (PX4 HOLD, stream ends), then change mode
            if self._offboard_on:
                self._offboard_on = False
                self._expect(_HOLD)
                try:
                    self._call("Offboard.stop", self.offboard.stop)
                except BridgeError:
                    # no HOLD ack (a bad link): MAVSDK has ended its stream anyway, and the
                    # end action below matters more than the HOLD on the way to it
                    if act == "hold":
                        raise
            want = {"rtl": _RTL, "land": _LAND, "hold": _HOLD}[act]
            self._expect(want)  # the bridge's own mode change: no ModeChanged
            if act == "rtl":
                self._call("Action.return_to_launch", self.action.return_to_launch)
            elif act == "land":
                self._call("Action.land", self.action.land)
            else:
                if self.custom_mode != want:
                    self._call("Action.hold", self.action.hold)
            self.wait_until(
                lambda: self.custom_mode == want, 3.0, f"the heartbeat to show {act.upper()}"
            )

    # -- watchdog -----------------------------------------------------------------------------

    def _standby(self) -> None:
        """While a pilot has the vehicle: a hold where it reports itself, on our own link (MAVSDK
        ends its stream once PX4 leaves offboard, and PX4 takes OFFBOARD back only with a live
        stream, so without this the pilot's switch could not hand control back). PX4 ignores it
        outside OFFBOARD."""
        p = self.position_ned
        if p is None:
            return
        ln, le = self.to_vehicle_ne(p[0], p[1])
        mav = self.link.mav
        ms = int((time.monotonic() - self._t_start) * 1000) & 0xFFFFFFFF
        msg = mav.set_position_target_local_ned_encode(
            ms, self.target_system, AUTOPILOT_COMPONENT_ID, 1, TYPE_MASK_POS_YAW,
            ln, le, p[2], 0, 0, 0, 0, 0, 0, self.geo.yaw_rad, 0,
        )  # fmt: skip
        self.mlink.send_pymavlink(msg)
        self.standby_setpoints += 1

    def _watch(self) -> None:
        period = 0.05
        while not self._closed:
            time.sleep(period)
            wd = self.settings.watchdog_s
            silent = wd is not None and time.monotonic() - self._last_kick > wd
            if self._mode_left:
                # never command HOLD over a pilot who took the vehicle; a live planner keeps
                # the stream that lets the pilot hand back
                if not silent:
                    try:
                        self._standby()
                    except Exception:  # noqa: BLE001 - a closing link: the loop ends next
                        pass
                continue
            if wd is None or not self._offboard_on:
                continue
            if time.monotonic() - self._last_kick <= wd:
                continue
            # a planner call in progress is not a stall: never fight it for the lock
            if not self._ctl.acquire(blocking=False):
                continue
            try:
                if self._closed or not self._offboard_on:
                    continue
                if time.monotonic() - self._last_kick <= wd:
                    continue
                self._offboard_on = False
                self._held_by_watchdog = True
                self.watchdog_holds += 1
                self._expect(_HOLD)  # our own HOLD: no mode change by the vehicle
                try:
                    # HOLD where it is and end MAVSDK's stream of the stale setpoint; async,
                    # so a dead link cannot hold the lock for MAVSDK's command timeout
                    self.offboard.stop_async(_ignore_result)
                except Exception:  # noqa: BLE001 - PX4's own offboard-loss failsafe remains
                    pass
            finally:
                self._ctl.release()

    # -- lifecycle ----------------------------------------------------------------------------

    def close(self) -> None:
        """Stop the watchdog, MAVSDK and the link, and close the log."""
        if self._closed:
            return
        self._closed = True
        if self._watchdog.is_alive() and threading.current_thread() is not self._watchdog:
            self._watchdog.join(timeout=1.0)
        self.mlink.on_message = None
        self.mlink.close()
        self._close_tlog()

    def __enter__(self) -> MavsdkVehicle:
        return self


def connect_mavsdk_vehicle(
    url: str,
    geo: GeoFrame,
    safety: SafetyLimits | None = None,
    flavour: str | None = None,
    tlog: str | os.PathLike[str] | TlogWriter | None = None,
    heartbeat_timeout_s: float = 10.0,
    arm: bool = False,
    signing_key: bytes | str | None = None,
    *,
    settings: BridgeSettings | None = None,
    known_blocked: Iterable[tuple[int, int]] = (),
    sysid: int | None = None,
    notice: Any = None,
    tlog_append: bool = False,
) -> MavsdkVehicle:
    """:func:`bridge.vehicle.connect_vehicle` through MAVSDK (same arguments; URLs as the
    pymavlink backend takes them, or MAVSDK's spellings). PX4 only.

    ``signing_key`` (32 bytes or a passphrase, as for the pymavlink backend): MAVSDK itself
    cannot sign, so our transport does (:meth:`MavsdkLink.setup_signing`); this is said at
    start on ``notice`` (default stderr), never done silently. ``tlog_append`` continues an
    existing ``.tlog`` at a path (a resumed flight), as for the pymavlink backend."""
    if flavour is not None and flavour.strip().lower() != "px4":
        raise BridgeError(
            f"the mavsdk backend flies PX4 only (Offboard); --autopilot {flavour} needs "
            "--backend pymavlink"
        )
    try:
        import mavsdk  # noqa: F401
    except ImportError as e:
        raise BridgeError("the mavsdk backend needs the mavsdk package (4.x)") from e
    writer, owns = open_tlog(tlog, tlog_append)
    mlink: MavsdkLink | None = None
    signing = "off"
    try:
        key = None if signing_key is None else signing_key_from(signing_key)
        mlink = MavsdkLink(url, tlog=writer, signing_key=key)
        if key is not None:
            signing = SIGNED_BY_TRANSPORT
            (notice or sys.stderr).write(SIGNING_NOTICE + "\n")
        # our heartbeat wait (one-line errors, sysid choice); MAVSDK sees every packet of it
        hb = mlink.link.wait_heartbeat(heartbeat_timeout_s, sysid)
        if int(hb.autopilot) != PX4.autopilot_id:
            raise BridgeError(
                f"the vehicle on {url} is not PX4 (heartbeat autopilot {int(hb.autopilot)}): "
                "the mavsdk backend flies PX4 only; use --backend pymavlink (the built-in mock: "
                "or --flavour px4)"
            )
        mlink.start()
        system = _find_system(mlink, int(hb.get_srcSystem()), heartbeat_timeout_s)
        return MavsdkVehicle(
            mlink,
            system,
            geo,
            safety or SafetyLimits(),
            settings=settings,
            arm=arm,
            known_blocked=known_blocked,
            tlog=writer,
            owns_tlog=owns,
            signing=signing,
        )
    except BaseException:
        if mlink is not None:
            mlink.close()
        if owns and writer is not None:
            writer.close()
        raise


def _find_system(mlink: MavsdkLink, sysid: int, timeout_s: float) -> Any:
    """MAVSDK's System for ``sysid`` (only that vehicle's packets reach MAVSDK)."""
    system = mlink.sdk.first_autopilot(max(timeout_s, 0.5))
    deadline = time.monotonic() + timeout_s
    while system is None or system.get_system_id() != sysid:
        if time.monotonic() >= deadline:
            raise BridgeError(
                f"MAVSDK did not recognise the autopilot (system {sysid}) on {mlink.url} "
                f"within {timeout_s:g} s"
            )
        time.sleep(0.02)
        systems = [s for s in mlink.sdk.get_systems() if s.get_system_id() == sysid]
        system = systems[0] if systems else None
    return system
