"""Kill -9 and ``--resume`` (issue 5): steps lost, steps counted twice, finds kept.

    .venv/bin/python benchmarks/kill_resume.py [--trials 10] [--seed 1]
        [--mission missions/quake_a.yaml] [--flavour px4|ardupilot] [--kills-per-trial 2]
        [--learner NAME] [--timeout 300] [--keep DIR] [--json]

Not a unit test (a minute or more). Per trial, in a fresh temporary directory:

1. the built-in mock runs as its own process, ``planner sitl --mission M --bind 127.0.0.1:0``
   (a copy of the mission with ``truth.flavour`` set to ``--flavour`` and the knowledge base
   copied in, so every trial starts from the same one and the repository's file is not
   written), and outlives every planner process, as a real vehicle would;
2. ``planner fly --mission M --connect URL --arm --log-dir D --quiet --seed S`` is SIGKILLed once
   the decision log holds a random number of steps, then ``planner fly --resume D --arm
   --quiet`` is started, killed again at a later random step, and so on ``--kills-per-trial``
   times; the last resume flies to the end;
3. the mock is stopped with SIGINT and prints its counters (moves, bumps); the logs are checked.

Figures per trial (``K`` = the kills of the trial):

- ``killed_at``: the last step in the decision log right after each kill.
- ``steps_lost``: steps the vehicle flew that the final decision log does not hold, i.e.
  (mock moves + mock bumps) - (step records with ``outcome.sent``). In the instant mock every
  accepted neighbour setpoint is exactly one move or one bump (repeats are keep-alives, the
  re-take after a resume targets the cell the vehicle is in, RTL/land are no grid moves), and a
  step decided without traffic (a known obstacle, ``sent`` false) never reaches the vehicle, so
  the difference is the vehicle's steps the log lost. Promise: 0 <= lost <= K (at most the step
  in flight per kill). A negative value means the log holds steps the vehicle never flew.
- ``counted_twice``: repeated step numbers in the decision log (promise: 0); the numbers must be
  exactly 1..N, the log's steps before each kill must be unchanged in the final log, and each
  ``resume`` line must start right after the step logged at the kill.
- ``chain``: every step starts in the cell the previous one ended in (the first at the header's
  ``start_cell``) and moves at most one cell (promise: no break).
- ``finds``: every find logged before a kill is in the final summary with the same step, and the
  patients the vehicle reported (``NAMED_VALUE_INT PATIENT`` in the .tlog) are exactly the
  summary's finds.
- ``verify``: ``planner.flight.replay.verify`` reproduces every decision across the restarts.
- ``tlog``: ``bridge.tlog.read_tlog`` reads the .tlog end to end (no error) and every resumed run
  appended records after its kill.
- ``resume_s``: wall time from a kill to the first new step record of the resume (process
  start, imports, checkpoint, reconnect, re-take, first step).

Prints a table (or, with ``--json``, one JSON object); the exit code is 1 if any promise failed.
"""

from __future__ import annotations

import argparse
import json
import os
import random
import re
import shutil
import signal
import subprocess
import sys
import tempfile
import time
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any

import yaml

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from bridge.tlog import IN, read_tlog  # noqa: E402
from planner.flight.decision_log import read_decision_log  # noqa: E402
from planner.flight.replay import load_flight, verify  # noqa: E402

STEP_PREFIX = b'{"type":"step"'
POLL_S = 0.002  # as tests/test_resume.py: at ~2,000 steps/s a kill lands within a few steps
_CONNECT = re.compile(r"connect with (udpout:\S+?:\d+)")
_STOPPED = re.compile(r"stopped; (\d+) setpoints accepted, (\d+) moves, (\d+) bumps")


def _planner(*args: str) -> list[str]:
    # the venv's interpreter, so the same code runs whether or not .venv/bin is on PATH
    return [sys.executable, "-m", "planner", *args]


# ----------------------------------------------------------------------------------------------
# mission copy, mock process, log watching


