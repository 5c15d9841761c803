"""Search studies (Tables 4-9): pre-train a learner row over T environments of one distribution,
then search test maps of another with a strategy and a step budget.

One run (one seed) pre-trains once over ``max(T)`` environments and keeps the knowledge base as
it stood after each T in ``t_values``; every snapshot then searches the same test maps
(``distribution.sample_seeded(seed, TEST_MAP_BASE + j)``, never a pre-training map), with the same
learner stream, so the columns of a table differ only by the pre-training. The test is a fresh
Q-table that learns as it flies (``learn=True``), in the ``mission`` protocol (each patient counts
once; steps count across resets).

Metrics per (case, T, test map): the step at which the first patient is found (``-1`` none; the
tables use the budget for "none", as the paper's APF row shows 10,000) and the patients found.
"""

from __future__ import annotations

from typing import Any

import numpy as np

from planner.experiments import engine
from planner.experiments.engine import TEST_MAP_BASE
from planner.experiments.figures import curves
from planner.experiments.rows import COST, ROWS, get_row
from planner.experiments.sizes import Size
from planner.experiments.stats import mean_ci
from planner.experiments.study import Config, Results, RunData
from planner.experiments.tables import fmt_num, md_table, write_csv

SEARCH_COLUMNS = (
    "config",
    "case",
    "row",
    "T",
    "strategy",
    "seed",
    "test_map",
    "first_find_step",
    "first_find_or_budget",
    "patients_found",
    "n_patients",
    "found_fraction",
    "all_found_step",
)
PRETRAIN_COLUMNS = ("config", "row", "seed", "env", "mean_env_return", "mean_shaped_return",
                    "best_env_return")  # fmt: skip


def transfer_config(
    cid: str,
    rid: str,
    train: dict[str, Any],
    cases: list[dict[str, Any]],
    size: Size,
    t_values: tuple[int, ...] | None = None,
) -> Config:
    """``cases``: ``{"id", "test": distribution overrides, "strategy": "depth"|"breadth"}``."""
    tv = tuple(t_values if t_values is not None else size.t_values)
    row = get_row(rid)
    f = COST.get(row.learner, 1.0)
    cost = f * (
        max(tv) * size.n_episodes * size.max_steps
        + len(tv) * len(cases) * size.n_test * size.budget
    )
    return Config(
        cid,
        {"kind": "transfer", "row": rid, "train": train, "cases": cases, "t_values": list(tv)},
        cost,
    )


def run_transfer(params: dict[str, Any], seed: int, size: Size, protocol: str) -> RunData:
    row = get_row(params["row"])
    tv = [int(t) for t in params["t_values"]]
    pre, kbs = engine.pretrain(engine.distribution(params["train"]), row, seed, size, protocol, tv)
    cases = params["cases"]
    shape = (len(cases), len(tv), size.n_test)
    first = np.full(shape, -1, dtype=np.int64)
    found = np.zeros(shape, dtype=np.int64)
    all_step = np.full(shape, -1, dtype=np.int64)
    n_pat = np.zeros((len(cases), size.n_test), dtype=np.int64)
    for ci, case in enumerate(cases):
        dist = engine.distribution(case["test"])
        for j in range(size.n_test):
            m = dist.sample_seeded(seed, TEST_MAP_BASE + j)
            n_pat[ci, j] = len(m.patients)
            for ti, t in enumerate(tv):
                out = engine.search(m, row, kbs[t], seed, TEST_MAP_BASE + j, case["strategy"], size)
                first[ci, ti, j], found[ci, ti, j], all_step[ci, ti, j] = out
    return {
        "first": first,
        "found": found,
        "all_step": all_step,
        "n_patients": n_pat,
        "pre_env_return": pre["env_return"].mean(axis=1),
        "pre_shaped_return": pre["shaped_return"].mean(axis=1),
        # the best episode's return: 0 means that environment added an empty trajectory to D*
        "pre_best_return": pre["best_return"],
    }


def first_or_budget(r: RunData, budget: int) -> np.ndarray:
    f = r["first"].astype(np.float64)
    return np.where(f < 0, float(budget), f)


def seed_first(runs: list[RunData], ci: int, ti: int, budget: int) -> np.ndarray:
    """Per seed: mean over test maps of the steps to the first patient (budget if none)."""
    return np.array([first_or_budget(r, budget)[ci, ti].mean() for r in runs])


