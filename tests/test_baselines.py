"""Classical searchers: lower bound, Appendix A APF, no flying into known obstacles, step
counting like the learners, determinism, dynamic maps, compiled == step-by-step."""

from __future__ import annotations

import itertools
import math
from dataclasses import replace

import numpy as np
import pytest

from planner.baselines import (
    APF,
    RRT,
    Frontier,
    Knowledge,
    Lawnmower,
    Observation,
    Oracle,
    RandomWalk,
    make_searcher,
    run_search,
)
from planner.baselines import _kernels as K
from planner.baselines.table import classical_table, paper_maps, run_seed
from sim.generator import bfs_distances
from sim.grid import DOWN, LEFT, RIGHT, UP, GridMap
from sim.kernels import MISSION, step_world, world_arrays
from sim.rng import spawn
from sim.textmap import parse_map

CAREFUL = ("oracle", "frontier", "lawnmower", "rrt")  # never try a sensed obstacle
ALL = CAREFUL + ("apf", "random_walk")


@pytest.fixture(scope="module")
def static_maps() -> list[GridMap]:
    return paper_maps(30, seed=11)


@pytest.fixture(scope="module")
def dynamic_maps() -> list[GridMap]:
    return paper_maps(12, seed=12, dynamic=True)


def _shortest_tour(m: GridMap, start: int) -> tuple[int, int]:
    """(nearest patient's distance, shortest walk visiting all patients) by brute force."""
    src = np.array([start], dtype=np.int64)
    d0 = bfs_distances(m.obstacles, m.width, m.height, src)
    pats = [int(p) for p in m.patients]
    dp = {p: bfs_distances(m.obstacles, m.width, m.height, np.array([p])) for p in pats}
    best = min(
        d0[o[0]] + sum(dp[a][b] for a, b in itertools.pairwise(o))
        for o in itertools.permutations(pats)
    )
    return int(min(d0[p] for p in pats)), int(best)


def test_oracle_is_the_lower_bound(static_maps: list[GridMap]) -> None:
    for i, m in enumerate(static_maps):
        seed = run_seed(11, i)
        o = run_search(Oracle(), m, seed=seed)
        oa = run_search(Oracle(objective="all"), m, seed=seed)
        d_min, tour = _shortest_tour(m, o.start)
        assert o.steps_to_first == d_min, i
        assert oa.steps_to_all == tour, i
        assert o.steps_to_all >= tour and o.bumps == 0 and oa.bumps == 0
        for name in ALL[1:]:
            r = run_search(make_searcher(name), m, seed=seed)
            assert r.start == o.start
            if r.steps_to_first >= 0:
                assert r.steps_to_first >= o.steps_to_first, (name, i)
            if r.steps_to_all >= 0:
                assert r.steps_to_all >= oa.steps_to_all, (name, i)
            if name != "apf" and name != "random_walk":
                assert r.found == r.n_patients, (name, i)  # static: all reachable, all found


# --------------------------------------------------------------------------- APF (Appendix A)

# Hand-drawn, top line is y = 8. The drone at S = (4, 4).
APF_MAP = """
........P
.........
......#..
....#....
.#..S...#
....#....
.........
#........
.........
"""


def _apf_at(m: GridMap, cell: tuple[int, int], known_cells: list[tuple[int, int]]) -> APF:
    apf = APF()
    apf.reset(Knowledge(m.width, m.height, m.state(*cell), rng=spawn(0, 2)))
    for c in known_cells:
        apf.known[m.state(*c)] = 1
        apf.last_seen[m.state(*c)] = 0
    return apf


