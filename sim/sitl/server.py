"""The mock's UDP side: a socket loop around :class:`sim.sitl.autopilot.Autopilot`.

Addressing works like ArduPilot SITL's ``udpin``: the mock binds a local port and answers
whoever talks to it (the last peer heard from, and every other one heard from in the last
``peer_timeout_s``); clients connect with ``udpout:HOST:PORT``, MAVSDK with
``udpout://HOST:PORT``. ``out`` adds fixed ``udpout`` destinations, so a ground station
listening on 14550 sees the vehicle without sending first.
Acks, parameters and requested messages go to the requester; heartbeats, streams and arrival
messages go to every peer.

The send path is a :class:`Link`: frames queued by the autopilot are grouped into datagrams per
destination (in order, at most ``max_datagram`` bytes each) and handed to ``Link.send``. Fault
injection (loss, latency, duplication, reordering, link drops) replaces the link with one that
filters, delays or repeats datagrams (``MockAutopilot(..., link_factory=MyLink)``);
``Link.poll`` runs every loop turn and ``Link.next_deadline`` wakes the loop for delayed ones.
``rx_filter(data, addr, now) -> data | None`` does the same on the receive side, and
``Link.due_rx(now)`` hands back received datagrams it held (latency). ``faults=FaultSettings``
installs :class:`sim.sitl.faults.FaultLink`, which does all of it in both directions.
With signing on (:mod:`sim.sitl.signing`), a sender becomes a peer only once a frame of its
passes the signature check.
"""

from __future__ import annotations

import json
import pickle
import select
import socket
import subprocess
import sys
import threading
from collections.abc import Callable
from typing import Any

from sim.grid import GridMap
from sim.sitl.autopilot import Autopilot, Counters

Addr = tuple[str, int]


def parse_address(text: str, default_host: str = "127.0.0.1") -> Addr:
    """``HOST:PORT``, ``:PORT``, ``PORT`` or with a ``udpin:``/``udpout:``/``udp:`` prefix."""
    t = text.strip()
    for pre in ("udpin:", "udpout:", "udp:", "udpin://", "udpout://", "udp://"):
        if t.startswith(pre):
            t = t[len(pre) :].lstrip("/")
            break
    host, sep, port = t.rpartition(":")
    if not sep:
        host, port = "", t
    try:
        p = int(port)
    except ValueError:
        raise ValueError(f"bad UDP address {text!r}: expected HOST:PORT") from None
    if not 0 <= p <= 65535:
        raise ValueError(f"bad UDP port in {text!r}")
    return (host or default_host, p)


class Link:
    """Sends datagrams. Subclass to inject faults (see the module docstring)."""

    def __init__(self, sock: socket.socket) -> None:
        self.sock = sock
        self.datagrams = 0

    def send(self, data: bytes, addr: Addr, now: float) -> None:
        try:
            self.sock.sendto(data, addr)
            self.datagrams += 1
        except OSError:  # peer gone (ICMP unreachable on loopback): nothing to do
            pass

    def poll(self, now: float) -> None:
        """Release anything held back (delayed datagrams); the plain link holds nothing."""

    def next_deadline(self) -> float:
        return float("inf")

    def due_rx(self, now: float) -> list[tuple[bytes, Addr]]:
        """Received datagrams held back by the link (latency) that are due now."""
        return []


