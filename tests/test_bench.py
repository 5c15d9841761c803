"""``planner bench`` (a tiny run: the figures themselves are in the report, not asserted)."""

from __future__ import annotations

import json

from planner.bench import BenchCase, default_cases
from planner.cli import main


def test_bench_json_tiny(capsys) -> None:
    rc = main(["bench", "--grids", "8x8", "--learners", "q_learning", "--steps", "20000",
               "--no-cold", "--json"])  # fmt: skip
    assert rc == 0
    out = json.loads(capsys.readouterr().out)
    rows = out["rows"]
    assert [(r["learner"], r["grid"], r["sr"]) for r in rows] == [
        ("q_learning", "8x8", False),
        ("q_learning", "8x8", True),
    ]
    for r in rows:
        assert r["steps"] >= 20000 - 200 and r["steps_per_s"] > 0 and r["peak_rss_mb"] > 0


def test_default_plan() -> None:
    cases = default_cases()
    grids = {c.grid for c in cases}
    assert grids == {"20x20", "200x200", "1000x1000"}
    assert BenchCase("sarsa_lambda", 1000, 1000, True, 5_000_000) in cases
    assert any(c.stress and c.grid == "1000x1000" for c in cases)
    assert all(c.steps == 1_000_000 for c in cases if c.learner == "dyna_q")  # real steps
