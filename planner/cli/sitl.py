"""``planner sitl``: run the grid SITL mock autopilot on its own.

The mock binds a local UDP port (default 127.0.0.1:14560) and answers whoever talks to it, like
ArduPilot SITL's ``udpin``: connect with ``udpout:127.0.0.1:14560`` (pymavlink, MAVProxy
``--master``, ``planner fly --connect``) or ``udpout://127.0.0.1:14560`` (MAVSDK). ``--out
udpout:127.0.0.1:14550`` also sends to a ground station that listens there (QGroundControl,
``mavproxy.py --master udpin:127.0.0.1:14550``).

Faults (``sim.sitl.faults``), battery (``sim.sitl.battery``) and MAVLink 2 signing
(``sim.sitl.signing``) are options here and settings a mission can carry (its ``sitl:``
section); command-line values win over the mission's. The signing key comes from a
file or an environment variable only, never from the command line.
"""

from __future__ import annotations

import argparse
import sys
import time
from typing import Any

DEFAULT_BIND = "127.0.0.1:14560"


def add_parser(subparsers: Any) -> argparse.ArgumentParser:
    p = subparsers.add_parser(
        "sitl",
        help="run the grid SITL mock autopilot on its own",
        description=(
            "Run the built-in grid SITL mock: a MAVLink 2 autopilot on UDP that flies the "
            "mission's truth map like a PX4 (OFFBOARD) or ArduPilot (GUIDED) copter. It binds "
            f"--bind (default {DEFAULT_BIND}) and answers whoever sends to it; connect with "
            "udpout:HOST:PORT (pymavlink, MAVProxy) or udpout://HOST:PORT (MAVSDK)."
        ),
    )
    src = p.add_mutually_exclusive_group(required=True)
    src.add_argument("--mission", metavar="FILE", help="mission YAML file (its truth section)")
    src.add_argument("--map", metavar="PICTURE", help="a text map picture instead of a mission")
    p.add_argument("--lat", type=float, default=47.3977, help="--map: origin latitude")
    p.add_argument("--lon", type=float, default=8.5456, help="--map: origin longitude")
    p.add_argument("--alt", type=float, default=488.0, help="--map: origin altitude (m AMSL)")
    p.add_argument("--cell-m", type=float, default=10.0, help="--map: cell size (m)")
    p.add_argument("--heading", type=float, default=0.0, help="--map: grid heading (deg)")
    p.add_argument("--dynamic", action="store_true", help="--map: obstacles move")
    p.add_argument("--move-prob", type=float, default=0.1, help="--map: per-step move chance")
    p.add_argument("--flavour", choices=("px4", "ardupilot"), help="autopilot flavour")
    p.add_argument(
        "--bind", default=DEFAULT_BIND, metavar="HOST:PORT", help="local UDP address to listen on"
    )
    p.add_argument(
        "--out",
        action="append",
        default=[],
        metavar="udpout:HOST:PORT",
        help="also send to this ground station address (repeatable)",
    )
    mode = p.add_mutually_exclusive_group()
    mode.add_argument("--speed", type=float, metavar="MPS", help="fly in real time at MPS m/s")
    mode.add_argument("--instant", action="store_true", help="arrive at once (tests)")
    p.add_argument("--seed", type=int, metavar="N", help="dynamic obstacle seed")
    p.add_argument("--sysid", type=int, metavar="N", help="MAVLink system id (default 1)")
    p.add_argument("--telemetry-hz", type=float, default=10.0, help="position stream rate")
    p.add_argument("--duration", type=float, metavar="S", help="stop after S seconds")
    p.add_argument("--quiet", action="store_true", help="no map and no status lines")
    f = p.add_argument_group(
        "link faults (both directions, per datagram, seeded; see sim/sitl/README.md)"
    )
    f.add_argument("--loss", type=float, metavar="P", help="packet loss probability 0..1")
    f.add_argument("--latency", type=float, metavar="MS", help="one-way delay (ms)")
    f.add_argument("--jitter", type=float, metavar="MS", help="delay spread: latency +/- MS")
    f.add_argument("--duplicate", type=float, metavar="P", help="duplication probability")
    f.add_argument("--reorder", type=float, metavar="P", help="probability a packet is overtaken")
    f.add_argument("--reorder-ms", type=float, metavar="MS", help="hold-back of reordered ones")
    f.add_argument(
        "--jitter-reorders",
        action="store_true",
        help="let jitter reorder packets (default: FIFO, like a serial radio)",
    )
    f.add_argument(
        "--drop",
        action="append",
        default=[],
        metavar="START:DUR",
        help="link down from START s (after start-up) for DUR s (repeatable)",
    )
    f.add_argument("--drop-every", type=float, metavar="S", help="a link drop every S seconds")
    f.add_argument("--drop-len", type=float, metavar="S", help="length of periodic drops (5 s)")
    f.add_argument("--fault-direction", choices=("both", "tx", "rx"), help="which way faults apply")
    f.add_argument("--fault-seed", type=int, metavar="N", help="fault seed (default --seed)")
    f.add_argument(
        "--gcs-failsafe",
        choices=("rtl", "land", "hold"),
        help="on ground-station heartbeat loss in the air (ArduPilot FS_GCS_ENABLE, PX4 "
        "NAV_DLL_ACT; default: the mission's sitl.gcs_failsafe, else off, as on both)",
    )
    f.add_argument(
        "--gcs-timeout",
        type=float,
        metavar="S",
        help="heartbeat loss time (default: the mission's sitl.gcs_timeout_s, else 5 s)",
    )
    b = p.add_argument_group("battery (drains with distance and time in the air)")
    b.add_argument(
        "--battery-m", type=float, metavar="M", help="metres of flight on a full battery (on)"
    )
    b.add_argument("--battery-hover-s", type=float, metavar="S", help="hover time on a full one")
    b.add_argument("--battery-start", type=float, metavar="PCT", help="charge at start (100)")
    b.add_argument(
        "--battery-failsafe", type=float, metavar="PCT", help="land at or below this charge (0)"
    )
    g = p.add_argument_group("MAVLink 2 signing (key never on the command line)")
    g.add_argument(
        "--signing-key-file",
        metavar="FILE",
        help="key file: 64 hex digits, 32 raw bytes, or a passphrase (key = sha256 of it)",
    )
    g.add_argument(
        "--signing-key-env",
        metavar="NAME",
        nargs="?",
        const="QUAKE_SIGNING_KEY",
        help="take the key from environment variable NAME (default QUAKE_SIGNING_KEY)",
    )
    g.add_argument(
        "--no-signing-setup",
        action="store_true",
        help="refuse SETUP_SIGNING (by default a first unsigned one sets the key)",
    )
    return p


