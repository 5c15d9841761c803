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


# -- damaged files the fuzzer found (fuzz/crashes, fixed): one line naming the file, no traceback


def _one_line_error(p: Path, *fragments: str) -> str:
    with pytest.raises(UserError) as e:
        KnowledgeBase.load(p, 4, 3)
    msg = str(e.value)
    assert msg.startswith(f"{p}: ") and "\n" not in msg, msg
    for frag in fragments:
        assert frag in msg, msg
    return msg


def _small(p: Path) -> bytes:
    kb = KnowledgeBase(4, 3)
    kb.add(Trajectory([0, 1, 2], [3, 3, 1], [1, 2, 6], 4.5, seed=1, created="2026-01-01"))
    kb.add(Trajectory([5], [0], [1], -1.0, source="flight", created="2026-01-02"))
    kb.save(p)  # compressed, as every real file
    return p.read_bytes()


def _central(data: bytes) -> list[int]:
    """Offsets of the zip's central directory entries."""
    out, i = [], data.find(b"PK\x01\x02")
    while i >= 0:
        out.append(i)
        i = data.find(b"PK\x01\x02", i + 1)
    return out


def _set_u16(data: bytearray, at: int, value: int) -> None:
    data[at : at + 2] = value.to_bytes(2, "little")


@pytest.mark.parametrize(
    "damage, fragment",
    [
        ("encrypted", "is encrypted"),  # RuntimeError from zipfile
        ("strong-encryption", "strong encryption"),  # NotImplementedError
        ("patched", "flag bit 5"),  # NotImplementedError
        ("version", "zip file version"),  # NotImplementedError, at np.load
        ("deflate", "zlib.error"),  # a damaged deflate stream
        ("method", "compression"),  # an unknown compression method
    ],
)
def test_damaged_zip_is_one_line(tmp_path: Path, damage: str, fragment: str) -> None:
    p = tmp_path / "kb.npz"
    data = bytearray(_small(p))
    cd = _central(data)
    for c in cd:
        flags = int.from_bytes(data[c + 8 : c + 10], "little")
        if damage == "encrypted":
            _set_u16(data, c + 8, flags | 0x1)
        elif damage == "strong-encryption":
            _set_u16(data, c + 8, flags | 0x40)
        elif damage == "patched":
            _set_u16(data, c + 8, flags | 0x20)
        elif damage == "version":
            _set_u16(data, c + 6, 109)  # "version needed to extract" 10.9
        elif damage == "method":
            _set_u16(data, c + 10, 77)
    if damage == "deflate":  # the first member's deflate stream: block type 3 (reserved)
        name_len = int.from_bytes(data[26:28], "little")
        extra_len = int.from_bytes(data[28:30], "little")
        data[30 + name_len + extra_len] = 0xFF
    p.write_bytes(bytes(data))
    _one_line_error(p, "corrupt or not a knowledge base", fragment)


def _arrays(p: Path) -> dict[str, np.ndarray]:
    _small(p)
    with np.load(p, allow_pickle=False) as z:
        return {k: z[k] for k in z.files}


def _bad_text(code_point: int) -> np.ndarray:
    """A 0-d str array holding a code point past U+10FFFF (str() of it: SystemError)."""
    return np.frombuffer(b"[" + b"\0" * 3 + code_point.to_bytes(4, "little"), "<U2").reshape(())


BAD_ARRAYS = [
    (
        "offsets",
        np.array("abc"),
        "field 'offsets' must be a 1-d integer array, got shape () dtype <U3",
    ),
    (
        "offsets",
        np.zeros((3, 3), bool),
        "field 'offsets' must be a 1-d integer array, got shape (3, 3)",
    ),
    ("offsets", np.zeros(0, np.int64), "field 'offsets' is empty"),
    ("offsets", np.array([0, 3, 2]), "field 'offsets' must rise from 0"),
    ("states", np.array(5, np.int32), "field 'states' must be a 1-d integer array, got shape ()"),
    ("states", np.array([0, 1, 2, 5], "|S4"), "field 'states' must be a 1-d integer array"),
    ("actions", np.array([3, 3, 1, 0], "|S4"), "field 'actions' must be a 1-d integer array"),
    ("next_states", np.array([1.5, 2, 6, 1], "<f4"), "dtype <f4"),  # add(): off the grid
    ("next_states", np.array([1, 2, 6, 1], "<c16"), "dtype <c16"),
    (
        "states",
        np.array([0, 1, 2, 12], np.int32),
        "field 'states': a state or action is out of range",
    ),
    ("actions", np.array([3, 3, 1, 4], np.int8), "out of range for 0..3, got 4"),
    ("next_states", np.array([1, 2, 6], np.int32), "'states', 'actions' and 'next_states' differ"),
    ("env_return", np.array([1.0]), "field 'env_return' has 1 values for 2 trajectories"),
    ("env_return", np.array(["a", "b"]), "field 'env_return' must be a 1-d number array"),
    ("kind", _bad_text(0x110000), "field 'kind' is not valid text"),
    ("provenance", _bad_text(0x7FFFFFFF), "field 'provenance' is not valid text"),
    ("provenance", np.array(["[]", "{}", "x"]), "field 'provenance' must be text"),
    ("meta", np.array(["{}"] * 5), "field 'meta' must be text"),
    ("provenance", np.array("[" * 100_000), "field 'provenance' is not valid JSON"),
    ("provenance", np.array("{}"), "field 'provenance' must be a list of 2 entries"),
    ("provenance", np.array('[{"env_id": 1e400}, {}]'), "trajectory 0: provenance"),
    ("provenance", np.array('[{"seed": [1]}, {}]'), "trajectory 0: provenance"),
    ("format_version", np.array(True), "field 'format_version' must be an integer"),
    ("width", np.array(4.0), "field 'width' must be an integer"),
    ("width", np.array([4, 4]), "field 'width' must be an integer"),
    ("width", np.array(2**40), "grid size 1099511627776x3 is invalid"),
    ("height", np.array("3"), "field 'height' must be an integer"),
]


@pytest.mark.parametrize(
    "key, value, fragment", BAD_ARRAYS, ids=[f"{k}-{i}" for i, (k, _, _) in enumerate(BAD_ARRAYS)]
)
def test_wrong_arrays_are_one_line(
    tmp_path: Path, key: str, value: np.ndarray, fragment: str
) -> None:
    p = tmp_path / "kb.npz"
    arrays = _arrays(p)
    arrays[key] = value
    np.savez(p, **arrays)
    _one_line_error(p, f"{p}: knowledge base: ", fragment)


def test_fuzzed_arrays_load_or_are_one_line(tmp_path: Path) -> None:
    """Every array swapped for arrays of every dtype and shape the fuzzer tries."""
    p = tmp_path / "kb.npz"
    base = _arrays(p)
    dtypes = ["<i8", "<i4", "|i1", "<u8", "<f8", "<f4", "|b1", "<U8", "|S4", "<c16"]
    shapes = [(), (0,), (1,), (4,), (2, 2)]
    for key in sorted(base):
        for dt in dtypes:
            for shape in shapes:
                arrays = dict(base)
                arrays[key] = np.zeros(shape, dt)
                np.savez(p, **arrays)
                try:
                    KnowledgeBase.load(p, 4, 3)
                except UserError as e:
                    assert "\n" not in str(e) and str(e).startswith(f"{p}: ")
