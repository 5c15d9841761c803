"""Autopilot flavours of the mock: what differs between a PX4 and an ArduPilot copter.

The autopilot (:mod:`sim.sitl.autopilot`) works with flavour-neutral mode *names*; a flavour
maps them to and from the wire (heartbeat ``custom_mode``/``base_mode``, DO_SET_MODE params,
legacy SET_MODE) and holds the rules that differ:

PX4 (``autopilot`` 12): ``custom_mode = main << 16 | sub << 24``. OFFBOARD takes setpoints and is
refused (TEMPORARILY_REJECTED) unless setpoints are streaming: as in PX4's commander, the newest
setpoint must be younger than ``COM_OF_LOSS_T`` (0.5 s here, the > 2 Hz rule). When the stream
stops for longer than that in OFFBOARD, the offboard-loss failsafe switches to HOLD
(``AUTO.LOITER``: what PX4 does without RC, ``COM_OBL_RC_ACT`` = hold). NAV_TAKEOFF switches to
``AUTO.TAKEOFF``, climbs to ``param7`` (metres AMSL; NaN: ``MIS_TAKEOFF_ALT``) and then holds.

ArduPilot (``autopilot`` 3): ``custom_mode`` is the Copter mode number. GUIDED takes
SET_POSITION_TARGET_LOCAL_NED / _GLOBAL_INT only while armed and flying, and a position target
never times out. NAV_TAKEOFF (``param7`` metres above home) is accepted only in GUIDED, armed and
on the ground.
"""

from __future__ import annotations

import math
import struct
from typing import ClassVar

# Behaviour kinds of a mode, as the autopilot executes them.
HOLD = "hold"  # stay where you are (position-hold modes; manual modes without sticks)
SETPOINTS = "setpoints"  # follow position setpoints (PX4 OFFBOARD, ArduPilot GUIDED)
TAKEOFF = "takeoff"  # climb at the current cell, then the flavour's post-takeoff mode
LAND = "land"  # descend at the current cell, disarm on touchdown
RTL = "rtl"  # fly home at the return altitude, then land

MAV_TYPE_QUADROTOR = 2
MAV_AUTOPILOT_ARDUPILOTMEGA = 3
MAV_AUTOPILOT_PX4 = 12

F_CUSTOM = 1
F_AUTO = 4
F_GUIDED = 8
F_STABILIZE = 16
F_MANUAL_INPUT = 64
F_ARMED = 128

PARAM_REAL32 = 9
PARAM_INT32 = 6


def _px4(main: int, sub: int = 0) -> int:
    return (main << 16) | (sub << 24)


class Flavour:
    """Base of the flavours; see the module docstring."""

    name: ClassVar[str] = ""
    autopilot: ClassVar[int] = 0
    initial_mode: ClassVar[str] = ""
    setpoint_mode: ClassVar[str] = ""
    # mode name -> (custom_mode, behaviour, base_mode bits besides custom/armed)
    modes: ClassVar[dict[str, tuple[int, str, int]]] = {}
    # modes in which arming is refused
    no_arm_modes: ClassVar[frozenset[str]] = frozenset()
    flight_sw_version: ClassVar[int] = 0
    needs_stream: ClassVar[bool] = False  # PX4: OFFBOARD needs a setpoint stream
    setpoints_need_air: ClassVar[bool] = False  # ArduPilot: GUIDED targets ignored on the ground

    def __init__(self) -> None:
        self._by_custom = {v[0]: k for k, v in self.modes.items()}

    # -- wire mapping ---------------------------------------------------------------------

    def custom_mode(self, mode: str) -> int:
        return self.modes[mode][0]

    def base_mode(self, mode: str, armed: bool) -> int:
        return F_CUSTOM | self.modes[mode][2] | (F_ARMED if armed else 0)

    def behaviour(self, mode: str) -> str:
        return self.modes[mode][1]

    def mode_of_custom(self, custom_mode: int) -> str | None:
        return self._by_custom.get(int(custom_mode))

    def mode_from_command(self, p1: float, p2: float, p3: float) -> str | None:
        """MAV_CMD_DO_SET_MODE params -> mode name, or None when unknown."""
        raise NotImplementedError

    def mode_from_set_mode(self, base_mode: int, custom_mode: int) -> str | None:
        """Legacy SET_MODE message -> mode name, or None when unknown."""
        if not base_mode & F_CUSTOM:
            return None
        return self.mode_of_custom(custom_mode)

    def post_takeoff_mode(self, mode: str) -> str:
        return mode

    def takeoff_altitude(self, param7: float, home_amsl: float, params: dict[str, float]) -> float:
        """Takeoff target in metres above home."""
        raise NotImplementedError

    # -- parameters -------------------------------------------------------------------------

    def default_params(self, sysid: int) -> dict[str, tuple[float, int]]:
        raise NotImplementedError

    def encode_param(self, value: float, ptype: int) -> float:
        """The float that goes into PARAM_VALUE.param_value."""
        return float(value)

    def decode_param(self, wire: float, ptype: int) -> float:
        return float(wire)


