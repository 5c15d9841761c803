"""A plain, dense reference Sarsa(lambda) in pure Python and NumPy, for tests and measurements.

It is the textbook algorithm with a dense ``|S| x 4`` trace array decayed every step, written
independently of the numba kernels (its own epsilon-greedy, its own episode loop over
:meth:`sim.grid.GridMap.move`), drawing from the same :mod:`sim.rng` stream in the same order.
With ``cutoff = 0`` it is exact Sarsa(lambda); with ``cutoff > 0`` traces below the cut-off are
zeroed after each decay, the semantics of the sparse traces (:mod:`planner.learners.traces`).
Slow (a NumPy sweep of every pair per step): small maps only.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from planner.learners.settings import LearnerSettings
from sim.grid import GridMap
from sim.kernels import R_PATIENT
from sim.rng import randint, uniform


def egreedy_ref(q: np.ndarray, s: int, eps: float, rng: np.ndarray) -> int:
    """epsilon-greedy with uniform random tie-breaking; same draws as the kernel."""
    u = uniform(rng)
    if u < eps:
        return int(randint(rng, 4))
    row = q[s]
    ties = np.flatnonzero(row == row.max())
    if ties.size == 1:
        return int(ties[0])
    return int(ties[int(randint(rng, ties.size))])


@dataclass
class DenseSarsaLambda:
    """Dense Sarsa(lambda) with SR term ``h`` (``(S, 4, 2)`` or None)."""

    n_states: int
    settings: LearnerSettings
    rng: np.ndarray
    h: np.ndarray | None = None
    cutoff: float = 0.0

    def __post_init__(self) -> None:
        self.q = np.full((self.n_states, 4), self.settings.q_init, dtype=np.float64)
        self.e = np.zeros((self.n_states, 4), dtype=np.float64)
        self.rng = np.array(self.rng, dtype=np.uint64).copy()

    def start(self, s: int) -> int:
        self.e[:] = 0.0
        self.s = s
        self.a = egreedy_ref(self.q, s, self.settings.epsilon, self.rng)
        return self.a

    def observe(self, r: float, s2: int, terminal: bool) -> int:
        st = self.settings
        s, a = self.s, self.a
        if self.h is not None:
            r += self.h[s, a, 0 if s2 == s else 1]
        if terminal:
            a2 = -1
            target = r
        else:
            a2 = egreedy_ref(self.q, s2, st.epsilon, self.rng)
            target = r + st.gamma * self.q[s2, a2]
        delta = target - self.q[s, a]
        if st.traces == "replacing":
            self.e[s, a] = 1.0
        else:
            self.e[s, a] += 1.0
        self.q += st.alpha * delta * self.e
        self.e *= st.gamma * st.lam
        if self.cutoff > 0.0:
            self.e[self.e < self.cutoff] = 0.0
        self.s, self.a = s2, a2
        return a2


def run_reference(
    m: GridMap, learner: DenseSarsaLambda, start: int, n_episodes: int, max_steps: int
) -> tuple[list[float], list[int]]:
    """The ``paper`` protocol on a static map, in plain Python: returns per-episode environment
    returns and every action taken."""
    patients = {int(p) for p in m.patients}
    returns, actions = [], []
    for _ in range(n_episodes):
        s = start
        a = learner.start(s)
        ret = 0.0
        for _t in range(max_steps):
            actions.append(a)
            s2 = m.move(s, a)
            hit = s2 in patients
            r = R_PATIENT if hit else 0.0
            ret += r
            a2 = learner.observe(r, s2, hit)
            if hit:
                s = start
                a = learner.start(s)
            else:
                s, a = s2, a2
        returns.append(ret)
    return returns, actions
