"""Table 10: the learners against classical searchers of an unknown map, static and dynamic.

Every searcher and learner meets the same test maps (environment ``TEST_MAP_BASE + j`` of the
seed), from the same start cell (the one the learner's world stream draws), with the same budget
(10,000 steps), scored alike: steps to the first patient, patients found, steps to find all.
Static: the paper's map (100 obstacles). Dynamic: 50 moving obstacles; as in the paper (its
Table 10 quotes Table 8), the learner is pre-trained on static maps with 50 obstacles.
SR Sarsa(λ) appears after 0 and after max(T) (40) pre-training environments, depth-first.
The searchers come from :mod:`planner.baselines` (RRT, APF as Appendix A, frontier, lawnmower,
random walk, and the oracle that knows the map: the lower bound).
"""

from __future__ import annotations

from typing import Any

import numpy as np

from planner.experiments import engine
from planner.experiments.engine import TEST_MAP_BASE
from planner.experiments.figures import grouped_bars
from planner.experiments.paper_values import TABLE10_CLASSICAL
from planner.experiments.rows import ROWS
from planner.experiments.sizes import Size
from planner.experiments.stats import Interval, mean_ci
from planner.experiments.study import Config, Results, RunData, Study, write_report
from planner.experiments.tables import fmt_num, md_table, write_csv
from planner.experiments.transfer_study import (
    run_transfer,
    seed_first,
    seed_found,
    transfer_config,
    write_transfer_csvs,
)

ENVS = {"static": ({}, {}), "dynamic": ({"n_obstacles": 50}, {"dynamic": True, "n_obstacles": 50})}
SEARCHERS = ("rrt", "apf", "frontier", "lawnmower", "random_walk", "oracle")
LABELS = {
    "rrt": "RRT",
    "apf": "APF",
    "frontier": "Frontier",
    "lawnmower": "Lawnmower",
    "random_walk": "Random walk",
    "oracle": "Oracle (knows the map)",
}
CLASSICAL_COLUMNS = (
    "env",
    "searcher",
    "seed",
    "test_map",
    "steps_to_first",
    "first_or_budget",
    "found",
    "n_patients",
    "steps_to_all",
    "bumps",
)


def run_searcher(params: dict[str, Any], seed: int, size: Size) -> RunData:
    from planner.baselines import make_searcher, run_search

    dist = engine.distribution(params["test"])
    cols: dict[str, list[int]] = {
        k: [] for k in ("first", "found", "all_step", "n_patients", "bumps")
    }
    for j in range(size.n_test):
        k = TEST_MAP_BASE + j
        m = dist.sample_seeded(seed, k)
        r = run_search(
            make_searcher(params["searcher"]),
            m,
            budget=size.budget,
            seed=engine.derived_seed(seed, engine.SEARCHER_STREAM, k),
            start=engine.test_start(m, seed, k),
        )
        for key, v in (
            ("first", r.steps_to_first),
            ("found", r.found),
            ("all_step", r.steps_to_all),
            ("n_patients", r.n_patients),
            ("bumps", r.bumps),
        ):
            cols[key].append(int(v))
    return {k: np.array(v, dtype=np.int64) for k, v in cols.items()}


