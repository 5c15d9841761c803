"""``planner pretrain --envs K --out kb.npz``: the lifelong protocol on generated environments,
growing a knowledge base file (``D*``) one environment at a time."""

from __future__ import annotations

import argparse
import sys
import time
from typing import Any


def add_parser(subparsers: Any) -> argparse.ArgumentParser:
    p = subparsers.add_parser(
        "pretrain",
        help="build a lifelong knowledge base on generated environments",
        description=(
            "Run the lifelong protocol on K generated environments: for each one a fresh "
            "Q-table, EPISODES episodes of at most STEPS steps, the SR heuristic from every "
            "earlier environment's best trajectory; then its best trajectory joins the "
            "knowledge base. The file is written (atomically) after every environment, so an "
            "interrupted run keeps what it finished; --append continues it."
        ),
    )
    p.add_argument("--envs", type=int, default=40, metavar="K", help="environments (default 40)")
    p.add_argument("--out", required=True, metavar="KB.npz", help="knowledge base file to write")
    p.add_argument("--append", action="store_true",
                   help="add to OUT if it exists (same grid size), continuing its environments")
    p.add_argument("--merge", action="append", default=[], metavar="KB.npz",
                   help="merge another knowledge base into OUT first (repeatable)")
    g = p.add_argument_group("environments (the paper's distribution by default)")
    g.add_argument("--width", type=int, default=20)
    g.add_argument("--height", type=int, default=20)
    g.add_argument("--obstacles", type=int, default=100)
    g.add_argument("--patients", type=int, default=3)
    g.add_argument("--dynamic", action="store_true", help="obstacles move (sim.kernels rule)")
    g.add_argument("--move-prob", type=float, default=0.1, help="per-step move probability")
    g.add_argument("--protocol", choices=("paper", "mission"), default="paper",
                   help="paper: a patient pays each visit, back to the start (default); "
                   "mission: each patient once, episode ends when all are found")
    lg = p.add_argument_group("learner (paper hyperparameters by default)")
    lg.add_argument("--learner", default="sarsa_lambda",
                    choices=("sarsa_lambda", "q_learning", "dyna_q", "nstep_sarsa"))
    lg.add_argument("--no-sr", action="store_true", help="do not use the SR heuristic")
    lg.add_argument("--episodes", type=int, default=200, help="episodes per environment")
    lg.add_argument("--steps", type=int, default=200, help="step limit per episode")
    lg.add_argument("--alpha", type=float, default=0.05)
    lg.add_argument("--epsilon", type=float, default=0.1)
    lg.add_argument("--gamma", type=float, default=0.9)
    lg.add_argument("--lam", type=float, default=0.9)
    lg.add_argument("--traces", choices=("accumulating", "replacing"), default="accumulating")
    lg.add_argument("--planning-steps", type=int, default=5, help="Dyna-Q planning steps")
    lg.add_argument("--n", type=int, default=5, help="n of n-step Sarsa")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--quiet", action="store_true", help="no progress bar")
    return p


def _positive(name: str, value: int) -> None:
    from planner.errors import user_error

    if value < 1:
        raise user_error("command line", f"--{name}", f"must be >= 1, got {value}")


def run(args: argparse.Namespace) -> int:
    import os

    import numpy as np

    from planner.errors import user_error
    from planner.knowledge import KnowledgeBase
    from planner.learners import LearnerSettings
    from planner.lifelong import run_lifelong
    from sim.generator import EnvDistribution

    for name in ("envs", "episodes", "steps", "width", "height"):
        _positive(name, getattr(args, name))
    settings = LearnerSettings(alpha=args.alpha, epsilon=args.epsilon, gamma=args.gamma,
                               lam=args.lam, traces=args.traces, n=args.n,
                               planning_steps=args.planning_steps)  # fmt: skip
    dist = EnvDistribution(width=args.width, height=args.height, n_obstacles=args.obstacles,
                           n_patients=args.patients, dynamic=args.dynamic,
                           move_prob=args.move_prob, name="pretrain")  # fmt: skip
    out = args.out
    if os.path.exists(out) and not args.append:
        raise user_error(out, "file", "exists; pass --append to add to it, or choose another --out")
    out_dir = os.path.dirname(os.path.abspath(out))
    if not os.path.isdir(out_dir):
        raise user_error(out, "file", f"directory {out_dir!r} does not exist")
    kb = KnowledgeBase.load_or_new(out, args.width, args.height)
    for other in args.merge:
        kb.merge(KnowledgeBase.load(other, args.width, args.height), source=other)
    first = 1 + max((t.env_id for t in kb.trajectories
                     if t.source == "pretrain" and t.seed == args.seed), default=-1)  # fmt: skip
    kb.meta.setdefault("created_by", "planner pretrain")
    n_before = len(kb)

    bar = None
    if not args.quiet:
        from tqdm import tqdm

        bar = tqdm(total=args.envs, unit="env", desc="pretrain", file=sys.stderr)
    t0 = time.perf_counter()
    steps = [0]
    loop_s = [0.0]
    returns: list[float] = []

    def progress(i: int, n: int, res: Any) -> None:
        steps[0] += res.total_steps
        loop_s[0] += res.elapsed_s
        returns.append(float(res.metrics["env_return"].mean()))
        kb.save(out)  # after every environment: an interrupted run keeps what it did
        if bar is not None:
            rate = steps[0] / max(time.perf_counter() - t0, 1e-9)
            bar.set_postfix_str(f"{rate / 1e6:.2f}M env-steps/s, return {returns[-1]:.2f}")
            bar.update(1)

    try:
        run_lifelong(dist, n_envs=args.envs, learner=args.learner, settings=settings,
                     use_sr=not args.no_sr, seed=args.seed, kb=kb, progress=progress,
                     n_episodes=args.episodes, max_steps=args.steps, protocol=args.protocol,
                     env_offset=first, keep_learners=False)  # fmt: skip
    finally:
        if bar is not None:
            bar.close()
    kb.save(out)
    elapsed = time.perf_counter() - t0
    r = np.array(returns)
    k = max(1, len(r) // 4)
    sys.stdout.write(
        f"pretrained {len(r)} environments (ids {first}..{first + len(r) - 1}, seed {args.seed})"
        f" with {'SR ' if not args.no_sr else ''}{args.learner}, {args.protocol} protocol, "
        f"{args.width}x{args.height}, {args.obstacles} obstacles, {args.patients} patients\n"
        f"  {steps[0]:,} env-steps in {elapsed:.1f} s; the compiled loop ran "
        f"{steps[0] / max(loop_s[0], 1e-9):,.0f} env-steps/s (the rest: maps, SR tables, files)\n"
        f"  mean environment return per episode: first {k} envs {r[:k].mean():.2f}, "
        f"last {k} envs {r[-k:].mean():.2f}, all {r.mean():.2f}\n"
        f"  knowledge base {out}: {len(kb)} trajectories ({len(kb) - n_before} new), "
        f"{kb.n_transitions:,} transitions\n"
    )
    return 0
