"""The vehicle as the planner sees it: connect, prepare, go to a cell, sense, finish.

One :class:`Vehicle` per link. All receiving happens in the caller's thread (inside the calls
below); a background :class:`~bridge.flavours.base.KeepAlive` thread only *sends* (our 1 Hz GCS
heartbeat, and PX4's setpoint stream).

``goto_cell(x, y)``:

1. the safety gate (:func:`bridge.safety.check_setpoint`): a cell off the grid, outside the fence,
   known blocked (mission map) or sensed blocked (proximity, refreshed at every arrival) gets
   ``blocked=True, moved=False`` at once, *without any traffic* (the paper's bump);
2. otherwise the flavour's position setpoint goes out, and the bridge waits for a
   LOCAL_POSITION_NED (GLOBAL_POSITION_INT with ``setpoint_frame="global"``) newer than the
   setpoint and within the acceptance radius (``acceptance_frac * cell_m``, default 0.25 cells)
   of the target. The wait is ``arrival_base_s + arrival_k * cell_m / speed_mps`` (so the same
   mission works on the instant mock, ``speed_mps=inf``, and on a real copter); on timeout the
   setpoint is sent again, up to ``max_retries`` times (counted). Flavours without a setpoint
   stream (ArduPilot) also repeat the setpoint every ``keepalive_s`` meanwhile (counted as
   ``setpoint_keepalives``): a lost setpoint or arrival costs that, not a whole timeout. A
   vehicle silent for ``safety.link_timeout_s`` (at least 1.5 s: no heartbeat, no telemetry)
   raises ``LinkLost`` at once, between resends;
3. a STATUSTEXT "target blocked" from the vehicle (the mock's refusal, MAVLink conventions) ends
   the step as a bump with traffic, and the target joins the sensed-blocked cells;
4. after the retries: if the vehicle is nearest the target it counts as arrived, if it is still
   nearest its start cell the step did not happen (``moved=False, blocked=False,
   reason="no_progress"``: a timeout under packet loss is no obstacle; only the vehicle's
   refusal or a proximity reading marks a cell blocked); anywhere else is an error.

Senses for the new cell (``neighbours_blocked`` in action order, ``detections``) are the readings
made there. When the vehicle stamps its messages (the autopilot's ``time_boot_ms``, as the mock,
PX4 and ArduPilot do) a DISTANCE_SENSOR/OBSTACLE_DISTANCE counts only if it was made at or after
the first position report inside the target radius (the arrival): under latency a reading made
at the old cell can arrive after the setpoint, even after the arrival, and must not mark a free
neighbour blocked. Unstamped ones (0, or a companion computer's own clock) count when received
after the setpoint (the instant mock sends them just before its arrival position, in the same
datagram). A reading older than the one held for its direction (reordered) is dropped.
Directions that have a sensor but no fresh reading are waited for, up to
``sense_timeout_s``, asking for them again every ``keepalive_s`` (counted as ``sense_requests``)
in case the arrival bundle was lost: the instant mock by repeating the setpoint (it re-sends
senses and position), a moving vehicle by MAV_CMD_REQUEST_MESSAGE.
``neighbours_blocked[a]`` is True when the neighbour is off the grid, in the known map, or
sensed blocked.

Detections (NAMED_VALUE_INT "PATIENT" from component 191) are attributed by the vehicle's
reported position when they arrive, never by the setpoint: the cell of the last position report
of the datagram that carries the detection (the mock's arrival bundle puts the new cell's
position right after its detection), else of the latest position received before it. A late
repeat of the cell being left, or one arriving during ``prepare()`` after a link loss, thus stays
with the cell the vehicle was really in. A patient has one cell: once found, its detections
elsewhere are ignored (counted as ``detections_elsewhere``).

A moving vehicle (finite ``speed_mps``) counts as arrived inside the acceptance radius, short
of the cell centre, while it (and the mock in real time) reports the new cell's senses at the
centre: the step then waits, at most ``approach_s``, for a position within ``centre_frac`` of a
cell from the centre and takes the senses from then on. ``settle_s`` adds a dwell.

Mode watch: the vehicle may leave the setpoint mode (PX4 OFFBOARD, ArduPilot GUIDED) on its
own: a pilot's RC switch, another ground station, its failsafe (battery, geofence, offboard
loss). The bridge keeps the mode it last asked for (each DO_SET_MODE it sends, whoever calls:
``prepare()``, ``finish()``, the flight's link-loss action through ``send``); a heartbeat showing
another mode once the setpoint mode was confirmed is the vehicle's doing (a heartbeat sent
before the confirming one and overtaken on the link is not). It is never fought: ``goto_cell``
raises :class:`~bridge.errors.ModeChanged` (``.mode`` = the new mode's name) before any setpoint
when the last heartbeat shows another mode (armed), and within a step as soon as a heartbeat
shows it; meanwhile the PX4 stream carries only a hold where the vehicle reports itself (PX4
ignores it outside OFFBOARD but takes OFFBOARD back only with a live stream: the pilot's switch
hands control back) and ArduPilot's stall hold is not sent. The flight can check
``in_setpoint_mode`` / ``mode_left_by_vehicle`` between steps (no traffic, as of the last
message read). ``prepare()`` retakes the setpoint mode deliberately (operator hands back,
resume) and clears the watch.

ArduPilot take-off: if the NAV_TAKEOFF ACK is lost, the resend is refused (the vehicle takes
off only from the ground, and it is already climbing); a refusal while the vehicle is airborne
(:meth:`Vehicle.airborne`) is taken as that, and ``prepare()`` waits for the altitude.
"""

from __future__ import annotations

import hashlib
import math
import os
import time
from collections import deque
from collections.abc import Iterable
from dataclasses import dataclass, field
from typing import Any

from bridge.errors import BridgeError, CommandRefused, LinkLost, ModeChanged
from bridge.flavours import Flavour, KeepAlive, flavour_class
from bridge.flavours.base import NOT_ARMED_MESSAGE
from bridge.geo import GeoFrame
from bridge.mavlink import AUTOPILOT_COMPONENT_ID, Link, mavlink
from bridge.safety import SafetyLimits, check_setpoint
from bridge.sensing import (
    DETECTOR_COMPONENT_ID,
    N_DIRECTIONS,
    Proximity,
    neighbour_cell,
    parse_detection,
)
from bridge.tlog import TlogWriter

