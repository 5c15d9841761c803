"""The explorer (SR Sarsa(lambda) + directed exploration) and its paired evaluation."""

from __future__ import annotations

import math

import numpy as np
import pytest

from planner.baselines._kernels import sense
from planner.baselines.table import paper_maps, run_seed
from planner.explore_eval import censored, fly_explorer, mean_ci, paired, pretrain, sr_of
from planner.learners import make_learner
from planner.learners.explorer import (
    ExplorerSettings,
    expert_sinks,
    make_explorer,
    people_prior,
    search_trajectory,
)
from planner.lifelong import run_environment
from planner.sr import SRHeuristic
from sim.kernels import MISSION, env_step, world_arrays
from sim.rng import spawn
from sim.textmap import parse_map

SMALL = """
....P.
.##.#.
P.#...
.##.#.
S.....
"""


def _sr(width: int = 20, height: int = 20) -> SRHeuristic:
    """A small SR table: two expert trips from (0, 0) east then north."""
    w = width
    st, ac, nx = [], [], []
    for _ in range(2):
        c = 0
        for a in (3, 3, 3, 0, 0):
            d = 1 if a == 3 else w
            st.append(c)
            ac.append(a)
            nx.append(c + d)
            c += d
    return SRHeuristic.from_trajectories([(st, ac, nx)], width, height)


def _drive(agent, m, seed: int, steps: int, with_senses: bool = True):
    """The one-step interface on map ``m`` (static), mission protocol; returns the cells."""
    wa = world_arrays(m)
    nb = np.empty(4, dtype=np.uint8)
    s = int(m.starts[0])
    if with_senses:
        sense(wa["obst"], s, m.width, m.height, nb)
        agent.sense(s, nb.astype(bool))
    a = agent.start(s)
    cells = [s]
    agent.actions_taken = []
    for _ in range(steps):
        agent.actions_taken.append(int(a))
        s2, r, ev = env_step(s, a, m.width, m.height, wa["obst"], wa["patient_of"], wa["found"],
                             MISSION)  # fmt: skip
        terminal = bool(ev & 4)
        blocked = None
        if with_senses:
            sense(wa["obst"], s2, m.width, m.height, nb)
            blocked = nb.astype(bool)
        a = agent.observe(r, s2, terminal, blocked=blocked)
        cells.append(int(s2))
        s = int(s2)
        if terminal:
            break
    return cells


def test_finds_all_patients_on_a_small_map() -> None:
    m = parse_map(SMALL)
    r = fly_explorer(m, seed=3, budget=200, start=int(m.starts[0]), record_path=True)
    assert r.found == 2 and r.steps_to_all > 0
    assert r.steps_to_all <= 40  # 20 free cells; the sweep never wanders far
    assert r.bumps == 0


def test_same_seed_same_run_and_one_step_equals_compiled_loop() -> None:
    m = paper_maps(1, seed=5)[0]
    sr = _sr()
    a = fly_explorer(m, seed=11, sr=sr, record_path=True)
    b = fly_explorer(m, seed=11, sr=sr, record_path=True)
    assert np.array_equal(a.path, b.path)
    assert np.array_equal(a.learner.q, b.learner.q)
    # the one-step interface, driven by hand with the same senses, makes the same moves
    agent = make_explorer(m.n_states, rng=spawn(11, 2), sr=sr, width=20, height=20)
    wa = world_arrays(m)
    nb = np.empty(4, dtype=np.uint8)
    s = a.start
    sense(wa["obst"], s, 20, 20, nb)
    agent.sense(s, nb)
    act = agent.start(s)
    cells = [s]
    for _ in range(a.steps):
        s2, r, ev = env_step(s, act, 20, 20, wa["obst"], wa["patient_of"], wa["found"], MISSION)
        sense(wa["obst"], s2, 20, 20, nb)
        act = agent.observe(r, s2, bool(ev & 4), blocked=nb)
        cells.append(int(s2))
        s = int(s2)
    assert cells == a.path.tolist()
    assert np.array_equal(agent.q, a.learner.q)


def test_checkpoint_resumes_bit_for_bit() -> None:
    m = paper_maps(1, seed=2)[0]
    x = make_explorer(m.n_states, seed=4, sr=_sr(), width=20, height=20)
    _drive(x, m, 0, 30)
    snap = x.get_state()
    y = make_explorer(m.n_states, seed=99, sr=_sr(), width=20, height=20)
    y.set_state(snap)
    x.set_state(snap)
    assert _drive(x, m, 0, 40) == _drive(y, m, 0, 40)
    assert np.array_equal(x.q, y.q)


