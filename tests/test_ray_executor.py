"""``--executor ray`` (issue 7): same numbers as the local pool, resume, lost workers redone.

One local Ray (2 CPUs, loopback only) serves the whole module; executors made while it runs use
it and leave it running. Without ray installed every test but the install-hint one is skipped.
"""

from __future__ import annotations

import functools
import os
import sys
import uuid
from collections.abc import Callable, Iterator, Sequence
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from planner.cli import main as cli_main
from planner.errors import UserError
from planner.experiments import get_study, ray_executor
from planner.experiments.executor import Executor, make_executor
from planner.experiments.runner import load_run, run_study
from planner.experiments.sizes import QUICK

SEEDS = [0, 1, 2]


@pytest.fixture(scope="module")
def ray_exec() -> Iterator[Any]:
    ray = pytest.importorskip("ray")
    # Ray workers cannot import this test module: ship its helpers by value.
    ray.cloudpickle.register_pickle_by_value(sys.modules[__name__])
    with pytest.MonkeyPatch.context() as mp:
        # Others edit this checkout while tests run; a worker started after an edit (the kill
        # tests start some) really runs other code, which the source check would rightly
        # refuse. The check itself is tested with a version below.
        mp.setattr(ray_executor, "CHECKED", tuple(k for k in ray_executor.CHECKED if k != "source"))
        ex = make_executor("ray", 2)
        try:
            yield ex
        finally:
            ex.close()
            assert not ray.is_initialized()


# ---- helpers that run on the workers (module level so they pickle) --------------------------


def _counted(fn: Callable[[Any], Any], marks: str, item: Any) -> Any:
    """Leave one file per execution (workers are other processes: count on disk)."""
    Path(marks).mkdir(parents=True, exist_ok=True)
    (Path(marks) / uuid.uuid4().hex).touch()
    return fn(item)


def _key(item: Any) -> tuple[Any, Any]:
    # not the item itself: on Ray a run's path points at a worker-local temporary file
    return getattr(item, "config", None), getattr(item, "seed", item)


def _die_first_time(fn: Callable[[Any], Any], marker: str, victim: Any, item: Any) -> Any:
    """Kill the worker process (no cleanup, no exception) the first time ``victim`` runs."""
    if _key(item) == victim and not os.path.exists(marker):
        Path(marker).touch()
        os._exit(1)
    return fn(item)


def _always_die(item: Any) -> Any:
    os._exit(1)


def _fail_on_one(marks: str, item: int) -> int:
    Path(marks).mkdir(parents=True, exist_ok=True)
    (Path(marks) / uuid.uuid4().hex).touch()
    if item == 1:
        raise ValueError("bad run 1")
    return item


class Wrapping:
    """An executor passing ``wrap(fn)`` to ``inner`` and stopping (as Ctrl-C would) after
    ``stop_after`` results; records what the runner asked it to run."""

    def __init__(self, inner: Executor, wrap: Callable[[Callable], Callable], stop_after=None):
        self.inner, self.wrap, self.stop_after = inner, wrap, stop_after
        self.name = inner.name
        self.asked: list[Any] = []

    def map_unordered(self, fn: Callable, items: Sequence[Any]) -> Iterator[tuple[Any, Any]]:
        self.asked = list(items)
        gen = self.inner.map_unordered(self.wrap(fn), items)
        try:
            for n, pair in enumerate(gen, 1):
                yield pair
                if self.stop_after is not None and n >= self.stop_after:
                    raise KeyboardInterrupt
        finally:
            gen.close()  # as the runner's loop unwinding would: cancels what is in flight

    def close(self) -> None:
        pass


def run_files(out: Path) -> dict[str, dict[str, np.ndarray]]:
    return {
        f.relative_to(out).as_posix(): load_run(f)[0] for f in sorted((out / "runs").rglob("*.npz"))
    }


def assert_same_runs(a: Path, b: Path) -> None:
    ra, rb = run_files(a), run_files(b)
    assert ra.keys() == rb.keys() and ra
    for k in ra:
        assert ra[k].keys() == rb[k].keys()
        for name in ra[k]:
            x, y = ra[k][name], rb[k][name]
            assert x.dtype == y.dtype and x.shape == y.shape, (k, name)
            assert x.tobytes() == y.tobytes(), (k, name)  # to the bit, NaNs included


def n_marks(d: Path) -> int:
    return len(list(d.iterdir())) if d.exists() else 0


# ---- tests ----------------------------------------------------------------------------------


def test_without_ray_one_line_with_the_install_command(monkeypatch, tmp_path, capsys) -> None:
    monkeypatch.setitem(sys.modules, "ray", None)  # import ray -> ImportError
    assert cli_main(["experiment", "traces", "--quick", "--executor", "ray",
                     "--out", str(tmp_path)]) == 2  # fmt: skip
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and 'pip install "quake-planner[cluster]"' in err[0]


def test_address_needs_ray_and_a_head() -> None:
    from planner.experiments.ray_executor import _check_reachable

    with pytest.raises(UserError, match="only with --executor ray"):
        make_executor("local", 2, address="127.0.0.1:6379")
    with pytest.raises(UserError, match="HOST:PORT"):
        _check_reachable("nowhere")
    with pytest.raises(UserError, match="no Ray head"):
        _check_reachable("127.0.0.1:1")


