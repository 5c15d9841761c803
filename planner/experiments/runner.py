"""Fan a study's runs (one seed x one configuration) out over an executor, keep each run's result
in its own file, skip runs whose file exists (resume), then write the study's outputs.

Layout of a study folder::

    runs/<config>-<key>/seed-<seed>.npz   one file per run (written atomically)
    settings.json, summary.json, report.md, *.csv, *.png

``<key>`` hashes everything that determines a run's numbers (study, parameters, size, protocol),
so a folder reused with other settings never mixes stale runs into a report.
"""

from __future__ import annotations

import hashlib
import json
import os
import sys
import tempfile
import time
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from planner.experiments.executor import Executor
from planner.experiments.provenance import git_commit, versions
from planner.experiments.sizes import Size
from planner.experiments.study import Config, Results, RunData, Study


@dataclass(frozen=True)
class RunSpec:
    """One run, as sent to a worker (picklable, self-contained)."""

    study: str
    config: str
    params: dict[str, Any]
    seed: int
    size: dict[str, Any]
    protocol: str
    path: str
    cost: float


def run_key(study: str, cfg: Config, size: Size, protocol: str) -> str:
    blob = json.dumps(
        {"study": study, "params": cfg.params, "size": size.as_dict(), "protocol": protocol},
        sort_keys=True,
    )
    return hashlib.sha256(blob.encode()).hexdigest()[:10]


def plan(
    study: Study, configs: list[Config], seeds: list[int], size: Size, protocol: str, out: Path
) -> list[RunSpec]:
    specs = []
    for cfg in configs:
        folder = out / "runs" / f"{cfg.id}-{run_key(study.name, cfg, size, protocol)}"
        for seed in seeds:
            specs.append(
                RunSpec(
                    study.name,
                    cfg.id,
                    cfg.params,
                    seed,
                    size.as_dict(),
                    protocol,
                    str(folder / f"seed-{seed:04d}.npz"),
                    cfg.cost,
                )
            )
    return specs


def save_run(path: Path, data: RunData, meta: dict[str, Any]) -> None:
    """Write atomically (temp file + rename) so an interrupted run leaves no file to skip."""
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(dir=path.parent, suffix=".tmp")
    try:
        with os.fdopen(fd, "wb") as fh:
            np.savez(fh, __meta__=np.array(json.dumps(meta)), **data)
        os.replace(tmp, path)
    except BaseException:
        if os.path.exists(tmp):
            os.unlink(tmp)
        raise


def load_run(path: Path) -> tuple[RunData, dict[str, Any]]:
    with np.load(path, allow_pickle=False) as z:
        data = {k: z[k] for k in z.files if k != "__meta__"}
        meta = json.loads(str(z["__meta__"]))
    return data, meta


def execute(spec: RunSpec) -> float:
    """Do one run in this process, write its file; returns the run's seconds."""
    from planner.experiments import get_study

    study = get_study(spec.study)
    t0 = time.perf_counter()
    data = study.run(spec.params, spec.seed, Size.from_dict(spec.size), spec.protocol)
    secs = time.perf_counter() - t0
    meta = {
        "study": spec.study,
        "config": spec.config,
        "seed": spec.seed,
        "seconds": secs,
        "params": spec.params,
        "size": spec.size,
        "protocol": spec.protocol,
    }
    save_run(Path(spec.path), data, meta)
    return secs


@dataclass
class StudyRun:
    """What happened when a study ran: for settings.json and the CLI's closing line."""

    study: str
    out: Path
    n_runs: int
    n_skipped: int
    wall_s: float
    run_s: float  # sum of the runs' own times (CPU-ish; > wall with several jobs)
    summary: dict[str, Any]
    recorded_s: float = 0.0  # sum of every run's recorded time, including skipped ones