_RESULT_NAMES = {
    0: "ACCEPTED",
    1: "TEMPORARILY_REJECTED",
    2: "DENIED",
    3: "UNSUPPORTED",
    4: "FAILED",
    5: "IN_PROGRESS",
    6: "CANCELLED",
}
BLOCKED_TEXT = "target blocked"
_HEARTBEAT_FLOOR_S = 1.5  # vehicle heartbeats come at 1 Hz: a shorter gap is no link loss
# state that only the autopilot itself may set; proximity and detections may come from any
# component of the vehicle (companion computers run obstacle sensors and the detector)
_AUTOPILOT_ONLY = frozenset(
    {
        "HEARTBEAT",
        "LOCAL_POSITION_NED",
        "GLOBAL_POSITION_INT",
        "ATTITUDE",
        "COMMAND_ACK",
        "HOME_POSITION",
        "GPS_GLOBAL_ORIGIN",
        "SYS_STATUS",
        "EXTENDED_SYS_STATE",
    }
)
# a heartbeat sent (packet sequence) before the one that showed the bridge's mode, arriving
# this soon after it, was overtaken on the link (reordering): no mode change by the vehicle
_LATE_HEARTBEAT_S = 1.0
MAV_CMD_DO_SET_MODE = 176
COMMAND_LONG_ID = 76
AIRBORNE_CLIMB_M = 0.3  # climbed this much since the take-off was sent: it is taking off
MAV_LANDED_STATE_IN_AIR, MAV_LANDED_STATE_TAKEOFF = 2, 3


@dataclass(frozen=True)
class BridgeSettings:
    """Timing and behaviour knobs of the bridge (mission ``bridge:`` settings)."""

    acceptance_frac: float = 0.25  # arrival radius as a fraction of the cell size
    speed_mps: float = 5.0  # vehicle ground speed; math.inf for the instant mock
    arrival_base_s: float = 1.0
    arrival_k: float = 2.0  # slack factor on the nominal travel time of one cell
    max_retries: int = 3  # setpoint resends per step
    command_timeout_s: float = 0.5  # wait for a COMMAND_ACK (MAVSDK: 0.5 s)
    command_retries: int = 4  # resends of an unanswered COMMAND_LONG
    stream_hz: float = 20.0  # PX4 setpoint stream (> 2 Hz required)
    px4_prestream_s: float = 1.2  # PX4 wants > 1 s of stream before it enables OFFBOARD
    watchdog_s: float | None = 3.0  # pause the stream when the planner is silent this long
    climb_mps: float = 2.0
    settle_s: float = 0.0  # dwell after arrival (camera), senses keep coming in meanwhile
    centre_frac: float = 0.1  # moving vehicles: "at the centre" radius, fraction of a cell
    sense_timeout_s: float = 0.5
    position_timeout_s: float = 5.0  # wait for the first position report
    detector_component: int = DETECTOR_COMPONENT_ID
    setpoint_frame: str = "local"  # "local" (LOCAL_NED) or "global" (ArduPilot GLOBAL_INT)
    use_home_offset: bool = True  # place the vehicle's local frame by HOME_POSITION/origin
    home_timeout_s: float = 1.0  # how long prepare() waits for HOME_POSITION
    adjacent_only: bool = False  # refuse cells that are not the current one or a neighbour
    # repeat the setpoint / ask for lost senses this often while waiting; None: from the
    # arrival timeout (a quarter, 0.1..1 s); 0: never (only the max_retries timeouts)
    keepalive_s: float | None = None

    def __post_init__(self) -> None:
        if self.setpoint_frame not in ("local", "global"):
            raise ValueError(f"setpoint_frame {self.setpoint_frame!r} must be local or global")
        if not 0 < self.acceptance_frac <= 0.5:
            raise ValueError("acceptance_frac must be in (0, 0.5]: beyond that cells overlap")
        if self.stream_hz <= 2.0:
            raise ValueError("stream_hz must exceed 2 Hz (PX4 offboard requirement)")
        if self.speed_mps <= 0 or self.arrival_base_s <= 0 or self.max_retries < 0:
            raise ValueError("speed_mps and arrival_base_s must be positive, max_retries >= 0")

    def approach_s(self, cell_m: float) -> float:
        """Moving vehicles: how long after entering the acceptance radius to wait for the
        vehicle to reach the cell centre (where it reports its senses), at most."""
        if math.isinf(self.speed_mps):
            return 0.0
        return 2.0 * self.acceptance_frac * cell_m / self.speed_mps + 0.3

    def keepalive_interval_s(self, cell_m: float) -> float:
        """How often a step repeats its setpoint (flavours without a stream) and asks for
        missing senses while it waits (0: never)."""
        if self.keepalive_s is not None:
            return max(0.0, self.keepalive_s)
        return min(1.0, max(0.1, self.arrival_timeout_s(cell_m) / 4.0))

    def arrival_timeout_s(self, cell_m: float) -> float:
        """How long to wait for arrival at a neighbouring cell before resending."""
        if math.isinf(self.speed_mps):
            return self.arrival_base_s
        return self.arrival_base_s + self.arrival_k * cell_m / self.speed_mps


@dataclass
class CellOutcome:
    """The result of one ``goto_cell``: where the vehicle is now and what it senses there."""

    cell: tuple[int, int]
    moved: bool
    blocked: bool
    detections: list[int] = field(default_factory=list)
    neighbours_blocked: list[bool] = field(default_factory=lambda: [False] * N_DIRECTIONS)
    elapsed_s: float = 0.0
    retries: int = 0
    reason: str = ""  # why not moved: a gate reason, "vehicle_refused" or "no_progress"
    sent: bool = False  # whether a setpoint went out


@dataclass
class SenseReport:
    cell: tuple[int, int]
    neighbours_blocked: list[bool]
    detections: list[int]
    position_ned: tuple[float, float, float] | None


