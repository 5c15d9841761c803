"""Fuzz targets: ``fuzz_<name>(data: bytes) -> None`` for each entry point of untrusted input.

Each target feeds the bytes in-process down the same code path the socket (or file) read uses,
and lets through only the *expected, clean* outcome of bad input: nothing at all for the
links (garbage is counted, never raised), a one-line :class:`planner.errors.UserError` for the
files. Anything else propagates, and the fuzzer reports it as a crash. ``AssertionError`` is a
crash too: some targets also check an invariant (the mock's ``rx_errors`` stays 0, the fast
decoder agrees with pymavlink, a damaged ``.tlog`` says at which byte it broke).

Importable without atheris (tests/test_fuzz_targets.py runs the targets on plain random
bytes); :mod:`fuzz.run` runs them under atheris, coverage-guided. Multi-datagram targets take
their input as :func:`pack_chunks` records, so the seed corpus (fuzz/make_corpus.py: real
traffic of the mock and the bridge) lines up with how the bytes are cut into datagrams.
"""

from __future__ import annotations

import atexit
import hashlib
import io
import json
import math
import os
import shutil
import socket
import struct
import sys
import tempfile
from collections.abc import Callable, Iterator
from pathlib import Path
from typing import Any

import numpy as np
import yaml

from bridge.fastdecode import DatagramDecoder
from bridge.geo import GeoFrame
from bridge.mavlink import Link, mavlink
from bridge.tlog import TlogWriter, read_tlog
from planner.errors import UserError
from planner.flight import checkpoint as ck
from planner.flight.replay import tlog_stats
from planner.knowledge import KnowledgeBase, Trajectory
from planner.mission import load_mission, parse_mission
from sim.sitl import signing as sg
from sim.sitl.codec import Counts, decode, parse_frames
from sim.sitl.server import MockAutopilot
from sim.textmap import parse_map

ROOT = Path(__file__).resolve().parent.parent
# fixed, public test key: seeds signed with it reach the verified-signature branches
FUZZ_KEY = hashlib.sha256(b"quake-planner fuzz key").digest()
FUZZ_WALL = 1_750_000_000.0  # the mock's signing clock, fixed so every run is reproducible
GRID = parse_map("..P..\n.#...\nS....\n", dynamic=True, move_prob=0.5)
GEO = GeoFrame(47.0, 8.0, 400.0, 10.0, GRID.width, GRID.height)
MAX_CHUNKS = 24


# ---------------------------------------------------------------------------- input framing


def pack_chunks(chunks: list[bytes], ctrl: int = 0) -> bytes:
    """One control byte, then each chunk as ``<u16 length><bytes>`` (the inverse of
    :func:`split_chunks`; make_corpus.py writes seeds this way)."""
    out = bytearray((ctrl & 0xFF,))
    for c in chunks:
        out += struct.pack("<H", len(c)) + c
    return bytes(out)


def split_chunks(data: bytes) -> tuple[int, list[bytes]]:
    """``(ctrl, chunks)``; a length past the end takes what is left, so every input splits."""
    if not data:
        return 0, []
    ctrl, i, n = data[0], 1, len(data)
    chunks: list[bytes] = []
    while i < n and len(chunks) < MAX_CHUNKS:
        if n - i < 2:
            chunks.append(data[i:])
            break
        (ln,) = struct.unpack_from("<H", data, i)
        ln &= 0x7FF  # at most 2047: a UDP datagram of MAVLink frames is well below that
        chunks.append(data[i + 2 : i + 2 + ln])
        i += 2 + ln
    return ctrl, chunks


_tmp: Path | None = None


def _scratch(name: str) -> Path:
    """A file in a per-process scratch directory (RAM-backed where there is one)."""
    global _tmp
    if _tmp is None:
        fixed = os.environ.get("QP_FUZZ_SCRATCH")  # fuzz.run: inside the run's results dir
        if fixed:
            _tmp = Path(fixed)
            _tmp.mkdir(parents=True, exist_ok=True)
        else:
            base = "/dev/shm" if os.path.isdir("/dev/shm") else None
            _tmp = Path(tempfile.mkdtemp(prefix="qp-fuzz-", dir=base))
            atexit.register(shutil.rmtree, _tmp, True)
    return _tmp / name


