"""The flight's boundary to the bridge and the built-in mock: mission settings -> bridge
settings, mock start-up on a free loopback port, vehicle connection."""

from __future__ import annotations

import math
from pathlib import Path
from typing import Any

from planner.mission import Mission


def safety_limits(mission: Mission) -> Any:
    from bridge.safety import SafetyLimits

    s = mission.safety
    return SafetyLimits(
        geofence_margin_m=s.geofence_margin_m,
        max_alt_m=s.max_alt_m,
        link_loss_action=s.link_loss_action,
        battery_reserve_pct=s.battery_reserve_pct,
        link_timeout_s=s.link_timeout_s,
    )


def bridge_settings(mission: Mission, instant_mock: bool = False) -> Any:
    """Mission ``flight`` -> :class:`bridge.vehicle.BridgeSettings`. The arrival wait is
    ``0.5 s + arrival_timeout_factor * cell_m / speed_mps`` (scales with cell and speed); the
    instant mock arrives at once, so there only the fixed part is waited before a resend."""
    from bridge.vehicle import BridgeSettings

    f = mission.flight
    return BridgeSettings(
        acceptance_frac=min(0.5, f.acceptance_m / mission.area.cell_m),
        speed_mps=math.inf if instant_mock else f.speed_mps,
        arrival_base_s=0.5,
        arrival_k=f.arrival_timeout_factor,
        settle_s=f.dwell_s,
    )


def mock_options(mission: Mission) -> dict[str, Any]:
    """The mission's ``sitl:`` section as MockAutopilot keywords (faults, battery, signing,
    GCS-loss failsafe)."""
    x = mission.sitl
    opts: dict[str, Any] = {}
    if x.faults is not None:
        opts["faults"] = x.faults
    if x.battery is not None:
        opts["battery"] = x.battery
    if x.signing:
        opts["signing_key"] = x.signing_key(mission.source)
        opts["signing_setup"] = x.signing_setup
    if x.gcs_failsafe is not None:
        opts["gcs_failsafe"] = x.gcs_failsafe
        opts["gcs_timeout_s"] = x.gcs_timeout_s
    return opts


def start_mock(
    mission: Mission,
    flavour: str | None = None,
    mode: str | None = None,
    in_process: bool = False,
) -> tuple[Any, str]:
    """The built-in mock on a free loopback UDP port: ``(mock, url)``. ``in_process=True`` runs
    it in a child process (its own interpreter: the realistic setup for speed figures);
    otherwise it runs in a thread of this process."""
    from sim.sitl import MockAutopilot

    t = mission.truth
    if t is None:
        from planner.errors import user_error

        raise user_error(
            mission.source,
            "truth",
            "is needed to fly the built-in mock (or give --connect URL for a real vehicle)",
        )
    mode = mode or t.mode
    mock = MockAutopilot(
        mission.truth_map(),
        mission.geo_frame(),
        flavour=flavour or t.flavour,
        instant=(mode == "instant"),
        speed_mps=mission.flight.speed_mps,
        seed=t.seed,
        sysid=mission.flight.system_id,
        **mock_options(mission),
    )
    if in_process:
        mock.start_in_process("127.0.0.1:0")
    else:
        mock.start_in_thread("127.0.0.1:0")
    return mock, mock.url


def signing_key(opts: Any) -> bytes | None:
    """The vehicle's signing key from ``opts.signing_key_file`` or ``opts.signing_key_env``
    (the same loader and formats as ``sitl.signing``: 64 hex digits, 32 raw bytes or a
    passphrase, sha256 as MAVProxy does); None without either. Errors name the source only."""
    from planner.errors import user_error
    from sim.sitl.signing import load_key

    path = getattr(opts, "signing_key_file", None)
    env = getattr(opts, "signing_key_env", None)
    if path is None and env is None:
        return None
    try:
        return load_key(path, None if path is not None else env)
    except (OSError, ValueError) as exc:
        flag = "--signing-key-file" if path is not None else "--signing-key-env"
        raise user_error("command line", flag, str(exc)) from None


def connect(
    mission: Mission,
    url: str,
    tlog: Any,  # a path, an open bridge.tlog.TlogWriter (a resumed flight appends), or None
    mock: bool,
    opts: Any,
    instant_mock: bool | None = None,
    tlog_append: bool = False,
) -> Any:
    """Connect the bridge to ``url`` with the mission's geo frame, safety limits and known map.
    The mock is armed automatically; a real vehicle only with ``opts.arm``. ``tlog_append``: a
    resumed flight continues the ``.tlog`` at the path ``tlog``."""
    from bridge.vehicle import connect_vehicle

    if instant_mock is None:
        t = mission.truth
        mode = getattr(opts, "mock_mode", None) or (t.mode if t else "speed")
        instant_mock = mock and mode == "instant"
    known = [mission.cell(s) for s in mission.known_map.obstacles]
    connect_fn: Any = connect_vehicle
    extra: dict[str, Any] = {}
    key = signing_key(opts)
    if key is not None:
        extra["signing_key"] = key  # a real vehicle's key (--signing-key-file/-env)
    elif mock and mission.sitl.signing:
        # the built-in mock signs with the mission's key: so do we (never logged)
        extra["signing_key"] = mission.sitl.signing_key(mission.source)
    if (getattr(opts, "backend", None) or mission.flight.backend) == "mavsdk":
        # the same Vehicle interface through MAVSDK (docs/BACKENDS.md)
        from bridge.mavsdk_backend import connect_mavsdk_vehicle

        connect_fn = connect_mavsdk_vehicle  # a signing key in extra is kept: it signs too
    if tlog_append and isinstance(tlog, str | Path):
        extra["tlog_append"] = True  # both backends continue the file and own it
    return connect_fn(
        url,
        geo=mission.geo_frame(),
        safety=safety_limits(mission),
        flavour=getattr(opts, "autopilot", None),
        tlog=tlog if tlog is None or not isinstance(tlog, str | Path) else str(tlog),
        heartbeat_timeout_s=getattr(opts, "heartbeat_timeout_s", 10.0),
        arm=True if mock else bool(getattr(opts, "arm", False)),
        settings=bridge_settings(mission, instant_mock=bool(instant_mock)),
        known_blocked=known,
        sysid=mission.flight.system_id,
        **extra,
    )
