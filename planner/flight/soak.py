"""Soak run of the flight loop under link faults (issue 5 figures; a script, not a unit test).

``python -m planner.flight.soak --steps 10000 --loss 0.2 --latency-ms 50 --jitter-ms 30
--duplicate 0.05 --drops 60:5,180:5,300:5`` flies the 8 x 6 test map (or ``--mission FILE``)
against the built-in mock with those faults (the mission's ``sitl.faults``) and checks the
decision log against the truth map:

- steps counted twice or missing (the step numbers must be 1..N, each once);
- wrong cells: a step whose outcome contradicts the (static) truth: it moved into an obstacle,
  ended somewhere other than its target, or bumped although the target was free (a "no
  progress" bump under loss: the learner then believes a free cell is blocked);
- finds: every patient detected once, at its true cell;
- resends, link losses, failsafe actions, time without link (the summary's ``link`` section).
"""

from __future__ import annotations

import argparse
import io
import json
import sys
import tempfile
import time
from pathlib import Path
from typing import Any

# The 8 x 6 test map, as a mission's ``truth.picture`` block: the soak's and the flight tests'
# (tests/helpers.py), so they fly the same area.
TEST_PICTURE = "......P.\n.##.###.\n...P....\n.#.###.#\nS.......\nSS...#..\n"
TEST_PICTURE_YAML = "  picture: |\n" + "".join(f"    {row}\n" for row in TEST_PICTURE.splitlines())

MISSION = (
    """\
name: soak
area: {{origin: {{lat: 36.2025, lon: 36.1606, alt_m: 90}}, cell_m: 10, width: 8, height: 6}}
flight: {{altitude_m: 15}}
truth:
"""
    + TEST_PICTURE_YAML
    + """\
learner: {{name: {learner}, seed: 3, epsilon: 0.2}}
search: {{step_budget: {steps}, expected_patients: 9}}
safety: {{max_alt_m: 60, link_timeout_s: 2.0, link_loss_action: hold}}
sitl: {{faults: {faults}}}
"""
)


def check(log_dir: Path, truth: Any) -> dict[str, Any]:
    """Steps twice/missing, wrong cells and finds of a flight log against a static truth."""
    from planner.flight.decision_log import read_decision_log

    recs = list(read_decision_log(log_dir / "decisions.jsonl"))
    steps = [r for r in recs if r["type"] == "step"]
    nums = [r["step"] for r in steps]
    twice = len(nums) - len(set(nums))
    missing = len(set(range(1, max(nums, default=0) + 1)) - set(nums))
    w, h = truth.width, truth.height
    obst = truth.obstacles
    patient_cells = {int(c): i for i, c in enumerate(truth.patients)}
    wrong = no_progress = 0
    finds_ok = finds_bad = 0
    for r in steps:
        tx, ty = r["target"]
        o = r["outcome"]
        free = 0 <= tx < w and 0 <= ty < h and not obst[ty * w + tx]
        if o["moved"]:
            if list(o["cell"]) != [tx, ty] or not free:
                wrong += 1
        elif free and o.get("sent", True):
            no_progress += 1  # bumped into a free cell
        for p in r["found"]:
            x, y = o["cell"]
            if patient_cells.get(y * w + x) == p:
                finds_ok += 1
            else:
                finds_bad += 1
    return {
        "steps": len(steps),
        "steps_twice": twice,
        "steps_missing": missing,
        "wrong_cells": wrong,
        "bumps_into_free_cells": no_progress,
        "finds": finds_ok,
        "finds_at_wrong_cell": finds_bad,
        "link_lost_records": sum(r["type"] == "link_lost" for r in recs),
    }


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--steps", type=int, default=10_000)
    ap.add_argument("--loss", type=float, default=0.2)
    ap.add_argument("--latency-ms", type=float, default=50.0)
    ap.add_argument("--jitter-ms", type=float, default=30.0)
    ap.add_argument("--duplicate", type=float, default=0.05)
    ap.add_argument("--drops", default="60:5,180:5,300:5", help="START:SECONDS,... of the mock")
    ap.add_argument("--learner", default="sarsa_lambda")
    ap.add_argument("--log-dir", default=None)
    a = ap.parse_args(argv)
    from planner.flight.loop import FlyOptions, fly
    from planner.mission import parse_mission

    drops = [[float(x) for x in d.split(":")] for d in a.drops.split(",") if d]
    faults = json.dumps(
        {
            "loss": a.loss,
            "latency_ms": a.latency_ms,
            "jitter_ms": a.jitter_ms,
            "duplicate": a.duplicate,
            "drops": drops,
            "seed": 1,
        }
    )
    text = MISSION.format(learner=a.learner, steps=a.steps, faults=faults)
    mission = parse_mission(text, source="soak.yaml")
    log_dir = Path(a.log_dir or tempfile.mkdtemp(prefix="soak-")) / "flight"
    t0 = time.monotonic()
    res = fly(
        mission, FlyOptions(log_dir=str(log_dir), quiet=True, no_kb=True, stream=io.StringIO())
    )
    out = {
        "faults": json.loads(faults),
        "wall_s": round(time.monotonic() - t0, 1),
        "end_reason": res.summary["end_reason"],
        "patients_found": res.summary["patients_found"],
        **check(log_dir, mission.truth_map()),
        "link": res.summary["link"],
        "log_dir": str(log_dir),
    }
    json.dump(out, sys.stdout, indent=1)
    sys.stdout.write("\n")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