def seed_first_found(runs: list[RunData], ci: int, ti: int) -> np.ndarray:
    """Per seed: mean steps to the first patient over the test maps where one was found (nan
    when none was): how the authors' test script averages."""
    out = []
    for r in runs:
        f = r["first"][ci, ti]
        out.append(float(f[f >= 0].mean()) if (f >= 0).any() else float("nan"))
    return np.array(out)


def seed_found(runs: list[RunData], ci: int, ti: int) -> np.ndarray:
    """Per seed: patients found / patients present, over all test maps."""
    return np.array([r["found"][ci, ti].sum() / max(1, r["n_patients"][ci].sum()) for r in runs])


def write_transfer_csvs(res: Results, configs: list[Config]) -> None:
    budget = res.size.budget

    def search_rows():
        for c in configs:
            p = c.params
            for seed, r in zip(res.seeds, res.data[c.id], strict=True):
                fb = first_or_budget(r, budget)
                for ci, case in enumerate(p["cases"]):
                    for ti, t in enumerate(p["t_values"]):
                        for j in range(r["first"].shape[2]):
                            npat = int(r["n_patients"][ci, j])
                            nf = int(r["found"][ci, ti, j])
                            yield (
                                c.id,
                                case["id"],
                                p["row"],
                                t,
                                case["strategy"],
                                seed,
                                j,
                                r["first"][ci, ti, j],
                                fb[ci, ti, j],
                                nf,
                                npat,
                                nf / npat if npat else float("nan"),
                                r["all_step"][ci, ti, j],
                            )

    def pre_rows():
        for c in configs:
            for seed, r in zip(res.seeds, res.data[c.id], strict=True):
                for k, (e, s, b) in enumerate(
                    zip(
                        r["pre_env_return"],
                        r["pre_shaped_return"],
                        r["pre_best_return"],
                        strict=True,
                    )
                ):
                    yield (c.id, c.params["row"], seed, k, e, s, b)

    write_csv(res.out / "searches.csv", SEARCH_COLUMNS, search_rows())
    write_csv(res.out / "pretraining.csv", PRETRAIN_COLUMNS, pre_rows())


def case_table(res: Results, c: Config, ci: int, paper: dict[str, Any] | None) -> str:
    """Laid out as Tables 4-9: metrics down, T across; the published line under ours."""
    tv = c.params["t_values"]
    runs = res.data[c.id]
    budget = res.size.budget
    heads = ["performance"] + [f"T = {t}" for t in tv]
    firsts = [mean_ci(seed_first(runs, ci, ti, budget)) for ti in range(len(tv))]
    founds = [mean_ci(seed_found(runs, ci, ti)) for ti in range(len(tv))]
    lines = [["steps to first patient (ours; budget if none)"] + [iv.fmt(1) for iv in firsts]]
    if paper:
        lines.append(
            ["steps to first patient (paper)"]
            + [fmt_num(v, 1) for v in _paper_at(paper["first"], tv)]
        )
    # The authors' test script averages steps only over the searches that found someone.
    cond = [mean_ci(seed_first_found(runs, ci, ti)) for ti in range(len(tv))]
    lines.append(["steps to first, searches that found one (ours)"] + [iv.fmt(1) for iv in cond])
    lines.append(["patients found rate (ours)"] + [iv.fmt(2) for iv in founds])
    if paper:
        lines.append(
            ["patients found rate (paper)"] + [fmt_num(v, 2) for v in _paper_at(paper["found"], tv)]
        )
    # What pre-training bought, paired by seed (same test maps and learner stream at every T).
    t0 = 0
    f0, r0 = seed_first(runs, ci, t0, budget), seed_found(runs, ci, t0)
    lines.append(
        [f"Δ steps to first vs T = {tv[t0]} (ours, paired)"]
        + [
            "—" if ti == t0 else mean_ci(seed_first(runs, ci, ti, budget) - f0).fmt(1)
            for ti in range(len(tv))
        ]
    )
    lines.append(
        [f"Δ found rate vs T = {tv[t0]} (ours, paired)"]
        + [
            "—" if ti == t0 else mean_ci(seed_found(runs, ci, ti) - r0).fmt(2)
            for ti in range(len(tv))
        ]
    )
    return md_table(heads, lines)


