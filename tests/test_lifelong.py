"""The lifelong protocol, the best trajectory, the search strategies."""

from __future__ import annotations

import numpy as np
import pytest

from planner.knowledge import KnowledgeBase
from planner.learners import LearnerSettings
from planner.lifelong import (
    EpisodeMetrics,
    breadth_first,
    depth_first,
    run_environment,
    run_lifelong,
)
from sim.generator import EnvDistribution, map_hash
from sim.grid import GridMap

SMALL = EnvDistribution(width=10, height=10, n_obstacles=20, n_patients=2)


def check_trajectory(m: GridMap, t, start: int) -> None:
    """Every transition is the map's move; after a patient the drone is back at the start."""
    patients = set(m.patients.tolist())
    found = 0
    for i in range(t.length):
        s, a, s2 = int(t.states[i]), int(t.actions[i]), int(t.next_states[i])
        assert m.move(s, a) == s2
        found += s2 in patients
        if i + 1 < t.length:
            assert int(t.states[i + 1]) == (start if s2 in patients else s2)
    assert 2.0 * found == t.env_return
    if t.length:
        assert int(t.states[0]) == start and int(t.next_states[-1]) in patients  # cut at last find


def test_run_environment_metrics_and_best() -> None:
    m = SMALL.sample_seeded(0, 0)
    res = run_environment(m, "sarsa_lambda", seed=1, n_episodes=100, max_steps=100)
    mt = res.metrics
    assert mt.dtype == EpisodeMetrics and len(mt) == 100
    assert np.all(mt["steps"] == 100)  # paper protocol: every episode runs to its limit
    assert np.array_equal(mt["env_return"], mt["shaped_return"])  # no SR
    assert np.array_equal(mt["total_steps_before"], np.arange(100) * 100)
    hit = mt["first_find_step"] >= 0
    assert np.all((mt["env_return"] > 0) == hit) and hit.any()
    assert np.all(mt["patients_found"][~hit] == 0)
    assert res.best.env_return == mt["env_return"].max()
    assert res.best.map_hash == map_hash(m) and res.best.source == "pretrain"
    assert res.start in set(m.starts.tolist())
    check_trajectory(m, res.best, res.start)


def test_best_trajectory_ties_go_to_the_shorter() -> None:
    """Random walk (epsilon 1), one patient, mission protocol: every successful episode returns
    2; the kept one is the shortest of them."""
    m = GridMap(4, 1, np.zeros(4, np.uint8), starts=[0], patients=[3])
    walk = LearnerSettings(epsilon=1.0)
    res = run_environment(m, "q_learning", walk, seed=2, n_episodes=60, max_steps=40,
                          protocol="mission")  # fmt: skip
    ok = res.metrics["env_return"] == 2.0
    assert ok.sum() > 5 and len(set(res.metrics["steps"][ok])) > 1
    assert res.best.length == res.metrics["steps"][ok].min() >= 3
    shortest = np.flatnonzero(ok & (res.metrics["steps"] == res.best.length))
    assert res.best.episode == int(shortest[0])  # the first of the shortest


def test_strategies_count_steps_across_resets() -> None:
    m = SMALL.sample_seeded(0, 1)
    d = depth_first(m, step_budget=3000, learner="sarsa_lambda", seed=0)
    assert len(d.metrics) == 1 and d.total_steps == 3000
    b = breadth_first(m, leg_steps=200, step_budget=3000, learner="sarsa_lambda", seed=0)
    assert len(b.metrics) == 15 and b.total_steps == 3000
    assert np.all(b.metrics["steps"] <= 200)
    i = int(np.flatnonzero(b.metrics["first_find_step"] >= 0)[0])
    assert b.first_find_total == i * 200 + b.metrics["first_find_step"][i]
    assert 0.0 < b.fraction_found <= 1.0
    odd = breadth_first(m, leg_steps=70, step_budget=200, seed=0, protocol="mission")
    assert odd.total_steps <= 200 and odd.metrics["steps"][-1] <= 70


def test_greedy_evaluation_keeps_q() -> None:
    m = SMALL.sample_seeded(0, 0)
    trained = run_environment(m, "q_learning", seed=1, n_episodes=100, max_steps=100)
    q = trained.q.copy()
    ev = run_environment(m, trained.learner, n_episodes=5, max_steps=100, learn=False)
    assert np.array_equal(trained.q, q) and len(ev.metrics) == 5


def test_lifelong_grows_the_knowledge_base_and_uses_it() -> None:
    out = run_lifelong(SMALL, n_envs=4, learner="sarsa_lambda", seed=3, n_episodes=60,
                       max_steps=100)  # fmt: skip
    kb = out.kb
    assert len(kb) == 4 and [t.env_id for t in kb.trajectories] == [0, 1, 2, 3]
    assert len({t.map_hash for t in kb.trajectories}) == 4
    for res, t in zip(out.results, kb.trajectories, strict=True):
        assert res.best is t
        assert res.learner.sr is None or res.learner.sr.n_states == 100
    first = out.results[0].metrics
    assert np.array_equal(first["env_return"], first["shaped_return"])  # no D* yet
    assert out.results[0].learner.sr is None and out.results[1].learner.sr is not None
    later = out.results[1].metrics
    if kb.trajectories[0].length:  # H > 0 somewhere: shaped returns differ
        assert not np.array_equal(later["env_return"], later["shaped_return"])
    again = run_lifelong(SMALL, n_envs=4, learner="sarsa_lambda", seed=3, n_episodes=60,
                         max_steps=100)  # fmt: skip
    for a, b in zip(kb.trajectories, again.kb.trajectories, strict=True):
        assert np.array_equal(a.actions, b.actions) and a.env_return == b.env_return


def test_lifelong_continues_a_given_base_and_maps() -> None:
    maps = [SMALL.sample_seeded(9, k) for k in range(3)]
    kb = KnowledgeBase(10, 10)
    run_lifelong(maps, n_envs=2, use_sr=False, seed=9, kb=kb, n_episodes=10,
                 keep_learners=False)  # fmt: skip
    res = run_lifelong(maps, n_envs=1, seed=9, kb=kb, n_episodes=10, env_offset=2)
    assert len(kb) == 3 and kb.trajectories[2].env_id == 2
    assert res.results[0].best.map_hash == map_hash(maps[2])
    with pytest.raises(Exception, match="grid size"):
        run_lifelong(SMALL, n_envs=1, kb=KnowledgeBase(20, 20))


def test_dynamic_map_runs_and_reproduces() -> None:
    dyn = EnvDistribution(width=10, height=10, n_obstacles=15, dynamic=True, move_prob=0.3)
    m = dyn.sample_seeded(0, 0)
    a = run_environment(m, "dyna_q", seed=4, n_episodes=20, max_steps=100)
    b = run_environment(m, "dyna_q", seed=4, n_episodes=20, max_steps=100)
    assert a.metrics.tobytes() == b.metrics.tobytes() and np.array_equal(a.q, b.q)
