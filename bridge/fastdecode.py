"""A faster decoder for whole UDP datagrams of MAVLink 2 frames.

pymavlink's ``parse_buffer`` walks a byte buffer one frame at a time through ``parse_char`` and
``decode``, re-deriving each message layout per frame; at seven messages per grid step that is
most of the bridge's receive time. Here each message type's layout is worked out once (the same
rules as ``MAVLink.decode``: field order, arrays, zero-padding of truncated MAVLink 2 payloads,
NUL-stripped strings) and a datagram is split into frames with plain index arithmetic, the CRC
checked in C (``fastcrc``, as pymavlink itself uses when present, else ``binascii`` on
bit-reversed bytes). The resulting objects are real pymavlink messages, identical to
``decode``'s (tests compare them field by field and byte by byte).

Anything unusual goes the proven way instead: MAVLink 1 frames, and every frame while signing is
on (signatures and the unsigned-message policy are pymavlink's), go to ``MAVLink.decode``; a
datagram that does not split cleanly into frames (garbage, a cut frame) goes to ``parse_buffer``
from the first odd byte on, which reports it as BAD_DATA.
"""

from __future__ import annotations

import binascii
import struct
from typing import Any

try:
    from fastcrc import crc16 as _fastcrc16

    def _crc(data: bytes, extra: int) -> int:
        return _fastcrc16.mcrf4xx(bytes((extra,)), _fastcrc16.mcrf4xx(data, 0xFFFF))
except Exception:  # pragma: no cover - fastcrc ships with pymavlink's recommended extras
    _REV = bytes(int(f"{i:08b}"[::-1], 2) for i in range(256))

    def _crc(data: bytes, extra: int) -> int:
        v = binascii.crc_hqx((data + bytes((extra,))).translate(_REV), 0xFFFF)
        return (_REV[v & 0xFF] << 8) | _REV[v >> 8]


_CRC = struct.Struct("<H")
_SIGNED = 0x01


class _Plan:
    """Decode recipe of one message type, derived once from its pymavlink class."""

    __slots__ = ("cls", "st", "size", "crc_extra", "simple", "picks", "has_bytes")

    def __init__(self, cls: Any) -> None:
        self.cls = cls
        self.st = cls.unpacker
        self.size = cls.unpacker.size
        self.crc_extra = cls.crc_extra
        orders, lengths = cls.orders, cls.lengths
        self.simple = sum(lengths) == len(lengths)
        picks = []
        for order in orders:
            tip = sum(lengths[:order])
            picks.append((tip, lengths[order]))
        self.picks = picks
        fmt = cls.unpacker.format
        self.has_bytes = "s" in (fmt if isinstance(fmt, str) else fmt.decode())

    def build(self, payload: bytes) -> Any:
        t = self.st.unpack(payload)
        if self.simple:
            args = [t[tip] for tip, _ in self.picks]
        else:
            args = []
            for tip, n in self.picks:
                f = t[tip]
                args.append(f if n == 1 or isinstance(f, bytes) else list(t[tip : tip + n]))
        if self.has_bytes:
            args = [a.rstrip(b"\x00") if isinstance(a, bytes) else a for a in args]
        return self.cls(*args)


class DatagramDecoder:
    """Decode datagrams for one ``MAVLink`` parser object (its dialect and signing state)."""

    def __init__(self, mav: Any, mavlink_module: Any) -> None:
        self.mav = mav
        self.ml = mavlink_module
        self._map = mavlink_module.mavlink_map
        self._header = mavlink_module.MAVLink_header
        self._plans: dict[int, _Plan | None] = {}

    def _plan(self, msgid: int) -> _Plan | None:
        try:
            return self._plans[msgid]
        except KeyError:
            cls = self._map.get(msgid)
            p = _Plan(cls) if cls is not None else None
            self._plans[msgid] = p
            return p

    def decode(self, data: bytes) -> list[Any]:
        """All messages of one datagram (BAD_DATA objects for what could not be decoded)."""
        out: list[Any] = []
        i, n = 0, len(data)
        mav = self.mav
        while i < n:
            if data[i] != 0xFD or n - i < 12:
                return self._rest(data[i:], out)  # v1, garbage, cut frame
            plen = data[i + 1]
            inc = data[i + 2]
            flen = 12 + plen + (13 if inc & _SIGNED else 0)
            if inc & ~_SIGNED or i + flen > n:
                return self._rest(data[i:], out)
            frame = data[i : i + flen]
            i += flen
            msgid = frame[7] | (frame[8] << 8) | (frame[9] << 16)
            plan = self._plan(msgid)
            if plan is None or mav.signing.secret_key is not None:
                # unknown id; or signing is on: pymavlink checks signatures and decides which
                # unsigned messages may pass (allow_unsigned_callback)
                out.append(self._slow(frame))
                continue
            crc = _CRC.unpack_from(frame, 10 + plen)[0]
            if crc != _crc(frame[1 : 10 + plen], plan.crc_extra):
                out.append(
                    self.ml.MAVLink_bad_data(
                        bytearray(frame), f"invalid MAVLink CRC in msgID {msgid}"
                    )
                )
                continue
            payload = frame[10 : 10 + plen]
            size = plan.size
            if plen < size:
                payload += bytes(size - plen)  # MAVLink 2 truncates trailing zero bytes
            elif plen > size:
                payload = payload[:size]
            try:
                m = plan.build(payload)
            except Exception as e:  # malformed values for the constructor: as decode does
                out.append(self.ml.MAVLink_bad_data(bytearray(frame), str(e)))
                continue
            m._signed = False
            m._msgbuf = bytearray(frame)
            m._payload = m._msgbuf[6 : -(2 + (13 if inc & _SIGNED else 0))]
            m._crc = crc
            m._header = self._header(msgid, inc, frame[3], plen, frame[4], frame[5], frame[6])
            out.append(m)
        return out

    def _rest(self, data: bytes, out: list[Any]) -> list[Any]:
        mav = self.mav
        out.extend(mav.parse_buffer(data) or [])
        if mav.buf_len():
            # a frame cut at the end of a datagram can never be completed by the next one
            out.append(
                self.ml.MAVLink_bad_data(
                    bytearray(mav.buf[mav.buf_index :]), "frame cut at the end of a datagram"
                )
            )
            mav.buf = bytearray()
            mav.buf_index = 0
            mav.expected_length = self.ml.HEADER_LEN_V1 + 2
        return out

    def _slow(self, frame: bytes) -> Any:
        try:
            return self.mav.decode(bytearray(frame))
        except self.ml.MAVError as e:
            return self.ml.MAVLink_bad_data(bytearray(frame), e.message)