def test_never_steps_into_a_known_obstacle() -> None:
    # static maps, 4-neighbour senses: every blocked neighbour is known before each move
    for i, m in enumerate(paper_maps(8, seed=1)):
        r = fly_explorer(m, seed=run_seed(1, i), budget=2000)
        assert r.bumps == 0
        assert r.found == len(m.patients)
    # without senses only bumps teach it: each (cell, blocked move) is bumped at most once
    m = paper_maps(1, seed=1)[0]
    agent = make_explorer(m.n_states, seed=1, width=20, height=20)
    cells = _drive(agent, m, 1, 600, with_senses=False)
    targets = []
    for c, a, c2 in zip(cells[:-1], agent.actions_taken, cells[1:], strict=True):
        if c == c2:
            x, y = c % 20 + (0, 0, -1, 1)[a], c // 20 + (1, -1, 0, 0)[a]
            targets.append((x, y))
    assert targets, "a blind flight on a paper map bumps"
    assert len(targets) == len(set(targets))  # no obstacle (or grid edge) bumped twice


def test_explore_off_is_plain_sr_sarsa_lambda() -> None:
    """With explore=False the explorer's Q is the paper learner's, bit for bit (same kernels,
    same draws), and running the explorer leaves the paper learner's results unchanged."""
    m = paper_maps(1, seed=7)[0]
    sr = _sr()
    ref = run_environment(m, "sarsa_lambda", sr=sr, seed=3, n_episodes=3, max_steps=200,
                          protocol="mission")  # fmt: skip
    plain = make_learner("sarsa_lambda", m.n_states, seed=8, sr=sr)
    x = make_explorer(m.n_states, seed=8, sr=sr, width=20, height=20,
                      explore=ExplorerSettings(explore=False, epsilon=0.1))  # fmt: skip
    wa = world_arrays(m)
    s = int(m.starts[0])
    a1, a2 = plain.start(s), x.start(s)
    for _ in range(400):
        assert a1 == a2
        s2, r, ev = env_step(s, a1, 20, 20, wa["obst"], wa["patient_of"], wa["found"], MISSION)
        t = bool(ev & 4)
        a1, a2 = plain.observe(r, s2, t), x.observe(r, s2, t)
        s = int(s2)
        if t:
            break
    assert np.array_equal(plain.q, x.q)
    assert plain.shaped_return == x.shaped_return
    fly_explorer(m, seed=3, sr=sr)
    again = run_environment(m, "sarsa_lambda", sr=sr, seed=3, n_episodes=3, max_steps=200,
                            protocol="mission")  # fmt: skip
    assert np.array_equal(ref.q, again.q)


def test_search_trajectory_and_people_prior() -> None:
    known = np.zeros(16, dtype=np.int8)
    known[[5, 6]] = 1  # 4x4 grid, two blocked cells
    st, ac, nx = search_trajectory(known, 0, [10, 3], 4, 4)
    sr = SRHeuristic.from_trajectories([(st, ac, nx)], 4, 4)  # validates every transition
    # two segments from the start, each ending at its target (then back to the start)
    assert st[0] == 0 and nx[-1] == 3
    ends = [int(nx[i]) for i in range(len(st)) if i == len(st) - 1 or st[i + 1] != nx[i]]
    assert ends == [10, 3]
    sinks = expert_sinks(sr, 4, 4)
    assert set(np.flatnonzero(sinks)) == {10, 3}
    g = people_prior(sr, 4, 4, sigma=0.0, floor=0.1)
    assert g.max() == 1.0 and g[10] == 1.0 and g[3] == 1.0 and g[0] == pytest.approx(0.1)
    assert np.all(people_prior(None, 4, 4) == 1.0)


def test_pretraining_builds_a_prior_that_points_at_people() -> None:
    kb = pretrain(4, seed=0)
    assert len(kb) == 4 and all(t.length > 0 for t in kb.trajectories)
    sr = sr_of(kb, 20, 20)
    sinks = expert_sinks(sr, 20, 20)
    assert sinks.sum() >= 4  # at least one patient per environment
    # the same loop on given maps, growing a given knowledge base, reporting each environment
    from planner.explore_eval import lifelong_explorer
    from planner.knowledge import KnowledgeBase

    maps = paper_maps(3, seed=9)
    kb2 = KnowledgeBase(20, 20)
    seen = []
    out = lifelong_explorer(maps, 3, seed=9, kb=kb2, progress=lambda i, n, r: seen.append(len(kb2)))
    assert out is kb2 and seen == [1, 2, 3]
    for m, t in zip(maps, kb2.trajectories, strict=True):
        ends = {int(t.next_states[i]) for i in range(t.length)
                if i == t.length - 1 or t.states[i + 1] != t.next_states[i]}  # fmt: skip
        assert ends == {int(p) for p in m.patients}  # D* ends at this map's patients


def test_paired_statistics_on_a_tiny_case() -> None:
    p = paired([1.0, 2.0, 3.0], [2.0, 2.0, 5.0])  # differences -1, 0, -2: mean -1, sd 1
    assert p["mean"] == pytest.approx(-1.0)
    assert p["ci95"] == pytest.approx(4.303 / math.sqrt(3))
    assert p["lo"] == pytest.approx(-1.0 - 4.303 / math.sqrt(3))
    assert p["a_better"] == pytest.approx(2 / 3) and p["b_better"] == 0.0
    m = mean_ci([2.0, 4.0])
    assert m["mean"] == 3.0 and m["ci95"] == pytest.approx(12.706 * math.sqrt(2) / math.sqrt(2))
    assert censored([-1, 5], 100).tolist() == [100.0, 5.0]
    with pytest.raises(ValueError):
        paired([1.0], [1.0, 2.0])


