"""Learner hyperparameters and the small integer codes the numba kernels use.

The kernels take no Python objects: settings travel as two arrays (``p`` floats, ``ip`` ints)
indexed by the constants below, and mutable scalars live in ``iv`` / ``fv`` arrays of the learner
state (see :mod:`planner.learners.state`).
"""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass

import numpy as np

from planner.errors import user_error

# Learner kinds (the dispatch code of planner.learners.dispatch).
SARSA_LAMBDA = 0
Q_LEARNING = 1
DYNA_Q = 2
NSTEP_SARSA = 3

# p: float parameters
P_ALPHA, P_EPS, P_GAMMA, P_LAM, P_CUTOFF = range(5)
N_P = 5
# ip: integer parameters
IP_KIND, IP_REPLACING, IP_N, IP_PLANNING, IP_USE_SR = range(5)
N_IP = 5
# iv: mutable integer scalars
IV_S, IV_A, IV_NTR, IV_NSEEN, IV_NB_LEN, IV_NB_HEAD = range(6)
N_IV = 6
# fv: mutable float scalars
FV_SCALE = 0
N_FV = 1
# dec: the last action decision
DEC_Q0, DEC_U, DEC_EXPLORED, DEC_TIE, DEC_ACTION = 0, 4, 5, 6, 7
N_DEC = 8

TRACE_KINDS = ("accumulating", "replacing")

# Default trace cut-off: a trace whose value falls below this counts as 0 and leaves the active
# list. With gamma*lambda = 0.81 a trace lives at most about 53 steps after its last visit.
# Measured (benchmarks/bench_trace_cutoff.py): on identical transitions the relative Q error
# against exact Sarsa(lambda) is about 0.1 x cut-off (1e-4: 8e-6), while the speed is the same
# from 1e-2 to 1e-5 (the walk over ~50 cached traces is cheap next to the step itself), so the
# accurate end is free: 1e-4. With it the epsilon-greedy runs of tests/test_learners_reference.py
# take the same 10,000 actions as exact Sarsa(lambda); with 1e-3 they drift apart after a while.
DEFAULT_TRACE_CUTOFF = 1e-4


@dataclass(frozen=True)
class LearnerSettings:
    """Hyperparameters of every learner (paper defaults: alpha 0.05, epsilon 0.1, gamma 0.9,
    lambda 0.9, n 5).

    - ``planning_steps``: Dyna-Q simulated updates per real step. The paper does not give it;
      we use 5 (a common textbook value; Sutton & Barto's maze shows most of the gain by 5).
    - ``traces``: ``"accumulating"`` (``e <- gamma*lambda*e + 1``, the paper's default) or
      ``"replacing"`` (``e <- 1``, the ablation).
    - ``q_init``: initial Q value. The paper starts at 0; optimistic values are an option only.
    - ``trace_cutoff``: traces below it count as 0 (see :mod:`planner.learners.traces`); 0 keeps
      every trace (exact Sarsa(lambda), slower on long episodes).
    """

    alpha: float = 0.05
    epsilon: float = 0.1
    gamma: float = 0.9
    lam: float = 0.9
    n: int = 5
    planning_steps: int = 5
    traces: str = "accumulating"
    q_init: float = 0.0
    trace_cutoff: float = DEFAULT_TRACE_CUTOFF

    def __post_init__(self) -> None:
        src = "learner settings"
        checks = (
            ("alpha", 0.0 < self.alpha <= 1.0, "must be in (0, 1]"),
            ("epsilon", 0.0 <= self.epsilon <= 1.0, "must be in [0, 1]"),
            ("gamma", 0.0 <= self.gamma <= 1.0, "must be in [0, 1]"),
            ("lam", 0.0 <= self.lam <= 1.0, "must be in [0, 1]"),
            ("n", self.n >= 1, "must be >= 1"),
            ("planning_steps", self.planning_steps >= 0, "must be >= 0"),
            ("traces", self.traces in TRACE_KINDS, f"must be one of {TRACE_KINDS}"),
            ("q_init", math.isfinite(self.q_init), "must be finite"),
            ("trace_cutoff", 0.0 <= self.trace_cutoff < 1.0, "must be in [0, 1)"),
        )
        for name, ok, problem in checks:
            if not ok:
                raise user_error(src, name, f"{problem}, got {getattr(self, name)!r}")

    def to_dict(self) -> dict[str, object]:
        return asdict(self)

    def param_arrays(self, kind: int, use_sr: bool) -> tuple[np.ndarray, np.ndarray]:
        """The ``(p, ip)`` arrays the kernels read."""
        p = np.zeros(N_P, dtype=np.float64)
        p[P_ALPHA] = self.alpha
        p[P_EPS] = self.epsilon
        p[P_GAMMA] = self.gamma
        p[P_LAM] = self.lam
        p[P_CUTOFF] = self.trace_cutoff
        ip = np.zeros(N_IP, dtype=np.int64)
        ip[IP_KIND] = kind
        ip[IP_REPLACING] = 1 if self.traces == "replacing" else 0
        ip[IP_N] = self.n
        ip[IP_PLANNING] = self.planning_steps
        ip[IP_USE_SR] = 1 if use_sr else 0
        return p, ip

    def trace_capacity(self, n_states: int) -> int:
        """Room for the active-trace list: every live trace was visited within the last ``L``
        steps, ``L`` the steps a trace of its maximum value needs to decay below the cut-off;
        twice that plus slack, so a prune always frees room. Exact mode (cut-off 0, or
        ``gamma*lambda == 1``) needs one slot per (s, a)."""
        gl = self.gamma * self.lam
        full = 4 * n_states
        if self.trace_cutoff <= 0.0 or gl >= 1.0:
            return full
        if gl <= 0.0:
            return min(full, 64)
        e_max = 1.0 if self.traces == "replacing" else 1.0 / (1.0 - gl)
        life = math.ceil(math.log(self.trace_cutoff / e_max) / math.log(gl)) + 1
        return int(min(full, 2 * life + 64))
