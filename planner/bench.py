"""Speed benchmark of the learners (``planner bench``): env-steps/s with the environment inside
the compiled loop, per learner, with and without the SR term, on the paper's 20x20 grid and on
large grids, plus the cold-start time (first run with an empty JIT cache) and peak memory.

Every measurement runs in a fresh child process so that its peak resident memory
(``ru_maxrss``) is its own, and the cold start can use an empty numba cache directory.

What is measured (one row per learner x grid x SR):

- Maps from :class:`sim.generator.EnvDistribution` with the paper's obstacle density (25 %),
  3 patients, ``paper`` protocol, 200-step episodes, paper hyperparameters.
- The SR table, when on, comes from a short lifelong pre-training (``sr_envs`` environments of
  the same size and learner, run in a separate child so its memory is not counted); on large
  grids those trajectories rarely reach a patient, so the table is mostly zero, but every step
  still looks it up (the memory traffic is the cost).
- Peak memory is the child's whole resident peak: Python, NumPy and numba (about 95 MB), the
  map generator's temporaries, the SR table, the learner state and the world arrays.
- One warm-up run compiles (or loads) the loop, then ``steps`` env-steps are timed, ``repeats``
  times (the same seeded run); the best rate is reported (the machine is shared: the best run is
  the least disturbed one) next to the median.
- Rates are wall-clock (``steps_per_s``) and per CPU second of the process
  (``steps_per_cpu_s``): on a shared machine the second is the steadier "one core" figure.
- ``stress`` rows: Sarsa(lambda) with ``q_init = 1`` so the TD error is non-zero on almost every
  step and the trace list is walked every step (the lazy zero-TD skip never fires): the worst
  case of the sparse traces.
"""

from __future__ import annotations

import json
import os
import resource
import subprocess
import sys
import tempfile
import time
from dataclasses import dataclass
from typing import Any

BENCH_LEARNERS = ("sarsa_lambda", "q_learning", "dyna_q", "nstep_sarsa")
DEFAULT_GRIDS = ((20, 20), (200, 200), (1000, 1000))


@dataclass(frozen=True)
class BenchCase:
    learner: str
    width: int
    height: int
    sr: bool
    steps: int
    seed: int = 0
    sr_envs: int = 5
    stress: bool = False
    repeats: int = 3

    @property
    def grid(self) -> str:
        return f"{self.width}x{self.height}"


def _distribution(case: BenchCase) -> Any:
    from sim.generator import EnvDistribution

    n_cells = case.width * case.height
    return EnvDistribution(
        width=case.width, height=case.height, n_obstacles=n_cells // 4, n_patients=3,
        name="bench",
    )  # fmt: skip


def _settings(case: BenchCase) -> Any:
    from planner.learners import LearnerSettings

    return LearnerSettings(q_init=1.0) if case.stress else LearnerSettings()


def _pretrain(case: BenchCase, out: str) -> dict[str, Any]:
    """Runs in its own child: the knowledge base the measured run's SR table comes from (apart,
    so that its memory does not count in the measured run's peak)."""
    from planner.lifelong import run_lifelong

    pre = run_lifelong(_distribution(case), n_envs=case.sr_envs, learner=case.learner,
                       settings=_settings(case), use_sr=False, seed=case.seed + 1,
                       n_episodes=20, keep_learners=False)  # fmt: skip
    pre.kb.save(out)
    return {"trajectories": len(pre.kb)}


