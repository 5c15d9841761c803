"""n-step Sarsa (the paper's MS Sarsa, n = 5; Sutton & Barto section 7.2).

Transitions wait in a ring buffer of ``(s, a, r)`` (``nb_s``, ``nb_a``, ``nb_r``, ``n + 1``
slots); once ``n`` are held, the oldest pair is updated towards
``G = r_1 + gamma r_2 + ... + gamma^(n-1) r_n + gamma^n Q(s_n, a_n)``.

- A terminal transition (patient reached, see :mod:`planner.learners.sarsa_lambda`) flushes the
  buffer without bootstrapping.
- An episode cut by its step limit is not terminal: the next ``begin`` (new episode) flushes
  what is left, bootstrapping on the last chosen ``(s, a)`` (the truncated n-step return).
"""

from __future__ import annotations

import numpy as np

from planner.learners.jit import helper, kernel
from planner.learners.policy import egreedy
from planner.learners.settings import (
    IP_N,
    IV_A,
    IV_NB_HEAD,
    IV_NB_LEN,
    IV_S,
    P_ALPHA,
    P_EPS,
    P_GAMMA,
)


@helper
def _update_oldest(q: np.ndarray, p: np.ndarray, iv: np.ndarray, nb_s: np.ndarray,
                   nb_a: np.ndarray, nb_r: np.ndarray, boot: float) -> None:  # fmt: skip
    """Update the oldest buffered pair towards its discounted buffered rewards plus
    ``gamma^len * boot``, then pop it."""
    gamma = p[P_GAMMA]
    cap = nb_s.shape[0]
    head = iv[IV_NB_HEAD]
    length = iv[IV_NB_LEN]
    g = 0.0
    disc = 1.0
    i = head
    for _ in range(length):
        g += disc * nb_r[i]
        disc *= gamma
        i += 1
        if i == cap:  # wrap without an integer division (a % per term cost ~30 % of a step)
            i = 0
    sa = nb_s[head] * 4 + nb_a[head]
    q[sa] += p[P_ALPHA] * (g + disc * boot - q[sa])
    head += 1
    iv[IV_NB_HEAD] = 0 if head == cap else head
    iv[IV_NB_LEN] = length - 1


@kernel
def nstep_flush(q: np.ndarray, p: np.ndarray, iv: np.ndarray, nb_s: np.ndarray,
                nb_a: np.ndarray, nb_r: np.ndarray, bootstrap: bool) -> None:  # fmt: skip
    """Update every buffered pair; bootstrap on the current ``(s, a)`` in ``iv`` if asked."""
    while iv[IV_NB_LEN] > 0:
        boot = q[iv[IV_S] * 4 + iv[IV_A]] if bootstrap else 0.0
        _update_oldest(q, p, iv, nb_s, nb_a, nb_r, boot)
    iv[IV_NB_HEAD] = 0


@kernel
def nstep_sarsa_step(
    q: np.ndarray, rng: np.ndarray, p: np.ndarray, ip: np.ndarray, iv: np.ndarray,
    dec: np.ndarray, nb_s: np.ndarray, nb_a: np.ndarray, nb_r: np.ndarray,
    r: float, s2: int, terminal: bool, learn: bool,
) -> int:  # fmt: skip
    """One n-step Sarsa transition from the current ``(s, a)`` in ``iv``; returns ``a'``."""
    a2 = np.int64(-1) if terminal else egreedy(q, s2, p[P_EPS] if learn else 0.0, rng, dec)
    if learn:
        cap = nb_s.shape[0]
        tail = iv[IV_NB_HEAD] + iv[IV_NB_LEN]
        if tail >= cap:
            tail -= cap
        nb_s[tail] = iv[IV_S]
        nb_a[tail] = iv[IV_A]
        nb_r[tail] = r
        iv[IV_NB_LEN] += 1
        iv[IV_S] = s2
        iv[IV_A] = a2
        if terminal:
            nstep_flush(q, p, iv, nb_s, nb_a, nb_r, False)
        elif iv[IV_NB_LEN] == ip[IP_N]:
            _update_oldest(q, p, iv, nb_s, nb_a, nb_r, q[s2 * 4 + a2])
    iv[IV_S] = s2
    iv[IV_A] = a2
    return a2
