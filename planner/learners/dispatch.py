"""The two entry points every caller uses, compiled: :func:`begin` (a new episode or segment)
and :func:`step` (the outcome of the last action). They add the SR term and branch on the learner
kind to the one update rule of each learner. The compiled loop and the one-step
:class:`~planner.learners.base.Learner` both call exactly these, so they agree bit for bit.

Both take the learner state's arrays in :class:`~planner.learners.state.LearnerState` field order
(call them as ``step(*state, r, s2, terminal, learn)``). Arrays, not the namedtuple itself, cross
the calls: passing the 18-array tuple into an inlined kernel made numba keep reference-count
traffic on every member in the hot loop (measured: about 200 ns a step).
"""

from __future__ import annotations

import numpy as np

from planner.learners.dyna_q import dyna_q_step
from planner.learners.jit import kernel
from planner.learners.nstep_sarsa import nstep_flush, nstep_sarsa_step
from planner.learners.policy import egreedy
from planner.learners.q_learning import q_learning_step
from planner.learners.sarsa_lambda import sarsa_lambda_step
from planner.learners.settings import (
    DYNA_Q,
    IP_KIND,
    IP_USE_SR,
    IV_A,
    IV_NB_LEN,
    IV_S,
    NSTEP_SARSA,
    P_EPS,
    Q_LEARNING,
    SARSA_LAMBDA,
)
from planner.learners.traces import trace_reset
from planner.sr import sr_value


@kernel
def begin(
    q: np.ndarray, rng: np.ndarray, p: np.ndarray, ip: np.ndarray, iv: np.ndarray,
    fv: np.ndarray, dec: np.ndarray, h: np.ndarray,
    tr_sa: np.ndarray, tr_e: np.ndarray, tr_pos: np.ndarray,
    m_s2: np.ndarray, m_r: np.ndarray, m_term: np.ndarray, m_seen: np.ndarray,
    nb_s: np.ndarray, nb_a: np.ndarray, nb_r: np.ndarray,
    s: int, learn: bool,
) -> int:  # fmt: skip
    """Start an episode or a segment at ``s``: traces reset (Sarsa(lambda)), pending n-step
    updates flushed (bootstrapping on the last chosen pair: the previous episode was cut, not
    ended); returns the first action."""
    kind = ip[IP_KIND]
    if kind == SARSA_LAMBDA:
        trace_reset(tr_sa, tr_pos, iv, fv)
    elif kind == NSTEP_SARSA and iv[IV_NB_LEN] > 0:
        if learn:
            nstep_flush(q, p, iv, nb_s, nb_a, nb_r, iv[IV_A] >= 0)
        else:
            iv[IV_NB_LEN] = 0
    a = egreedy(q, s, p[P_EPS] if learn else 0.0, rng, dec)
    iv[IV_S] = s
    iv[IV_A] = a
    return a


@kernel
def step(
    q: np.ndarray, rng: np.ndarray, p: np.ndarray, ip: np.ndarray, iv: np.ndarray,
    fv: np.ndarray, dec: np.ndarray, h: np.ndarray,
    tr_sa: np.ndarray, tr_e: np.ndarray, tr_pos: np.ndarray,
    m_s2: np.ndarray, m_r: np.ndarray, m_term: np.ndarray, m_seen: np.ndarray,
    nb_s: np.ndarray, nb_a: np.ndarray, nb_r: np.ndarray,
    r: float, s2: int, terminal: bool, learn: bool,
) -> tuple[int, float]:  # fmt: skip
    """The outcome ``(r, s', terminal)`` of the current action: add ``H`` to the environment
    reward, update, choose the next action. Returns ``(a', shaped reward)``; ``a' = -1`` when
    terminal."""
    rn = r
    if ip[IP_USE_SR] != 0:
        rn += sr_value(h, iv[IV_S], iv[IV_A], s2)
    kind = ip[IP_KIND]
    if kind == SARSA_LAMBDA:
        a2 = sarsa_lambda_step(q, rng, p, ip, iv, fv, dec, tr_sa, tr_e, tr_pos, rn, s2,
                               terminal, learn)  # fmt: skip
    elif kind == Q_LEARNING:
        a2 = q_learning_step(q, rng, p, iv, dec, rn, s2, terminal, learn)
    elif kind == DYNA_Q:
        a2 = dyna_q_step(q, rng, p, ip, iv, dec, m_s2, m_r, m_term, m_seen, rn, s2, terminal,
                         learn)  # fmt: skip
    else:
        a2 = nstep_sarsa_step(q, rng, p, ip, iv, dec, nb_s, nb_a, nb_r, rn, s2, terminal, learn)
    return a2, rn
