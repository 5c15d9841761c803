"""``planner fly``: fly a search mission against the built-in mock or a real autopilot."""

from __future__ import annotations

import argparse
from typing import Any


def add_parser(subparsers: Any) -> argparse.ArgumentParser:
    p = subparsers.add_parser(
        "fly",
        help="fly a search mission (built-in mock by default, --connect URL for a real autopilot)",
        description=(
            "Fly a learned grid search (the explorer learner by default). Without --connect the "
            "built-in grid SITL mock is started in-process on a free loopback UDP port and armed "
            "automatically; with --connect URL a real PX4 or ArduPilot vehicle is flown, and "
            "arming it needs --arm. Logs go to flights/<timestamp>/ (or --log-dir)."
        ),
    )
    p.add_argument("--mission", metavar="FILE", help="mission YAML file (not with --resume)")
    p.add_argument(
        "--resume",
        metavar="LOG_DIR",
        help="continue the flight logged in LOG_DIR after its planner died (kill -9, crash): "
        "its checkpoint + decision log, the same still-flying vehicle (the URL in "
        "settings.json, or --connect); logs are appended to",
    )
    p.add_argument(
        "--learner",
        choices=("explorer", "sarsa_lambda", "q_learning", "dyna_q", "nstep_sarsa"),
        help="override learner.name (default explorer; sarsa_lambda is the paper's SR Sarsa)",
    )
    p.add_argument(
        "--checkpoint-every",
        type=float,
        default=0.5,
        metavar="S",
        help="write the flight state at most every S seconds and after every find "
        "(default 0.5; 0 = after every step); a resume also re-applies the logged steps",
    )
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
    g = p.add_argument_group(
        "MAVLink 2 signing with a real vehicle (key never on the command line)"
    )
    g.add_argument(
        "--signing-key-file",
        metavar="FILE",
        help="with --connect: key file (64 hex digits, 32 raw bytes, or a passphrase: key = "
        "sha256 of it, as MAVProxy does); the built-in mock uses the mission's sitl.signing",
    )
    g.add_argument(
        "--signing-key-env",
        metavar="NAME",
        nargs="?",
        const="QUAKE_SIGNING_KEY",
        help="with --connect: take the key from environment variable NAME "
        "(default QUAKE_SIGNING_KEY)",
    )
    p.add_argument("--quiet", action="store_true", help="no live progress line")
    return p


def run(args: argparse.Namespace) -> int:
    from planner.errors import user_error
    from planner.mission import load_mission

    if args.resume is None and args.mission is None:
        raise user_error("command line", "--mission", "is required (or --resume LOG_DIR)")
    if args.resume is not None:
        clash = [
            f
            for f, v in (
                ("--mission", args.mission),
                ("--flavour", args.flavour),
                ("--mock-mode", args.mock_mode),
                ("--log-dir", args.log_dir),
                ("--seed", args.seed),
                ("--steps", args.steps),
                ("--kb", args.kb),
                ("--learner", args.learner),
            )
            if v is not None
        ] + (["--no-kb"] if args.no_kb else [])
        if clash:
            raise user_error(
                "command line",
                clash[0],
                "cannot be changed on --resume (the flight goes on as it started)",
            )
    signing = args.signing_key_file is not None or args.signing_key_env is not None
    if signing and args.connect is None and args.resume is None:
        raise user_error(
            "command line",
            "--signing-key-file" if args.signing_key_file is not None else "--signing-key-env",
            "is for a real vehicle (--connect URL); the built-in mock is keyed by the "
            "mission's sitl.signing",
        )
    if not args.checkpoint_every >= 0:
        raise user_error(
            "command line", "--checkpoint-every", f"must be >= 0, got {args.checkpoint_every:g}"
        )
    # validate before anything connects
    mission = load_mission(args.mission) if args.resume is None else None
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
        learner=args.learner,
        resume=args.resume,
        checkpoint_every_s=args.checkpoint_every,
        signing_key_file=args.signing_key_file,
        signing_key_env=args.signing_key_env,
    )
    if mission is None:
        from planner.flight.loop import resume

        result = resume(opts)
    else:
        result = fly(mission, opts)
    return 0 if result.ok else 1
