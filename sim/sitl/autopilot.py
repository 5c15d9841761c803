"""The mock autopilot's state machine: modes, arming, commands, setpoints, grid motion, sensors.

It knows nothing about sockets: :meth:`Autopilot.receive` takes one datagram, :meth:`Autopilot.tick`
runs the clock (heartbeats, telemetry streams, failsafes, real-time motion), and both leave the
frames to send in :attr:`Autopilot.outbox` as ``(frame, dest)`` pairs, ``dest`` ``None`` for every
peer (streams, arrivals) or the address a request came from (acks, parameters, requested
messages). The server (:mod:`sim.sitl.server`) drains the outbox; fault injection sits there.

Motion is over the grid of the truth map (:class:`sim.grid.GridMap`) in a geo frame
(:class:`bridge.geo.GeoFrame`): a position setpoint maps to the nearest cell and the vehicle goes
there cell by cell (the larger grid offset first), refusing to enter an obstacle or leave the
grid: it then stays, sends ``STATUSTEXT`` "target blocked" and its senses and position again (a
*bump*). In ``instant`` mode every move completes inside the message handler (the test path);
otherwise the vehicle flies at ``speed_mps`` between cell centres. On arrival at each cell it
sends, in this order: ``DISTANCE_SENSOR`` x4, ``OBSTACLE_DISTANCE``, ``NAMED_VALUE_INT``
"PATIENT" (from the detector component, when a patient is there), ``LOCAL_POSITION_NED``,
``GLOBAL_POSITION_INT`` (docs/INTERFACES.md "MAVLink conventions").

Accepted setpoints: a setpoint whose cell differs from the current goal. Repeats of the goal,
and of a refused target until another one is accepted, are keep-alives; in instant mode a repeat
of the cell the vehicle is already in sends the senses and position again, without the detector
(so a client that lost them can ask again). Dynamic obstacles move by
:func:`sim.kernels.move_obstacles` once per accepted setpoint, right after its first grid step (or
bump), so the senses sent at arrival already show the world the next decision faces.
"""

from __future__ import annotations

import math
import struct
import time
from collections.abc import Callable
from dataclasses import dataclass, fields
from typing import Any

import numpy as np

from sim.grid import GridMap
from sim.kernels import move_obstacles, world_arrays
from sim.rng import spawn
from sim.sitl import flavours as fl
from sim.sitl import signing as sg
from sim.sitl.battery import Battery, BatterySettings
from sim.sitl.codec import Counts, Encoder, Frame, decode, parse_frames

# MAVLink constants used here (common dialect).
COMP_AUTOPILOT = 1
COMP_DETECTOR = 191  # MAV_COMP_ID_ONBOARD_COMPUTER
MAV_TYPE_ONBOARD_CONTROLLER = 18
MAV_AUTOPILOT_INVALID = 8
MAV_STATE_STANDBY, MAV_STATE_ACTIVE = 3, 4

RES_ACCEPTED, RES_TEMP_REJECTED, RES_DENIED, RES_UNSUPPORTED, RES_FAILED = 0, 1, 2, 3, 4

CMD_NAV_RTL = 20
CMD_NAV_LAND = 21
CMD_NAV_TAKEOFF = 22
CMD_DO_SET_MODE = 176
CMD_DO_CHANGE_SPEED = 178
CMD_ARM_DISARM = 400
CMD_GET_HOME_POSITION = 410
CMD_GET_MESSAGE_INTERVAL = 510
CMD_SET_MESSAGE_INTERVAL = 511
CMD_REQUEST_MESSAGE = 512
CMD_REQUEST_CAPABILITIES = 520
FORCE_DISARM_MAGIC = 21196

LANDED_ON_GROUND, LANDED_IN_AIR, LANDED_TAKEOFF, LANDED_LANDING = 1, 2, 3, 4

SEV_CRITICAL, SEV_WARNING, SEV_NOTICE, SEV_INFO = 2, 4, 5, 6
MSG_SETUP_SIGNING = 256

MSG_HEARTBEAT = 0
MSG_SYS_STATUS = 1
MSG_GPS_RAW_INT = 24
MSG_ATTITUDE = 30
MSG_LOCAL_POSITION_NED = 32
MSG_GLOBAL_POSITION_INT = 33
MSG_VFR_HUD = 74
MSG_POSITION_TARGET_LOCAL_NED = 85
MSG_POSITION_TARGET_GLOBAL_INT = 87
MSG_DISTANCE_SENSOR = 132
MSG_BATTERY_STATUS = 147
MSG_AUTOPILOT_VERSION = 148
MSG_HOME_POSITION = 242
MSG_EXTENDED_SYS_STATE = 245
MSG_OBSTACLE_DISTANCE = 330

# SYS_STATUS sensor bits: gyro, accel, mag, baro, GPS, motors, geofence, AHRS, logging,
# battery, pre-arm checks passed. All present, enabled and healthy.
SENSORS = (
    0x1 | 0x2 | 0x4 | 0x8 | 0x20 | 0x8000 | 0x100000 | 0x200000 | 0x1000000 | 0x2000000 | 0x10000000
)

# MAV_PROTOCOL_CAPABILITY: PARAM_FLOAT, MISSION_INT, COMMAND_INT, SET_POSITION_TARGET_LOCAL_NED,
# SET_POSITION_TARGET_GLOBAL_INT, MAVLINK2
CAPABILITIES = 0x2 | 0x4 | 0x8 | 0x80 | 0x100 | 0x2000

# REQUEST_DATA_STREAM groups (ArduPilot's grouping, reduced to what the mock streams).
DATA_STREAMS = {
    2: (MSG_SYS_STATUS, MSG_GPS_RAW_INT, MSG_POSITION_TARGET_GLOBAL_INT),  # EXTENDED_STATUS
    6: (MSG_GLOBAL_POSITION_INT, MSG_LOCAL_POSITION_NED),  # POSITION
    10: (MSG_ATTITUDE,),  # EXTRA1
    11: (MSG_VFR_HUD,),  # EXTRA2
    12: (MSG_BATTERY_STATUS, MSG_EXTENDED_SYS_STATE, MSG_DISTANCE_SENSOR),  # EXTRA3
}

# Body-frame proximity sensors: (id, MAV_SENSOR_ORIENTATION, grid dx, dy); yaw holds the mission
# heading, so forward is grid +y and right is grid +x.
SENSORS_4 = ((0, 0, 0, 1), (1, 2, 1, 0), (2, 4, 0, -1), (3, 6, -1, 0))
OBSTACLE_SECTOR = {0: 0, 1: 18, 2: 36, 3: 54}  # sensor id -> 5-degree sector of OBSTACLE_DISTANCE
MAV_FRAME_BODY_FRD = 12
MAX_ALT_M = 10_000.0  # targets above are clamped (keeps every altitude field in range)


@dataclass
class Counters:
    """What the mock saw and did (for tests and summaries)."""

    setpoints_received: int = 0
    setpoints_accepted: int = 0
    setpoints_ignored: int = 0  # wrong mode, disarmed, on the ground (ArduPilot), bad frame
    keepalives: int = 0  # repeats of the current goal
    moves: int = 0  # grid steps made
    bumps: int = 0  # refused steps (obstacle or off the grid)
    arrivals: int = 0  # arrival message bundles sent
    obstacle_updates: int = 0  # calls of move_obstacles
    commands: int = 0
    failsafes: int = 0
    rx_frames: int = 0
    rx_bad_crc: int = 0
    rx_ignored: int = 0  # not for us or not handled
    rx_errors: int = 0  # handler or tick failures on odd values (a bug: tests expect 0)
    tx_frames: int = 0
    # fault injection (sim.sitl.faults): datagrams lost at random, lost to a link drop,
    # duplicated, held back to be overtaken, delayed; tx = mock -> client, rx = client -> mock
    fault_tx_lost: int = 0
    fault_rx_lost: int = 0
    fault_tx_dropped: int = 0
    fault_rx_dropped: int = 0
    fault_tx_duplicated: int = 0
    fault_rx_duplicated: int = 0
    fault_tx_reordered: int = 0
    fault_rx_reordered: int = 0
    fault_tx_delayed: int = 0
    fault_rx_delayed: int = 0
    # signing (sim.sitl.signing): frames in with a good signature, and frames rejected
    sig_good: int = 0
    sig_unsigned: int = 0  # unsigned while signing is on (rejected)
    sig_unsigned_allowed: int = 0  # RADIO_STATUS / RADIO, accepted unsigned
    sig_bad: int = 0  # wrong key or altered
    sig_replay: int = 0  # timestamp not newer than the stream's last
    sig_stale: int = 0  # new stream more than a minute behind
    signing_setups: int = 0  # SETUP_SIGNING accepted
    signing_setups_refused: int = 0
    # battery (sim.sitl.battery)
    battery_failsafes: int = 0
    gcs_failsafes: int = 0  # ground station heartbeats lost (gcs_failsafe option)

    def as_dict(self) -> dict[str, int]:
        return {f.name: getattr(self, f.name) for f in fields(self)}


