"""The studies' one boundary with the learning core (:mod:`planner.lifelong`) and the map
generator: every call into them goes through here, so an API change is adapted in one place.

Streams (docs/INTERFACES.md): a run seeded ``seed`` draws environment ``k``'s map, learner and
world from ``spawn(seed, 1|2|3, k)``. Pre-training uses ``k = 0 .. T-1``; test map ``j`` of the
search studies is environment ``k = TEST_MAP_BASE + j`` of the same seed, so it is never a
pre-training map, and every snapshot and strategy meets the same map, learner stream and
obstacle motion stream (paired comparisons).
"""

from __future__ import annotations

from typing import Any

import numpy as np

from planner.experiments.rows import Row, learner_settings
from planner.experiments.sizes import Size
from planner.experiments.study import RunData
from sim.generator import EnvDistribution, paper_distribution
from sim.grid import GridMap

TEST_MAP_BASE = 10_000
STRATEGIES = ("depth", "breadth")


def distribution(overrides: dict[str, Any]) -> EnvDistribution:
    """The paper's distribution with some fields changed (``dynamic=True`` alone: 50 obstacles)."""
    return paper_distribution(**overrides)


def _metrics(results: list[Any]) -> RunData:
    """Stack the per-environment episode metrics into (envs, episodes) arrays."""
    ms = [r.metrics for r in results]
    return {
        "env_return": np.stack([m["env_return"] for m in ms]),
        "shaped_return": np.stack([m["shaped_return"] for m in ms]),
        "steps": np.stack([m["steps"] for m in ms]),
        "first_find": np.stack([m["first_find_step"] for m in ms]),
        "patients_found": np.stack([m["patients_found"] for m in ms]),
        "best_return": np.array([r.best.env_return for r in results], dtype=np.float64),
    }


def _lifelong(dist: EnvDistribution, row: Row, seed: int, size: Size, protocol: str,
              n_envs: int, kb: Any = None, progress: Any = None) -> list[Any]:  # fmt: skip
    """``planner.lifelong.run_lifelong``; for a row with its own SR scale, the same loop here
    (run_lifelong builds its SR table at the package's R_max and takes no scale)."""
    from planner.knowledge import KnowledgeBase
    from planner.lifelong import run_environment, run_lifelong
    from planner.sr import SRHeuristic

    kw = dict(settings=learner_settings(row), n_episodes=size.n_episodes,
              max_steps=size.max_steps, protocol=protocol)  # fmt: skip
    if row.sr_r_max is None:
        out = run_lifelong(dist, n_envs=n_envs, learner=row.learner, use_sr=row.use_sr, seed=seed,
                           kb=kb, progress=progress, keep_learners=False, **kw)  # fmt: skip
        return out.results
    kb = KnowledgeBase(dist.width, dist.height) if kb is None else kb
    results = []
    for k in range(n_envs):  # as run_lifelong: map, learner and world streams of env k
        sr = None
        if row.use_sr and len(kb):
            sr = SRHeuristic.from_knowledge(kb, dist.width, dist.height, r_max=row.sr_r_max)
        res = run_environment(dist.sample_seeded(seed, k), row.learner, sr=sr, seed=seed,
                              env_id=k, **kw)  # fmt: skip
        kb.add(res.best)
        res.learner = None
        results.append(res)
        if progress is not None:
            progress(k, n_envs, res)
    return results


def sr_table(kb: Any, row: Row, width: int, height: int) -> Any:
    """The SR heuristic of ``kb`` at the row's scale (None for an empty base)."""
    from planner.sr import SRHeuristic

    if not len(kb):
        return None
    if row.sr_r_max is None:
        return SRHeuristic.from_knowledge(kb, width, height)
    return SRHeuristic.from_knowledge(kb, width, height, r_max=row.sr_r_max)


def lifelong(dist: EnvDistribution, row: Row, seed: int, size: Size, protocol: str) -> RunData:
    """The lifelong protocol over ``size.n_envs`` environments (fresh Q each, SR from D*)."""
    return _metrics(_lifelong(dist, row, seed, size, protocol, size.n_envs))


