"""The lifelong protocol and the search strategies, on top of the compiled episode loop.

- :func:`run_environment`: one environment, a fresh Q-table (or a given learner), ``n_episodes``
  episodes of at most ``max_steps`` steps (paper: 200 x 200), the SR term from earlier
  environments if given. Returns per-episode metrics, the best trajectory and the Q-table.
- :func:`run_lifelong`: environments one after another; each one's best trajectory joins ``D*``
  (the knowledge base) before the next one starts, whose SR table is built from all of ``D*``.
- :func:`depth_first` / :func:`breadth_first`: the paper's search strategies (Tables 4-9). Depth
  first is one episode of ``step_budget`` steps; breadth first is legs of ``leg_steps`` steps,
  each from the start cell, until ``step_budget`` steps are spent. Steps count across resets.

Random streams (docs/INTERFACES.md): environment ``k`` of a run seeded ``seed`` draws its map from
``spawn(seed, 1, k)``, its learner from ``spawn(seed, 2, k)`` and its world (the start cell, then
moving obstacles) from ``spawn(seed, 3, k)``.

**Start cell.** The paper resets the drone "to the start state": one start per environment. It
is drawn uniformly among the map's start cells (the rescuers' base) from the world stream, unless
given; every episode and every segment of that environment starts there.
"""

from __future__ import annotations

import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np

from planner.knowledge import KnowledgeBase, Trajectory
from planner.learners import Learner, LearnerSettings, make_learner
from planner.learners.loop import (
    BI_EPISODE,
    BI_LENGTH,
    BI_RETURN,
    MF_ENV_RETURN,
    MF_SHAPED_RETURN,
    MI_BEFORE,
    MI_FIRST_FIND,
    MI_PATIENTS,
    MI_STEPS,
    run_episodes,
)
from planner.sr import SRHeuristic
from sim.generator import map_hash
from sim.grid import GridMap
from sim.kernels import PROTOCOLS, world_arrays
from sim.rng import randint, spawn

LEARNER_STREAM = 2
WORLD_STREAM = 3

EpisodeMetrics = np.dtype(
    [
        ("env_return", np.float64),  # environment reward only
        ("shaped_return", np.float64),  # with the SR term H (equals env_return without SR)
        ("steps", np.int64),
        ("first_find_step", np.int64),  # steps into the episode to the first patient, -1 if none
        ("patients_found", np.int64),  # distinct patients reached in the episode
        ("total_steps_before", np.int64),  # steps spent in earlier episodes of this run
    ]
)


@dataclass
class EnvResult:
    """One environment's run."""

    metrics: np.ndarray  # EpisodeMetrics per episode
    best: Trajectory  # best episode's trajectory up to its last reward
    learner: Learner
    start: int
    found_any: np.ndarray  # bool[P]: patients reached in any episode
    elapsed_s: float
    # the last episode's every transition: (states, actions, next_states)
    last_episode: tuple[np.ndarray, np.ndarray, np.ndarray] | None = None

    @property
    def q(self) -> np.ndarray:
        return self.learner.q

    @property
    def total_steps(self) -> int:
        return int(self.metrics["steps"].sum())

    @property
    def steps_per_s(self) -> float:
        return self.total_steps / self.elapsed_s if self.elapsed_s > 0 else float("inf")

    @property
    def first_find_total(self) -> int:
        """Steps, counted across resets, to the first patient of the whole run (-1 if none)."""
        m = self.metrics
        hit = np.flatnonzero(m["first_find_step"] >= 0)
        if hit.size == 0:
            return -1
        i = int(hit[0])
        return int(m["total_steps_before"][i] + m["first_find_step"][i])

    @property
    def fraction_found(self) -> float:
        """Fraction of the map's patients reached at least once in the run."""
        n = self.found_any.shape[0]
        return float(self.found_any.sum()) / n if n else 0.0


@dataclass
class LifelongResult:
    results: list[EnvResult]
    kb: KnowledgeBase


def _protocol_code(protocol: str) -> int:
    if protocol not in PROTOCOLS:
        raise ValueError(f"protocol must be one of {sorted(PROTOCOLS)}, got {protocol!r}")
    return PROTOCOLS[protocol]


