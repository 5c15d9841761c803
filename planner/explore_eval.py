"""Paired evaluation of the explorer (SR Sarsa(lambda) + directed exploration) against the
classical searchers, on the same maps, start cells and obstacle streams (docs/EXPLORER.md).

Protocol:

- **Test maps**: ``planner.baselines.table.paper_maps(n_maps, seed, dynamic)`` (maps
  ``sample_seeded(seed, i)``), map ``i`` searched with run seed ``run_seed(seed, i)``, exactly as
  :func:`planner.baselines.table.classical_table`; so every searcher and the explorer start in
  the same cell (``start_cell``) and meet the same moving obstacles (``spawn(run_seed, 3)``).
  The explorer's own stream is ``spawn(run_seed, 2)``, the searchers' stream.
- **One flight per map**, ``mission`` protocol (each patient found once), one cell per step,
  4-neighbour sensing after every step, until all are found or the budget (10,000) is spent.
  Steps are counted as :func:`planner.baselines.search.run_search` counts them.
- **Pre-training**: ``K`` environments of the same distribution with the lifelong protocol
  (:func:`planner.lifelong.run_lifelong`: the paper's SR Sarsa(lambda), 200 episodes x 200 steps,
  ``paper`` protocol), maps ``sample_seeded(seed, PRETRAIN_OFFSET + k)`` (never a test map).
  Its knowledge base gives the SR table ``H`` and the explorer's people prior. ``K = 0``: no SR.
  The knowledge base is fixed during the test (maps stay independent, so pairs are).
- **Scores** as the classical table: not found within the budget counts as the budget.
- **Paired statistics**: per map differences ``explorer - other``, mean and 95% Student-t CI.

``python -m planner.explore_eval --maps 200`` prints the tables (``--json FILE`` saves them).
"""

from __future__ import annotations

import argparse
import json
import math
import sys
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np

from planner.baselines.search import STREAM_OBSTACLES, STREAM_SEARCHER, start_cell
from planner.baselines.table import classical_table, paper_maps, run_seed
from planner.learners.explorer import ExplorerSettings, make_explorer, run_flight
from planner.learners.settings import LearnerSettings
from sim.grid import GridMap
from sim.kernels import world_arrays
from sim.rng import spawn

PRETRAIN_OFFSET = 1_000_000  # pre-training maps: sample_seeded(seed, PRETRAIN_OFFSET + k)
METRICS = ("steps_to_first", "steps_to_all", "found_fraction")


@dataclass
class FlightResult:
    """One explorer flight, scored as :class:`planner.baselines.search.SearchResult`."""

    steps_to_first: int  # -1 if none within the budget
    found: int
    steps_to_all: int  # -1 unless all found
    bumps: int
    steps: int
    n_patients: int
    start: int
    env_return: float
    shaped_return: float
    path: np.ndarray | None = None
    learner: Any = None  # the ExplorerLearner after the flight (Q, known map)
    found_order: list[int] | None = None  # patient cells in the order found (record_path)


def fly_explorer(
    gridmap: GridMap,
    seed: int,
    sr: Any = None,
    budget: int = 10_000,
    explore: ExplorerSettings | None = None,
    settings: LearnerSettings | None = None,
    start: int | None = None,
    record_path: bool = False,
    prior: np.ndarray | None = None,
    dynamic: bool | None = None,
) -> FlightResult:
    """One search flight of a fresh explorer on ``gridmap`` with run seed ``seed`` (the same
    start and obstacle stream as ``run_search(searcher, gridmap, budget, seed)``). The explorer
    is told whether obstacles move (``dynamic``, default: the map's), as the searchers are."""
    m = gridmap
    s0 = start_cell(m, seed) if start is None else int(start)
    agent = make_explorer(
        m.n_states, settings, rng=spawn(seed, STREAM_SEARCHER), sr=sr, width=m.width,
        height=m.height, explore=explore, prior=prior,
        dynamic=bool(m.dynamic) if dynamic is None else dynamic,
    )  # fmt: skip
    wa = world_arrays(m)
    path = np.zeros(budget + 1 if record_path else 0, dtype=np.int64)
    first, n_found, all_t, bumps, steps, ret, shaped = run_flight(
        agent.core, agent.ex, m.width, m.height, wa["obst"], wa["patient_of"], wa["found"],
        wa["dyn_pos"], wa["no_go"], float(m.move_prob), spawn(seed, STREAM_OBSTACLES), s0,
        int(budget), agent.learn, path,
    )  # fmt: skip
    order = None
    if record_path:
        path = path[: steps + 1].copy()
        pats = {int(p) for p in m.patients}
        order = []
        for c in path.tolist():
            if c in pats and c not in order:
                order.append(c)
    return FlightResult(int(first), int(n_found), int(all_t), int(bumps), int(steps),
                        len(m.patients), s0, float(ret), float(shaped),
                        path if record_path else None, agent, order)  # fmt: skip


