"""Trace cut-off: accuracy against exact Sarsa(lambda) versus speed (a script, not a test).

    .venv/bin/python benchmarks/bench_trace_cutoff.py

Accuracy: the same 10,000 transitions (epsilon = 1, so the actions do not depend on Q) through
the sparse kernel with each cut-off and through the dense exact reference; relative max |dQ|.
Speed: SR Sarsa(lambda) env-steps/s on the paper's 20x20 grid and on 1000x1000, the normal case
and the stress case (q_init = 1, non-zero TD error nearly every step), best of 3.
"""

from __future__ import annotations

import time

import numpy as np

from planner.learners import LearnerSettings, make_learner
from planner.learners.reference import DenseSarsaLambda, run_reference
from planner.lifelong import run_environment, run_lifelong
from planner.sr import SRHeuristic
from sim.generator import EnvDistribution
from sim.rng import seed_state

CUTOFFS = (1e-2, 3e-3, 1e-3, 1e-4, 1e-5)


def accuracy(cutoff: float) -> float:
    m = EnvDistribution(width=8, height=8, n_obstacles=12, n_patients=2).sample_seeded(1, 0)
    start = int(m.starts[0])
    st = LearnerSettings(epsilon=1.0, trace_cutoff=cutoff)
    fast = make_learner("sarsa_lambda", m.n_states, st, rng=seed_state(5))
    exact = DenseSarsaLambda(m.n_states, LearnerSettings(epsilon=1.0, trace_cutoff=0.0),
                             seed_state(5))  # fmt: skip
    run_reference(m, fast, start, 100, 100)
    run_reference(m, exact, start, 100, 100)
    return float(np.abs(fast.q - exact.q).max() / np.abs(exact.q).max())


def speed(width: int, cutoff: float, stress: bool) -> float:
    dist = EnvDistribution(width=width, height=width, n_obstacles=width * width // 4)
    st = LearnerSettings(trace_cutoff=cutoff, q_init=1.0 if stress else 0.0)
    kb = run_lifelong(dist, n_envs=3, settings=st, use_sr=False, seed=1, n_episodes=20,
                      keep_learners=False).kb  # fmt: skip
    sr = SRHeuristic.from_knowledge(kb, width, width)
    m = dist.sample_seeded(0, 0)
    run_environment(m, "sarsa_lambda", st, sr=sr, n_episodes=2)
    best = 0.0
    for _ in range(3):
        res = run_environment(m, "sarsa_lambda", st, sr=sr, n_episodes=10_000)
        best = max(best, res.steps_per_s)
    return best


def main() -> None:
    t0 = time.perf_counter()
    head = ("cutoff", "rel dQ", "20x20", "stress", "1000^2", "stress")
    print(f"{head[0]:>8} {head[1]:>9} " + " ".join(f"{h:>8}" for h in head[2:]) + "  M/s")
    for c in CUTOFFS:
        row = [speed(20, c, False), speed(20, c, True), speed(1000, c, False),
               speed(1000, c, True)]  # fmt: skip
        print(f"{c:>8.0e} {accuracy(c):>9.1e} " + " ".join(f"{v / 1e6:>8.2f}" for v in row))
    print(f"({time.perf_counter() - t0:.0f} s)")


if __name__ == "__main__":
    main()