def _mission_settings(value: Any, cls: Any) -> Any:
    """A mission's ``truth.faults`` / ``truth.battery``: a settings object, a dict or None."""
    if value is None or isinstance(value, cls):
        return value
    return cls.from_dict(value)


def fault_settings(args: argparse.Namespace, base: Any = None, seed: int = 0) -> Any:
    """FaultSettings from the options over ``base`` (the mission's); None for a perfect link."""
    from dataclasses import replace

    from sim.sitl.faults import FaultSettings, parse_drops

    fs = base if base is not None else FaultSettings(seed=seed)
    over: dict[str, Any] = {}
    for opt, name in (
        ("loss", "loss"),
        ("latency", "latency_ms"),
        ("jitter", "jitter_ms"),
        ("duplicate", "duplicate"),
        ("reorder", "reorder"),
        ("reorder_ms", "reorder_ms"),
        ("drop_every", "drop_every_s"),
        ("drop_len", "drop_len_s"),
        ("fault_direction", "directions"),
        ("fault_seed", "seed"),
    ):
        v = getattr(args, opt, None)
        if v is not None:
            over[name] = v
    if getattr(args, "jitter_reorders", False):
        over["keep_order"] = False
    if getattr(args, "drop", None):
        over["drops"] = fs.drops + parse_drops(args.drop)
    fs = replace(fs, **over) if over else fs
    return fs if fs.active else None


def battery_settings(args: argparse.Namespace, base: Any = None) -> Any:
    """BatterySettings from the options over ``base``; None: no battery model (stays 100 %)."""
    from dataclasses import replace

    from sim.sitl.battery import BatterySettings

    over: dict[str, Any] = {}
    for opt, name in (
        ("battery_m", "capacity_m"),
        ("battery_hover_s", "hover_s"),
        ("battery_start", "start_pct"),
        ("battery_failsafe", "failsafe_pct"),
    ):
        v = getattr(args, opt, None)
        if v is not None:
            over[name] = v
    if base is None and not over:
        return None
    return replace(base or BatterySettings(), **over)


def signing_key(args: argparse.Namespace) -> bytes | None:
    """The key from --signing-key-file or --signing-key-env (never printed)."""
    from sim.sitl.signing import load_key

    path = getattr(args, "signing_key_file", None)
    env = getattr(args, "signing_key_env", None)
    if path is None and env is None:
        return None
    return load_key(path, None if path is not None else env)


