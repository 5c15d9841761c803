"""The knowledge base file: round trip, merge, atomic write, corrupt and mismatched files."""

from __future__ import annotations

import json
import os
from pathlib import Path

import numpy as np
import pytest

from planner.errors import UserError
from planner.knowledge import FORMAT_VERSION, KnowledgeBase, Trajectory


def traj(env_id: int, n: int = 3, source: str = "pretrain") -> Trajectory:
    s = np.arange(n)
    return Trajectory(s, np.full(n, 3), s + 1, env_return=2.0 * env_id, source=source,
                      env_id=env_id, seed=7, map_hash=f"h{env_id}", learner="sarsa_lambda",
                      protocol="paper", episode=env_id)  # fmt: skip


def test_round_trip(tmp_path: Path) -> None:
    kb = KnowledgeBase(20, 20, [traj(0), traj(1, 5), traj(2, 0, source="flight")])
    p = tmp_path / "kb.npz"
    kb.save(p)
    back = KnowledgeBase.load(p, 20, 20)
    assert len(back) == 3 and (back.width, back.height) == (20, 20)
    for a, b in zip(kb.trajectories, back.trajectories, strict=True):
        assert np.array_equal(a.states, b.states)
        assert np.array_equal(a.actions, b.actions)
        assert np.array_equal(a.next_states, b.next_states)
        assert a.env_return == b.env_return and a.provenance() == b.provenance()
    assert back.trajectories[2].length == 0 and back.trajectories[2].source == "flight"
    with np.load(p, allow_pickle=False) as z:
        assert int(z["format_version"]) == FORMAT_VERSION
        assert json.loads(str(z["provenance"]))[1]["map_hash"] == "h1"
    assert back.summary()["sources"] == {"pretrain": 2, "flight": 1}


def test_merge_and_add(tmp_path: Path) -> None:
    a = KnowledgeBase(20, 20, [traj(0), traj(1)])
    b = KnowledgeBase(20, 20, [traj(1), traj(2)])
    a.merge(b)
    assert [t.env_id for t in a.trajectories] == [0, 1, 2]  # the duplicate is skipped
    a.merge(a)
    assert len(a) == 3
    with pytest.raises(UserError, match="20x20"):
        a.merge(KnowledgeBase(10, 10))
    with pytest.raises(ValueError, match="off the"):
        a.add(Trajectory([399], [0], [400], 0.0))


def test_save_is_atomic_and_leaves_no_temporary(tmp_path: Path, monkeypatch) -> None:
    p = tmp_path / "kb.npz"
    KnowledgeBase(20, 20, [traj(0)]).save(p)
    before = p.read_bytes()

    def boom(*args, **kwargs):
        raise OSError("disk full")

    monkeypatch.setattr(os, "replace", boom)
    with pytest.raises(OSError, match="disk full"):
        KnowledgeBase(20, 20, [traj(0), traj(1)]).save(p)
    assert p.read_bytes() == before  # the old file is intact
    assert sorted(os.listdir(tmp_path)) == ["kb.npz"]


def test_save_into_a_missing_directory_is_a_user_error(tmp_path: Path) -> None:
    with pytest.raises(UserError, match="does not exist"):
        KnowledgeBase(20, 20).save(tmp_path / "missing" / "kb.npz")


def test_wrong_grid_size_names_the_file(tmp_path: Path) -> None:
    p = tmp_path / "kb.npz"
    KnowledgeBase(20, 20, [traj(0)]).save(p)
    with pytest.raises(UserError) as e:
        KnowledgeBase.load(p, 30, 20)
    assert str(p) in str(e.value) and "20x20" in str(e.value) and "30x20" in str(e.value)
    with pytest.raises(UserError, match="grid size"):
        KnowledgeBase.load_or_new(p, 30, 20)
    assert len(KnowledgeBase.load_or_new(tmp_path / "new.npz", 30, 20)) == 0


@pytest.mark.parametrize(
    "content, problem",
    [
        (b"", "corrupt"),
        (b"PK\x03\x04 this is not a zip", "corrupt"),
        (b"hello world", "corrupt"),
    ],
)
def test_corrupt_file_is_a_user_error(tmp_path: Path, content: bytes, problem: str) -> None:
    p = tmp_path / "kb.npz"
    p.write_bytes(content)
    with pytest.raises(UserError) as e:
        KnowledgeBase.load(p)
    assert str(p) in str(e.value) and problem in str(e.value)


def test_truncated_and_foreign_files(tmp_path: Path) -> None:
    p = tmp_path / "kb.npz"
    KnowledgeBase(20, 20, [traj(0), traj(1)]).save(p)
    data = p.read_bytes()
    p.write_bytes(data[: len(data) // 2])
    with pytest.raises(UserError, match="corrupt"):
        KnowledgeBase.load(p)
    np.savez(p, x=np.zeros(3))
    with pytest.raises(UserError, match="not a knowledge base"):
        KnowledgeBase.load(p)
    with pytest.raises(UserError, match="no such"):
        KnowledgeBase.load(tmp_path / "missing.npz")
    with pytest.raises(UserError, match="cannot read"):
        KnowledgeBase.load(tmp_path)  # a directory


def _rewrite(p: Path, **changes: np.ndarray) -> None:
    with np.load(p, allow_pickle=False) as z:
        d = {k: z[k] for k in z.files}
    d.update(changes)
    np.savez(p, **d)


def test_inconsistent_or_newer_files(tmp_path: Path) -> None:
    p = tmp_path / "kb.npz"
    KnowledgeBase(20, 20, [traj(0), traj(1)]).save(p)
    _rewrite(p, format_version=np.array(FORMAT_VERSION + 1))
    with pytest.raises(UserError, match="format_version"):
        KnowledgeBase.load(p)
    KnowledgeBase(20, 20, [traj(0), traj(1)]).save(p)
    _rewrite(p, offsets=np.array([0, 2, 99]))
    with pytest.raises(UserError, match="inconsistent"):
        KnowledgeBase.load(p)
    KnowledgeBase(20, 20, [traj(0), traj(1)]).save(p)
    _rewrite(p, states=np.full(6, 500, dtype=np.int32))
    with pytest.raises(UserError, match="out of range"):
        KnowledgeBase.load(p)
