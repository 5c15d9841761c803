"""``planner replay LOG``: summary and PNG map of a recorded flight; ``--to URL`` re-streams its
telemetry to a ground station; ``--verify`` re-runs the planner on the recorded observations."""

from __future__ import annotations

import argparse
import sys
from pathlib import Path
from typing import Any


def add_parser(subparsers: Any) -> argparse.ArgumentParser:
    p = subparsers.add_parser(
        "replay",
        help="summarise, re-stream or verify a recorded flight",
        description=(
            "Summarise a flight from its log directory (or a bare .tlog) and draw its map as a "
            "PNG. --to re-sends the vehicle's recorded telemetry to a ground station at the "
            "recorded pace times --speed; --verify re-runs the planner (same learner, seed, "
            "settings and knowledge base) on the recorded observations and says 'identical' or "
            "names the first step whose decision differs (exit code 1)."
        ),
    )
    p.add_argument("log", metavar="LOG_DIR_OR_TLOG", help="a flight log directory or a .tlog")
    p.add_argument(
        "--png", metavar="FILE", help="where to write the map (default LOG_DIR/flight.png)"
    )
    p.add_argument("--no-png", action="store_true", help="do not draw the map")
    p.add_argument(
        "--to",
        metavar="URL",
        help="re-stream the vehicle's messages here: udpout:HOST:PORT (a bare HOST:PORT means "
        "the same), tcp:HOST:PORT, ...; e.g. a ground station on udpout:127.0.0.1:14550",
    )
    p.add_argument(
        "--speed",
        type=float,
        default=1.0,
        metavar="X",
        help="pace of --to: recorded pace times X (2 = twice as fast, 0 = as fast as possible)",
    )
    p.add_argument("--verify", action="store_true", help="re-run the planner and compare")
    p.add_argument("--json", action="store_true", help="print the summary as JSON")
    return p


def run(args: argparse.Namespace) -> int:
    import json

    from planner.flight.replay import (
        format_report,
        load_flight,
        render_png,
        restream,
        summarize,
        verify,
    )

    out = sys.stdout
    fl = load_flight(args.log)
    summary = summarize(fl)
    if args.json:
        out.write(json.dumps(summary, indent=2, default=str) + "\n")
    else:
        out.write(format_report(summary) + "\n")
    if not args.no_png:
        png = Path(args.png) if args.png else fl.path / "flight.png"
        render_png(fl, png)
        out.write(f"map: {png}\n")
    rc = 0
    if args.verify:
        res = verify(fl)
        out.write(f"verify: {res.message()}\n")
        rc = 0 if res.identical else 1
    if args.to:
        if fl.tlog is None:
            from planner.errors import user_error

            raise user_error(str(fl.path), "--to", "this log has no .tlog to re-stream")
        restream(fl.tlog, args.to, args.speed, stream=out)
    out.flush()
    return rc
