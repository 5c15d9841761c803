"""Speed of the classical searchers on the paper's distribution (excluded by default:
``pytest -m benchmark tests/test_baselines_bench.py -s``)."""

from __future__ import annotations

import pytest

from planner.baselines.table import classical_table, format_table, paper_maps


@pytest.mark.benchmark
@pytest.mark.parametrize("dynamic", [False, True])
def test_classical_table_speed(dynamic: bool) -> None:
    classical_table(n_maps=2, budget=200)  # load the compiled code first
    t = classical_table(maps=paper_maps(200, 0, dynamic), seed=0, dynamic=dynamic)
    print()
    print(format_table(t))
    for name, r in t["searchers"].items():
        # 10,000-step searches included: every searcher above 20 maps/s even on a loaded box.
        assert r["maps_per_s"] > 20, name