def _one_line(exc: Exception) -> None:
    """A clean user-facing error is one non-empty line; anything else is a bug."""
    text = str(exc)
    assert text and "\n" not in text, f"not one line: {text!r}"


# ---------------------------------------------------------------------------- the bridge


def _free_udp_port() -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


_PORT: int | None = None


def _feed_link(chunks: list[bytes], stream: bool, signed: bool) -> None:
    """Give ``chunks`` to a real :class:`bridge.mavlink.Link` as if each were one socket read,
    and run its receive path (``_drain``: fast datagram decoder or pymavlink's stream parser,
    signature checks, counters, heartbeat tracking)."""
    global _PORT
    if _PORT is None:
        _PORT = _free_udp_port()
    link = Link(f"udpin:127.0.0.1:{_PORT}")  # a real constructor: 0.04 ms, nothing is sent
    try:
        if stream:  # what tcp/serial links do: no datagram boundaries, pymavlink's parser
            link._stream = True
            link._datagrams = None
        if signed:
            link.setup_signing(FUZZ_KEY, sign_outgoing=False)
            # pymavlink's signing clock starts at the wall time: fix it (seeds are signed at
            # FUZZ_WALL) so an input gives the same verdicts on every run
            link.mav.signing.timestamp = sg.now_units(FUZZ_WALL)
        pending = list(chunks)
        link._read_chunk = lambda: pending.pop(0) if pending else b""  # type: ignore[method-assign]
        seen: list[Any] = []
        link.on_message = seen.append
        while pending:
            for m in link._drain():
                # what the vehicle layer reads of every message
                m.get_type(), m.get_srcSystem(), m.get_srcComponent(), m.to_dict()
        assert link.msgs_in == len(seen)
    finally:
        link.close()


def fuzz_bridge_datagram(data: bytes) -> None:
    """The bridge's UDP receive path (``bridge.fastdecode`` on each datagram)."""
    _ctrl, chunks = split_chunks(data)
    _feed_link(chunks, stream=False, signed=False)


def fuzz_bridge_stream(data: bytes) -> None:
    """The bridge's TCP / serial receive path (frames split anywhere across reads)."""
    _ctrl, chunks = split_chunks(data)
    _feed_link(chunks, stream=True, signed=False)


def fuzz_bridge_signed(data: bytes) -> None:
    """The bridge with MAVLink 2 signing on (pymavlink checks every signature)."""
    _ctrl, chunks = split_chunks(data)
    _feed_link(chunks, stream=bool(_ctrl & 1), signed=True)


def _comparable(msgs: list[Any]) -> list[tuple[str, bytes]]:
    return [(m.get_type(), bytes(m.get_msgbuf())) for m in msgs if m.get_type() != "BAD_DATA"]


def fuzz_fastdecode_differential(data: bytes) -> None:
    """``DatagramDecoder`` must find exactly the good messages pymavlink's ``parse_buffer``
    finds in the same datagram (its docstring's promise), with the same fields."""
    _ctrl, chunks = split_chunks(data)
    for chunk in chunks:
        fast_mav = mavlink.MAVLink(None)
        fast_mav.robust_parsing = True
        fast = DatagramDecoder(fast_mav, mavlink).decode(chunk)
        ref_mav = mavlink.MAVLink(None)
        ref_mav.robust_parsing = True
        ref = ref_mav.parse_buffer(chunk) or []
        a, b = _comparable(fast), _comparable(ref)
        assert a == b, f"fastdecode {a!r} != pymavlink {b!r}"
        for mf, mr in zip(
            [m for m in fast if m.get_type() != "BAD_DATA"],
            [m for m in ref if m.get_type() != "BAD_DATA"],
            strict=True,
        ):
            assert repr(mf.to_dict()) == repr(mr.to_dict()), (mf.to_dict(), mr.to_dict())


# ---------------------------------------------------------------------------- the mock


def _check_mock(mock: MockAutopilot) -> None:
    ap = mock.autopilot
    assert ap.counters.rx_errors == 0, ap.last_error  # a handler raised: a bug (tests say 0)
    assert 0 <= ap.s < GRID.n_states and not ap.obst[ap.s]
    assert math.isfinite(ap.n) and math.isfinite(ap.e) and math.isfinite(ap.alt) and ap.alt >= 0


