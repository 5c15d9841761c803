"""Sweep fan-out figure (issue 7): one study's runs over N seeds on the local pool and on a local
Ray, wall time and overhead per run.

    .venv/bin/python benchmarks/sweep_bench.py [--study traces] [--seeds 100] [--jobs 2]
        [--executors local,ray] [--paper-size] [--json]

Default: the ``--quick`` size of ``traces`` (2 configurations x 100 seeds = 200 runs of ~0.1 s),
so the figure is dominated by what an executor costs per run, not by the runs.

Measured per executor, over the fan-out only (``runner.execute`` on every run, the files
written; no report, which is the same for every executor):

- ``start_s``: making the executor (process pool: lazy, ~0; Ray: ``ray.init`` of a local head);
- ``wall_s``: first submission to last result; the ``cold`` sweep includes the workers' start
  and imports, the ``warm`` one (same executor, fresh folder) does not;
- ``runs_s``: sum of the runs' own times, as each run measured itself;
- ``overhead_ms_per_run = (jobs * wall_s - runs_s) / runs``: worker time per run not spent
  running it (start-up, pickling, scheduling, idle tail, the result file's trip to the driver).

The run files of every executor are compared to the bit with the first one's. On a shared
machine the figures move with the other load; run it twice.
"""

from __future__ import annotations

import argparse
import json
import sys
import tempfile
import time
from pathlib import Path
from typing import Any

from planner.experiments import get_study
from planner.experiments.executor import make_executor
from planner.experiments.runner import execute, load_run, plan
from planner.experiments.sizes import PAPER, QUICK


def sweep(ex: Any, study: str, seeds: int, jobs: int, paper_size: bool, out: Path) -> dict:
    st = get_study(study)
    size = PAPER if paper_size else QUICK
    protocol = st.protocols[0]
    configs = st.configs(size, protocol, st.default_rows)
    specs = plan(st, configs, list(range(seeds)), size, protocol, out)
    specs.sort(key=lambda s: -s.cost)  # as the runner orders them
    runs_s = 0.0
    t1 = time.perf_counter()
    for _spec, secs in ex.map_unordered(execute, specs):
        runs_s += secs
    wall = time.perf_counter() - t1
    n = len(specs)
    return {
        "executor": ex.name,
        "study": study,
        "size": "paper" if paper_size else "quick",
        "runs": n,
        "jobs": jobs,
        "wall_s": round(wall, 3),
        "runs_s": round(runs_s, 3),
        "run_ms_mean": round(1000 * runs_s / n, 2),
        "wall_ms_per_run": round(1000 * wall / n, 2),
        "overhead_ms_per_run": round(1000 * (jobs * wall - runs_s) / n, 2),
    }


def same_runs(a: Path, b: Path) -> bool:
    fa = sorted(p.relative_to(a) for p in (a / "runs").rglob("*.npz"))
    fb = sorted(p.relative_to(b) for p in (b / "runs").rglob("*.npz"))
    if fa != fb:
        return False
    for p in fa:
        da, db = load_run(a / p)[0], load_run(b / p)[0]
        if da.keys() != db.keys() or any(
            da[k].dtype != db[k].dtype or da[k].tobytes() != db[k].tobytes() for k in da
        ):
            return False
    return True


def main() -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--study", default="traces")
    p.add_argument("--seeds", type=int, default=100)
    p.add_argument("--jobs", type=int, default=2)
    p.add_argument("--executors", default="local,ray")
    p.add_argument("--paper-size", action="store_true", help="the paper's size, not --quick's")
    p.add_argument("--json", action="store_true")
    a = p.parse_args()
    rows: list[dict[str, Any]] = []
    with tempfile.TemporaryDirectory(prefix="sweep-bench-") as tmp:
        outs = []
        for name in a.executors.split(","):
            t0 = time.perf_counter()
            ex = make_executor(name, a.jobs)
            start = time.perf_counter() - t0
            try:
                # cold: the workers start and import on the first runs; warm: the same
                # executor again, a fresh folder (what each further study of `all` costs)
                for phase in ("cold", "warm"):
                    out = Path(tmp) / f"{name}-{phase}"
                    r = sweep(ex, a.study, a.seeds, a.jobs, a.paper_size, out)
                    r["phase"], r["start_s"] = phase, round(start, 3) if phase == "cold" else 0
                    r["same_as_first"] = same_runs(outs[0], out) if outs else True
                    rows.append(r)
                    outs.append(out)
            finally:
                ex.close()
    if a.json:
        print(json.dumps(rows, indent=2))
        return 0
    cols = ["executor", "phase", "runs", "jobs", "start_s", "wall_s", "runs_s", "run_ms_mean",
            "wall_ms_per_run", "overhead_ms_per_run", "same_as_first"]  # fmt: skip
    print(" | ".join(cols))
    for r in rows:
        print(" | ".join(str(r[c]) for c in cols))
    return 0


if __name__ == "__main__":
    sys.exit(main())
