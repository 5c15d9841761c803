"""MAVLink 2 message signing for the mock autopilot.

A signed frame sets incompat flag 0x01 and carries 13 more bytes: link id (1), timestamp (6,
little-endian, 10 microsecond units since 2015-01-01 GMT) and the first 6 bytes of
``sha256(key + frame-without-signature)``. With a key set (:attr:`Signing.active`):

- every frame the mock sends is signed (link id :attr:`Signing.link_id`, timestamp from the
  wall clock, +1 per frame so it always increases);
- every frame it receives is checked in this order, and rejected (counted, never handled) when
  it is **unsigned** (``sig_unsigned``; except RADIO_STATUS and RADIO, which radios inject
  unsigned: ArduPilot accepts those too), carries a **bad signature** (``sig_bad``: wrong key
  or altered bytes), or is a **replay** (``sig_replay``: its timestamp is not newer than the
  last one accepted on its stream ``(link id, system, component)``, e.g. a repeated packet) or
  **stale** (``sig_stale``: a new stream more than a minute behind our clock, the MAVLink
  rule). The signature is verified *before* the timestamp is looked at or stored, so a
  forged packet with a far-future timestamp cannot poison a stream (pymavlink stores it first;
  see MAVLINK.md).

Keys: 32 bytes. :func:`load_key` reads a key file or an environment variable, never the
command line (a key on a command line is visible to every user in ``ps``): 64 hex digits are
the key itself; any other text is a passphrase and the key is ``sha256(passphrase)`` (MAVProxy's
``signing setup PASSPHRASE`` convention; trailing newline stripped); a file of exactly 32 bytes
that are not text is a raw key. The key is never logged or printed; ``repr`` hides it.

SETUP_SIGNING (id 256; ``target_system``, ``target_component``, ``secret_key[32]``,
``initial_timestamp``) provisions the key over the link, as PX4 and ArduPilot accept it.
ArduPilot takes it unsigned only on its secure channel (USB); the mock has one UDP link, so:
with no key yet, an unsigned SETUP_SIGNING sets the key (trust on first use: start the mock
with a key file to avoid that window, or ``allow_setup=False``); once a key is set, only a
SETUP_SIGNING signed with the current key is accepted (key rotation; an unsigned or forged
one is rejected like any other message and counted). An all-zero key with timestamp 0
disables signing (MAVLink's rule), again only when signed with the current key.
"""

from __future__ import annotations

import hashlib
import os
import string
import struct
import time
from collections.abc import Callable, Iterable
from pathlib import Path

EPOCH_2015 = 1420070400  # MAVLink signing epoch, in Unix seconds
STALE_UNITS = 6_000_000  # one minute in 10 us units
MSG_RADIO_STATUS, MSG_RADIO = 109, 166
DEFAULT_ENV = "QUAKE_SIGNING_KEY"

OK, UNSIGNED_OK, UNSIGNED, BAD, REPLAY, STALE = (
    "ok",
    "unsigned_ok",
    "unsigned",
    "bad",
    "replay",
    "stale",
)

_TS = struct.Struct("<Q")


def key_from_text(text: str) -> bytes:
    """64 hex digits -> that key; anything else is a passphrase -> sha256(passphrase)."""
    t = text.strip("\r\n")
    h = t.strip()
    if len(h) == 64 and all(c in string.hexdigits for c in h):
        return bytes.fromhex(h)
    if not t:
        raise ValueError("the signing passphrase is empty")
    return hashlib.sha256(t.encode("utf-8")).digest()


def load_key(path: str | os.PathLike[str] | None = None, env: str | None = None) -> bytes:
    """The signing key from a file (``path``) or an environment variable (``env``), see the
    module docstring. Errors name the source, never the content."""
    if path is not None:
        p = Path(path)
        try:
            raw = p.read_bytes()
        except OSError as exc:
            raise ValueError(f"signing key file {p}: {exc.strerror or exc}") from None
        if len(raw) == 32:
            try:
                printable = all(chr(b) in string.printable for b in raw)
            except ValueError:
                printable = False
            if not printable:
                return raw
        try:
            return key_from_text(raw.decode("utf-8"))
        except UnicodeDecodeError:
            raise ValueError(
                f"signing key file {p}: neither 32 raw bytes, 64 hex digits nor a text passphrase"
            ) from None
        except ValueError as exc:
            raise ValueError(f"signing key file {p}: {exc}") from None
    name = env or DEFAULT_ENV
    val = os.environ.get(name)
    if val is None:
        raise ValueError(f"environment variable {name} is not set")
    try:
        return key_from_text(val)
    except ValueError as exc:
        raise ValueError(f"environment variable {name}: {exc}") from None


