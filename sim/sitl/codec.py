"""A small, fast MAVLink 2 encoder and decoder for the mock autopilot.

Why not pymavlink's ``MAVLink`` object directly: building a message object, packing it and
computing the CRC in Python costs tens of microseconds per message, and the mock sends nine
messages per arrival. Here each message type gets a generated packing function (one
``struct.pack`` call) and the CRC-16/MCRF4XX runs in C through :func:`binascii.crc_hqx` on
bit-reversed bytes (MCRF4XX is the bit-reflected form of that CCITT CRC). Message layouts, ids
and CRC extras come from pymavlink's ``ardupilotmega`` dialect (which includes ``common``), so
they can never drift from what clients expect.

Frames out are MAVLink 2 with trailing zero bytes of the payload truncated, as the protocol
requires. Frames in may be MAVLink 1 or 2; signed MAVLink 2 frames are parsed (their signature
is not checked yet: that is the signing layer's job, see :attr:`Frame.signed`).
"""

from __future__ import annotations

import binascii
import inspect
import os
import struct
from collections.abc import Callable
from typing import Any, NamedTuple

os.environ.setdefault("MAVLINK20", "1")  # before any pymavlink import: clients in this process

from pymavlink.dialects.v20 import ardupilotmega as mavlink  # noqa: E402

__all__ = ["mavlink", "Encoder", "Frame", "parse_frames", "decode", "crc16", "spec"]

_REV = bytes(int(f"{i:08b}"[::-1], 2) for i in range(256))


def _rev16(v: int) -> int:
    return (_REV[v & 0xFF] << 8) | _REV[v >> 8]


def crc16(data: bytes) -> int:
    """CRC-16/MCRF4XX (the MAVLink 'X.25' checksum) of ``data``, computed in C."""
    return _rev16(binascii.crc_hqx(data.translate(_REV), 0xFFFF))


_HDR2 = struct.Struct("<BBBBBBHB")  # len, incompat, compat, seq, sys, comp, msgid lo16, msgid hi8
_HDR1 = struct.Struct("<BBBBB")  # len, seq, sys, comp, msgid


class _Spec:
    """Layout of one message type, taken from the pymavlink dialect class."""

    __slots__ = ("id", "name", "cls", "crc_extra", "st", "size", "wire_names", "slices", "pack")

    def __init__(self, cls: Any) -> None:
        self.id: int = cls.id
        self.name: str = cls.msgname
        self.cls = cls
        self.crc_extra: int = cls.crc_extra
        self.st: struct.Struct = cls.unpacker
        self.size: int = cls.unpacker.size
        names: list[str] = list(cls.fieldnames)
        ordered: list[str] = list(cls.ordered_fieldnames)
        # array_lengths/fieldtypes follow wire order in pymavlink; chars ("s") are one item
        fmt_types = dict(zip(ordered, _wire_kinds(cls), strict=True))
        self.wire_names = ordered
        # (name, start, stop or None for scalars) over the flat unpacked tuple
        slices: list[tuple[str, int, int | None]] = []
        i = 0
        for name, alen in zip(ordered, cls.array_lengths, strict=True):
            if alen and fmt_types[name] != "s":
                slices.append((name, i, i + alen))
                i += alen
            else:
                slices.append((name, i, None))
                i += 1
        self.slices = slices
        self.pack = _make_packer(self.name, cls, names, ordered, fmt_types)


def _wire_kinds(cls: Any) -> list[str]:
    """'s' for char arrays, 'a' for numeric arrays, '' for scalars, in wire order."""
    out = []
    for name, alen in zip(cls.ordered_fieldnames, cls.array_lengths, strict=True):
        idx = cls.fieldnames.index(name)
        if cls.fieldtypes[idx] == "char":
            out.append("s")
        elif alen:
            out.append("a")
        else:
            out.append("")
    return out


def _make_packer(
    msgname: str, cls: Any, names: list[str], ordered: list[str], kinds: dict[str, str]
) -> Callable[..., bytes]:
    # Generated so each message packs with one struct call and no per-field Python loop.
    # Arguments are pymavlink's, in pymavlink's order, with pymavlink's defaults (extensions).
    sig = inspect.signature(cls.__init__)
    params = []
    env: dict[str, Any] = {"_st": cls.unpacker.pack}
    for nm in names:
        d = sig.parameters[nm].default
        if d is inspect.Parameter.empty:
            params.append(nm)
        else:
            env[f"_D_{nm}"] = d
            params.append(f"{nm}=_D_{nm}")
    pre = []
    args = []
    for nm in ordered:
        k = kinds[nm]
        if k == "s":
            pre.append(f"    if {nm}.__class__ is str: {nm} = {nm}.encode()")
            args.append(nm)
        elif k == "a":
            args.append(f"*{nm}")
        else:
            args.append(nm)
    src = (
        f"def pack_{msgname.lower()}({', '.join(params)}):\n"
        + ("\n".join(pre) + "\n" if pre else "")
        + f"    return _st({', '.join(args)})\n"
    )
    exec(src, env)  # noqa: S102 - trusted, generated from the dialect's own layout
    return env[f"pack_{msgname.lower()}"]


_SPECS: dict[int, _Spec] = {}
_BY_NAME: dict[str, int] = {cls.msgname: mid for mid, cls in mavlink.mavlink_map.items()}


def spec(msg: int | str) -> _Spec:
    """Layout of a message type by id or name (built on first use, then cached)."""
    mid = _BY_NAME[msg] if isinstance(msg, str) else msg
    s = _SPECS.get(mid)
    if s is None:
        s = _SPECS[mid] = _Spec(mavlink.mavlink_map[mid])
    return s


