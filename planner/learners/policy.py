"""epsilon-greedy action selection with uniform random tie-breaking (numba).

Draw order, fixed because checkpoints and replays depend on it: one uniform ``u`` always; if
``u < epsilon`` one ``randint(4)`` for the random action; otherwise, when several actions share
the maximal Q value, one ``randint(k)`` picks among the ``k`` tied actions (in action order).
Taking the first maximum instead would never leave the start of a zero-initialised Q-table.
"""

from __future__ import annotations

import numpy as np

from planner.learners.jit import helper, kernel
from planner.learners.settings import DEC_ACTION, DEC_EXPLORED, DEC_Q0, DEC_TIE, DEC_U
from sim.rng import randint, uniform


@helper
def greedy_value(q: np.ndarray, s: int) -> float:
    """``max_a Q(s, a)``."""
    b = s * 4
    m = q[b]
    for k in range(1, 4):
        if q[b + k] > m:
            m = q[b + k]
    return m


@kernel
def egreedy(q: np.ndarray, s: int, eps: float, rng: np.ndarray, dec: np.ndarray) -> int:
    """An epsilon-greedy action at ``s``; records the decision in ``dec``."""
    b = s * 4
    u = uniform(rng)
    m = q[b]
    for k in range(4):
        dec[DEC_Q0 + k] = q[b + k]
        if q[b + k] > m:
            m = q[b + k]
    dec[DEC_U] = u
    if u < eps:
        a = np.int64(randint(rng, 4))
        dec[DEC_EXPLORED] = 1.0
        dec[DEC_TIE] = -1.0
    else:
        dec[DEC_EXPLORED] = 0.0
        n_max = 0
        for k in range(4):
            if q[b + k] == m:
                n_max += 1
        if n_max == 1:
            pick = np.int64(0)
            dec[DEC_TIE] = -1.0
        else:
            pick = np.int64(randint(rng, n_max))
            dec[DEC_TIE] = pick
        a = np.int64(0)
        for k in range(4):
            if q[b + k] == m:
                if pick == 0:
                    a = k
                    break
                pick -= 1
    dec[DEC_ACTION] = a
    return a
