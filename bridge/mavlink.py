"""The MAVLink link: open a connection from a URL, send and receive fast, log both directions.

Always MAVLink 2: ``MAVLINK20=1`` is set here, before pymavlink is imported (pymavlink picks
its wire protocol at import time and would otherwise send MAVLink 1). Import pymavlink through
this module (``from bridge.mavlink import mavlink, mavutil``) so the order is always right.

URLs, as pymavlink takes them (``mavutil.mavlink_connection``):

* ``udpin:HOST:PORT``  listen on a UDP port (answers whoever sent last; the usual GCS side);
* ``udpout:HOST:PORT`` send to a UDP port (we speak first: our 1 Hz GCS heartbeat);
* ``udp:HOST:PORT`` and a bare ``HOST:PORT`` mean ``udpin`` (pymavlink's legacy spelling);
* ``tcp:HOST:PORT`` connect to a TCP server, ``tcpin:HOST:PORT`` listen for one TCP client;
* a serial device with its baud rate: ``/dev/ttyUSB0:57600`` or ``/dev/ttyUSB0,57600``
  (``COM3:57600`` on Windows); without a baud rate 57600 (the telemetry-radio default).

The planner is system 255, component 190 (MAV_COMP_ID_MISSIONPLANNER). An autopilot is component
1 with a system id other than 0, 255 and 245 (ours and MAVSDK's); GCS, gimbal, ADS-B and onboard
computer heartbeats are never taken for it.

Receive path: one ``select`` on the socket, then every pending datagram is decoded in one pass
(:mod:`bridge.fastdecode`; byte streams go through pymavlink's ``parse_buffer``), instead of
pymavlink's ``recv_match`` which re-polls per message. Every packet, in and out, goes to the
``.tlog``.
"""

from __future__ import annotations

import contextlib
import io
import os
import re
import socket
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

os.environ["MAVLINK20"] = "1"

from pymavlink import mavutil  # noqa: E402  (must follow the environment variable)

if mavutil.mavlink.WIRE_PROTOCOL_VERSION != "2.0":
    # pymavlink was imported by someone else before us, without MAVLINK20: switch to v2
    mavutil.set_dialect(mavutil.current_dialect)
mavlink = mavutil.mavlink

from bridge.errors import BridgeError  # noqa: E402
from bridge.fastdecode import DatagramDecoder  # noqa: E402

GCS_SYSTEM_ID = 255
GCS_COMPONENT_ID = 190  # MAV_COMP_ID_MISSIONPLANNER
AUTOPILOT_COMPONENT_ID = 1
NOT_AUTOPILOT_SYSIDS = frozenset({0, 255, 245})  # broadcast, GCS (us / MAVProxy), MAVSDK
DEFAULT_SERIAL_BAUD = 57600
_NOT_VEHICLE_TYPES = frozenset({6, 18, 26, 27})  # GCS, ONBOARD_CONTROLLER, GIMBAL, ADSB
_MAV_AUTOPILOT_INVALID = 8

_HOSTPORT = re.compile(r"^(?P<host>[A-Za-z0-9_.\-]+|\[[0-9A-Fa-f:]+\]):(?P<port>\d{1,5})$")
_SERIAL = re.compile(r"^(?P<dev>(/|[A-Za-z]:\\|COM\d).*?)(?:[:,](?P<baud>\d+))?$")


@dataclass(frozen=True)
class LinkAddress:
    """A parsed connection URL: ``kind`` is udpin/udpout/tcp/tcpin/serial."""

    url: str
    kind: str
    device: str  # what mavutil.mavlink_connection gets
    baud: int = DEFAULT_SERIAL_BAUD