class MockAutopilot:
    """The grid SITL mock autopilot.

    ``MockAutopilot(gridmap, geo, flavour="px4", instant=True, speed_mps=5.0, seed=0, sysid=1)``
    then ``port = mock.start_in_thread()`` (or ``serve()`` + ``run()``, or
    ``start_in_process()``), connect a client to ``mock.url``, and ``mock.stop()``. ``geo`` is a
    :class:`bridge.geo.GeoFrame` (or anything with its methods). Extra keyword options go to
    :class:`sim.sitl.autopilot.Autopilot` (``start``, ``telemetry_hz``, ``sense_hz``,
    ``climb_mps``).
    """

    def __init__(
        self,
        gridmap: GridMap,
        geo: Any,
        flavour: str = "px4",
        instant: bool = True,
        speed_mps: float = 5.0,
        seed: int = 0,
        sysid: int = 1,
        peer_timeout_s: float = 10.0,
        max_datagram: int = 1400,
        link_factory: Callable[[socket.socket], Link] | None = None,
        faults: Any = None,
        **options: Any,
    ) -> None:
        self._ctor = dict(
            gridmap=gridmap,
            geo=geo,
            flavour=flavour,
            instant=instant,
            speed_mps=speed_mps,
            seed=seed,
            sysid=sysid,
            peer_timeout_s=peer_timeout_s,
            max_datagram=max_datagram,
            link_factory=link_factory,
            faults=faults,
            **options,
        )
        self.autopilot = Autopilot(
            gridmap,
            geo,
            flavour=flavour,
            instant=instant,
            speed_mps=speed_mps,
            seed=seed,
            sysid=sysid,
            **options,
        )
        self.peer_timeout_s = peer_timeout_s
        self.max_datagram = max_datagram
        self.link_factory = link_factory or Link
        # sim.sitl.faults.FaultSettings: the link becomes a FaultLink (both directions)
        self.faults = faults if faults is not None and faults.active else None
        self.sock: socket.socket | None = None
        self.link: Link | None = None
        self.rx_filter: Callable[[bytes, Addr, float], bytes | None] | None = None
        self.out_addrs: list[Addr] = []
        self.peers: dict[Addr, float] = {}
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None
        self._proc: Any = None
        self.port = 0
        self.host = "127.0.0.1"

    # ------------------------------------------------------------------------------ setup

    @property
    def counters(self) -> Counters:
        return self.autopilot.counters

    @property
    def url(self) -> str:
        """The pymavlink connection string for a client of this mock."""
        return f"udpout:{self.host}:{self.port}"

    def serve(self, bind: str = "127.0.0.1:0", out: list[str] | None = None) -> int:
        """Bind the socket (``udpin``-style); returns the port. ``out``: ``udpout`` targets."""
        host, port = parse_address(bind)
        s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        try:
            s.bind((host, port))
        except OSError as exc:
            s.close()
            raise OSError(f"cannot bind the mock to {host}:{port}: {exc.strerror}") from exc
        s.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, 1 << 20)
        self.sock = s
        if self.faults is not None:
            from sim.sitl.faults import FaultLink

            fl = FaultLink(s, self.faults, t0=self.autopilot.clock(), counters=self.counters)
            self.link = fl
            self.rx_filter = fl.rx
        else:
            self.link = self.link_factory(s)
        self.host, self.port = s.getsockname()[0], s.getsockname()[1]
        self.out_addrs = [parse_address(o) for o in (out or [])]
        return self.port

    def run(self, duration_s: float | None = None) -> None:
        """The loop: receive, tick when due, send. Returns on :meth:`stop` (or after
        ``duration_s``)."""
        if self.sock is None:
            self.serve()
        sock = self.sock
        assert sock is not None and self.link is not None
        ap = self.autopilot
        link = self.link
        clock = ap.clock
        recv = sock.recvfrom
        stop = self._stop
        end = float("inf") if duration_s is None else clock() + duration_s
        deadline = clock()
        while not stop.is_set():
            now = clock()
            if now >= end:
                break
            wait = min(deadline, link.next_deadline()) - now
            sock.settimeout(min(max(wait, 0.0), 0.05))  # bounded so stop() is prompt
            try:
                data, addr = recv(65535)
            except (TimeoutError, BlockingIOError):
                data = None
            except OSError:
                if stop.is_set():
                    break
                continue  # e.g. ICMP port unreachable from a vanished peer
            now = clock()
            if data is not None:
                if self.rx_filter is not None:
                    data = self.rx_filter(data, addr, now)
                if data:
                    self._deliver(data, addr, now)
            for data, addr in link.due_rx(now):  # held back by the link (latency)
                self._deliver(data, addr, now)
            if now >= deadline:
                try:
                    ap.tick(now)
                except Exception as exc:  # a bug, but the vehicle must keep flying; counted
                    ap.counters.rx_errors += 1
                    ap.last_error = f"tick: {exc!r}"
            if ap.outbox:
                self._flush(now)
            deadline = ap.next_deadline()
            link.poll(now)

    def _deliver(self, data: bytes, addr: Addr, now: float) -> None:
        ap = self.autopilot
        peers = self.peers
        new = addr not in peers
        at = len(ap.outbox)
        accepted = ap.receive(data, addr, now)
        if ap.signing is not None and ap.signing.active and not accepted:
            return  # signing on: nobody becomes a peer by sending unsigned or forged bytes
        if new:  # a new client: tell it who we are now (before any answer), not in 1 s
            ap.outbox.insert(at, (ap._heartbeat(), addr))
        peers[addr] = now

    def _destinations(self, now: float) -> list[Addr]:
        peers = self.peers
        if len(peers) > 1:
            # forget peers silent for peer_timeout_s, but never the last one heard: like SITL's
            # udpin, a client that only listens (pymavlink scripts send no heartbeats) keeps
            # getting telemetry
            newest = max(peers.values())
            for a, t in list(peers.items()):
                if now - t > self.peer_timeout_s and t != newest:
                    del peers[a]
        if not self.out_addrs:
            return list(peers)
        return list(dict.fromkeys([*self.out_addrs, *peers]))

    def _flush(self, now: float) -> None:
        """Send the outbox: runs of frames for the same destination become datagrams."""
        ap = self.autopilot
        box = ap.outbox
        ap.outbox = []
        ap.counters.tx_frames += len(box)
        link = self.link
        assert link is not None
        everyone = self._destinations(now)
        limit = self.max_datagram
        i, n = 0, len(box)
        while i < n:
            dest = box[i][1]
            j = i
            size = 0
            parts = []
            while j < n and box[j][1] == dest and (size + len(box[j][0]) <= limit or not parts):
                parts.append(box[j][0])
                size += len(box[j][0])
                j += 1
            data = b"".join(parts)
            if dest is None:
                for a in everyone:
                    link.send(data, a, now)
            else:
                link.send(data, dest, now)
            i = j

    # ------------------------------------------------------------------------------ lifecycle

    def start_in_thread(self, bind: str = "127.0.0.1:0", out: list[str] | None = None) -> int:
        """Bind and run the loop in a daemon thread; returns the port."""
        port = self.serve(bind, out) if self.sock is None else self.port
        self._stop.clear()
        self._thread = threading.Thread(target=self.run, name="sitl-mock", daemon=True)
        self._thread.start()
        return port

    def start_in_process(self, bind: str = "127.0.0.1:0", out: list[str] | None = None) -> int:
        """Run a copy of this mock in a child process (``python -m sim.sitl``, its own GIL: the
        realistic setup for speed figures); returns the port. The child ends when :meth:`stop`
        closes its stdin (or this process dies); :attr:`counters` are the child's after
        :meth:`stop` (not updated while it runs)."""
        proc = subprocess.Popen(
            [sys.executable, "-m", "sim.sitl"], stdin=subprocess.PIPE, stdout=subprocess.PIPE
        )
        assert proc.stdin is not None and proc.stdout is not None
        proc.stdin.write(pickle.dumps({"ctor": self._ctor, "bind": bind, "out": out or []}))
        proc.stdin.flush()
        ready, _, _ = select.select([proc.stdout], [], [], 60.0)
        line = proc.stdout.readline().decode().strip() if ready else ""
        if not line or line.startswith("error"):
            proc.kill()
            proc.wait()
            raise OSError(line[6:] or "the mock child process did not start")
        host, port = line.split()
        self._proc = proc
        self.host, self.port = host, int(port)
        return self.port

    def stop(self) -> None:
        """Stop the loop (thread or child process) and close the socket."""
        self._stop.set()
        if self._thread is not None:
            self._thread.join(2.0)
            self._thread = None
        if self._proc is not None:
            proc, self._proc = self._proc, None
            try:
                # closing the child's stdin is its cue to stop (communicate closes it)
                out, _ = proc.communicate(timeout=2.0)
                self._adopt_counters(out)
            except (OSError, ValueError, subprocess.TimeoutExpired):
                proc.kill()
                proc.wait()
        if self.sock is not None:
            self.sock.close()
            self.sock = None

    def _adopt_counters(self, out: bytes | None) -> None:
        # the child's final counters replace the (idle) local ones
        lines = (out or b"").decode(errors="replace").strip().splitlines()
        if not lines:
            return
        try:
            final = json.loads(lines[-1])
        except ValueError:
            return
        for k, v in final.items():
            if hasattr(self.autopilot.counters, k):
                setattr(self.autopilot.counters, k, int(v))

    def __enter__(self) -> MockAutopilot:
        return self

    def __exit__(self, *exc: object) -> None:
        self.stop()