def mission_copy(src: Path, flavour: str | None, dest: Path) -> tuple[Path, int]:
    """A copy of ``src`` in ``dest`` with ``truth.flavour`` set; returns (path, step budget)."""
    data = yaml.safe_load(src.read_text(encoding="utf-8"))
    base = src.resolve().parent
    truth = data.get("truth")
    if isinstance(truth, dict):
        if flavour is not None:
            truth["flavour"] = flavour
        if truth.get("file"):  # relative paths resolve against the mission's directory
            truth["file"] = str((base / truth["file"]).resolve())
    kb = data.get("knowledge_base")
    if isinstance(kb, dict) and kb.get("path"):
        # each trial gets its own copy: `update: true` writes to it, and trials stay independent
        orig = (base / kb["path"]).resolve()
        kb["path"] = str(dest / "kb.npz")
        if orig.exists():
            shutil.copyfile(orig, dest / "kb.npz")
    sitl = data.get("sitl")
    if isinstance(sitl, dict) and isinstance(sitl.get("signing"), dict):
        kf = sitl["signing"].get("key_file")
        if kf:
            sitl["signing"]["key_file"] = str((base / kf).resolve())
    out = dest / "mission.yaml"
    out.write_text(yaml.safe_dump(data, sort_keys=False), encoding="utf-8")
    budget = int((data.get("search") or {}).get("step_budget", 1000))
    return out, budget


class MockProcess:
    """``planner sitl`` in its own process on a free port; stop() returns its counters."""

    def __init__(self, mission: Path, workdir: Path) -> None:
        self.out_path = workdir / "sitl.out"
        self._out = open(self.out_path, "w", encoding="utf-8")  # noqa: SIM115 - closed in stop()
        self.proc = subprocess.Popen(
            _planner("sitl", "--mission", str(mission), "--bind", "127.0.0.1:0", "--quiet"),
            stdout=self._out,
            stderr=subprocess.STDOUT,
            env={**os.environ, "PYTHONUNBUFFERED": "1"},
            start_new_session=True,  # a Ctrl-C of the benchmark reaches it only via stop()
        )
        self.url = self._wait_url()

    def _wait_url(self) -> str:
        deadline = time.monotonic() + 30
        while time.monotonic() < deadline:
            m = _CONNECT.search(self.out_path.read_text(encoding="utf-8"))
            if m:
                return m.group(1)
            if self.proc.poll() is not None:
                break
            time.sleep(0.05)
        self.stop()
        raise RuntimeError(f"planner sitl did not start: {self.out_path.read_text()[-2000:]}")

    def stop(self) -> dict[str, int]:
        if self.proc.poll() is None:
            self.proc.send_signal(signal.SIGINT)  # its KeyboardInterrupt path prints the counters
            try:
                self.proc.wait(timeout=15)
            except subprocess.TimeoutExpired:
                self.proc.kill()
                self.proc.wait()
        self._out.close()
        m = _STOPPED.search(self.out_path.read_text(encoding="utf-8"))
        if m is None:
            return {}
        return {"setpoints": int(m.group(1)), "moves": int(m.group(2)), "bumps": int(m.group(3))}


class LogWatch:
    """Counts the decision log's complete step lines, reading only what was appended."""

    def __init__(self, path: Path) -> None:
        self.path = path
        self.offset = 0
        self.tail = b""
        self.steps = 0

    def rewind_tail(self) -> None:
        # a resume cuts a line torn by the kill: continue from the last complete line
        self.offset -= len(self.tail)
        self.tail = b""

    def poll(self) -> int:
        try:
            with open(self.path, "rb") as f:
                f.seek(self.offset)
                data = f.read()
        except FileNotFoundError:
            return self.steps
        self.offset += len(data)
        lines = (self.tail + data).split(b"\n")
        self.tail = lines.pop()
        self.steps += sum(1 for ln in lines if ln.startswith(STEP_PREFIX))
        return self.steps


@dataclass
class Run:
    rc: int | None
    killed: bool
    t_start: float
    t_first_step: float | None  # monotonic time of the first step line this run wrote
    t_end: float
    stderr: str


def run_planner(cmd: list[str], watch: LogWatch, kill_at: int | None, timeout: float) -> Run:
    """Run a planner; SIGKILL it once the log holds ``kill_at`` steps (None: let it finish)."""
    watch.rewind_tail()
    base = watch.poll()
    err = tempfile.TemporaryFile()  # a file, not a pipe: a chatty child can never block on it
    t0 = time.monotonic()
    proc = subprocess.Popen(
        cmd, stdout=subprocess.DEVNULL, stderr=err, env={**os.environ, "PYTHONUNBUFFERED": "1"}
    )
    first: float | None = None
    killed = False
    try:
        while True:
            n = watch.poll()
            if first is None and n > base:
                first = time.monotonic()
            if kill_at is not None and n >= kill_at:
                os.kill(proc.pid, signal.SIGKILL)
                killed = True
                break
            if proc.poll() is not None:
                break
            if time.monotonic() - t0 > timeout:
                proc.kill()
                break
            time.sleep(POLL_S)
    finally:
        rc = proc.wait()
    t_end = time.monotonic()
    watch.poll()
    err.seek(0)
    text = err.read().decode(errors="replace")[-3000:]
    err.close()
    return Run(rc, killed, t0, first, t_end, text)


