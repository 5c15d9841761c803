"""``planner bench``: learner speed (env-steps/s, environment included) on the paper's grid and
large grids, peak memory and cold-start time; ``--json`` for machines, ``--quick`` for a short
run. What is measured is documented in :mod:`planner.bench`."""

from __future__ import annotations

import argparse
import json
import sys
from typing import Any


def _grid(text: str) -> tuple[int, int]:
    try:
        w, h = (int(v) for v in text.lower().split("x"))
    except ValueError:
        raise argparse.ArgumentTypeError(f"grid must look like 20x20, got {text!r}") from None
    if w < 4 or h < 4:
        raise argparse.ArgumentTypeError(f"grid must be at least 4x4, got {text!r}")
    return w, h


def add_parser(subparsers: Any) -> argparse.ArgumentParser:
    p = subparsers.add_parser(
        "bench",
        help="measure learner speed (env-steps/s) on the paper's grid and large grids",
        description=(
            "Env-steps per second of each learner in the compiled loop (environment included, "
            "one core), with and without the SR term, on 20x20, 200x200 and 1000x1000 grids; "
            "peak resident memory of each measurement (each runs in its own process) and the "
            "cold-start time (first run with an empty JIT cache)."
        ),
    )
    p.add_argument("--json", action="store_true", help="print the results as JSON")
    p.add_argument("--quick", action="store_true", help="short run: 20x20 and 200x200, 1M steps")
    p.add_argument("--grids", type=_grid, nargs="+", metavar="WxH", help="grids to measure")
    p.add_argument("--learners", nargs="+", metavar="NAME",
                   choices=("sarsa_lambda", "q_learning", "dyna_q", "nstep_sarsa"),
                   help="learners to measure (default all)")  # fmt: skip
    p.add_argument("--steps", type=int, metavar="N", help="env-steps per measurement")
    p.add_argument("--no-cold", action="store_true", help="skip the cold-start measurement")
    p.add_argument("--flight", type=int, nargs="?", const=10_000, metavar="STEPS",
                   help="also measure the flight loop against the mock (default 10000 steps; "
                   "planner.flight.bench)")  # fmt: skip
    return p


def format_table(result: dict[str, Any]) -> str:
    from planner.learners import PAPER_NAMES

    lines = [
        f"{'learner':<24} {'grid':>10} {'M env-steps/s':>14} {'per CPU-s':>10} {'peak MB':>8} "
        f"{'state MB':>9}"
    ]
    for r in result["rows"]:
        name = PAPER_NAMES[r["learner"]][1 if r["sr"] else 0]
        if r["stress"]:
            name += " stress"
        lines.append(
            f"{name:<24} {r['grid']:>10} {r['steps_per_s'] / 1e6:>14.2f} "
            f"{r.get('steps_per_cpu_s', float('nan')) / 1e6:>10.2f} "
            f"{r['peak_rss_mb']:>8.0f} {r['learner_state_mb']:>9.1f}"
        )
    cold = result.get("cold_start")
    if cold:
        lines.append(
            f"cold start (empty JIT cache): {cold['total_s']:.1f} s wall, "
            f"{cold.get('cpu_s', float('nan')):.1f} s CPU (import {cold['import_s']:.1f} s)"
        )
    lines.append("stress: q_init = 1, non-zero TD error nearly every step (trace list walked)")
    return "\n".join(lines)


def run(args: argparse.Namespace) -> int:
    from planner.bench import BENCH_LEARNERS, default_cases, run_bench

    learners = tuple(args.learners) if args.learners else BENCH_LEARNERS
    grids = tuple(args.grids) if args.grids else None
    cases = default_cases(quick=args.quick, grids=grids, learners=learners, steps=args.steps)

    def progress(i: int, n: int, row: dict[str, Any]) -> None:
        if not args.json:
            sys.stderr.write(f"\r  measured {i + 1}/{n}" + ("\n" if i + 1 == n else ""))
            sys.stderr.flush()

    result = run_bench(cases, cold=not args.no_cold, progress=progress)
    flight_text = None
    if args.flight:
        from planner.flight.bench import flight_benchmark, format_benchmark

        result["flight"] = flight_benchmark(args.flight)
        flight_text = format_benchmark(result["flight"])
    if not args.json:
        sys.stdout.write(format_table(result) + "\n")
        if flight_text:
            sys.stdout.write(flight_text + "\n")
    else:
        sys.stdout.write(json.dumps(result, indent=2) + "\n")
    return 0
