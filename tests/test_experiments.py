"""The studies end to end at --quick size: files, reports that parse, resumption, determinism."""

from __future__ import annotations

import csv
import json
from pathlib import Path

import pytest

from planner.cli import main as cli_main
from planner.experiments import STUDIES, get_study
from planner.experiments.executor import SerialExecutor, make_executor
from planner.experiments.runner import run_study
from planner.experiments.sizes import QUICK

SEEDS = [0, 1]

# The raw CSVs each study must write, with their leading columns.
CSVS = {
    "episodes.csv": ["group", "row", "seed", "env", "episode", "env_return", "shaped_return"],
    "episode_curves.csv": ["group", "row", "seed", "episode", "mean_env_return"],
    "environments.csv": ["group", "row", "seed", "env", "mean_env_return", "mean_shaped_return"],
    "searches.csv": ["config", "case", "row", "T", "strategy", "seed", "test_map"],
    "pretraining.csv": ["config", "row", "seed", "env", "mean_env_return", "mean_shaped_return"],
    "classical.csv": ["env", "searcher", "seed", "test_map", "steps_to_first"],
}
EXPECTED = {
    "main": ["episodes.csv", "episode_curves.csv", "environments.csv"],
    "sr-impact": ["episodes.csv", "episode_curves.csv", "environments.csv"],
    "traces": ["episodes.csv", "episode_curves.csv", "environments.csv"],
    "obstacles": ["episodes.csv", "episode_curves.csv", "environments.csv"],
    "patients": ["episodes.csv", "episode_curves.csv", "environments.csv"],
    "strategy": ["searches.csv", "pretraining.csv"],
    "dynamic": ["searches.csv", "pretraining.csv", "episodes.csv", "environments.csv"],
    "classical": ["searches.csv", "pretraining.csv", "classical.csv"],
    "authors-code": ["episodes.csv", "episode_curves.csv", "environments.csv"],
}


@pytest.fixture(scope="module")
def quick_all(tmp_path_factory: pytest.TempPathFactory) -> Path:
    base = tmp_path_factory.mktemp("quick")
    for name in STUDIES:
        run_study(get_study(name), base / name, SEEDS, QUICK, get_study(name).protocols[0],
                  SerialExecutor())  # fmt: skip
    return base


def _tables(md: str) -> list[list[str]]:
    """Markdown tables of a report, as lists of lines; each must have a separator line."""
    out, cur = [], []
    for line in md.splitlines() + [""]:
        if line.startswith("|"):
            cur.append(line)
        elif cur:
            out.append(cur)
            cur = []
    return out


def test_every_study_is_covered() -> None:
    assert set(EXPECTED) == set(STUDIES)


@pytest.mark.parametrize("name", list(STUDIES))
def test_quick_study_outputs(quick_all: Path, name: str) -> None:
    out = quick_all / name
    md = (out / "report.md").read_text()
    assert md.startswith("# ")
    tables = _tables(md)
    assert tables, "report has no table"
    for t in tables:
        assert len(t) >= 3
        ncol = t[0].count("|")
        assert all(line.count("|") == ncol for line in t), t
        assert set(t[1].replace("|", "").replace(" ", "")) <= set(":-")
    for fname in EXPECTED[name]:
        with open(out / fname, newline="") as fh:
            rows = list(csv.reader(fh))
        assert rows[0][: len(CSVS[fname])] == CSVS[fname]
        assert len(rows) > 1
        assert all(len(r) == len(rows[0]) for r in rows)
    summary = json.loads((out / "summary.json").read_text())
    assert summary["study"] == name
    settings = json.loads((out / "settings.json").read_text())
    assert settings["seeds"] == SEEDS
    assert settings["size"]["n_envs"] == QUICK.n_envs
    assert settings["versions"]["quake-planner"]
    assert "git" in settings
    figs = summary["figures"]
    assert figs
    for f in figs:
        assert (out / f).read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
        assert f"]({f})" in md


def test_reward_studies_report_env_and_shaped_returns(quick_all: Path) -> None:
    md = (quick_all / "obstacles" / "report.md").read_text()
    assert "Environment return" in md and "Shaped return" in md
    assert "7.56" in md  # Table 2's published value beside ours
    s = json.loads((quick_all / "main" / "summary.json").read_text())
    cfg = s["configs"]["sr_sarsa_lambda"]
    assert {"env_return", "shaped_return"} <= set(cfg)