def test_apf_force_by_hand_on_a_drawn_map() -> None:
    m = parse_map(APF_MAP)
    obstacles = [m.cell(int(s)) for s in np.flatnonzero(m.obstacles)]
    assert sorted(obstacles) == sorted([(4, 5), (4, 3), (1, 4), (8, 4), (0, 1), (6, 6)])
    apf = _apf_at(m, (4, 4), obstacles)  # the drone knows every obstacle of the picture
    a = apf.act(Observation(cell=m.state(4, 4), neighbours_blocked=(True, True, False, False)))
    # F_attr: 8-neighbourhood of (4, 4), blocked (4, 5) and (4, 3): N = 6, sum of free (dx, dy)
    # = -(0, 1) - (0, -1) = (0, 0).  F_rep, d < 5: (4, 5): (0, -1); (4, 3): (0, 1);
    # (1, 4): d 3, (3, 0)/27; (8, 4): d 4, (-4, 0)/64; (6, 6): d 2√2, (-2, -2)/(2√2)³;
    # (0, 1): d = 5 exactly, not < 5, left out.
    r3 = (2 * math.sqrt(2)) ** 3
    fx = 3 / 27 - 4 / 64 - 2 / r3
    fy = -1 + 1 - 2 / r3
    assert apf.last_force == pytest.approx((fx, fy), abs=1e-12)
    assert abs(fy) > abs(fx) and fy < 0
    assert a == DOWN


def test_apf_unknown_cells_count_as_free_and_first_move() -> None:
    # S = (1, 1); (2, 1) blocked (sensed: right neighbour); (0, 2) blocked but diagonal,
    # so not sensed: W = 0 there (unknown counts as free).
    m = parse_map("#..\n.S#\n..P")
    apf = APF()
    apf.reset(Knowledge(3, 3, m.state(1, 1), rng=spawn(0, 2)))
    a = apf.act(Observation(cell=m.state(1, 1), neighbours_blocked=(False, False, False, True)))
    # F_attr: N = 7, sum of free = (0, 0) - (1, 0) -> (-1/7, 0); F_rep from (2, 1): (-1, 0).
    assert apf.last_force == pytest.approx((-1 / 7 - 1, 0.0), abs=1e-12)
    assert a == LEFT


def test_apf_ties_and_zero_force_are_random() -> None:
    m = parse_map(APF_MAP)
    # Only the sensed neighbours known: up and down blocked -> zero force -> any of 4 moves.
    moves = set()
    for seed in range(40):
        apf = APF()
        apf.reset(Knowledge(9, 9, m.state(4, 4), rng=spawn(seed, 2)))
        moves.add(apf.act(Observation(m.state(4, 4), (True, True, False, False))))
        assert apf.last_force == (0.0, 0.0)
    assert moves == {UP, DOWN, LEFT, RIGHT}
    # Up and left blocked: F_attr = (1, -1)/6, F_rep = (1, -1): a tie -> right or down.
    moves = set()
    for seed in range(40):
        apf = APF()
        apf.reset(Knowledge(9, 9, m.state(2, 2), rng=spawn(seed, 2)))
        moves.add(apf.act(Observation(m.state(2, 2), (True, False, True, False))))
        assert apf.last_force == pytest.approx((7 / 6, -7 / 6))
    assert moves == {RIGHT, DOWN}


# --------------------------------------------------------------------------- obstacles


class _Watch:
    """Step-by-step wrapper: checks the drone never stands on an obstacle and the inner
    searcher never tries a sensed obstacle (unless boxed in); the inner one sees no truth
    unless it is the oracle."""

    needs_truth = True

    def __init__(self, inner, careful: bool) -> None:  # noqa: ANN001
        self.inner, self.careful = inner, careful
        self.name = inner.name
        self.tries_blocked = 0

    def reset(self, knowledge: Knowledge) -> None:
        self.inner.reset(knowledge if self.inner.needs_truth else replace(knowledge, truth=None))

    def act(self, obs: Observation) -> int:
        assert obs.obstacles is not None and not obs.obstacles[obs.cell]
        inner_obs = obs if self.inner.needs_truth else replace(obs, obstacles=None, found=None)
        a = self.inner.act(inner_obs)
        if obs.neighbours_blocked[a] and not all(obs.neighbours_blocked):
            self.tries_blocked += 1
        return a


@pytest.mark.parametrize("dynamic", [False, True])
def test_never_on_or_into_an_obstacle(
    dynamic: bool, static_maps: list[GridMap], dynamic_maps: list[GridMap]
) -> None:
    maps = (dynamic_maps if dynamic else static_maps)[:6]
    for i, m in enumerate(maps):
        for name in ALL:
            w = _Watch(make_searcher(name), careful=name in CAREFUL)
            r = run_search(w, m, budget=1500, seed=i, record_path=True)
            if not dynamic:
                assert not m.obstacles[r.path].any(), name
            if name in CAREFUL:
                assert w.tries_blocked == 0, (name, i)
                assert r.bumps == r.forced_bumps, (name, i)


