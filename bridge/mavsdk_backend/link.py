"""MAVSDK on our own socket: its ``raw://`` connection, fed and drained by a pymavlink link.

MAVSDK 4.x can run a connection whose bytes the application moves itself
(``add_any_connection("raw://")``, ``pass_received_raw_bytes``,
``subscribe_raw_bytes_to_be_sent``). We use that so that one socket carries everything and we see
every byte in both directions:

* in: a reader thread runs :class:`bridge.mavlink.Link` (URL parsing, socket, fast decoding,
  counters, the autopilot-heartbeat watch); every packet goes to the ``.tlog``, then to the tap
  (``on_message``: detector, proximity, STATUSTEXT, home, which MAVSDK's plugins do not expose),
  then, byte for byte, into MAVSDK. The tap sees a packet before MAVSDK does, so senses that
  precede an arrival position on the wire are recorded before MAVSDK's position callback fires;
* out: MAVSDK's packets (commands, its 20 Hz offboard stream, its heartbeat) are written to the
  socket and to the ``.tlog`` as they are handed to us: the log holds exactly what went out.

MAVSDK identifies as system 255 / component 190 here (``Configuration.create_manual``), the id
the pymavlink backend uses, so ``.tlog`` direction (source 255 = out) and replay hold unchanged.
"""

from __future__ import annotations

import hashlib
import logging
import struct
import threading
import time
from collections.abc import Callable
from typing import Any

from bridge.errors import BridgeError
from bridge.mavlink import GCS_COMPONENT_ID, GCS_SYSTEM_ID, Link, mavlink

_V1, _V2 = 0xFE, 0xFD
TAP_ONLY = frozenset({"DISTANCE_SENSOR", "OBSTACLE_DISTANCE", "NAMED_VALUE_INT"})
log = logging.getLogger("mavsdk")
_LOG_ROUTED = False


def route_mavsdk_log() -> None:
    """MAVSDK prints its own log (debug lines included) on stderr: send it to Python's
    ``logging`` (logger ``mavsdk``) instead, so a user sees only its warnings and errors."""
    global _LOG_ROUTED
    if _LOG_ROUTED:
        return
    from mavsdk import LogLevel, log_subscribe

    levels = {
        LogLevel.DEBUG: logging.DEBUG,
        LogLevel.INFO: logging.INFO,
        LogLevel.WARN: logging.WARNING,
        LogLevel.ERROR: logging.ERROR,
    }

    def handler(level: Any, message: str, _file: str | None, _line: int) -> bool:
        lv = levels.get(level, logging.WARNING)
        if "No raw connection available" in message:
            lv = logging.DEBUG  # we subscribe before connecting on purpose (first packet)
        elif "Sending message failed" in message:
            # seen now and then around connect/close on the raw connection; a lost packet
            # that MAVSDK resends (commands) or repeats (stream, heartbeat): not the user's
            lv = logging.INFO
        log.log(lv, "MAVSDK: %s", message)
        return True  # no default printing

    log_subscribe(handler)
    _LOG_ROUTED = True


_MAVSDK_SCHEMES = {
    "udpin://": "udpin:",
    "udp://": "udpin:",  # MAVSDK's older spelling of udpin
    "udpout://": "udpout:",
    "tcpout://": "tcp:",
    "tcp://": "tcp:",
    "tcpin://": "tcpin:",
}


def to_link_url(url: str) -> str:
    """Also take MAVSDK's URL spellings (``udpin://0.0.0.0:14540``, ``udp://:14540``,
    ``udpout://H:P``, ``tcpout://H:P``, ``tcpin://H:P``, ``serial:///dev/ttyUSB0:57600``) and
    turn them into the pymavlink ones our socket takes; anything else is passed on unchanged."""
    u = url.strip()
    for scheme, kind in _MAVSDK_SCHEMES.items():
        if u.startswith(scheme):
            rest = u[len(scheme) :]
            if rest.startswith(":"):  # "udp://:14540": every interface
                rest = "0.0.0.0" + rest
            return kind + rest
    if u.startswith("serial://"):
        return u[len("serial://") :]
    return url


