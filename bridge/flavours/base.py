"""The flavour interface: what differs between autopilots, behind a few narrow hooks.

A flavour knows its mode numbers, how its documentation says to bring a copter to a state that
follows position setpoints, which setpoint message and mask to use, and how to end a flight. It
talks to the vehicle only through the host (:class:`bridge.vehicle.Vehicle`): ``host.send``,
``host.command`` (COMMAND_LONG with ACK handling and retries), ``host.wait_until`` (pump
messages until a condition holds), and the host's telemetry state (heartbeat mode and armed
bit, local position, altitude).
"""

from __future__ import annotations

import math
import threading
import time
from typing import TYPE_CHECKING, Any, ClassVar

from bridge.errors import BridgeError
from bridge.mavlink import mavlink

if TYPE_CHECKING:
    from bridge.vehicle import Vehicle

MAV_MODE_FLAG_CUSTOM_MODE_ENABLED = 1
MAV_MODE_FLAG_SAFETY_ARMED = 128
NOT_ARMED_MESSAGE = "vehicle is not armed; pass --arm to arm it"


class Flavour:
    """Base class; subclasses fill in the class attributes and the hooks."""

    name: ClassVar[str] = "generic"
    autopilot_id: ClassVar[int] = 0
    modes: ClassVar[dict[str, int]] = {}  # mode name -> heartbeat custom_mode
    setpoint_mode: ClassVar[str] = ""  # the mode that follows position setpoints
    streams_setpoints: ClassVar[bool] = False  # the keep-alive thread repeats the target

    def __init__(self, host: Vehicle) -> None:
        self.host = host
        self._names = {v: k for k, v in self.modes.items()}

    # -- modes ----------------------------------------------------------------------------------

    def mode_name(self, custom_mode: int) -> str:
        return self._names.get(int(custom_mode), f"mode {int(custom_mode):#x}")

    def set_mode_params(self, mode: str) -> tuple[float, float, float]:
        """(param1, param2, param3) of MAV_CMD_DO_SET_MODE for a mode."""
        return (float(MAV_MODE_FLAG_CUSTOM_MODE_ENABLED), float(self.modes[mode]), 0.0)

    def custom_mode_of(self, param1: float, param2: float, param3: float) -> int:
        """The heartbeat ``custom_mode`` a MAV_CMD_DO_SET_MODE with these params asks for."""
        return int(param2)

    def set_mode(self, mode: str, timeout_s: float = 3.0) -> None:
        """Command a mode (DO_SET_MODE, ACKed) and wait for the heartbeat to report it: clients
        must not trust the ACK alone (see MAVLINK.md)."""
        want = self.modes[mode]
        if self.host.custom_mode == want:
            self.host.expect_mode(want)  # already in it: still the mode the bridge wants
            return
        p1, p2, p3 = self.set_mode_params(mode)
        self.host.command(mavlink.MAV_CMD_DO_SET_MODE, p1, p2, p3)
        # heartbeats come at 1 Hz: on a lossy link three in a row go missing now and then, so
        # wait as long as the link-loss watch tolerates silence (twice), not just 3 s
        lost_after = getattr(self.host, "_link_lost_after_s", None)
        wait = max(timeout_s, 2.0 * lost_after()) if lost_after is not None else timeout_s
        self.host.wait_until(
            lambda: self.host.custom_mode == want, wait, f"the heartbeat to show mode {mode}"
        )

    # -- arming ---------------------------------------------------------------------------------

    def ensure_armed(self, arm: bool, timeout_s: float = 5.0) -> None:
        """Arm only when the caller asked (``--arm``); a vehicle already armed is fine."""
        if self.host.armed:
            return
        if not arm:
            raise BridgeError(NOT_ARMED_MESSAGE)
        self.host.command(mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 1.0, 0.0)
        self.host.wait_until(lambda: self.host.armed, timeout_s, "the heartbeat to show armed")

    # -- hooks ----------------------------------------------------------------------------------

    def prepare(self, altitude_m: float, arm: bool) -> None:
        raise NotImplementedError

    def setpoint_message(self, north: float, east: float, down: float, yaw_rad: float) -> Any:
        raise NotImplementedError

    def send_setpoint(self, north: float, east: float, down: float, yaw_rad: float) -> None:
        self.host.send(self.setpoint_message(north, east, down, yaw_rad))

    def finish(self, action: str) -> None:
        mode = {"rtl": "RTL", "land": "LAND", "hold": self.hold_mode}[action]
        self.set_mode(mode)

    hold_mode: ClassVar[str] = ""

    def standby_setpoint(self) -> Any:
        """What the stream sends while the vehicle is out of the setpoint mode (None: nothing;
        only a streaming flavour needs one)."""
        return None

    def on_planner_stall(self) -> None:
        """Called once (from the keep-alive thread) when the planner has been silent for
        ``watchdog_s``. PX4: nothing; the paused stream lets its offboard-loss failsafe act."""

    def close(self) -> None:
        """Stop background activity (streams)."""


