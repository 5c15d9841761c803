"""The shaping-reward (SR) heuristic of the paper, eq. (7), built from a knowledge base.

``H(s, a, s') = (1 - gamma) V_max D(s, a, s') / D(s)`` with ``V_max = R_max / (1 - gamma)``, i.e.
``H = R_max * D(s, a, s') / D(s)``: the fraction of the experts' transitions out of ``s`` that took
action ``a`` and landed in ``s'``, scaled by ``R_max`` (2). Definitions (DESIGN.md):

- ``D*`` holds one trajectory per earlier environment or flight: its best one (highest
  environment return, ties to the shorter), see :mod:`planner.knowledge`.
- ``D(s)`` counts the transitions of ``D*`` that leave ``s`` (each ``(s, a, s')`` tuple counts
  once for its ``s``), ``D(s, a, s')`` the transitions equal to ``(s, a, s')``. So
  ``sum over (a, s') of H(s, a, s') = R_max`` wherever ``D(s) > 0``, and ``H = 0`` where
  ``D(s) = 0``.
- Since a move either stays put (bump) or reaches the one neighbour in direction ``a``, ``s'``
  is coded by ``k``: the table is ``h[s, a, k]``, ``k = 0`` for ``s' == s``, ``k = 1`` for moved.
  A transition in ``D*`` whose ``s'`` is neither is impossible on the grid and rejected.
- The shaped reward is ``r_new = r + H(s, a, s')``; learners add it themselves
  (:mod:`planner.learners.dispatch`).
"""

from __future__ import annotations

from collections.abc import Iterable
from dataclasses import dataclass

import numpy as np

from sim.grid import DX, DY
from sim.jit import njit

R_MAX = 2.0


@njit(inline="always")
def sr_value(h: np.ndarray, s: int, a: int, s2: int) -> float:
    """``H(s, a, s')`` from the table ``h[s, a, k]`` (``k = 0`` stayed put, ``k = 1`` moved)."""
    return h[s, a, 0 if s2 == s else 1]


@dataclass(frozen=True)
class SRHeuristic:
    """The table ``h`` (``float64[W*H, 4, 2]``) and the counts it came from."""

    width: int
    height: int
    h: np.ndarray
    d_s: np.ndarray  # D(s), int64[S]
    r_max: float = R_MAX

    @classmethod
    def from_trajectories(
        cls,
        trajectories: Iterable[tuple[np.ndarray, np.ndarray, np.ndarray]],
        width: int,
        height: int,
        r_max: float = R_MAX,
    ) -> SRHeuristic:
        """From ``(states, actions, next_states)`` triples of int arrays."""
        n = width * height
        # counts D(s, a, k), turned into H in place: at 1000x1000 the table is 64 MB and a
        # second one (separate counts) would double the peak memory of an SR run
        h = np.zeros((n, 4, 2), dtype=np.float64)
        for states, actions, next_states in trajectories:
            s = np.asarray(states, dtype=np.int64)
            a = np.asarray(actions, dtype=np.int64)
            s2 = np.asarray(next_states, dtype=np.int64)
            if not (s.shape == a.shape == s2.shape):
                raise ValueError("states, actions and next_states differ in length")
            if s.size == 0:
                continue
            if s.min() < 0 or s.max() >= n or s2.min() < 0 or s2.max() >= n:
                raise ValueError(f"a state is off the {width}x{height} grid")
            if a.min() < 0 or a.max() > 3:
                raise ValueError("an action is outside 0..3")
            moved = s2 != s
            nx = s % width + DX[a]
            ny = s // width + DY[a]
            if np.any(moved & (ny * width + nx != s2)):
                raise ValueError("a transition moves to a cell that is not the action's neighbour")
            np.add.at(h, (s, a, moved.astype(np.int64)), 1.0)
        d_s = h.sum(axis=(1, 2)).astype(np.int64)  # exact: counts are small integers
        h *= r_max
        np.divide(h, d_s[:, None, None], out=h, where=d_s[:, None, None] > 0)
        return cls(width=width, height=height, h=h, d_s=d_s, r_max=r_max)

    @classmethod
    def from_knowledge(cls, kb, width: int, height: int, r_max: float = R_MAX) -> SRHeuristic:
        """From every trajectory of a :class:`planner.knowledge.KnowledgeBase`."""
        kb.check_grid(width, height)
        return cls.from_trajectories(
            ((t.states, t.actions, t.next_states) for t in kb.trajectories), width, height, r_max
        )

    def value(self, s: int, a: int, s2: int) -> float:
        """``H(s, a, s')``."""
        return float(self.h[s, a, 0 if s2 == s else 1])

    @property
    def n_states(self) -> int:
        return self.width * self.height
