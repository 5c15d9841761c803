"""Telemetry logs (``.tlog``): every MAVLink packet in both directions, as ground stations log them.

Format (QGroundControl / Mission Planner / MAVProxy ``.tlog``): a sequence of records, each an
8-byte big-endian unsigned microsecond Unix timestamp followed by one raw MAVLink packet
(MAVLink 1 or 2, signature included). Nothing else: no header, no index. ``mavlogdump.py`` and
MAVExplorer read these files.

**Direction.** The format has no direction field. pymavlink reads the two low bits of the
timestamp as a link number (MAVProxy's convention), so we keep them 0 rather than abuse them.
Direction is recovered from the packet's source system id: packets whose source system is ours
(255, the planner/GCS side) were sent; any other source system (the vehicle, system 1 by default,
and its components such as the detector 1/191) was received. :func:`read_tlog` takes ``own_system``
for logs recorded with another GCS id.

**Durability.** The writer uses an unbuffered file: each record is one ``write()`` straight to the
OS, so a killed process (even ``kill -9``) loses nothing that was logged; only an OS crash can.
Records are written whole under a lock, so threads (e.g. the PX4 setpoint stream) never interleave.

**Damage.** The reader stops at the first record that is truncated (file cut mid-record) or
corrupt (bad start byte, bad length, bad CRC) and reports the byte offset of that record in
``reader.error_offset`` and a one-line ``reader.error``.
"""

from __future__ import annotations

import os
import struct
import threading
import time
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from bridge.mavlink import mavlink  # sets MAVLINK20 before pymavlink loads

IN = "in"
OUT = "out"
GCS_SYSTEM_ID = 255

_TS = struct.Struct(">Q")
_V1_MAGIC = 0xFE
_V2_MAGIC = 0xFD
_V1_OVERHEAD = 6 + 2  # header + CRC
_V2_OVERHEAD = 10 + 2
_SIGNATURE_LEN = 13


class TlogWriter:
    """Append-only ``.tlog`` writer; safe to share between threads."""

    def __init__(self, path: str | os.PathLike[str], append: bool = False) -> None:
        self.path = Path(path)
        self.path.parent.mkdir(parents=True, exist_ok=True)
        # buffering=0: every record reaches the OS at once, so kill -9 loses nothing
        self._f = open(self.path, "ab" if append else "wb", buffering=0)  # noqa: SIM115
        self._lock = threading.Lock()
        self.records = 0

    def write(self, packet: bytes | bytearray, t_us: int | None = None) -> None:
        """Log one raw packet with the wall-clock time (or ``t_us`` microseconds)."""
        if t_us is None:
            t_us = time.time_ns() // 1000
        rec = _TS.pack(t_us & ~3) + bytes(packet)  # low 2 bits: pymavlink's link number, keep 0
        with self._lock:
            if self._f.closed:
                return
            self._f.write(rec)
            self.records += 1

    def write_msg(self, msg: Any, t_us: int | None = None) -> None:
        """Log a pymavlink message object (sent or received; it must already be packed)."""
        self.write(msg.get_msgbuf(), t_us)

    def close(self) -> None:
        with self._lock:
            if not self._f.closed:
                self._f.close()

    def __enter__(self) -> TlogWriter:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


@dataclass(frozen=True)
class TlogRecord:
    """One log record. ``msg`` is a pymavlink message (``UNKNOWN_<id>`` for ids outside the
    ardupilotmega dialect); ``offset`` is the record's byte offset in the file."""

    timestamp_us: int
    direction: str
    msg: Any
    offset: int

    @property
    def timestamp(self) -> float:
        """Unix time in seconds."""
        return self.timestamp_us * 1e-6

    def __iter__(self) -> Iterator[Any]:
        # allow ``for t, direction, msg in read_tlog(path)``
        return iter((self.timestamp, self.direction, self.msg))


class TlogReader:
    """Iterate the records of a ``.tlog``; stops cleanly at a truncated or corrupt record."""

    def __init__(self, path: str | os.PathLike[str], own_system: int = GCS_SYSTEM_ID) -> None:
        self.path = Path(path)
        self.own_system = own_system
        self.error: str | None = None
        self.error_offset: int | None = None
        self.records = 0
        self.bytes_ok = 0

    def __iter__(self) -> Iterator[TlogRecord]:
        data = self.path.read_bytes()
        parser = mavlink.MAVLink(None)  # no signing key: signed packets are accepted unchecked
        size = len(data)
        pos = 0
        while pos < size:
            start = pos
            if size - pos < 8 + 1:
                self._fail(start, "truncated record (timestamp or packet start missing)")
                return
            (t_us,) = _TS.unpack_from(data, pos)
            p = pos + 8
            magic = data[p]
            if magic == _V2_MAGIC:
                if size - p < 3:
                    self._fail(start, "truncated MAVLink 2 header")
                    return
                plen = data[p + 1]
                length = _V2_OVERHEAD + plen + (_SIGNATURE_LEN if data[p + 2] & 0x01 else 0)
            elif magic == _V1_MAGIC:
                if size - p < 2:
                    self._fail(start, "truncated MAVLink 1 header")
                    return
                length = _V1_OVERHEAD + data[p + 1]
            else:
                self._fail(start, f"corrupt record: byte 0x{magic:02x} is not a MAVLink start byte")
                return
            if size - p < length:
                self._fail(start, f"truncated packet ({size - p} of {length} bytes)")
                return
            try:
                msg = parser.decode(bytearray(data[p : p + length]))
            except mavlink.MAVError as e:
                self._fail(start, f"corrupt packet: {e.message}")
                return
            pos = p + length
            self.records += 1
            self.bytes_ok = pos
            # source system from the raw header: also right for UNKNOWN_<id> messages
            src = data[p + 5] if magic == _V2_MAGIC else data[p + 3]
            direction = OUT if src == self.own_system else IN
            yield TlogRecord(t_us, direction, msg, start)

    def _fail(self, offset: int, why: str) -> None:
        self.error_offset = offset
        self.error = f"{self.path}: {why} at byte {offset}; {self.records} records read before it"


def read_tlog(path: str | os.PathLike[str], own_system: int = GCS_SYSTEM_ID) -> TlogReader:
    """Records of a ``.tlog`` as ``TlogRecord`` (also unpackable as ``(timestamp, direction,
    msg)``). After iteration, ``reader.error`` / ``reader.error_offset`` say whether and where a
    damaged tail stopped it (``None`` when the file was whole)."""
    return TlogReader(path, own_system)