class VehicleTelemetry:
    """What both backends' vehicles do alike with the telemetry they receive (mode, armed,
    home, attitude, status, detections, neighbour senses, the mode watch) and the planner's
    calls that need no transport (``restore``, the mode properties); each backend class adds
    its own transport, commands and stepping. Handlers run where the backend receives (the
    caller's thread for pymavlink, the tap's reader thread under a lock for MAVSDK)."""

    def _init_telemetry(self, known_blocked: Iterable[tuple[int, int]]) -> None:
        """The state the shared handlers keep (called by each backend's ``__init__``)."""
        self.yaw_rad: float | None = None
        self.battery_pct: int | None = None
        self.landed_state: int | None = None  # EXTENDED_SYS_STATE, once heard
        self.proximity = Proximity(self.geo.cell_m, self.geo.heading_deg)
        # mission-frame NED of the vehicle's local-frame origin (its EKF origin)
        self.local_offset: tuple[float, float] = (0.0, 0.0)
        self.local_offset_source: str | None = None
        self._raw_local: tuple[float, float, float] | None = None  # as the vehicle sent it
        self.position_ned: tuple[float, float, float] | None = None  # mission frame
        self._pos_count = 0
        self._pos_time = 0.0  # receive time (batch) of the latest position
        self._pos_boot_ms = 0  # the vehicle's clock of the latest position (0: not stamped)
        # the step's target (north, east, radius^2) and the vehicle's clock of the first
        # position report inside it: senses of the new cell count from then (stale senses)
        self._arrive_at: tuple[float, float, float] | None = None
        self._arrive_ms: int | None = None
        self._blocked_events = 0
        self.statustexts: deque[tuple[float, int, str]] = deque(maxlen=20)
        # grid state
        self.altitude_m: float | None = None
        self.cell: tuple[int, int] | None = None
        self.known_blocked: set[tuple[int, int]] = {(int(c[0]), int(c[1])) for c in known_blocked}
        self.sensed_blocked: set[tuple[int, int]] = set()
        self._dets_by_cell: dict[tuple[int, int], list[int]] = {}
        self.found: dict[int, tuple[int, int]] = {}  # patient id -> cell of first detection
        self._pending_dets: list[int] = []  # detections of the datagram being dispatched
        # mode watch: the mode the bridge last asked for, whether a heartbeat has shown it
        # since, and whether the vehicle then left the setpoint mode on its own
        self._mode_cmd: int | None = None
        self._mode_ok_at: float | None = None
        self._mode_ok_seq: int | None = None  # packet sequence of the confirming heartbeat
        self._mode_left = False
        # counters
        self.setpoints_sent = 0
        self.retries = 0
        self.gate_refusals: dict[str, int] = {}
        self.vehicle_refusals = 0
        self.ignored_msgs = 0
        self.detection_msgs = 0
        self.detections_elsewhere = 0  # a found patient reported at another cell: ignored
        self.mode_changes_by_vehicle = 0  # times the vehicle left the setpoint mode itself

    @property
    def armed(self) -> bool:
        return bool(self.base_mode & 128)

    @property
    def mode(self) -> str:
        return self.flavour.mode_name(self.custom_mode)

    @property
    def last_heartbeat_age_s(self) -> float:
        """Seconds since the vehicle's last heartbeat (link-loss watch, issue 5)."""
        return time.monotonic() - self.link.last_vehicle_heartbeat

    def link_ok(self) -> bool:
        return self.last_heartbeat_age_s < self.safety.link_timeout_s

    def _check_prepare(self, altitude_m: float) -> None:
        """prepare()'s checks, before any command goes out."""
        if not (math.isfinite(altitude_m) and altitude_m > 0):
            raise BridgeError(f"flight altitude {altitude_m!r} must be a positive number")
        if altitude_m > self.safety.max_alt_m:
            raise BridgeError(
                f"flight altitude {altitude_m:g} m is above the mission's "
                f"maximum of {self.safety.max_alt_m:g} m"
            )
        if not self.armed and not self.arm:
            raise BridgeError(NOT_ARMED_MESSAGE)

    def _cell_after_prepare(self) -> tuple[int, int]:
        """The cell the vehicle is in once it flies at the search altitude (must be a grid
        cell)."""
        assert self.position_ned is not None
        n, e, _ = self.position_ned
        cell = self.geo.ned_to_cell(n, e)
        if not self.geo.in_grid(*cell):
            raise BridgeError(
                f"the vehicle is {n:.1f} m north, {e:.1f} m east of the mission origin, outside "
                f"the {self.geo.width}x{self.geo.height} grid; fly it into the area first"
            )
        return cell

    def _close_tlog(self) -> None:
        if self._owns_tlog and self.tlog is not None:
            self.tlog.close()

    # -- the mode watch -------------------------------------------------------------------------

    @property
    def in_setpoint_mode(self) -> bool:
        """The vehicle is in the setpoint mode (OFFBOARD/GUIDED) the bridge put it in, and has
        not left it since (as of the last heartbeat received; nothing is sent or read)."""
        sp = self._setpoint_custom_mode()
        return (
            self._mode_cmd == sp
            and self._mode_ok_at is not None
            and not self._mode_left
            and self.custom_mode == sp
        )

    @property
    def mode_left_by_vehicle(self) -> str | None:
        """The vehicle's current mode (name) once it left the bridge's setpoint mode without
        the bridge asking (a pilot, another ground station, its own failsafe); None otherwise.
        Stays set, and the bridge sends no setpoint, until ``prepare()`` takes control back."""
        return self.mode if self._mode_left else None

    def _setpoint_custom_mode(self) -> int:
        return int(self.flavour.modes[self.flavour.setpoint_mode])

    def expect_mode(self, custom_mode: int) -> None:
        """The bridge itself asks for ``custom_mode`` (any of its commands or the flight's
        link-loss action): a change to it is no mode change by the vehicle."""
        if custom_mode != self._mode_cmd:
            self._mode_cmd = custom_mode
            self._mode_ok_at = time.monotonic() if self.custom_mode == custom_mode else None
            self._mode_ok_seq = None
        self._mode_left = False

    def _forget_mode(self) -> None:
        # prepare(): the bridge retakes control deliberately, whatever mode it finds
        self._mode_cmd = self._mode_ok_at = self._mode_ok_seq = None
        self._mode_left = False

    def _on_heartbeat(self, msg: Any) -> None:
        if msg.get_srcComponent() != AUTOPILOT_COMPONENT_ID:
            return
        cm = int(msg.custom_mode)
        self.custom_mode = cm
        self.base_mode = int(msg.base_mode)
        want = self._mode_cmd
        if want is None:
            return
        now = time.monotonic()
        seq = int(msg.get_seq())
        if cm == want:
            if self._mode_ok_at is None:
                self._mode_ok_at, self._mode_ok_seq = now, seq
            return
        if self._mode_ok_at is None or self._mode_left or want != self._setpoint_custom_mode():
            return  # not confirmed yet, already noticed, or a mode the bridge left itself
        ok_seq = self._mode_ok_seq
        if (
            ok_seq is not None
            and now - self._mode_ok_at < _LATE_HEARTBEAT_S
            and 0 < (ok_seq - seq) % 256 < 128
        ):
            return  # sent before the heartbeat that showed the change: overtaken on the link
        self._mode_left = True
        self.mode_changes_by_vehicle += 1

    def _check_mode(self, doing: str) -> None:
        """ModeChanged when the vehicle left the setpoint mode on its own: never fight it."""
        if not self._mode_left:
            return
        sp = self.flavour.setpoint_mode
        raise ModeChanged(
            f"the vehicle left {sp} for {self.mode} without the bridge asking (a pilot, a "
            f"ground station or its failsafe) while {doing}; the bridge does not fight it: "
            f"prepare() takes control back" + self._recent_text_hint(),
            mode=self.mode,
        )

    def _check_mode_before_step(self) -> None:
        """Before a setpoint goes out: the vehicle must be in the setpoint mode."""
        self._check_mode("a step began")
        sp = self._setpoint_custom_mode()
        if self.armed and self.custom_mode != sp:
            # not left on its own, but not following setpoints either (a mode the bridge set:
            # finish, the link-loss action): a setpoint now would be ignored or fight it
            raise ModeChanged(
                f"the vehicle is in {self.mode}, not {self.flavour.setpoint_mode}: call "
                "prepare() before goto_cell()",
                mode=self.mode,
            )

    # -- telemetry ------------------------------------------------------------------------------

    def _on_home_position(self, msg: Any) -> None:
        # home in global and in the vehicle's local frame at once: the local origin follows
        if not (math.isfinite(msg.x) and math.isfinite(msg.y)):
            return
        n, e, _ = self.geo.global_to_ned(msg.latitude * 1e-7, msg.longitude * 1e-7)
        self._set_offset(n - msg.x, e - msg.y, "HOME_POSITION")

    def _on_global_origin(self, msg: Any) -> None:
        n, e, _ = self.geo.global_to_ned(msg.latitude * 1e-7, msg.longitude * 1e-7)
        self._set_offset(n, e, "GPS_GLOBAL_ORIGIN")

    def _set_offset(self, north: float, east: float, source: str) -> None:
        if not (self.settings.use_home_offset and self.settings.setpoint_frame == "local"):
            return
        # below lat/lon resolution (1e-7 deg ~ 1.1 cm) an offset is rounding noise
        dn = north if abs(north) >= 0.05 else 0.0
        de = east if abs(east) >= 0.05 else 0.0
        self.local_offset = (dn, de)
        self.local_offset_source = source
        if self._raw_local is not None:  # the last position, in the newly placed frame
            x, y, z = self._raw_local
            self.position_ned = (x + dn, y + de, z)

    def to_vehicle_ne(self, north: float, east: float) -> tuple[float, float]:
        """Mission-frame (north, east) -> the vehicle's LOCAL_NED frame."""
        dn, de = self.local_offset
        return (north - dn, east - de)

    def _on_attitude(self, msg: Any) -> None:
        if math.isfinite(msg.yaw):
            self.yaw_rad = msg.yaw

    def _on_extended_sys_state(self, msg: Any) -> None:
        self.landed_state = int(msg.landed_state)

    def _on_proximity(self, msg: Any) -> None:
        # the autopilot's own stamps share its positions' clock; a companion's do not
        same_clock = msg.get_srcComponent() == AUTOPILOT_COMPONENT_ID
        yaw = self.geo.yaw_rad if self.yaw_rad is None else self.yaw_rad
        self.proximity.update(msg, yaw, self.link.batch_time, clock=same_clock)

    def _note_position(self, north: float, east: float, boot_ms: int) -> None:
        """A position report (mission frame) with the vehicle's clock: the first one inside
        the step's target radius dates the arrival."""
        self._pos_boot_ms = boot_ms
        t = self._arrive_at
        if t is not None and self._arrive_ms is None:
            if (north - t[0]) ** 2 + (east - t[1]) ** 2 <= t[2]:
                self._arrive_ms = boot_ms

    def _on_named_value_int(self, msg: Any) -> None:
        pid = parse_detection(msg, self.settings.detector_component)
        if pid is None:
            return
        self.detection_msgs += 1
        # placed once the whole datagram is in: a position after it in the same datagram
        # (the arrival bundle) is where the vehicle was when it saw the patient
        self._pending_dets.append(pid)

    def _on_datagram_end(self) -> None:
        if not self._pending_dets:
            return
        pids, self._pending_dets = self._pending_dets, []
        cell = self._reported_cell()
        if cell is None:
            return  # no position yet: nowhere to put it (the detector repeats at 2 Hz)
        for pid in pids:
            where = self.found.get(pid)
            if where is not None and where != cell:
                self.detections_elsewhere += 1  # e.g. a reordered late repeat
                continue
            self._record_detection(cell, pid)

    def _reported_ned(self) -> tuple[float, float, float] | None:
        """The vehicle's latest position report as received (mission frame)."""
        return self.position_ned

    def _reported_cell(self) -> tuple[int, int] | None:
        """The grid cell of the vehicle's latest position report (None: none, off the grid)."""
        p = self._reported_ned()
        if p is None:
            return None
        c = self.geo.ned_to_cell(p[0], p[1])
        return c if self.geo.in_grid(*c) else None

    def _record_detection(self, cell: tuple[int, int], pid: int) -> None:
        lst = self._dets_by_cell.setdefault(cell, [])
        if pid not in lst:
            lst.append(pid)
        self.found.setdefault(pid, cell)

    def _on_statustext(self, msg: Any) -> None:
        text = msg.text if isinstance(msg.text, str) else msg.text.decode("utf-8", "replace")
        self.statustexts.append((time.monotonic(), int(msg.severity), text))
        if BLOCKED_TEXT in text.lower() and msg.get_srcComponent() == AUTOPILOT_COMPONENT_ID:
            self._blocked_events += 1

    def _on_sys_status(self, msg: Any) -> None:
        if msg.battery_remaining >= 0:
            self.battery_pct = int(msg.battery_remaining)

    def _recent_text_hint(self, window_s: float = 5.0) -> str:
        now = time.monotonic()
        texts = [t for (ts, _sev, t) in list(self.statustexts) if now - ts <= window_s]
        return f" (vehicle says: {texts[-1]})" if texts else ""

    # -- grid state -----------------------------------------------------------------------------

    def set_known_blocked(self, cells: Iterable[tuple[int, int]]) -> None:
        """Obstacles known before flight (the mission's known map)."""
        self.known_blocked = {(int(c[0]), int(c[1])) for c in cells}

    def restore(
        self,
        sensed_blocked: Iterable[tuple[int, int]] = (),
        detections: Iterable[tuple[tuple[int, int], int]] = (),
    ) -> None:
        """What an earlier connection of the same flight knew (``planner fly --resume``): the
        cells sensed blocked (gate and ``neighbours_blocked``) and the finds as ``(cell,
        patient id)`` pairs (so the patient stays with its cell, see the module docstring)."""
        for c in sensed_blocked:
            self.sensed_blocked.add((int(c[0]), int(c[1])))
        for cell, pid in detections:
            self._record_detection((int(cell[0]), int(cell[1])), int(pid))

    def _gate(self, x: int, y: int, t0: float) -> CellOutcome | None:
        """The safety gate: the bump (no traffic) for a refused cell, None for a cell to fly."""
        assert self.cell is not None and self.altitude_m is not None
        cur = self.cell
        gate = check_setpoint(
            self.geo,
            self.safety,
            x,
            y,
            self.altitude_m,
            self.known_blocked,
            self.sensed_blocked,
            cur,
            self.settings.adjacent_only,
        )
        if gate.allowed:
            return None
        self.gate_refusals[gate.reason] = self.gate_refusals.get(gate.reason, 0) + 1
        return CellOutcome(
            cur, False, True, [], self._neighbours(cur), time.perf_counter() - t0, 0,
            gate.reason, False,
        )  # fmt: skip

    def _take_senses(self, target: tuple[int, int], since: float, since_ms: int) -> None:
        """The new cell's neighbours from the readings made there (see ``Proximity.fresh``):
        a fresh reading marks or clears the neighbour, a stale one tells nothing."""
        prox = self.proximity
        for a in range(N_DIRECTIONS):
            if prox.fresh(a, since, since_ms):
                c = neighbour_cell(target[0], target[1], a)
                if prox.blocked[a]:
                    self.sensed_blocked.add(c)
                else:
                    self.sensed_blocked.discard(c)  # dynamic obstacles move away too

    def _arrived_outcome(
        self, target: tuple[int, int], from_cell: tuple[int, int], retries: int
    ) -> CellOutcome:
        return CellOutcome(
            target, target != from_cell, False, list(self._dets_by_cell.get(target, ())),
            self._neighbours(target), 0.0, retries, "", True,
        )  # fmt: skip

    def _stay(
        self, cell: tuple[int, int], retries: int, reason: str, blocked: bool = True
    ) -> CellOutcome:
        return CellOutcome(
            cell, False, blocked, [], self._neighbours(cell), 0.0, retries, reason, True
        )

    def _no_arrival(
        self,
        target: tuple[int, int],
        from_cell: tuple[int, int],
        retries: int,
        timeout: float,
        moved_pos: bool,
    ) -> CellOutcome | None:
        """After the resends without an arrival: the step's outcome (see the module
        docstring, point 4), or None when the vehicle is nearest the target (arrived)."""
        p = self.position_ned
        if p is None or not moved_pos:
            # no position since the last resend either: the outcome is unknown (a link going
            # down), not "no progress"; the flight settles it once the link is back
            raise LinkLost(
                f"no position from the vehicle on {self.link.url} for "
                f"{timeout * (retries + 1):.1f} s while flying to cell {target}"
            )
        where = self.geo.ned_to_cell(p[0], p[1])
        if where == from_cell and where != target:
            # nothing happened (e.g. every setpoint lost): no move, but no obstacle either
            return self._stay(from_cell, retries, "no_progress", blocked=False)
        if where != target:
            raise BridgeError(
                f"the vehicle did not reach cell {target} after {retries} resends; it is "
                f"nearest cell {where} ({p[0]:.1f} m N, {p[1]:.1f} m E)"
            )
        return None

    def _neighbours(self, cell: tuple[int, int]) -> list[bool]:
        out = []
        for a in range(N_DIRECTIONS):
            c = neighbour_cell(cell[0], cell[1], a)
            out.append(
                not self.geo.in_grid(*c) or c in self.known_blocked or c in self.sensed_blocked
            )
        return out

    def __exit__(self, *exc: object) -> None:
        self.close()