def _measure(case: BenchCase, kb_path: str | None) -> dict[str, Any]:
    """Runs in the child process."""
    import numpy as np

    from planner.knowledge import KnowledgeBase
    from planner.lifelong import run_environment
    from planner.sr import SRHeuristic

    settings = _settings(case)
    m = _distribution(case).sample_seeded(case.seed, 0)
    sr = None
    if kb_path is not None:
        kb = KnowledgeBase.load(kb_path, case.width, case.height)
        sr = SRHeuristic.from_knowledge(kb, case.width, case.height)
    run_environment(m, case.learner, settings, sr=sr, seed=case.seed, n_episodes=2)  # warm-up
    n_episodes = max(1, case.steps // 200)
    runs, cpu_runs = [], []
    res = None
    for _ in range(case.repeats):  # the same run again: the best one is the least disturbed
        res = None  # one learner alive at a time
        c0 = time.process_time()
        res = run_environment(m, case.learner, settings, sr=sr, seed=case.seed,
                              n_episodes=n_episodes)  # fmt: skip
        cpu = time.process_time() - c0
        runs.append(res.steps_per_s)
        cpu_runs.append(res.total_steps / cpu if cpu > 0 else float("inf"))
    assert res is not None
    rss_kb = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss
    return {
        "learner": case.learner,
        "grid": case.grid,
        "sr": case.sr,
        "stress": case.stress,
        "steps": res.total_steps,
        "seconds": res.elapsed_s,
        "steps_per_s": max(runs),
        "steps_per_s_median": float(np.median(runs)),
        "steps_per_cpu_s": max(cpu_runs),
        "mean_env_return": float(np.mean(res.metrics["env_return"])),
        "peak_rss_mb": rss_kb / 1024.0,
        "learner_state_mb": _state_mb(res.learner.state) + (sr.h.nbytes / 2**20 if sr else 0.0),
    }


def _state_mb(st: Any) -> float:
    from planner.learners.state import state_nbytes

    return state_nbytes(st) / 2**20


def _cold_start() -> dict[str, Any]:
    """Runs in the child process with an empty numba cache: import, compile and one short
    environment of SR Sarsa(lambda) (the compiled loop serves every learner kind) plus one
    one-step call."""
    t0 = time.perf_counter()
    from planner.learners import make_learner
    from planner.lifelong import run_environment
    from planner.sr import SRHeuristic
    from sim.generator import EnvDistribution

    t_import = time.perf_counter() - t0
    m = EnvDistribution().sample_seeded(0, 0)
    sr = SRHeuristic.from_trajectories([([21], [3], [22])], m.width, m.height)
    run_environment(m, "sarsa_lambda", sr=sr, seed=0, n_episodes=1)
    t_loop = time.perf_counter() - t0
    learner = make_learner("sarsa_lambda", m.n_states, seed=0, sr=sr)
    learner.start(int(m.starts[0]))
    learner.observe(0.0, int(m.starts[0]), False)
    return {
        "import_s": t_import,
        "loop_ready_s": t_loop,
        "total_s": time.perf_counter() - t0,
        "cpu_s": time.process_time(),  # of the whole child: what the JIT cost, load aside
    }


def _child_main() -> None:
    req = json.loads(sys.stdin.read())
    if req["what"] == "cold":
        out = _cold_start()
    elif req["what"] == "pretrain":
        out = _pretrain(BenchCase(**req["case"]), req["out"])
    else:
        out = _measure(BenchCase(**req["case"]), req.get("kb"))
    sys.stdout.write(json.dumps(out))


def _run_child(req: dict[str, Any], env: dict[str, str] | None = None) -> dict[str, Any]:
    code = "from planner.bench import _child_main; _child_main()"
    proc = subprocess.run(
        [sys.executable, "-c", code], input=json.dumps(req), capture_output=True, text=True,
        env=env, check=False,
    )  # fmt: skip
    if proc.returncode != 0:
        raise RuntimeError(f"bench child failed: {proc.stderr.strip()[-2000:]}")
    return json.loads(proc.stdout)


def measure_cold_start() -> dict[str, Any]:
    """Cold first run: a child process with an empty, temporary numba cache directory."""
    with tempfile.TemporaryDirectory(prefix="planner-bench-cache-") as d:
        env = dict(os.environ, NUMBA_CACHE_DIR=d)
        return _run_child({"what": "cold"}, env)


def measure(case: BenchCase) -> dict[str, Any]:
    """One bench row, measured in a child process (its SR knowledge base built in another)."""
    if not case.sr:
        return _run_child({"what": "case", "case": case.__dict__})
    with tempfile.TemporaryDirectory(prefix="planner-bench-kb-") as d:
        kb = os.path.join(d, "kb.npz")
        _run_child({"what": "pretrain", "case": case.__dict__, "out": kb})
        return _run_child({"what": "case", "case": case.__dict__, "kb": kb})


def default_cases(quick: bool = False, grids: tuple[tuple[int, int], ...] | None = None,
                  learners: tuple[str, ...] = BENCH_LEARNERS,
                  steps: int | None = None) -> list[BenchCase]:  # fmt: skip
    """The bench plan: every learner with and without SR on 20x20; SR Sarsa(lambda) (and the
    stress case) on every grid; the other learners with SR on the large grids too."""
    grids = grids or (((20, 20), (200, 200)) if quick else DEFAULT_GRIDS)
    steps = steps or (1_000_000 if quick else 5_000_000)
    cases = []
    for w, h in grids:
        small = w * h <= 400
        for name in learners:
            n = steps // 5 if name == "dyna_q" else steps
            for sr in (False, True) if small else (True,):
                cases.append(BenchCase(name, w, h, sr, n, sr_envs=2 if quick else 5))
        if "sarsa_lambda" in learners:
            cases.append(BenchCase("sarsa_lambda", w, h, True, steps, stress=True,
                                   sr_envs=2 if quick else 5))  # fmt: skip
    return cases


def run_bench(cases: list[BenchCase], cold: bool = True, progress: Any = None) -> dict[str, Any]:
    """Measure every case (and the cold start); returns ``{"rows": [...], "cold_start": ...}``."""
    rows = []
    for i, c in enumerate(cases):
        rows.append(measure(c))
        if progress is not None:
            progress(i, len(cases), rows[-1])
    out: dict[str, Any] = {"rows": rows, "cpu": os.cpu_count(), "python": sys.version.split()[0]}
    if cold:
        out["cold_start"] = measure_cold_start()
    return out