def run_explorer_environment(
    gridmap: GridMap,
    sr: Any = None,
    seed: int = 0,
    n_episodes: int = 200,
    max_steps: int = 200,
    protocol: str = "paper",
    env_id: int = 0,
    start: int | None = None,
    explore: ExplorerSettings | None = None,
    settings: LearnerSettings | None = None,
    learn: bool = True,
) -> Any:
    """:func:`planner.lifelong.run_environment` for the explorer: ``n_episodes`` episodes of at
    most ``max_steps`` steps on one map, the same streams (learner ``spawn(seed, 2, env_id)``,
    world ``spawn(seed, 3, env_id)``, start cell drawn from the world stream unless given), the
    same :class:`planner.lifelong.EnvResult` (metrics, best trajectory, learner). The explorer
    remembers the map and its visits across the episodes (see
    :func:`~planner.learners.explorer.run_explorer_episodes`)."""
    from planner.knowledge import Trajectory
    from planner.learners.explorer import run_explorer_episodes
    from planner.lifelong import LEARNER_STREAM, WORLD_STREAM, EnvResult, EpisodeMetrics
    from sim.generator import map_hash
    from sim.kernels import PROTOCOLS
    from sim.rng import randint

    if protocol not in PROTOCOLS:
        raise ValueError(f"protocol must be one of {sorted(PROTOCOLS)}, got {protocol!r}")
    m = gridmap
    agent = make_explorer(
        m.n_states, settings, rng=spawn(seed, LEARNER_STREAM, env_id), sr=sr, width=m.width,
        height=m.height, explore=explore, dynamic=bool(m.dynamic), learn=learn,
    )  # fmt: skip
    world_rng = spawn(seed, WORLD_STREAM, env_id)
    if start is None:
        start = int(m.starts[int(randint(world_rng, len(m.starts)))])
    wa = world_arrays(m)
    mf = np.zeros((n_episodes, 2), dtype=np.float64)
    mi = np.zeros((n_episodes, 4), dtype=np.int64)
    cur = np.zeros((3, max_steps), dtype=np.int64)
    best = np.zeros((3, max_steps), dtype=np.int64)
    best_info = np.array([-np.inf, np.inf, -1.0])
    found_any = np.zeros(len(m.patients), dtype=np.uint8)
    t0 = time.perf_counter()
    ran = run_explorer_episodes(
        agent.core, agent.ex, m.width, m.height, wa["obst"], wa["patient_of"], wa["found"],
        wa["dyn_pos"], wa["no_go"], float(m.move_prob), world_rng, int(start),
        PROTOCOLS[protocol], int(n_episodes), int(max_steps), bool(learn), mf, mi, cur, best,
        best_info, found_any,
    )  # fmt: skip
    elapsed = time.perf_counter() - t0
    metrics = np.zeros(ran, dtype=EpisodeMetrics)
    metrics["env_return"] = mf[:ran, 0]
    metrics["shaped_return"] = mf[:ran, 1]
    metrics["steps"] = mi[:ran, 0]
    metrics["first_find_step"] = mi[:ran, 1]
    metrics["patients_found"] = mi[:ran, 2]
    metrics["total_steps_before"] = mi[:ran, 3]
    n_best = int(best_info[1]) if ran else 0
    traj = Trajectory(best[0, :n_best].copy(), best[1, :n_best].copy(), best[2, :n_best].copy(),
                      env_return=float(best_info[0]) if ran else 0.0, source="pretrain",
                      env_id=env_id, seed=seed, map_hash=map_hash(m), learner="explorer",
                      protocol=protocol, episode=int(best_info[2]))  # fmt: skip
    return EnvResult(metrics, traj, agent, int(start), found_any.astype(bool), elapsed)