def parse_url(url: str) -> LinkAddress:
    """Check a connection URL and say in one line what is wrong with it."""
    if not isinstance(url, str) or not url.strip():
        raise BridgeError("empty MAVLink connection URL (e.g. udpin:127.0.0.1:14550)")
    u = url.strip()
    kinds = {
        "udpin:": "udpin",
        "udp:": "udpin",
        "udpout:": "udpout",
        "tcp:": "tcp",
        "tcpin:": "tcpin",
    }
    for prefix, kind in kinds.items():
        if u.startswith(prefix):
            rest = u[len(prefix) :]
            _check_hostport(url, rest)
            return LinkAddress(url, kind, f"{kind}:{rest}")
    if _SERIAL.match(u) and (u.startswith("/") or u.upper().startswith("COM") or ":\\" in u):
        m = _SERIAL.match(u)
        assert m is not None
        baud = int(m.group("baud")) if m.group("baud") else DEFAULT_SERIAL_BAUD
        if baud <= 0:
            raise BridgeError(f"bad baud rate in MAVLink URL {url!r}")
        return LinkAddress(url, "serial", m.group("dev"), baud)
    if _HOSTPORT.match(u):
        _check_hostport(url, u)
        return LinkAddress(url, "udpin", f"udpin:{u}")
    raise BridgeError(
        f"unrecognised MAVLink URL {url!r}: use udpin:HOST:PORT, udpout:HOST:PORT, "
        "tcp:HOST:PORT, tcpin:HOST:PORT or a serial device such as /dev/ttyUSB0:57600"
    )


def _check_hostport(url: str, hostport: str) -> None:
    m = _HOSTPORT.match(hostport)
    if not m:
        raise BridgeError(f"bad MAVLink URL {url!r}: expected HOST:PORT after the scheme")
    port = int(m.group("port"))
    if not 1 <= port <= 65535:
        raise BridgeError(f"bad MAVLink URL {url!r}: port {port} is not in 1..65535")


def is_autopilot_heartbeat(msg: Any) -> bool:
    """Whether a HEARTBEAT comes from an autopilot (not a GCS, MAVSDK, gimbal, companion...)."""
    if msg.get_type() != "HEARTBEAT":
        return False
    if msg.get_srcComponent() != AUTOPILOT_COMPONENT_ID:
        return False
    if msg.get_srcSystem() in NOT_AUTOPILOT_SYSIDS:
        return False
    return msg.type not in _NOT_VEHICLE_TYPES and msg.autopilot != _MAV_AUTOPILOT_INVALID