def test_careful_searchers_never_bump_compiled(dynamic_maps: list[GridMap]) -> None:
    for i, m in enumerate(dynamic_maps):
        for name in CAREFUL:
            r = run_search(make_searcher(name), m, seed=i)
            assert r.bumps == r.forced_bumps, (name, i)


# --------------------------------------------------------------------------- step counting


class _Script:
    """A fixed list of actions (then 'up' forever)."""

    name = "script"

    def __init__(self, actions: list[int]) -> None:
        self.actions = actions

    def reset(self, knowledge: Knowledge) -> None:
        self.t = 0

    def act(self, obs: Observation) -> int:
        a = self.actions[self.t] if self.t < len(self.actions) else UP
        self.t += 1
        return a


def test_steps_count_like_the_learners() -> None:
    m = parse_map("S..P.P")  # one row: (0,0) start, patients at x = 3 and x = 5
    acts = [LEFT, RIGHT, UP, RIGHT, DOWN, RIGHT, RIGHT, RIGHT]
    r = run_search(_Script(acts), m, budget=100, seed=0, record_path=True)
    # left (bump off-grid), right, up (bump), right, down (bump), right -> patient 1 at step 6
    assert (r.steps_to_first, r.found, r.steps_to_all, r.bumps, r.steps) == (6, 2, 8, 3, 8)
    # The learners' world step under the mission protocol gives the same events.
    world = world_arrays(m)
    s, events = 0, []
    for t, a in enumerate(acts, start=1):
        _, s, _, ev = step_world(
            s,
            a,
            0,
            m.width,
            m.height,
            world["obst"],
            world["patient_of"],
            world["found"],
            MISSION,
            world["dyn_pos"],
            world["no_go"],
            0.0,
            spawn(0, 3),
        )
        events.append((t, int(ev)))
        assert s == r.path[t]
    assert [t for t, ev in events if ev & 1] == [6, 8]


def test_budget_and_no_patient_found() -> None:
    m = parse_map("S.#.P")
    r = run_search(Frontier(), m, budget=50, seed=0)
    assert (r.steps_to_first, r.found, r.steps_to_all, r.steps) == (-1, 0, -1, 50)


# --------------------------------------------------------------------------- determinism etc.


@pytest.mark.parametrize("dynamic", [False, True])
def test_deterministic_by_seed_and_compiled_equals_step_by_step(
    dynamic: bool, static_maps: list[GridMap], dynamic_maps: list[GridMap]
) -> None:
    maps = (dynamic_maps if dynamic else static_maps)[:3]
    for i, m in enumerate(maps):
        for name in ALL:
            a = run_search(make_searcher(name), m, budget=3000, seed=100 + i, record_path=True)
            b = run_search(make_searcher(name), m, budget=3000, seed=100 + i, record_path=True)
            c = run_search(
                make_searcher(name),
                m,
                budget=3000,
                seed=100 + i,
                record_path=True,
                compiled=False,
            )
            for x in (b, c):
                assert (x.steps_to_first, x.found, x.steps_to_all, x.bumps, x.steps) == (
                    a.steps_to_first,
                    a.found,
                    a.steps_to_all,
                    a.bumps,
                    a.steps,
                ), (name, i)
                assert np.array_equal(x.path, a.path), (name, i)
    m = maps[0]
    walks = {
        tuple(run_search(RandomWalk(), m, budget=50, seed=s, record_path=True).path)
        for s in range(5)
    }
    assert len(walks) > 1


def test_dynamic_maps_work(dynamic_maps: list[GridMap]) -> None:
    moved = 0
    for i, m in enumerate(dynamic_maps):
        for name in CAREFUL:
            r = run_search(make_searcher(name), m, seed=i)
            assert r.found == r.n_patients, (name, i)
        # The obstacles really move during a search.
        w = world_arrays(m)
        rng = spawn(i, 3)
        from sim.kernels import move_obstacles

        for _ in range(20):
            move_obstacles(
                w["obst"],
                w["dyn_pos"],
                w["no_go"],
                int(m.starts[0]),
                m.move_prob,
                m.width,
                m.height,
                rng,
            )
        moved += int((w["obst"] != m.obstacles).any())
    assert moved == len(dynamic_maps)


