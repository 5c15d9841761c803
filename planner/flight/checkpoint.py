"""Flight checkpoints: the whole :class:`FlightState` on disk, atomically, in a checked format.

A checkpoint is one file, ``checkpoint.qpck`` in the flight's log directory:

- line 1: ``QPCK`` and the format version (``QPCK 2``);
- line 2: a JSON header: ``format``, ``version``, ``step`` (the flight's step count when it was
  written), ``written`` (Unix time), ``body_bytes``, ``json_bytes``, ``sha256`` of the body,
  ``arrays`` (dtype, shape, byte offset in the body of each array) and ``header_sha256``: the
  sha256 of the header's other fields (all but ``body_bytes``, ``sha256`` and itself, which the
  body is checked against), as sorted compact JSON;
- the body: the snapshot tree as compact JSON, with every numpy array (and every long list of
  integers, such as the current segment's states) replaced by ``{"__nd__": i}`` /
  ``{"__li__": i}``, followed by the raw little-endian bytes of those arrays.

No pickle: a damaged or hostile file can only fail the checks, never run code. Any mismatch
(magic, version, lengths, checksums, JSON, dtypes, shapes, offsets) is one :class:`UserError`
naming the file. Version 1 (the same without ``header_sha256``: a damaged header was caught only
by the checks of its values) is still read.

Writes go to ``checkpoint.qpck.tmp`` and are moved over the old file with ``os.replace``, so a
``kill -9`` at any moment leaves either the previous or the new checkpoint, whole. There is no
fsync by default: a killed process loses nothing the OS already has; only a power cut can (pass
``fsync=True`` for that, at a few milliseconds per write).

How often (see :class:`Checkpointer`): at most every ``every_s`` seconds (0.5 s by default; 0 =
after every step) and always right after a step that found someone, and at the end. That is
enough because a checkpoint is only the fast start of a resume: ``planner fly --resume`` then
re-applies the decision log's steps after the checkpoint (the log is flushed per step), so a
resume loses at most the step whose outcome was not yet logged: the step in flight.
"""

from __future__ import annotations

import hashlib
import json
import math
import os
import time
from pathlib import Path
from typing import Any

import numpy as np

from planner.errors import user_error

CHECKPOINT = "checkpoint.qpck"
FORMAT = "quake-planner checkpoint"
VERSION = 2
READS = (1, 2)  # version 1: no header_sha256
_MAX_NDIM = 32  # numpy's limit is 64; a snapshot's arrays have 1 or 2 dimensions
MAGIC = b"QPCK"
_LIST_MIN = 32  # integer lists at least this long go in binary (segments grow with the flight)
_DTYPES = {"<f8", "<f4", "<i8", "<i4", "<u8", "<u4", "|u1", "|i1", "|b1", "<u2", "<i2"}


def _encode(tree: Any, arrays: list[np.ndarray]) -> Any:
    if isinstance(tree, np.ndarray):
        arrays.append(np.ascontiguousarray(tree))
        return {"__nd__": len(arrays) - 1}
    if isinstance(tree, dict):
        return {str(k): _encode(v, arrays) for k, v in tree.items()}
    if isinstance(tree, list | tuple):
        if len(tree) >= _LIST_MIN and isinstance(tree, list) and all(type(x) is int for x in tree):
            arrays.append(np.asarray(tree, dtype=np.int64))
            return {"__li__": len(arrays) - 1}
        return [_encode(v, arrays) for v in tree]
    if isinstance(tree, np.generic):
        return tree.item()
    return tree


def _decode(tree: Any, arrays: list[np.ndarray]) -> Any:
    if isinstance(tree, dict):
        if len(tree) == 1 and "__nd__" in tree:
            return arrays[int(tree["__nd__"])].copy()
        if len(tree) == 1 and "__li__" in tree:
            return [int(x) for x in arrays[int(tree["__li__"])]]
        return {k: _decode(v, arrays) for k, v in tree.items()}
    if isinstance(tree, list):
        return [_decode(v, arrays) for v in tree]
    return tree