class PX4(Flavour):
    name = "px4"
    autopilot = MAV_AUTOPILOT_PX4
    initial_mode = "HOLD"
    setpoint_mode = "OFFBOARD"
    _auto = F_AUTO | F_GUIDED | F_STABILIZE
    _man = F_MANUAL_INPUT | F_STABILIZE
    modes = {
        "MANUAL": (_px4(1), HOLD, F_MANUAL_INPUT),
        "ALTCTL": (_px4(2), HOLD, _man),
        "POSCTL": (_px4(3), HOLD, _man),
        "READY": (_px4(4, 1), HOLD, _auto),
        "TAKEOFF": (_px4(4, 2), TAKEOFF, _auto),
        "HOLD": (_px4(4, 3), HOLD, _auto),  # AUTO.LOITER
        "MISSION": (_px4(4, 4), HOLD, _auto),  # no mission in the mock: holds
        "RTL": (_px4(4, 5), RTL, _auto),
        "LAND": (_px4(4, 6), LAND, _auto),
        "OFFBOARD": (_px4(6), SETPOINTS, _auto),
        "STABILIZED": (_px4(7), HOLD, _man),
    }
    no_arm_modes = frozenset({"LAND", "RTL"})
    flight_sw_version = (1 << 24) | (15 << 16) | (0 << 8) | 255  # 1.15.0 release
    needs_stream = True

    def mode_from_command(self, p1: float, p2: float, p3: float) -> str | None:
        if not math.isfinite(p1) or not int(p1) & F_CUSTOM:
            return None
        main = int(p2) if math.isfinite(p2) else 0
        sub = int(p3) if math.isfinite(p3) and main == 4 else 0
        return self.mode_of_custom(_px4(main, sub))

    def post_takeoff_mode(self, mode: str) -> str:
        return "HOLD"

    def takeoff_altitude(self, param7: float, home_amsl: float, params: dict[str, float]) -> float:
        default = params.get("MIS_TAKEOFF_ALT", 2.5)
        if not math.isfinite(param7):
            return default
        rel = param7 - home_amsl  # PX4: param7 is AMSL
        return rel if rel >= 1.0 else default

    def default_params(self, sysid: int) -> dict[str, tuple[float, int]]:
        return {
            "MAV_SYS_ID": (sysid, PARAM_INT32),
            "MAV_TYPE": (MAV_TYPE_QUADROTOR, PARAM_INT32),
            "SYS_AUTOSTART": (4001, PARAM_INT32),
            "COM_OF_LOSS_T": (0.5, PARAM_REAL32),
            "COM_OBL_RC_ACT": (5, PARAM_INT32),  # 5 = hold
            "COM_DISARM_LAND": (2.0, PARAM_REAL32),
            "MIS_TAKEOFF_ALT": (2.5, PARAM_REAL32),
            "MPC_XY_CRUISE": (5.0, PARAM_REAL32),
            "MPC_Z_VEL_MAX_UP": (3.0, PARAM_REAL32),
            "RTL_RETURN_ALT": (30.0, PARAM_REAL32),
            "NAV_DLL_ACT": (0, PARAM_INT32),
            "GF_ACTION": (0, PARAM_INT32),
        }

    def encode_param(self, value: float, ptype: int) -> float:
        # PX4 sends integer parameters byte-wise: the int32 bits reinterpreted as a float
        if ptype == PARAM_INT32:
            return struct.unpack("<f", struct.pack("<i", int(value)))[0]
        return float(value)

    def decode_param(self, wire: float, ptype: int) -> float:
        if ptype == PARAM_INT32:
            return float(struct.unpack("<i", struct.pack("<f", wire))[0])
        return float(wire)