class ExplorerSearcher:
    """The explorer behind the classical searchers' interface (``reset(knowledge)``,
    ``act(observation)``), so :func:`planner.baselines.search.run_search` can drive it step by
    step: the same decisions and scores as :func:`fly_explorer` (tests/test_explorer.py).
    ``sr``/``prior``: the knowledge it flies with; one instance serves many searches."""

    name = "explorer"
    kind = -1  # not a built-in: run_search takes the step-by-step path
    needs_truth = False

    def __init__(
        self,
        sr: Any = None,
        explore: ExplorerSettings | None = None,
        settings: LearnerSettings | None = None,
        prior: np.ndarray | None = None,
    ) -> None:
        self.sr, self.explore, self.settings, self.prior = sr, explore, settings, prior
        self.agent: Any = None

    def reset(self, knowledge: Any) -> None:
        k = knowledge
        self.agent = make_explorer(
            k.width * k.height, self.settings, rng=k.rng, sr=self.sr, width=k.width,
            height=k.height, explore=self.explore, dynamic=bool(k.dynamic), prior=self.prior,
        )  # fmt: skip
        self._started = False

    def act(self, obs: Any) -> int:
        if not self._started:
            self._started = True
            self.agent.sense(obs.cell, obs.neighbours_blocked)
            return self.agent.start(obs.cell)
        r = 2.0 if obs.patient_found else 0.0  # mission protocol: a find pays once
        return self.agent.observe(r, obs.cell, False, blocked=obs.neighbours_blocked)


def distribution(dynamic: bool = False, overrides: dict[str, Any] | None = None) -> Any:
    """The paper's distribution (50 moving obstacles when dynamic), with ``overrides`` (e.g.
    ``n_obstacles``, ``n_patients``)."""
    from sim.generator import paper_distribution

    kw = dict(overrides or {})
    if dynamic:
        kw["dynamic"] = True
    return paper_distribution(**kw)


def pretrain(
    n_envs: int,
    seed: int = 0,
    dynamic: bool = False,
    learner: str = "explorer",
    explore: ExplorerSettings | None = None,
    budget: int = 10_000,
    progress: Callable[[int, int, Any], None] | None = None,
    overrides: dict[str, Any] | None = None,
) -> Any:
    """The knowledge base of ``n_envs`` lifelong pre-training environments (maps
    ``sample_seeded(seed, PRETRAIN_OFFSET + k)`` of :func:`distribution`); ``None`` for 0.

    ``learner="explorer"``: the lifelong protocol with the explorer (its own loop: each
    environment one search flight with the SR table and prior of the knowledge base so far; its
    :func:`~planner.learners.explorer.search_trajectory` then joins ``D*``).
    ``learner="sarsa_lambda"``: :func:`planner.lifelong.run_lifelong` with the paper's SR
    Sarsa(lambda) (200 episodes x 200 steps, ``paper`` protocol)."""
    if n_envs <= 0:
        return None
    dist = distribution(dynamic, overrides)
    if learner != "explorer":
        from planner.lifelong import run_lifelong

        res = run_lifelong(dist, n_envs=n_envs, learner=learner, use_sr=True, seed=seed,
                           env_offset=PRETRAIN_OFFSET, keep_learners=False,
                           progress=progress)  # fmt: skip
        return res.kb
    return lifelong_explorer(dist, n_envs, seed, env_offset=PRETRAIN_OFFSET, explore=explore,
                             budget=budget, progress=progress)  # fmt: skip