class Vehicle(VehicleTelemetry):
    """A connected autopilot (see the module docstring for the step semantics)."""

    def __init__(
        self,
        link: Link,
        geo: GeoFrame,
        safety: SafetyLimits,
        flavour_cls: type[Flavour],
        *,
        settings: BridgeSettings | None = None,
        arm: bool = False,
        known_blocked: Iterable[tuple[int, int]] = (),
        tlog: TlogWriter | None = None,
        owns_tlog: bool = False,
    ) -> None:
        self.link = link
        self.geo = geo
        self.safety = safety
        self.settings = settings or BridgeSettings()
        self.arm = arm
        self.tlog = tlog
        self._owns_tlog = owns_tlog
        if link.vehicle_sysid is None:
            raise BridgeError("connect first: no vehicle heartbeat on this link")
        self.sysid = link.vehicle_sysid
        self.target_system = self.sysid
        self.target_component = AUTOPILOT_COMPONENT_ID
        self._t0 = time.monotonic()
        # telemetry state
        hb = link.vehicle_heartbeat
        self.custom_mode: int = int(hb.custom_mode)
        self.base_mode: int = int(hb.base_mode)
        self.autopilot_id: int = int(hb.autopilot)
        self._init_telemetry(known_blocked)
        self._last_rx = time.monotonic()  # the latest packet of any kind from the vehicle
        self._acks: dict[int, Any] = {}
        self._sense_kinds: set[int] = set()  # message ids of the proximity sensors heard
        # counters (the shared ones are in _init_telemetry)
        self.rtt_s: float | None = None  # the slowest clean COMMAND_ACK round trip so far
        self.setpoint_keepalives = 0  # setpoint repeats while waiting for an arrival
        self.sense_requests = 0  # REQUEST_MESSAGEs for senses missing after an arrival
        self.link_lost_in_step = 0  # steps given up because the heartbeat went stale
        self._dispatch = {
            "HEARTBEAT": self._on_heartbeat,
            "LOCAL_POSITION_NED": self._on_local_position,
            "GLOBAL_POSITION_INT": self._on_global_position,
            "ATTITUDE": self._on_attitude,
            "DISTANCE_SENSOR": self._on_proximity,
            "OBSTACLE_DISTANCE": self._on_proximity,
            "NAMED_VALUE_INT": self._on_named_value_int,
            "COMMAND_ACK": self._on_command_ack,
            "STATUSTEXT": self._on_statustext,
            "SYS_STATUS": self._on_sys_status,
            "HOME_POSITION": self._on_home_position,
            "GPS_GLOBAL_ORIGIN": self._on_global_origin,
            "EXTENDED_SYS_STATE": self._on_extended_sys_state,
        }
        link.on_message = self._on_message
        link.on_datagram_end = self._on_datagram_end
        self.keepalive = KeepAlive(
            self, rate_hz=self.settings.stream_hz, watchdog_s=self.settings.watchdog_s
        )
        self.flavour: Flavour = flavour_cls(self)
        self.keepalive.start()

    # -- properties -----------------------------------------------------------------------------

    @property
    def flavour_name(self) -> str:
        return self.flavour.name

    @property
    def counters(self) -> dict[str, Any]:
        ln = self.link
        return {
            "msgs_in": ln.msgs_in,
            "msgs_out": ln.msgs_out,
            "bytes_in": ln.bytes_in,
            "bytes_out": ln.bytes_out,
            "bad_packets": ln.bad_packets,
            "setpoints": self.setpoints_sent,
            "retries": self.retries,
            "gate_refusals": dict(self.gate_refusals),
            "vehicle_refusals": self.vehicle_refusals,
            "stream_setpoints": self.keepalive.sent_setpoints,
            "watchdog_pauses": self.keepalive.paused_by_watchdog,
            "planner_stalls": self.keepalive.stalls,
            "ignored_msgs": self.ignored_msgs,
            "detection_msgs": self.detection_msgs,
            "detections_elsewhere": self.detections_elsewhere,
            "setpoint_keepalives": self.setpoint_keepalives,
            "sense_requests": self.sense_requests,
            "link_lost_in_step": self.link_lost_in_step,
            "mode_changes_by_vehicle": self.mode_changes_by_vehicle,
            "stream_paused_by_mode": self.keepalive.paused_by_mode,
            "stream_standby_setpoints": self.keepalive.standby_setpoints,
            "reordered_senses": self.proximity.reordered,
        }

    def time_boot_ms(self) -> int:
        return int((time.monotonic() - self._t0) * 1000) & 0xFFFFFFFF

    # -- receiving ------------------------------------------------------------------------------

    def _on_message(self, msg: Any) -> None:
        if msg.get_srcSystem() != self.sysid:
            self.ignored_msgs += 1  # another vehicle or a GCS on the same link
            return
        self._last_rx = self.link.batch_time
        t = msg.get_type()
        h = self._dispatch.get(t)
        if h is None:
            return
        if t in _AUTOPILOT_ONLY and msg.get_srcComponent() != AUTOPILOT_COMPONENT_ID:
            self.ignored_msgs += 1  # e.g. a companion computer's own position estimate
            return
        h(msg)

    def _on_local_position(self, msg: Any) -> None:
        if self.settings.setpoint_frame == "local":
            if not (math.isfinite(msg.x) and math.isfinite(msg.y) and math.isfinite(msg.z)):
                return  # an estimator without a fix (or hostile input): no position at all
            dn, de = self.local_offset
            self._raw_local = (msg.x, msg.y, msg.z)
            self.position_ned = (msg.x + dn, msg.y + de, msg.z)
            self._pos_count += 1
            self._pos_time = self.link.batch_time
            self._note_position(msg.x + dn, msg.y + de, int(msg.time_boot_ms))

    def _on_global_position(self, msg: Any) -> None:
        if self.settings.setpoint_frame == "global":
            n, e, _ = self.geo.global_to_ned(msg.lat * 1e-7, msg.lon * 1e-7)
            self.position_ned = (n, e, -msg.relative_alt * 1e-3)
            self._pos_count += 1
            self._pos_time = self.link.batch_time
            self._note_position(n, e, int(msg.time_boot_ms))

    def _on_proximity(self, msg: Any) -> None:
        self._sense_kinds.add(int(msg.get_msgId()))
        super()._on_proximity(msg)

    def _on_command_ack(self, msg: Any) -> None:
        # an ACK addressed to another GCS on a shared link is not ours (0 = not filled in)
        if getattr(msg, "target_system", 0) in (0, self.link.mav.srcSystem):
            self._acks[int(msg.command)] = msg

    def pump(self, timeout: float = 0.0) -> int:
        """Process what has arrived (waiting up to ``timeout`` s for something)."""
        self.keepalive.kick()  # a planner that listens is alive (e.g. waiting out a takeover)
        return len(self.link.recv_batch(timeout))

    def wait_until(self, pred: Any, timeout_s: float, what: str) -> None:
        """Pump messages until ``pred()`` holds; BridgeError naming ``what`` after timeout_s."""
        deadline = time.monotonic() + timeout_s
        while not pred():
            now = time.monotonic()
            if now >= deadline:
                raise BridgeError(
                    f"timed out after {timeout_s:g} s waiting for {what} on {self.link.url}"
                    + self._recent_text_hint()
                )
            self.keepalive.kick()
            self.link.recv_batch(min(deadline - now, 0.1))
            self._check_mode(f"waiting for {what}")

    def wait_position(self) -> tuple[float, float, float]:
        kind = (
            "LOCAL_POSITION_NED"
            if self.settings.setpoint_frame == "local"
            else "GLOBAL_POSITION_INT"
        )
        self.wait_until(
            lambda: self.position_ned is not None,
            self.settings.position_timeout_s,
            f"a position report ({kind})",
        )
        assert self.position_ned is not None
        return self.position_ned

    def altitude_tolerance(self, altitude_m: float) -> float:
        return max(0.5, 0.05 * altitude_m)

    def wait_altitude(self, altitude_m: float, timeout_s: float) -> None:
        tol = self.altitude_tolerance(altitude_m)
        self.wait_until(
            lambda: (
                self.position_ned is not None and abs(-self.position_ned[2] - altitude_m) <= tol
            ),
            timeout_s,
            f"the vehicle to reach {altitude_m:g} m altitude",
        )

    # -- sending --------------------------------------------------------------------------------

    def send(self, msg: Any) -> None:
        """Any message to the vehicle; a DO_SET_MODE (ours, or the flight's link-loss action)
        tells the mode watch which mode the bridge asked for."""
        if msg.get_msgId() == COMMAND_LONG_ID and msg.command == MAV_CMD_DO_SET_MODE:
            self.expect_mode(self.flavour.custom_mode_of(msg.param1, msg.param2, msg.param3))
        self.link.send(msg)

    def airborne(self, ground_alt_m: float | None = None) -> bool:
        """Whether the vehicle is flying or taking off: EXTENDED_SYS_STATE says IN_AIR or
        TAKEOFF, or it is ``AIRBORNE_CLIMB_M`` above ``ground_alt_m`` (default: its home)."""
        if self.landed_state in (MAV_LANDED_STATE_IN_AIR, MAV_LANDED_STATE_TAKEOFF):
            return True
        p = self.position_ned
        base = 0.0 if ground_alt_m is None else ground_alt_m
        return p is not None and -p[2] - base > AIRBORNE_CLIMB_M

    def command(self, command: int, *params: float) -> Any:
        """COMMAND_LONG to the autopilot; returns the ACCEPTED COMMAND_ACK.

        Unanswered: resent ``command_retries`` times ``command_timeout_s`` apart (confirmation
        counts up, as the spec asks). IN_PROGRESS extends the wait; TEMPORARILY_REJECTED is
        retried; DENIED, UNSUPPORTED, FAILED and CANCELLED raise BridgeError at once.
        """
        p = [float(v) for v in params] + [0.0] * (7 - len(params))
        name = (
            mavlink.enums["MAV_CMD"][command].name
            if command in mavlink.enums["MAV_CMD"]
            else str(command)
        )
        s = self.settings
        last: Any = None
        for attempt in range(s.command_retries + 1):
            self._acks.pop(command, None)
            self.send(
                self.link.mav.command_long_encode(
                    self.target_system, self.target_component, command, min(attempt, 255), *p
                )
            )
            t_cmd = time.monotonic()
            deadline = t_cmd + s.command_timeout_s
            while True:
                ack = self._acks.pop(command, None)
                if ack is not None:
                    if last is None and attempt == 0:  # a clean round trip: the link's delay
                        self._note_rtt(time.monotonic() - t_cmd)
                    last = ack
                    if ack.result == 0:
                        return ack
                    if ack.result == 5:  # IN_PROGRESS: the vehicle is working on it
                        deadline = time.monotonic() + max(s.command_timeout_s, 5.0)
                        continue
                    if ack.result == 1:
                        break  # TEMPORARILY_REJECTED: try again
                    raise CommandRefused(
                        f"autopilot refused {name}: "
                        f"{_RESULT_NAMES.get(ack.result, ack.result)}{self._recent_text_hint()}",
                        command=command,
                        result=int(ack.result),
                        attempt=attempt,
                    )
                now = time.monotonic()
                if now >= deadline:
                    break
                self.keepalive.kick()
                self.link.recv_batch(deadline - now)
            if last is not None and last.result == 1:
                self.wait_quietly(0.2)
        if last is not None:
            raise BridgeError(
                f"autopilot kept rejecting {name} (TEMPORARILY_REJECTED)" + self._recent_text_hint()
            )
        raise BridgeError(
            f"no COMMAND_ACK for {name} from system {self.sysid} on {self.link.url} after "
            f"{s.command_retries + 1} tries"
        )

    def _note_rtt(self, rtt: float) -> None:
        self.rtt_s = rtt if self.rtt_s is None else max(self.rtt_s, rtt)

    def wait_quietly(self, seconds: float) -> None:
        self.keepalive.kick()
        end = time.monotonic() + seconds
        while (now := time.monotonic()) < end:
            self.link.recv_batch(end - now)

    # -- the planner's API ----------------------------------------------------------------------

    def prepare(self, altitude_m: float) -> None:
        """Bring the vehicle to a flyable state at ``altitude_m`` and centre it on its cell."""
        self._check_prepare(altitude_m)
        self.altitude_m = float(altitude_m)
        self.keepalive.kick()
        self._forget_mode()  # taking control (back) deliberately, from whatever mode it is in
        self._locate_local_frame()
        self.flavour.prepare(self.altitude_m, self.arm)
        cell = self._cell_after_prepare()
        self.cell = cell
        # centre on the cell: the arrival also makes the vehicle report its senses there
        self._fly(cell, from_cell=cell)

    def _locate_local_frame(self) -> None:
        """Ask for HOME_POSITION (MAV_CMD_REQUEST_MESSAGE) and wait briefly: a real vehicle's
        local origin is where its EKF started, not the mission origin. Without an answer the
        local origin is taken to be the mission origin (true for the mock)."""
        s = self.settings
        if not (s.use_home_offset and s.setpoint_frame == "local") or self.local_offset_source:
            return
        self.send(
            self.link.mav.command_long_encode(
                self.target_system,
                self.target_component,
                mavlink.MAV_CMD_REQUEST_MESSAGE,
                0,
                242.0,
                0,
                0,
                0,
                0,
                0,
                0,
            )
        )
        end = time.monotonic() + s.home_timeout_s
        while self.local_offset_source is None and (now := time.monotonic()) < end:
            self.link.recv_batch(end - now)

    def goto_cell(self, x: int, y: int) -> CellOutcome:
        """One grid step (see the module docstring)."""
        t0 = time.perf_counter()
        if self.cell is None or self.altitude_m is None:
            raise BridgeError("call prepare() before goto_cell()")
        self.keepalive.kick()
        self.link.recv_batch(0.0)
        self._check_mode_before_step()
        bump = self._gate(x, y, t0)
        if bump is not None:
            return bump
        out = self._fly((int(x), int(y)), from_cell=self.cell)
        out.elapsed_s = time.perf_counter() - t0
        return out

    def _keepalive_every(self) -> float:
        s = self.settings
        every = s.keepalive_interval_s(self.geo.cell_m)
        if s.keepalive_s is None and math.isinf(s.speed_mps) and self.rtt_s is not None and every:
            # an instant vehicle answers within a round trip: repeat soon after one
            every = min(every, max(0.02, 2.0 * self.rtt_s + 0.01))
        return every

    def _link_lost_after_s(self) -> float:
        # heartbeats come at 1 Hz: a shorter silence is a normal gap (as the flight's LinkGuard)
        return max(self.safety.link_timeout_s, _HEARTBEAT_FLOOR_S)

    def _fly(self, target: tuple[int, int], from_cell: tuple[int, int]) -> CellOutcome:
        s = self.settings
        assert self.altitude_m is not None
        n, e, d = self.geo.cell_to_ned(target[0], target[1], self.altitude_m)
        yaw = self.geo.yaw_rad
        radius2 = (s.acceptance_frac * self.geo.cell_m) ** 2
        timeout = s.arrival_timeout_s(self.geo.cell_m)
        every = self._keepalive_every()
        # a stream (PX4) repeats the target by itself, unless `every` is sooner (instant mock)
        streamed = self.flavour.streams_setpoints and every >= 1.0 / s.stream_hz
        repeat = every if every > 0 and not streamed else math.inf
        lost_after = self._link_lost_after_s()
        retries = 0
        blocked_before = self._blocked_events
        pos_before = self._pos_count
        recv = self.link.recv_batch
        keepalive = self.keepalive
        self._arrive_at, self._arrive_ms = (n, e, radius2), None
        t_send = time.monotonic()
        self.flavour.send_setpoint(n, e, d, yaw)
        self.setpoints_sent += 1
        deadline = t_send + timeout
        next_repeat = t_send + repeat
        t_retry = t_send
        arrived = refused = False
        try:
            while True:
                p = self.position_ned
                if (
                    self._pos_count != pos_before
                    and p is not None
                    and (p[0] - n) ** 2 + (p[1] - e) ** 2 <= radius2
                ):
                    arrived = True
                    break
                if self._blocked_events != blocked_before:
                    refused = True
                    break
                self._check_mode(f"flying to cell {target}")  # never repeat a setpoint then
                now = time.monotonic()
                # silent (no heartbeat, no telemetry) that long: the link is gone, say so now, not
                # after every resend (the flight rides it out). A lossy link that still carries
                # telemetry is left to the flight's heartbeat watch between steps
                heard = max(self.link.last_vehicle_heartbeat, self._last_rx)
                hb_stale = heard + lost_after
                if now >= hb_stale:
                    self.link_lost_in_step += 1
                    raise LinkLost(
                        f"no heartbeat from the vehicle on {self.link.url} for "
                        f"{now - self.link.last_vehicle_heartbeat:.1f} s (nothing else either) "
                        f"while flying to cell {target}"
                    )
                if now >= deadline:
                    if retries >= s.max_retries:
                        break
                    retries += 1
                    self.retries += 1
                    self.keepalive.kick()
                    self.flavour.send_setpoint(n, e, d, yaw)
                    self.setpoints_sent += 1
                    t_retry = now
                    deadline = now + timeout
                    next_repeat = now + repeat
                    continue
                if now >= next_repeat:
                    # a lost setpoint or arrival bundle costs one repeat, not a whole timeout (the
                    # vehicle ignores a repeat of its target; the instant mock re-sends its senses)
                    self.flavour.send_setpoint(n, e, d, yaw)
                    self.setpoint_keepalives += 1
                    next_repeat = now + repeat
                keepalive.last_kick = now  # inside a bridge call the planner is not stalled
                recv(min(deadline, next_repeat, hb_stale) - now)
        finally:
            self._arrive_at = None
        if refused:
            self.vehicle_refusals += 1
            self.sensed_blocked.add(target)
            return self._stay(from_cell, retries, "vehicle_refused")
        if not arrived:
            moved_pos = self._pos_count != pos_before and self._pos_time >= t_retry
            early = self._no_arrival(target, from_cell, retries, timeout, moved_pos)
            if early is not None:
                return early
        # arrived: take the senses of the new cell. The instant mock sends them just before
        # its arrival position, so everything since the setpoint counts (by the vehicle's
        # clock: since the arrival position, when it stamps its messages). A moving vehicle
        # is "arrived" at the acceptance radius, still short of the centre: readings count
        # from the first position near the centre (or after approach_s, at most).
        since, since_ms = t_send, (self._arrive_ms or 0) if arrived else 0
        if arrived and not math.isinf(s.speed_mps):
            since, since_ms = self._wait_centre(n, e)
        if s.settle_s > 0:
            self.wait_quietly(s.settle_s)
        if self.proximity.stale(since, since_ms):
            self._wait_senses(since, since_ms, every, (n, e, d, yaw))
        self.cell = target
        self._take_senses(target, since, since_ms)
        return self._arrived_outcome(target, from_cell, retries)

    def _wait_centre(self, n: float, e: float) -> tuple[float, int]:
        """(receive time, vehicle clock) of the first position near the centre, or of now
        after approach_s."""
        s = self.settings
        r2 = (s.centre_frac * self.geo.cell_m) ** 2
        end = time.monotonic() + s.approach_s(self.geo.cell_m)
        while True:
            p = self.position_ned
            if p is not None and (p[0] - n) ** 2 + (p[1] - e) ** 2 <= r2:
                return self._pos_time, self._pos_boot_ms
            now = time.monotonic()
            if now >= end:
                return now, self._pos_boot_ms
            self.keepalive.last_kick = now
            self.link.recv_batch(end - now)
            self._check_mode("centring on the cell")

    def _wait_senses(
        self,
        since: float,
        since_ms: int,
        every: float,
        setpoint: tuple[float, float, float, float],
    ) -> None:
        """Wait (at most ``sense_timeout_s``) for directions with a sensor but no reading made
        since the arrival (``since``/``since_ms``, see ``Proximity.fresh``), asking for them
        every ``every`` s: their arrival bundle may have been lost, or only readings made at
        the old cell arrived. An instant vehicle (the mock) is asked with its setpoint again
        (it re-sends the arrival bundle, in order); a moving one with MAV_CMD_REQUEST_MESSAGE,
        not at once (it may be short of the centre, where it reports)."""
        instant = math.isinf(self.settings.speed_mps)
        end = time.monotonic() + self.settings.sense_timeout_s
        next_ask = time.monotonic() + ((0.0 if instant else every) if every > 0 else math.inf)
        while self.proximity.stale(since, since_ms) and (now := time.monotonic()) < end:
            self._check_mode("waiting for the senses of the new cell")
            if now >= next_ask:
                if instant:
                    self.flavour.send_setpoint(*setpoint)
                else:
                    for mid in sorted(self._sense_kinds):  # DISTANCE_SENSOR, OBSTACLE_DISTANCE
                        self._request_message(mid)
                self.sense_requests += 1
                next_ask = now + every
            self.keepalive.last_kick = now
            self.link.recv_batch(min(end, next_ask) - now)

    def _request_message(self, msgid: int) -> None:
        """MAV_CMD_REQUEST_MESSAGE, not waited for (the message itself is the answer)."""
        self.send(
            self.link.mav.command_long_encode(
                self.target_system,
                self.target_component,
                mavlink.MAV_CMD_REQUEST_MESSAGE,
                0,
                float(msgid),
                0,
                0,
                0,
                0,
                0,
                0,
            )
        )

    def sense(self) -> SenseReport:
        """Current cell, blocked neighbours and the patients detected there so far."""
        if self.cell is None:
            raise BridgeError("call prepare() before sense()")
        self.keepalive.kick()
        self.link.recv_batch(0.0)
        return SenseReport(
            self.cell,
            self._neighbours(self.cell),
            list(self._dets_by_cell.get(self.cell, ())),
            self.position_ned,
        )

    def finish(self, action: str = "rtl") -> None:
        """End the flight: ``rtl`` or ``land`` (``hold`` also accepted)."""
        act = action.strip().lower()
        if act not in ("rtl", "land", "hold"):
            raise BridgeError(f"finish action {action!r} must be rtl or land")
        self.keepalive.kick()
        self.flavour.finish(act)

    def close(self) -> None:
        """Stop the background sender and close the link and the log."""
        self.keepalive.stop()
        self.flavour.close()
        self.link.close()
        self._close_tlog()

    def __enter__(self) -> Vehicle:
        return self