# ----------------------------------------------------------------------------------------------
# one trial


@dataclass
class Trial:
    trial: int
    learner_seed: int
    kill_targets: list[int]
    killed_at: list[int] = field(default_factory=list)
    steps: int = 0
    end_reason: str = ""
    final_rc: int | None = None
    mock: dict[str, int] = field(default_factory=dict)
    sent_logged: int = 0
    steps_lost: int | None = None
    counted_twice: int = 0
    numbering_ok: bool = False
    prefix_kept: bool = False
    resume_lines_ok: bool = False
    chain_breaks: int = 0
    finds_log: int = 0
    finds_vehicle: int = 0
    finds_kept: bool = False
    verify_ok: bool = False
    verify_msg: str = ""
    tlog_ok: bool = False
    tlog_records: int = 0
    tlog_error: str | None = None
    resume_s: list[float] = field(default_factory=list)
    failures: list[str] = field(default_factory=list)


def _steps(recs: list[dict[str, Any]]) -> list[dict[str, Any]]:
    return [r for r in recs if r.get("type") == "step"]


def _kill_targets(rnd: random.Random, budget: int, k: int) -> list[int]:
    # distinct, increasing, anywhere in the flight (a kill at step 1 is a valid case too)
    k = min(k, max(0, budget - 1))
    return sorted(rnd.sample(range(1, budget), k))


def run_trial(
    i: int, mission_src: Path, flavour: str | None, rnd: random.Random, k: int, args: Any
) -> Trial:
    work = Path(tempfile.mkdtemp(prefix=f"kill_resume_{i}_", dir=args.keep))
    mission, budget = mission_copy(mission_src, flavour, work)
    seed = rnd.randrange(1, 1_000_000)  # a different flight per trial, reproducible by --seed
    t = Trial(i, seed, _kill_targets(rnd, budget, k))
    logs = work / "flight"
    dlog = logs / "decisions.jsonl"
    watch = LogWatch(dlog)
    snapshots: list[list[dict[str, Any]]] = []  # the log's steps right after each kill
    kill_wall: list[float] = []  # Unix times of the kills, against the .tlog's timestamps
    mock = MockProcess(mission, work)
    try:
        cmd = _planner(
            "fly", "--mission", str(mission), "--connect", mock.url, "--arm",
            "--log-dir", str(logs), "--quiet", "--seed", str(seed),
            *(["--learner", args.learner] if args.learner else []),
        )  # fmt: skip
        t_kill: float | None = None
        targets = list(t.kill_targets)
        while True:
            target = None
            if targets:
                # the previous kill may have overshot this target by a few steps
                target = max(targets.pop(0), (t.killed_at[-1] + 1) if t.killed_at else 1)
            run = run_planner(cmd, watch, target, args.timeout)
            if t_kill is not None:
                if run.t_first_step is None:
                    t.failures.append("a resume wrote no step")
                else:
                    t.resume_s.append(run.t_first_step - t_kill)
            if not run.killed:
                t.final_rc = run.rc
                if run.rc != 0:
                    t.failures.append(f"last run exited {run.rc}: {run.stderr.strip()[-500:]}")
                break
            t_kill = run.t_end
            kill_wall.append(time.time())
            steps = _steps(list(read_decision_log(dlog)))
            t.killed_at.append(steps[-1]["step"] if steps else 0)
            snapshots.append(steps)
            cmd = _planner("fly", "--resume", str(logs), "--arm", "--quiet")
    finally:
        t.mock = mock.stop()
    check_trial(t, logs, snapshots, kill_wall)
    if args.keep is None:
        shutil.rmtree(work, ignore_errors=True)
    return t


