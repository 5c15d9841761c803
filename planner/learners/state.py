"""The learner state: a namedtuple of numpy arrays that numba kernels read and write in place.

One state object is shared by the compiled episode loop and the one-step :class:`Learner`, which
is why both give the same run bit for bit. Arrays a learner kind does not use are allocated empty,
so e.g. Q-learning on a 1000x1000 grid holds only its Q-table.

Fields:

- ``q``: ``float64[S*4]``, the Q-table, flat (``q[s*4 + a]``); :attr:`Learner.q` is its
  ``(S, 4)`` view.
- ``rng``: ``uint64[4]``, the learner's :mod:`sim.rng` stream (exploration, ties, Dyna-Q samples).
- ``p`` / ``ip``: parameters (see :mod:`planner.learners.settings`); ``iv`` / ``fv``: mutable
  scalars (current state and action, trace and model counters, trace scale).
- ``dec``: the last decision (4 Q values, the exploration draw, explored?, tie index, action).
- ``h``: the SR table ``float64[S, 4, 2]`` (empty ``(0, 4, 2)`` without SR); shared, read-only.
- ``tr_sa`` / ``tr_e`` / ``tr_pos``: the sparse eligibility traces (:mod:`~.traces`).
- ``m_s2`` / ``m_r`` / ``m_term`` / ``m_seen``: Dyna-Q's last-seen model (:mod:`~.dyna_q`).
- ``nb_s`` / ``nb_a`` / ``nb_r``: n-step Sarsa's ring buffer (:mod:`~.nstep_sarsa`).
"""

from __future__ import annotations

from collections import namedtuple

import numpy as np

from planner.learners.settings import (
    DYNA_Q,
    FV_SCALE,
    IV_A,
    IV_S,
    N_DEC,
    N_FV,
    N_IV,
    NSTEP_SARSA,
    SARSA_LAMBDA,
    LearnerSettings,
)

LearnerState = namedtuple(
    "LearnerState",
    [
        "q", "rng", "p", "ip", "iv", "fv", "dec", "h",
        "tr_sa", "tr_e", "tr_pos",
        "m_s2", "m_r", "m_term", "m_seen",
        "nb_s", "nb_a", "nb_r",
    ],
)  # fmt: skip

# Arrays that make up the resumable state (everything but the shared SR table).
STATE_FIELDS = tuple(f for f in LearnerState._fields if f != "h")

EMPTY_H = np.zeros((0, 4, 2), dtype=np.float64)


def new_state(
    kind: int,
    n_states: int,
    settings: LearnerSettings,
    rng: np.ndarray,
    h: np.ndarray | None,
) -> LearnerState:
    """Allocate a fresh state: Q at ``q_init``, no traces, empty model and buffer."""
    use_sr = h is not None
    if use_sr and (h.shape != (n_states, 4, 2) or h.dtype != np.float64):
        raise ValueError(f"SR table has shape {h.shape}, expected ({n_states}, 4, 2) float64")
    p, ip = settings.param_arrays(kind, use_sr)
    n_sa = 4 * n_states
    iv = np.zeros(N_IV, dtype=np.int64)
    iv[IV_S] = -1
    iv[IV_A] = -1
    fv = np.zeros(N_FV, dtype=np.float64)
    fv[FV_SCALE] = 1.0
    if kind == SARSA_LAMBDA:
        cap = settings.trace_capacity(n_states)
        tr_sa = np.zeros(cap, dtype=np.int64)
        tr_e = np.zeros(cap, dtype=np.float64)
        tr_pos = np.full(n_sa, -1, dtype=np.int32)
    else:
        tr_sa, tr_e, tr_pos = np.zeros(0, np.int64), np.zeros(0), np.zeros(0, np.int32)
    if kind == DYNA_Q:
        m_s2 = np.full(n_sa, -1, dtype=np.int32)  # int32: 4M pairs at 1000x1000
        m_r = np.zeros(n_sa, dtype=np.float64)
        m_term = np.zeros(n_sa, dtype=np.uint8)
        m_seen = np.zeros(n_sa, dtype=np.int32)
    else:
        m_s2, m_r = np.zeros(0, np.int32), np.zeros(0)
        m_term, m_seen = np.zeros(0, np.uint8), np.zeros(0, np.int32)
    nb = settings.n + 1 if kind == NSTEP_SARSA else 0
    return LearnerState(
        q=np.full(n_sa, settings.q_init, dtype=np.float64),
        rng=np.array(rng, dtype=np.uint64).copy(),
        p=p,
        ip=ip,
        iv=iv,
        fv=fv,
        dec=np.zeros(N_DEC, dtype=np.float64),
        h=EMPTY_H if h is None else h,
        tr_sa=tr_sa,
        tr_e=tr_e,
        tr_pos=tr_pos,
        m_s2=m_s2,
        m_r=m_r,
        m_term=m_term,
        m_seen=m_seen,
        nb_s=np.zeros(nb, dtype=np.int64),
        nb_a=np.zeros(nb, dtype=np.int64),
        nb_r=np.zeros(nb, dtype=np.float64),
    )


def state_nbytes(st: LearnerState) -> int:
    """Bytes held by the state's own arrays (the shared SR table not included)."""
    return int(sum(getattr(st, f).nbytes for f in STATE_FIELDS))
