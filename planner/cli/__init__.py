"""The ``planner`` command. Each subcommand lives in its own module of this package and exposes
``add_parser(subparsers)`` and ``run(args) -> int``; modules are imported lazily so that
``planner --help`` stays fast and a broken optional part cannot break the others."""

from __future__ import annotations

import argparse
import importlib
import sys

# subcommand name -> (module, one-line help)
COMMANDS: dict[str, tuple[str, str]] = {
    "fly": (
        "planner.cli.fly",
        "fly a search mission (built-in mock by default, --connect URL for a real autopilot)",
    ),
    "sitl": ("planner.cli.sitl", "run the grid SITL mock autopilot on its own"),
    "replay": ("planner.cli.replay", "summarise, re-stream or verify a recorded flight"),
    "pretrain": (
        "planner.cli.pretrain",
        "build a lifelong knowledge base on generated environments",
    ),
    "experiment": ("planner.cli.experiment", "reproduce the paper's studies"),
    "bench": ("planner.cli.bench", "measure learner and flight-loop speed"),
}


def _build_parser(argv: list[str]) -> tuple[argparse.ArgumentParser, dict[str, object]]:
    from planner import __version__

    parser = argparse.ArgumentParser(
        prog="planner", description="Learned drone search over collapsed areas (SR Sarsa(lambda))."
    )
    parser.add_argument("--version", action="version", version=f"quake-planner {__version__}")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND")
    modules: dict[str, object] = {}
    wanted = next((a for a in argv if not a.startswith("-")), None)
    for name, (modname, help_) in COMMANDS.items():
        # Import only the module that will run (or all for --help listings).
        if wanted is not None and wanted != name:
            sub.add_parser(name, help=help_, add_help=False)
            continue
        try:
            mod = importlib.import_module(modname)
        except ModuleNotFoundError as exc:
            if exc.name != modname:
                raise
            sub.add_parser(name, help=help_ + " (not available in this build)")
            continue
        p = mod.add_parser(sub)  # type: ignore[attr-defined]
        p.set_defaults(_run=mod.run)  # type: ignore[attr-defined]
        modules[name] = mod
    return parser, modules


def main(argv: list[str] | None = None) -> int:
    from bridge.errors import BridgeError
    from planner.errors import UserError
    from sim.errors import MapError

    argv = list(sys.argv[1:] if argv is None else argv)
    parser, _ = _build_parser(argv)
    args = parser.parse_args(argv)
    run = getattr(args, "_run", None)
    if run is None:
        parser.print_help()
        return 2
    try:
        return int(run(args) or 0)
    except (UserError, BridgeError, MapError) as exc:
        print(f"planner: error: {exc}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print("planner: interrupted", file=sys.stderr)
        return 130


if __name__ == "__main__":
    sys.exit(main())