class ArduPilot(Flavour):
    name = "ardupilot"
    autopilot = MAV_AUTOPILOT_ARDUPILOTMEGA
    initial_mode = "STABILIZE"
    setpoint_mode = "GUIDED"
    _b = F_STABILIZE | F_MANUAL_INPUT  # ArduPilot's base_mode 1|16|64 (+8 in guided modes)
    modes = {
        "STABILIZE": (0, HOLD, _b),
        "ACRO": (1, HOLD, _b),
        "ALT_HOLD": (2, HOLD, _b),
        "AUTO": (3, HOLD, _b | F_GUIDED | F_AUTO),
        "GUIDED": (4, SETPOINTS, _b | F_GUIDED),
        "LOITER": (5, HOLD, _b),
        "RTL": (6, RTL, _b | F_GUIDED),
        "CIRCLE": (7, HOLD, _b),
        "LAND": (9, LAND, _b),
        "POSHOLD": (16, HOLD, _b),
        "BRAKE": (17, HOLD, _b),
        "SMART_RTL": (21, RTL, _b | F_GUIDED),
    }
    no_arm_modes = frozenset({"RTL", "SMART_RTL", "LAND", "AUTO", "CIRCLE"})
    flight_sw_version = (4 << 24) | (5 << 16) | (0 << 8) | 255  # Copter 4.5.0 release
    setpoints_need_air = True

    def mode_from_command(self, p1: float, p2: float, p3: float) -> str | None:
        if not math.isfinite(p1) or not int(p1) & F_CUSTOM or not math.isfinite(p2):
            return None
        return self.mode_of_custom(int(p2))

    def takeoff_altitude(self, param7: float, home_amsl: float, params: dict[str, float]) -> float:
        return float(param7) if math.isfinite(param7) else 0.0  # metres above home

    def default_params(self, sysid: int) -> dict[str, tuple[float, int]]:
        return {
            "SYSID_THISMAV": (sysid, PARAM_INT32),
            "FRAME_CLASS": (1, PARAM_INT32),
            "FRAME_TYPE": (1, PARAM_INT32),
            "ARMING_CHECK": (1, PARAM_INT32),
            "FENCE_ENABLE": (0, PARAM_INT32),
            "FS_GCS_ENABLE": (0, PARAM_INT32),
            "WPNAV_SPEED": (500.0, PARAM_REAL32),  # cm/s
            "PILOT_SPEED_UP": (250.0, PARAM_REAL32),  # cm/s
            "RTL_ALT": (1500.0, PARAM_REAL32),  # cm
            "BATT_CAPACITY": (5000.0, PARAM_REAL32),
            "DISARM_DELAY": (10, PARAM_INT32),
            "GUID_TIMEOUT": (3.0, PARAM_REAL32),
        }


FLAVOURS: dict[str, type[Flavour]] = {"px4": PX4, "ardupilot": ArduPilot}


def make_flavour(name: str) -> Flavour:
    """A flavour by name (``px4`` or ``ardupilot``; ``apm``/``arducopter`` accepted)."""
    key = name.lower()
    aliases = {"apm": "ardupilot", "arducopter": "ardupilot", "ardupilotmega": "ardupilot"}
    key = aliases.get(key, key)
    if key not in FLAVOURS:
        raise ValueError(f"unknown autopilot flavour {name!r}: choose px4 or ardupilot")
    return FLAVOURS[key]()