def climb_timeout_s(altitude_m: float, climb_mps: float, base_s: float) -> float:
    """How long a climb to ``altitude_m`` may take: base plus twice the nominal climb time."""
    if not math.isfinite(climb_mps) or climb_mps <= 0:
        return base_s
    return base_s + 2.0 * altitude_m / climb_mps


class KeepAlive(threading.Thread):
    """Background sender: our GCS heartbeat at 1 Hz and, when ``target`` is set, the current
    position setpoint at ``rate_hz`` (PX4 needs > 2 Hz before and during OFFBOARD).

    Watchdog (issue 5): every bridge call kicks it; when the planner has been silent for
    ``watchdog_s`` the setpoint stream pauses, so PX4's own offboard-loss failsafe takes over
    from a stalled planner, and the flavour's ``on_planner_stall`` runs once (ArduPilot, whose
    position targets never time out: a hold at the current position). Heartbeats continue (the
    link itself is fine).
    """

    def __init__(self, host: Vehicle, rate_hz: float = 20.0, watchdog_s: float | None = 3.0):
        super().__init__(name="bridge-keepalive", daemon=True)
        self.host = host
        self.period = 1.0 / rate_hz
        self.watchdog_s = watchdog_s
        self._lock = threading.RLock()  # the stall callback may set a target from inside
        self._target: Any = None  # a ready-made setpoint message
        self._stop_evt = threading.Event()
        self.last_kick = time.monotonic()
        self.sent_setpoints = 0
        self.paused_by_watchdog = 0  # periods skipped because the planner was silent
        self.paused_by_mode = 0  # periods skipped: the vehicle left the setpoint mode itself
        self.standby_setpoints = 0  # holds where it is, sent while it is out of that mode
        self.stalls = 0  # times the planner went silent for watchdog_s
        self._stalled = False

    def set_target(self, msg: Any) -> None:
        with self._lock:
            self._target = msg

    def send_target(self, msg: Any) -> None:
        """Make ``msg`` the target and send it now. Under the stream's lock, like the stream's
        own sends: a repeat of the old target can never leave after the new one (a vehicle that
        gets old, new, old in a row flies back)."""
        with self._lock:
            self._target = msg
            self.host.send(msg)

    def clear_target(self) -> None:
        with self._lock:
            self._target = None

    def kick(self) -> None:
        self.last_kick = time.monotonic()

    def run(self) -> None:
        next_hb = 0.0
        while not self._stop_evt.wait(self.period):
            now = time.monotonic()
            try:
                if now >= next_hb:
                    self.host.link.send_gcs_heartbeat()
                    next_hb = now + 1.0
                with self._lock:
                    if self._target is None:
                        self._check_stall(now)
                        continue
                    silent = self.watchdog_s is not None and now - self.last_kick > self.watchdog_s
                    if getattr(self.host, "mode_left_by_vehicle", None) is not None:
                        # a pilot or the vehicle's failsafe took over: never re-command it.
                        # A hold where it is now keeps the stream alive (PX4 ignores it outside
                        # OFFBOARD, and refuses OFFBOARD without a stream), so the pilot can
                        # hand control back with the mode switch
                        standby = None if silent else self.host.flavour.standby_setpoint()
                        if standby is None:
                            self.paused_by_mode += 1
                        else:
                            self.host.send(standby)
                            self.standby_setpoints += 1
                        continue
                    if silent:
                        self.paused_by_watchdog += 1
                        if not self._stalled:
                            self._stalled = True
                            self.stalls += 1
                            self.host.flavour.on_planner_stall()
                        continue
                    self._stalled = False
                    self.host.send(self._target)
                    self.sent_setpoints += 1
            except Exception:  # a closing socket must not kill the process with a traceback
                if self.host.link.closed:
                    return

    def _check_stall(self, now: float) -> None:
        # no stream (ArduPilot): the watchdog still tells the flavour once per stall
        if self.watchdog_s is None:
            return
        if now - self.last_kick > self.watchdog_s:
            if not self._stalled:
                self._stalled = True
                self.stalls += 1
                self.host.flavour.on_planner_stall()
        else:
            self._stalled = False

    def stop(self) -> None:
        self._stop_evt.set()
        if self.is_alive() and threading.current_thread() is not self:
            self.join(timeout=1.0)
