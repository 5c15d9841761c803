"""Tabular learners: Sarsa(lambda), Q-learning, Dyna-Q, n-step Sarsa, each with and without
the SR term (SR Sarsa(lambda), SR-LLRL, SR Dyna-Q, SR MS Sarsa).

One numba update kernel per learner (``sarsa_lambda.py``, ``q_learning.py``, ``dyna_q.py``,
``nstep_sarsa.py``) serves both the compiled episode loop (:mod:`planner.learners.loop`) and the
one-step :class:`~planner.learners.base.Learner` (docs/INTERFACES.md).
"""

from __future__ import annotations

from typing import Any

import numpy as np

from planner.errors import user_error
from planner.learners.base import Learner
from planner.learners.settings import (
    DYNA_Q,
    NSTEP_SARSA,
    Q_LEARNING,
    SARSA_LAMBDA,
    LearnerSettings,
)
from sim.rng import seed_state

# name -> kind code
LEARNERS: dict[str, int] = {
    "sarsa_lambda": SARSA_LAMBDA,
    "q_learning": Q_LEARNING,
    "dyna_q": DYNA_Q,
    "nstep_sarsa": NSTEP_SARSA,
}

# the paper's names, with and without the SR term
PAPER_NAMES: dict[str, tuple[str, str]] = {
    "sarsa_lambda": ("Sarsa(lambda)", "SR Sarsa(lambda)"),
    "q_learning": ("Q-learning", "SR-LLRL"),
    "dyna_q": ("Dyna-Q", "SR Dyna-Q"),
    "nstep_sarsa": ("MS Sarsa", "SR MS Sarsa"),
}

# The explorer, SR Sarsa(lambda) + directed exploration (planner/learners/explorer.py,
# docs/EXPLORER.md). Registered apart from LEARNERS: it runs its own compiled loop
# (explorer.run_flight), not loop.run_episodes, so the LEARNERS-wide loop tests do not apply.
EXPLORERS: tuple[str, ...] = ("explorer",)
PAPER_NAMES["explorer"] = ("Sarsa(lambda)+explore", "SR Sarsa(lambda)+explore")


def learner_kind(name: str) -> int:
    """The kind code of a learner name; unknown names are a :class:`UserError`."""
    if name not in LEARNERS:
        raise user_error(
            "learner", "name", f"unknown learner {name!r}; choose from {list(LEARNERS)}"
        )
    return LEARNERS[name]


def make_learner(
    name: str,
    n_states: int,
    settings: LearnerSettings | None = None,
    seed: int | None = None,
    sr: Any = None,
    rng: np.ndarray | None = None,
    learn: bool = True,
) -> Learner:
    """A fresh learner. Its random stream is ``rng`` (a :mod:`sim.rng` state, copied) or
    ``seed_state(seed)``; ``sr`` is an :class:`planner.sr.SRHeuristic` (or its ``h`` table)."""
    if name in EXPLORERS:  # an ExplorerLearner (same one-step interface, plus sense())
        from planner.learners.explorer import make_explorer

        return make_explorer(n_states, settings, seed, sr, rng, learn)  # type: ignore[return-value]
    kind = learner_kind(name)
    if rng is None:
        if seed is None:
            raise ValueError("make_learner needs a seed or an rng state")
        rng = seed_state(seed)
    return Learner(kind, name, n_states, settings or LearnerSettings(), rng, sr=sr, learn=learn)


__all__ = ["LEARNERS", "PAPER_NAMES", "Learner", "LearnerSettings", "learner_kind", "make_learner"]