def lifelong_explorer(
    distribution: Any,
    n_envs: int,
    seed: int = 0,
    env_offset: int = 0,
    kb: Any = None,
    explore: ExplorerSettings | None = None,
    settings: LearnerSettings | None = None,
    budget: int = 10_000,
    progress: Callable[[int, int, Any], None] | None = None,
    episodes: int | None = None,
    max_steps: int = 200,
    protocol: str = "paper",
) -> Any:
    """The lifelong protocol with the explorer (``run_lifelong``'s shape): environments
    ``env_offset .. env_offset + n_envs - 1`` (``distribution.sample_seeded(seed, k)``, or
    ``distribution[k]`` for a sequence of maps), each with the SR table and prior of the
    knowledge base as it stands; then its best trajectory joins it.

    - ``episodes=None`` (the search pre-training of docs/EXPLORER.md): one search flight (run
      seed ``run_seed(seed, k)``, ``budget`` steps, ``mission`` protocol); its
      :func:`~planner.learners.explorer.search_trajectory` joins ``D*``.
    - ``episodes=N``: the paper's protocol, :func:`run_explorer_environment` (``N`` episodes of
      ``max_steps``, ``protocol``, streams ``spawn(seed, 2|3, k)``); the best episode's
      trajectory joins ``D*``, as in :func:`planner.lifelong.run_lifelong`.

    ``kb`` is grown in place (a new one if None) and returned; ``progress(i, n_envs, result)``
    (a :class:`FlightResult` or an ``EnvResult``) is called after each environment, once its
    trajectory has joined."""
    from planner.knowledge import KnowledgeBase, Trajectory
    from planner.learners.explorer import search_trajectory
    from sim.generator import map_hash

    maps = distribution if isinstance(distribution, Sequence) else None
    width = maps[0].width if maps is not None else distribution.width
    height = maps[0].height if maps is not None else distribution.height
    if kb is None:
        kb = KnowledgeBase(width, height)
    kb.check_grid(width, height)
    for i in range(n_envs):
        k = env_offset + i
        m = maps[k] if maps is not None else distribution.sample_seeded(seed, k)
        sr = sr_of(kb, m.width, m.height)
        if episodes is not None:
            res: Any = run_explorer_environment(m, sr=sr, seed=seed, n_episodes=episodes,
                                                max_steps=max_steps, protocol=protocol,
                                                env_id=k, explore=explore,
                                                settings=settings)  # fmt: skip
            kb.add(res.best)
        else:
            rs = run_seed(seed, k)
            res = fly_explorer(m, rs, sr=sr, budget=budget, explore=explore, settings=settings,
                               record_path=True)  # fmt: skip
            found = res.found_order or []
            st, ac, nx = search_trajectory(res.learner.known_map, res.start, found, m.width,
                                           m.height)  # fmt: skip
            kb.add(Trajectory(st, ac, nx, env_return=2.0 * len(found), source="pretrain",
                              env_id=k, seed=rs, map_hash=map_hash(m), learner="explorer",
                              protocol="paper", episode=0))  # fmt: skip
        if progress is not None:
            progress(i, n_envs, res)
    return kb


def sr_of(kb: Any, width: int, height: int) -> Any:
    """The SR table of a knowledge base (None for none or an empty one)."""
    if kb is None or len(kb) == 0:
        return None
    from planner.sr import SRHeuristic

    return SRHeuristic.from_knowledge(kb, width, height)


def censored(steps: Sequence[int] | np.ndarray, budget: int) -> np.ndarray:
    """Steps with "not found" (-1) counted as the budget."""
    x = np.asarray(steps, dtype=np.float64)
    return np.where(x >= 0, x, float(budget))


def mean_ci(x: np.ndarray) -> dict[str, float]:
    """Mean and 95% Student-t half-width."""
    from planner.experiments.stats import t975

    x = np.asarray(x, dtype=np.float64)
    n = int(x.shape[0])
    if n == 0:
        return {"mean": math.nan, "ci95": math.nan, "n": 0}
    sd = float(x.std(ddof=1)) if n > 1 else 0.0
    half = t975(n - 1) * sd / math.sqrt(n) if n > 1 else math.nan
    return {"mean": float(x.mean()), "ci95": half, "n": n}


def paired(a: np.ndarray, b: np.ndarray) -> dict[str, float]:
    """Paired comparison of per-map values ``a`` and ``b`` (same maps, same order): mean of
    ``a - b`` with its 95% Student-t CI, and the fraction of maps where ``a < b`` / ``a > b``."""
    a = np.asarray(a, dtype=np.float64)
    b = np.asarray(b, dtype=np.float64)
    if a.shape != b.shape:
        raise ValueError(f"paired values differ in shape: {a.shape} vs {b.shape}")
    d = a - b
    out = mean_ci(d)
    out["lo"] = out["mean"] - out["ci95"]
    out["hi"] = out["mean"] + out["ci95"]
    out["a_better"] = float(np.mean(d < 0)) if d.size else math.nan
    out["b_better"] = float(np.mean(d > 0)) if d.size else math.nan
    return out


