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
import zlib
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


_MAX_SIDE = 1 << 15  # a grid side beyond this is a damaged file, not a map


def _one_line(text: str) -> str:
    """``text`` on one line: whitespace runs (newlines included) become one space."""
    return " ".join(text.split())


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

        def corrupt(exc: BaseException) -> UserError:
            t = type(exc)
            name = t.__name__ if t.__module__ == "builtins" else f"{t.__module__}.{t.__name__}"
            why = _one_line(f"{name}: {exc}" if str(exc) else name)
            return user_error(src, "file", f"corrupt or not a knowledge base .npz ({why})")

        try:
            with np.load(src, allow_pickle=False) as z:
                missing = [k for k in _KEYS if k not in z.files]
                if missing:
                    raise user_error(src, "format", f"not a knowledge base (missing {missing})")
                data = {k: z[k] for k in z.files}
        except UserError:
            raise
        except (
            zipfile.BadZipFile,  # no / a damaged central directory
            zlib.error,  # a damaged deflate stream
            NotImplementedError,  # a zip version, compression method or flag zipfile lacks
            RuntimeError,  # "File ... is encrypted"
            OSError, ValueError, EOFError, KeyError, MemoryError,  # damaged .npy headers, sizes
        ) as exc:  # fmt: skip
            raise corrupt(exc) from exc
        except Exception as exc:  # anything else the zip / .npy layer raises on damaged bytes
            raise corrupt(exc) from exc
        kb = cls._from_arrays(data, src)
        if width is not None and height is not None:
            kb.check_grid(width, height, src)
        return kb

    @classmethod
    def _from_arrays(cls, z: dict[str, np.ndarray], src: str) -> KnowledgeBase:
        """Check every array's dtype, shape and range before using it: a damaged file is one
        :class:`UserError` naming the file and the field, never a traceback."""

        def bad(problem: str) -> UserError:
            return user_error(src, "knowledge base", _one_line(problem))

        def got(a: np.ndarray) -> str:
            return f"got shape {a.shape} dtype {a.dtype.str}"

        def integer(key: str) -> int:
            a = z[key]
            if a.ndim != 0 or a.dtype.kind not in "iu":
                raise bad(f"field {key!r} must be an integer (a 0-d integer array), {got(a)}")
            return int(a[()])

        def text(key: str) -> str:
            a = z[key]
            if a.ndim != 0 or a.dtype.kind != "U":
                raise bad(f"field {key!r} must be text (a 0-d str array), {got(a)}")
            try:  # not str(a[()]): code points past U+10FFFF make CPython raise SystemError
                return a.tobytes().decode("utf-32-le").rstrip("\0")
            except UnicodeDecodeError as exc:
                raise bad(f"field {key!r} is not valid text ({exc.reason})") from None

        def parsed(key: str) -> Any:
            try:
                return json.loads(text(key))
            except (ValueError, RecursionError) as exc:  # JSONDecodeError is a ValueError
                raise bad(f"field {key!r} is not valid JSON ({exc})") from None

        def vector(key: str, kinds: str, what: str) -> np.ndarray:
            a = z[key]
            if a.ndim != 1 or a.dtype.kind not in kinds:
                raise bad(f"field {key!r} must be a 1-d {what} array, {got(a)}")
            return a

        kind = text("kind")
        if kind != KIND:
            raise bad(f"not a knowledge base (kind {kind!r})")
        version = integer("format_version")
        if version != FORMAT_VERSION:
            raise bad(
                f"format_version {version} is not supported (this build reads {FORMAT_VERSION})"
            )
        width, height = integer("width"), integer("height")
        if not (1 <= width <= _MAX_SIDE and 1 <= height <= _MAX_SIDE):
            raise bad(f"grid size {width}x{height} is invalid")
        prov = parsed("provenance")
        meta = parsed("meta") if "meta" in z else {}
        offsets = vector("offsets", "iu", "integer").astype(np.int64)
        states = vector("states", "iu", "integer")
        actions = vector("actions", "iu", "integer")
        nexts = vector("next_states", "iu", "integer")
        rets = vector("env_return", "fiu", "number")
        n = offsets.shape[0] - 1
        n_sa = width * height
        if n < 0:
            raise bad("field 'offsets' is empty (it needs at least the leading 0)")
        if offsets[0] != 0 or np.any(np.diff(offsets) < 0) or offsets[-1] != states.shape[0]:
            raise bad(
                "arrays are inconsistent: field 'offsets' must rise from 0 to the number of "
                f"transitions ({states.shape[0]})"
            )
        if not (states.shape == actions.shape == nexts.shape):
            raise bad(
                "arrays are inconsistent: fields 'states', 'actions' and 'next_states' differ "
                f"in length ({states.shape[0]}, {actions.shape[0]}, {nexts.shape[0]})"
            )
        if rets.shape != (n,):
            raise bad(
                f"arrays are inconsistent: field 'env_return' has {rets.shape[0]} values "
                f"for {n} trajectories"
            )
        if not isinstance(prov, list) or len(prov) != n:
            has = f"{len(prov)} entries" if isinstance(prov, list) else type(prov).__name__
            raise bad(
                f"arrays are inconsistent: field 'provenance' must be a list of {n} entries "
                f"(one per trajectory), got {has}"
            )
        if states.size:
            for key, a, hi in (("states", states, n_sa - 1), ("next_states", nexts, n_sa - 1),
                               ("actions", actions, 3)):  # fmt: skip
                lo_v, hi_v = int(a.min()), int(a.max())
                if lo_v < 0 or hi_v > hi:
                    grid = f"the {width}x{height} grid" if hi != 3 else "0..3"
                    bad_v = lo_v if lo_v < 0 else hi_v
                    raise bad(f"field {key!r}: a state or action is out of range for {grid}, "
                              f"got {bad_v}")  # fmt: skip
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
            except (ValueError, TypeError, OverflowError) as exc:
                raise bad(f"trajectory {i}: provenance {exc}") from exc
            if trajs[-1].source not in SOURCES:
                raise bad(f"trajectory {i}: unknown source {trajs[-1].source!r}")
        try:
            return cls(width, height, trajs, meta=meta if isinstance(meta, dict) else {})
        except ValueError as exc:  # add()'s checks; the ones above should have caught it
            raise bad(str(exc)) from exc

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
