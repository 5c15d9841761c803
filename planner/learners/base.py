"""The one-step learner interface: the flight loop drives a learner one action at a time.

:class:`Learner` is small on purpose: it owns a :class:`~planner.learners.state.LearnerState` and
calls the compiled :func:`~planner.learners.dispatch.begin` / :func:`~.dispatch.step`, the same
kernels the compiled episode loop uses. Learner kinds differ only in their update kernel
(``sarsa_lambda.py``, ``q_learning.py``, ``dyna_q.py``, ``nstep_sarsa.py``).
"""

from __future__ import annotations

from typing import Any

import numpy as np

from planner.learners.dispatch import begin as _begin
from planner.learners.dispatch import step as _step
from planner.learners.settings import (
    DEC_ACTION,
    DEC_EXPLORED,
    DEC_Q0,
    DEC_TIE,
    DEC_U,
    IV_A,
    IV_S,
    LearnerSettings,
)
from planner.learners.state import STATE_FIELDS, LearnerState, new_state


class Learner:
    """A tabular learner over ``n_states`` cells and 4 actions.

    ``start(s)`` begins an episode or segment and returns the first action; ``observe(r, s2,
    terminal)`` reports the outcome of the last action (``r`` the *environment* reward; the SR
    term is added here when an SR table is given) and returns the next action, or -1 when
    terminal (call ``start`` again). ``learn = False`` freezes Q and acts greedily (random ties).
    """

    name: str = ""

    def __init__(
        self,
        kind: int,
        name: str,
        n_states: int,
        settings: LearnerSettings,
        rng: np.ndarray,
        sr: Any = None,
        learn: bool = True,
    ) -> None:
        h = None if sr is None else (sr.h if hasattr(sr, "h") else np.asarray(sr))
        self.kind = kind
        self.name = name
        self.n_states = int(n_states)
        self.settings = settings
        self.sr = sr
        self.learn = bool(learn)
        self.state: LearnerState = new_state(kind, self.n_states, settings, rng, h)
        self.env_return = 0.0  # since the last start() of an episode (see reset_returns)
        self.shaped_return = 0.0

    # -- the one-step interface --------------------------------------------------------------
    def start(self, s: int) -> int:
        """A new episode or segment at ``s``: traces reset; the first action."""
        self._check_state(s)
        return int(_begin(*self.state, int(s), self.learn))

    def observe(self, r: float, s2: int, terminal: bool) -> int:
        """Outcome of the last action; updates and returns the next action (-1 if terminal)."""
        if self.state.iv[IV_A] < 0:
            raise RuntimeError("observe() without an action in flight: call start() first")
        self._check_state(s2)
        a2, rn = _step(*self.state, float(r), int(s2), bool(terminal), self.learn)
        self.env_return += float(r)
        self.shaped_return += float(rn)
        return int(a2)

    def reset_returns(self) -> None:
        """Zero the running environment and shaped returns (call at an episode start)."""
        self.env_return = 0.0
        self.shaped_return = 0.0

    # -- inspection --------------------------------------------------------------------------
    @property
    def q(self) -> np.ndarray:
        """The Q-table, ``float64[S, 4]`` (a view: writes change the learner)."""
        return self.state.q.reshape(self.n_states, 4)

    @property
    def current(self) -> tuple[int, int]:
        """The current ``(s, a)`` (-1 when none)."""
        return int(self.state.iv[IV_S]), int(self.state.iv[IV_A])

    @property
    def last_decision(self) -> dict[str, Any]:
        """The last action choice: the 4 Q values it saw, the exploration draw ``u_explore``,
        ``explored`` (``u < epsilon``), ``tie`` (index among tied maxima, -1 if none) and the
        action."""
        d = self.state.dec
        return {
            "q": [float(x) for x in d[DEC_Q0 : DEC_Q0 + 4]],
            "u_explore": float(d[DEC_U]),
            "explored": bool(d[DEC_EXPLORED]),
            "tie": int(d[DEC_TIE]),
            "action": int(d[DEC_ACTION]),
        }

    def greedy_action(self, s: int) -> int:
        """The first maximal action at ``s`` (no randomness; for display)."""
        return int(np.argmax(self.q[s]))

    # -- checkpoints -------------------------------------------------------------------------
    def get_state(self) -> dict[str, Any]:
        """Everything needed to resume bit for bit: copies of all state arrays, the running
        returns, name and settings. The SR table is not included (rebuild it from the KB)."""
        out: dict[str, Any] = {f: getattr(self.state, f).copy() for f in STATE_FIELDS}
        out["name"] = self.name
        out["settings"] = self.settings.to_dict()
        out["env_return"] = self.env_return
        out["shaped_return"] = self.shaped_return
        out["learn"] = self.learn
        return out

    def set_state(self, d: dict[str, Any]) -> None:
        """Restore a :meth:`get_state` snapshot (same learner kind and grid)."""
        if d.get("name", self.name) != self.name:
            raise ValueError(f"state is for learner {d.get('name')!r}, not {self.name!r}")
        for f in STATE_FIELDS:
            dst = getattr(self.state, f)
            src = np.asarray(d[f])
            if src.shape != dst.shape:
                raise ValueError(f"state field {f} has shape {src.shape}, expected {dst.shape}")
            np.copyto(dst, src.astype(dst.dtype, copy=False))
        self.env_return = float(d.get("env_return", 0.0))
        self.shaped_return = float(d.get("shaped_return", 0.0))
        self.learn = bool(d.get("learn", self.learn))

    def _check_state(self, s: int) -> None:
        if not 0 <= int(s) < self.n_states:
            raise ValueError(f"state {s} is outside 0..{self.n_states - 1}")