def run_study(
    study: Study,
    out: Path,
    seeds: list[int],
    size: Size,
    protocol: str,
    executor: Executor,
    rows: tuple[str, ...] | None = None,
    progress: Callable[[int, int], None] | None = None,
    argv: list[str] | None = None,
) -> StudyRun:
    """Run what is missing of ``study`` into ``out``, then write its report and files."""
    t0 = time.perf_counter()
    out.mkdir(parents=True, exist_ok=True)
    configs = study.configs(size, protocol, tuple(rows) if rows else study.default_rows)
    specs = plan(study, configs, seeds, size, protocol, out)
    todo = [s for s in specs if not Path(s.path).exists()]
    todo.sort(key=lambda s: -s.cost)  # longest first: less idle time at the tail
    run_s = 0.0
    done = len(specs) - len(todo)
    if progress:
        progress(done, len(specs))
    for _spec, secs in executor.map_unordered(execute, todo):
        run_s += secs
        done += 1
        if progress:
            progress(done, len(specs))
    res = Results(study, out, size, protocol, list(seeds), configs)
    recorded = 0.0  # the runs' own times as recorded in their files, resumed ones included
    for cfg in configs:
        res.data[cfg.id] = []
        for s in specs:
            if s.config == cfg.id:
                data, meta = load_run(Path(s.path))
                res.data[cfg.id].append(data)
                recorded += float(meta.get("seconds", 0.0))
    summary = study.report(res)
    wall = time.perf_counter() - t0
    info = StudyRun(
        study.name, out, len(specs), len(specs) - len(todo), wall, run_s, summary, recorded
    )
    _write_json(out / "summary.json", {"study": study.name, "title": study.title, **summary})
    _write_json(
        out / "settings.json",
        _settings(study, configs, seeds, size, protocol, executor, info, argv),
    )
    return info


def _settings(
    study: Study,
    configs: list[Config],
    seeds: list[int],
    size: Size,
    protocol: str,
    executor: Executor,
    info: StudyRun,
    argv: list[str] | None,
) -> dict[str, Any]:
    from planner.experiments.rows import ROWS

    learner_settings: dict[str, Any] = {}
    try:
        from dataclasses import asdict

        from planner.experiments.rows import learner_settings as ls

        for cfg in configs:
            rid = cfg.params.get("row")
            if rid in ROWS and rid not in learner_settings:
                learner_settings[rid] = asdict(ls(ROWS[rid]))
    except ImportError:  # learners not installed: record the rows only
        pass
    return {
        "study": study.name,
        "command": ["planner", *(argv if argv is not None else sys.argv[1:])],
        "seeds": list(seeds),
        "protocol": protocol,
        "size": size.as_dict(),
        "configs": [{"id": c.id, "params": c.params} for c in configs],
        "rows": {rid: ROWS[rid].__dict__ for rid in learner_settings},
        "learner_settings": learner_settings,
        "distributions": _distributions(configs),
        "versions": versions(),
        "git": git_commit(),
        "executor": {"name": executor.name},
        "timing": {
            "wall_s": round(info.wall_s, 3),
            "runs_s": round(info.run_s, 3),
            "all_runs_recorded_s": round(info.recorded_s, 3),
            "runs": info.n_runs,
            "skipped_existing": info.n_skipped,
        },
    }


def _distributions(configs: list[Config]) -> dict[str, Any]:
    """Every map distribution the configs name, resolved to all of its fields (so a default
    changed later in sim.generator cannot silently change what a repeat run means)."""
    from dataclasses import asdict

    from planner.experiments.engine import distribution

    found: list[dict[str, Any]] = []

    def visit(o: Any) -> None:
        if isinstance(o, dict):
            for k, v in o.items():
                if k in ("dist", "train", "test") and isinstance(v, dict) and v not in found:
                    found.append(v)
                visit(v)
        elif isinstance(o, list):
            for v in o:
                visit(v)

    for c in configs:
        visit(c.params)
    return {json.dumps(o, sort_keys=True): asdict(distribution(o)) for o in found}


def _write_json(path: Path, obj: Any) -> None:
    tmp = path.with_suffix(".json.tmp")
    tmp.write_text(json.dumps(obj, indent=2, sort_keys=False, default=_json_default) + "\n")
    os.replace(tmp, path)


def _json_default(o: Any) -> Any:
    if isinstance(o, np.generic):
        return o.item()
    if isinstance(o, np.ndarray):
        return o.tolist()
    if isinstance(o, Path):
        return str(o)
    raise TypeError(f"not JSON-serialisable: {type(o).__name__}")