class Autopilot:
    """See the module docstring. Construct through :class:`sim.sitl.server.MockAutopilot`
    unless you drive the clock yourself."""

    def __init__(
        self,
        gridmap: GridMap,
        geo: Any,
        flavour: str = "px4",
        instant: bool = True,
        speed_mps: float = 5.0,
        seed: int = 0,
        sysid: int = 1,
        start: int | tuple[int, int] | None = None,
        telemetry_hz: float = 10.0,
        sense_hz: float = 2.0,
        climb_mps: float = 2.5,
        clock: Callable[[], float] = time.monotonic,
        battery: BatterySettings | None = None,
        signing_key: bytes | None = None,
        signing_setup: bool = True,
        signing_link_id: int = 0,
        wall_clock: Callable[[], float] = time.time,
        gcs_failsafe: str | None = None,
        gcs_timeout_s: float = 5.0,
    ) -> None:
        if not 1 <= sysid <= 254 or sysid == 245:
            raise ValueError(f"system id {sysid} must be 1..254 and not 245 (MAVSDK's own)")
        self.map = gridmap
        self.geo = geo
        self.flavour = fl.make_flavour(flavour)
        self.instant = bool(instant)
        self.speed_mps = float(speed_mps)
        self.climb_mps = float(climb_mps)
        self.sysid = sysid
        self.clock = clock
        self.t0 = clock()
        self.counters = Counters()
        self.rx_counts = Counts()
        self.outbox: list[tuple[bytes, Any]] = []
        self.last_error = ""  # the last handler failure (rx_errors), for debugging
        self.ap = Encoder(sysid, COMP_AUTOPILOT)
        self.det = Encoder(sysid, COMP_DETECTOR)
        # MAVLink 2 signing: inactive until a key is given or provisioned by SETUP_SIGNING
        self.signing = sg.Signing(
            signing_key, link_id=signing_link_id, allow_setup=signing_setup, wall_clock=wall_clock
        )
        self._update_signers()
        self.params: dict[str, list[Any]] = {
            k: [float(v), t] for k, (v, t) in self.flavour.default_params(sysid).items()
        }
        self._param_names = list(self.params)

        w, h = gridmap.width, gridmap.height
        self.w, self.h = w, h
        world = world_arrays(gridmap)
        self.obst: np.ndarray = world["obst"]
        self.patient_of: np.ndarray = world["patient_of"]
        self.dyn_pos: np.ndarray = world["dyn_pos"]
        self.no_go: np.ndarray = world["no_go"]
        self.rng = spawn(seed, 3, 0)  # dynamic obstacles' stream (INTERFACES "Randomness")
        self._dynamic = bool(gridmap.dynamic and len(self.dyn_pos) and gridmap.move_prob > 0)
        if self._dynamic:  # compile before the first setpoint, not during it
            move_obstacles(
                self.obst.copy(), self.dyn_pos.copy(), self.no_go, -1, 0.0, w, h, self.rng.copy()
            )

        if start is None:
            s0 = int(gridmap.starts[0])
        elif isinstance(start, tuple):
            s0 = gridmap.state(*start)
        else:
            s0 = int(start)
        self.s = s0  # cell the vehicle is in (last arrived)
        self.goal = s0
        self.n, self.e = self._cell_ne(s0)
        self.alt = 0.0  # metres above the origin (the ground)
        self.target_alt = 0.0
        self.vn = self.ve = self.vd = 0.0
        self.home = (self.n, self.e, 0.0)
        self.armed = False
        self.mode = self.flavour.initial_mode
        self.landed = LANDED_ON_GROUND
        self.battery = Battery(battery) if battery is not None else None
        self.battery_pct = self.battery.pct if self.battery is not None else 100.0
        self._leg: int | None = None  # real-time: next cell being flown to
        self._free: tuple[float, float] | None = None  # real-time RTL: straight-line target
        self._obst_pending = False
        self._refused: tuple[int, int] | None = None  # last refused target (repeats: keep-alive)
        self._sp_times: list[float] = []
        self._last_sp = -1e9
        self._target_frame = "local"
        self._target_mask = 0xDF8
        self._last_tick = self.t0
        self._batt_alt = 0.0  # altitude at the last battery update (vertical distance)
        self._last_patient_tx = -1e9
        # GCS-loss failsafe (ArduPilot FS_GCS_ENABLE / FS_GCS_TIMEOUT, PX4 NAV_DLL_ACT /
        # COM_DL_LOSS_T; both off by default, as on the autopilots): once a ground station's
        # heartbeat has been seen, silence for gcs_timeout_s in the air -> RTL, LAND or HOLD
        if gcs_failsafe not in (None, "rtl", "land", "hold"):
            raise ValueError(f"gcs_failsafe must be rtl, land, hold or None, got {gcs_failsafe!r}")
        if not gcs_timeout_s > 0:
            raise ValueError(f"gcs_timeout_s must be > 0, got {gcs_timeout_s!r}")
        self.gcs_failsafe = gcs_failsafe
        self.gcs_timeout_s = float(gcs_timeout_s)
        self._last_gcs_hb: float | None = None
        self._gcs_lost = False
        self._cache_key: tuple[int, int] | None = None
        self._obst_version = 0
        self._cache_senses: tuple[list[int], list[int]] = ([], [])
        mx = min(65534, int(round(150 * geo.cell_m)))
        self._max_cm = mx
        self._cell_global = [None] * (w * h)

        # Streams: msgid -> interval s (<= 0: off), next due time.
        per = 1.0 / telemetry_hz if telemetry_hz > 0 else 0.0
        sense = 1.0 / sense_hz if sense_hz > 0 else 0.0
        self._default_iv: dict[int, float] = {
            MSG_HEARTBEAT: 1.0,
            MSG_SYS_STATUS: 1.0,
            MSG_GPS_RAW_INT: 1.0,
            MSG_BATTERY_STATUS: 1.0,
            MSG_EXTENDED_SYS_STATE: 1.0,
            MSG_HOME_POSITION: 5.0,
            MSG_LOCAL_POSITION_NED: per,
            MSG_GLOBAL_POSITION_INT: per,
            MSG_ATTITUDE: per,
            MSG_VFR_HUD: per,
            MSG_POSITION_TARGET_LOCAL_NED: per,
            MSG_POSITION_TARGET_GLOBAL_INT: per,
            MSG_DISTANCE_SENSOR: sense,
            MSG_OBSTACLE_DISTANCE: sense,
        }
        self._iv = dict(self._default_iv)
        self._due = {m: self.t0 for m in self._iv}
        self._builders: dict[int, Callable[[float], list[bytes]]] = {
            MSG_HEARTBEAT: lambda now: [self._heartbeat()],
            MSG_SYS_STATUS: self._sys_status,
            MSG_GPS_RAW_INT: self._gps_raw,
            MSG_BATTERY_STATUS: self._battery,
            MSG_EXTENDED_SYS_STATE: self._ext_state,
            MSG_HOME_POSITION: self._home_position,
            MSG_LOCAL_POSITION_NED: self._local_position,
            MSG_GLOBAL_POSITION_INT: self._global_position,
            MSG_ATTITUDE: self._attitude,
            MSG_VFR_HUD: self._vfr_hud,
            MSG_POSITION_TARGET_LOCAL_NED: self._target_local,
            MSG_POSITION_TARGET_GLOBAL_INT: self._target_global,
            MSG_DISTANCE_SENSOR: self._distance_sensors,
            MSG_OBSTACLE_DISTANCE: self._obstacle_distance,
            MSG_AUTOPILOT_VERSION: self._autopilot_version,
        }
        self._handlers: dict[int, Callable[[Any, Frame, Any, float], None]] = {
            76: self._on_command_long,
            75: self._on_command_int,
            11: self._on_set_mode,
            84: self._on_sp_local,
            86: self._on_sp_global,
            21: self._on_param_list,
            20: self._on_param_read,
            23: self._on_param_set,
            66: self._on_request_data_stream,
            43: self._on_mission_request_list,
            111: self._on_timesync,
            110: self._on_ftp,
            73: self._on_mission_item,
            39: self._on_mission_item,
            MSG_SETUP_SIGNING: self._on_setup_signing,
        }

    # ------------------------------------------------------------------------------ geometry

    def _cell_ne(self, s: int) -> tuple[float, float]:
        return self.geo.grid_to_ne(s % self.w, s // self.w)

    def cell(self) -> tuple[int, int]:
        """The cell the vehicle is in (last arrived)."""
        return self.s % self.w, self.s // self.w

    def _tb(self, now: float) -> int:
        return int((now - self.t0) * 1000.0) & 0xFFFFFFFF

    def _us(self, now: float) -> int:
        return max(0, int((now - self.t0) * 1e6))

    def _latlon_e7(self) -> tuple[int, int]:
        if self._leg is None and self._free is None:
            c = self._cell_global[self.s]
            if c is None:
                lat, lon, _ = self.geo.ned_to_global(self.n, self.e, 0.0)
                c = self._cell_global[self.s] = (int(round(lat * 1e7)), int(round(lon * 1e7)))
            return c
        lat, lon, _ = self.geo.ned_to_global(self.n, self.e, 0.0)
        return int(round(lat * 1e7)), int(round(lon * 1e7))

    def blocked(self, s: int) -> bool:
        return bool(self.obst[s])

    def obstacle_cells(self) -> list[tuple[int, int]]:
        """Cells blocked now (dynamic obstacles included)."""
        return [(int(s) % self.w, int(s) // self.w) for s in np.flatnonzero(self.obst)]

    # ------------------------------------------------------------------------------ messages

    def _heartbeat(self) -> bytes:
        f = self.flavour
        return self.ap.msg(
            "HEARTBEAT",
            fl.MAV_TYPE_QUADROTOR,
            f.autopilot,
            f.base_mode(self.mode, self.armed),
            f.custom_mode(self.mode),
            MAV_STATE_ACTIVE if self.armed else MAV_STATE_STANDBY,
            3,
        )

    def _detector_heartbeat(self) -> bytes:
        return self.det.msg(
            "HEARTBEAT",
            MAV_TYPE_ONBOARD_CONTROLLER,
            MAV_AUTOPILOT_INVALID,
            0,
            0,
            MAV_STATE_ACTIVE,
            3,
        )

    def _sys_status(self, now: float) -> list[bytes]:
        volt = int(14000 + 2800 * self.battery_pct / 100.0)  # 4S: 14.0 V empty .. 16.8 V full
        cur = 1500 if self.armed else 50
        return [
            self.ap.msg(
                "SYS_STATUS",
                SENSORS,
                SENSORS,
                SENSORS,
                100,
                volt,
                cur,
                int(self.battery_pct),
                0,
                0,
                0,
                0,
                0,
                0,
            )
        ]

    def _battery(self, now: float) -> list[bytes]:
        volt = int(14000 + 2800 * self.battery_pct / 100.0)
        cells = (volt,) + (65535,) * 9
        return [
            self.ap.msg(
                "BATTERY_STATUS",
                0,
                1,
                1,
                32767,
                cells,
                1500 if self.armed else 50,
                -1,
                -1,
                int(self.battery_pct),
                0,
                1,
            )
        ]

    def _ext_state(self, now: float) -> list[bytes]:
        return [self.ap.msg("EXTENDED_SYS_STATE", 0, self.landed)]

    def _gps_raw(self, now: float) -> list[bytes]:
        lat, lon = self._latlon_e7()
        vel = int(math.hypot(self.vn, self.ve) * 100)
        return [
            self.ap.msg(
                "GPS_RAW_INT",
                self._us(now),
                3,
                lat,
                lon,
                int((self.geo.alt0_m + self.alt) * 1000),
                70,
                100,
                vel,
                65535,
                14,
            )
        ]

    def _home_position(self, now: float) -> list[bytes]:
        hn, he, hd = self.home
        lat, lon, alt = self.geo.ned_to_global(hn, he, hd)
        return [
            self.ap.msg(
                "HOME_POSITION",
                int(round(lat * 1e7)),
                int(round(lon * 1e7)),
                int(alt * 1000),
                hn,
                he,
                hd,
                (1.0, 0.0, 0.0, 0.0),
                0.0,
                0.0,
                0.0,
                self._us(now),
            )
        ]

    def _local_position(self, now: float) -> list[bytes]:
        return [
            self.ap.msg(
                "LOCAL_POSITION_NED",
                self._tb(now),
                self.n,
                self.e,
                -self.alt,
                self.vn,
                self.ve,
                self.vd,
            )
        ]

    def _global_position(self, now: float) -> list[bytes]:
        lat, lon = self._latlon_e7()
        hdg = int(round(math.degrees(self.geo.yaw_rad) * 100)) % 36000
        return [
            self.ap.msg(
                "GLOBAL_POSITION_INT",
                self._tb(now),
                lat,
                lon,
                int((self.geo.alt0_m + self.alt) * 1000),
                int(self.alt * 1000),
                int(self.vn * 100),
                int(self.ve * 100),
                int(self.vd * 100),
                hdg,
            )
        ]

    def _attitude(self, now: float) -> list[bytes]:
        yaw = math.remainder(self.geo.yaw_rad, 2 * math.pi)
        return [self.ap.msg("ATTITUDE", self._tb(now), 0.0, 0.0, yaw, 0.0, 0.0, 0.0)]

    def _vfr_hud(self, now: float) -> list[bytes]:
        gs = math.hypot(self.vn, self.ve)
        hdg = int(round(math.degrees(self.geo.yaw_rad))) % 360
        return [
            self.ap.msg(
                "VFR_HUD",
                gs,
                gs,
                hdg,
                40 if self.armed else 0,
                self.geo.alt0_m + self.alt,
                -self.vd,
            )
        ]

    def _in_setpoint_mode(self) -> bool:
        return self.flavour.behaviour(self.mode) == fl.SETPOINTS

    def _target_local(self, now: float) -> list[bytes]:
        if not self._in_setpoint_mode() or self._target_frame != "local":
            return []
        n, e = self._cell_ne(self.goal)
        return [
            self.ap.msg(
                "POSITION_TARGET_LOCAL_NED",
                self._tb(now),
                1,
                self._target_mask,
                n,
                e,
                -self.target_alt,
                0.0,
                0.0,
                0.0,
                0.0,
                0.0,
                0.0,
                0.0,
                0.0,
            )
        ]

    def _target_global(self, now: float) -> list[bytes]:
        if not self._in_setpoint_mode() or self._target_frame != "global":
            return []
        n, e = self._cell_ne(self.goal)
        lat, lon, _ = self.geo.ned_to_global(n, e, 0.0)
        return [
            self.ap.msg(
                "POSITION_TARGET_GLOBAL_INT",
                self._tb(now),
                6,
                self._target_mask,
                int(round(lat * 1e7)),
                int(round(lon * 1e7)),
                self.target_alt,
                0.0,
                0.0,
                0.0,
                0.0,
                0.0,
                0.0,
                0.0,
                0.0,
            )
        ]

    def _autopilot_version(self, now: float) -> list[bytes]:
        f = self.flavour
        return [
            self.ap.msg(
                "AUTOPILOT_VERSION",
                CAPABILITIES,
                f.flight_sw_version,
                0,
                0,
                0,
                (0,) * 8,
                (0,) * 8,
                (0,) * 8,
                0,
                0,
                0x5157414B45000000 | self.sysid,
            )
        ]

    def _senses(self) -> tuple[list[int], list[int]]:
        """Distances (cm) for the 4 sensors and the 72 OBSTACLE_DISTANCE sectors."""
        key = (self.s, self._obst_version)
        if self._leg is None and self._free is None and key == self._cache_key:
            return self._cache_senses
        cm = self.geo.cell_m * 100.0
        mx = self._max_cm
        gx, gy = self.geo.ne_to_grid(self.n, self.e)
        cx, cy = math.floor(gx + 0.5), math.floor(gy + 0.5)
        w, h, obst = self.w, self.h, self.obst
        d4 = []
        sectors = [65535] * 72
        for sid, _orient, dx, dy in SENSORS_4:
            off = (gx - cx) * dx + (gy - cy) * dy  # how far past the cell centre, along the ray
            dist = mx
            for k in (1, 2):
                x, y = cx + k * dx, cy + k * dy
                face = (k - 0.5 - off) * cm
                if face > mx:
                    break
                if 0 <= x < w and 0 <= y < h and obst[y * w + x]:
                    dist = max(0, int(face))
                    break
            d4.append(dist)
            sectors[OBSTACLE_SECTOR[sid]] = dist if dist < mx else mx + 1
        self._cache_key = key
        self._cache_senses = (d4, sectors)
        return d4, sectors

    def _distance_sensors(self, now: float) -> list[bytes]:
        d4, _ = self._senses()
        tb = self._tb(now)
        mx = self._max_cm
        pack = self.ap.msg
        return [
            pack("DISTANCE_SENSOR", tb, 10, mx, d4[i], 0, sid, orient, 255)
            for i, (sid, orient, _dx, _dy) in enumerate(SENSORS_4)
        ]

    def _obstacle_distance(self, now: float) -> list[bytes]:
        _, sectors = self._senses()
        return [
            self.ap.msg(
                "OBSTACLE_DISTANCE",
                self._us(now),
                0,
                sectors,
                5,
                10,
                self._max_cm,
                5.0,
                0.0,
                MAV_FRAME_BODY_FRD,
            )
        ]

    def _patient_here(self) -> int:
        return int(self.patient_of[self.s])

    def _arrival(self, now: float, detector: bool = True) -> None:
        """The arrival bundle, in the documented order. Repeats for keep-alives leave out the
        detector: a late repeat must not look like a find in the next cell."""
        out = self.outbox
        for f in self._distance_sensors(now):
            out.append((f, None))
        out.append((self._obstacle_distance(now)[0], None))
        p = self._patient_here()
        if p >= 0 and detector:
            out.append((self.det.msg("NAMED_VALUE_INT", self._tb(now), "PATIENT", p), None))
            self._last_patient_tx = now
        out.append((self._local_position(now)[0], None))
        out.append((self._global_position(now)[0], None))
        self.counters.arrivals += 1

    def _statustext(self, severity: int, text: str, dest: Any = None) -> None:
        self.outbox.append((self.ap.msg("STATUSTEXT", severity, text[:50]), dest))

    def _state_changed(self, now: float) -> None:
        # clients read armed/mode from heartbeats: send one now rather than up to 1 s later
        self.outbox.append((self._heartbeat(), None))
        self.outbox.append((self._ext_state(now)[0], None))
        self._due[MSG_HEARTBEAT] = now + self._iv[MSG_HEARTBEAT]

    def _ack(self, command: int, result: int, frame: Frame, dest: Any) -> None:
        self.outbox.append(
            (self.ap.msg("COMMAND_ACK", command, result, 0, 0, frame.sysid, frame.compid), dest)
        )

    # ------------------------------------------------------------------------------ receive

    def receive(self, data: bytes, src: Any = None, now: float | None = None) -> int:
        """Handle one datagram from ``src``; returns how many of its frames passed the
        signature check (all well-formed ones while signing is off)."""
        if now is None:
            now = self.clock()
        rc = self.rx_counts
        bad = rc.bad_crc
        frames = parse_frames(data, rc)
        self.counters.rx_bad_crc += rc.bad_crc - bad
        signing = self.signing if self.signing.active else None
        accepted = 0
        for fr in frames:
            self.counters.rx_frames += 1
            if signing is not None and not self._signature_ok(signing, fr):
                continue
            accepted += 1
            if fr.msgid == MSG_HEARTBEAT and fr.sysid != self.sysid:
                self._last_gcs_hb = now  # a ground station (or another vehicle) is there
                self._gcs_lost = False
            h = self._handlers.get(fr.msgid)
            if h is None:
                if fr.msgid != MSG_HEARTBEAT:
                    self.counters.rx_ignored += 1
                continue
            try:
                msg = decode(fr)
            except Exception:  # malformed payload of a known type: drop it
                self.counters.rx_ignored += 1
                continue
            try:
                h(msg, fr, src, now)
            except Exception as exc:  # never let one odd message stop the vehicle; count it
                self.counters.rx_errors += 1
                self.last_error = f"{fr.msgid}: {exc!r}"
        return accepted

    # ------------------------------------------------------------------------------ signing

    def _signature_ok(self, signing: sg.Signing, fr: Frame) -> bool:
        v = signing.check(fr.raw, fr.msgid, fr.sysid, fr.compid, fr.signed)
        c = self.counters
        if v == sg.OK:
            c.sig_good += 1
            return True
        if v == sg.UNSIGNED_OK:
            c.sig_unsigned_allowed += 1
            return True
        if v == sg.UNSIGNED:
            c.sig_unsigned += 1
        elif v == sg.BAD:
            c.sig_bad += 1
        elif v == sg.REPLAY:
            c.sig_replay += 1
        else:
            c.sig_stale += 1
        if fr.msgid == MSG_SETUP_SIGNING:
            c.signing_setups_refused += 1
        return False

    def _update_signers(self) -> None:
        signer = self.signing.sign if self.signing.active else None
        self.ap.signer = signer
        self.det.signer = signer

    def _on_setup_signing(self, msg: Any, fr: Frame, src: Any, now: float) -> None:
        # reaching here means: no key yet (first provisioning, unsigned allowed) or signed
        # with the current key (rotation); see sim.sitl.signing
        c = self.counters
        if msg.target_system not in (0, self.sysid) or msg.target_component not in (0, 1):
            c.rx_ignored += 1
            return
        if not self.signing.allow_setup:
            c.signing_setups_refused += 1
            self._statustext(SEV_WARNING, "Signing: SETUP_SIGNING refused", src)
            return
        key = bytes(int(b) & 0xFF for b in msg.secret_key)
        if len(key) != 32:
            c.signing_setups_refused += 1
            return
        c.signing_setups += 1
        if not any(key) and msg.initial_timestamp == 0:
            if not self.signing.active:
                return  # nothing to disable
            self.signing.set_key(None)
            self._update_signers()
            self._statustext(SEV_NOTICE, "Signing: disabled", src)
            return
        self.signing.set_key(key, int(msg.initial_timestamp))
        self._update_signers()
        self._statustext(SEV_INFO, "Signing: key set", src)  # signed with the new key

    def _for_me(self, msg: Any, comp_ok: tuple[int, ...] = (0, COMP_AUTOPILOT)) -> bool:
        ts = getattr(msg, "target_system", 0)
        tc = getattr(msg, "target_component", 0)
        if ts not in (0, self.sysid) or tc not in comp_ok:
            self.counters.rx_ignored += 1
            return False
        return True

    # ------------------------------------------------------------------------------ commands

    def _on_command_long(self, msg: Any, fr: Frame, src: Any, now: float) -> None:
        if not self._for_me(msg):
            return
        p = (msg.param1, msg.param2, msg.param3, msg.param4, msg.param5, msg.param6, msg.param7)
        self._command(msg.command, p, fr, src, now)

    def _on_command_int(self, msg: Any, fr: Frame, src: Any, now: float) -> None:
        if not self._for_me(msg):
            return
        p = (msg.param1, msg.param2, msg.param3, msg.param4, float(msg.x), float(msg.y), msg.z)
        self._command(msg.command, p, fr, src, now)

    def _command(self, cmd: int, p: tuple[float, ...], fr: Frame, src: Any, now: float) -> None:
        self.counters.commands += 1
        # built after the ACK, which goes out first: signed frames must leave in timestamp
        # order (pymavlink drops a frame older than the last one of its stream)
        after: Callable[[], list[bytes]] = list
        if cmd == CMD_ARM_DISARM:
            res = self._arm(p[0], p[1], now)
        elif cmd == CMD_DO_SET_MODE:
            mode = self.flavour.mode_from_command(p[0], p[1], p[2])
            res = self._set_mode(mode, now)
        elif cmd == CMD_NAV_TAKEOFF:
            res = self._takeoff(p[6], now)
        elif cmd == CMD_NAV_LAND:
            res = self._set_mode("LAND", now)
        elif cmd == CMD_NAV_RTL:
            res = self._set_mode("RTL", now)
        elif cmd in (CMD_REQUEST_MESSAGE, CMD_GET_HOME_POSITION, CMD_REQUEST_CAPABILITIES):
            mid = {
                CMD_GET_HOME_POSITION: MSG_HOME_POSITION,
                CMD_REQUEST_CAPABILITIES: MSG_AUTOPILOT_VERSION,
            }.get(cmd)
            if mid is None:
                mid = int(p[0]) if math.isfinite(p[0]) else -1
            b = self._builders.get(mid)
            if b is None:
                res = RES_UNSUPPORTED
            else:
                res = RES_ACCEPTED
                after = lambda: b(now)  # noqa: E731
        elif cmd == CMD_SET_MESSAGE_INTERVAL:
            res = self._set_interval(p[0], p[1], now)
        elif cmd == CMD_GET_MESSAGE_INTERVAL:
            mid = int(p[0]) if math.isfinite(p[0]) else -1
            if 0 <= mid <= 0xFFFF:
                iv = self._iv.get(mid)  # interval_us: 0 = not available, -1 = off
                us = 0 if iv is None else (-1 if iv <= 0 else min(int(iv * 1e6), 2**31 - 1))
                res = RES_ACCEPTED
                after = lambda: [self.ap.msg("MESSAGE_INTERVAL", mid, us)]  # noqa: E731
            else:
                res = RES_DENIED
        elif cmd == CMD_DO_CHANGE_SPEED:
            if math.isfinite(p[1]) and p[1] > 0:
                self.speed_mps = float(p[1])
                res = RES_ACCEPTED
            else:
                res = RES_ACCEPTED if p[1] == -1 else RES_DENIED
        else:
            res = RES_UNSUPPORTED
        self._ack(cmd, res, fr, src)
        for f in after():
            self.outbox.append((f, src))

    def _refuse(self) -> int:
        # PX4's commander answers refused transitions TEMPORARILY_REJECTED; ArduPilot FAILED
        return RES_TEMP_REJECTED if self.flavour.name == "px4" else RES_FAILED

    def _arm(self, p1: float, p2: float, now: float) -> int:
        if p1 == 1.0:
            if self.armed:
                return RES_ACCEPTED
            if self.mode in self.flavour.no_arm_modes:
                self._statustext(SEV_WARNING, f"Arm: mode {self.mode} not armable")
                return self._refuse()
            if self.battery is not None and self.battery.empty:
                self._statustext(SEV_CRITICAL, "Arm: battery empty")
                return self._refuse()
            self.armed = True
            self.home = (self.n, self.e, -self.alt)  # both autopilots set home at arming
            self._state_changed(now)
            self.outbox.extend((f, None) for f in self._home_position(now))
            return RES_ACCEPTED
        if p1 == 0.0:
            if not self.armed:
                return RES_ACCEPTED
            if self.landed != LANDED_ON_GROUND and p2 != FORCE_DISARM_MAGIC:
                self._statustext(SEV_WARNING, "Disarm denied: not landed")
                return self._refuse()
            self._disarm(now)
            return RES_ACCEPTED
        return RES_DENIED

    def _disarm(self, now: float) -> None:
        self.armed = False
        if self._leg is not None or self._free is not None:
            self.s = self._nearest_cell()  # touched down between cells
        self._leg = None
        self._free = None
        self.goal = self.s
        if self.alt > 0:  # forced disarm in the air: it falls (instantly, in the mock)
            self.alt = self.target_alt = 0.0
        self.landed = LANDED_ON_GROUND
        self.vn = self.ve = self.vd = 0.0
        self._state_changed(now)

    def _stream_ok(self, now: float) -> bool:
        """PX4: OFFBOARD needs a live setpoint stream. PX4's own check (commander's offboard
        check) is that the newest setpoint is younger than COM_OF_LOSS_T, which a stream above
        2 Hz always satisfies; one fresh setpoint is enough (MAVSDK's set-then-start)."""
        t = self._sp_times
        loss = self.params.get("COM_OF_LOSS_T", [0.5])[0]
        return bool(t) and now - t[-1] <= loss

    def _set_mode(self, mode: str | None, now: float) -> int:
        f = self.flavour
        if mode is None:
            return self._refuse()
        if mode == self.mode:
            return RES_ACCEPTED
        if (
            self.battery is not None
            and self.battery.empty
            and f.behaviour(mode) in (fl.SETPOINTS, fl.TAKEOFF)
        ):
            self._statustext(SEV_CRITICAL, "Battery failsafe: mode change refused")
            return self._refuse()
        if mode == "OFFBOARD" and f.needs_stream and not self._stream_ok(now):
            self._statustext(SEV_WARNING, "Offboard denied: no setpoint stream (> 2 Hz)")
            return RES_TEMP_REJECTED
        if f.name == "ardupilot" and mode == "AUTO":
            self._statustext(SEV_WARNING, "Flight mode change failed: no mission")
            return RES_FAILED
        if mode == "TAKEOFF" and (not self.armed or self.landed != LANDED_ON_GROUND):
            return RES_TEMP_REJECTED
        self._enter_mode(mode, now)
        return RES_ACCEPTED

    def _enter_mode(self, mode: str, now: float) -> None:
        self.mode = mode
        beh = self.flavour.behaviour(mode)
        if beh in (fl.HOLD, fl.TAKEOFF, fl.LAND):
            self.goal = self._leg if self._leg is not None else self.s  # finish the current leg
            self._free = None
        if beh == fl.HOLD and self.landed != LANDED_ON_GROUND:
            self.target_alt = self.alt
        if beh == fl.TAKEOFF:
            alt = self.flavour.takeoff_altitude(math.nan, self.geo.alt0_m, self._pvals())
            self._begin_climb(alt, now)
        elif beh == fl.LAND:
            self._begin_land(now)
        elif beh == fl.RTL:
            self._begin_rtl(now)
        self._state_changed(now)
        if self.instant:
            self._settle_instant(now)

    def _pvals(self) -> dict[str, float]:
        return {k: v[0] for k, v in self.params.items()}

    def _takeoff(self, p7: float, now: float) -> int:
        f = self.flavour
        if self.battery is not None and self.battery.empty:
            self._statustext(SEV_CRITICAL, "Takeoff denied: battery empty")
            return self._refuse()
        if f.name == "ardupilot":
            if self.mode != "GUIDED" or not self.armed or self.landed != LANDED_ON_GROUND:
                return RES_FAILED
            alt = f.takeoff_altitude(p7, self.geo.alt0_m, self._pvals())
            if not alt > 0:
                return RES_FAILED
            self._begin_climb(alt, now)
            self._state_changed(now)
            if self.instant:
                self._settle_instant(now)
            return RES_ACCEPTED
        if not self.armed:
            self._statustext(SEV_WARNING, "Takeoff denied: disarmed")
            return RES_TEMP_REJECTED
        home_amsl = self.geo.alt0_m - self.home[2]
        alt = f.takeoff_altitude(p7, home_amsl, self._pvals())
        self.mode = "TAKEOFF"
        self.goal = self._leg if self._leg is not None else self.s
        self._begin_climb(alt, now)
        self._state_changed(now)
        if self.instant:
            self._settle_instant(now)
        return RES_ACCEPTED

    def _begin_climb(self, alt: float, now: float) -> None:
        self.target_alt = min(max(0.0, float(alt)), MAX_ALT_M)
        if self.target_alt > self.alt and self.landed == LANDED_ON_GROUND:
            self.landed = LANDED_TAKEOFF

    def _begin_land(self, now: float) -> None:
        self.target_alt = 0.0
        if self.landed != LANDED_ON_GROUND:
            self.landed = LANDED_LANDING

    def _begin_rtl(self, now: float) -> None:
        if self.landed == LANDED_ON_GROUND:
            return
        rtl_alt = self.params.get("RTL_RETURN_ALT", self.params.get("RTL_ALT", [1500.0]))[0]
        if "RTL_ALT" in self.params:
            rtl_alt /= 100.0  # ArduPilot: centimetres
        self.target_alt = min(max(self.alt, rtl_alt), MAX_ALT_M)
        self._leg = None
        self._free = (self.home[0], self.home[1])

    def _settle_instant(self, now: float) -> None:
        """Instant mode: finish the current manoeuvre now (climb, land, return home)."""
        beh = self.flavour.behaviour(self.mode)
        if self._free is not None:  # RTL: straight home, then land
            if self.battery is not None:
                self._drain(math.hypot(self._free[0] - self.n, self._free[1] - self.e), None)
            self.n, self.e = self._free
            self._free = None
            self.s = self.goal = self._nearest_cell()
            self.target_alt = 0.0
            self.landed = LANDED_LANDING
        if self.alt != self.target_alt or self.landed in (LANDED_TAKEOFF, LANDED_LANDING):
            self.alt = self.target_alt
            self._altitude_reached(now)
        elif beh == fl.TAKEOFF:
            self._altitude_reached(now)
        self.outbox.append((self._local_position(now)[0], None))
        self.outbox.append((self._global_position(now)[0], None))

    def _altitude_reached(self, now: float) -> None:
        beh = self.flavour.behaviour(self.mode)
        if self.alt <= 0.05:
            self.alt = 0.0
            was_air = self.landed != LANDED_ON_GROUND
            self.landed = LANDED_ON_GROUND
            if was_air and beh in (fl.LAND, fl.RTL) and self.armed:
                self._statustext(SEV_INFO, "Landed, disarming")
                self._disarm(now)  # auto-disarm on touchdown (both autopilots do, after ~2 s)
                return
        else:
            self.landed = LANDED_IN_AIR
        if beh == fl.TAKEOFF:
            self.mode = self.flavour.post_takeoff_mode(self.mode)
        self._state_changed(now)

    def _nearest_cell(self) -> int:
        gx, gy = self.geo.ne_to_grid(self.n, self.e)
        x = min(max(math.floor(gx + 0.5), 0), self.w - 1)
        y = min(max(math.floor(gy + 0.5), 0), self.h - 1)
        return y * self.w + x

    def _set_interval(self, p1: float, p2: float, now: float) -> int:
        if not math.isfinite(p1) or not math.isfinite(p2):
            return RES_DENIED
        mid = int(p1)
        us = int(p2)
        if us == 0:
            iv = self._default_iv.get(mid, 0.0)
        elif us < 0:
            iv = 0.0
        else:
            iv = us / 1e6
        if mid in self._builders and mid != MSG_AUTOPILOT_VERSION:
            self._iv[mid] = iv
            self._due[mid] = now
        return RES_ACCEPTED  # also for messages the mock never streams: nothing to refuse

    # ------------------------------------------------------------------------------ other msgs

    def _on_set_mode(self, msg: Any, fr: Frame, src: Any, now: float) -> None:
        if msg.target_system not in (0, self.sysid):
            self.counters.rx_ignored += 1
            return
        self.counters.commands += 1
        mode = self.flavour.mode_from_set_mode(msg.base_mode, msg.custom_mode)
        res = self._set_mode(mode, now)
        # ArduPilot acks SET_MODE with its message id (11); PX4 turns it into DO_SET_MODE
        self._ack(11 if self.flavour.name == "ardupilot" else CMD_DO_SET_MODE, res, fr, src)

    def _param_value(self, name: str) -> bytes:
        v, t = self.params[name]
        return self.ap.msg(
            "PARAM_VALUE",
            name,
            self.flavour.encode_param(v, t),
            t,
            len(self._param_names),
            self._param_names.index(name),
        )

    def _on_param_list(self, msg: Any, fr: Frame, src: Any, now: float) -> None:
        if not self._for_me(msg):
            return
        for name in self._param_names:
            self.outbox.append((self._param_value(name), src))

    def _on_param_read(self, msg: Any, fr: Frame, src: Any, now: float) -> None:
        if not self._for_me(msg):
            return
        name = msg.param_id
        if msg.param_index >= 0:
            if msg.param_index >= len(self._param_names):
                return
            name = self._param_names[msg.param_index]
        if name in self.params:
            self.outbox.append((self._param_value(name), src))

    def _on_param_set(self, msg: Any, fr: Frame, src: Any, now: float) -> None:
        if not self._for_me(msg):
            return
        name = msg.param_id
        if name not in self.params:
            return  # both autopilots stay silent for unknown names
        entry = self.params[name]
        value = self.flavour.decode_param(msg.param_value, entry[1])
        if not math.isfinite(value):
            return  # a NaN parameter would silently disable checks (loss timeout, speed)
        entry[0] = value
        speed = {"MPC_XY_CRUISE": 1.0, "WPNAV_SPEED": 0.01}.get(name)
        if speed is not None and math.isfinite(entry[0]) and entry[0] > 0:
            self.speed_mps = entry[0] * speed
        self.outbox.append((self._param_value(name), None))

    def _on_request_data_stream(self, msg: Any, fr: Frame, src: Any, now: float) -> None:
        if not self._for_me(msg):
            return
        sid = msg.req_stream_id
        ids = [m for g in DATA_STREAMS.values() for m in g] if sid == 0 else DATA_STREAMS.get(sid)
        if not ids:
            return
        for mid in ids:
            if not msg.start_stop:
                iv = 0.0
            elif msg.req_message_rate > 0:
                iv = 1.0 / msg.req_message_rate
            else:
                iv = self._default_iv.get(mid, 0.0)
            self._iv[mid] = iv
            self._due[mid] = now
        if MSG_DISTANCE_SENSOR in ids:
            self._iv[MSG_OBSTACLE_DISTANCE] = self._iv[MSG_DISTANCE_SENSOR]

    def _on_mission_request_list(self, msg: Any, fr: Frame, src: Any, now: float) -> None:
        if not self._for_me(msg):
            return
        self.outbox.append(
            (
                self.ap.msg(
                    "MISSION_COUNT", fr.sysid, fr.compid, 0, getattr(msg, "mission_type", 0)
                ),
                src,
            )
        )

    def _on_timesync(self, msg: Any, fr: Frame, src: Any, now: float) -> None:
        if msg.tc1 == 0:  # a request: answer with our clock, echoing theirs
            self.outbox.append((self.ap.msg("TIMESYNC", time.monotonic_ns(), msg.ts1), src))

    def _on_mission_item(self, msg: Any, fr: Frame, src: Any, now: float) -> None:
        # ArduPilot's "guided mode waypoint" (current = 2): MAVProxy's ``guided`` command and
        # Mission Planner's "Fly to here". The mock keeps no missions, so other items are
        # refused (MAV_MISSION_UNSUPPORTED).
        if not self._for_me(msg):
            return
        ok = msg.current == 2 and self.flavour.name == "ardupilot"
        if ok:
            self._note_setpoint(now)
            ok = self._setpoint_usable()
        result = 0 if ok else (1 if msg.current == 2 else 3)  # ACCEPTED, ERROR, UNSUPPORTED
        self.outbox.append(
            (
                self.ap.msg(
                    "MISSION_ACK", fr.sysid, fr.compid, result, getattr(msg, "mission_type", 0)
                ),
                src,
            )
        )
        if not ok:
            self.counters.setpoints_ignored += msg.current == 2
            return
        scale = 1e-7 if msg.get_type() == "MISSION_ITEM_INT" else 1.0
        n, e, _ = self.geo.global_to_ned(msg.x * scale, msg.y * scale)
        alt = msg.z - self.geo.alt0_m if msg.frame in (0, 5) else msg.z
        self._target_frame = "global"
        self._target_mask = 0xDF8
        self._apply_target(n, e, alt, now)

    def _on_ftp(self, msg: Any, fr: Frame, src: Any, now: float) -> None:
        # No files on the mock. Answer every MAVLink FTP request at once (ACK for session
        # resets, NAK "unknown command" otherwise): MAVProxy then falls back to
        # PARAM_REQUEST_LIST right away instead of after its FTP timeouts (about 11 s).
        if msg.target_system not in (0, self.sysid) or msg.target_component not in (0, 1):
            return
        req = bytes(msg.payload[:12])
        seq, session, opcode = struct.unpack_from("<HBB", req)
        if opcode in (1, 2):  # TerminateSession, ResetSessions
            reply = struct.pack("<HBBBBBBI", (seq + 1) & 0xFFFF, session, 128, 0, opcode, 0, 0, 0)
        else:
            reply = struct.pack(
                "<HBBBBBBIB", (seq + 1) & 0xFFFF, session, 129, 1, opcode, 0, 0, 0, 7
            )  # ERR_UnknownCommand
        payload = list(reply) + [0] * (251 - len(reply))
        self.outbox.append(
            (self.ap.msg("FILE_TRANSFER_PROTOCOL", 0, fr.sysid, fr.compid, payload), src)
        )

    # ------------------------------------------------------------------------------ setpoints

    def _note_setpoint(self, now: float) -> None:
        c = self.counters
        c.setpoints_received += 1
        t = self._sp_times
        t.append(now)
        if len(t) > 4:
            del t[0]
        self._last_sp = now

    def _setpoint_usable(self) -> bool:
        if not self._in_setpoint_mode() or not self.armed:
            return False
        if self.flavour.setpoints_need_air and self.landed == LANDED_ON_GROUND:
            return False
        return True

    def _on_sp_local(self, msg: Any, fr: Frame, src: Any, now: float) -> None:
        if not self._for_me(msg):
            return
        self._note_setpoint(now)
        if not self._setpoint_usable():
            self.counters.setpoints_ignored += 1
            return
        frame = msg.coordinate_frame
        ok = (1, 8) if self.flavour.name == "px4" else (1, 7, 8, 9)
        mask = msg.type_mask
        if frame not in ok or mask & 0x7 == 0x7:  # not a position setpoint: nothing to move to
            self.counters.setpoints_ignored += 1
            return
        x, y, z = msg.x, msg.y, msg.z
        if not (math.isfinite(x) and math.isfinite(y)) and not mask & 0x3:
            self.counters.setpoints_ignored += 1
            return
        if frame == 7:  # offset from the current position, NED axes
            x, y, z = self.n + x, self.e + y, -self.alt + z
        elif frame == 9:  # offset in the body frame (forward, right, down)
            yaw = self.geo.yaw_rad
            c, s = math.cos(yaw), math.sin(yaw)
            x, y, z = self.n + x * c - y * s, self.e + x * s + y * c, -self.alt + z
        n = self.n if mask & 0x1 else x
        e = self.e if mask & 0x2 else y
        alt = None if mask & 0x4 or not math.isfinite(z) else -z
        self._target_frame = "local"
        self._target_mask = mask
        self._apply_target(n, e, alt, now)

    def _on_sp_global(self, msg: Any, fr: Frame, src: Any, now: float) -> None:
        if not self._for_me(msg):
            return
        self._note_setpoint(now)
        if not self._setpoint_usable():
            self.counters.setpoints_ignored += 1
            return
        mask = msg.type_mask
        frame = msg.coordinate_frame
        if frame not in (0, 3, 5, 6, 10, 11) or mask & 0x7 == 0x7:
            self.counters.setpoints_ignored += 1
            return
        n, e, _ = self.geo.global_to_ned(msg.lat_int / 1e7, msg.lon_int / 1e7)
        if mask & 0x3:
            n, e = self.n, self.e
        alt = None
        if not mask & 0x4 and math.isfinite(msg.alt):
            # AMSL frames against the origin; relative/terrain frames: ground = home = origin
            alt = msg.alt - self.geo.alt0_m if frame in (0, 5) else msg.alt
        self._target_frame = "global"
        self._target_mask = mask
        self._apply_target(n, e, alt, now)

    def _apply_target(self, n: float, e: float, alt: float | None, now: float) -> None:
        c = self.counters
        if not (math.isfinite(n) and math.isfinite(e)) or (
            alt is not None and not math.isfinite(alt)
        ):
            c.setpoints_ignored += 1  # NaN or infinite coordinates: no target at all
            return
        if abs(n) > 1e7 or abs(e) > 1e7:  # farther than any grid: off it, without overflow
            n, e = math.copysign(1e7, n), math.copysign(1e7, e)
        if alt is not None:
            alt = min(max(0.0, alt), MAX_ALT_M)
            if alt != self.target_alt:
                if alt > self.alt:
                    self._begin_climb(alt, now)
                else:
                    self.target_alt = alt
                if self.instant:
                    self.alt = alt
                    self._altitude_reached(now)
        if self.landed == LANDED_ON_GROUND or (self.landed == LANDED_TAKEOFF and self.instant):
            c.setpoints_ignored += 1  # PX4 on the ground with a ground-level target: stays
            return
        gx, gy = self.geo.ne_to_grid(n, e)
        x, y = math.floor(gx + 0.5), math.floor(gy + 0.5)
        inside = 0 <= x < self.w and 0 <= y < self.h
        g = y * self.w + x if inside else -1
        if g == self.goal or (x, y) == self._refused:
            # a repeat (MAVSDK and the bridge stream the target at 20 Hz, retries resend it);
            # a refused target stays refused until another one is accepted (nothing moved)
            c.keepalives += 1
            if self.instant and g == self.s:
                self._arrival(now, detector=False)  # senses and position again
            return
        if not inside:
            c.setpoints_accepted += 1
            self.goal = self.s
            self._obst_pending = True
            self._bump(now, "target blocked: outside the grid")
            self._refused = (x, y)
            return
        c.setpoints_accepted += 1
        self._refused = None
        self.goal = g
        self._obst_pending = True
        if self.instant:
            self._walk_instant(now)
        elif self._leg is None:
            self._start_leg(now)

    def _next_step(self) -> int:
        x, y = self.s % self.w, self.s // self.w
        gx, gy = self.goal % self.w, self.goal // self.w
        dx, dy = gx - x, gy - y
        if abs(dx) >= abs(dy):
            x += 1 if dx > 0 else -1
        else:
            y += 1 if dy > 0 else -1
        return y * self.w + x

    def _walk_instant(self, now: float) -> None:
        while self.s != self.goal:
            ns = self._next_step()
            if self.obst[ns]:
                self._refuse_goal(now)
                return
            self.s = ns
            self.n, self.e = self._cell_ne(ns)
            self.counters.moves += 1
            self._after_step()
            self._arrival(now)
            if self.battery is not None:
                self._drain(self.geo.cell_m, now)  # may land it: the goal becomes this cell

    def _after_step(self) -> None:
        if self._obst_pending:
            self._obst_pending = False
            if self._dynamic:
                move_obstacles(
                    self.obst,
                    self.dyn_pos,
                    self.no_go,
                    self.s,
                    self.map.move_prob,
                    self.w,
                    self.h,
                    self.rng,
                )
                self._obst_version += 1
                self.counters.obstacle_updates += 1

    def _refuse_goal(self, now: float) -> None:
        # repeats of a refused target are keep-alives (no new bump) while it stays blocked
        self._refused = (self.goal % self.w, self.goal // self.w)
        self.goal = self.s
        self._bump(now, "target blocked")

    def _bump(self, now: float, text: str) -> None:
        self.counters.bumps += 1
        self._statustext(SEV_WARNING, text)
        self._after_step()
        self._arrival(now)

    def _start_leg(self, now: float) -> None:
        """Real time: leave for the next cell toward the goal (or bump)."""
        if self.s == self.goal:
            self._leg = None
            return
        ns = self._next_step()
        if self.obst[ns]:
            self._leg = None
            self._refuse_goal(now)
            return
        self._leg = ns

    # ------------------------------------------------------------------------------ battery

    def _drain(self, metres: float, now: float | None) -> None:
        b = self.battery
        assert b is not None
        b.flown(metres)
        self.battery_pct = b.pct
        if now is not None:
            self._battery_failsafe(now)

    def _battery_tick(self, dt: float, now: float) -> None:
        b = self.battery
        assert b is not None
        if self.alt != self._batt_alt:  # climbs and descents cost as much as flying
            b.flown(abs(self.alt - self._batt_alt))
            self._batt_alt = self.alt
        if dt > 0 and self.armed and self.landed != LANDED_ON_GROUND:
            b.hover(min(dt, 1.0))
        self.battery_pct = b.pct
        self._battery_failsafe(now)

    def _battery_failsafe(self, now: float) -> None:
        """Critical battery in the air: land where it is (ArduPilot BATT_FS_CRT_ACT = Land,
        PX4's emergency-level action)."""
        b = self.battery
        if b is None or not b.empty or self.landed == LANDED_ON_GROUND:
            return
        if self.flavour.behaviour(self.mode) == fl.LAND:
            return  # already landing
        land = "LAND"
        self.counters.failsafes += 1
        self.counters.battery_failsafes += 1
        self._statustext(SEV_CRITICAL, f"Battery failsafe: land ({b.pct:.0f}%)")
        self._enter_mode(land, now)

    def _gcs_check(self, now: float) -> None:
        last = self._last_gcs_hb
        if last is None or self._gcs_lost or now - last <= self.gcs_timeout_s:
            return
        if not self.armed or self.landed == LANDED_ON_GROUND:
            return
        self._gcs_lost = True  # once per loss; heartbeats clear it (the mode stays)
        hold = "HOLD" if self.flavour.name == "px4" else "LOITER"
        mode = {"rtl": "RTL", "land": "LAND", "hold": hold}[self.gcs_failsafe]
        if self.flavour.behaviour(self.mode) == self.flavour.behaviour(mode):
            return
        self.counters.failsafes += 1
        self.counters.gcs_failsafes += 1
        self._statustext(SEV_CRITICAL, f"Failsafe: GCS lost, {mode}")
        self._enter_mode(mode, now)

    # ------------------------------------------------------------------------------ clock

    def next_deadline(self) -> float:
        """When :meth:`tick` next has something to do."""
        t = min(self._due[m] for m, iv in self._iv.items() if iv > 0) if self._iv else 1e18
        if not self.instant and (
            self._leg is not None or self._free is not None or self.alt != self.target_alt
        ):
            t = min(t, self._last_tick + 0.02)
        if self.flavour.needs_stream and self.mode == "OFFBOARD":
            t = min(t, self._last_sp + self.params["COM_OF_LOSS_T"][0] + 0.001)
        if self._patient_here() >= 0:
            t = min(t, self._last_patient_tx + 0.5)
        return t

    def tick(self, now: float | None = None) -> None:
        """Run everything that is due: motion (real time), failsafes, streams, detector."""
        if now is None:
            now = self.clock()
        dt = now - self._last_tick
        self._last_tick = now
        if not self.instant and dt > 0:
            self._motion(min(dt, 0.5), now)
        if self.battery is not None:
            self._battery_tick(dt, now)
        if self.gcs_failsafe is not None:
            self._gcs_check(now)
        f = self.flavour
        if f.needs_stream and self.mode == "OFFBOARD":
            if now - self._last_sp > self.params["COM_OF_LOSS_T"][0]:
                # PX4 offboard-loss failsafe without RC: hold position
                self.counters.failsafes += 1
                self._statustext(SEV_WARNING, "Failsafe activated: offboard signal lost, hold")
                self._enter_mode("HOLD", now)
        out = self.outbox
        for mid, iv in self._iv.items():
            if iv > 0 and now >= self._due[mid]:
                d = self._due[mid] + iv
                self._due[mid] = d if d > now else now + iv  # fell behind: don't burst
                for fr in self._builders[mid](now):
                    out.append((fr, None))
                if mid == MSG_HEARTBEAT:
                    out.append((self._detector_heartbeat(), None))
        if self._patient_here() >= 0 and now - self._last_patient_tx >= 0.5:
            out.append(
                (
                    self.det.msg("NAMED_VALUE_INT", self._tb(now), "PATIENT", self._patient_here()),
                    None,
                )
            )
            self._last_patient_tx = now

    def _motion(self, dt: float, now: float) -> None:
        """Real-time motion: vertical at climb_mps, horizontal at speed_mps."""
        moving = False
        if self.alt != self.target_alt:
            rate = self.climb_mps if self.target_alt > self.alt else max(1.0, self.climb_mps / 2)
            d = self.target_alt - self.alt
            step = rate * dt
            if abs(d) <= step:
                self.alt = self.target_alt
                self.vd = 0.0
                self._altitude_reached(now)
            else:
                self.alt += math.copysign(step, d)
                self.vd = -math.copysign(rate, d)
        else:
            self.vd = 0.0
        if self.landed == LANDED_ON_GROUND:
            self.vn = self.ve = 0.0
            return
        target: tuple[float, float] | None = None
        if self._free is not None:
            if self.alt < self.target_alt - 0.5:
                self.vn = self.ve = 0.0
                return  # RTL climbs first
            target = self._free
        elif self._leg is not None:
            target = self._cell_ne(self._leg)
        if target is None:
            self.vn = self.ve = 0.0
            return
        dn, de = target[0] - self.n, target[1] - self.e
        dist = math.hypot(dn, de)
        step = self.speed_mps * dt
        if self.battery is not None:
            self._drain(min(dist, step), None)  # failsafe checked at the end of the tick
        if dist <= step:
            self.n, self.e = target
            self.vn = self.ve = 0.0
            moving = True
        else:
            self.n += dn / dist * step
            self.e += de / dist * step
            self.vn, self.ve = dn / dist * self.speed_mps, de / dist * self.speed_mps
            return
        if moving and self._free is not None:
            self._free = None
            self.s = self.goal = self._nearest_cell()
            self._begin_land(now)
            return
        if moving and self._leg is not None:
            self.s = self._leg
            self._leg = None
            self.counters.moves += 1
            self._after_step()
            self._arrival(now)
            if self._in_setpoint_mode():
                self._start_leg(now)
            else:
                self.goal = self.s
