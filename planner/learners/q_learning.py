"""One-step Q-learning (the paper's SR-LLRL baseline when given the SR term).

``Q(s, a) += alpha * (r + gamma * max_u Q(s', u) - Q(s, a))``; terminal transitions (see
:mod:`planner.learners.sarsa_lambda`) do not bootstrap. The next action is chosen after the
update, so a bump (``s' == s``) already sees the new value.
"""

from __future__ import annotations

import numpy as np

from planner.learners.jit import helper, kernel
from planner.learners.policy import egreedy, greedy_value
from planner.learners.settings import IV_A, IV_S, P_ALPHA, P_EPS, P_GAMMA


@helper
def q_update(q: np.ndarray, sa: int, r: float, s2: int, terminal: bool, alpha: float,
             gamma: float) -> None:  # fmt: skip
    """The Q-learning update of one pair (shared with Dyna-Q's real and simulated steps)."""
    target = r if terminal else r + gamma * greedy_value(q, s2)
    q[sa] += alpha * (target - q[sa])


@kernel
def q_learning_step(
    q: np.ndarray, rng: np.ndarray, p: np.ndarray, iv: np.ndarray, dec: np.ndarray,
    r: float, s2: int, terminal: bool, learn: bool,
) -> int:  # fmt: skip
    """One Q-learning transition from the current ``(s, a)`` in ``iv``; returns ``a'``."""
    if learn:
        q_update(q, iv[IV_S] * 4 + iv[IV_A], r, s2, terminal, p[P_ALPHA], p[P_GAMMA])
    a2 = np.int64(-1) if terminal else egreedy(q, s2, p[P_EPS] if learn else 0.0, rng, dec)
    iv[IV_S] = s2
    iv[IV_A] = a2
    return a2