def test_registered_through_make_learner() -> None:
    from planner.learners import EXPLORERS, LEARNERS, PAPER_NAMES

    assert "explorer" in EXPLORERS and "explorer" not in LEARNERS
    assert PAPER_NAMES["explorer"][1] == "SR Sarsa(lambda)+explore"
    x = make_learner("explorer", 400, seed=1, sr=_sr())
    assert (x.width, x.height) == (20, 20) and x.name == "explorer"
    m = paper_maps(1, seed=3)[0]
    with pytest.raises(TypeError, match="own compiled loop"):
        run_environment(m, "explorer", seed=0, n_episodes=1)


def test_dynamic_handling_changes_nothing_on_static_maps() -> None:
    for i, m in enumerate(paper_maps(6, seed=4)):
        rs = run_seed(4, i)
        a = fly_explorer(m, rs, record_path=True)  # told the map is static
        assert a.learner.ex.xi[4] == 0
        # told obstacles may move, forgetting them at once when stuck: the same flight
        b = fly_explorer(m, rs, record_path=True, dynamic=True,
                         explore=ExplorerSettings(stale_after=0))  # fmt: skip
        assert b.learner.ex.xi[4] == 1
        assert np.array_equal(a.path, b.path)
    # and on a dynamic map every patient is still found
    for i, m in enumerate(paper_maps(4, seed=4, dynamic=True)):
        r = fly_explorer(m, run_seed(4, i))
        assert r.found == len(m.patients)


def test_known_map_before_the_flight_is_respected() -> None:
    m = parse_map(SMALL)
    x = make_explorer(m.n_states, seed=0, width=6, height=5)
    x.know_blocked(np.flatnonzero(m.obstacles))
    s = int(m.starts[0])
    a = x.start(s)  # no senses at all: the known map alone keeps it off the obstacles
    wa = world_arrays(m)
    for _ in range(60):
        s2, r, ev = env_step(s, a, 6, 5, wa["obst"], wa["patient_of"], wa["found"], MISSION)
        assert s2 != s  # never a bump
        a = x.observe(r, s2, bool(ev & 4))
        s = int(s2)
        if ev & 4:
            break
    assert wa["found"].all()


def test_paper_protocol_episodes_explore_then_exploit() -> None:
    from planner.explore_eval import lifelong_explorer, run_explorer_environment

    m = paper_maps(1, seed=6)[0]
    a = run_explorer_environment(m, seed=2, n_episodes=30)
    b = run_explorer_environment(m, seed=2, n_episodes=30)
    assert a.metrics.tobytes() == b.metrics.tobytes() and np.array_equal(a.q, b.q)
    paper = run_environment(m, "sarsa_lambda", seed=2, n_episodes=30)
    assert a.start == paper.start  # the same world stream draws the same start
    # it finds people from the first episodes on, then SR Sarsa(lambda)'s Q takes it back
    assert a.metrics["env_return"][:3].sum() > 0
    assert a.metrics["env_return"][-10:].mean() > paper.metrics["env_return"][-10:].mean()
    assert a.best.env_return == a.metrics["env_return"].max()
    kb = lifelong_explorer(paper_maps(2, seed=6), 2, seed=2, episodes=5)
    assert len(kb) == 2 and all(t.protocol == "paper" and t.length > 0 for t in kb.trajectories)


def test_run_search_scores_it_exactly_as_its_own_loop() -> None:
    """Driven through the classical searchers' driver, step by step, the explorer makes the
    same moves and gets the same scores as in its compiled flight loop."""
    from planner.baselines import run_search
    from planner.explore_eval import ExplorerSearcher

    sr = _sr()
    for dynamic in (False, True):
        for i, m in enumerate(paper_maps(4, seed=8, dynamic=dynamic)):
            rs = run_seed(8, i)
            a = fly_explorer(m, rs, sr=sr, budget=3000, record_path=True)
            b = run_search(ExplorerSearcher(sr=sr), m, budget=3000, seed=rs, record_path=True)
            assert (a.steps_to_first, a.found, a.steps_to_all, a.bumps, a.steps) == (
                b.steps_to_first, b.found, b.steps_to_all, b.bumps, b.steps
            )  # fmt: skip
            assert np.array_equal(a.path, b.path)


def test_settings_round_trip_through_json() -> None:
    import json

    xs = ExplorerSettings(gamma_x=0.8)
    d = json.loads(json.dumps(xs.to_dict(), allow_nan=False))
    assert d["kappa"] == "inf" and ExplorerSettings.from_dict(d) == xs
    with pytest.raises(ValueError):
        ExplorerSettings(gamma_x=1.0)