def _run_mock(chunks: list[bytes], ctrl: int, signed: bool) -> None:
    t = [1000.0]
    mock = MockAutopilot(
        GRID,
        GEO,
        flavour="ardupilot" if ctrl & 1 else "px4",
        instant=bool(ctrl & 2),
        clock=lambda: t[0],
        signing_key=FUZZ_KEY if signed else None,
        wall_clock=lambda: FUZZ_WALL + (t[0] - 1000.0),
    )
    ap = mock.autopilot
    addrs = [("127.0.0.1", 40000), ("127.0.0.1", 40001)]
    for i, chunk in enumerate(chunks):
        # the server's receive path: _deliver (peers, first heartbeat, signing gate) + a tick
        mock._deliver(chunk, addrs[(ctrl >> 2) & i & 1], t[0])
        t[0] += 0.05
        ap.tick(t[0])
        ap.outbox.clear()  # nothing to send it to; tick's encoding already ran
    t[0] += 1.0
    ap.tick(t[0])
    _check_mock(mock)


def fuzz_mock_datagram(data: bytes) -> None:
    """The mock's UDP receive path: frame parser, message decoder, every handler, ticks."""
    ctrl, chunks = split_chunks(data)
    _run_mock(chunks, ctrl, signed=False)


def fuzz_mock_signed(data: bytes) -> None:
    """The mock with a signing key: ``sim.sitl.signing`` verdicts before any handler runs."""
    ctrl, chunks = split_chunks(data)
    _run_mock(chunks, ctrl, signed=True)


def fuzz_mock_codec(data: bytes) -> None:
    """``sim.sitl.codec.parse_frames`` + ``decode`` of one datagram, and the counters' sums."""
    counts = Counts()
    frames = parse_frames(data, counts)
    assert counts.frames == len(frames)
    end = 0
    for fr in frames:
        assert fr.raw and data.find(fr.raw, end) >= 0
        decode(fr)
        end = data.find(fr.raw, end) + len(fr.raw)
    s = sg.Signing(FUZZ_KEY, wall_clock=lambda: FUZZ_WALL)
    for fr in frames:
        assert s.check(fr.raw, fr.msgid, fr.sysid, fr.compid, fr.signed) in (
            sg.OK,
            sg.UNSIGNED_OK,
            sg.UNSIGNED,
            sg.BAD,
            sg.REPLAY,
            sg.STALE,
        )


# ---------------------------------------------------------------------------- files


def fuzz_tlog(data: bytes) -> None:
    """``bridge.tlog`` reader and ``planner replay``'s ``tlog_stats``: read what is whole, stop
    at the first damaged record and say at which byte."""
    p = _scratch("f.tlog")
    p.write_bytes(data)
    reader = read_tlog(p)
    offsets = [rec.offset for rec in reader]
    assert offsets == sorted(offsets)
    if reader.error is None:
        assert reader.bytes_ok == len(data)
    else:
        _one_line(ValueError(reader.error))
        assert reader.error_offset is not None and reader.error_offset == reader.bytes_ok
        assert f"at byte {reader.error_offset}" in reader.error
    stats = tlog_stats(p)
    assert stats["records"] == reader.records
    json.dumps({k: v for k, v in stats.items()})  # what `planner replay --json` prints


def _mission_dir() -> Path:
    """Scratch mission directory with the shipped maps (missions may name map files)."""
    d = _scratch("mission")
    if not d.exists():
        d.mkdir()
        maps = ROOT / "missions" / "maps"
        if maps.is_dir():
            (d / "maps").mkdir()
            for f in maps.iterdir():
                (d / "maps" / f.name).write_bytes(f.read_bytes())
    return d


def fuzz_mission_file(data: bytes) -> None:
    """``load_mission`` on any bytes: a Mission, or one clean line (UserError)."""
    p = _mission_dir() / "m.yaml"
    p.write_bytes(data)
    try:
        load_mission(p)
    except UserError as exc:
        _one_line(exc)


_BASE_DOC: dict[str, Any] | None = None