def run_environment(
    gridmap: GridMap,
    learner: str | Learner = "sarsa_lambda",
    settings: LearnerSettings | None = None,
    sr: SRHeuristic | None = None,
    seed: int = 0,
    n_episodes: int | None = 200,
    max_steps: int = 200,
    protocol: str = "paper",
    step_budget: int | None = None,
    learn: bool = True,
    env_id: int = 0,
    start: int | None = None,
) -> EnvResult:
    """Run the compiled loop on one map (see the module docstring).

    ``learner`` is a name (a fresh learner on stream ``spawn(seed, 2, env_id)``) or an existing
    :class:`Learner` to continue (its Q, model and random stream carry on). ``learn=False``
    freezes Q and acts greedily with random tie-breaking (evaluation). ``step_budget`` caps the
    total steps over all episodes; with ``n_episodes=None`` episodes run until it is spent.
    """
    code = _protocol_code(protocol)
    if max_steps < 1:
        raise ValueError("max_steps must be >= 1")
    if n_episodes is None:
        if step_budget is None:
            raise ValueError("n_episodes=None needs a step_budget")
        n_episodes = int(step_budget)  # every episode takes at least one step
    if sr is not None and (sr.width, sr.height) != (gridmap.width, gridmap.height):
        raise ValueError(
            f"SR table is for {sr.width}x{sr.height}, the map is {gridmap.width}x{gridmap.height}"
        )
    if isinstance(learner, Learner):
        agent = learner
        if agent.n_states != gridmap.n_states:
            raise ValueError(f"learner has {agent.n_states} states, the map {gridmap.n_states}")
    else:
        agent = make_learner(learner, gridmap.n_states, settings,
                             rng=spawn(seed, LEARNER_STREAM, env_id), sr=sr)  # fmt: skip
    agent.learn = learn
    world_rng = spawn(seed, WORLD_STREAM, env_id)
    if start is None:
        start = int(gridmap.starts[int(randint(world_rng, len(gridmap.starts)))])
    elif not 0 <= start < gridmap.n_states or gridmap.obstacles[start]:
        raise ValueError(f"start cell {start} is off the grid or an obstacle")
    wa = world_arrays(gridmap)
    mf = np.zeros((n_episodes, 2), dtype=np.float64)
    mi = np.zeros((n_episodes, 4), dtype=np.int64)
    cur = np.zeros((3, max_steps), dtype=np.int64)
    best = np.zeros((3, max_steps), dtype=np.int64)
    best_info = np.array([-np.inf, np.inf, -1.0])
    found_any = np.zeros(len(gridmap.patients), dtype=np.uint8)
    t0 = time.perf_counter()
    ran = run_episodes(
        agent.state, gridmap.width, gridmap.height, wa["obst"], wa["patient_of"], wa["found"],
        wa["dyn_pos"], wa["no_go"], float(gridmap.move_prob), world_rng, int(start), code,
        int(n_episodes), int(max_steps), -1 if step_budget is None else int(step_budget),
        bool(learn), mf, mi, cur, best, best_info, found_any, np.zeros_like(found_any),
    )  # fmt: skip
    elapsed = time.perf_counter() - t0
    metrics = np.zeros(ran, dtype=EpisodeMetrics)
    metrics["env_return"] = mf[:ran, MF_ENV_RETURN]
    metrics["shaped_return"] = mf[:ran, MF_SHAPED_RETURN]
    metrics["steps"] = mi[:ran, MI_STEPS]
    metrics["first_find_step"] = mi[:ran, MI_FIRST_FIND]
    metrics["patients_found"] = mi[:ran, MI_PATIENTS]
    metrics["total_steps_before"] = mi[:ran, MI_BEFORE]
    n_best = int(best_info[BI_LENGTH]) if ran else 0
    traj = Trajectory(
        states=best[0, :n_best].copy(),
        actions=best[1, :n_best].copy(),
        next_states=best[2, :n_best].copy(),
        env_return=float(best_info[BI_RETURN]) if ran else 0.0,
        source="pretrain",
        env_id=env_id,
        seed=seed,
        map_hash=map_hash(gridmap),
        learner=agent.name,
        protocol=protocol,
        episode=int(best_info[BI_EPISODE]),
    )
    n_last = int(metrics["steps"][-1]) if ran else 0
    last = (cur[0, :n_last].copy(), cur[1, :n_last].copy(), cur[2, :n_last].copy())
    return EnvResult(metrics, traj, agent, int(start), found_any.astype(bool), elapsed, last)


def depth_first(gridmap: GridMap, step_budget: int = 10_000, **kwargs: Any) -> EnvResult:
    """One search of ``step_budget`` steps without reset (paper section 4.2.4)."""
    return run_environment(gridmap, n_episodes=1, max_steps=step_budget, **kwargs)


def breadth_first(gridmap: GridMap, leg_steps: int = 200, step_budget: int = 10_000,
                  **kwargs: Any) -> EnvResult:  # fmt: skip
    """Legs of ``leg_steps`` steps, each from the start cell, until ``step_budget`` steps."""
    return run_environment(gridmap, n_episodes=None, max_steps=leg_steps,
                           step_budget=step_budget, **kwargs)  # fmt: skip


def run_lifelong(
    distribution: Any,
    n_envs: int = 40,
    learner: str = "sarsa_lambda",
    settings: LearnerSettings | None = None,
    use_sr: bool = True,
    seed: int = 0,
    kb: KnowledgeBase | None = None,
    progress: Callable[[int, int, EnvResult], None] | None = None,
    n_episodes: int = 200,
    max_steps: int = 200,
    protocol: str = "paper",
    env_offset: int = 0,
    keep_learners: bool = True,
) -> LifelongResult:
    """Environments ``env_offset .. env_offset + n_envs - 1`` one after another.

    ``distribution`` is an :class:`sim.generator.EnvDistribution` (environment ``k`` is
    ``sample_seeded(seed, k)``) or a sequence of :class:`GridMap`. Each environment gets a fresh
    learner whose SR table (when ``use_sr``) comes from the knowledge base as it stands; then its
    best trajectory joins the base (``kb``, grown in place, or a new one). ``progress(i, n_envs,
    result)`` is called after each environment. ``keep_learners=False`` drops each learner (and
    its Q-table) from the results to save memory on large grids.
    """
    maps: Sequence[GridMap] | None = None
    if isinstance(distribution, Sequence):
        maps = distribution
        width, height = maps[0].width, maps[0].height
    else:
        width, height = distribution.width, distribution.height
    if kb is None:
        kb = KnowledgeBase(width, height)
    kb.check_grid(width, height)
    results = []
    for i in range(n_envs):
        k = env_offset + i
        m = maps[k] if maps is not None else distribution.sample_seeded(seed, k)
        sr = SRHeuristic.from_knowledge(kb, width, height) if use_sr and len(kb) else None
        res = run_environment(m, learner, settings, sr=sr, seed=seed, n_episodes=n_episodes,
                              max_steps=max_steps, protocol=protocol, env_id=k)  # fmt: skip
        kb.add(res.best)
        if not keep_learners:
            res.learner = None  # type: ignore[assignment]
        results.append(res)
        if progress is not None:
            progress(i, n_envs, res)
    return LifelongResult(results, kb)