def _source(args: argparse.Namespace) -> tuple[Any, Any, dict[str, Any]]:
    """(gridmap, geo, defaults from the mission) for the arguments."""
    from planner.errors import UserError

    if args.mission:
        from planner.mission import load_mission

        m = load_mission(args.mission)
        t = m.truth
        if t is None:
            raise UserError(f"{args.mission}: truth: the mock needs a truth section")
        from sim.sitl.battery import BatterySettings
        from sim.sitl.faults import FaultSettings

        sx = getattr(m, "sitl", None)  # the mission's sitl: section (faults, battery, signing)
        try:
            faults = _mission_settings(getattr(sx, "faults", None), FaultSettings)
            battery = _mission_settings(getattr(sx, "battery", None), BatterySettings)
        except (TypeError, ValueError) as exc:
            raise UserError(f"{args.mission}: sitl: {exc}") from None
        key = None
        setup = True
        if sx is not None and getattr(sx, "signing", False):
            key = sx.signing_key(args.mission)  # a UserError naming the field if it fails
            setup = bool(getattr(sx, "signing_setup", True))
        d = {
            "flavour": t.flavour,
            "instant": t.mode == "instant",
            "speed": m.flight.speed_mps,
            "seed": t.seed,
            "sysid": m.flight.system_id,
            "faults": faults,
            "battery": battery,
            "signing_key": key,
            "signing_setup": setup,
            # the mission's GCS-loss failsafe (the command line overrides it in run())
            "gcs_failsafe": getattr(sx, "gcs_failsafe", None),
            "gcs_timeout_s": float(getattr(sx, "gcs_timeout_s", 5.0)),
        }
        return m.truth_map(), m.geo_frame(), d
    from bridge.geo import GeoFrame
    from sim.textmap import load_map

    gm = load_map(args.map, dynamic=args.dynamic, move_prob=args.move_prob)
    try:
        geo = GeoFrame(
            args.lat, args.lon, args.alt, args.cell_m, gm.width, gm.height, heading_deg=args.heading
        )
    except ValueError as exc:
        raise UserError(f"{args.map}: geo frame: {exc}") from None
    d = {"flavour": "px4", "instant": True, "speed": 5.0, "seed": 0, "sysid": 1}
    return (
        gm,
        geo,
        {
            **d,
            "faults": None,
            "battery": None,
            "signing_key": None,
            "signing_setup": True,
            "gcs_failsafe": None,
            "gcs_timeout_s": 5.0,
        },
    )