def _base_doc() -> dict[str, Any]:
    global _BASE_DOC
    if _BASE_DOC is None:
        _BASE_DOC = yaml.safe_load((ROOT / "missions" / "quake_a.yaml").read_text())
    return _BASE_DOC


def _paths(doc: Any, prefix: tuple[Any, ...] = ()) -> Iterator[tuple[Any, ...]]:
    yield prefix
    if isinstance(doc, dict):
        for k, v in doc.items():
            yield from _paths(v, (*prefix, k))
    elif isinstance(doc, list):
        for i, v in enumerate(doc):
            yield from _paths(v, (*prefix, i))


_WRONG: list[Callable[[Any], Any]] = [
    lambda f: None,
    lambda f: -1,
    lambda f: 0,
    lambda f: -1e300,
    lambda f: 1e300,
    lambda f: float("nan"),
    lambda f: float("inf"),
    lambda f: -float("inf"),
    lambda f: 2**70,
    lambda f: -(2**70),
    lambda f: True,
    lambda f: False,
    lambda f: "",
    lambda f: "abc",
    lambda f: "1e3",
    lambda f: [],
    lambda f: [1, 2],
    lambda f: {},
    lambda f: {"x": 1},
    lambda f: f.ConsumeInt(8) if f.remaining_bytes() else 3,
    lambda f: f.ConsumeFloat() if f.remaining_bytes() else 0.5,
    lambda f: f.ConsumeUnicodeNoSurrogates(16) if f.remaining_bytes() else "x",
    lambda f: [f.ConsumeInt(2), f.ConsumeInt(2)] if f.remaining_bytes() else [0, 0],
]