def test_stale_obstacles_are_forgotten_in_dynamic_maps() -> None:
    # The only door (1, 0) out of the visited column was sensed blocked long ago.
    m = parse_map(".#P\nS#.\n...", dynamic=True, move_prob=0.0)

    def frontier(dynamic: bool) -> Frontier:
        f = Frontier(stale_after=5)
        f.reset(Knowledge(3, 3, m.state(0, 1), rng=spawn(0, 2), dynamic=dynamic))
        f.known[:] = 0
        f.known[[m.state(1, 0), m.state(1, 1), m.state(1, 2)]] = 1
        f.last_seen[:] = 9
        f.last_seen[m.state(1, 0)] = 0
        f.visits[[m.state(0, 0), m.state(0, 2), m.state(0, 1)]] = 1
        return f

    obs = Observation(m.state(0, 1), (False, False, True, True), step=10)
    f = frontier(dynamic=True)
    assert f.act(obs) == DOWN  # the stale door counts as unknown: go and look
    assert f.state[K.ST_FALLBACKS] == 0
    f = frontier(dynamic=False)  # static: obstacles never move, nothing left to explore
    f.act(obs)
    assert f.state[K.ST_FALLBACKS] == 1


# --------------------------------------------------------------------------- searchers' rules


def test_lawnmower_sweeps_rows_on_an_empty_map() -> None:
    m = GridMap(4, 3, np.zeros(12, np.uint8), starts=[0], patients=[11])
    r = run_search(Lawnmower(), m, seed=0, record_path=True)
    cells = [m.cell(int(s)) for s in r.path]
    assert cells == [
        (0, 0),
        (1, 0),
        (2, 0),
        (3, 0),
        (3, 1),
        (2, 1),
        (1, 1),
        (0, 1),
        (0, 2),
        (1, 2),
        (2, 2),
        (3, 2),
    ]
    # From the opposite corner the sweep starts there.
    m2 = GridMap(4, 3, np.zeros(12, np.uint8), starts=[11], patients=[0])
    r2 = run_search(Lawnmower(), m2, seed=0, record_path=True)
    assert [m2.cell(int(s)) for s in r2.path][:5] == [(3, 2), (2, 2), (1, 2), (0, 2), (0, 1)]


def test_frontier_goes_to_the_nearest_unvisited_cell() -> None:
    f = Frontier()
    f.reset(Knowledge(5, 1, 0, rng=spawn(0, 2)))
    f.visits[[0, 1, 2]] = 1
    f.known[[0, 1, 2]] = 0
    # At (1, 0): (2,0) visited, (0,0) visited; the nearest unvisited free cell is (3, 0).
    assert f.act(Observation(1, (True, True, False, False), step=3)) == RIGHT


def test_rrt_follows_a_tree_branch_and_replans(static_maps: list[GridMap]) -> None:
    m = static_maps[0]
    rrt = RRT()
    r = run_search(rrt, m, seed=3, record_path=True)
    assert r.found == r.n_patients and r.bumps == 0
    assert rrt.state[K.ST_REPLANS] > 1
    steps = np.abs(np.diff(r.path))
    assert set(steps.tolist()) <= {1, m.width}  # one cell per step, no jumps


def test_classical_table_smoke() -> None:
    t = classical_table(n_maps=3, seed=0, budget=500)
    assert set(t["searchers"]) == {"oracle", "frontier", "lawnmower", "rrt", "apf", "random_walk"}
    o = t["searchers"]["oracle"]
    for k in ("steps_to_first", "found_fraction", "steps_to_all"):
        assert set(o[k]) == {"mean", "ci95", "n"}
    assert o["found_fraction"]["mean"] == 1.0
    fr = t["searchers"]["frontier"]["steps_to_first"]["mean"]
    assert o["steps_to_first"]["mean"] <= fr
    assert len(t["per_map"]["rrt"]["steps_to_first"]) == 3
