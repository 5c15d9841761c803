"""Confidence intervals and the published values the reports print."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest

from planner.experiments import paper_values as pv
from planner.experiments.stats import mean_ci, t975

PAPER = (
    Path(__file__).resolve().parents[2] / "shared" / "paper" / "xu2025_sr_sarsa_lambda_drones.txt"
)


def test_t_quantiles() -> None:
    assert t975(1) == 12.706 and t975(9) == 2.262 and t975(30) == 2.042
    assert t975(40) == pytest.approx(2.021, abs=1e-3)
    assert t975(120) == pytest.approx(1.980, abs=1e-3)
    assert t975(10**6) == pytest.approx(1.95996, abs=1e-4)


def test_mean_ci() -> None:
    iv = mean_ci([1.0, 2.0, 3.0, 4.0])
    assert iv.mean == 2.5 and iv.n == 4
    assert iv.half == pytest.approx(3.182 * np.std([1, 2, 3, 4], ddof=1) / 2)
    one = mean_ci([5.0])
    assert one.mean == 5.0 and math.isnan(one.half) and one.fmt() == "5.00"
    assert mean_ci([]).fmt() == "n/a"
    assert mean_ci([1.0, float("nan"), 3.0]).n == 2


def _matches(line: str, values: list[float], pos: int = 0) -> bool:
    """The paper's text runs table cells together ("1007.563.24..."): each value, in one of
    the ways the paper prints numbers, must follow the previous one exactly (with
    backtracking: "1.00.93" is 1.0 then 0.93)."""
    if not values:
        return pos == len(line)
    v = values[0]
    cands = {f"{v:.2f}", f"{v:.1f}", f"{v:,.1f}", f"{v:,.0f}", f"{v:g}"}
    return any(line.startswith(c, pos) and _matches(line, values[1:], pos + len(c)) for c in cands)


def test_matcher_rejects_a_wrong_value() -> None:
    assert _matches("1007.563.241.321.39", [100, 7.56, 3.24, 1.32, 1.39])
    assert not _matches("1007.563.241.321.39", [100, 7.56, 3.24, 1.32, 1.38])
    assert _matches("0.970.970.971.00.93", [0.97, 0.97, 0.97, 1.0, 0.93])


@pytest.mark.skipif(not PAPER.exists(), reason="paper text not beside the checkout")
def test_published_values_match_the_paper_text() -> None:
    lines = PAPER.read_text().splitlines()
    cols = ("sr_sarsa_lambda", "sr_dyna_q", "sr_ms_sarsa", "sr_llrl")
    for table in (pv.TABLE2_OBSTACLES, pv.TABLE3_PATIENTS):
        for key, row in table.items():
            assert any(_matches(ln, [key] + [row[c] for c in cols]) for ln in lines), key
    for tid, t in pv.SEARCH_TABLES.items():
        i = next(k for k, ln in enumerate(lines) if ln.startswith(f"Table {tid[5:]}."))
        block = lines[i : i + 12]
        assert any(_matches(ln, list(t["first"])) for ln in block), tid
        assert any(_matches(ln, list(t["found"])) for ln in block), tid
    for env, algos in pv.TABLE10_CLASSICAL.items():
        firsts = [algos[a]["first"] for a in ("rrt", "apf", "sr_sarsa_lambda")]
        assert any(_matches(ln, firsts) for ln in lines), env