def check_trial(
    t: Trial, logs: Path, snapshots: list[list[dict[str, Any]]], kill_wall: list[float]
) -> None:
    recs = list(read_decision_log(logs / "decisions.jsonl"))
    steps = _steps(recs)
    kills = len(t.killed_at)
    t.steps = len(steps)
    nums = [r["step"] for r in steps]
    t.counted_twice = len(nums) - len(set(nums))
    t.numbering_ok = nums == list(range(1, len(nums) + 1))
    t.prefix_kept = all(steps[: len(s)] == s for s in snapshots)
    resumes = [r for r in recs if r.get("type") == "resume"]
    t.resume_lines_ok = [r.get("after_step") for r in resumes] == t.killed_at

    # the chain: each step starts where the previous one ended, one cell at most
    header = next((r for r in recs if r.get("type") == "header"), {})
    prev = header.get("start_cell")
    for r in steps:
        cell, after = r["cell"], r["outcome"]["cell"]
        if (prev is not None and list(cell) != list(prev)) or (
            abs(after[0] - cell[0]) + abs(after[1] - cell[1]) > 1
        ):
            t.chain_breaks += 1
        prev = after

    # steps lost: what the vehicle flew against what the log holds as sent
    t.sent_logged = sum(1 for r in steps if r["outcome"].get("sent", True))
    if t.mock:
        t.steps_lost = t.mock["moves"] + t.mock["bumps"] - t.sent_logged

    summary: dict[str, Any] = {}
    sp = logs / "summary.json"
    if sp.exists():
        summary = json.loads(sp.read_text(encoding="utf-8"))
    t.end_reason = str(summary.get("end_reason", ""))
    final_found = {int(p): int(s) for p, s in (summary.get("found") or {}).items()}
    kept = all(
        final_found.get(p) == r["step"] for snap in snapshots for r in snap for p in r["found"]
    )
    t.finds_log = len(final_found)

    # the .tlog, end to end across the restarts; the vehicle's own patient reports
    reader = read_tlog(logs / "flight.tlog")
    stamps: list[float] = []
    seen: set[int] = set()
    for rec in reader:
        stamps.append(rec.timestamp)
        m = rec.msg
        if rec.direction == IN and m.get_type() == "NAMED_VALUE_INT":
            name = m.name.decode() if isinstance(m.name, bytes) else str(m.name)
            if name.rstrip("\x00") == "PATIENT":
                seen.add(int(m.value))
    t.tlog_records = reader.records
    t.tlog_error = reader.error
    appended = all(any(s > kw for s in stamps) for kw in kill_wall)
    t.tlog_ok = reader.error is None and appended
    t.finds_vehicle = len(seen)
    t.finds_kept = (
        kept
        and seen == set(final_found)
        and sum(len(r["found"]) for r in steps) == len(final_found)
    )

    try:
        v = verify(load_flight(logs))
        t.verify_ok, t.verify_msg = bool(v.identical), v.message()
    except Exception as exc:  # a crash of verify is a failed promise, reported, not raised
        t.verify_ok, t.verify_msg = False, f"{type(exc).__name__}: {exc}"

    f = t.failures
    if not t.mock:
        f.append("the mock printed no counters")
    elif t.steps_lost is not None and not 0 <= t.steps_lost <= kills:
        f.append(
            f"steps lost {t.steps_lost} (promise 0..{kills}); mock {t.mock}, sent {t.sent_logged}"
        )
    if t.counted_twice:
        f.append(f"{t.counted_twice} step numbers counted twice")
    if not t.numbering_ok:
        f.append("step numbers are not 1..N")
    if not t.prefix_kept:
        f.append("steps logged before a kill changed after the resume")
    if not t.resume_lines_ok:
        f.append(
            f"resume lines after {[r.get('after_step') for r in resumes]}, kills {t.killed_at}"
        )
    if t.chain_breaks:
        f.append(f"{t.chain_breaks} breaks in the step chain")
    if not t.finds_kept:
        f.append(f"finds: log {sorted(final_found.items())}, vehicle {sorted(seen)}, kept {kept}")
    if not t.verify_ok:
        f.append(f"verify: {t.verify_msg}")
    if not t.tlog_ok:
        f.append(f"tlog: error {t.tlog_error}, appended after every kill {appended}")
    if summary and summary.get("link", {}).get("resumes") != kills:
        f.append(f"summary link.resumes {summary.get('link', {}).get('resumes')} != {kills}")
    if summary and summary.get("steps") != len(steps):
        f.append(f"summary steps {summary.get('steps')} != logged {len(steps)}")


# ----------------------------------------------------------------------------------------------
# report


