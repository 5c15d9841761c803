"""Run the fuzz targets under atheris (coverage-guided libFuzzer), one subprocess per target.

``python -m fuzz.run [--target NAME|all] [--runs N] [--max-time S] [--seed S] [--json]``

``atheris.Fuzz()`` never returns (libFuzzer exits the process), so each target runs in its own
child (``python -m fuzz.run --child NAME ...``) and the parent reads libFuzzer's stderr:
``Done N runs in S second(s)``, the last ``cov:``/``ft:`` figures, and any reproducer it wrote
(``Test unit written to ...``). The child instruments the project's own modules (bridge, sim,
planner, fuzz) as it imports them, so libFuzzer sees their branch coverage. Each run works in
``fuzz/results/<stamp>/<target>/``: a copy of the seed corpus (fuzz/make_corpus.py), the inputs
libFuzzer adds to it, ``fuzz.log`` (its stderr) and ``crash-*`` reproducers. Exit status 1 if
any target crashed. Replay a reproducer: ``python -m fuzz.run --target NAME --reproduce FILE``;
``--skip-known`` fuzzes past the crashes already reported (fuzz/crashes/README.md).
"""

from __future__ import annotations

import argparse
import json
import os
import re
import shutil
import subprocess
import sys
import time
from pathlib import Path
from typing import Any

HERE = Path(__file__).resolve().parent
ROOT = HERE.parent
SELFTEST = "_selftest_crash"  # a target that always crashes: proves the harness can fail

# modules compiled by numba: imported before instrumentation starts (atheris rewrites the
# bytecode of what it instruments, which numba's compiler cannot read)
_PREIMPORT = ("numpy", "yaml", "sim", "sim.grid", "sim.kernels", "sim.rng", "planner.learners")

_DONE = re.compile(r"Done (\d+) runs in (\d+) second")
_STATS = re.compile(r"^#(\d+)\s+\w+\s+cov: (\d+) ft: (\d+)", re.M)
_ARTIFACT = re.compile(r"Test unit written to (\S+)")
_STAT_RUNS = re.compile(r"stat::number_of_executed_units:\s*(\d+)")


def parse_libfuzzer(stderr: str, returncode: int) -> dict[str, Any]:
    """Figures from one libFuzzer run's stderr: inputs executed, crashes, coverage."""
    done = _DONE.findall(stderr)
    stats = _STATS.findall(stderr)
    runs_stat = _STAT_RUNS.findall(stderr)
    artifacts = [a for a in _ARTIFACT.findall(stderr) if Path(a).name.split("-")[0] != "slow"]
    if done:
        inputs = int(done[-1][0])
    elif runs_stat:  # printed by -print_final_stats=1, also after a crash
        inputs = int(runs_stat[-1])
    else:
        inputs = int(stats[-1][0]) if stats else 0
    crashed = bool(artifacts) or "Uncaught Python exception" in stderr or returncode != 0
    return {
        "inputs": inputs,
        "crashes": max(len(artifacts), 1) if crashed else 0,
        "cov": int(stats[-1][1]) if stats else None,
        "ft": int(stats[-1][2]) if stats else None,
        "reproducers": artifacts,
        "returncode": returncode,
    }


def _target_fn(name: str) -> Any:
    if name == SELFTEST:

        def crashes_on_a_byte(data: bytes) -> None:
            if b"\x2a" in data:  # any input with a '*' byte: found within a few hundred runs
                raise RuntimeError("deliberate crash (fuzz harness self-test)")

        return crashes_on_a_byte
    from fuzz.targets import TARGETS, skipping_known

    if os.environ.get("QP_FUZZ_SKIP_KNOWN") == "1":
        return skipping_known(name, TARGETS[name])
    return TARGETS[name]


def _child(name: str, libfuzzer_args: list[str]) -> None:
    import importlib

    import atheris

    for m in _PREIMPORT:
        importlib.import_module(m)
    with atheris.instrument_imports(include=["bridge", "sim", "planner", "fuzz"]):
        fn = _target_fn(name)
    atheris.Setup([sys.argv[0], *libfuzzer_args], fn)
    atheris.Fuzz()