@pytest.mark.parametrize("study", ["traces", "strategy", "dynamic", "classical"])
def test_ray_equals_local_pool_to_the_bit(ray_exec, tmp_path: Path, study: str) -> None:
    st = get_study(study)
    pool = make_executor("local", 2)
    try:
        run_study(st, tmp_path / "local", SEEDS, QUICK, "paper", pool)
    finally:
        pool.close()
    run_study(st, tmp_path / "ray", SEEDS, QUICK, "paper", ray_exec)
    assert_same_runs(tmp_path / "local", tmp_path / "ray")
    for f in sorted((tmp_path / "local").glob("*.csv")):
        assert f.read_bytes() == (tmp_path / "ray" / f.name).read_bytes(), f.name


def test_interrupted_sweep_resumes_without_redoing_finished_runs(ray_exec, tmp_path) -> None:
    st = get_study("traces")
    out = tmp_path / "sweep"
    seeds = [0, 1, 2, 3]  # 2 configs x 4 seeds = 8 runs
    first = Wrapping(ray_exec, lambda fn: functools.partial(_counted, fn, str(tmp_path / "m1")),
                     stop_after=3)  # fmt: skip
    with pytest.raises(KeyboardInterrupt):
        run_study(st, out, seeds, QUICK, "paper", first)
    assert len(first.asked) == 8
    kept = run_files(out)
    assert len(kept) == 3  # exactly the results that reached the driver
    stamps = {p: (out / p).stat().st_mtime_ns for p in kept}

    second = Wrapping(ray_exec, lambda fn: functools.partial(_counted, fn, str(tmp_path / "m2")))
    info = run_study(st, out, seeds, QUICK, "paper", second)
    assert info.n_skipped == 3 and len(second.asked) == 5
    assert n_marks(tmp_path / "m2") == 5  # executions on the workers: only the missing runs
    assert {p: (out / p).stat().st_mtime_ns for p in kept} == stamps  # finished ones untouched

    run_study(st, tmp_path / "clean", seeds, QUICK, "paper", make_executor("local", 1))
    assert_same_runs(out, tmp_path / "clean")


def test_a_killed_workers_run_is_redone(ray_exec, tmp_path: Path) -> None:
    st = get_study("traces")
    marker = tmp_path / "killed"
    victim: list[Any] = []

    def wrap(fn: Callable) -> Callable:
        return functools.partial(_die_first_time, fn, str(marker), victim[0])

    class Pick(Wrapping):
        def map_unordered(self, fn, items):
            victim.append(_key(items[0]))  # the first run's worker dies mid-run
            return super().map_unordered(fn, items)

    info = run_study(st, tmp_path / "ray", SEEDS, QUICK, "paper", Pick(ray_exec, wrap))
    assert marker.exists() and info.n_runs == 6 and info.n_skipped == 0
    run_study(st, tmp_path / "serial", SEEDS, QUICK, "paper", make_executor("local", 1))
    assert_same_runs(tmp_path / "ray", tmp_path / "serial")


def test_a_run_that_always_kills_its_worker_is_reported(ray_exec) -> None:
    from planner.experiments.ray_executor import RayExecutor, RunLost

    ex = RayExecutor(max_retries=1)  # shares the module's Ray
    with pytest.raises(RunLost, match="2 times"):
        list(ex.map_unordered(_always_die, [0]))
    ex.close()
    assert ray_exec._ray.is_initialized()  # not its Ray to shut down


def test_a_runs_own_exception_is_raised_and_not_retried(ray_exec, tmp_path: Path) -> None:
    marks = tmp_path / "m"
    with pytest.raises(ValueError, match="bad run 1"):
        list(ray_exec.map_unordered(functools.partial(_fail_on_one, str(marks)), [1]))
    assert n_marks(marks) == 1


def test_a_worker_with_other_versions_is_refused(ray_exec) -> None:
    from planner.experiments.ray_executor import WorkerMismatch

    expected = ray_exec._expected
    ray_exec._expected = {**expected, "numpy": "0.0"}
    try:
        with pytest.raises(WorkerMismatch, match=r"numpy 2\S* \(driver 0.0\)"):
            list(ray_exec.map_unordered(abs, [-1]))
    finally:
        ray_exec._expected = expected


def test_in_flight_cap_still_runs_everything(ray_exec, tmp_path: Path) -> None:
    from planner.experiments.ray_executor import RayExecutor

    ex = RayExecutor()  # shares the module's Ray
    ex._in_flight = 2  # as --jobs 2 with --address
    marks = tmp_path / "m"
    got = dict(ex.map_unordered(functools.partial(_counted, abs, str(marks)), range(-7, 0)))
    assert got == {i: -i for i in range(-7, 0)} and n_marks(marks) == 7


def test_cli_runs_a_study_on_ray(ray_exec, tmp_path: Path) -> None:
    import json

    out = tmp_path / "cli"
    assert cli_main(["experiment", "traces", "--quick", "--seeds", "1", "--executor", "ray",
                     "--out", str(out), "--no-progress"]) == 0  # fmt: skip
    settings = json.loads((out / "settings.json").read_text())
    assert settings["executor"]["name"] == "ray"
    assert (out / "report.md").exists() and len(run_files(out)) == 2
