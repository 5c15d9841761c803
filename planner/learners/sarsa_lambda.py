"""Sarsa(lambda), as the paper's equations (10)-(11) state (SR Sarsa(lambda) with the SR term).

Per transition ``(s, a, r, s')`` with the next action ``a'`` already chosen epsilon-greedily::

    delta   = r + gamma * Q(s', a') - Q(s, a)        (r = r_env + H(s, a, s') with SR)
    e(s, a) = e(s, a) + 1     (accumulating; e(s, a) = 1 when replacing)
    Q      += alpha * delta * e                      for every (s, a)
    e      *= gamma * lambda                         for every (s, a)

so a pair's trace is ``gamma*lambda*e + 1`` at each visit, as eq. (11) writes it.

Decisions where the paper is silent (DESIGN.md):

- The target is on-policy, ``Q(s', a')`` (not ``max Q(s', .)`` as in the authors' code), and Q
  starts at 0 (``q_init`` is an option).
- **Terminal transitions do not bootstrap** (``delta = r - Q(s, a)``): reaching a patient in
  the ``paper`` protocol (a *segment end*: the drone is taken back to the episode's start cell)
  and finding the last patient in ``mission``. After a terminal transition the caller starts a
  new segment with :func:`~planner.learners.dispatch.begin`, which **resets the traces**: the
  jump back to the start is not a move the drone made, so credit must not flow across it.
- An episode cut by its step limit is *not* terminal: the last update bootstraps on the action
  chosen at the last state, and the next episode's ``begin`` resets the traces.
- Traces are sparse with a cut-off (see :mod:`planner.learners.traces`).
"""

from __future__ import annotations

import numpy as np

from planner.learners.jit import kernel
from planner.learners.policy import egreedy
from planner.learners.settings import (
    IP_REPLACING,
    IV_A,
    IV_S,
    P_ALPHA,
    P_CUTOFF,
    P_EPS,
    P_GAMMA,
    P_LAM,
)
from planner.learners.traces import trace_decay, trace_sweep, trace_visit


@kernel
def sarsa_lambda_update(
    q: np.ndarray, p: np.ndarray, ip: np.ndarray, iv: np.ndarray, fv: np.ndarray,
    tr_sa: np.ndarray, tr_e: np.ndarray, tr_pos: np.ndarray,
    r: float, s2: int, a2: int, terminal: bool, learn: bool,
) -> None:  # fmt: skip
    """The update of one transition from the current ``(s, a)`` in ``iv`` to ``(s2, a2)``, the
    next action already chosen (``a2`` ignored if terminal), then ``iv`` moves to ``(s2, a2)``.
    Apart from the step so the explorer, which picks ``a'`` its own way, shares it."""
    s = iv[IV_S]
    a = iv[IV_A]
    if learn:
        if terminal:
            target = r
        else:
            target = r + p[P_GAMMA] * q[s2 * 4 + a2]
        sa = s * 4 + a
        delta = target - q[sa]
        cutoff = p[P_CUTOFF]
        trace_visit(sa, tr_sa, tr_e, tr_pos, iv, fv, ip[IP_REPLACING] != 0, cutoff)
        if delta != 0.0:  # a zero TD error changes no Q value: skip the walk over the traces
            trace_sweep(q, p[P_ALPHA] * delta, tr_sa, tr_e, tr_pos, iv, fv, cutoff)
        trace_decay(p[P_GAMMA] * p[P_LAM], tr_sa, tr_e, tr_pos, iv, fv, cutoff)
    iv[IV_S] = s2
    iv[IV_A] = a2


@kernel
def sarsa_lambda_step(
    q: np.ndarray, rng: np.ndarray, p: np.ndarray, ip: np.ndarray, iv: np.ndarray,
    fv: np.ndarray, dec: np.ndarray, tr_sa: np.ndarray, tr_e: np.ndarray, tr_pos: np.ndarray,
    r: float, s2: int, terminal: bool, learn: bool,
) -> int:  # fmt: skip
    """One Sarsa(lambda) transition from the current ``(s, a)`` in ``iv``; returns ``a'`` (-1 if
    terminal)."""
    if terminal:
        a2 = np.int64(-1)
    else:
        a2 = egreedy(q, s2, p[P_EPS] if learn else 0.0, rng, dec)
    sarsa_lambda_update(q, p, ip, iv, fv, tr_sa, tr_e, tr_pos, r, s2, a2, terminal, learn)
    return a2