def _header_digest(header: dict[str, Any]) -> str:
    """sha256 of the header without the fields the body is checked against (so re-sealing a
    body, as the fuzzer does, keeps it valid) and without itself."""
    rest = {k: v for k, v in header.items() if k not in ("body_bytes", "sha256", "header_sha256")}
    canon = json.dumps(rest, sort_keys=True, separators=(",", ":"), allow_nan=True)
    return hashlib.sha256(canon.encode()).hexdigest()


def dumps(snapshot: dict[str, Any], step: int) -> bytes:
    """The checkpoint file's bytes for a snapshot tree."""
    arrays: list[np.ndarray] = []
    tree = _encode(snapshot, arrays)
    js = json.dumps(tree, separators=(",", ":"), allow_nan=True).encode("utf-8")
    meta = []
    parts = [js]
    off = len(js)
    for a in arrays:
        a = a.astype(a.dtype.newbyteorder("<"), copy=False)  # little-endian on disk
        b = a.tobytes()
        meta.append({"dtype": a.dtype.str, "shape": list(a.shape), "offset": off})
        parts.append(b)
        off += len(b)
    body = b"".join(parts)
    header = {
        "format": FORMAT,
        "version": VERSION,
        "step": int(step),
        "written": round(time.time(), 3),
        "body_bytes": len(body),
        "json_bytes": len(js),
        "sha256": hashlib.sha256(body).hexdigest(),
        "arrays": meta,
    }
    header["header_sha256"] = _header_digest(header)
    return (
        MAGIC
        + f" {VERSION}\n".encode()
        + json.dumps(header, separators=(",", ":")).encode()
        + b"\n"
        + body
    )


def loads(data: bytes, source: str = "<checkpoint>") -> tuple[dict[str, Any], dict[str, Any]]:
    """``(header, snapshot)`` from a checkpoint's bytes; UserError naming ``source`` if it is
    truncated, corrupted or of another format."""

    def bad(problem: str) -> Exception:
        return user_error(source, "checkpoint", problem)

    first, sep, rest = data.partition(b"\n")
    if not sep or not first.startswith(MAGIC):
        raise bad("not a quake-planner checkpoint (bad magic)")
    try:
        ver = int(first[len(MAGIC) :].strip())
    except ValueError:
        raise bad("not a quake-planner checkpoint (bad version line)") from None
    if ver not in READS:
        raise bad(f"format version {ver}, this planner reads versions {READS[0]} to {READS[-1]}")
    line, sep, body = rest.partition(b"\n")
    if not sep:
        raise bad("truncated (no header)")
    try:
        header = json.loads(line)
    except (ValueError, RecursionError):
        raise bad("damaged header (not JSON)") from None
    if not isinstance(header, dict) or header.get("format") != FORMAT:
        raise bad("damaged header (not a quake-planner checkpoint header)")
    if ver >= 2 or "header_sha256" in header:
        try:
            want = _header_digest(header)
        except (ValueError, RecursionError):  # a value json.dumps refuses (or too deep)
            want = None
        if want is None or header.get("header_sha256") != want:
            raise bad("damaged header (header checksum mismatch)")
    if header.get("version") != ver:
        raise bad(f"damaged header (version {_show(header.get('version'))}, line 1 says {ver})")
    n, nj = _count(bad, header, "body_bytes"), _count(bad, header, "json_bytes")
    digest, metas = header.get("sha256"), header.get("arrays")
    if not isinstance(digest, str):
        raise bad(f"damaged header (sha256 {_show(digest)})")
    if not isinstance(metas, list):
        raise bad(f"damaged header (arrays {_show(metas)})")
    if len(body) != n:
        raise bad(f"truncated: {len(body)} of {n} body bytes")
    if hashlib.sha256(body).hexdigest() != digest:
        raise bad("checksum mismatch (the file is corrupted)")
    if nj > n:
        raise bad(f"damaged header (json_bytes {nj} > body_bytes {n})")
    # every array's dtype, shape and place, checked before anything is allocated: they follow
    # the JSON back to back, and the last one ends where the body does
    specs = []
    end = nj
    for i, m in enumerate(metas):
        if not isinstance(m, dict):
            raise bad(f"damaged header (arrays[{i}] {_show(m)})")
        dt, shape, off = m.get("dtype"), m.get("shape"), m.get("offset")
        if not isinstance(dt, str) or dt not in _DTYPES:
            raise bad(f"damaged header (arrays[{i}].dtype {_show(dt)})")
        if (
            not isinstance(shape, list) or len(shape) > _MAX_NDIM
            or not all(type(x) is int and 0 <= x <= n for x in shape)
        ):  # fmt: skip
            raise bad(f"damaged header (arrays[{i}].shape {_show(shape)})")
        if type(off) is not int or off != end:
            raise bad(f"damaged header (arrays[{i}].offset {_show(off)}, expected {end})")
        count = math.prod(shape)  # Python ints: no overflow
        size = count * np.dtype(dt).itemsize
        if size > n - off:
            raise bad(f"damaged header (arrays[{i}]: {size} bytes past the body's end)")
        specs.append((np.dtype(dt), tuple(shape), count, off))
        end = off + size
    if end != n:
        raise bad(f"damaged header (the arrays end at byte {end} of a {n}-byte body)")
    try:
        tree = json.loads(body[:nj])
        arrays = []
        for dt, shape, count, off in specs:
            a = np.frombuffer(body, dtype=dt, count=count, offset=off).reshape(shape)
            arrays.append(a.astype(a.dtype.newbyteorder("="), copy=True))
        snap = _decode(tree, arrays)
    except (ValueError, KeyError, TypeError, IndexError, OverflowError, RecursionError):
        raise bad("damaged body") from None
    if not isinstance(snap, dict):
        raise bad("damaged body")
    return header, snap