class Link:
    """One MAVLink 2 connection with logging and counters.

    ``send`` is thread-safe (the PX4 setpoint stream sends from its own thread); receiving is
    done by one thread only (the caller's). ``on_message`` (if set) sees every received message.
    """

    def __init__(
        self,
        url: str,
        *,
        tlog: Any = None,
        source_system: int = GCS_SYSTEM_ID,
        source_component: int = GCS_COMPONENT_ID,
    ) -> None:
        self.address = parse_url(url)
        self.url = url
        self.tlog = tlog
        self.on_message: Callable[[Any], None] | None = None
        # called after the messages of each datagram (stream links: each read) are dispatched:
        # a vehicle's arrival bundle is one datagram, so its parts can be taken together
        self.on_datagram_end: Callable[[], None] | None = None
        self.msgs_in = 0
        self.msgs_out = 0
        self.bytes_in = 0
        self.bytes_out = 0
        self.bad_packets = 0
        self.last_rx = 0.0  # monotonic time of the last good packet (link-loss watch)
        self.last_vehicle_heartbeat = 0.0
        self.batch_time = 0.0  # monotonic receive time of the messages being dispatched
        self.vehicle_sysid: int | None = None
        self.vehicle_heartbeat: Any = None
        self._send_lock = threading.Lock()
        self._closed = False
        a = self.address
        if a.kind == "serial":
            if not os.path.exists(a.device):
                raise BridgeError(f"cannot open MAVLink connection {url}: no such serial device")
            try:
                import serial  # noqa: F401  (pymavlink needs pyserial for serial ports)
            except ImportError as e:
                raise BridgeError(
                    f"cannot open MAVLink connection {url}: serial ports need the pyserial package"
                ) from e
        try:
            # pymavlink prints connection retries on stdout; keep the user's terminal clean
            with contextlib.redirect_stdout(io.StringIO()):
                self.conn = mavutil.mavlink_connection(
                    a.device,
                    baud=a.baud,
                    source_system=source_system,
                    source_component=source_component,
                    autoreconnect=False,
                    retries=1,
                )
        except Exception as e:  # socket.error, serial.SerialException, ValueError...
            raise BridgeError(f"cannot open MAVLink connection {url}: {_reason(e)}") from e
        self.mav = self.conn.mav
        self.mav.robust_parsing = True  # garbage on the wire becomes BAD_DATA, never an exception
        self.mav.set_send_callback(self._sent)
        self._stream = a.kind in ("tcp", "tcpin", "serial")
        # datagrams hold whole frames: decode them in one pass (bridge.fastdecode)
        self._datagrams = None if self._stream else DatagramDecoder(self.mav, mavlink)

    # -- sending --------------------------------------------------------------------------------

    def send(self, msg: Any) -> None:
        """Pack (and sign, when signing is on), write and log one message."""
        if self._closed:
            return
        with self._send_lock:
            self.mav.send(msg)  # -> _sent() logs it

    def _sent(self, msg: Any) -> None:
        buf = msg.get_msgbuf()
        self.msgs_out += 1
        self.bytes_out += len(buf)
        if self.tlog is not None:
            self.tlog.write(buf)

    def send_gcs_heartbeat(self) -> None:
        self.send(
            self.mav.heartbeat_encode(
                mavlink.MAV_TYPE_GCS, mavlink.MAV_AUTOPILOT_INVALID, 0, 0, mavlink.MAV_STATE_ACTIVE
            )
        )

    # -- receiving ------------------------------------------------------------------------------

    def recv_batch(self, timeout: float) -> list[Any]:
        """Every message that is pending now, or that arrives within ``timeout`` seconds."""
        msgs = self._drain()
        if msgs or timeout <= 0:
            return msgs
        if self._wait_readable(timeout):
            return self._drain()
        return msgs

    def _wait_readable(self, timeout: float) -> bool:
        fd = self.conn.fd
        if fd is None:  # serial port without a file descriptor (Windows)
            time.sleep(min(timeout, 0.005))
            return True
        import select

        try:
            r, _, _ = select.select([fd], [], [], timeout)
        except (OSError, ValueError):
            return False
        return bool(r)

    def _read_chunk(self) -> bytes:
        try:
            if self._stream and self.address.kind == "tcp":
                try:
                    data = self.conn.port.recv(65536)
                except BlockingIOError:
                    return b""
                if not data:
                    raise BridgeError(f"MAVLink connection {self.url} was closed by the other end")
                return data
            data = self.conn.recv(65536)
        except BridgeError:
            raise
        except OSError as e:
            raise BridgeError(f"MAVLink connection {self.url} failed: {_reason(e)}") from e
        return data or b""

    def _drain(self) -> list[Any]:
        chunks: list[list[Any]] = []
        # bounded so that a flood cannot starve the caller's own deadline checks
        for _ in range(512):
            data = self._read_chunk()
            if not data:
                break
            self.bytes_in += len(data)
            if self._datagrams is not None and self.mav.buf_len() == 0:
                msgs = self._datagrams.decode(data)
            else:
                msgs = self.mav.parse_buffer(data)
            if msgs:
                chunks.append(msgs)
        good: list[Any] = []
        if not chunks:
            # bytes of a packet split across reads may complete only with the next chunk
            return good
        now = time.monotonic()
        # one receive time for everything read together: a vehicle's arrival bundle (senses,
        # then position, in one datagram) must not look older than its own position
        self.batch_time = now
        for msgs in chunks:
            for m in msgs:
                if m.get_type() == "BAD_DATA":
                    self.bad_packets += 1
                    continue
                good.append(m)
                self.msgs_in += 1
                self.last_rx = now
                if self.tlog is not None:
                    self.tlog.write(m.get_msgbuf())
                if m.get_type() == "HEARTBEAT" and is_autopilot_heartbeat(m):
                    sid = m.get_srcSystem()
                    if self.vehicle_sysid is None or sid == self.vehicle_sysid:
                        self.last_vehicle_heartbeat = now
                        self.vehicle_heartbeat = m
                if self.on_message is not None:
                    self.on_message(m)
            if self.on_datagram_end is not None:
                self.on_datagram_end()
        return good

    def wait_heartbeat(self, timeout_s: float, sysid: int | None = None) -> Any:
        """Wait for an autopilot heartbeat (from ``sysid`` if given) and lock onto that vehicle.

        Sends our GCS heartbeat at 1 Hz meanwhile: a ``udpout`` peer only learns our address
        from what we send, and autopilots' GCS-failsafe logic wants to hear a GCS.
        """
        deadline = time.monotonic() + timeout_s
        next_hb = 0.0
        heard: dict[tuple[int, int], str] = {}
        while True:
            now = time.monotonic()
            if now >= next_hb:
                self.send_gcs_heartbeat()
                next_hb = now + 1.0
            remaining = deadline - now
            if remaining <= 0:
                break
            for m in self.recv_batch(min(remaining, max(0.0, next_hb - now), 0.25)):
                src = (m.get_srcSystem(), m.get_srcComponent())
                if m.get_type() == "HEARTBEAT":
                    if is_autopilot_heartbeat(m) and (sysid is None or src[0] == sysid):
                        self.vehicle_sysid = src[0]
                        self.vehicle_heartbeat = m
                        self.last_vehicle_heartbeat = time.monotonic()
                        return m
                    heard[src] = "heartbeat"
                else:
                    heard.setdefault(src, m.get_type())
        want = f"system {sysid}" if sysid is not None else "an autopilot"
        if heard:
            seen = ", ".join(f"{s}/{c} ({t})" for (s, c), t in sorted(heard.items())[:4])
            detail = f"heard only {seen}"
        elif self.bad_packets:
            detail = f"{self.bad_packets} unreadable packets (wrong baud rate or not MAVLink?)"
        else:
            detail = "no MAVLink traffic at all"
        raise BridgeError(
            f"no heartbeat from {want} (component 1) on {self.url} within {timeout_s:g} s: {detail}"
        )

    # -- signing hook (issue 5) -----------------------------------------------------------------

    def setup_signing(
        self,
        key: bytes,
        sign_outgoing: bool = True,
        allow_unsigned: Callable[[Any, int], bool] | None = None,
        link_id: int = 0,
    ) -> None:
        """Turn on MAVLink 2 signing with a 32-byte key (MAVProxy: sha256 of the passphrase)."""
        if not isinstance(key, bytes | bytearray) or len(key) != 32:
            raise BridgeError("a MAVLink signing key must be 32 bytes")
        if allow_unsigned is None:
            # refuse every unsigned message, through the callback so pymavlink counts them
            def allow_unsigned(_mav: Any, _msgid: int) -> bool:
                return False

        with self._send_lock:
            self.conn.setup_signing(
                bytes(key),
                sign_outgoing=sign_outgoing,
                allow_unsigned_callback=allow_unsigned,
                link_id=link_id,
            )

    @property
    def signing_counts(self) -> dict[str, int]:
        s = self.mav.signing
        return {
            "good": s.goodsig_count,
            "bad": s.badsig_count,
            "unsigned_accepted": s.unsigned_count,
            "rejected": s.reject_count,
        }

    # -- lifecycle ------------------------------------------------------------------------------

    def close(self) -> None:
        if self._closed:
            return
        self._closed = True
        with self._send_lock, contextlib.suppress(Exception):
            self.conn.close()

    @property
    def closed(self) -> bool:
        return self._closed


def _reason(e: BaseException) -> str:
    if isinstance(e, socket.gaierror):
        return f"unknown host ({e.strerror or e})"
    if isinstance(e, OSError) and e.strerror:
        return e.strerror
    text = str(e).strip().splitlines()
    return text[0] if text else type(e).__name__


def open_link(url: str, tlog: Any = None) -> Link:
    """Open a link (no waiting); raises BridgeError naming the URL if it cannot be opened."""
    return Link(url, tlog=tlog)
