"""The common driver: one searcher, one map, one unknown-map search, scored like the learners.

Order of events in a step (the same as the learners' environment, ``sim.kernels``): the searcher
decides from what it sensed; ``sim.kernels.step_world`` (the learners' one step order, ``mission``
protocol) moves the drone by ``sim.kernels.move`` (a move into an obstacle or off the grid is a
bump: it stays, and the step counts), finds a patient in the reached cell (once each), and moves
the dynamic obstacles by ``sim.kernels.move_obstacles``; then the drone senses its 4 neighbours:
that is the next observation. So sensing is
fresh at every decision, while anything seen farther back may be stale.

Scores: ``steps_to_first`` is the number of steps (actions) taken when the first patient is
found (a patient next to the start: 1), -1 if none within the budget; ``steps_to_all`` likewise
for the last one; the search stops when all are found.

Random streams (``sim.rng.spawn``): the searcher ``spawn(seed, 2)``, the moving obstacles
``spawn(seed, 3)``, the start cell (when ``start`` is None, uniform among the map's start cells)
``spawn(seed, 5)``; so every searcher run with the same seed on the same map starts in the same
cell and meets the same obstacle stream.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from planner.baselines import _kernels as K
from planner.baselines.searchers import Knowledge, Observation, Searcher
from sim.grid import GridMap
from sim.kernels import EV_FOUND, MISSION, step_world, world_arrays
from sim.rng import randint, spawn

STREAM_SEARCHER = 2
STREAM_OBSTACLES = 3
STREAM_START = 5


@dataclass
class SearchResult:
    """Outcome of one search."""

    steps_to_first: int  # -1 if no patient found within the budget
    found: int  # patients found within the budget
    steps_to_all: int  # -1 unless all were found
    bumps: int  # steps that left the drone in place (they count as steps)
    steps: int  # steps taken (stops at the last find or the budget)
    n_patients: int
    start: int
    forced_bumps: int = 0  # bumps made while boxed in (all 4 neighbours blocked)
    path: np.ndarray | None = None  # cells from the start on (record_path=True)


def start_cell(gridmap: GridMap, seed: int) -> int:
    """The start cell a search with this seed uses when none is given."""
    return int(gridmap.starts[randint(spawn(seed, STREAM_START), len(gridmap.starts))])


def run_search(
    searcher: Searcher,
    gridmap: GridMap,
    budget: int = 10000,
    seed: int = 0,
    start: int | None = None,
    record_path: bool = False,
    compiled: bool | None = None,
) -> SearchResult:
    """Run ``searcher`` on ``gridmap`` until every patient is found or ``budget`` steps.

    Built-in searchers run in the compiled loop; any object with ``reset(knowledge)`` and
    ``act(observation) -> action`` runs step by step (``compiled=False`` forces that path for
    built-ins too: both give identical results).
    """
    m = gridmap
    w, h = m.width, m.height
    s0 = start_cell(m, seed) if start is None else int(start)
    if not 0 <= s0 < w * h or m.obstacles[s0]:
        raise ValueError(f"start cell {s0} is off the grid or an obstacle")
    world = world_arrays(m)
    rng_obst = spawn(seed, STREAM_OBSTACLES)
    knowledge = Knowledge(
        width=w,
        height=h,
        start=s0,
        rng=spawn(seed, STREAM_SEARCHER),
        dynamic=bool(m.dynamic),
        truth=m if getattr(searcher, "needs_truth", False) else None,
    )
    searcher.reset(knowledge)
    P = len(m.patients)
    builtin = getattr(searcher, "kind", -1) >= 0
    if compiled and not builtin:
        raise ValueError(f"{searcher!r} has no compiled kernel; run it with compiled=None/False")
    use_compiled = builtin if compiled is None else compiled
    if use_compiled:
        path = np.zeros(budget + 1 if record_path else 0, dtype=np.int64)
        first, n_found, all_t, bumps, steps, forced = K.run_loop(
            searcher.kind,
            w,
            h,
            s0,
            int(budget),
            world["obst"],
            world["dyn_pos"],
            world["no_go"],
            float(m.move_prob),
            world["patient_of"],
            np.asarray(m.patients, dtype=np.int64),
            world["found"],
            searcher.known,
            searcher.last_seen,
            searcher.visits,
            searcher.state,
            searcher.fp,
            searcher.plan,
            searcher.qa,
            searcher.qb,
            searcher.qc,
            searcher.bel,
            searcher.rng,
            rng_obst,
            path,
        )
        if record_path:
            path = path[: steps + 1].copy()
        return SearchResult(
            int(first),
            int(n_found),
            int(all_t),
            int(bumps),
            int(steps),
            P,
            s0,
            int(forced),
            path if record_path else None,
        )
    return _run_python(searcher, m, budget, s0, world, rng_obst, record_path)


def _run_python(
    searcher: Searcher,
    m: GridMap,
    budget: int,
    s0: int,
    world: dict[str, np.ndarray],
    rng_obst: np.ndarray,
    record_path: bool,
) -> SearchResult:
    """The step-by-step driver: the same events in the same order as ``K.run_loop``."""
    w, h = m.width, m.height
    obst, patient_of, found = world["obst"], world["patient_of"], world["found"]
    dyn_pos, no_go = world["dyn_pos"], world["no_go"]
    truth = getattr(searcher, "needs_truth", False)
    P = len(m.patients)
    nb = np.empty(4, dtype=np.uint8)
    s = s0
    path = [s]
    first_t = all_t = -1
    n_found = bumps = forced = steps = 0
    hit = False
    p = patient_of[s]
    if p >= 0:
        found[p] = 1
        n_found = 1
        first_t = 0
        hit = True
        if n_found == P:
            all_t = 0
    bumped = False
    if not (P > 0 and n_found == P):
        K.sense(obst, s, w, h, nb)
        for t in range(1, budget + 1):
            obs = Observation(
                cell=s,
                neighbours_blocked=(bool(nb[0]), bool(nb[1]), bool(nb[2]), bool(nb[3])),
                bumped=bumped,
                patient_found=hit,
                step=t - 1,
                obstacles=obst if truth else None,
                found=found if truth else None,
            )
            a = int(searcher.act(obs))
            if not 0 <= a < 4:
                raise ValueError(f"{searcher!r} returned action {a}; actions are 0..3")
            s2, s_now, _r, ev = step_world(
                s,
                a,
                s0,
                w,
                h,
                obst,
                patient_of,
                found,
                MISSION,
                dyn_pos,
                no_go,
                float(m.move_prob),
                rng_obst,
            )
            steps = t
            bumped = int(s2) == s
            if bumped:
                bumps += 1
                if nb.all():
                    forced += 1
            s = int(s_now)
            path.append(s)
            hit = bool(ev & EV_FOUND)
            if hit:
                n_found += 1
                if n_found == 1:
                    first_t = t
                if n_found == P:
                    all_t = t
                    break
            K.sense(obst, s, w, h, nb)
    return SearchResult(
        first_t,
        n_found,
        all_t,
        bumps,
        steps,
        P,
        s0,
        forced,
        np.array(path, dtype=np.int64) if record_path else None,
    )