def _show(v: Any) -> str:
    s = repr(v)
    return s if len(s) <= 40 else s[:37] + "..."


def _count(bad: Any, header: dict[str, Any], key: str) -> int:
    v = header.get(key)
    if type(v) is not int or v < 0:
        raise bad(f"damaged header ({key} {_show(v)})")
    return v


def save(
    path: str | os.PathLike[str], snapshot: dict[str, Any], step: int, fsync: bool = False
) -> int:
    """Write atomically (temp file + ``os.replace``); returns the file size."""
    p = Path(path)
    data = dumps(snapshot, step)
    tmp = p.with_name(p.name + ".tmp")
    with open(tmp, "wb") as f:
        f.write(data)
        if fsync:
            f.flush()
            os.fsync(f.fileno())
    os.replace(tmp, p)
    return len(data)


def load(path: str | os.PathLike[str]) -> tuple[dict[str, Any], dict[str, Any]]:
    """``(header, snapshot)``; UserError naming the file for anything wrong with it."""
    src = str(path)
    try:
        data = Path(path).read_bytes()
    except FileNotFoundError:
        raise user_error(src, "checkpoint", "no such file") from None
    except OSError as exc:
        raise user_error(src, "checkpoint", f"cannot read ({exc.strerror})") from None
    return loads(data, src)


class Checkpointer:
    """Decides when to write (see the module docstring) and counts what it costs."""

    def __init__(
        self,
        path: str | os.PathLike[str],
        every_s: float = 0.5,
        fsync: bool = False,
        extra: Any = None,
    ) -> None:
        self.path = Path(path)
        self.every_s = float(every_s)
        self.fsync = fsync
        self.extra = extra  # callable -> dict stored beside the state (loop counters)
        self.writes = 0
        self.bytes = 0
        self.seconds = 0.0
        self.last_step = -1
        self._next = 0.0

    def after_step(self, state: Any, found: bool = False) -> None:
        now = time.monotonic()
        if found or self.every_s <= 0 or now >= self._next:
            self.write(state)

    def write(self, state: Any) -> None:
        t = time.perf_counter()
        snap = {"state": state.snapshot(copy=False)}  # serialised right away: no copies
        if self.extra is not None:
            snap["loop"] = self.extra()
        self.bytes = save(self.path, snap, state.step, self.fsync)
        self.seconds += time.perf_counter() - t
        self.writes += 1
        self.last_step = state.step
        self._next = time.monotonic() + self.every_s

    def stats(self) -> dict[str, Any]:
        return {
            "writes": self.writes,
            "bytes": self.bytes,
            "seconds": round(self.seconds, 6),
            "ms_per_write": round(1000 * self.seconds / self.writes, 4) if self.writes else 0.0,
            "every_s": self.every_s,
            "last_step": self.last_step,
        }