def run_target(
    name: str,
    workdir: Path,
    runs: int | None = None,
    max_time: float | None = None,
    seed: int | None = None,
    corpus: Path | None = None,
    skip_known: bool = False,
) -> dict[str, Any]:
    """Fuzz one target in a child process; figures as :func:`parse_libfuzzer` gives them plus
    ``seconds`` (wall) and ``log``."""
    workdir.mkdir(parents=True, exist_ok=True)
    live = workdir / "corpus"
    live.mkdir(exist_ok=True)
    if corpus is not None and corpus.is_dir():
        for f in corpus.iterdir():
            shutil.copy(f, live / f.name)
    flags = [
        f"-artifact_prefix={workdir}{os.sep}",
        "-print_final_stats=1",
        "-timeout=20",  # one input taking 20 s is a hang: reported like a crash
        "-rss_limit_mb=2048",
        "-max_len=8192",
    ]
    if runs is not None:
        flags.append(f"-runs={runs}")
    if max_time is not None:
        flags.append(f"-max_total_time={int(max_time)}")
    if seed is not None:
        flags.append(f"-seed={seed}")
    cmd = [sys.executable, "-m", "fuzz.run", "--child", name, "--", *flags, str(live)]
    env = dict(os.environ, PYTHONPATH=str(ROOT) + os.pathsep + os.environ.get("PYTHONPATH", ""))
    env["QP_FUZZ_SKIP_KNOWN"] = "1" if skip_known else "0"
    # libFuzzer leaves by exit(), past atexit: keep the targets' scratch files in the run dir
    env["QP_FUZZ_SCRATCH"] = str(workdir / "scratch")
    t0 = time.monotonic()
    # one stream, in order: atheris prints the Python traceback on stdout, libFuzzer on stderr
    proc = subprocess.run(
        cmd,
        cwd=ROOT,
        env=env,
        stdout=subprocess.PIPE,
        stderr=subprocess.STDOUT,
        text=True,
        errors="replace",
    )
    seconds = time.monotonic() - t0
    log = proc.stdout
    (workdir / "fuzz.log").write_text(log)
    res = parse_libfuzzer(log, proc.returncode)
    res.update(target=name, seconds=round(seconds, 1), log=str(workdir / "fuzz.log"))
    if res["crashes"]:
        tb = log.split("=== Uncaught Python exception: ===", 1)
        res["traceback"] = tb[1].strip()[:4000] if len(tb) == 2 else log[-4000:]
    return res


def reproduce(name: str, path: Path) -> int:
    """Run one input through a target without atheris; prints the traceback if it crashes."""
    import traceback

    fn = _target_fn(name)
    try:
        fn(path.read_bytes())
    except Exception:
        traceback.print_exc()
        return 1
    print(f"{name}: {path} ran cleanly", file=sys.stderr)
    return 0


def main(argv: list[str] | None = None) -> int:
    argv = sys.argv[1:] if argv is None else argv
    if argv[:1] == ["--child"]:  # inside the per-target subprocess
        rest = argv[2:]
        _child(argv[1], rest[1:] if rest[:1] == ["--"] else rest)
        return 0
    from fuzz.targets import TARGETS

    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--target", default="all", help=f"all, or one of: {', '.join(TARGETS)}")
    ap.add_argument("--runs", type=int, default=None, help="inputs per target (libFuzzer -runs)")
    ap.add_argument("--max-time", type=float, default=None, help="seconds per target")
    ap.add_argument("--seed", type=int, default=None, help="libFuzzer -seed (reproducible runs)")
    ap.add_argument("--json", action="store_true", help="print the results as JSON")
    ap.add_argument("--results", type=Path, default=HERE / "results")
    ap.add_argument("--reproduce", type=Path, default=None, help="replay one input, no atheris")
    ap.add_argument(
        "--skip-known",
        action="store_true",
        help="treat the reported, unfixed crashes (fuzz/crashes/README.md) as clean",
    )
    args = ap.parse_args(argv)
    names = list(TARGETS) if args.target == "all" else [args.target]
    for n in names:
        if n not in TARGETS and n != SELFTEST:
            ap.error(f"unknown target {n!r}")
    if args.reproduce is not None:
        return reproduce(names[0], args.reproduce)
    if args.runs is None and args.max_time is None:
        args.max_time = 60.0
    from fuzz.make_corpus import make_corpus

    stamp = time.strftime("%Y%m%d-%H%M%S")
    out = args.results / stamp
    seeds = out / "seeds"
    make_corpus(seeds, names)
    results = []
    for n in names:
        r = run_target(n, out / n, args.runs, args.max_time, args.seed, seeds / n, args.skip_known)
        results.append(r)
        if not args.json:
            cov = f" cov {r['cov']} ft {r['ft']}" if r["cov"] is not None else ""
            print(
                f"{n:26s} inputs {r['inputs']:>9d}  crashes {r['crashes']}  "
                f"{r['seconds']:6.1f} s{cov}",
                flush=True,
            )
            for rep in r["reproducers"]:
                print(f"  reproducer: {rep}")
    if args.json:
        print(json.dumps({"results_dir": str(out), "targets": results}, indent=2))
    else:
        total = sum(r["inputs"] for r in results)
        print(f"total: {total} inputs, {sum(r['crashes'] for r in results)} crashes ({out})")
    return 1 if any(r["crashes"] for r in results) else 0


if __name__ == "__main__":
    raise SystemExit(main())
