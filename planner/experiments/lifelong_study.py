"""Reward studies (Figures 5-10, Tables 2-3): each learner row runs the lifelong protocol over
``n_envs`` environments; the number is the average environment return per episode.

A run's data: ``env_return``, ``shaped_return`` (float, envs x episodes), ``steps``,
``first_find``, ``patients_found`` (int, envs x episodes), ``best_return`` (float, envs).
Per seed, the table value is the mean over all environments and episodes; the interval is the
95% t-interval of those per-seed values.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from planner.experiments import engine
from planner.experiments.figures import curves
from planner.experiments.rows import COST, ROWS, get_row
from planner.experiments.sizes import Size
from planner.experiments.stats import mean_ci
from planner.experiments.study import Config, Results, RunData, Study, write_report
from planner.experiments.tables import fmt_num, md_table, write_csv_blocks

EPISODE_COLUMNS = (
    "group",
    "row",
    "seed",
    "env",
    "episode",
    "env_return",
    "shaped_return",
    "steps",
    "first_find_step",
    "patients_found",
)
CURVE_COLUMNS = ("group", "row", "seed", "episode", "mean_env_return", "mean_shaped_return")
ENV_COLUMNS = (
    "group",
    "row",
    "seed",
    "env",
    "mean_env_return",
    "mean_shaped_return",
    "best_env_return",
)


@dataclass(frozen=True)
class Group:
    """One condition of a reward study (e.g. "60 obstacles"): a distribution override."""

    id: str
    label: str
    dist: dict[str, Any] = field(default_factory=dict)


def lifelong_configs(
    groups: list[Group], rows: tuple[str, ...], size: Size, prefix: str = ""
) -> list[Config]:
    out = []
    for g in groups:
        for rid in rows:
            row = get_row(rid)
            cost = size.n_envs * size.n_episodes * size.max_steps * COST.get(row.learner, 1.0)
            cid = f"{prefix}{g.id}.{rid}" if len(groups) > 1 or prefix else rid
            out.append(
                Config(cid, {"kind": "lifelong", "group": g.id, "row": rid, "dist": g.dist}, cost)
            )
    return out


def run_lifelong(params: dict[str, Any], seed: int, size: Size, protocol: str) -> RunData:
    return engine.lifelong(
        engine.distribution(params["dist"]), get_row(params["row"]), seed, size, protocol
    )


def per_seed(runs: list[RunData], key: str) -> np.ndarray:
    """Mean over environments and episodes, one value per seed."""
    return np.array([float(r[key].mean()) for r in runs])


def h_per_step(runs: list[RunData]) -> np.ndarray:
    """Per seed: the SR income per step, (shaped - environment return) / steps."""
    return np.array(
        [
            float((r["shaped_return"] - r["env_return"]).sum() / max(1, r["steps"].sum()))
            for r in runs
        ]
    )


def episode_curves(runs: list[RunData], key: str) -> np.ndarray:
    """(seeds, episodes): the mean over environments of the i-th episode (paper's metric 1)."""
    return np.stack([r[key].mean(axis=0) for r in runs])


def env_curves(runs: list[RunData], key: str) -> np.ndarray:
    """(seeds, envs): the mean over the 200 episodes of the k-th environment (metric 2)."""
    return np.stack([r[key].mean(axis=1) for r in runs])


def write_lifelong_csvs(res: Results, configs: list[Config]) -> None:
    def runs():
        for c in configs:
            for seed, r in zip(res.seeds, res.data[c.id], strict=True):
                yield c.params["group"], c.params["row"], seed, r

    def ep_blocks():
        for g, rid, seed, r in runs():
            ne, nep = r["env_return"].shape
            yield {
                "group": g, "row": rid, "seed": seed,
                "env": np.repeat(np.arange(ne), nep), "episode": np.tile(np.arange(nep), ne),
                "env_return": r["env_return"], "shaped_return": r["shaped_return"],
                "steps": r["steps"], "first_find_step": r["first_find"],
                "patients_found": r["patients_found"],
            }  # fmt: skip

    def curve_blocks():
        for g, rid, seed, r in runs():
            nep = r["env_return"].shape[1]
            yield {
                "group": g, "row": rid, "seed": seed, "episode": np.arange(nep),
                "mean_env_return": r["env_return"].mean(axis=0),
                "mean_shaped_return": r["shaped_return"].mean(axis=0),
            }  # fmt: skip

    def env_blocks():
        for g, rid, seed, r in runs():
            yield {
                "group": g, "row": rid, "seed": seed, "env": np.arange(r["env_return"].shape[0]),
                "mean_env_return": r["env_return"].mean(axis=1),
                "mean_shaped_return": r["shaped_return"].mean(axis=1),
                "best_env_return": r["best_return"],
            }  # fmt: skip

    write_csv_blocks(res.out / "episodes.csv", EPISODE_COLUMNS, ep_blocks())
    # the per-episode curves (mean over environments): small enough to keep with the report
    write_csv_blocks(res.out / "episode_curves.csv", CURVE_COLUMNS, curve_blocks())
    write_csv_blocks(res.out / "environments.csv", ENV_COLUMNS, env_blocks())


def summarise(res: Results, configs: list[Config]) -> dict[str, Any]:
    out: dict[str, Any] = {}
    for c in configs:
        runs = res.data[c.id]
        tail = max(1, runs[0]["env_return"].shape[0] // 4)
        out[c.id] = {
            "group": c.params["group"],
            "row": c.params["row"],
            "env_return": mean_ci(per_seed(runs, "env_return")).as_dict(),
            "shaped_return": mean_ci(per_seed(runs, "shaped_return")).as_dict(),
            "h_per_step": mean_ci(h_per_step(runs)).as_dict(),
            # the last quarter of the environments: what lifelong pre-training has bought
            "env_return_last_quarter": mean_ci(
                [float(r["env_return"][-tail:].mean()) for r in runs]
            ).as_dict(),
            "env_return_first_env": mean_ci(
                [float(r["env_return"][0].mean()) for r in runs]
            ).as_dict(),
        }
    return out


def learner_table(res: Results, configs: list[Config], paper: Callable[[str], str]) -> str:
    """One line per learner: env return, its paired difference from the first row (same maps,
    same seeds), shaped return, first env, last quarter, SR income, paper."""
    lines = []
    base = per_seed(res.data[configs[0].id], "env_return")
    for i, c in enumerate(configs):
        runs = res.data[c.id]
        tail = max(1, runs[0]["env_return"].shape[0] // 4)
        lines.append(
            (
                ROWS[c.params["row"]].label,
                mean_ci(per_seed(runs, "env_return")).fmt(),
                "—" if i == 0 else mean_ci(per_seed(runs, "env_return") - base).fmt(),
                mean_ci(per_seed(runs, "shaped_return")).fmt(),
                mean_ci([float(r["env_return"][0].mean()) for r in runs]).fmt(),
                mean_ci([float(r["env_return"][-tail:].mean()) for r in runs]).fmt(),
                mean_ci(h_per_step(runs)).fmt(3),
                paper(c.params["row"]),
            )
        )
    return md_table(
        [
            "learner",
            "env return / episode (ours)",
            f"Δ vs {ROWS[configs[0].params['row']].label} (paired)",
            "shaped return (ours)",
            "env return, 1st env",
            "env return, last quarter of envs",
            "SR income H per step",
            "paper",
        ],
        lines,
    )


def grid_table(
    res: Results,
    groups: list[Group],
    rows: tuple[str, ...],
    key: str,
    paper: Callable[[str, str], float | None] | None,
    group_head: str,
    id_of: Callable[[Group, str], str],
) -> str:
    """Rows = conditions, columns = learners (ours and, beside it, the paper's), as Tables 2-3."""
    heads = [group_head]
    for rid in rows:
        heads.append(f"{ROWS[rid].label} (ours)")
        if paper is not None:
            heads.append("paper")
    lines = []
    for g in groups:
        line = [g.label]
        for rid in rows:
            line.append(mean_ci(per_seed(res.data[id_of(g, rid)], key)).fmt())
            if paper is not None:
                line.append(fmt_num(paper(g.id, rid)))
        lines.append(line)
    return md_table(heads, lines)


def lifelong_figures(
    res: Results,
    groups: list[Group],
    rows: tuple[str, ...],
    stem: str,
    figname: str,
    id_of: Callable[[Group, str], str],
    key: str = "env_return",
    paper: Callable[[str, str], float | None] | None = None,
) -> list[str]:
    """Per-episode and per-environment curves (one panel per condition), like Figures 5-10."""
    what = "environment return" if key == "env_return" else "shaped return"
    files = []
    for kind, fn, xlabel in (
        ("episode", episode_curves, "episode"),
        ("environment", env_curves, "environment"),
    ):
        panels = [
            (
                f"{g.label}: average {what} per {kind}"
                if len(groups) > 1
                else f"average {what} per {kind}",
                {ROWS[rid].label: fn(res.data[id_of(g, rid)], key) for rid in rows},
                # the paper's mean (Tables 2-3, text) as a dashed reference line
                {ROWS[rid].label: paper(g.id, rid) for rid in rows}
                if paper is not None and key == "env_return"
                else None,
            )
            for g in groups
        ]
        name = f"{stem}_{kind}{'' if key == 'env_return' else '_shaped'}.png"
        curves(res.out / name, panels, xlabel, what, suptitle=f"{figname} (ours, 95% bands)")
        files.append(name)
    return files


class LifelongStudy(Study):
    """A reward study: groups (conditions) x learner rows, each row a lifelong run per seed."""

    groups: list[Group]
    figname: str = ""
    group_head: str = "condition"

    def id_of(self, g: Group, rid: str) -> str:
        return f"{g.id}.{rid}" if len(self.groups) > 1 else rid

    def configs(self, size: Size, protocol: str, rows: tuple[str, ...]) -> list[Config]:
        return lifelong_configs(self.groups, rows, size)

    def run(self, params: dict[str, Any], seed: int, size: Size, protocol: str) -> RunData:
        return run_lifelong(params, seed, size, protocol)

    def paper_cell(self, group: str, rid: str) -> float | None:
        return None

    def paper_text(self, rid: str) -> str:
        return "—"

    def notes(self, res: Results) -> str:
        return ""

    def report(self, res: Results) -> dict[str, Any]:
        rows = tuple(dict.fromkeys(c.params["row"] for c in res.configs))
        write_lifelong_csvs(res, res.configs)
        figs = lifelong_figures(
            res,
            self.groups,
            rows,
            self.name.replace("-", "_"),
            self.figname,
            self.id_of,
            paper=self.paper_cell,
        )
        figs += lifelong_figures(
            res,
            self.groups,
            rows,
            self.name.replace("-", "_"),
            self.figname,
            self.id_of,
            key="shaped_return",
        )
        md = [f"# {self.title}\n\n", header(res), "\n"]
        if len(self.groups) > 1:
            md.append("## Environment return per episode (mean ± 95% CI over seeds)\n\n")
            md.append(
                grid_table(
                    res,
                    self.groups,
                    rows,
                    "env_return",
                    self.paper_cell,
                    self.group_head,
                    self.id_of,
                )
            )
            md.append("\n## Shaped return per episode (environment reward + H)\n\n")
            md.append(
                grid_table(
                    res, self.groups, rows, "shaped_return", None, self.group_head, self.id_of
                )
            )
        else:
            md.append("## Average return per episode (mean ± 95% CI over seeds)\n\n")
            md.append(learner_table(res, res.configs, self.paper_text))
        md.append("\n" + self.notes(res))
        write_report(res, md, figs)
        return {"configs": summarise(res, res.configs), "figures": figs}


def header(res: Results) -> str:
    s = res.size
    return (
        f"Seeds: {len(res.seeds)} ({res.seeds[0]}..{res.seeds[-1]}); protocol `{res.protocol}`; "
        f"{s.n_envs} environments x {s.n_episodes} episodes x {s.max_steps} steps per run. "
        "Environment return = the sum of the world's rewards (+2 per patient reached); shaped "
        "return adds the SR term H. Exact settings: `settings.json`; raw numbers: "
        "`episodes.csv`, `environments.csv`.\n"
    )
