"""``planner sitl``: run the grid SITL mock autopilot on its own.

The mock binds a local UDP port (default 127.0.0.1:14560) and answers whoever talks to it, like
ArduPilot SITL's ``udpin``: connect with ``udpout:127.0.0.1:14560`` (pymavlink, MAVProxy
``--master``, ``planner fly --connect``) or ``udpout://127.0.0.1:14560`` (MAVSDK). ``--out
udpout:127.0.0.1:14550`` also sends to a ground station that listens there (QGroundControl,
``mavproxy.py --master udpin:127.0.0.1:14550``).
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
    return p


def _source(args: argparse.Namespace) -> tuple[Any, Any, dict[str, Any]]:
    """(gridmap, geo, defaults from the mission) for the arguments."""
    from planner.errors import UserError

    if args.mission:
        from planner.mission import load_mission

        m = load_mission(args.mission)
        t = m.truth
        if t is None:
            raise UserError(f"{args.mission}: truth: the mock needs a truth section")
        d = {
            "flavour": t.flavour,
            "instant": t.mode == "instant",
            "speed": m.flight.speed_mps,
            "seed": t.seed,
            "sysid": m.flight.system_id,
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
    return gm, geo, {"flavour": "px4", "instant": True, "speed": 5.0, "seed": 0, "sysid": 1}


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
                    f"bumps {c.bumps}",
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
    return 0