class Encoder:
    """Frames messages from one MAVLink component (one sequence counter per component, as
    receivers count lost packets per (system, component)).

    ``enc.msg("HEARTBEAT", type, autopilot, ...)`` takes pymavlink's arguments in pymavlink's
    order and returns the frame bytes. ``signer``, when set, is called with the unsigned frame
    (incompat flag already set) and returns the signed frame: the hook for MAVLink 2 signing.
    """

    __slots__ = ("sysid", "compid", "seq", "signer", "_pre")

    def __init__(self, sysid: int, compid: int) -> None:
        self.sysid = sysid
        self.compid = compid
        self.seq = 0
        self.signer: Callable[[bytearray], bytes] | None = None
        self._pre: dict[str, tuple[int, int, Callable[..., bytes]]] = {}

    def _get(self, name: str) -> tuple[int, int, Callable[..., bytes]]:
        p = self._pre.get(name)
        if p is None:
            s = spec(name)
            p = self._pre[name] = (s.id, s.crc_extra, s.pack)
        return p

    def msg(self, name: str, *args: Any, **kw: Any) -> bytes:
        mid, extra, pack = self._get(name)
        return self.frame(mid, extra, pack(*args, **kw))

    def frame(self, msgid: int, crc_extra: int, payload: bytes) -> bytes:
        """Frame a packed payload (truncating its trailing zeros, MAVLink 2 rule)."""
        p = payload.rstrip(b"\0") or b"\0"
        seq = self.seq
        self.seq = (seq + 1) & 0xFF
        signed = self.signer is not None
        body = (
            _HDR2.pack(
                len(p),
                1 if signed else 0,
                0,
                seq,
                self.sysid,
                self.compid,
                msgid & 0xFFFF,
                msgid >> 16,
            )
            + p
        )
        crc = _rev16(binascii.crc_hqx((body + bytes((crc_extra,))).translate(_REV), 0xFFFF))
        out = b"\xfd" + body + crc.to_bytes(2, "little")
        if signed:
            return self.signer(bytearray(out))  # type: ignore[misc]
        return out


class Frame(NamedTuple):
    """One received frame: header fields and the raw (possibly truncated) payload."""

    msgid: int
    sysid: int
    compid: int
    seq: int
    payload: bytes
    signed: bool
    raw: bytes


class Counts:
    """Receive error counters (kept by the caller, updated by :func:`parse_frames`)."""

    __slots__ = ("bad_crc", "unknown", "garbage", "frames")

    def __init__(self) -> None:
        self.bad_crc = 0
        self.unknown = 0
        self.garbage = 0
        self.frames = 0


def parse_frames(data: bytes, counts: Counts | None = None) -> list[Frame]:
    """All valid frames in one datagram. Anything that is not a whole frame with a known id, known
    incompat flags and a good CRC is skipped one byte at a time (and counted)."""
    out: list[Frame] = []
    i = 0
    n = len(data)
    while i < n:
        b = data[i]
        end = -1
        if b == 0xFD and n - i >= 12:
            plen, incompat, _compat, seq, sysid, compid, lo, hi = _HDR2.unpack_from(data, i + 1)
            msgid = lo | (hi << 16)
            signed = bool(incompat & 1)
            end = i + 10 + plen + 2 + (13 if signed else 0)
            hdr_end = i + 10
            if incompat & 0xFE:  # an incompat flag we do not know: the frame must be dropped
                msgid = -1
        elif b == 0xFE and n - i >= 8:
            plen, seq, sysid, compid, msgid = _HDR1.unpack_from(data, i + 1)
            signed = False
            end = i + 6 + plen + 2
            hdr_end = i + 6
        cls = mavlink.mavlink_map.get(msgid) if 0 < end <= n else None
        if cls is None:
            # not a frame start (garbage, a cut-off frame, an unknown id): step one byte, so a
            # good frame right behind a stray magic byte is still found
            if counts is not None:
                if 0 < end <= n:
                    counts.unknown += 1
                else:
                    counts.garbage += 1
            i += 1
            continue
        crc_at = hdr_end + plen
        chk = data[i + 1 : crc_at] + bytes((cls.crc_extra,))
        if crc16(chk) != data[crc_at] | (data[crc_at + 1] << 8):
            if counts is not None:
                counts.bad_crc += 1
            i += 1  # resynchronise: the magic byte may have been payload
            continue
        if counts is not None:
            counts.frames += 1
        out.append(Frame(msgid, sysid, compid, seq, data[hdr_end:crc_at], signed, data[i:end]))
        i = end
    return out


class _Msg:
    """A decoded message: attributes named like pymavlink's (``msg.x``, ``msg.type_mask``)."""

    __slots__ = ("__dict__",)

    def __init__(self, name: str, fields: dict[str, Any]) -> None:
        self.__dict__.update(fields)
        self.__dict__["_type"] = name

    def get_type(self) -> str:
        return self.__dict__["_type"]

    def __repr__(self) -> str:
        d = {k: v for k, v in self.__dict__.items() if k != "_type"}
        return f"{self.get_type()} {d}"


def decode(frame: Frame) -> _Msg:
    """Fields of a frame's payload (zero-padded back to full length, MAVLink 2 rule)."""
    s = spec(frame.msgid)
    p = frame.payload
    if len(p) < s.size:
        p = p + bytes(s.size - len(p))
    elif len(p) > s.size:
        p = p[: s.size]
    vals = s.st.unpack(p)
    fields: dict[str, Any] = {}
    for name, a, b in s.slices:
        if b is None:
            v = vals[a]
            if v.__class__ is bytes:
                v = v.split(b"\0", 1)[0].decode("ascii", "replace")
            fields[name] = v
        else:
            fields[name] = list(vals[a:b])
    return _Msg(s.name, fields)
