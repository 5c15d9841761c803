"""The sparse-trace Sarsa(lambda) kernel against the plain dense reference
(:mod:`planner.learners.reference`).

Measured effect of the trace cut-off (8x8 map, 100 episodes x 100 steps, accumulating or
replacing traces): with the *same* transitions (epsilon = 1, actions independent of Q), the
relative Q error against exact Sarsa(lambda) is about 0.1 x cut-off (1e-4, the default: 8e-6;
1e-3: 1.1e-4; 1e-2: 1.1e-3). Under epsilon-greedy a different Q can flip an action, after which
runs differ: with the default the 10,000 actions here equal exact Sarsa(lambda)'s; with 1e-3
they drift apart. With the cut-off applied in both, the runs agree to rounding (1e-15).
"""

from __future__ import annotations

import numpy as np
import pytest

from planner.learners import LearnerSettings, make_learner
from planner.learners.reference import DenseSarsaLambda, run_reference
from planner.learners.traces import active_traces
from planner.sr import SRHeuristic
from sim.generator import EnvDistribution
from sim.grid import RIGHT, UP
from sim.rng import seed_state

N_EP, STEPS = 60, 100


@pytest.fixture(scope="module")
def env():
    m = EnvDistribution(width=8, height=8, n_obstacles=12, n_patients=2).sample_seeded(1, 0)
    sr = SRHeuristic.from_trajectories([([9, 10, 11], [RIGHT, RIGHT, UP], [10, 11, 19])], 8, 8)
    return m, int(m.starts[0]), sr


@pytest.mark.parametrize("traces", ["accumulating", "replacing"])
@pytest.mark.parametrize("cutoff", [0.0, 1e-4, 1e-3])
@pytest.mark.parametrize("use_sr", [False, True])
def test_sparse_matches_dense_with_the_same_cutoff(env, traces, cutoff, use_sr) -> None:
    """Same seed: the same actions all along (so the same greedy policy) and Q within 1e-12."""
    m, start, sr = env
    s = LearnerSettings(traces=traces, trace_cutoff=cutoff)
    fast = make_learner("sarsa_lambda", m.n_states, s, rng=seed_state(5), sr=sr if use_sr else None)
    dense = DenseSarsaLambda(m.n_states, s, seed_state(5), h=sr.h if use_sr else None,
                             cutoff=cutoff)  # fmt: skip
    ret_f, act_f = run_reference(m, fast, start, N_EP, STEPS)
    ret_d, act_d = run_reference(m, dense, start, N_EP, STEPS)
    assert sum(ret_d) > 0
    assert act_f == act_d
    assert ret_f == ret_d
    assert np.abs(fast.q - dense.q).max() <= 1e-12
    assert np.array_equal(fast.q.argmax(axis=1), dense.q.argmax(axis=1))


@pytest.mark.parametrize("traces", ["accumulating", "replacing"])
def test_cutoff_effect_on_q_is_bounded(env, traces) -> None:
    """The default cut-off (1e-4) against exact Sarsa(lambda) on identical transitions."""
    m, start, _ = env
    walk = dict(traces=traces, epsilon=1.0)
    fast = make_learner("sarsa_lambda", m.n_states, LearnerSettings(**walk), rng=seed_state(5))
    exact = DenseSarsaLambda(m.n_states, LearnerSettings(trace_cutoff=0.0, **walk), seed_state(5))
    _, act_f = run_reference(m, fast, start, 100, STEPS)
    _, act_x = run_reference(m, exact, start, 100, STEPS)
    assert act_f == act_x  # epsilon = 1: the transitions do not depend on Q
    rel = np.abs(fast.q - exact.q).max() / np.abs(exact.q).max()
    assert 0.0 < rel < 1e-4  # measured 8e-6


def test_traces_stay_sparse_and_reset_clears_them(env) -> None:
    """Live traces stay within the documented bound (about 53 with the default cut-off) and a
    new segment leaves none."""
    m, start, _ = env
    s = LearnerSettings(epsilon=1.0)
    learner = make_learner("sarsa_lambda", m.n_states, s, rng=seed_state(2))
    st = learner.state
    a = learner.start(start)
    cur = start
    most = 0
    for _ in range(3000):
        cur = m.move(cur, a)
        a = learner.observe(0.5, cur, False)  # r != 0: every step walks the list
        most = max(most, len(active_traces(st.tr_sa, st.tr_e, st.iv, st.fv, s.trace_cutoff)))
    assert 10 < most <= 54
    assert st.tr_sa.shape[0] == s.trace_capacity(m.n_states) < 4 * m.n_states
    learner.start(start)
    assert st.iv[2] == 0 and np.all(st.tr_pos == -1)


def test_default_cutoff_follows_exact_sarsa_lambda(env) -> None:
    """Under epsilon-greedy (0.1) the default cut-off takes the same actions as exact
    Sarsa(lambda) over these 6,000 steps."""
    m, start, sr = env
    fast = make_learner("sarsa_lambda", m.n_states, LearnerSettings(), rng=seed_state(5), sr=sr)
    exact = DenseSarsaLambda(m.n_states, LearnerSettings(trace_cutoff=0.0), seed_state(5), h=sr.h)
    _, act_f = run_reference(m, fast, start, N_EP, STEPS)
    _, act_x = run_reference(m, exact, start, N_EP, STEPS)
    assert act_f == act_x
    assert np.abs(fast.q - exact.q).max() / np.abs(exact.q).max() < 1e-4
