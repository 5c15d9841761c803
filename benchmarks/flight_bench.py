"""Flight-loop speed figure: a 10,000-step search against the mock over UDP, instant mode.

    .venv/bin/python benchmarks/flight_bench.py [--steps N] [--flavour px4|ardupilot]
        [--mock process|thread] [--no-log] [--json]

Targets (issue 4): >= 2,000 cell-steps/s, setpoint-to-arrival p99 < 5 ms on loopback.
"""

from __future__ import annotations

import argparse
import json
import sys

from planner.flight.bench import flight_benchmark, format_benchmark


def main() -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--steps", type=int, default=10_000)
    p.add_argument("--flavour", choices=("px4", "ardupilot"), default="px4")
    p.add_argument("--mock", choices=("process", "thread"), default="process")
    p.add_argument("--no-log", action="store_true", help="no decision log or tlog")
    p.add_argument("--repeat", type=int, default=1)
    p.add_argument("--json", action="store_true")
    a = p.parse_args()
    for _ in range(a.repeat):
        r = flight_benchmark(a.steps, flavour=a.flavour, mock=a.mock, log=not a.no_log)
        print(json.dumps(r) if a.json else format_benchmark(r))
    return 0


if __name__ == "__main__":
    sys.exit(main())