def sign_v2_packet(pkt: bytes, signing: Any) -> bytes | None:
    """MAVSDK's unsigned MAVLink 2 packet, signed as pymavlink signs its own: the signed flag set
    in the header, the CRC recomputed over it (it covers the flags), then link id, the 48-bit
    timestamp and the first 6 bytes of sha256(key + packet + link id + timestamp). Uses and
    advances ``signing`` (pymavlink's MAVLinkSigning of our link), so both senders share one
    timestamp stream. None for a packet we cannot sign (MAVLink 1, unknown message id)."""
    if len(pkt) < 12 or pkt[0] != _V2:
        return None
    if pkt[2] & 0x01:
        return pkt  # already signed
    msgid = pkt[7] | (pkt[8] << 8) | (pkt[9] << 16)
    cls = mavlink.mavlink_map.get(msgid)
    if cls is None:
        return None
    plen = pkt[1]
    buf = bytearray(pkt[: 10 + plen])
    buf[2] |= 0x01
    crc = mavlink.x25crc(buf[1:])
    crc.accumulate(struct.pack("B", cls.crc_extra))
    buf += struct.pack("<H", crc.crc)
    buf += struct.pack("<BQ", signing.link_id, signing.timestamp)[:7]
    buf += hashlib.sha256(bytes(signing.secret_key) + bytes(buf)).digest()[:6]
    signing.timestamp += 1
    return bytes(buf)


def split_packets(data: bytes) -> list[tuple[int, bytes]]:
    """``(msgid, packet)`` for each whole MAVLink packet in ``data`` (MAVSDK hands over one at a
    time; splitting anyway keeps one packet per ``.tlog`` record). A stray tail is kept whole
    with msgid -1."""
    out: list[tuple[int, bytes]] = []
    pos, n = 0, len(data)
    while pos < n:
        magic = data[pos]
        if magic == _V2 and n - pos >= 10:
            size = 12 + data[pos + 1] + (13 if data[pos + 2] & 0x01 else 0)
            msgid = data[pos + 7] | (data[pos + 8] << 8) | (data[pos + 9] << 16)
        elif magic == _V1 and n - pos >= 6:
            size = 8 + data[pos + 1]
            msgid = data[pos + 5]
        else:
            out.append((-1, bytes(data[pos:])))
            break
        out.append((msgid, bytes(data[pos : pos + size])))
        pos += size
    return out