def totals(trials: list[Trial]) -> dict[str, Any]:
    lost = [t.steps_lost for t in trials if t.steps_lost is not None]
    rs = [s for t in trials for s in t.resume_s]
    return {
        "trials": len(trials),
        "kills": sum(len(t.killed_at) for t in trials),
        "steps_lost_total": sum(lost),
        "steps_lost_max": max(lost, default=0),
        "counted_twice": sum(t.counted_twice for t in trials),
        "chain_breaks": sum(t.chain_breaks for t in trials),
        "finds_kept": sum(t.finds_kept for t in trials),
        "verify_ok": sum(t.verify_ok for t in trials),
        "tlog_ok": sum(t.tlog_ok for t in trials),
        "resume_s_median": sorted(rs)[len(rs) // 2] if rs else None,
        "resume_s_max": max(rs, default=None),
        "failed_trials": sum(bool(t.failures) for t in trials),
    }


def print_table(trials: list[Trial], tot: dict[str, Any], head: str) -> None:
    print(head)
    print(
        f"{'trial':>5} {'killed at':>14} {'steps':>6} {'lost':>4} {'twice':>5} {'chain':>5} "
        f"{'finds':>7} {'verify':>6} {'tlog':>4} {'resume s':>12}  ok"
    )
    for t in trials:
        print(
            f"{t.trial:>5} {','.join(map(str, t.killed_at)):>14} {t.steps:>6} "
            f"{'?' if t.steps_lost is None else t.steps_lost:>4} {t.counted_twice:>5} "
            f"{'ok' if not t.chain_breaks else t.chain_breaks:>5} "
            f"{f'{t.finds_log}/{t.finds_vehicle}' + ('' if t.finds_kept else '!'):>7} "
            f"{'ok' if t.verify_ok else 'FAIL':>6} {'ok' if t.tlog_ok else 'FAIL':>4} "
            f"{','.join(f'{s:.2f}' for s in t.resume_s):>12}  {'yes' if not t.failures else 'NO'}"
        )
    print(
        f"trials {tot['trials']}, kills {tot['kills']}: steps lost {tot['steps_lost_total']} "
        f"(max {tot['steps_lost_max']} per trial), counted twice {tot['counted_twice']}, chain "
        f"breaks {tot['chain_breaks']}, finds kept {tot['finds_kept']}/{tot['trials']}, verify ok "
        f"{tot['verify_ok']}/{tot['trials']}, tlog ok {tot['tlog_ok']}/{tot['trials']}, resume "
        f"median {tot['resume_s_median'] or 0:.2f} s, max {tot['resume_s_max'] or 0:.2f} s"
    )
    for t in trials:
        for f in t.failures:
            print(f"  trial {t.trial}: FAIL {f}")


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--trials", type=int, default=10)
    p.add_argument("--seed", type=int, default=1, help="kill steps and learner seeds")
    p.add_argument("--mission", type=Path, default=ROOT / "missions" / "quake_a.yaml")
    p.add_argument("--flavour", choices=("px4", "ardupilot"), help="default: the mission's")
    p.add_argument(
        "--learner", help="planner fly --learner (sarsa_lambda bumps into obstacles; explorer not)"
    )
    p.add_argument("--kills-per-trial", type=int, default=2, metavar="K")
    p.add_argument("--timeout", type=float, default=300.0, help="seconds per planner run")
    p.add_argument("--keep", metavar="DIR", help="keep each trial's files under DIR")
    p.add_argument("--json", action="store_true", help="one JSON object instead of the table")
    args = p.parse_args(argv)
    if args.keep is not None:
        Path(args.keep).mkdir(parents=True, exist_ok=True)
    rnd = random.Random(args.seed)
    trials: list[Trial] = []
    t0 = time.monotonic()
    for i in range(1, args.trials + 1):
        trials.append(run_trial(i, args.mission, args.flavour, rnd, args.kills_per_trial, args))
        if not args.json:
            print(f"trial {i}/{args.trials} done ({time.monotonic() - t0:.0f} s)", file=sys.stderr)
    tot = totals(trials)
    ok = tot["failed_trials"] == 0
    if args.json:
        out = {
            "mission": str(args.mission),
            "flavour": args.flavour,
            "seed": args.seed,
            "kills_per_trial": args.kills_per_trial,
            "ok": ok,
            "totals": tot,
            "trials": [asdict(t) for t in trials],
            "wall_s": round(time.monotonic() - t0, 1),
        }
        print(json.dumps(out))
    else:
        head = (
            f"kill -9 at a random step, then --resume: {args.mission.name}, flavour "
            f"{args.flavour or 'from mission'}, seed {args.seed}, "
            f"{args.kills_per_trial} kills/trial"
        )
        print_table(trials, tot, head)
    return 0 if ok else 1


if __name__ == "__main__":
    sys.exit(main())
