"""The lifelong knowledge base: ``D*``, the best trajectory of every earlier environment or flight.

A :class:`KnowledgeBase` is a grid size plus a list of :class:`Trajectory` records, each with its
provenance. It lives in one ``.npz`` file that outlives the process and grows with every
environment (``planner pretrain``) or flight; :class:`planner.sr.SRHeuristic` turns it into the
shaping reward.

File format (``format_version`` 1; a NumPy ``.npz`` archive, every array plain, no pickles):

=================  ==================  ======================================================
key                dtype, shape        meaning
=================  ==================  ======================================================
``format_version`` int64, ()           1
``kind``           str, ()             ``"quake-planner knowledge base"``
``width``          int64, ()           grid width ``W`` (cells)
``height``         int64, ()           grid height ``H``
``offsets``        int64, (n + 1,)     trajectory ``i`` is rows ``offsets[i]:offsets[i+1]``
``states``         int32, (T,)         state index ``s = y * W + x`` of each transition
``actions``        int8, (T,)          action 0 up, 1 down, 2 left, 3 right
``next_states``    int32, (T,)         state after the action (the bump keeps ``s``)
``env_return``     float64, (n,)       environment return of the episode (no shaping)
``provenance``     str, ()             JSON list of ``n`` dicts: ``source`` ("pretrain" or
                                       "flight"), ``env_id``, ``seed``, ``map_hash``
                                       (:func:`sim.generator.map_hash`), ``learner``,
                                       ``protocol``, ``episode``, ``created`` (UTC ISO time)
``meta``           str, ()             JSON dict about the whole file (``created``, ``updated``,
                                       free-form notes); may be ``{}``
=================  ==================  ======================================================

Writes are atomic: the archive goes to a temporary file in the same directory, is flushed to
disk, then ``os.replace``-d over the target, so a crash never leaves half a knowledge base.
A missing, corrupt or foreign file, an unknown ``format_version``, inconsistent arrays, or a grid
size other than the one asked for raise :class:`planner.errors.UserError` naming the file.
"""

from __future__ import annotations

import json
import os
import tempfile
import zipfile
from dataclasses import dataclass, field
from datetime import UTC, datetime
from pathlib import Path
from typing import Any

import numpy as np

from planner.errors import UserError, user_error

FORMAT_VERSION = 1
KIND = "quake-planner knowledge base"
SOURCES = ("pretrain", "flight")
_KEYS = ("format_version", "kind", "width", "height", "offsets", "states", "actions",
         "next_states", "env_return", "provenance")  # fmt: skip


def _now() -> str:
    return datetime.now(UTC).replace(microsecond=0).isoformat()


@dataclass
class Trajectory:
    """One best trajectory: transitions ``(states[i], actions[i], next_states[i])``."""

    states: np.ndarray
    actions: np.ndarray
    next_states: np.ndarray
    env_return: float
    source: str = "pretrain"
    env_id: int = -1
    seed: int = -1
    map_hash: str = ""
    learner: str = ""
    protocol: str = ""
    episode: int = -1
    created: str = field(default_factory=_now)

    def __post_init__(self) -> None:
        self.states = np.asarray(self.states, dtype=np.int64).reshape(-1)
        self.actions = np.asarray(self.actions, dtype=np.int64).reshape(-1)
        self.next_states = np.asarray(self.next_states, dtype=np.int64).reshape(-1)
        if not (self.states.shape == self.actions.shape == self.next_states.shape):
            raise ValueError("states, actions and next_states differ in length")
        self.env_return = float(self.env_return)

    @property
    def length(self) -> int:
        return int(self.states.shape[0])

    def provenance(self) -> dict[str, Any]:
        return {
            "source": self.source,
            "env_id": int(self.env_id),
            "seed": int(self.seed),
            "map_hash": self.map_hash,
            "learner": self.learner,
            "protocol": self.protocol,
            "episode": int(self.episode),
            "created": self.created,
        }