def _paper_at(values: tuple[float, ...], tv: list[int]) -> list[float | None]:
    from planner.experiments.paper_values import T_VALUES

    return [values[T_VALUES.index(t)] if t in T_VALUES else None for t in tv]


def dstar_table(res: Results, configs: list[Config]) -> str:
    """How D* grew: of the first T pre-training environments, how many had a best episode that
    found someone (the others add an empty trajectory, so the SR table stops changing)."""
    tv = configs[0].params["t_values"]
    lines = []
    for c in configs:
        runs = res.data[c.id]
        line = [f"{ROWS[c.params['row']].label} [{c.id}]"]
        for t in tv:
            line.append(mean_ci([float((r["pre_best_return"][:t] > 0).sum()) for r in runs]).fmt(1))
        lines.append(line)
    return md_table(["pre-training environments with a find in D*"] + [f"T = {t}" for t in tv],
                    lines)  # fmt: skip


def transfer_summary(res: Results, configs: list[Config]) -> dict[str, Any]:
    out: dict[str, Any] = {}
    for c in configs:
        runs = res.data[c.id]
        for ci, case in enumerate(c.params["cases"]):
            out[f"{c.id}/{case['id']}"] = {
                "row": c.params["row"],
                "strategy": case["strategy"],
                "test": case["test"],
                "train": c.params["train"],
                "by_T": {
                    str(t): {
                        "first_find_or_budget": mean_ci(
                            seed_first(runs, ci, ti, res.size.budget)
                        ).as_dict(),
                        "found_fraction": mean_ci(seed_found(runs, ci, ti)).as_dict(),
                    }
                    for ti, t in enumerate(c.params["t_values"])
                },
            }
    return out


def transfer_figure(
    res: Results, items: list[tuple[Config, int, str, dict | None]], name: str, title: str
) -> str:
    """Steps to the first patient and found rate against T, one line per (config, case); the
    published values, when given, dashed in the same colour."""
    import matplotlib.pyplot as plt

    from planner.experiments.stats import band

    fig, axes = plt.subplots(1, 2, figsize=(12, 4))
    for c, ci, label, paper in items:
        tv = np.array(c.params["t_values"])
        runs = res.data[c.id]
        f = np.stack([seed_first(runs, ci, ti, res.size.budget) for ti in range(len(tv))], 1)
        r = np.stack([seed_found(runs, ci, ti) for ti in range(len(tv))], 1)
        for ax, a in ((axes[0], f), (axes[1], r)):
            m, lo, hi = band(a)
            (ln,) = ax.plot(tv, m, "o-", label=label)
            ax.fill_between(tv, lo, hi, color=ln.get_color(), alpha=0.2, lw=0)
            if paper:
                key = "first" if ax is axes[0] else "found"
                pv = [np.nan if v is None else v for v in _paper_at(paper[key], list(tv))]
                ax.plot(tv, pv, "x--", color=ln.get_color(), lw=1, label=f"{label} (paper)")
    axes[0].set_ylabel("steps to first patient (budget if none)")
    axes[1].set_ylabel("fraction of patients found")
    for ax in axes:
        ax.set_xlabel("pre-training environments T")
        ax.grid(alpha=0.3)
        ax.legend(fontsize=7)
    fig.suptitle(f"{title} (ours: solid, 95% bands over seeds; paper: dashed)", fontsize=11)
    fig.tight_layout()
    fig.savefig(res.out / name, dpi=110)
    plt.close(fig)
    return name


def pretrain_figure(res: Results, configs: list[Config], name: str) -> str:
    """Pre-training: average return per environment, as in the lifelong figures."""
    series_e = {
        f"{ROWS[c.params['row']].label} [{c.id}] env": np.stack(
            [r["pre_env_return"] for r in res.data[c.id]]
        )
        for c in configs
    }
    series_s = {
        f"{ROWS[c.params['row']].label} [{c.id}] shaped": np.stack(
            [r["pre_shaped_return"] for r in res.data[c.id]]
        )
        for c in configs
    }
    curves(
        res.out / name,
        [
            ("environment return per environment", series_e),
            ("shaped return per environment", series_s),
        ],
        "pre-training environment",
        "average return per episode",
        suptitle="pre-training (ours, 95% bands)",
    )
    return name
