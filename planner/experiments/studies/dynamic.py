"""Tables 6-9 and Figure 10: moving obstacles (50 of them, the paper's setting).

- Tables 6-9: SR Sarsa(λ) pre-trained on T = 0..40 dynamic or static maps (50 obstacles), then
  searching dynamic or static test maps. Tables 6-7 do not name a strategy; their numbers sit
  with the depth-first ones, so we search depth-first. Tables 8-9: depth- and breadth-first.
- Figure 10: the four SR learners over 40 lifelong dynamic environments.

Obstacle motion follows :mod:`sim.generator` (each obstacle moves with probability 0.1 per step).
"""

from __future__ import annotations

from typing import Any

from planner.experiments.lifelong_study import (
    Group,
    learner_table,
    lifelong_configs,
    lifelong_figures,
    run_lifelong,
    summarise,
    write_lifelong_csvs,
)
from planner.experiments.paper_values import SEARCH_TABLES, TEXT_VALUES
from planner.experiments.rows import PAPER_SR_ROWS, ROWS
from planner.experiments.sizes import Size
from planner.experiments.studies.strategy import search_header
from planner.experiments.study import Config, Results, RunData, Study, write_report
from planner.experiments.transfer_study import (
    case_table,
    dstar_table,
    run_transfer,
    transfer_config,
    transfer_figure,
    transfer_summary,
    write_transfer_csvs,
)

DYN = {"dynamic": True, "n_obstacles": 50}
STATIC = {"dynamic": False, "n_obstacles": 50}
# pre-training distribution -> the test cases that use it
PAIRINGS = {
    "pre-dynamic": (
        DYN,
        [
            {"id": "table6", "test": DYN, "strategy": "depth"},
            {"id": "table7", "test": STATIC, "strategy": "depth"},
        ],
    ),
    "pre-static": (
        STATIC,
        [
            {"id": "table8", "test": DYN, "strategy": "depth"},
            {"id": "table9", "test": DYN, "strategy": "breadth"},
        ],
    ),
}
FIG10 = [Group("dyn50", "20x20, 50 moving obstacles, 3 patients", DYN)]


class DynamicStudy(Study):
    name = "dynamic"
    title = "Tables 6-9 and Figure 10: dynamic obstacles"
    default_rows = PAPER_SR_ROWS  # Figure 10; Tables 6-9 use SR Sarsa(λ) plus any extra row

    def configs(self, size: Size, protocol: str, rows: tuple[str, ...]) -> list[Config]:
        trows = ("sr_sarsa_lambda",) + tuple(r for r in rows if r not in PAPER_SR_ROWS)
        out = [
            transfer_config(f"{pid}.{rid}", rid, train, cases, size)
            for pid, (train, cases) in PAIRINGS.items()
            for rid in trows
        ]
        return out + lifelong_configs(FIG10, rows, size, prefix="fig10.")

    def run(self, params: dict[str, Any], seed: int, size: Size, protocol: str) -> RunData:
        if params["kind"] == "transfer":
            return run_transfer(params, seed, size, protocol)
        return run_lifelong(params, seed, size, protocol)

    def report(self, res: Results) -> dict[str, Any]:
        tcfg = [c for c in res.configs if c.params["kind"] == "transfer"]
        lcfg = [c for c in res.configs if c.params["kind"] == "lifelong"]
        write_transfer_csvs(res, tcfg)
        write_lifelong_csvs(res, lcfg)
        md = [f"# {self.title}\n\n", search_header(res)]
        items = []
        for c in tcfg:
            label = ROWS[c.params["row"]].label
            for ci, case in enumerate(c.params["cases"]):
                pub = SEARCH_TABLES[case["id"]]
                paper = pub if c.params["row"] == "sr_sarsa_lambda" else None
                md.append(f"\n## {pub['title']}: {label}\n\n")
                md.append(case_table(res, c, ci, paper))
                items.append((c, ci, f"{pub['title'].split('.')[0]}: {label}", paper))
        md.append("\n## Figure 10: SR learners over 40 dynamic environments\n\n")
        md.append(
            learner_table(
                res,
                lcfg,
                lambda rid: {"sr_sarsa_lambda": "below SR Dyna-Q and SR-LLRL"}.get(rid, "—"),
            )
        )
        md.append(f"\nPublished (no numbers): {TEXT_VALUES['dynamic']}\n")
        figs = [transfer_figure(res, items, "dynamic_tables.png", "Tables 6-9")]
        ids = {rid: f"fig10.dyn50.{rid}" for rid in (c.params["row"] for c in lcfg)}
        for key in ("env_return", "shaped_return"):
            figs += lifelong_figures(
                res,
                FIG10,
                tuple(ids),
                "dynamic_fig10",
                "Figure 10",
                lambda g, rid: ids[rid],
                key=key,
            )
        md.append("\n## What D* holds\n\n" + dstar_table(res, tcfg))
        write_report(res, md, figs)
        return {
            "cases": transfer_summary(res, tcfg),
            "fig10": summarise(res, lcfg),
            "figures": figs,
        }


STUDY = DynamicStudy()