class KnowledgeBase:
    """``D*`` for one grid size (see the module docstring for the file format)."""

    def __init__(self, width: int, height: int, trajectories: list[Trajectory] | None = None,
                 meta: dict[str, Any] | None = None) -> None:  # fmt: skip
        self.width = int(width)
        self.height = int(height)
        self.trajectories: list[Trajectory] = []
        self.meta: dict[str, Any] = dict(meta or {})
        for t in trajectories or []:
            self.add(t)

    def __len__(self) -> int:
        return len(self.trajectories)

    def __repr__(self) -> str:
        return f"KnowledgeBase({self.width}x{self.height}, {len(self)} trajectories)"

    @property
    def n_states(self) -> int:
        return self.width * self.height

    @property
    def n_transitions(self) -> int:
        return sum(t.length for t in self.trajectories)

    def check_grid(self, width: int, height: int, source: str = "knowledge base") -> None:
        """:class:`UserError` unless the grid is ``width x height``."""
        if (int(width), int(height)) != (self.width, self.height):
            raise user_error(
                source, "grid size",
                f"knowledge base is for a {self.width}x{self.height} grid, "
                f"this run uses {int(width)}x{int(height)}",
            )  # fmt: skip

    def add(self, t: Trajectory) -> None:
        """Append one trajectory (checked against the grid)."""
        n = self.n_states
        if t.source not in SOURCES:
            raise ValueError(f"trajectory source must be one of {SOURCES}, got {t.source!r}")
        if t.length:
            if (
                min(t.states.min(), t.next_states.min()) < 0
                or max(t.states.max(), t.next_states.max()) >= n
            ):
                raise ValueError(f"trajectory has a state off the {self.width}x{self.height} grid")
            if t.actions.min() < 0 or t.actions.max() > 3:
                raise ValueError("trajectory has an action outside 0..3")
        self.trajectories.append(t)

    def merge(self, other: KnowledgeBase, source: str = "knowledge base") -> KnowledgeBase:
        """Append every trajectory of ``other`` (same grid) to this one; returns ``self``.
        Trajectories already present (same provenance and the same transitions) are skipped, so
        merging a file into itself or twice is harmless."""
        self.check_grid(other.width, other.height, source)
        have = {_identity(t) for t in self.trajectories}
        for t in other.trajectories:
            key = _identity(t)
            if key not in have:
                self.add(t)
                have.add(key)
        return self

    # -- file --------------------------------------------------------------------------------
    def save(self, path: str | os.PathLike[str]) -> None:
        """Write atomically (temporary file in the same directory, then ``os.replace``)."""
        path = Path(path)
        lengths = np.array([t.length for t in self.trajectories], dtype=np.int64)
        offsets = np.concatenate([[0], np.cumsum(lengths)]).astype(np.int64)

        def cat(attr: str, dtype: type) -> np.ndarray:
            parts = [getattr(t, attr) for t in self.trajectories]
            return np.concatenate(parts).astype(dtype) if parts else np.zeros(0, dtype)

        meta = dict(self.meta)
        meta.setdefault("created", _now())
        meta["updated"] = _now()
        arrays = {
            "format_version": np.array(FORMAT_VERSION, dtype=np.int64),
            "kind": np.array(KIND),
            "width": np.array(self.width, dtype=np.int64),
            "height": np.array(self.height, dtype=np.int64),
            "offsets": offsets,
            "states": cat("states", np.int32),
            "actions": cat("actions", np.int8),
            "next_states": cat("next_states", np.int32),
            "env_return": np.array([t.env_return for t in self.trajectories], dtype=np.float64),
            "provenance": np.array(json.dumps([t.provenance() for t in self.trajectories])),
            "meta": np.array(json.dumps(meta)),
        }
        directory = path.parent if str(path.parent) else Path(".")
        if not directory.is_dir():
            raise user_error(str(path), "file", f"directory {str(directory)!r} does not exist")
        fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", suffix=".tmp", dir=directory)
        try:
            with os.fdopen(fd, "wb") as f:
                np.savez_compressed(f, **arrays)
                f.flush()
                os.fsync(f.fileno())
            os.replace(tmp, path)
        except BaseException:
            if os.path.exists(tmp):
                os.unlink(tmp)
            raise
        self.meta = meta

    @classmethod
    def load(cls, path: str | os.PathLike[str], width: int | None = None,
             height: int | None = None) -> KnowledgeBase:  # fmt: skip
        """Read a file; with ``width``/``height`` also check the grid size."""
        src = str(path)
        if not os.path.exists(src):
            raise user_error(src, "file", "no such knowledge base file")
        try:
            with open(src, "rb") as f:
                magic = f.read(4)
        except OSError as exc:  # a directory, no permission, ...
            raise user_error(src, "file", f"cannot read it ({exc.strerror or exc})") from exc
        if magic != b"PK\x03\x04":  # every .npz is a zip archive
            raise user_error(src, "file", "corrupt or not a knowledge base (not an .npz archive)")
        try:
            with np.load(src, allow_pickle=False) as z:
                missing = [k for k in _KEYS if k not in z.files]
                if missing:
                    raise user_error(src, "format", f"not a knowledge base (missing {missing})")
                data = {k: z[k] for k in z.files}
        except UserError:
            raise
        except (zipfile.BadZipFile, OSError, ValueError, EOFError, KeyError) as exc:
            raise user_error(src, "file", f"corrupt or not a knowledge base .npz ({exc})") from exc
        kb = cls._from_arrays(data, src)
        if width is not None and height is not None:
            kb.check_grid(width, height, src)
        return kb

    @classmethod
    def _from_arrays(cls, z: dict[str, np.ndarray], src: str) -> KnowledgeBase:
        def bad(problem: str) -> UserError:
            return user_error(src, "format", problem)

        try:
            kind = str(z["kind"][()])
            version = int(z["format_version"][()])
            width, height = int(z["width"][()]), int(z["height"][()])
            prov = json.loads(str(z["provenance"][()]))
            meta = json.loads(str(z["meta"][()])) if "meta" in z else {}
        except (ValueError, TypeError, IndexError) as exc:
            raise bad(f"unreadable header ({exc})") from exc
        if kind != KIND:
            raise bad(f"not a knowledge base (kind {kind!r})")
        if version != FORMAT_VERSION:
            raise bad(
                f"format_version {version} is not supported (this build reads {FORMAT_VERSION})"
            )
        if width < 1 or height < 1:
            raise bad(f"grid size {width}x{height} is invalid")
        offsets = z["offsets"].astype(np.int64)
        states, actions, nexts = z["states"], z["actions"], z["next_states"]
        rets = z["env_return"]
        n = offsets.shape[0] - 1
        n_sa = width * height
        if (
            n < 0 or offsets[0] != 0 or np.any(np.diff(offsets) < 0)
            or offsets[-1] != states.shape[0]
            or not (states.shape == actions.shape == nexts.shape)
            or rets.shape != (n,) or not isinstance(prov, list) or len(prov) != n
        ):  # fmt: skip
            raise bad("arrays are inconsistent (offsets, lengths or provenance count)")
        if states.size and (
            min(states.min(), nexts.min()) < 0 or max(states.max(), nexts.max()) >= n_sa
            or actions.min() < 0 or actions.max() > 3
        ):  # fmt: skip
            raise bad(f"a state or action is out of range for the {width}x{height} grid")
        trajs = []
        for i in range(n):
            a, b = int(offsets[i]), int(offsets[i + 1])
            p = prov[i] if isinstance(prov[i], dict) else {}
            try:
                trajs.append(Trajectory(
                    states=states[a:b], actions=actions[a:b], next_states=nexts[a:b],
                    env_return=float(rets[i]), source=str(p.get("source", "pretrain")),
                    env_id=int(p.get("env_id", -1)), seed=int(p.get("seed", -1)),
                    map_hash=str(p.get("map_hash", "")), learner=str(p.get("learner", "")),
                    protocol=str(p.get("protocol", "")), episode=int(p.get("episode", -1)),
                    created=str(p.get("created", "")),
                ))  # fmt: skip
            except (ValueError, TypeError) as exc:
                raise bad(f"trajectory {i}: {exc}") from exc
            if trajs[-1].source not in SOURCES:
                raise bad(f"trajectory {i}: unknown source {trajs[-1].source!r}")
        return cls(width, height, trajs, meta=meta if isinstance(meta, dict) else {})

    @classmethod
    def load_or_new(cls, path: str | os.PathLike[str], width: int, height: int) -> KnowledgeBase:
        """Load ``path`` if it exists (checking the grid), else an empty base."""
        if os.path.exists(path):
            return cls.load(path, width, height)
        return cls(width, height)

    def summary(self) -> dict[str, Any]:
        """Counts for reports: trajectories, transitions, sources, distinct maps."""
        return {
            "grid": f"{self.width}x{self.height}",
            "trajectories": len(self),
            "transitions": self.n_transitions,
            "sources": {s: sum(t.source == s for t in self.trajectories) for s in SOURCES},
            "maps": len({t.map_hash for t in self.trajectories}),
        }


def _identity(t: Trajectory) -> tuple[Any, ...]:
    return (t.source, t.env_id, t.seed, t.map_hash, t.episode, t.length,
            t.states.tobytes(), t.actions.tobytes(), t.next_states.tobytes())  # fmt: skip