def signing_key_from(secret: bytes | str) -> bytes:
    """A 32-byte key as is, or MAVProxy's convention for a passphrase: sha256(passphrase)."""
    if isinstance(secret, bytes | bytearray) and len(secret) == 32:
        return bytes(secret)
    raw = secret.encode("utf-8") if isinstance(secret, str) else bytes(secret)
    return hashlib.sha256(raw).digest()


def open_tlog(
    tlog: str | os.PathLike[str] | TlogWriter | None, append: bool = False
) -> tuple[TlogWriter | None, bool]:
    """A path becomes a writer the vehicle owns (closes); a writer or None stays the caller's."""
    if isinstance(tlog, TlogWriter) or tlog is None:
        return tlog, False
    try:
        return TlogWriter(tlog, append=append), True
    except OSError as e:
        raise BridgeError(f"cannot write the telemetry log {tlog}: {e.strerror or e}") from e


def connect_vehicle(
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
    tlog_append: bool = False,
) -> Vehicle:
    """Open ``url``, wait for an autopilot heartbeat, pick its flavour, return a Vehicle.

    ``flavour`` None = from the heartbeat's autopilot field (12 PX4, 3 ArduPilot); ``tlog`` a
    path (created, owned and closed by the vehicle) or an open TlogWriter; ``arm`` lets
    ``prepare()`` arm the vehicle (otherwise a disarmed vehicle is an error); ``signing_key``
    turns on MAVLink 2 signing (32 bytes, or a passphrase hashed as MAVProxy does); ``sysid``
    picks one vehicle on a shared link; ``tlog_append`` continues an existing ``.tlog`` at a
    path (a resumed flight) instead of starting it afresh.
    """
    writer, owns = open_tlog(tlog, tlog_append)
    link: Link | None = None
    try:
        link = Link(url, tlog=writer)
        if signing_key is not None:
            link.setup_signing(signing_key_from(signing_key))
        hb = link.wait_heartbeat(heartbeat_timeout_s, sysid)
        cls = flavour_class(flavour, int(hb.autopilot))
        return Vehicle(
            link,
            geo,
            safety or SafetyLimits(),
            cls,
            settings=settings,
            arm=arm,
            known_blocked=known_blocked,
            tlog=writer,
            owns_tlog=owns,
        )
    except BaseException:
        if link is not None:
            link.close()
        if owns and writer is not None:
            writer.close()
        raise
