"""Dyna-Q (tabular, Sutton & Barto section 8.2) with a deterministic last-seen model.

Per real transition: the Q-learning update, then the model remembers ``(s, a) -> (s', r,
terminal)`` (the last outcome seen, so moving obstacles overwrite it), then ``planning_steps``
simulated updates (default 5, :class:`~planner.learners.settings.LearnerSettings`), each on a
pair drawn uniformly among the pairs seen so far with the learner's own random stream, then the
next action. The model stores the shaped reward ``r + H`` (H depends only on ``(s, a, s')``).
Terminal outcomes (patient reached, see :mod:`planner.learners.sarsa_lambda`) do not bootstrap
in planning either. The model lives across episodes of one environment.
"""

from __future__ import annotations

import numpy as np

from planner.learners.jit import kernel
from planner.learners.policy import egreedy
from planner.learners.q_learning import q_update
from planner.learners.settings import (
    IP_PLANNING,
    IV_A,
    IV_NSEEN,
    IV_S,
    P_ALPHA,
    P_EPS,
    P_GAMMA,
)
from sim.rng import randint


@kernel
def dyna_q_step(
    q: np.ndarray, rng: np.ndarray, p: np.ndarray, ip: np.ndarray, iv: np.ndarray,
    dec: np.ndarray, m_s2: np.ndarray, m_r: np.ndarray, m_term: np.ndarray, m_seen: np.ndarray,
    r: float, s2: int, terminal: bool, learn: bool,
) -> int:  # fmt: skip
    """One real Dyna-Q transition plus its planning updates; returns ``a'``."""
    if learn:
        alpha = p[P_ALPHA]
        gamma = p[P_GAMMA]
        sa = iv[IV_S] * 4 + iv[IV_A]
        q_update(q, sa, r, s2, terminal, alpha, gamma)
        if m_s2[sa] < 0:
            m_seen[iv[IV_NSEEN]] = sa
            iv[IV_NSEEN] += 1
        m_s2[sa] = s2
        m_r[sa] = r
        m_term[sa] = 1 if terminal else 0
        n_seen = iv[IV_NSEEN]
        for _ in range(ip[IP_PLANNING]):
            psa = m_seen[np.int64(randint(rng, n_seen))]
            q_update(q, psa, m_r[psa], m_s2[psa], m_term[psa] != 0, alpha, gamma)
    a2 = np.int64(-1) if terminal else egreedy(q, s2, p[P_EPS] if learn else 0.0, rng, dec)
    iv[IV_S] = s2
    iv[IV_A] = a2
    return a2