def test_resume_skips_finished_runs(tmp_path: Path) -> None:
    st = get_study("traces")
    first = run_study(st, tmp_path, SEEDS, QUICK, "paper", SerialExecutor())
    assert first.n_skipped == 0 and first.n_runs == 4
    files = sorted((tmp_path / "runs").rglob("*.npz"))
    assert len(files) == 4
    stamps = {f: f.stat().st_mtime_ns for f in files}
    again = run_study(st, tmp_path, SEEDS, QUICK, "paper", SerialExecutor())
    assert again.n_skipped == 4
    assert {f: f.stat().st_mtime_ns for f in files} == stamps
    files[0].unlink()
    third = run_study(st, tmp_path, SEEDS, QUICK, "paper", SerialExecutor())
    assert third.n_skipped == 3 and files[0].exists()
    # other settings never reuse these runs
    other = run_study(st, tmp_path, SEEDS, QUICK, "mission", SerialExecutor())
    assert other.n_skipped == 0


def test_same_seed_same_numbers_on_any_executor(tmp_path: Path) -> None:
    st = get_study("strategy")
    run_study(st, tmp_path / "a", SEEDS, QUICK, "paper", SerialExecutor())
    pool = make_executor("local", 2)
    try:
        run_study(st, tmp_path / "b", SEEDS, QUICK, "paper", pool)
    finally:
        pool.close()
    for f in ("searches.csv", "pretraining.csv"):
        assert (tmp_path / "a" / f).read_bytes() == (tmp_path / "b" / f).read_bytes()


def test_an_extra_learner_row_is_one_argument(tmp_path: Path) -> None:
    st = get_study("strategy")
    run_study(st, tmp_path, [0], QUICK, "paper", SerialExecutor(),
              rows=("sr_sarsa_lambda", "sarsa_lambda"))  # fmt: skip
    md = (tmp_path / "report.md").read_text()
    assert "Depth-first exploration (static): SR Sarsa(λ)" in md
    assert "Depth-first exploration (static): Sarsa(λ)" in md
    with open(tmp_path / "searches.csv", newline="") as fh:
        assert {r["row"] for r in csv.DictReader(fh)} == {"sr_sarsa_lambda", "sarsa_lambda"}


def test_own_lifelong_loop_matches_run_lifelong() -> None:
    """Rows with their own SR scale run the engine's copy of the lifelong loop: at the package
    scale it must give run_lifelong's numbers exactly."""
    import dataclasses

    import numpy as np

    from planner.experiments import engine
    from planner.experiments.rows import ROWS

    row = ROWS["sr_sarsa_lambda"]
    size = dataclasses.replace(QUICK, n_episodes=30, max_steps=200)
    dist = engine.distribution({})
    a = engine.lifelong(dist, row, 3, size, "paper")
    b = engine.lifelong(dist, dataclasses.replace(row, sr_r_max=2.0), 3, size, "paper")
    assert (a["shaped_return"] - a["env_return"]).sum() > 0  # the SR term is in play
    for k in a:
        assert np.array_equal(a[k], b[k]), k


def test_searchers_start_where_the_learner_starts() -> None:
    from planner.experiments import engine
    from planner.lifelong import depth_first

    dist = engine.distribution({})
    for j in range(4):
        k = engine.TEST_MAP_BASE + j
        m = dist.sample_seeded(5, k)
        res = depth_first(m, step_budget=5, seed=5, env_id=k, protocol="mission")
        assert engine.test_start(m, 5, k) == res.start


def test_cli_runs_a_study_and_rejects_bad_input(tmp_path: Path, capsys) -> None:
    out = tmp_path / "t"
    assert cli_main(["experiment", "traces", "--quick", "--seeds", "1", "--out", str(out),
                     "--no-progress"]) == 0  # fmt: skip
    assert (out / "report.md").exists()
    assert "traces: 2 runs" in capsys.readouterr().out
    assert cli_main(["experiment", "nope", "--quick", "--out", str(out)]) == 2
    assert cli_main(["experiment", "traces", "--seeds", "0", "--out", str(out)]) == 2
    assert cli_main(["experiment", "main", "--rows", "bogus", "--out", str(out)]) == 2
    assert "unknown" in capsys.readouterr().err