class _Provider:
    """The subset of ``atheris.FuzzedDataProvider`` the structured targets use, so they also
    run without atheris (tests); under atheris the real provider is used."""

    def __init__(self, data: bytes) -> None:
        self.d, self.i = data, 0

    def remaining_bytes(self) -> int:
        return len(self.d) - self.i

    def _take(self, n: int) -> bytes:
        b = self.d[self.i : self.i + n]
        self.i += len(b)
        return b

    def ConsumeIntInRange(self, lo: int, hi: int) -> int:  # noqa: N802 (atheris' names)
        span = hi - lo + 1
        nbytes = max(1, (span.bit_length() + 7) // 8)
        return lo + int.from_bytes(self._take(nbytes).ljust(nbytes, b"\0"), "little") % span

    def ConsumeInt(self, nbytes: int) -> int:  # noqa: N802
        v = int.from_bytes(self._take(nbytes).ljust(nbytes, b"\0"), "little")
        return v - (1 << (8 * nbytes - 1)) if v >> (8 * nbytes - 1) else v

    def ConsumeFloat(self) -> float:  # noqa: N802
        return struct.unpack("<d", self._take(8).ljust(8, b"\0"))[0]

    def ConsumeBool(self) -> bool:  # noqa: N802
        return bool(self.ConsumeIntInRange(0, 1))

    def ConsumeBytes(self, n: int) -> bytes:  # noqa: N802
        return self._take(n)

    def ConsumeUnicodeNoSurrogates(self, n: int) -> str:  # noqa: N802
        return self._take(n).decode("latin-1")


def _provider(data: bytes) -> Any:
    if "atheris" in sys.modules:  # under fuzz.run: atheris' provider (its mutator knows it)
        return sys.modules["atheris"].FuzzedDataProvider(data)
    return _Provider(data)


def _set(doc: Any, path: tuple[Any, ...], value: Any, delete: bool) -> Any:
    if not path:
        return value
    parent = doc
    for k in path[:-1]:
        parent = parent[k]
    if delete:
        del parent[path[-1]]
    else:
        parent[path[-1]] = value
    return doc


def fuzz_mission_values(data: bytes) -> None:
    """The shipped mission with 1-4 fields set to wrong values (or removed, or unknown keys
    added): a Mission or one clean line naming the file and field."""
    import copy

    f = _provider(data)
    doc: Any = copy.deepcopy(_base_doc())
    for _ in range(f.ConsumeIntInRange(1, 4)):
        paths = list(_paths(doc))
        path = paths[f.ConsumeIntInRange(0, len(paths) - 1)]
        op = f.ConsumeIntInRange(0, 9)
        if op == 0 and path:
            doc = _set(doc, path, None, delete=True)
        elif op == 1 and isinstance(_get(doc, path), dict):
            _get(doc, path)["no_such_key_" + str(f.ConsumeIntInRange(0, 9))] = 1
        else:
            doc = _set(doc, path, _WRONG[f.ConsumeIntInRange(0, len(_WRONG) - 1)](f), False)
    try:
        text = yaml.safe_dump(doc)
    except yaml.YAMLError:
        return
    try:
        parse_mission(text, source="fuzz.yaml", base_dir=_mission_dir())
    except UserError as exc:
        _one_line(exc)
        assert str(exc).startswith("fuzz.yaml: "), str(exc)


def _get(doc: Any, path: tuple[Any, ...]) -> Any:
    for k in path:
        doc = doc[k]
    return doc


def fuzz_knowledge_file(data: bytes) -> None:
    """``KnowledgeBase.load`` on any bytes: a knowledge base or one clean line."""
    p = _scratch("kb.npz")
    p.write_bytes(data)
    try:
        KnowledgeBase.load(p, 4, 3)
    except UserError as exc:
        _one_line(exc)


def small_kb_arrays() -> dict[str, np.ndarray]:
    """The arrays ``KnowledgeBase.save`` writes, for a small real base (4 x 3 grid)."""
    kb = KnowledgeBase(4, 3)
    kb.add(Trajectory([0, 1, 2], [3, 3, 1], [1, 2, 6], 4.5, seed=1, created="2026-01-01"))
    kb.add(Trajectory([5], [0], [1], -1.0, source="flight", created="2026-01-02"))
    p = _scratch("seed-kb.npz")
    kb.save(p)
    with np.load(p, allow_pickle=False) as z:
        return {k: z[k] for k in z.files}


_KB_ARRAYS: dict[str, np.ndarray] | None = None


def _random_array(f: Any) -> np.ndarray:
    dtypes = ["<i8", "<i4", "|i1", "<u8", "<f8", "<f4", "|b1", "<U8", "|S4", "<c16"]
    dt = dtypes[f.ConsumeIntInRange(0, len(dtypes) - 1)]
    ndim = f.ConsumeIntInRange(0, 2)
    shape = tuple(f.ConsumeIntInRange(0, 5) for _ in range(ndim))
    count = int(np.prod(shape, dtype=np.int64))
    raw = f.ConsumeBytes(count * np.dtype(dt).itemsize)
    raw = raw.ljust(count * np.dtype(dt).itemsize, b"\0")
    return np.frombuffer(raw, dtype=dt, count=count).reshape(shape)


def fuzz_knowledge_arrays(data: bytes) -> None:
    """A well-formed .npz whose arrays are wrong: missing, of other dtypes, shapes and values,
    inconsistent offsets, bad JSON provenance. A knowledge base or one clean line."""
    global _KB_ARRAYS
    if _KB_ARRAYS is None:
        _KB_ARRAYS = small_kb_arrays()
    f = _provider(data)
    arrays = dict(_KB_ARRAYS)
    keys = sorted(arrays)
    for _ in range(f.ConsumeIntInRange(1, 4)):
        k = keys[f.ConsumeIntInRange(0, len(keys) - 1)]
        op = f.ConsumeIntInRange(0, 4)
        if op == 0:
            arrays.pop(k, None)
        elif op == 1:  # a JSON / text field with random text
            arrays[k] = np.array(f.ConsumeUnicodeNoSurrogates(f.ConsumeIntInRange(0, 40)))
        elif op == 2 and k in arrays and arrays[k].size:  # one value changed
            a = arrays[k].copy()
            if a.dtype.kind in "iu":
                j = f.ConsumeIntInRange(0, a.size - 1)
                a.flat[j] = np.array(f.ConsumeInt(2)).astype(a.dtype)  # wraps, as on disk
                arrays[k] = a
        else:
            arrays[k] = _random_array(f)
    buf = io.BytesIO()
    np.savez(buf, **arrays)
    p = _scratch("kb-arrays.npz")
    p.write_bytes(buf.getvalue())
    try:
        KnowledgeBase.load(p, 4, 3)
    except UserError as exc:
        _one_line(exc)


def fuzz_checkpoint(data: bytes) -> None:
    """``checkpoint.loads`` on any bytes (what ``planner fly --resume`` reads)."""
    try:
        ck.loads(data, "fuzz.qpck")
    except UserError as exc:
        _one_line(exc)


def reseal(data: bytes) -> bytes:
    """Fix the header's ``body_bytes`` and ``sha256`` so a mutated body reaches the decoder
    (otherwise nearly every mutation stops at the checksum)."""
    first, sep, rest = data.partition(b"\n")
    line, sep2, body = rest.partition(b"\n")
    if not (sep and sep2):
        return data
    try:
        header = json.loads(line)
    except ValueError:
        return data
    if not isinstance(header, dict):
        return data
    header["body_bytes"] = len(body)
    header["sha256"] = hashlib.sha256(body).hexdigest()
    return first + b"\n" + json.dumps(header).encode() + b"\n" + body


def fuzz_checkpoint_resealed(data: bytes) -> None:
    """A checkpoint with a damaged header or body but a matching checksum."""
    fuzz_checkpoint(reseal(data))


# Crashes found and reported but not yet fixed (fuzz/crashes/README.md; none open now).
# Per target, what a known crash looks like: an exception whose innermost project frame is in
# the named file, or (for "one line" failures) a substring of our assertion's message. Tests
# xfail on known crashes only; `fuzz.run --skip-known` fuzzes past them to look for new ones.
# Delete an entry once its bug is fixed.
KNOWN_BUGS: dict[str, tuple[str, ...]] = {}


def _innermost_project_file(exc: BaseException) -> str | None:
    tb, last = exc.__traceback__, None
    # the project's own packages only (a venv inside the checkout is not "project" code)
    pkgs = ("bridge", "sim", "planner")
    roots = tuple(str(ROOT / p).replace(os.sep, "/") + "/" for p in pkgs)
    while tb is not None:
        f = tb.tb_frame.f_code.co_filename.replace(os.sep, "/")
        if f.startswith(roots):
            last = f
        tb = tb.tb_next
    return last


def is_known_bug(name: str, exc: BaseException) -> bool:
    """Whether ``exc`` (raised by target ``name``) is one of the reported, unfixed crashes."""
    for sig in KNOWN_BUGS.get(name, ()):
        if sig.startswith("assert:"):
            parts = sig.split(":")[1:]
            if isinstance(exc, AssertionError) and all(p in str(exc) for p in parts):
                return True
            continue
        if isinstance(exc, AssertionError):
            continue
        where, _, kind = sig.partition(":")
        last = _innermost_project_file(exc)
        if last is not None and last.endswith(where) and kind in ("", type(exc).__name__):
            return True
    return False


def skipping_known(name: str, fn: Callable[[bytes], None]) -> Callable[[bytes], None]:
    """``fn`` with the known crashes of ``name`` treated as clean outcomes."""

    def wrapped(data: bytes) -> None:
        try:
            fn(data)
        except Exception as exc:
            if not is_known_bug(name, exc):
                raise

    return wrapped


TARGETS: dict[str, Callable[[bytes], None]] = {
    "bridge_datagram": fuzz_bridge_datagram,
    "bridge_stream": fuzz_bridge_stream,
    "bridge_signed": fuzz_bridge_signed,
    "fastdecode_differential": fuzz_fastdecode_differential,
    "mock_datagram": fuzz_mock_datagram,
    "mock_signed": fuzz_mock_signed,
    "mock_codec": fuzz_mock_codec,
    "tlog": fuzz_tlog,
    "mission_file": fuzz_mission_file,
    "mission_values": fuzz_mission_values,
    "knowledge_file": fuzz_knowledge_file,
    "knowledge_arrays": fuzz_knowledge_arrays,
    "checkpoint": fuzz_checkpoint,
    "checkpoint_resealed": fuzz_checkpoint_resealed,
}

__all__ = ["KNOWN_BUGS", "TARGETS", "TlogWriter", "pack_chunks", "reseal", "split_chunks"]