class MavsdkLink:
    """A pymavlink :class:`Link` that carries a MAVSDK instance's traffic (module docstring).

    ``start()`` runs the reader thread; ``close()`` stops it, destroys MAVSDK, closes the socket.
    """

    def __init__(
        self,
        url: str,
        *,
        tlog: Any = None,
        system_id: int = GCS_SYSTEM_ID,
        component_id: int = GCS_COMPONENT_ID,
        tap_only: bool = True,
        signing_key: bytes | None = None,
    ) -> None:
        from mavsdk import Configuration, Mavsdk

        route_mavsdk_log()
        self.url = url
        self.tlog = tlog
        self.link = Link(
            to_link_url(url), tlog=tlog, source_system=system_id, source_component=component_id
        )
        self.on_message: Callable[[Any], None] | None = None  # the tap (reader thread)
        self.msgs_out = 0
        self.bytes_out = 0
        self.out_by_id: dict[int, int] = {}
        self.fed = 0  # packets handed to MAVSDK
        self.not_fed = 0  # other systems' packets, kept from MAVSDK (it flies one vehicle)
        self.reader_error: str | None = None
        self._signing: Any = None  # pymavlink's signing state once setup_signing() ran
        self.unsigned_dropped = 0  # MAVSDK packets that could not be signed (not sent)
        # MAVSDK's packets by message id that must not go out now (None: all go): MAVSDK keeps
        # streaming its offboard setpoint after the vehicle left OFFBOARD on its own, and
        # Offboard.stop would command HOLD over the pilot; the transport withholds them
        self.withhold: Callable[[int], bool] | None = None
        self.withheld = 0
        # packets that only the tap reads (MAVSDK's plugins we use ignore them): not handed
        # to MAVSDK, which saves it parsing five of the seven packets of every grid step.
        # None hands MAVSDK everything (e.g. for one's own MavlinkDirect subscriptions).
        self.tap_only: frozenset[str] | None = TAP_ONLY if tap_only else None
        self.tap_only_kept = 0
        self._out_lock = threading.Lock()
        self._stop = threading.Event()
        self._reader: threading.Thread | None = None
        self._closed = False
        if signing_key is not None:
            # before MAVSDK exists: its very first heartbeat must already go out signed
            self.setup_signing(signing_key)
        # always_send_heartbeats: MAVSDK's own 1 Hz GCS heartbeat (udpout peers learn us)
        self.sdk = Mavsdk(Configuration.create_manual(system_id, component_id, True))
        # subscribe before the connection exists, so not even MAVSDK's first packet is lost
        self.sdk.subscribe_raw_bytes_to_be_sent(self._on_out)
        result = self.sdk.add_any_connection("raw://")
        if int(result) != 0:  # ConnectionResult.SUCCESS
            self.sdk.destroy()
            self.link.close()
            raise BridgeError(f"MAVSDK refused its raw connection for {url}: {result!r}")
        self.link.on_message = self._on_in
        self.link.send = self._send_locked  # type: ignore[method-assign]

    # -- traffic --------------------------------------------------------------------------------

    def _on_in(self, msg: Any) -> None:
        # reader thread (or the caller's during wait_heartbeat): tap first, then MAVSDK
        tap = self.on_message
        if tap is not None:
            tap(msg)
        vs = self.link.vehicle_sysid
        if vs is not None and msg.get_srcSystem() != vs:
            self.not_fed += 1
            return
        if self.tap_only is not None and msg.get_type() in self.tap_only:
            self.tap_only_kept += 1
            return
        if not self._closed:
            self.sdk.pass_received_raw_bytes(bytes(msg.get_msgbuf()))
            self.fed += 1

    def _on_out(self, data: bytes) -> None:
        # MAVSDK's threads: an exception here would only print inside ctypes, so none escapes
        try:
            with self._out_lock:
                if self._closed:
                    return
                signing = self._signing
                withhold = self.withhold
                for msgid, raw in split_packets(data):
                    if withhold is not None and withhold(msgid):
                        self.withheld += 1
                        continue
                    pkt = raw
                    if signing is not None:
                        signed = sign_v2_packet(raw, signing)
                        if signed is None:  # never send unsigned on a signed link
                            self.unsigned_dropped += 1
                            continue
                        pkt = signed
                    self.link.conn.write(pkt)
                    self.msgs_out += 1
                    self.bytes_out += len(pkt)
                    self.out_by_id[msgid] = self.out_by_id.get(msgid, 0) + 1
                    if self.tlog is not None:
                        self.tlog.write(pkt)
        except Exception:  # noqa: BLE001 - a closing socket or a full buffer: MAVSDK resends
            pass

    def setup_signing(self, key: bytes) -> None:
        """MAVLink 2 signing on this link, although MAVSDK has none: incoming packets are
        checked by pymavlink (unsigned or badly signed ones never reach the tap or MAVSDK),
        and every packet MAVSDK hands over is signed here before it goes out."""
        self.link.setup_signing(key, sign_outgoing=True)
        with self._out_lock:
            self._signing = self.link.mav.signing

    @property
    def signing_counts(self) -> dict[str, int]:
        return self.link.signing_counts

    def send_pymavlink(self, msg: Any) -> None:
        """Send a pymavlink message on the same socket: our heartbeat while waiting for the
        vehicle's, the link-loss guard's fire-and-forget commands."""
        self.link.send(msg)

    def _send_locked(self, msg: Any) -> None:
        # the Link's own sends (also from inside wait_heartbeat) and MAVSDK's packets are
        # serialised: with signing both advance one timestamp stream, which must not repeat
        with self._out_lock:
            Link.send(self.link, msg)

    # -- reader ---------------------------------------------------------------------------------

    def start(self) -> None:
        if self._reader is None:
            self._reader = threading.Thread(target=self._run, name="mavsdk-rx", daemon=True)
            self._reader.start()

    def _run(self) -> None:
        recv = self.link.recv_batch
        while not self._stop.is_set():
            try:
                recv(0.05)
            except BridgeError as e:  # e.g. a TCP peer closed: keep the message, slow down
                self.reader_error = str(e)
                time.sleep(0.1)
            except Exception as e:  # noqa: BLE001 - the flight must see a link loss, not a crash
                self.reader_error = f"{type(e).__name__}: {e}"
                time.sleep(0.1)

    # -- lifecycle ------------------------------------------------------------------------------

    def close(self) -> None:
        if self._closed:
            return
        self._stop.set()
        if self._reader is not None and self._reader is not threading.current_thread():
            self._reader.join(timeout=2.0)
        # MAVSDK before the socket: it may still hand over bytes while shutting down
        self.sdk.destroy()
        with self._out_lock:
            self._closed = True
        self.link.close()

    @property
    def closed(self) -> bool:
        return self._closed