def _scores(first: np.ndarray, allt: np.ndarray, found: np.ndarray, npat: np.ndarray,
            budget: int) -> dict[str, np.ndarray]:  # fmt: skip
    return {
        "steps_to_first": censored(first, budget),
        "steps_to_all": censored(allt, budget),
        "found_fraction": np.asarray(found, float) / np.maximum(np.asarray(npat, float), 1.0),
    }


def explorer_runs(
    maps: Sequence[GridMap],
    seeds: Sequence[int],
    sr: Any = None,
    budget: int = 10_000,
    explore: ExplorerSettings | None = None,
    settings: LearnerSettings | None = None,
) -> dict[str, np.ndarray]:
    """Per-map raw results of the explorer (``steps_to_first``/``steps_to_all`` -1 when not
    found, ``found``, ``n_patients``, ``bumps``)."""
    n = len(maps)
    out = {k: np.zeros(n, dtype=np.int64)
           for k in ("steps_to_first", "steps_to_all", "found", "n_patients", "bumps")}  # fmt: skip
    prior = None
    if sr is not None and maps:
        from planner.learners.explorer import people_prior

        xs = explore or ExplorerSettings()
        prior = people_prior(sr, maps[0].width, maps[0].height, xs.prior_sigma, xs.prior_floor)
    for i, (m, rs) in enumerate(zip(maps, seeds, strict=True)):
        r = fly_explorer(m, rs, sr=sr, budget=budget, explore=explore, settings=settings,
                         prior=prior)  # fmt: skip
        out["steps_to_first"][i] = r.steps_to_first
        out["steps_to_all"][i] = r.steps_to_all
        out["found"][i] = r.found
        out["n_patients"][i] = r.n_patients
        out["bumps"][i] = r.bumps
    return out


def explore_table(
    n_maps: int = 200,
    seed: int = 0,
    dynamic: bool = False,
    budget: int = 10_000,
    pretrain_envs: Sequence[int] = (0, 40),
    searchers: Sequence[str] = ("oracle", "frontier", "lawnmower", "random_walk"),
    explore: ExplorerSettings | None = None,
    settings: LearnerSettings | None = None,
    progress: Callable[[str], None] | None = None,
    overrides: dict[str, Any] | None = None,
) -> dict[str, Any]:
    """The paired table: explorer rows (one per pre-training size) and the classical searchers
    on the same maps; per-metric mean/CI per row, and paired differences of every explorer row
    against every searcher and against the explorer with the fewest pre-training environments.
    """
    if overrides:
        dist = distribution(dynamic, overrides)
        maps = [dist.sample_seeded(seed, i) for i in range(n_maps)]
    else:
        maps = paper_maps(n_maps, seed, dynamic)
    seeds = [run_seed(seed, i) for i in range(n_maps)]
    say = progress or (lambda msg: None)
    t0 = time.perf_counter()
    classical = classical_table(maps=maps, seed=seed, dynamic=dynamic, budget=budget,
                                searchers=searchers)  # fmt: skip
    rows: dict[str, dict[str, np.ndarray]] = {}
    for name in searchers:
        pm = classical["per_map"][name]
        npat = np.array([len(m.patients) for m in maps])
        rows[name] = _scores(np.array(pm["steps_to_first"]), np.array(pm["steps_to_all"]),
                             np.array(pm["found"]), npat, budget)  # fmt: skip
    say(f"classical searchers: {time.perf_counter() - t0:.1f} s")
    explorer_rows = []
    for k in pretrain_envs:
        t1 = time.perf_counter()
        kb = pretrain(k, seed, dynamic, explore=explore, overrides=overrides)
        sr = sr_of(kb, maps[0].width, maps[0].height)
        t2 = time.perf_counter()
        raw = explorer_runs(maps, seeds, sr=sr, budget=budget, explore=explore, settings=settings)
        name = f"explorer_T{k}"
        rows[name] = _scores(raw["steps_to_first"], raw["steps_to_all"], raw["found"],
                             raw["n_patients"], budget)  # fmt: skip
        explorer_rows.append(name)
        t3 = time.perf_counter()
        say(f"{name}: pre-training {t2 - t1:.1f} s, {n_maps} flights {t3 - t2:.1f} s")
    summary = {r: {m: mean_ci(v[m]) for m in METRICS} for r, v in rows.items()}
    pairs: dict[str, dict[str, dict[str, float]]] = {}
    for e in explorer_rows:
        for other in list(searchers) + [x for x in explorer_rows if x != e]:
            pairs[f"{e} - {other}"] = {m: paired(rows[e][m], rows[other][m]) for m in METRICS}
    return {
        "settings": {
            "n_maps": n_maps,
            "seed": seed,
            "dynamic": dynamic,
            "budget": budget,
            "pretrain_envs": list(pretrain_envs),
            "searchers": list(searchers),
            "explore": (explore or ExplorerSettings()).to_dict(),
            "learner": (settings or LearnerSettings()).to_dict(),
            "censoring": "not found within the budget counts as the budget",
            "overrides": dict(overrides or {}),
        },  # fmt: skip
        "summary": summary,
        "paired": pairs,
        "per_map": {r: {m: v[m].tolist() for m in METRICS} for r, v in rows.items()},
        "seconds": time.perf_counter() - t0,
    }