class ClassicalStudy(Study):
    name = "classical"
    title = "Table 10: learners against classical searchers (static and dynamic)"
    default_rows = ("sr_sarsa_lambda", "explorer")  # explorer: issue 8's row

    def configs(self, size: Size, protocol: str, rows: tuple[str, ...]) -> list[Config]:
        tv = (size.t_values[0], size.t_values[-1])
        out = []
        for env, (train, test) in ENVS.items():
            for s in SEARCHERS:
                out.append(
                    Config(
                        f"{env}.{s}",
                        {"kind": "search", "env": env, "searcher": s, "test": test},
                        size.n_test * size.budget / 4,
                    )
                )
            for rid in rows:
                out.append(
                    transfer_config(
                        f"{env}.{rid}",
                        rid,
                        train,
                        [{"id": env, "test": test, "strategy": "depth"}],
                        size,
                        t_values=tv,
                    )
                )
        return out

    def run(self, params: dict[str, Any], seed: int, size: Size, protocol: str) -> RunData:
        if params["kind"] == "search":
            return run_searcher(params, seed, size)
        return run_transfer(params, seed, size, protocol)

    def _cells(self, res: Results) -> dict[tuple[str, str], dict[str, Interval]]:
        """(env, algorithm label) -> first / found / all intervals over seeds."""
        b = res.size.budget
        out: dict[tuple[str, str], dict[str, Interval]] = {}
        for c in res.configs:
            runs, env = res.data[c.id], c.params["env"] if "env" in c.params else None
            if c.params["kind"] == "search":
                first = [np.where(r["first"] < 0, b, r["first"]).mean() for r in runs]
                found = [r["found"].sum() / max(1, r["n_patients"].sum()) for r in runs]
                alls = [_all_mean(r["all_step"]) for r in runs]
                out[(env, c.params["searcher"])] = {
                    "first": mean_ci(first),
                    "found": mean_ci(found),
                    "all": mean_ci(alls),
                }
                continue
            env = c.params["cases"][0]["id"]
            for ti, t in enumerate(c.params["t_values"]):
                alls = [_all_mean(r["all_step"][0, ti]) for r in runs]
                out[(env, f"{c.params['row']}@T{t}")] = {
                    "first": mean_ci(seed_first(runs, 0, ti, b)),
                    "found": mean_ci(seed_found(runs, 0, ti)),
                    "all": mean_ci(alls),
                }
        return out

    def report(self, res: Results) -> dict[str, Any]:
        scfg = [c for c in res.configs if c.params["kind"] == "search"]
        tcfg = [c for c in res.configs if c.params["kind"] == "transfer"]
        write_transfer_csvs(res, tcfg)
        write_csv(
            res.out / "classical.csv",
            CLASSICAL_COLUMNS,
            (
                (
                    c.params["env"],
                    c.params["searcher"],
                    seed,
                    j,
                    int(r["first"][j]),
                    int(r["first"][j]) if r["first"][j] >= 0 else res.size.budget,
                    int(r["found"][j]),
                    int(r["n_patients"][j]),
                    int(r["all_step"][j]),
                    int(r["bumps"][j]),
                )
                for c in scfg
                for seed, r in zip(res.seeds, res.data[c.id], strict=True)
                for j in range(r["first"].shape[0])
            ),
        )
        cells = self._cells(res)
        tmax = res.size.t_values[-1]
        algos = [
            (k, LABELS.get(k) or _learner_label(k)) for k in dict.fromkeys(a for _, a in cells)
        ]
        # Table 10 as published: RRT, APF, SR Sarsa(λ) after max(T).
        main = [
            ("rrt", "RRT"),
            ("apf", "APF"),
            (f"sr_sarsa_lambda@T{tmax}", f"SR Sarsa(λ), T={tmax}"),
        ]
        heads = ["environment", "metric"]
        for _, lab in main:
            heads += [f"{lab} (ours)", "paper"]
        lines = []
        for env in ENVS:
            for metric, mname, dig in (
                ("first", "steps to first patient", 1),
                ("found", "patients' coverage", 2),
            ):
                line = [env, mname]
                for key, _ in main:
                    iv = cells.get((env, key))
                    line.append(iv[metric].fmt(dig) if iv else "n/a")
                    pv = TABLE10_CLASSICAL[env].get(_paper_key(key), {}).get(metric)
                    line.append(fmt_num(pv, dig))
                lines.append(line)
        md = [
            f"# {self.title}\n\n",
            _header(res),
            "\n## Table 10 layout\n\n",
            md_table(heads, lines),
        ]
        md.append("\n## Every searcher and learner (mean ± 95% CI over seeds)\n\n")
        ext = []
        for key, lab in algos:
            line = [lab]
            for env in ENVS:
                iv = cells.get((env, key))
                line += (
                    [iv["first"].fmt(1), iv["found"].fmt(2), iv["all"].fmt(1)]
                    if iv
                    else ["n/a"] * 3
                )
            ext.append(line)
        md.append(
            md_table(
                ["algorithm"]
                + [
                    f"{e}: {m}"
                    for e in ENVS
                    for m in ("steps to first", "found rate", "steps to all (maps where all found)")
                ],
                ext,
            )
        )
        figs = []
        for metric, ylabel, log in (
            ("first", "steps to first patient (budget if none)", True),
            ("found", "fraction of patients found", False),
        ):
            series = {
                lab: [np.array(_per_seed(res, env, key, metric)) for env in ENVS]
                for key, lab in algos
            }
            name = f"classical_{metric}.png"
            paper = {
                lab: [TABLE10_CLASSICAL[env].get(_paper_key(key), {}).get(metric) for env in ENVS]
                for key, lab in algos
                if key in ("rrt", "apf", f"sr_sarsa_lambda@T{tmax}")
            }
            grouped_bars(
                res.out / name,
                list(ENVS),
                series,
                ylabel,
                title="Table 10 (ours; black marks: the paper)",
                paper=paper,
                log=log,
            )
            figs.append(name)
        write_report(res, md, figs)
        return {
            "cells": {
                f"{env}/{key}": {m: iv.as_dict() for m, iv in d.items()}
                for (env, key), d in cells.items()
            },
            "figures": figs,
        }


def _per_seed(res: Results, env: str, key: str, metric: str) -> list[float]:
    b = res.size.budget
    for c in res.configs:
        p = c.params
        if p["kind"] == "search" and p["env"] == env and p["searcher"] == key:
            runs = res.data[c.id]
            if metric == "first":
                return [float(np.where(r["first"] < 0, b, r["first"]).mean()) for r in runs]
            return [float(r["found"].sum() / max(1, r["n_patients"].sum())) for r in runs]
        if p["kind"] == "transfer" and p["cases"][0]["id"] == env:
            for ti, t in enumerate(p["t_values"]):
                if key == f"{p['row']}@T{t}":
                    runs = res.data[c.id]
                    f = seed_first if metric == "first" else None
                    return list(f(runs, 0, ti, b) if f else seed_found(runs, 0, ti))
    return []


def _paper_key(key: str) -> str:
    """Our algorithm key -> the key of TABLE10_CLASSICAL (the paper's SR Sarsa(λ) is T = 40)."""
    return "sr_sarsa_lambda" if key == "sr_sarsa_lambda@T40" else key


def _all_mean(a: np.ndarray) -> float:
    """Mean steps to find all, over the maps where all were found (nan if none)."""
    ok = a[a >= 0]
    return float(ok.mean()) if ok.size else float("nan")


def _learner_label(key: str) -> str:
    rid, t = key.split("@T")
    return f"{ROWS[rid].label}, T={t}"


def _header(res: Results) -> str:
    s = res.size
    return (
        f"Seeds: {len(res.seeds)}; {s.n_test} test maps per seed and environment kind, "
        f"{s.budget:,}-step budget, mission protocol (each patient counts once; the search stops "
        f"when all are found). A search that finds no one counts as the budget in 'steps to "
        f"first'. Learners: lifelong pre-training (protocol `{res.protocol}`) over T maps, then "
        f"a fresh, learning Q-table with the SR term searches depth-first. Raw: "
        f"`classical.csv`, `searches.csv`.\n"
    )


STUDY = ClassicalStudy()
