"""Tables 4-5: depth-first against breadth-first search after T = 0..40 pre-training
environments, 10,000-step budget, on the paper's static map (100 obstacles, 3 patients).

Section 4.2.4 calls these environments dynamic, but Table 10 quotes Table 4's T = 40 value as
its *static* result and section 4.3 introduces moving obstacles afterwards: we test on static
maps. Breadth-first legs are ``leg_steps`` (200, the training episode length) long.
"""

from __future__ import annotations

from typing import Any

from planner.experiments.paper_values import SEARCH_TABLES
from planner.experiments.rows import ROWS
from planner.experiments.sizes import Size
from planner.experiments.study import Config, Results, RunData, Study, write_report
from planner.experiments.transfer_study import (
    case_table,
    dstar_table,
    pretrain_figure,
    run_transfer,
    transfer_config,
    transfer_figure,
    transfer_summary,
    write_transfer_csvs,
)

CASES = [
    {"id": "table4", "test": {}, "strategy": "depth"},
    {"id": "table5", "test": {}, "strategy": "breadth"},
]


class StrategyStudy(Study):
    name = "strategy"
    title = "Tables 4-5: depth-first vs breadth-first search after T pre-training environments"
    protocols = ("paper", "mission")  # of the pre-training; the searches are mission-style
    default_rows = ("sr_sarsa_lambda",)

    def configs(self, size: Size, protocol: str, rows: tuple[str, ...]) -> list[Config]:
        return [transfer_config(rid, rid, {}, CASES, size) for rid in rows]

    def run(self, params: dict[str, Any], seed: int, size: Size, protocol: str) -> RunData:
        return run_transfer(params, seed, size, protocol)

    def report(self, res: Results) -> dict[str, Any]:
        write_transfer_csvs(res, res.configs)
        md = [f"# {self.title}\n\n", search_header(res)]
        items = []
        for c in res.configs:
            for ci, case in enumerate(CASES):
                paper = SEARCH_TABLES[case["id"]] if c.params["row"] == "sr_sarsa_lambda" else None
                title = SEARCH_TABLES[case["id"]]["title"]
                md.append(f"\n## {title}: {ROWS[c.params['row']].label}\n\n")
                md.append(case_table(res, c, ci, paper))
                items.append(
                    (c, ci, f"{ROWS[c.params['row']].label}, {case['strategy']}-first", paper)
                )
        md.append(
            "\nTable 5 as published gives 13,560.5 steps at T = 20, more than the 10,000-step "
            "budget; we print it as published.\n"
        )
        figs = [transfer_figure(res, items, "strategy.png", "Tables 4-5")]
        if max(res.configs[0].params["t_values"]) > 0:
            figs.append(pretrain_figure(res, res.configs, "strategy_pretraining.png"))
        md.append("\n## What D* holds\n\n" + dstar_table(res, res.configs))
        write_report(res, md, figs)
        return {"cases": transfer_summary(res, res.configs), "figures": figs}


def search_header(res: Results) -> str:
    s = res.size
    return (
        f"Seeds: {len(res.seeds)}; per seed: lifelong pre-training (protocol `{res.protocol}`, "
        f"{s.n_episodes} episodes x {s.max_steps} steps per environment), then {s.n_test} test "
        f"maps searched with a {s.budget:,}-step budget by a fresh, learning Q-table with the SR "
        f"term from the first T pre-training environments (mission protocol: each patient "
        f"counts once). Breadth-first legs: {s.leg_steps} steps. Steps to the first patient "
        f"count across resets; a search that finds no one counts as the budget. Mean ± 95% CI "
        f"over seeds of the per-seed means over test maps. Raw: `searches.csv`, "
        f"`pretraining.csv`.\n"
    )


STUDY = StrategyStudy()
