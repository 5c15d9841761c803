"""``planner pretrain``: writes, appends to and checks knowledge base files."""

from __future__ import annotations

from pathlib import Path

import pytest

from planner.cli import main
from planner.knowledge import KnowledgeBase

TINY = ["--width", "8", "--height", "8", "--obstacles", "8", "--patients", "2",
        "--episodes", "10", "--steps", "50", "--quiet"]  # fmt: skip


def test_pretrain_writes_and_appends(tmp_path: Path, capsys) -> None:
    out = tmp_path / "kb.npz"
    assert main(["pretrain", "--envs", "3", "--out", str(out), *TINY]) == 0
    text = capsys.readouterr().out
    assert "pretrained 3 environments" in text and "env-steps" in text and str(out) in text
    kb = KnowledgeBase.load(out, 8, 8)
    assert [t.env_id for t in kb.trajectories] == [0, 1, 2]
    assert {t.source for t in kb.trajectories} == {"pretrain"}
    assert main(["pretrain", "--envs", "2", "--out", str(out), "--append", *TINY]) == 0
    kb = KnowledgeBase.load(out, 8, 8)
    assert [t.env_id for t in kb.trajectories] == [0, 1, 2, 3, 4]  # continues, no repeats
    other = tmp_path / "other.npz"
    assert main(["pretrain", "--envs", "1", "--out", str(other), "--seed", "5", *TINY]) == 0
    assert main(["pretrain", "--envs", "1", "--out", str(out), "--append",
                 "--merge", str(other), *TINY]) == 0  # fmt: skip
    assert len(KnowledgeBase.load(out, 8, 8)) == 7


def test_pretrain_errors_are_one_line_exit_2(tmp_path: Path, capsys) -> None:
    out = tmp_path / "kb.npz"
    assert main(["pretrain", "--envs", "1", "--out", str(out), *TINY]) == 0
    capsys.readouterr()
    assert main(["pretrain", "--envs", "1", "--out", str(out), *TINY]) == 2
    assert "--append" in capsys.readouterr().err
    wrong = [a if a != "8" else "9" for a in TINY]
    assert main(["pretrain", "--envs", "1", "--out", str(out), "--append", *wrong]) == 2
    err = capsys.readouterr().err.strip()
    assert err.count("\n") == 0 and str(out) in err and "8x8" in err and "9x9" in err
    bad = tmp_path / "bad.npz"
    bad.write_text("not a knowledge base")
    assert main(["pretrain", "--envs", "1", "--out", str(bad), "--append", *TINY]) == 2
    assert "corrupt" in capsys.readouterr().err
    assert main(["pretrain", "--envs", "0", "--out", str(tmp_path / "x.npz"), *TINY]) == 2
    assert main(["pretrain", "--envs", "1", "--out", str(tmp_path / "no" / "x.npz"), *TINY]) == 2
    assert "does not exist" in capsys.readouterr().err
    assert main(["pretrain", "--envs", "1", "--out", str(tmp_path / "y.npz"),
                 "--width", "3", "--height", "3", "--obstacles", "50", "--quiet"]) == 2  # fmt: skip


@pytest.mark.parametrize("learner", ["q_learning", "dyna_q", "nstep_sarsa"])
def test_pretrain_other_learners(tmp_path: Path, learner: str) -> None:
    out = tmp_path / "kb.npz"
    args = ["pretrain", "--envs", "1", "--out", str(out), "--learner", learner,
            "--protocol", "mission", *TINY]  # fmt: skip
    assert main(args) == 0
    assert KnowledgeBase.load(out).trajectories[0].learner == learner
