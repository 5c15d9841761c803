"""The SR heuristic, eq. (7): H(s, a, s') = R_max * D(s, a, s') / D(s), against hand-computed
values on a tiny D*."""

from __future__ import annotations

import numpy as np
import pytest

from planner.errors import UserError
from planner.knowledge import KnowledgeBase, Trajectory
from planner.learners import make_learner
from planner.sr import SRHeuristic, sr_value
from sim.grid import DOWN, LEFT, RIGHT, UP

# 3 x 2 grid:   3 4 5   (y = 1)
#               0 1 2   (y = 0)
A = ([0, 1, 2], [RIGHT, RIGHT, UP], [1, 2, 5])
B = ([0, 3, 4, 1, 2], [UP, RIGHT, DOWN, RIGHT, RIGHT], [3, 4, 1, 2, 2])  # last: bump off grid


@pytest.fixture
def sr() -> SRHeuristic:
    return SRHeuristic.from_trajectories([A, B], 3, 2)


def test_values_hand_computed(sr: SRHeuristic) -> None:
    # D(0) = 2: (0,R,1) once, (0,U,3) once -> 2 * 1/2 each
    assert sr.value(0, RIGHT, 1) == 1.0
    assert sr.value(0, UP, 3) == 1.0
    # D(1) = 2, both (1,R,2) -> 2 * 2/2
    assert sr.value(1, RIGHT, 2) == 2.0
    # D(2) = 2: (2,U,5) once, the bump (2,R,2) once
    assert sr.value(2, UP, 5) == 1.0
    assert sr.value(2, RIGHT, 2) == 1.0
    # D(3) = D(4) = 1
    assert sr.value(3, RIGHT, 4) == 2.0
    assert sr.value(4, DOWN, 1) == 2.0
    # never taken, or D(s) = 0 (state 5): H = 0
    assert sr.value(0, LEFT, 0) == 0.0
    assert sr.value(1, RIGHT, 1) == 0.0  # stayed instead of moved: another s'
    assert np.all(sr.h[5] == 0.0)
    assert list(sr.d_s) == [2, 2, 2, 1, 1, 0]


def test_table_layout_and_normalisation(sr: SRHeuristic) -> None:
    assert sr.h.shape == (6, 4, 2) and sr.h.dtype == np.float64
    assert sr.h[2, RIGHT, 0] == 1.0 and sr.h[2, RIGHT, 1] == 0.0  # k = 0 stayed, k = 1 moved
    seen = sr.d_s > 0
    assert np.allclose(sr.h[seen].sum(axis=(1, 2)), 2.0)  # sum over (a, s') = R_max


def test_numba_lookup_and_r_max(sr: SRHeuristic) -> None:
    assert sr_value(sr.h, 0, UP, 3) == 1.0
    assert sr_value(sr.h, 2, RIGHT, 2) == 1.0
    half = SRHeuristic.from_trajectories([A, B], 3, 2, r_max=1.0)
    assert half.value(1, RIGHT, 2) == 1.0


def test_learner_adds_h_to_the_environment_reward(sr: SRHeuristic) -> None:
    learner = make_learner("q_learning", 6, seed=0, sr=sr)
    learner.q[1, RIGHT] = 1.0  # greedy RIGHT at 1
    learner.start(1)
    learner.observe(2.0, 2, True)
    assert learner.env_return == 2.0 and learner.shaped_return == 4.0
    assert learner.q[1, RIGHT] == pytest.approx(1.0 + 0.05 * (4.0 - 1.0))


def test_from_knowledge_and_grid_check() -> None:
    kb = KnowledgeBase(3, 2)
    for s, a, s2 in (A, B):
        kb.add(Trajectory(s, a, s2, env_return=2.0))
    sr = SRHeuristic.from_knowledge(kb, 3, 2)
    assert sr.value(0, UP, 3) == 1.0
    with pytest.raises(UserError, match="3x2"):
        SRHeuristic.from_knowledge(kb, 4, 2)


def test_impossible_transitions_are_rejected() -> None:
    with pytest.raises(ValueError, match="neighbour"):
        SRHeuristic.from_trajectories([([0], [RIGHT], [4])], 3, 2)
    with pytest.raises(ValueError, match="off the"):
        SRHeuristic.from_trajectories([([0], [RIGHT], [6])], 3, 2)
    empty = SRHeuristic.from_trajectories([([], [], [])], 3, 2)
    assert not empty.h.any()