def format_explore_table(t: dict[str, Any]) -> str:
    """Markdown: the rows, then the paired differences."""
    st = t["settings"]
    kind = "dynamic (50 moving obstacles)" if st["dynamic"] else "static (100 obstacles)"
    if st.get("overrides"):
        kind = (
            ("dynamic" if st["dynamic"] else "static")
            + ", "
            + ", ".join(f"{k}={v}" for k, v in st["overrides"].items())
        )
    lines = [
        f"{st['n_maps']} paper maps, {kind}, budget {st['budget']}, mean ± 95% CI",
        "",
        "| searcher | steps to first | steps to all | found |",
        "| --- | --- | --- | --- |",
    ]
    for r, s in t["summary"].items():
        f, a, fr = s["steps_to_first"], s["steps_to_all"], s["found_fraction"]
        lines.append(f"| {r} | {f['mean']:.1f} ± {f['ci95']:.1f} | {a['mean']:.1f} ± "
                     f"{a['ci95']:.1f} | {100 * fr['mean']:.1f}% |")  # fmt: skip
    lines += [
        "",
        "Paired differences (row - other, per map; negative steps = the explorer is faster):",
        "",
        "| pair | Δ steps to first [95% CI] | Δ steps to all [95% CI] | maps faster to first |",
        "| --- | --- | --- | --- |",
    ]
    for pname, p in t["paired"].items():
        f, a = p["steps_to_first"], p["steps_to_all"]
        lines.append(f"| {pname} | {f['mean']:+.1f} [{f['lo']:+.1f}, {f['hi']:+.1f}] | "
                     f"{a['mean']:+.1f} [{a['lo']:+.1f}, {a['hi']:+.1f}] | "
                     f"{100 * f['a_better']:.0f}% |")  # fmt: skip
    return "\n".join(lines)


def main(argv: Sequence[str] | None = None) -> int:
    ap = argparse.ArgumentParser(
        prog="python -m planner.explore_eval", description=__doc__.split("\n")[0]
    )
    ap.add_argument("--maps", type=int, default=200)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--budget", type=int, default=10_000)
    ap.add_argument("--pretrain", type=int, nargs="+", default=[0, 40])
    ap.add_argument("--dynamic", action="store_true", help="50 moving obstacles")
    ap.add_argument("--obstacles", type=int, default=None, help="obstacles per map")
    ap.add_argument("--patients", type=int, default=None, help="patients per map")
    ap.add_argument("--json", default=None, help="write the full result here")
    args = ap.parse_args(argv)
    ov = {k: v for k, v in (("n_obstacles", args.obstacles), ("n_patients", args.patients))
          if v is not None}  # fmt: skip
    t = explore_table(args.maps, args.seed, args.dynamic, args.budget, args.pretrain,
                      overrides=ov or None,
                      progress=lambda m: print(m, file=sys.stderr))  # fmt: skip
    print(format_explore_table(t))
    if args.json:
        with open(args.json, "w") as f:
            json.dump(t, f, indent=1)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
