"""``planner experiment NAME|all``: reproduce the paper's studies (section 4).

Each study writes into its folder (``--out``, default ``runs/<study>``; with ``all`` the folder
holds one sub-folder per study): raw CSVs, ``report.md`` (our numbers, 95% CI over seeds, the
paper's beside them), PNG figures, ``summary.json`` and ``settings.json``. Runs already on disk
are skipped, so an interrupted study resumes where it stopped.
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

from planner.errors import user_error


def add_parser(subparsers: argparse._SubParsersAction) -> argparse.ArgumentParser:
    from planner.experiments import STUDIES

    p = subparsers.add_parser(
        "experiment",
        help="reproduce the paper's studies",
        description="Reproduce a study of the paper (or all of them): " + ", ".join(STUDIES) + ".",
    )
    p.add_argument("name", metavar="NAME", help=f"study: {', '.join(STUDIES)}, or all")
    p.add_argument(
        "--seeds",
        type=int,
        default=None,
        help="number of seeds, 0..N-1 (default 10; 2 with --quick)",
    )
    p.add_argument("--seed0", type=int, default=0, help="first seed (default 0)")
    p.add_argument(
        "--out",
        type=Path,
        default=None,
        help="output folder (default runs/<study>; with 'all': runs/, one sub-folder per study)",
    )
    p.add_argument(
        "--jobs",
        type=int,
        default=None,
        help="worker processes (default 1; with --executor ray: the machine's CPUs, or on a "
        "cluster at most this many runs at once)",
    )
    p.add_argument(
        "--executor",
        choices=("local", "ray"),
        default="local",
        help="where runs execute: local processes (default) or Ray (docs/CLUSTER.md; "
        'pip install "quake-planner[cluster]")',
    )
    p.add_argument(
        "--address",
        default=None,
        help="with --executor ray: the Ray cluster's head, HOST:6379 or auto (default: start a "
        "local Ray)",
    )
    p.add_argument(
        "--quick",
        action="store_true",
        help="tiny sizes for a smoke test (seconds): 3 envs x 4 episodes x 30 steps",
    )
    p.add_argument(
        "--protocol",
        choices=("paper", "mission"),
        default=None,
        help="episode protocol of the lifelong runs (default paper: a patient pays "
        "each time it is reached, as the paper's numbers count; searches are "
        "always mission-style)",
    )
    p.add_argument(
        "--rows",
        default=None,
        help="comma-separated learner rows replacing the study's (see planner.experiments.rows)",
    )
    p.add_argument("--no-progress", action="store_true", help="no progress bar")
    return p


def run(args: argparse.Namespace) -> int:
    from planner.experiments import STUDIES, get_study
    from planner.experiments.executor import make_executor
    from planner.experiments.rows import available_learners, get_row
    from planner.experiments.runner import run_study
    from planner.experiments.sizes import PAPER, QUICK, QUICK_SEEDS

    names = list(STUDIES) if args.name == "all" else [args.name]
    studies = [get_study(n) for n in names]  # validates the names first
    n_seeds = args.seeds if args.seeds is not None else (QUICK_SEEDS if args.quick else 10)
    if n_seeds < 1:
        raise user_error("--seeds", str(n_seeds), "must be >= 1")
    seeds = list(range(args.seed0, args.seed0 + n_seeds))
    rows = None
    if args.rows:
        rows = tuple(r.strip() for r in args.rows.split(",") if r.strip())
        known = available_learners()
        for r in rows:
            row = get_row(r)
            if known is not None and row.learner not in known:
                raise user_error("--rows", r, f"learner {row.learner!r} is not in this build")
    for st in studies:
        if args.protocol is not None and args.protocol not in st.protocols:
            raise user_error("--protocol", args.protocol, f"study {st.name} takes {st.protocols}")
    size = QUICK if args.quick else PAPER
    if args.out is None:
        base = Path("runs")
        outs = [base / n for n in names]
    else:
        base = args.out
        outs = [base / n for n in names] if args.name == "all" else [base]
    executor = make_executor(args.executor, args.jobs, address=args.address)
    args.jobs = getattr(executor, "jobs", args.jobs or 1)  # what ran, for timing.json / index
    timing: dict[str, dict[str, float | int]] = {}
    t_all = time.perf_counter()
    try:
        for st, out in zip(studies, outs, strict=True):
            bar = _Progress(st.name, disabled=args.no_progress)
            try:
                info = run_study(
                    st,
                    out,
                    seeds,
                    size,
                    args.protocol or st.protocols[0],
                    executor,
                    rows=rows,
                    progress=bar.update,
                    argv=sys.argv[1:],
                )
            finally:
                bar.close()
            timing[st.name] = {
                "wall_s": round(info.wall_s, 2),
                "runs": info.n_runs,
                "skipped": info.n_skipped,
                "runs_s": round(info.run_s, 2),
            }
            print(
                f"{st.name}: {info.n_runs} runs ({info.n_skipped} already on disk), "
                f"{info.wall_s:.1f} s -> {out / 'report.md'}"
            )
    finally:
        executor.close()
    if args.name == "all":
        total = time.perf_counter() - t_all
        timing["total"] = {"wall_s": round(total, 2)}
        base.mkdir(parents=True, exist_ok=True)
        (base / "timing.json").write_text(
            json.dumps(
                {"seeds": n_seeds, "jobs": args.jobs, "quick": bool(args.quick), "studies": timing},
                indent=2,
            )
            + "\n"
        )
        _write_index(base, names, timing, n_seeds, args)
        print(f"all: {total:.1f} s")
    return 0


def _write_index(
    base: Path, names: list[str], timing: dict, n_seeds: int, args: argparse.Namespace
) -> None:
    """``index.md``: one line per study (title, wall time, link to its report)."""
    from planner.experiments import get_study

    lines = [
        "# Studies\n\n",
        f"`planner experiment all` with {n_seeds} seeds, --jobs {args.jobs}"
        f"{', --quick' if args.quick else ''}. Wall times are this invocation's (runs already "
        "on disk are skipped, not timed).\n\n",
        "| study | what | runs | wall time (s) |\n| :--- | :--- | ---: | ---: |\n",
    ]
    for n in names:
        t = timing[n]
        lines.append(
            f"| [{n}]({n}/report.md) | {get_study(n).title} | {t['runs']} | {t['wall_s']:.1f} |\n"
        )
    lines.append(f"| total | | | {timing['total']['wall_s']:.1f} |\n")
    (base / "index.md").write_text("".join(lines))


class _Progress:
    """A tqdm bar over a study's runs (created lazily: a study fully on disk shows nothing)."""

    def __init__(self, name: str, disabled: bool) -> None:
        self.name = name
        self.disabled = disabled
        self.bar = None

    def update(self, done: int, total: int) -> None:
        if self.disabled:
            return
        if self.bar is None:
            from tqdm import tqdm

            self.bar = tqdm(
                total=total, desc=self.name, unit="run", file=sys.stderr, dynamic_ncols=True
            )
        self.bar.n = done
        self.bar.refresh()

    def close(self) -> None:
        if self.bar is not None:
            self.bar.close()
