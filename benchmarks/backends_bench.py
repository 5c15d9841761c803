"""Both bridge backends on the same 10,000-step mission against the mock (issue 6 figure).

    .venv/bin/python benchmarks/backends_bench.py [--steps N] [--mock process|thread]
        [--backend pymavlink --backend mavsdk] [--repeat N] [--json]

The same loop as ``planner.flight.bench.flight_benchmark`` (learner, safety gate, setpoint,
arrival, senses, decision log, ``.tlog``; PX4 flavour, instant mock): only the mission's
``flight.backend`` differs, so the figures compare the backends and nothing else.
"""

from __future__ import annotations

import argparse
import json
import sys
import tempfile
from pathlib import Path
from typing import Any

import yaml

from planner.flight.bench import ROOT, flight_benchmark, format_benchmark


def backend_benchmark(
    backend: str,
    steps: int = 10_000,
    mock: str = "process",
    mission: str | Path | None = None,
    log: bool = True,
    seed: int = 7,
    learner: str | None = None,
) -> dict[str, Any]:
    """:func:`flight_benchmark` with ``flight.backend`` set to ``backend`` in a copy of the
    mission (quake_a by default; its truth is inline, so the copy can live elsewhere)."""
    src = Path(mission or ROOT / "missions" / "quake_a.yaml")
    data = yaml.safe_load(src.read_text(encoding="utf-8"))
    data.setdefault("flight", {})["backend"] = backend
    if learner is not None:  # e.g. the paper's sarsa_lambda instead of the mission's explorer
        data["learner"] = {"name": learner, "seed": seed}
    with tempfile.TemporaryDirectory(prefix="backend-bench-") as tmp:
        p = Path(tmp) / src.name
        p.write_text(yaml.safe_dump(data, sort_keys=False), encoding="utf-8")
        r = flight_benchmark(steps, mission=p, flavour="px4", mock=mock, log=log, seed=seed)
    r["backend"] = backend
    r["learner"] = learner or (data.get("learner") or {}).get("name")
    return r


def main() -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--steps", type=int, default=10_000)
    p.add_argument("--mock", choices=("process", "thread"), default="process")
    p.add_argument("--backend", action="append", choices=("pymavlink", "mavsdk"))
    p.add_argument("--no-log", action="store_true", help="no decision log or tlog")
    p.add_argument("--learner", help="override the mission's learner (e.g. sarsa_lambda)")
    p.add_argument("--repeat", type=int, default=1)
    p.add_argument("--json", action="store_true")
    a = p.parse_args()
    for _ in range(a.repeat):
        for b in a.backend or ["pymavlink", "mavsdk"]:
            r = backend_benchmark(b, a.steps, mock=a.mock, log=not a.no_log, learner=a.learner)
            head = f"[{b}, learner {r['learner']}] "
            print(json.dumps(r) if a.json else head + format_benchmark(r), flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