def now_units(wall: float | None = None) -> int:
    """The MAVLink signing clock: 10 us units since 2015-01-01."""
    t = time.time() if wall is None else wall
    return max(0, int((t - EPOCH_2015) * 100_000))


class Signing:
    """Signing state of one mock (module docstring). Inactive while :attr:`key` is None."""

    def __init__(
        self,
        key: bytes | None = None,
        link_id: int = 0,
        allow_setup: bool = True,
        accept_unsigned: Iterable[int] = (MSG_RADIO_STATUS, MSG_RADIO),
        wall_clock: Callable[[], float] = time.time,
    ) -> None:
        if key is not None and (not isinstance(key, bytes | bytearray) or len(key) != 32):
            raise ValueError("a MAVLink signing key must be 32 bytes")
        if not 0 <= link_id <= 255:
            raise ValueError(f"signing link id must be 0..255, got {link_id}")
        self._key = bytes(key) if key is not None else None
        self.link_id = link_id
        self.allow_setup = allow_setup
        self.accept_unsigned = frozenset(accept_unsigned)
        self.wall_clock = wall_clock
        self.timestamp = now_units(wall_clock())  # next outgoing timestamp (and our clock)
        self.streams: dict[tuple[int, int, int], int] = {}
        self._prefix = bytes((link_id,))

    def __repr__(self) -> str:  # never the key
        return f"Signing(active={self.active}, link_id={self.link_id}, streams={len(self.streams)})"

    @property
    def active(self) -> bool:
        return self._key is not None

    def set_key(self, key: bytes | None, initial_timestamp: int = 0) -> None:
        """Install (or with None remove) the key; streams start afresh."""
        if key is not None and len(key) != 32:
            raise ValueError("a MAVLink signing key must be 32 bytes")
        self._key = bytes(key) if key is not None else None
        self.streams.clear()
        self.timestamp = max(self.timestamp, int(initial_timestamp), now_units(self.wall_clock()))

    def _clock(self) -> int:
        return max(self.timestamp, now_units(self.wall_clock()))

    # ------------------------------------------------------------------------------ outgoing

    def sign(self, frame: bytearray) -> bytes:
        """The ``Encoder.signer`` hook: append link id, timestamp and signature."""
        key = self._key
        if key is None:  # signing was switched off after the encoder was set up
            frame[2] &= 0xFE
            return bytes(frame)
        ts = self._clock()
        self.timestamp = ts + 1
        frame += self._prefix + _TS.pack(ts)[:6]
        frame += hashlib.sha256(key + frame).digest()[:6]
        return bytes(frame)

    # ------------------------------------------------------------------------------ incoming

    def check(self, raw: bytes, msgid: int, sysid: int, compid: int, signed: bool) -> str:
        """Verdict on one received frame (``raw``: the whole frame including its signature)."""
        key = self._key
        if key is None:
            return OK  # no key: everything passes (as a peer without signing does)
        if not signed or raw[0] != 0xFD:
            return UNSIGNED_OK if msgid in self.accept_unsigned else UNSIGNED
        if len(raw) < 25:
            return BAD
        # verify first, then the timestamp: a forged packet never touches stream state
        if hashlib.sha256(key + raw[:-6]).digest()[:6] != raw[-6:]:
            return BAD
        link = raw[-13]
        ts = _TS.unpack(raw[-12:-6] + b"\0\0")[0]
        stream = (link, sysid, compid)
        last = self.streams.get(stream)
        if last is not None:
            if ts <= last:
                return REPLAY
        elif ts + STALE_UNITS < self._clock():
            return STALE
        self.streams[stream] = ts
        if ts >= self.timestamp:
            self.timestamp = ts + 1
        return OK
