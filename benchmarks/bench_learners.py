"""Learner speed, the full plan of ``planner bench`` plus two figures it does not show (a script,
kept out of the default test run):

    .venv/bin/python benchmarks/bench_learners.py            # about a minute
    .venv/bin/python benchmarks/bench_learners.py --quick

- the one-step interface from Python (``start``/``observe`` calls per second: the flight loop's
  learner overhead per decision);
- the dense reference Sarsa(lambda) (a NumPy sweep of every trace each step), whose cost grows
  with the map: the reason for the sparse traces.
"""

from __future__ import annotations

import argparse
import json
import time

from planner.bench import default_cases, run_bench
from planner.cli.bench import format_table
from planner.learners import LearnerSettings, make_learner
from planner.learners.reference import DenseSarsaLambda, run_reference
from sim.generator import EnvDistribution
from sim.kernels import PAPER, env_step, world_arrays
from sim.rng import seed_state


def one_step_rate(n: int = 20_000) -> float:
    m = EnvDistribution().sample_seeded(0, 0)
    wa = world_arrays(m)
    learner = make_learner("sarsa_lambda", m.n_states, seed=0)
    s = int(m.starts[0])
    a = learner.start(s)
    t0 = time.perf_counter()
    for _ in range(n):
        s2, r, ev = env_step(s, a, 20, 20, wa["obst"], wa["patient_of"], wa["found"], PAPER)
        a = learner.observe(r, s2, bool(ev & 2))
        if a < 0:
            s2 = int(m.starts[0])
            a = learner.start(s2)
        s = s2
    return n / (time.perf_counter() - t0)


def dense_rate(width: int, n_steps: int = 4000) -> float:
    dist = EnvDistribution(width=width, height=width, n_obstacles=width * width // 4)
    m = dist.sample_seeded(0, 0)
    ref = DenseSarsaLambda(m.n_states, LearnerSettings(trace_cutoff=0.0), seed_state(0))
    t0 = time.perf_counter()
    run_reference(m, ref, int(m.starts[0]), n_steps // 200, 200)
    return n_steps / (time.perf_counter() - t0)


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--quick", action="store_true")
    ap.add_argument("--json", action="store_true")
    args = ap.parse_args()
    result = run_bench(default_cases(quick=args.quick))
    result["one_step_calls_per_s"] = one_step_rate()
    result["dense_reference_steps_per_s"] = {f"{w}x{w}": dense_rate(w) for w in (20, 100, 200)}
    if args.json:
        print(json.dumps(result, indent=2))
        return
    print(format_table(result))
    print(f"one-step interface from Python: {result['one_step_calls_per_s']:,.0f} observe()/s")
    for grid, rate in result["dense_reference_steps_per_s"].items():
        print(f"dense reference Sarsa(lambda) {grid}: {rate:,.0f} env-steps/s")


if __name__ == "__main__":
    main()