def pretrain(dist: EnvDistribution, row: Row, seed: int, size: Size, protocol: str,
             t_values: list[int]) -> tuple[RunData, dict[int, Any]]:  # fmt: skip
    """Lifelong pre-training over ``max(t_values)`` environments; returns its metrics and the SR
    heuristic as it stood after each T (None for T = 0 or a row without SR)."""
    from planner.knowledge import KnowledgeBase

    snaps: dict[int, Any] = {t: None for t in t_values}
    n = max(t_values) if t_values else 0
    if n == 0:
        empty = np.zeros((0, size.n_episodes))
        return {"env_return": empty, "shaped_return": empty, "best_return": np.zeros(0)}, snaps
    kb = KnowledgeBase(dist.width, dist.height)

    def snapshot(i: int, _n: int, _res: Any) -> None:
        if row.use_sr and (i + 1) in snaps:
            snaps[i + 1] = sr_table(kb, row, dist.width, dist.height)

    if row.flyer == "explorer":
        # The explorer pre-trains as it flies (docs/EXPLORER.md): one search flight per
        # environment, its finds' shortest paths join D*. The paper's lifelong episodes would
        # leave D* nearly empty (SR Sarsa(lambda) rarely finds anyone), so its prior with them.
        # Search flights have no per-episode curves: the row reports its test searches only.
        from planner.explore_eval import lifelong_explorer

        lifelong_explorer(dist, n, seed=seed, kb=kb, settings=learner_settings(row),
                          budget=size.budget, progress=snapshot)  # fmt: skip
        empty = np.zeros((0, size.n_episodes))
        return {"env_return": empty, "shaped_return": empty, "best_return": np.zeros(0)}, snaps

    results = _lifelong(dist, row, seed, size, protocol, n, kb=kb, progress=snapshot)
    return _metrics(results), snaps


def search(
    m: GridMap, row: Row, sr: Any, seed: int, env_id: int, strategy: str, size: Size
) -> tuple[int, int, int]:
    """One learning search of ``size.budget`` steps (mission protocol, fresh Q-table).

    Returns (step of the first find counted across resets or -1, patients found, step at which
    all were found or -1; the latter only for depth-first, where it is the episode's end)."""
    from planner.lifelong import breadth_first, depth_first

    if row.flyer == "explorer":
        return _fly_explorer(m, row, sr, seed, env_id, strategy, size)

    kw = dict(
        learner=row.learner,
        settings=learner_settings(row),
        sr=sr,
        seed=seed,
        protocol="mission",
        learn=True,
        env_id=env_id,
    )
    if strategy == "depth":
        res = depth_first(m, step_budget=size.budget, **kw)
    elif strategy == "breadth":
        res = breadth_first(m, leg_steps=size.leg_steps, step_budget=size.budget, **kw)
    else:
        raise ValueError(f"strategy must be one of {STRATEGIES}, got {strategy!r}")
    n_found = int(res.found_any.sum())
    all_step = -1
    if strategy == "depth" and n_found == len(m.patients) and n_found > 0:
        all_step = int(res.metrics["steps"][0])
    return res.first_find_total, n_found, all_step


def _fly_explorer(m: GridMap, row: Row, sr: Any, seed: int, env_id: int, strategy: str,
                  size: Size) -> tuple[int, int, int]:  # fmt: skip
    """A test search flown by the explorer (issue 8): one flight, the learner's start cell,
    its own seed drawn like a classical searcher's."""
    from planner.errors import user_error
    from planner.explore_eval import fly_explorer

    if strategy != "depth":
        raise user_error("--rows", row.id, "the explorer flies depth-first searches only")
    r = fly_explorer(m, derived_seed(seed, SEARCHER_STREAM, env_id), sr=sr, budget=size.budget,
                     settings=learner_settings(row), start=test_start(m, seed, env_id))  # fmt: skip
    return int(r.steps_to_first), int(r.found), int(r.steps_to_all)


SEARCHER_STREAM = 4  # spawn(seed, 4, k): a classical searcher's own seed on environment k


def derived_seed(seed: int, *keys: int) -> int:
    """An integer seed for a sub-run, drawn from the stream ``spawn(seed, *keys)``."""
    from sim.rng import spawn

    return int(spawn(seed, *keys)[0] >> np.uint64(1))


def test_start(m: GridMap, seed: int, env_id: int) -> int:
    """The start cell a learner run on environment ``env_id`` draws (planner.lifelong's rule:
    the first draw of the world stream), so the classical searchers start where it does."""
    from planner.lifelong import WORLD_STREAM
    from sim.rng import randint, spawn

    return int(m.starts[int(randint(spawn(seed, WORLD_STREAM, env_id), len(m.starts)))])