def run(args: argparse.Namespace) -> int:
    from planner.errors import UserError
    from sim.sitl import MockAutopilot, parse_address
    from sim.textmap import format_map

    gm, geo, d = _source(args)
    flavour = args.flavour or d["flavour"]
    if args.speed is not None:
        if not args.speed > 0:
            raise UserError(f"--speed: must be > 0 m/s, got {args.speed:g}")
        instant, speed = False, args.speed
    elif args.instant:
        instant, speed = True, d["speed"]
    else:
        instant, speed = d["instant"], d["speed"]
    seed = d["seed"] if args.seed is None else args.seed
    sysid = d["sysid"] if args.sysid is None else args.sysid
    # the command line wins over the mission's sitl.gcs_failsafe / sitl.gcs_timeout_s
    gcs_failsafe = args.gcs_failsafe if args.gcs_failsafe is not None else d["gcs_failsafe"]
    gcs_timeout = args.gcs_timeout if args.gcs_timeout is not None else d["gcs_timeout_s"]
    if not gcs_timeout > 0:
        raise UserError(f"command line: --gcs-timeout: must be > 0 s, got {gcs_timeout:g}")
    try:
        faults = fault_settings(args, d["faults"], seed=seed)
        battery = battery_settings(args, d["battery"])
        key = signing_key(args) or d["signing_key"]  # the command line wins
    except ValueError as exc:
        raise UserError(f"sitl: {exc}") from None
    try:
        for a in [args.bind, *args.out]:
            parse_address(a)
        mock = MockAutopilot(
            gm,
            geo,
            flavour=flavour,
            instant=instant,
            speed_mps=speed,
            seed=seed,
            sysid=sysid,
            telemetry_hz=args.telemetry_hz,
            faults=faults,
            battery=battery,
            signing_key=key,
            signing_setup=d["signing_setup"] and not args.no_signing_setup,
            gcs_failsafe=gcs_failsafe,
            gcs_timeout_s=gcs_timeout,
        )
        port = mock.serve(args.bind, args.out)
    except (ValueError, OSError) as exc:
        raise UserError(f"sitl: {exc}") from None
    ap = mock.autopilot
    if not args.quiet:
        sys.stdout.write(format_map(gm, drone=ap.s))
    how = "instant" if instant else f"{speed:g} m/s"
    print(
        f"planner sitl: {flavour} mock ({how}), system {sysid}, on udp {mock.host}:{port}; "
        f"connect with udpout:{mock.host}:{port} (MAVSDK: udpout://{mock.host}:{port})"
        + (f"; sending to {', '.join(args.out)}" if args.out else ""),
        flush=True,
    )
    extras = []
    if faults is not None:
        extras.append(f"faults {describe_faults(faults)}")
    if battery is not None:
        extras.append(
            f"battery {battery.start_pct:g}% ({battery.capacity_m:g} m, hover "
            f"{battery.hover_s:g} s, failsafe land at {battery.failsafe_pct:g}%)"
        )
    if key is not None:
        extras.append("signing on (key loaded; never printed)")
    if gcs_failsafe is not None:
        extras.append(f"GCS-loss failsafe {gcs_failsafe} after {gcs_timeout:g} s")
    if extras:
        print("planner sitl: " + "; ".join(extras), flush=True)
    t_end = None if args.duration is None else time.monotonic() + args.duration
    try:
        while t_end is None or time.monotonic() < t_end:
            chunk = 5.0 if t_end is None else max(0.0, min(5.0, t_end - time.monotonic()))
            mock.run(duration_s=chunk)
            if not args.quiet and t_end is None:
                c = ap.counters
                x, y = ap.cell()
                print(
                    f"sitl: {ap.mode} {'armed' if ap.armed else 'disarmed'} cell ({x}, {y}) "
                    f"alt {ap.alt:.1f} m; setpoints {c.setpoints_accepted}, moves {c.moves}, "
                    f"bumps {c.bumps}"
                    + (f", battery {ap.battery_pct:.0f}%" if ap.battery is not None else ""),
                    flush=True,
                )
    except KeyboardInterrupt:
        pass
    finally:
        mock.stop()
    c = ap.counters
    print(
        f"planner sitl: stopped; {c.setpoints_accepted} setpoints accepted, {c.moves} moves, "
        f"{c.bumps} bumps, {c.commands} commands",
        flush=True,
    )
    for line in stop_report(mock):
        print("planner sitl: " + line, flush=True)
    return 0


def describe_faults(fs: Any) -> str:
    parts = []
    if fs.loss:
        parts.append(f"loss {fs.loss:g}")
    if fs.latency_ms or fs.jitter_ms:
        parts.append(f"latency {fs.latency_ms:g} +/- {fs.jitter_ms:g} ms")
    if fs.duplicate:
        parts.append(f"duplicate {fs.duplicate:g}")
    if fs.reorder:
        parts.append(f"reorder {fs.reorder:g}")
    for a, b in fs.drops:
        parts.append(f"drop {a:g}+{b:g} s")
    if fs.drop_every_s:
        parts.append(f"drop {fs.drop_len_s:g} s every {fs.drop_every_s:g} s")
    return ", ".join(parts) + f" ({fs.directions}, seed {fs.seed})"


def stop_report(mock: Any) -> list[str]:
    """Fault, signing and battery figures of a stopped mock (empty when none was on)."""
    c = mock.counters
    ap = mock.autopilot
    out = []
    if mock.faults is not None:
        out.append(
            "faults: "
            + ", ".join(
                f"{k} {getattr(c, 'fault_' + d + '_' + k)}/{getattr(c, 'fault_' + e + '_' + k)}"
                for k, d, e in (
                    ("lost", "tx", "rx"),
                    ("dropped", "tx", "rx"),
                    ("duplicated", "tx", "rx"),
                    ("reordered", "tx", "rx"),
                    ("delayed", "tx", "rx"),
                )
            )
            + " (out/in)"
        )
    if ap.signing.active or c.sig_good or c.signing_setups or c.signing_setups_refused:
        out.append(
            f"signing: {c.sig_good} good; rejected {c.sig_unsigned} unsigned, {c.sig_bad} bad "
            f"signature, {c.sig_replay} replayed, {c.sig_stale} stale; "
            f"{c.signing_setups} SETUP_SIGNING accepted, {c.signing_setups_refused} refused"
        )
    if ap.gcs_failsafe is not None:
        out.append(f"GCS-loss failsafes: {c.gcs_failsafes} ({ap.gcs_failsafe})")
    if ap.battery is not None:
        b = ap.battery
        out.append(
            f"battery: {b.pct:.1f}% left after {b.distance_m:.0f} m and {b.air_s:.0f} s in the "
            f"air; {c.battery_failsafes} battery failsafes"
        )
    return out
