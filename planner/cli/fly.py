"""``planner fly``: fly a search mission against the built-in mock or a real autopilot."""

from __future__ import annotations

import argparse
from typing import Any


def add_parser(subparsers: Any) -> argparse.ArgumentParser:
    p = subparsers.add_parser(
        "fly",
        help="fly a search mission (built-in mock by default, --connect URL for a real autopilot)",
        description=(
            "Fly a learned grid search (SR Sarsa(lambda) by default). Without --connect the "
            "built-in grid SITL mock is started in-process on a free loopback UDP port and armed "
            "automatically; with --connect URL a real PX4 or ArduPilot vehicle is flown, and "
            "arming it needs --arm. Logs go to flights/<timestamp>/ (or --log-dir)."
        ),
    )
    p.add_argument("--mission", required=True, metavar="FILE", help="mission YAML file")
    p.add_argument(
        "--connect",
        metavar="URL",
        help="autopilot MAVLink endpoint as pymavlink takes it (udpin:0.0.0.0:14550, "
        "udpout:HOST:PORT, tcp:HOST:PORT, /dev/ttyACM0,57600); default: the built-in mock",
    )
    p.add_argument(
        "--autopilot",
        choices=("px4", "ardupilot"),
        help="override the flavour recognised from the vehicle's heartbeat",
    )
    p.add_argument(
        "--arm", action="store_true", help="allow arming a real vehicle (the mock is always armed)"
    )
    p.add_argument("--flavour", choices=("px4", "ardupilot"), help="the mock's flavour")
    p.add_argument(
        "--mock-mode",
        choices=("instant", "speed"),
        help="the mock moves instantly (tests) or at flight.speed_mps in real time (to watch)",
    )
    p.add_argument(
        "--log-dir", metavar="DIR", help="where to write the logs (default flights/<ts>)"
    )
    p.add_argument("--seed", type=int, metavar="N", help="override learner.seed")
    p.add_argument("--steps", type=int, metavar="N", help="override search.step_budget")
    p.add_argument(
        "--kb", metavar="FILE", help="knowledge base file (overrides knowledge_base.path)"
    )
    p.add_argument("--no-kb", action="store_true", help="fly without a knowledge base")
    p.add_argument(
        "--heartbeat-timeout",
        type=float,
        default=10.0,
        metavar="S",
        help="how long to wait for the vehicle's first heartbeat (default 10 s)",
    )
    p.add_argument(
        "--backend",
        choices=("pymavlink", "mavsdk"),
        help="bridge backend (default: the mission's flight.backend, pymavlink); mavsdk flies "
        "PX4 through MAVSDK's Action/Offboard/Telemetry plugins (docs/BACKENDS.md)",
    )
    p.add_argument("--quiet", action="store_true", help="no live progress line")
    return p


def run(args: argparse.Namespace) -> int:
    from planner.errors import user_error
    from planner.mission import load_mission

    mission = load_mission(args.mission)  # validate before anything connects
    if not args.heartbeat_timeout > 0:
        raise user_error(
            "command line", "--heartbeat-timeout", f"must be > 0, got {args.heartbeat_timeout:g}"
        )
    from planner.flight.loop import FlyOptions, fly

    opts = FlyOptions(
        connect=args.connect,
        autopilot=args.autopilot,
        arm=args.arm,
        flavour=args.flavour,
        mock_mode=args.mock_mode,
        log_dir=args.log_dir,
        seed=args.seed,
        steps=args.steps,
        kb=args.kb,
        no_kb=args.no_kb,
        quiet=args.quiet,
        heartbeat_timeout_s=args.heartbeat_timeout,
        backend=args.backend,
    )
    result = fly(mission, opts)
    return 0 if result.ok else 1
